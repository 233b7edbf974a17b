"""Every session 11 table of docs/experiment.md and the latency table of
docs/design/latency-tolerant-execution.md, from the committed per-trial files:
``python3 docs/results/experiment-cpu/s11-tables.py`` (from the repository root)."""
import collections
import json
from pathlib import Path

R = Path(__file__).parent


def load(name):
    return [json.loads(line) for line in open(R / name)]


def key(r):
    return (r["position"], r["seed"], r["trial"])


def ok(rows):
    return sum(r["class"] == "success" for r in rows)


def frac(rows):
    return f"{ok(rows)}/{len(rows)}"


def classes(rows):
    c = collections.Counter(r["class"] for r in rows if r["class"] != "success")
    return ", ".join(f"{n} {k}" for k, n in c.most_common()) or "-"


wholly = lambda r: r["rest_visibility"] == ["outside", "outside"]
neck = load("s10-table1-neck-trials.jsonl")
base = {key(r): r for r in neck}
print("Table I, 176 trials (deterministic)")
for name, f in [("with neck", "s10-table1-neck-trials.jsonl"), ("without", "s10-table1-no-neck-trials.jsonl")]:
    rows = load(f)
    print(f"  {name} [{rows[0]['policy_hash'][:12]}]: all {frac(rows)}, in view {frac([r for r in rows if r['in_view']])},"
          f" out {frac([r for r in rows if not r['in_view']])}, wholly {frac([r for r in rows if wholly(r)])},"
          f" partly {frac([r for r in rows if not r['in_view'] and not wholly(r)])}; {classes(rows)}")
    print("    per pass:", [frac([r for r in rows if (r["seed"], r["trial"]) == p]) for p in [(1001, 0), (1002, 0), (1001, 1), (1002, 1)]])

print("Against cpu/neck on the same placements")
for name, f in [("A", "s11-act-finetune-low-noise-trials.jsonl"), ("B", "s11-act-finetune-same-noise-trials.jsonl"),
                ("C", "s11-act-consistent-noise-trials.jsonl"), ("oracle neck", "s11-oracle-neck-inview-trials.jsonl"),
                ("deployed", "s11-deployed-probe-trials.jsonl")]:
    rows = load(f)
    same = [base[key(r)] for r in rows]
    up = sum(r["class"] == "success" and base[key(r)]["class"] != "success" for r in rows)
    down = sum(r["class"] != "success" and base[key(r)]["class"] == "success" for r in rows)
    print(f"  {name} [{rows[0]['policy_hash'][:24]}]: {frac(rows)} (in view {frac([r for r in rows if r['in_view']])},"
          f" out {frac([r for r in rows if not r['in_view']])}; {classes(rows)}) against {frac(same)} ({classes(same)});"
          f" {up} up, {down} down")

print("Latency (deterministic, 12 probe cells)")
for k in (0, 3, 6, 12):
    for blend in ("ensemble", "lerobot-merge"):
        rows = load(f"s11-latency-k{k}-{blend}-trials.jsonl")
        c = lambda n: sum(r["counters"][n] for r in rows)
        print(f"  K={k:2} {blend:13} {frac(rows)} out {frac([r for r in rows if not r['in_view']])}; {classes(rows)};"
              f" queries/trial {c('policy_queries') // len(rows)}, gaps {c('policy_gaps')}, stalls {c('policy_stalls')},"
              f" uncovered/trial {c('policy_uncovered') / len(rows):.0f}, neck endpoint {c('policy_neck_endpoint')}")
k0 = {key(r): r for r in load("s11-latency-k0-ensemble-trials.jsonl")}
same = sum(all(k0[k][f] == base[k][f] for f in ("apple_end", "counters", "class")) for k in k0)
print(f"  K=0 ensemble identical to Table I's first pass: {same}/{len(k0)}")

import gzip
import statistics


def gaze_lines(name):
    by = collections.defaultdict(list)
    for line in gzip.open(R / name, "rt"):
        d = json.loads(line)
        by[(d["position"], d["seed"], d["trial"])].append(d)
    return by


def inside(d):
    return 0 <= d["true_left"][0] < d["width"] and 0 <= d["true_left"][1] < d["height"]


g = gaze_lines("s10-table1-neck-gaze.jsonl.gz")
med = {k: statistics.median(d["err_px"] for d in v if inside(d)) for k, v in g.items() if any(inside(d) for d in v)}
fail = [med[key(r)] for r in neck if r["in_view"] and r["class"] != "success" and key(r) in med]
succ = [med[key(r)] for r in neck if r["in_view"] and r["class"] == "success" and key(r) in med]
print(f"cpu/neck in view, per-trial median gaze error (left eye, apple in the image): failures {min(fail):.1f}-{max(fail):.1f} px"
      f" ({len(fail)} trials), successes {min(succ):.1f}-{max(succ):.1f} px ({len(succ)})")
c_rows = load("s11-act-consistent-noise-trials.jsonl")
nr = sorted(r["min_tool_apple_m"] for r in c_rows if r["class"] == "never_reached")
print(f"C never_reached: closest {nr[0]:.3f}-{nr[-1]:.3f} m, {sum(x >= 0.12 for x in nr)} of {len(nr)} >= 0.12 m")
gc = gaze_lines("s11-act-consistent-noise-gaze.jsonl.gz")
for p in (0, 1, 2):
    late = [d for d in gc[(p, 1001, 0)] if d["step"] >= 125]
    print(f"C grid {p}: from step 125, gaze error median {statistics.median(d['err_px'] for d in late):.1f} px,"
          f" pitch {statistics.median(d['neck'][1] for d in late):.2f} rad")
dep = load("s11-deployed-probe-trials.jsonl")
rng = lambda n: f"{min(r['counters'][n] for r in dep)}-{max(r['counters'][n] for r in dep)}"
print(f"deployed: overruns {rng('overruns')}, gaps {rng('policy_gaps')}, stalls {rng('policy_stalls')},"
      f" queries {rng('policy_queries')} of 750 frames, uncovered {rng('policy_uncovered')}"
      f" (waiting {rng('policy_waiting')})")
