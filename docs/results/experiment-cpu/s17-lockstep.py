#!/usr/bin/env python3
"""Session 17 (issue #12): both conditions trained by the experiment's cpu profile on lockstep
collections in one folder (out/exp16), from the committed files beside this script:

- s17-collect-no-neck-episodes.jsonl: the no-neck collection's 220 episode lines;
- s16-lockstep-neck-trials.jsonl: s16_lockstep_neck's deterministic trials on Table I's
  placements (seeds 1001, 1002 × trials 0, 1), against cpu/neck's (s12-table1-neck-trials.jsonl);
- s16-lockstep-neck-gaze.jsonl.gz: its predicted and true gaze (left eye, px at 448×252) for
  every reply while the apple rests at its start (docs/evaluation.md, Fig. 6's data);
- s17-lockstep-no-neck-trials.jsonl: s17_lockstep_no_neck's, against cpu/no_neck's
  (s10-table1-no-neck-trials.jsonl), on as many placements as ran.

Run: python3 docs/results/experiment-cpu/s17-lockstep.py
"""

import gzip
import json
import os
import statistics

from trials import HERE, collection, compare, load, table1_cells


def gaze_by_outcome(trials_file, gaze_file, twin_file, far=range(32, 40)):
    """The median, over trials, of each trial's median left-eye gaze error in the later half of
    its lines (the head has turned by then), by where the trial is and how it ended."""
    classes, twins = load(trials_file), load(twin_file)
    per = {}
    with gzip.open(os.path.join(HERE, gaze_file), "rt") as f:
        for line in f:
            g = json.loads(line)
            (px, py), (tx, ty) = g["pred_left"], g["true_left"]
            key = (g["position"], g["seed"], g["trial"])
            per.setdefault(key, []).append(((px - tx) ** 2 + (py - ty) ** 2) ** 0.5)
    late = {k: statistics.median(v[len(v) // 2:]) for k, v in per.items()}
    print(f"gaze error (px, later half of the resting-apple lines), {len(late)} trials with lines:")
    for name, pick in [("far rows (grid 32-39), failed", lambda k: k[0] in far and classes[k]["class"] != "success"),
                       ("far rows, succeeded", lambda k: k[0] in far and classes[k]["class"] == "success"),
                       ("elsewhere, failed", lambda k: k[0] not in far and classes[k]["class"] != "success"),
                       ("elsewhere, succeeded", lambda k: k[0] not in far and classes[k]["class"] == "success")]:
        v = [e for k, e in late.items() if pick(k)]
        print(f"  {name}: {len(v)} trials, median {statistics.median(v):.2f} px" if v else f"  {name}: none")
    fails = [(k, t["class"], round(t["min_tool_apple_m"], 3), round(twins[k]["min_tool_apple_m"], 3))
             for k, t in sorted(classes.items()) if t["class"] != "success"]
    print(f"  failures (placement, class, closest tool-apple m, the {twin_file} twin's): {fails}\n")


def main():
    collection("s16-collect-neck-episodes.jsonl")
    collection("s17-collect-no-neck-episodes.jsonl")
    compare("s16_lockstep_neck", "s16-lockstep-neck-trials.jsonl",
            "cpu/neck", "s12-table1-neck-trials.jsonl")
    gaze_by_outcome("s16-lockstep-neck-trials.jsonl", "s16-lockstep-neck-gaze.jsonl.gz",
                    "s12-table1-neck-trials.jsonl")
    if os.path.exists(os.path.join(HERE, "s17-lockstep-no-neck-trials.jsonl")):
        compare("s17_lockstep_no_neck", "s17-lockstep-no-neck-trials.jsonl",
                "cpu/no_neck", "s10-table1-no-neck-trials.jsonl")


if __name__ == "__main__":
    main()
