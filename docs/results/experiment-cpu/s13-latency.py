#!/usr/bin/env python3
"""Sessions 13-14 (issue #13): the latency sweep's table, from the committed per-trial files
beside this script (s13-latency-*-trials.jsonl and session 14's K = 2 runs,
s14-latency-*-trials.jsonl, written by `kubi eval`; the commands are in s13-commands.sh and
s14-commands.sh). Every number printed comes from those lines: the outcome and class of each
trial, the agent's counters, and the smoothness maxima (`smoothness`) of the trial's policy
mode. Run: python3 docs/results/experiment-cpu/s13-latency.py
"""

import glob
import json
import os
import re
import statistics

HERE = os.path.dirname(os.path.abspath(__file__))
FRAME_MS = 1000.0 / 30.0


def load(path):
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def med(xs):
    return statistics.median(xs) if xs else float("nan")


def row(name, trials, base=None):
    n = len(trials)
    ok = sum(t["class"] == "success" for t in trials)
    out = [t for t in trials if not t["in_view"]]
    inv = [t for t in trials if t["in_view"]]
    ok_out = sum(t["class"] == "success" for t in out)
    ok_in = sum(t["class"] == "success" for t in inv)
    fails = {}
    for t in trials:
        if t["class"] != "success":
            fails[t["class"]] = fails.get(t["class"], 0) + 1
    c = lambda k: sum(t["counters"].get(k, 0) for t in trials)
    sm = [t.get("smoothness") or {} for t in trials]
    smv = lambda k: [s.get(k, 0.0) for s in sm if s]
    ratio = "" if base in (None, 0) else f"{ok / base:.2f}"
    fail_s = ", ".join(f"{v} {k}" for k, v in sorted(fails.items())) or "—"
    hashes = sorted({t["policy_hash"][:12] for t in trials})
    return (
        f"| {name} | {ok}/{n} | {ok_out}/{len(out)} | {ok_in}/{len(inv)} | {ratio} | {fail_s} | "
        f"{c('policy_queries') // max(n, 1)} | {c('policy_gaps')}, {c('policy_stalls')} | "
        f"{c('policy_uncovered') - c('policy_waiting')} | {c('policy_neck_endpoint')} | "
        f"{med(smv('arm_target_step_p50_rad')):.4f} | {med(smv('arm_target_step_switch_p50_rad')):.4f} | "
        f"{max(smv('arm_target_step_switch_max_rad') or [float('nan')]):.3f} | "
        f"{max(smv('arm_jerk_max') or [float('nan')]):.0f} | {','.join(hashes)} |"
    )


def main():
    files = sorted(glob.glob(os.path.join(HERE, "s1[34]-latency-*-trials.jsonl")))
    det, dep = {}, {}
    for f in files:
        name = os.path.basename(f)
        m = re.match(r"s1[34]-latency-det-k(\d+)-([a-z-]+)-trials\.jsonl", name)
        if m:
            det[(int(m.group(1)), m.group(2))] = load(f)
            continue
        m = re.match(r"s1[34]-latency-dep-(\d+)ms-j(\d+)-trials\.jsonl", name)
        if m:
            dep[(int(m.group(1)), int(m.group(2)))] = load(f)
    head = (
        "| {} | successes | out of view | in view | vs 0 ms | failures | queries / trial | "
        "gaps, stalls | uncovered after the first chunk | neck steps on an endpoint | "
        "target step p50 (rad) | at switches p50 | at switches max | setpoint jerk max (rad/s³) | model |"
    )
    sep = "|" + "---|" * 15
    print("Deterministic mode, reply delay K frames (K/30 s), the 12 probe cells, seed 1001 trial 0:\n")
    print(head.format("added latency, blend"))
    print(sep)
    blends = sorted({b for _, b in det}, key=lambda b: ("ensemble", "sync", "lerobot", "lerobot-merge").index(b) if b in ("ensemble", "sync", "lerobot", "lerobot-merge") else 9)
    for b in blends:
        base = det.get((0, b))
        base_ok = sum(t["class"] == "success" for t in base) if base else None
        for k in sorted(k for k, bb in det if bb == b):
            print(row(f"{k * FRAME_MS:.0f} ms (K={k}), {b}", det[(k, b)], base_ok))
    if dep:
        print("\nDeployed mode (real time, one robot at a time), latency injected into the served replies:\n")
        print(head.format("injected latency, jitter"))
        print(sep)
        base = dep.get((0, 0))
        base_ok = sum(t["class"] == "success" for t in base) if base else None
        for ms, j in sorted(dep):
            print(row(f"{ms} ms + 0–{j} ms, ensemble", dep[(ms, j)], base_ok))


if __name__ == "__main__":
    main()
