"""The experiment's report (issue #12): Table I, Fig. 5's heatmaps, Fig. 6's gaze error against
eccentricity, the failure classes and the training curves, from what the stages wrote.

``python -m kubi_train.report DIR`` reads, under the experiment folder ``DIR``:

- ``eval/<row>/<mode>/trials.jsonl``: one JSON object per trial, as ``kubi eval --out`` writes
  them (``position``, ``row``, ``column``, ``seed``, ``trial``, ``apple_start``, ``in_view``,
  ``outcome``, ``class``, ``policy_hash``, …); ``<row>`` is ``no_neck``, ``neck`` or ``expert``,
  ``<mode>`` ``deterministic`` or ``deployed``;
- ``eval/<row>/<mode>/gaze.jsonl`` (optional): per policy reply, ``ecc_deg`` (the apple's angle
  off the optical axis at capture) and ``err_px`` (predicted against true gaze, left eye);
- ``train/<variant>/metrics.json``: the trainer's log (loss per logged step) and test metrics;
- ``collect/<variant>/episodes.jsonl`` (optional): each collected episode's seed, outcome, frames,
  sim and wall seconds;
- ``stages.json`` (optional): what produced each stage (command, seeds, versions, wall time).

and writes ``DIR/report.md``, ``DIR/report.json``, ``DIR/fig5_heatmaps.png``,
``DIR/fig6_gaze_error.png`` (when gaze data exist) and ``DIR/training_curves.png``. Pure
reading and drawing (numpy + Pillow): it runs nothing and decides no outcome — every number comes
from the files.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

ROWS = ("no_neck", "neck", "expert")
LABEL = {"no_neck": "without neck", "neck": "with neck", "expert": "scripted expert"}
MODES = ("deterministic", "deployed")
#: The paper's Table I (176 trials per model: 152 in view, 24 out of view).
PAPER = {
    "neck": {"total": (164, 176), "in_view": (143, 152), "out_of_view": (21, 24)},
    "no_neck": {"total": (135, 176), "in_view": (132, 152), "out_of_view": (3, 24)},
}
#: Issue #12's targets on the 176 trials: (row, measure, "min" or "max", fraction).
TARGETS = (
    ("neck", "total", "min", 0.95),
    ("neck", "out_of_view", "min", 0.90),
    ("no_neck", "in_view", "min", 0.85),
    ("no_neck", "out_of_view", "max", 0.25),
)
#: Trials in a whole row (44 positions × 2 seeds × 2 trials); a target judged on fewer is said
#: to be so.
PROTOCOL_TRIALS = 176
MEASURE = {"total": "total", "in_view": "in view", "out_of_view": "out of view"}
CLASSES = ("success", "safety_hold", "never_reached", "grasp_missed", "dropped", "off_plate", "timeout")


def read_jsonl(path: Path) -> list[dict]:
    """Every complete JSON line (a torn last line, from a run killed mid-write, is skipped)."""
    out = []
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def success(t: dict) -> bool:
    return t.get("class") == "success" or t.get("outcome") == "success"


def rest_view(t: dict) -> str | None:
    """"in", "partly" or "wholly" out of the rest-pose camera's view, from the trial's
    `rest_visibility` (one entry per eye); None for a trial file that does not record it."""
    vis = t.get("rest_visibility") or []
    if t.get("in_view"):
        return "in"
    if not vis:
        return None
    return "wholly" if all(v == "outside" for v in vis) else "partly"


def tally(trials: list[dict]) -> dict:
    def st(ts):
        return [sum(success(t) for t in ts), len(ts)]

    classes = {c: 0 for c in CLASSES}
    for t in trials:
        classes[t.get("class", "unknown")] = classes.get(t.get("class", "unknown"), 0) + 1
    return {
        "total": st(trials),
        "in_view": st([t for t in trials if t.get("in_view")]),
        "out_of_view": st([t for t in trials if not t.get("in_view")]),
        "partly_out": st([t for t in trials if rest_view(t) == "partly"]),
        "wholly_out": st([t for t in trials if rest_view(t) == "wholly"]),
        "classes": classes,
        "policy_hashes": sorted({t.get("policy_hash", "") for t in trials}),
        "seeds": sorted({t.get("seed") for t in trials if t.get("seed") is not None}),
    }


def real_time(trials: list[dict]) -> dict | None:
    """The deployed mode's real-time figures over `trials` (from each trial's `counters`): how
    many camera frames the robot published and what share of its policy steps got a reply. A
    deployed row's outcome depends on them (a busier machine answers fewer observations), so
    they are reported beside it. None when no trial has counters."""
    cs = [t["counters"] for t in trials if t.get("counters")]
    if not cs:
        return None
    answered = [c.get("policy_replies", 0) / max(c.get("policy_steps", 0), 1) for c in cs]
    frames = [c.get("frames_published", 0) for c in cs]
    return {
        "trials": len(cs),
        "replies_per_step_median": float(np.median(answered)),
        "replies_per_step_min": float(min(answered)),
        "frames_per_trial_median": float(np.median(frames)),
        "frames_per_trial_min": int(min(frames)),
        "overruns": int(sum(c.get("overruns", 0) for c in cs)),
        "stalls": int(sum(c.get("policy_stalls", 0) for c in cs)),
        "gaps": int(sum(c.get("policy_gaps", 0) for c in cs)),
        "query_errors": int(sum(c.get("policy_errors", 0) for c in cs)),
    }


def frac(sn) -> str:
    s, n = sn
    return f"{s}/{n} ({100.0 * s / n:.1f} %)" if n else "–"


def targets(table: dict) -> list[dict]:
    """Each of issue #12's targets against each mode's measured row: met or missed, and on how
    many of the protocol's trials (`whole`: all of them; a row still running is judged so far)."""
    out = []
    for row, measure, kind, bound in TARGETS:
        for mode in MODES:
            t = table.get(f"{row}/{mode}")
            if not t or not t[measure][1]:
                continue
            s, n = t[measure]
            rate = s / n
            out.append({"row": row, "mode": mode, "measure": measure, "kind": kind, "bound": bound,
                        "measured": [s, n], "met": rate >= bound if kind == "min" else rate <= bound,
                        "trials": t["total"][1], "whole": t["total"][1] >= PROTOCOL_TRIALS})
    return out


