#!/usr/bin/env python3
"""Session 16 (issue #12): the first with-neck model trained on a lockstep collection, by the
experiment's cpu profile (`cargo xtask experiment --variants neck --steps 3000`), from the
committed files beside this script:

- s16-collect-neck-episodes.jsonl: the collection's 220 episode lines (outcome, sim and wall
  seconds, frames, the expert's per-episode variation, the binary's version);
- s16-lockstep-neck-trials.jsonl: its deterministic-mode trials on Table I's placements
  (seeds 1001, 1002 × trials 0, 1; as many as ran), against cpu/neck's Table I
  (s12-table1-neck-trials.jsonl) on the same placements.

Run: python3 docs/results/experiment-cpu/s16-lockstep-neck.py
"""

from trials import collection, load, table1_cells


def main():
    collection("s16-collect-neck-episodes.jsonl")

    new = load("s16-lockstep-neck-trials.jsonl")
    old = load("s12-table1-neck-trials.jsonl")
    keys = sorted(new)
    print(f"{len(new)} trials of the lockstep-trained model; every one has a cpu/neck twin: "
          f"{all(k in old for k in keys)}\n")
    print("| model | all | in view | out of view | wholly out | failures | model hash |")
    print("|---|---|---|---|---|---|---|")
    for name, ts in [("lockstep-trained (s16_lockstep_neck)", [new[k] for k in keys]),
                     ("cpu/neck, same placements", [old[k] for k in keys if k in old])]:
        c = table1_cells(ts)
        print(f"| {name} | {c['all']} | {c['in_view']} | {c['out_of_view']} | {c['wholly_out']} | "
              f"{c['failures']} | {c['models']} |")
    p1 = [k for k in keys if k[1:] == (1001, 0)]
    print(f"\npass 1 (seed 1001, trial 0): lockstep-trained {table1_cells([new[k] for k in p1])['all']}, "
          f"cpu/neck {table1_cells([old[k] for k in p1 if k in old])['all']}")
    diff = [(k, old[k]["class"], new[k]["class"]) for k in keys
            if k in old and (old[k]["class"] == "success") != (new[k]["class"] == "success")]
    print(f"\ntrials that differ (placement, cpu/neck, lockstep-trained): {diff}")


if __name__ == "__main__":
    main()
