#!/usr/bin/env python3
"""Session 18 (issue #12): the with-neck recipe at the cpu profile's own 6000 steps
(cpu/s18_lockstep_neck_6000, out/exp18) against the same recipe at 3000 (cpu/s16_lockstep_neck)
and the committed cpu/neck, on the same placements, from the committed files beside this script:

- s18-lockstep-neck-6000-trials.jsonl: its deterministic trials on Table I's placements (seeds
  1001, 1002 × trials 0, 1), as many as ran;
- s16-lockstep-neck-trials.jsonl, s12-table1-neck-trials.jsonl: the other two's.

Run: python3 docs/results/experiment-cpu/s18-lockstep-6000.py
"""

from trials import compare


def main():
    compare("s18_lockstep_neck_6000", "s18-lockstep-neck-6000-trials.jsonl",
            "s16_lockstep_neck (3000 steps)", "s16-lockstep-neck-trials.jsonl")
    compare("s18_lockstep_neck_6000", "s18-lockstep-neck-6000-trials.jsonl",
            "cpu/neck", "s12-table1-neck-trials.jsonl")


if __name__ == "__main__":
    main()
