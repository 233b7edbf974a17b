#!/usr/bin/env python3
"""Session 15 (issue #12): Table I in the deployed mode (real time against the model served
over loopback Zenoh, one robot at a time) against the deterministic mode's Table I, the same
model (cpu/neck) and the same 176 placements, from the committed per-trial files beside this
script: s15-deployed-table1-neck-trials.jsonl and s12-table1-neck-trials.jsonl. Trials are
matched by placement (grid, seed, trial). The command is in s15-commands.sh.
Run: python3 docs/results/experiment-cpu/s15-deployed.py
"""

import statistics

from trials import load, table1_cells


def row(name, ts):
    c = table1_cells(ts)
    print(f"| {name} | {c['all']} | {c['in_view']} | {c['out_of_view']} | {c['wholly_out']} | "
          f"{c['failures']} | {c['models']} |")


def main():
    det = load("s12-table1-neck-trials.jsonl")
    dep = load("s15-deployed-table1-neck-trials.jsonl")
    keys = sorted(k for k in dep if k in det)
    print(f"{len(dep)} deployed trials, {len(keys)} with a deterministic twin (of 176)\n")
    print("| mode | all | in view | out of view | wholly out | failures | model |")
    print("|---|---|---|---|---|---|---|")
    row("deterministic (Table I)", [det[k] for k in keys])
    row("deployed (real time)", [dep[k] for k in keys])
    d = [dep[k] for k in keys]
    c = lambda k: [t["counters"].get(k, 0) for t in d]
    answered = [r / max(f, 1) for r, f in zip(c("policy_replies"), c("policy_steps"))]
    print(
        f"\ndeployed, per trial: control overruns total {sum(c('overruns'))} (max {max(c('overruns'), default=0)}); "
        f"gaps {sum(c('policy_gaps'))}; stalls {sum(c('policy_stalls'))}; query errors {sum(c('policy_errors'))}; "
        f"uncovered after the first chunk {sum(c('policy_uncovered')) - sum(c('policy_waiting'))}; "
        f"replies per policy step median {statistics.median(answered):.2f} "
        f"(min {min(answered, default=0):.2f}); camera frames per trial median {statistics.median(c('frames_published'))}"
    )
    up = [k for k in keys if dep[k]["class"] == "success" and det[k]["class"] != "success"]
    down = [(k, dep[k]["class"]) for k in keys if dep[k]["class"] != "success" and det[k]["class"] == "success"]
    both = [(k, det[k]["class"], dep[k]["class"]) for k in keys
            if dep[k]["class"] != "success" and det[k]["class"] != "success"]
    print(f"succeed only deployed: {up}")
    print(f"succeed only deterministic: {down}")
    print(f"fail in both: {both}")


if __name__ == "__main__":
    main()
