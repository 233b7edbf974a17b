#!/usr/bin/env python3
"""How closely a model's ACT reproduces the demonstrated grasp, open loop (a diagnosis tool).

For every successful episode of the named grid cells in a collection, at the frame where the
expert's gripper command first passes 0.1 (it begins to close on the apple), and 15 and 30
frames before it, the exported pipeline (the graphs ``kubi serve`` runs: predicted gaze, crops,
ACT) is given the recorded frames and state; the chunk entry that falls on the closing frame is
compared with the demonstration. One JSON line per cell: the mean predicted-minus-demonstrated
tool position (cm, world frame) from each of the three starts, and the mean distance.

    models/train/.venv/bin/python docs/results/experiment-cpu/s18-grasp-fit.py MODEL_DIR \
        out/exp16/collect/neck $(seq -s, 0 43) [predicted|recorded] > LINES.jsonl

With ``recorded`` ACT gets the demonstration's gaze labels (crops and state) instead of the gaze
nets' prediction. MODEL_DIR holds the ONNX graphs and manifest.json. ``s18-grasp-fit.py summary
FILE…`` prints the medians over cells that docs/experiment.md quotes (plain python3). It is open
loop: no success rate; it separates
"ACT did not fit the grasp" from "it did and the closed loop drifts".
"""
import json
import sys
from pathlib import Path


BACK = (30, 15, 0)


def model_hash(model: Path) -> str:
    """`kubi eval`'s policy_hash: sha256 over manifest.json, then the graphs in the order
    gaze_coarse, gaze_fine, act, neck (models::manifest::Graphs::list)."""
    import hashlib

    h = hashlib.sha256((model / "manifest.json").read_bytes())
    graphs = json.loads((model / "manifest.json").read_text())["graphs"]
    for name in ("gaze_coarse", "gaze_fine", "act", "neck"):
        if name in graphs:
            h.update((model / graphs[name]["file"]).read_bytes())
    return h.hexdigest()


def main(model: str, collection: str, cells: str, gaze_source: str = "predicted") -> None:
    import numpy as np

    sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "models/train"))
    from kubi_train import data as D
    from kubi_train import pipeline
    from kubi_train.recording import RecordingDataset

    eps = [json.loads(line) for line in open(Path(collection) / "episodes.jsonl")]
    p = pipeline.OrtPipeline(model)
    sha = model_hash(Path(model))
    for g in (int(c) for c in cells.split(",")):
        files = [e["file"] for e in eps if e["grid"] == g and e["outcome"] == "success"]
        if not files:
            continue
        ds = RecordingDataset(files)
        offs = []
        for k in range(len(ds)):
            ep = ds.episode(k)
            grip = np.array([D.arm_chunk(ep, t)[0][0, 9] for t in range(len(ep))])
            closing = np.flatnonzero(grip > 0.1)
            if not closing.size:
                continue
            tc = int(closing[0])
            row = []
            for back in BACK:
                t = max(tc - back, 0)
                left, right = np.asarray(ep.left[t]), np.asarray(ep.right[t])
                neck = ep.neck[t] if "neck" in p.manifest["graphs"] else None
                gaze = ep.gaze[t] if gaze_source == "recorded" else None
                chunk = p.infer(left, right, ep.ee_pose[t], neck, gaze)["arm_chunk"]
                lab, _ = D.arm_chunk(ep, t)
                row.append(chunk[tc - t, :3] - lab[tc - t, :3])
            offs.append(row)
        o = np.array(offs) * 100.0
        print(json.dumps({
            "model_sha256": sha, "gaze": gaze_source, "grid": g, "episodes": len(offs),
            "frames_before": list(BACK),
            "mean_offset_cm": [[round(float(v), 2) for v in o[:, j].mean(0)] for j in range(len(BACK))],
            "mean_distance_cm": [round(float(np.linalg.norm(o[:, j], axis=1).mean()), 2) for j in range(len(BACK))],
        }), flush=True)


def summary(files: list[str]) -> None:
    """The medians over cells of the mean distance (cm) quoted in docs/experiment.md, session 18."""
    import statistics

    far = set(range(32, 40))
    for f in files:
        rows = [json.loads(line) for line in open(f)]
        for name, sel in (("all cells", rows), ("far rows (32-39)", [r for r in rows if r["grid"] in far])):
            med = [statistics.median(r["mean_distance_cm"][j] for r in sel) for j in range(len(BACK))]
            print(f"{Path(f).name}: {name} ({len(sel)}): median distance at the closing frame from "
                  + ", ".join(f"{b} frames before {m:.2f} cm" for b, m in zip(BACK, med)))


if __name__ == "__main__":
    if sys.argv[1:2] == ["summary"]:
        summary(sys.argv[2:])
    else:
        main(*sys.argv[1:5])