def heatmap(trials: list[dict]) -> dict[tuple[int, int], list[int]]:
    cells: dict[tuple[int, int], list[int]] = {}
    for t in trials:
        key = (int(t["row"]), int(t["column"]))
        c = cells.setdefault(key, [0, 0])
        c[0] += int(success(t))
        c[1] += 1
    return cells


def cell_xy(trials: list[dict]) -> dict[tuple[int, int], tuple[float, float]]:
    acc: dict[tuple[int, int], list] = {}
    for t in trials:
        a = t.get("apple_start")
        if a:
            acc.setdefault((int(t["row"]), int(t["column"])), []).append(a[:2])
    return {k: tuple(np.mean(v, axis=0)) for k, v in acc.items()}


def draw_heatmaps(panels: list[tuple[str, list[dict]]], path: Path) -> None:
    """Successes per cell, the desk as the robot's head sees it: far edge (large x) at the top,
    the robot's left (larger y) on the left."""
    cell = 56
    pad = 24
    allt = [t for _, ts in panels for t in ts]
    xy = cell_xy(allt)
    if not xy:
        return
    rows = sorted({k[0] for k in xy})
    cols = sorted({k[1] for k in xy})
    # Screen order from the cells' world positions.
    row_x = {r: np.mean([xy[k][0] for k in xy if k[0] == r]) for r in rows}
    col_y = {c: np.mean([xy[k][1] for k in xy if k[1] == c]) for c in cols}
    rows_s = sorted(rows, key=lambda r: -row_x[r])
    cols_s = sorted(cols, key=lambda c: -col_y[c])
    pw = len(cols_s) * cell + 2 * pad
    ph = len(rows_s) * cell + 2 * pad + 16
    img = Image.new("RGB", (pw * len(panels), ph), "white")
    d = ImageDraw.Draw(img)
    for p, (title, ts) in enumerate(panels):
        hm = heatmap(ts)
        ox = p * pw + pad
        tot = sum(v[0] for v in hm.values()), sum(v[1] for v in hm.values())
        d.text((ox, 4), f"{title}: {tot[0]}/{tot[1]}", fill="black")
        for i, r in enumerate(rows_s):
            for j, c in enumerate(cols_s):
                x0, y0 = ox + j * cell, pad + 8 + i * cell
                v = hm.get((r, c))
                if v is None or v[1] == 0:
                    d.rectangle([x0, y0, x0 + cell - 2, y0 + cell - 2], outline="#bbbbbb")
                    continue
                f = v[0] / v[1]
                colour = (int(220 * (1 - f) + 30), int(200 * f + 30), 60)
                d.rectangle([x0, y0, x0 + cell - 2, y0 + cell - 2], fill=colour)
                d.text((x0 + 14, y0 + 20), f"{v[0]}/{v[1]}", fill="white")
    img.save(path)


