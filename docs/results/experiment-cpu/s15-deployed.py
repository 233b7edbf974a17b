#!/usr/bin/env python3
"""Session 15 (issue #12): Table I in the deployed mode (real time against the model served
over loopback Zenoh, one robot at a time) against the deterministic mode's Table I, the same
model (cpu/neck) and the same 176 placements, from the committed per-trial files beside this
script: s15-deployed-table1-neck-trials.jsonl and s12-table1-neck-trials.jsonl. Trials are
matched by placement (grid, seed, trial). The command is in s15-commands.sh.
Run: python3 docs/results/experiment-cpu/s15-deployed.py
"""

import json
import os
import statistics

HERE = os.path.dirname(os.path.abspath(__file__))


def load(name):
    with open(os.path.join(HERE, name)) as f:
        return {(t["position"], t["seed"], t["trial"]): t for t in map(json.loads, filter(str.strip, f))}


def rate(trials, pick=lambda t: True):
    sel = [t for t in trials if pick(t)]
    return sum(t["class"] == "success" for t in sel), len(sel)


def row(name, ts):
    ok, n = rate(ts)
    iv = rate(ts, lambda t: t["in_view"])
    ov = rate(ts, lambda t: not t["in_view"])
    wo = rate(ts, lambda t: all(v == "outside" for v in t["rest_visibility"]))
    fails = {}
    for t in ts:
        if t["class"] != "success":
            fails[t["class"]] = fails.get(t["class"], 0) + 1
    fail_s = ", ".join(f"{v} {k}" for k, v in sorted(fails.items())) or "—"
    hashes = ",".join(sorted({t["policy_hash"][:12] for t in ts}))
    pct = f" ({100 * ok / n:.1f} %)" if n else ""
    print(f"| {name} | {ok}/{n}{pct} | {iv[0]}/{iv[1]} | {ov[0]}/{ov[1]} | {wo[0]}/{wo[1]} | {fail_s} | {hashes} |")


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
