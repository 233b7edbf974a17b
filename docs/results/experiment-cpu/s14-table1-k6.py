#!/usr/bin/env python3
"""Session 14 (issue #13): kubi's executor at 200 ms of reply latency (K = 6 frames) on
Table I's 176 trials, against the same model with no added latency (Table I itself,
s12-table1-neck-trials.jsonl), from the committed per-trial files beside this script
(s14-table1-k6-ensemble-trials.jsonl; the command is in s14-commands.sh). Trials are
matched by placement (grid, seed, trial): the apple starts at the same place in both.
It also prints the scripted expert's count on the same plan (s13-expert-table1-trials.jsonl).
Run: python3 docs/results/experiment-cpu/s14-table1-k6.py
"""

from trials import load, rate, table1_cells


def main():
    k0 = load("s12-table1-neck-trials.jsonl")
    k6 = load("s14-table1-k6-ensemble-trials.jsonl")
    keys = sorted(k6)
    a = [k0[k] for k in keys if k in k0]
    b = [k6[k] for k in keys if k in k0]
    print(f"{len(b)} placements with both runs (of 176)\n")
    print("| added latency | all | in view | out of view | wholly out | failures | gaps, stalls | uncovered after the first chunk | model |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, ts in (("0 ms (Table I)", a), ("200 ms (K = 6)", b)):
        cells = table1_cells(ts)
        # This table shows the count without the percentage.
        all_ = cells["all"].split(" ")[0]
        c = lambda k: sum(t["counters"].get(k, 0) for t in ts)
        print(f"| {name} | {all_} | {cells['in_view']} | {cells['out_of_view']} | {cells['wholly_out']} | "
              f"{cells['failures']} | {c('policy_gaps')}, {c('policy_stalls')} | "
              f"{c('policy_uncovered') - c('policy_waiting')} | {cells['models']} |")
    ok0, _ = rate(a)
    ok6, _ = rate(b)
    if ok0:
        print(f"\n200 ms keeps {ok6}/{ok0} = {ok6 / ok0:.3f} of the 0 ms successes (the issue's goal: >= 0.95)")
    up = [k for k in keys if k in k0 and k6[k]["class"] == "success" and k0[k]["class"] != "success"]
    down = [k for k in keys if k in k0 and k6[k]["class"] != "success" and k0[k]["class"] == "success"]
    print(f"placements that succeed only at 200 ms: {up}")
    print(f"placements that succeed only at 0 ms: {[(k, k6[k]['class']) for k in down]}")
    # The scripted expert (the oracle, no model: policy_hash "oracle") on the same plan.
    ex = list(load("s13-expert-table1-trials.jsonl").values())
    ok, n = rate(ex)
    ov = rate(ex, lambda t: not t["in_view"])
    seeds = sorted({t["seed"] for t in ex})
    print(f"\nscripted expert (oracle), Table I's plan: {ok}/{n}, out of view {ov[0]}/{ov[1]}, seeds {seeds}, "
          f"{176 - n} of 176 not yet run")


if __name__ == "__main__":
    main()