def plot(series: list[tuple[str, np.ndarray, np.ndarray, str]], path: Path, title: str, xlabel: str,
         ylabel: str, log_y: bool = False) -> None:
    """A line chart of (label, x, y, colour) series with axes and tick labels."""
    w, h, m = 720, 420, 60
    img = Image.new("RGB", (w, h), "white")
    d = ImageDraw.Draw(img)
    xs = np.concatenate([s[1] for s in series]) if series else np.array([0.0, 1.0])
    ys = np.concatenate([s[2] for s in series]) if series else np.array([0.0, 1.0])
    ys = ys[np.isfinite(ys)]
    if log_y:
        ys = ys[ys > 0]
    if len(xs) == 0 or len(ys) == 0:
        return
    fy = (lambda v: np.log10(np.maximum(v, 1e-12))) if log_y else (lambda v: v)
    x0, x1 = float(xs.min()), float(xs.max()) or 1.0
    y0, y1 = float(fy(ys).min()), float(fy(ys).max())
    if x1 == x0:
        x1 = x0 + 1
    if y1 == y0:
        y1 = y0 + 1

    def px(x, y):
        return m + (x - x0) / (x1 - x0) * (w - 2 * m), h - m - (fy(y) - y0) / (y1 - y0) * (h - 2 * m)

    d.rectangle([m, m, w - m, h - m], outline="black")
    d.text((m, 10), title, fill="black")
    d.text((w // 2 - 40, h - 20), xlabel, fill="black")
    d.text((4, m - 20), ylabel, fill="black")
    for k in range(5):
        xv = x0 + (x1 - x0) * k / 4
        d.text((m + (w - 2 * m) * k / 4 - 10, h - m + 5), f"{xv:.3g}", fill="black")
        yv = y0 + (y1 - y0) * k / 4
        d.text((4, h - m - (h - 2 * m) * k / 4 - 6), f"{(10 ** yv) if log_y else yv:.3g}", fill="black")
    for i, (label, x, y, colour) in enumerate(series):
        pts = [px(a, b) for a, b in zip(x, y) if math.isfinite(b) and (b > 0 or not log_y)]
        if len(pts) > 1:
            d.line(pts, fill=colour, width=2)
        elif pts:
            d.ellipse([pts[0][0] - 3, pts[0][1] - 3, pts[0][0] + 3, pts[0][1] + 3], fill=colour)
        d.text((w - m - 170, m + 8 + 14 * i), label, fill=colour)
    img.save(path)


COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf", "#7f7f7f"]


def in_image(s: dict) -> bool:
    """The apple's true gaze point (left eye) lies inside the image. Lines without the image
    size or the true point are kept (older files)."""
    t, w, h = s.get("true_left"), s.get("width"), s.get("height")
    if t is None or w is None or h is None:
        return True
    return 0.0 <= t[0] < w and 0.0 <= t[1] < h


def gaze_by_eccentricity(samples: list[dict], bins: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median error per eccentricity bin over the lines whose apple is inside the image (an
    apple the camera does not see has no gaze to predict; those lines are counted apart)."""
    samples = [s for s in samples if in_image(s)]
    ecc = np.array([s["ecc_deg"] for s in samples], dtype=float)
    err = np.array([s["err_px"] for s in samples], dtype=float)
    centres, med, count = [], [], []
    for a, b in zip(bins[:-1], bins[1:]):
        sel = (ecc >= a) & (ecc < b) & np.isfinite(err)
        centres.append(0.5 * (a + b))
        med.append(float(np.median(err[sel])) if sel.any() else float("nan"))
        count.append(int(sel.sum()))
    return np.array(centres), np.array(med), np.array(count)


def collection_summary(episodes: list[dict]) -> dict:
    """A collection's own account (``DIR/collect/<v>/episodes.jsonl``, one line per recorded
    episode): stages.json times only the run of a stage, and a collection resumed by a later
    run shows there as the seconds that run took."""
    # One line per index (the last, should a resumed run have written one twice).
    episodes = list({e.get("index", i): e for i, e in enumerate(episodes)}.values())

    def total(key: str) -> float:
        return round(sum(float(e.get(key) or 0.0) for e in episodes), 1)

    return {
        "episodes": len(episodes),
        "expert_successes": sum(e.get("outcome") == "success" for e in episodes),
        "frames": sum(int(e.get("frames") or 0) for e in episodes),
        "sim_s": total("seconds"),
        "episode_wall_s": total("wall_seconds"),
        "wholly_out_of_view_at_rest": sum(bool(e.get("out_of_view_at_rest")) for e in episodes),
        "lockstep": sorted({str(e.get("lockstep")) for e in episodes}),
        "seeds": sorted({e.get("seed") for e in episodes if e.get("seed") is not None}),
        "software": {v: sum(e.get("software") == v for e in episodes)
                     for v in sorted({str(e.get("software")) for e in episodes})},
    }


def build(exp: Path) -> dict:
    report: dict = {"experiment": str(exp), "table": {}, "heatmaps": {}, "gaze": {}, "training": {}}
    stages = exp / "stages.json"
    if stages.exists():
        report["stages"] = json.loads(stages.read_text())
    trials: dict[tuple[str, str], list[dict]] = {}
    for row in ROWS:
        for mode in MODES:
            ts = read_jsonl(exp / "eval" / row / mode / "trials.jsonl")
            if ts:
                trials[(row, mode)] = ts
                report["table"][f"{row}/{mode}"] = tally(ts)
                if mode == "deployed" and (rt := real_time(ts)):
                    report.setdefault("real_time", {})[f"{row}/{mode}"] = rt
                report["heatmaps"][f"{row}/{mode}"] = {f"{r},{c}": v for (r, c), v in sorted(heatmap(ts).items())}
            g = read_jsonl(exp / "eval" / row / mode / "gaze.jsonl")
            if g:
                c, med, n = gaze_by_eccentricity(g, np.arange(0, 65, 5.0))
                report["gaze"][f"{row}/{mode}"] = {"ecc_deg": c.tolist(), "median_err_px": med.tolist(), "n": n.tolist(),
                                                   "outside_image": sum(not in_image(x) for x in g)}
    for variant in ("neck", "no_neck"):
        eps = read_jsonl(exp / "collect" / variant / "episodes.jsonl")
        if eps:
            report.setdefault("collection", {})[variant] = collection_summary(eps)
    for variant in ("neck", "no_neck"):
        mf = exp / "train" / variant / "metrics.json"
        if mf.exists():
            m = json.loads(mf.read_text())
            report["training"][variant] = {"test": m.get("test", {}), "steps": m.get("args", {}).get("steps"),
                                           "train_seconds": m.get("train_seconds"), "log": m.get("log", [])}
    report["targets"] = targets(report["table"])
    return report | {"_trials": trials}


def write(exp: Path) -> Path:
    rep = build(exp)
    trials = rep.pop("_trials")
    lines = ["# kubi: the paper's experiment in the simulator (issue #12)", ""]
    lines.append(f"From `{exp}` by `python -m kubi_train.report`. Every number below is read from the "
                 "per-trial files beside it (`eval/<row>/<mode>/trials.jsonl`), which carry each trial's seed, "
                 "position and the model's hash.")
    lines.append("")
    lines.append("## Table I: successes / trials")
    lines.append("")
    lines.append("| condition | mode | total | in view | out of view | partly out | wholly out | paper total | "
                 "paper out of view |")
    lines.append("|---|---|---|---|---|---|---|---|---|")
    for row in ROWS:
        for mode in MODES:
            t = rep["table"].get(f"{row}/{mode}")
            if not t:
                continue
            p = PAPER.get(row)
            lines.append(f"| {LABEL[row]} | {mode} | {frac(t['total'])} | {frac(t['in_view'])} | "
                         f"{frac(t['out_of_view'])} | {frac(t['partly_out'])} | {frac(t['wholly_out'])} | "
                         f"{frac(p['total']) if p else '–'} | "
                         f"{frac(p['out_of_view']) if p else '–'} |")
    lines.append("")
    lines.append("Out of view, as the paper defines it: the apple partly or completely outside the view (its "
                 "Sec. IV), here judged from the rest-pose camera's two eyes; *partly out* and *wholly out* split "
                 "that column (the paper does not split its 24 out-of-view trials).")
    lines.append("")
    if rep["targets"]:
        lines += ["## Targets (issue #12)", "", "| condition | mode | target | measured | |", "|---|---|---|---|---|"]
        for g in rep["targets"]:
            sign = "≥" if g["kind"] == "min" else "≤"
            verdict = "met" if g["met"] else "missed"
            if not g["whole"]:
                verdict += f", on {g['trials']} of the protocol's {PROTOCOL_TRIALS} trials"
            lines.append(f"| {LABEL[g['row']]} | {g['mode']} | {MEASURE[g['measure']]} {sign} "
                         f"{100 * g['bound']:.0f} % | {frac(g['measured'])} | {verdict} |")
        lines.append("")
    if rep.get("real_time"):
        lines += ["## The deployed mode in real time", "",
                  "| condition | trials | replies per policy step, median (min) | camera frames per trial, "
                  "median (min) | control overruns | stalls | gaps | query errors |",
                  "|---|---|---|---|---|---|---|---|"]
        for key, rt in rep["real_time"].items():
            row, _ = key.split("/")
            lines.append(f"| {LABEL[row]} | {rt['trials']} | {rt['replies_per_step_median']:.2f} "
                         f"({rt['replies_per_step_min']:.2f}) | {rt['frames_per_trial_median']:.0f} "
                         f"({rt['frames_per_trial_min']}) | {rt['overruns']} | {rt['stalls']} | {rt['gaps']} | "
                         f"{rt['query_errors']} |")
        lines += ["", "The camera runs at 30 Hz when the machine keeps up (750 frames in a 25 s trial); a reply "
                  "per policy step of 1 means every frame was answered. Both fall when the machine is busy, "
                  "and the deployed rows' outcomes with them: compare deployed rows only at similar figures.", ""]
    lines.append("## Failure classes (from the simulator's ground truth)")
    lines.append("")
    lines.append("| condition | mode | " + " | ".join(CLASSES) + " |")
    lines.append("|---|---|" + "---|" * len(CLASSES))
    for key, t in rep["table"].items():
        row, mode = key.split("/")
        lines.append(f"| {LABEL[row]} | {mode} | " + " | ".join(str(t["classes"].get(c, 0)) for c in CLASSES) + " |")
    lines.append("")
    lines.append("Models evaluated (sha256 of manifest + graphs): " + "; ".join(
        f"{k}: {', '.join(h[:12] for h in v['policy_hashes'])}" for k, v in rep["table"].items()))
    lines.append("")
    panels = [(f"{LABEL[r]} ({m})", trials[(r, m)]) for r in ("no_neck", "neck") for m in MODES if (r, m) in trials]
    if panels:
        draw_heatmaps(panels, exp / "fig5_heatmaps.png")
        lines += ["## Fig. 5: successes per cell", "", "![heatmaps](fig5_heatmaps.png)", "",
                  "The desk as the robot's head sees it: far edge at the top, the robot's left on the left."]
        lines.append("")
    if rep["gaze"]:
        series = []
        for i, (k, g) in enumerate(rep["gaze"].items()):
            series.append((k, np.array(g["ecc_deg"]), np.array(g["median_err_px"]), COLOURS[i % len(COLOURS)]))
        plot(series, exp / "fig6_gaze_error.png", "predicted-gaze error against the apple's eccentricity",
             "eccentricity at capture (deg)", "median error (px)")
        lines += ["## Fig. 6: predicted-gaze error against eccentricity", "", "![gaze](fig6_gaze_error.png)", ""]
        lines.append("| condition | " + " | ".join(f"{c:.0f}°" for c in next(iter(rep["gaze"].values()))["ecc_deg"]) + " |")
        lines.append("|---|" + "---|" * len(next(iter(rep["gaze"].values()))["ecc_deg"]))
        for k, g in rep["gaze"].items():
            lines.append(f"| {k} | " + " | ".join("–" if not math.isfinite(v) else f"{v:.1f} ({n})"
                                                 for v, n in zip(g["median_err_px"], g["n"])) + " |")
        lines.append("")
        lines.append("Median error (px, left eye) per 5° bin of the apple's angle off the optical axis at "
                     "capture, with the number of policy replies in brackets; replies whose apple lay outside "
                     "the image are left out (" + "; ".join(f"{k}: {g['outside_image']}" for k, g in rep["gaze"].items())
                     + ").")
        lines.append("")
    if rep["training"]:
        series = []
        i = 0
        for variant, tr in rep["training"].items():
            log = tr["log"]
            for net in ("coarse", "fine", "act", "neck"):
                pts = [(r["step"], r[net]) for r in log if net in r]
                if pts:
                    x, y = np.array(pts, dtype=float).T
                    series.append((f"{variant}/{net}", x, y, COLOURS[i % len(COLOURS)]))
                    i += 1
        plot(series, exp / "training_curves.png", "training loss per step", "step", "loss", log_y=True)
        lines += ["## Training", "", "![curves](training_curves.png)", "",
                  "| variant | steps | train s | test metrics |", "|---|---|---|---|"]
        for variant, tr in rep["training"].items():
            test = ", ".join(f"{k} {v:.4g}" for k, v in tr["test"].items())
            lines.append(f"| {variant} | {tr['steps']} | {tr['train_seconds']} | {test} |")
        lines.append("")
    if rep.get("collection"):
        lines += ["## Collections (the scripted expert)", "",
                  "| variant | episodes | expert successes | frames | sim min | episode wall min | wholly out of view at rest | seeds | lockstep |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for variant, c in rep["collection"].items():
            lines.append(f"| {variant} | {c['episodes']} | {c['expert_successes']} | {c['frames']} | "
                         f"{c['sim_s'] / 60:.1f} | {c['episode_wall_s'] / 60:.1f} | {c['wholly_out_of_view_at_rest']} | "
                         f"{', '.join(map(str, c['seeds']))} | {', '.join(c['lockstep'])} |")
        lines.append("")
    if "stages" in rep:
        lines += ["## Stages", "", "| stage | wall s | command |", "|---|---|---|"]
        for name, st in rep["stages"].items():
            lines.append(f"| {name} | {st.get('wall_s', '–')} | `{st.get('command', '')}` |")
        lines.append("")
    for r in rep.get("training", {}).values():
        r.pop("log", None)
    (exp / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    out = exp / "report.md"
    out.write_text("\n".join(lines) + "\n")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m kubi_train.report", description=__doc__.splitlines()[0])
    ap.add_argument("exp", help="the experiment folder (kubi experiment --out DIR)")
    a = ap.parse_args(argv)
    print(f"report: wrote {write(Path(a.exp))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
