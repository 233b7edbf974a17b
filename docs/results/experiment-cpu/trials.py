"""Shared by the session scripts beside it (s14-table1-k6.py, s15-deployed.py, s17-lockstep.py,
s18-lockstep-6000.py, s19-*.py, s20-deployed.py): reading a
committed per-trial file (one JSON line per `kubi eval` trial, docs/evaluation.md) and
counting successes."""

import json
import os
import statistics
from collections import Counter

HERE = os.path.dirname(os.path.abspath(__file__))


def load(name):
    """The trials of file `name` beside this script, by placement (grid, seed, trial)."""
    with open(os.path.join(HERE, name)) as f:
        return {(t["position"], t["seed"], t["trial"]): t for t in map(json.loads, filter(str.strip, f))}


def load_list(name):
    """The trials of file `name` beside this script, in the order they were written."""
    with open(os.path.join(HERE, name)) as f:
        return [json.loads(l) for l in f if l.strip()]


def rate(trials, pick=lambda t: True):
    """(successes, trials) among the trials `pick` selects."""
    sel = [t for t in trials if pick(t)]
    return sum(t["class"] == "success" for t in sel), len(sel)


def wholly_out(t):
    """Neither eye sees any of the apple at the neck's rest pose."""
    return all(v == "outside" for v in t["rest_visibility"])


def table1_cells(ts):
    """The Table I cells of trials `ts`, as text: all (with %), in view, out of view, wholly out
    of view, the failure classes, and the models' short hashes."""
    ok, n = rate(ts)
    iv = rate(ts, lambda t: t["in_view"])
    ov = rate(ts, lambda t: not t["in_view"])
    wo = rate(ts, wholly_out)
    fails = {}
    for t in ts:
        if t["class"] != "success":
            fails[t["class"]] = fails.get(t["class"], 0) + 1
    pct = f" ({100 * ok / n:.1f} %)" if n else ""
    return {
        "all": f"{ok}/{n}{pct}",
        "in_view": f"{iv[0]}/{iv[1]}",
        "out_of_view": f"{ov[0]}/{ov[1]}",
        "wholly_out": f"{wo[0]}/{wo[1]}",
        "failures": ", ".join(f"{v} {k}" for k, v in sorted(fails.items())) or "—",
        "models": ",".join(sorted({t["policy_hash"][:12] for t in ts})),
    }


def collection(name):
    """Print a collection's episode lines (`kubi collect --resume`'s episodes.jsonl) in one paragraph."""
    with open(os.path.join(HERE, name)) as f:
        eps = [json.loads(l) for l in f if l.strip()]
    ok = sum(e["outcome"] == "success" for e in eps)
    ratio = statistics.median(e["wall_seconds"] / e["seconds"] for e in eps)
    print(f"{name}: {len(eps)} episodes, {ok} expert successes, all lockstep: "
          f"{all(e['lockstep'] for e in eps)}, no neck: {all(e['no_neck'] for e in eps)}; "
          f"{sum(e['frames'] for e in eps)} frames; "
          f"{sum(e['seconds'] for e in eps) / 60:.1f} min of sim time in "
          f"{sum(e['wall_seconds'] for e in eps) / 60:.1f} min of episode wall time "
          f"(median wall/sim {ratio:.2f}); wholly out of view at rest: "
          f"{sum(bool(e['out_of_view_at_rest']) for e in eps)}"
          f"{' (left out of the no-neck training)' if all(e['no_neck'] for e in eps) else ''}; "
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


def partly_out(t):
    """Out of view at rest, but some eye sees part of the apple."""
    return not t["in_view"] and not wholly_out(t)


def deployed_vs_deterministic(label, det_file, dep_file):
    """Print a model's deployed-mode trials (real time) against its deterministic ones on the
    same placements: Table I's cells for both, the real-time figures of the deployed run, and
    the trials whose outcome changed."""
    det, dep = load(det_file), load(dep_file)
    keys = sorted(k for k in dep if k in det)
    print(f"{label}: {len(dep)} deployed trials, {len(keys)} with a deterministic twin (of 176)")
    print("| mode | all | in view | out of view | partly out | wholly out | failures | model |")
    print("|---|---|---|---|---|---|---|---|")
    for name, ts in [("deterministic", [det[k] for k in keys]),
                     ("deployed (real time)", [dep[k] for k in keys])]:
        c = table1_cells(ts)
        po = rate(ts, partly_out)
        print(f"| {name} | {c['all']} | {c['in_view']} | {c['out_of_view']} | {po[0]}/{po[1]} | "
              f"{c['wholly_out']} | {c['failures']} | {c['models']} |")
    d = [dep[k] for k in keys]
    if not d:
        return
    c = lambda k: [t["counters"].get(k, 0) for t in d]
    answered = [r / max(f, 1) for r, f in zip(c("policy_replies"), c("policy_steps"))]
    print(
        f"deployed, over its trials: control overruns total {sum(c('overruns'))} "
        f"(max {max(c('overruns'))} in a trial); gaps {sum(c('policy_gaps'))}; "
        f"stalls {sum(c('policy_stalls'))}; query errors {sum(c('policy_errors'))}; "
        f"uncovered after the first chunk {sum(c('policy_uncovered')) - sum(c('policy_waiting'))}; "
        f"replies per policy step median {statistics.median(answered):.2f} "
        f"(min {min(answered):.2f}); camera frames per trial median "
        f"{statistics.median(c('frames_published'))}; "
        f"binaries {dict(Counter(t['software'] for t in d))}")
    rr = lambda t: t["counters"].get("policy_replies", 0) / max(t["counters"].get("policy_steps", 0), 1)
    for seed, trial in sorted({k[1:] for k in keys}):
        p = [dep[k] for k in keys if k[1:] == (seed, trial)]
        print(f"  pass seed {seed} trial {trial}: {rate(p)[0]}/{len(p)}, replies per step median "
              f"{statistics.median(map(rr, p)):.2f}")
    # In the order they ran (the file's order), 11 trials a block: how the machine's speed moved.
    order = [t for t in load_list(dep_file) if (t["position"], t["seed"], t["trial"]) in det]
    blocks = [f"{statistics.median(map(rr, order[i:i + 11])):.2f}" for i in range(0, len(order), 11)]
    print(f"  replies per step, median per 11 trials in run order: {', '.join(blocks)}")
    lost = [t for t in order if t["in_view"] and t["class"] != "success"
            and det[(t["position"], t["seed"], t["trial"])]["class"] == "success"]
    won = [t for t in order if t["in_view"] and t["class"] == "success"]
    if lost and won:
        print(f"  in view, lost only in real time: {len(lost)} trials at a median {statistics.median(map(rr, lost)):.2f} "
              f"replies per step; successes: {len(won)} at {statistics.median(map(rr, won)):.2f}")
    up = [k for k in keys if dep[k]["class"] == "success" and det[k]["class"] != "success"]
    down = [(k, dep[k]["class"]) for k in keys
            if dep[k]["class"] != "success" and det[k]["class"] == "success"]
    both = [(k, det[k]["class"], dep[k]["class"]) for k in keys
            if dep[k]["class"] != "success" and det[k]["class"] != "success"]
    print(f"  succeed only deployed (grid, seed, trial): {up}")
    print(f"  succeed only deterministic: {down}")
    print(f"  fail in both (deterministic class, deployed class): {both}\n")
