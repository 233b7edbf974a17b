#!/usr/bin/env python3
"""Session 17 (issue #12): both conditions trained by the experiment's cpu profile on lockstep
collections in one folder (out/exp16), from the committed files beside this script:

- s17-collect-no-neck-episodes.jsonl: the no-neck collection's 220 episode lines;
- s16-lockstep-neck-trials.jsonl: s16_lockstep_neck's deterministic trials on Table I's
  placements (seeds 1001, 1002 × trials 0, 1), against cpu/neck's (s12-table1-neck-trials.jsonl);
- s17-lockstep-no-neck-trials.jsonl: s17_lockstep_no_neck's, against cpu/no_neck's
  (s10-table1-no-neck-trials.jsonl), on as many placements as ran.

Run: python3 docs/results/experiment-cpu/s17-lockstep.py
"""

import json
import os
import statistics
from collections import Counter

from trials import HERE, load, table1_cells


def collection(name):
    with open(os.path.join(HERE, name)) as f:
        eps = [json.loads(l) for l in f if l.strip()]
    ok = sum(e["outcome"] == "success" for e in eps)
    ratio = statistics.median(e["wall_seconds"] / e["seconds"] for e in eps)
    print(f"{name}: {len(eps)} episodes, {ok} expert successes, all lockstep: "
          f"{all(e['lockstep'] for e in eps)}, no neck: {all(e['no_neck'] for e in eps)}; "
          f"{sum(e['frames'] for e in eps)} frames; "
          f"{sum(e['seconds'] for e in eps) / 60:.1f} min of sim time in "
          f"{sum(e['wall_seconds'] for e in eps) / 60:.1f} min of episode wall time "
          f"(median wall/sim {ratio:.2f}); wholly out of view at rest (left out of training): "
          f"{sum(bool(e['out_of_view_at_rest']) for e in eps)}; "
          f"binaries: {dict(Counter(e['software'] for e in eps))}\n")


def compare(label, new_file, old_label, old_file):
    new, old = load(new_file), load(old_file)
    keys = sorted(new)
    print(f"{label}: {len(new)} trials; every one has a {old_label} twin: "
          f"{all(k in old for k in keys)}")
    print("| model | all | in view | out of view | wholly out | failures | model hash |")
    print("|---|---|---|---|---|---|---|")
    for name, ts in [(label, [new[k] for k in keys]),
                     (f"{old_label}, same placements", [old[k] for k in keys if k in old])]:
        c = table1_cells(ts)
        print(f"| {name} | {c['all']} | {c['in_view']} | {c['out_of_view']} | {c['wholly_out']} | "
              f"{c['failures']} | {c['models']} |")
    for seed, trial in [(1001, 0), (1001, 1), (1002, 0), (1002, 1)]:
        p = [k for k in keys if k[1:] == (seed, trial)]
        if p:
            print(f"  pass seed {seed} trial {trial}: {table1_cells([new[k] for k in p])['all']} "
                  f"({old_label}: {table1_cells([old[k] for k in p if k in old])['all']})")
    diff = [(k, old[k]["class"], new[k]["class"]) for k in keys
            if k in old and (old[k]["class"] == "success") != (new[k]["class"] == "success")]
    print(f"  trials that differ (placement, {old_label}, {label}): {diff}")
    print(f"  binaries: {dict(Counter(new[k]['software'] for k in keys))}\n")


def main():
    collection("s16-collect-neck-episodes.jsonl")
    collection("s17-collect-no-neck-episodes.jsonl")
    compare("s16_lockstep_neck", "s16-lockstep-neck-trials.jsonl",
            "cpu/neck", "s12-table1-neck-trials.jsonl")
    if os.path.exists(os.path.join(HERE, "s17-lockstep-no-neck-trials.jsonl")):
        compare("s17_lockstep_no_neck", "s17-lockstep-no-neck-trials.jsonl",
                "cpu/no_neck", "s10-table1-no-neck-trials.jsonl")


if __name__ == "__main__":
    main()
