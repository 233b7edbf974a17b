#!/usr/bin/env python3
"""Session 15 (issue #12): Table I in the deployed mode (real time against the model served
over loopback Zenoh, one robot at a time) against the deterministic mode's Table I, the same
model (cpu/neck) and the same 176 placements, from the committed per-trial files beside this
script: s15-deployed-table1-neck-trials.jsonl and s12-table1-neck-trials.jsonl. Trials are
matched by placement (grid, seed, trial). The command is in s15-commands.sh.
Run: python3 docs/results/experiment-cpu/s15-deployed.py
"""

from trials import deployed_vs_deterministic


def main():
    deployed_vs_deterministic("with neck, cpu/neck", "s12-table1-neck-trials.jsonl",
                              "s15-deployed-table1-neck-trials.jsonl")


if __name__ == "__main__":
    main()
