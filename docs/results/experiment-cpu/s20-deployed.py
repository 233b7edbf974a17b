#!/usr/bin/env python3
"""Session 20 (issue #12): Table I in the deployed mode (real time, the model served in the same
process over loopback Zenoh, one robot at a time: the experiment's eval stage with
`--modes deployed --jobs 1`) for the two models of out/exp18, against their deterministic rows
on the same placements, from the committed files beside this script:

- s20-deployed-no-neck-6000-trials.jsonl against s19-lockstep-no-neck-6000-trials.jsonl
  (cpu/s19_lockstep_no_neck_6000);
- s20-deployed-neck-6000-trials.jsonl against s18-lockstep-neck-6000-trials.jsonl
  (cpu/s18_lockstep_neck_6000), as many as ran.

Trials are matched by placement (grid, seed, trial).
Run: python3 docs/results/experiment-cpu/s20-deployed.py
"""

import os

from trials import HERE, deployed_vs_deterministic


def main():
    for label, det, dep in [
        ("without neck, s19_lockstep_no_neck_6000", "s19-lockstep-no-neck-6000-trials.jsonl",
         "s20-deployed-no-neck-6000-trials.jsonl"),
        ("with neck, s18_lockstep_neck_6000", "s18-lockstep-neck-6000-trials.jsonl",
         "s20-deployed-neck-6000-trials.jsonl"),
    ]:
        if os.path.exists(os.path.join(HERE, dep)):
            deployed_vs_deterministic(label, det, dep)
        else:
            print(f"{label}: {dep} not committed yet\n")


if __name__ == "__main__":
    main()
