#!/usr/bin/env python3
"""Where the tool was, against the apple, when a failed trial's gripper began to close.

Reads an eval folder's failed-trial recordings (``kubi eval --out DIR`` keeps the MCAP of every
failure under ``DIR/recordings``) and writes one JSON line per failure: the tool's offset from
the apple's start (world frame, m) at its closest approach and at the first state with the
gripper past 0.1 (0 open, 1 fully closed with nothing held; ~0.35 closed on the apple).

    models/train/.venv/bin/python docs/results/experiment-cpu/s18-miss-vectors.py \
        out/exp16/eval/neck/deterministic > docs/results/experiment-cpu/s18-s16-neck-miss-vectors.jsonl

The recordings are not committed (12 MB each); the lines they gave are.
"""
import json
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader


def main(folder: str) -> None:
    d = Path(folder)
    for line in (d / "trials.jsonl").read_text().splitlines():
        t = json.loads(line)
        if t["class"] == "success" or not t.get("recording"):
            continue
        states = []
        with open(d / t["recording"], "rb") as f:
            for _, _, m in make_reader(f).iter_messages(topics=["/state"]):
                o = json.loads(m.data)
                states.append((o["stamp_ns"], o["ee_pose"]))
        p = np.array([s[1] for s in states])
        t0 = states[0][0]
        apple = np.array(t["apple_start"][:3])
        dist = np.linalg.norm(p[:, :3] - apple, axis=1)
        i = int(dist.argmin())
        closing = np.flatnonzero(p[:, 9] > 0.1)
        c = int(closing[0]) if closing.size else None
        print(json.dumps({
            "position": t["position"], "seed": t["seed"], "trial": t["trial"], "class": t["class"],
            "policy_hash": t["policy_hash"], "apple_start": t["apple_start"][:3],
            "closest_m": round(float(dist[i]), 4),
            "offset_at_closest_m": [round(float(v), 4) for v in p[i, :3] - apple],
            "closing_t_s": None if c is None else round((states[c][0] - t0) / 1e9, 3),
            "offset_at_closing_m": None if c is None else [round(float(v), 4) for v in p[c, :3] - apple],
        }))


if __name__ == "__main__":
    main(sys.argv[1])
