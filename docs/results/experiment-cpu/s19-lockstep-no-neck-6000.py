#!/usr/bin/env python3
"""Session 19 (issue #12): the no-neck recipe at the cpu profile's own 6000 steps
(cpu/s19_lockstep_no_neck_6000, out/exp18) against the same recipe at 3000
(cpu/s17_lockstep_no_neck), and the with-neck row of the same folder (cpu/s18_lockstep_neck_6000),
on the same placements, from the committed files beside this script:

- s19-lockstep-no-neck-6000-trials.jsonl: its deterministic trials on Table I's placements
  (seeds 1001, 1002 × trials 0, 1), as many as ran;
- s17-lockstep-no-neck-trials.jsonl, s18-lockstep-neck-6000-trials.jsonl: the other two's.

Run: python3 docs/results/experiment-cpu/s19-lockstep-no-neck-6000.py
"""

from trials import compare


def main():
    compare("s19_lockstep_no_neck_6000", "s19-lockstep-no-neck-6000-trials.jsonl",
            "s17_lockstep_no_neck (3000 steps)", "s17-lockstep-no-neck-trials.jsonl")
    compare("s19_lockstep_no_neck_6000", "s19-lockstep-no-neck-6000-trials.jsonl",
            "s18_lockstep_neck_6000 (with neck)", "s18-lockstep-neck-6000-trials.jsonl")


if __name__ == "__main__":
    main()
