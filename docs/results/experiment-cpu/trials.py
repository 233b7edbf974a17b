"""Shared by the session scripts beside it (s14-table1-k6.py, s15-deployed.py): reading a
committed per-trial file (one JSON line per `kubi eval` trial, docs/evaluation.md) and
counting successes."""

import json
import os

HERE = os.path.dirname(os.path.abspath(__file__))


def load(name):
    """The trials of file `name` beside this script, by placement (grid, seed, trial)."""
    with open(os.path.join(HERE, name)) as f:
        return {(t["position"], t["seed"], t["trial"]): t for t in map(json.loads, filter(str.strip, f))}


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
