#!/usr/bin/env python3
"""Session 12 (issue #12, #13): every number of docs/experiment.md's session 12 section (and the
synchronous rows of docs/design/latency-tolerant-execution.md), printed from the committed
per-trial files beside this script. Each trial line carries its model's sha256, seed and trial.

    python3 docs/results/experiment-cpu/s12-tables.py
"""
import json
from collections import Counter
from pathlib import Path

HERE = Path(__file__).parent


def load(name):
    p = HERE / name
    return [json.loads(l) for l in p.read_text().splitlines() if l.strip()] if p.exists() else []


def ok(t):
    return t["class"] == "success"


def rate(ts):
    return f"{sum(map(ok, ts))}/{len(ts)}"


def summary(ts):
    wholly = [t for t in ts if t["rest_visibility"] == ["outside", "outside"]]
    partly = [t for t in ts if not t["in_view"] and t not in wholly]
    classes = Counter(t["class"] for t in ts if not ok(t))
    return (f"all {rate(ts)}, in view {rate([t for t in ts if t['in_view']])}, out "
            f"{rate([t for t in ts if not t['in_view']])}, wholly {rate(wholly)}, partly "
            f"{rate(partly)}; " + (", ".join(f"{n} {c}" for c, n in classes.most_common()) or "no failures"))


def passes(ts):
    out = []
    for seed, trial in [(1001, 0), (1002, 0), (1001, 1), (1002, 1)]:
        p = [t for t in ts if t["seed"] == seed and t["trial"] == trial]
        if p:
            out.append(f"{seed}/t{trial}: {rate(p)}")
    return out


def by_key(ts):
    return {(t["position"], t["seed"], t["trial"]): t for t in ts}


def main():
    new = load("s12-table1-neck-trials.jsonl")
    old = load("s10-table1-neck-trials.jsonl")
    no_neck = load("s10-table1-no-neck-trials.jsonl")
    val = load("s12-neck-validation-trials.jsonl")
    h = lambda ts: ts[0]["policy_hash"][:12] if ts else "-"
    print(f"Validation (seed 5000, trial 0) [{h(val)}]: {summary(val)}")
    print(f"Table I with neck, session 12 [{h(new)}]: {summary(new)}")
    print(f"    per pass: {passes(new)}")
    print("    failures (grid, seed, trial, class, closest tool-apple m): "
          + ", ".join(f"({t['position']}, {t['seed']}, {t['trial']}, {t['class']}, {t['min_tool_apple_m']:.3f})"
                      for t in new if not ok(t)))
    keys = set(by_key(new))
    same_old = [t for k, t in by_key(old).items() if k in keys]
    same_no = [t for k, t in by_key(no_neck).items() if k in keys]
    print(f"  the same placements, cpu/s10_neck [{h(old)}]: {summary(same_old)}")
    print(f"  the same placements, cpu/no_neck [{h(no_neck)}]: {summary(same_no)}")
    ob, nb = by_key(old), by_key(new)
    up = sum(1 for k in keys if k in ob and ok(nb[k]) and not ok(ob[k]))
    down = sum(1 for k in keys if k in ob and ok(ob[k]) and not ok(nb[k]))
    print(f"  against cpu/s10_neck: {up} up, {down} down")
    # Session 12's table: its first three passes (132 trials), the fourth ran in session 13.
    first3 = {(1001, 0), (1002, 0), (1001, 1)}
    n3 = [t for t in new if (t["seed"], t["trial"]) in first3]
    k3 = set(by_key(n3))
    print(f"  session 12's first three passes [{h(n3)}]: {summary(n3)}")
    print(f"    cpu/s10_neck there: {summary([t for k, t in ob.items() if k in k3])}")
    print(f"    cpu/no_neck there: {summary([t for k, t in by_key(no_neck).items() if k in k3])}")
    up3 = sum(1 for k in k3 if k in ob and ok(nb[k]) and not ok(ob[k]))
    down3 = sum(1 for k in k3 if k in ob and ok(ob[k]) and not ok(nb[k]))
    print(f"    against cpu/s10_neck: {up3} up, {down3} down")
    same = load("s12-s10-neck-same-binary-trials.jsonl")
    skip = {"wall_s", "robot", "software", "recording"}
    ident = [all(t.get(k) == ob[(t["position"], t["seed"], t["trial"])].get(k) for k in t if k not in skip)
             for t in same]
    print(f"  this session's binary on cpu/s10_neck, {len(same)} trials: {sum(ident)} identical to its Table I lines")
    walls = sorted(t["wall_s"] for t in new)
    if walls:
        print(f"  wall per trial (2 at once): median {walls[len(walls) // 2]:.1f} s")
    for v in ("a", "b"):
        for sess in ("s9", "s12"):
            eps = load(f"{sess}-neck-{v}-collect-episodes.jsonl")
            fr = sorted(e["frames"] for e in eps)
            print(f"Collection {sess} neck_{v}: {sum(e['outcome'] == 'success' for e in eps)}/{len(eps)} expert "
                  f"successes, median {fr[len(fr) // 2]} frames per episode")
    seed1 = json.loads((HERE / "s12-act-seed1-metrics.json").read_text())
    print(f"Second ACT seed (not evaluated): test ACT loss {seed1['test']['act_loss']:.4f}")
    for k in (0, 3, 6, 12):
        ts = load(f"s12-latency-k{k}-sync-trials.jsonl")
        if not ts:
            continue
        c = [t["counters"] for t in ts]
        per = lambda f: round(sum(x[f] for x in c) / len(c), 1)
        print(f"Latency K={k:2d} sync [{h(ts)}]: {rate(ts)} out {rate([t for t in ts if not t['in_view']])}; "
              f"{', '.join(f'{n} {c}' for c, n in Counter(t['class'] for t in ts if not ok(t)).most_common())}; "
              f"queries/trial {per('policy_queries')}, gaps/trial {per('policy_gaps')}, "
              f"uncovered/trial {per('policy_uncovered')}, stalls {sum(x['policy_stalls'] for x in c)}")


if __name__ == "__main__":
    main()
