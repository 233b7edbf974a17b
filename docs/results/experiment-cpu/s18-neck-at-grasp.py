#!/usr/bin/env python3
"""The head and the gaze while the arm reaches the apple (3.5–5.0 s into each trial), for
s16_lockstep_neck's failed placements against cpu/neck's runs of the same placements, from the
committed gaze lines (one per policy reply: the neck's pose, the apple's true pixel and the
predicted gaze's error). Run from anywhere: python3 docs/results/experiment-cpu/s18-neck-at-grasp.py
"""
import gzip
import json
import os
import statistics as st

HERE = os.path.dirname(os.path.abspath(__file__))


def load(name):
    out = {}
    with gzip.open(os.path.join(HERE, name), "rt") as f:
        for line in f:
            o = json.loads(line)
            out.setdefault((o["position"], o["seed"], o["trial"]), []).append(o)
    return out


def main():
    s16 = load("s16-lockstep-neck-gaze.jsonl.gz")
    cpu = load("s12-table1-neck-gaze.jsonl.gz")
    with open(os.path.join(HERE, "s16-lockstep-neck-trials.jsonl")) as f:
        failed = [(t["position"], t["seed"], t["trial"]) for t in map(json.loads, f) if t["class"] != "success"]
    print("placement       model              neck yaw, pitch (rad)  apple px (left)  gaze err px")
    for k in failed:
        for name, lines in (("s16_lockstep_neck", s16), ("cpu/neck", cpu)):
            sel = [o for o in lines.get(k, []) if 3.5 <= o["t"] <= 5.0]
            if not sel:
                print(f"{str(k):15} {name:18} no lines in 3.5-5.0 s")
                continue
            yaw = st.median(o["neck"][0] for o in sel)
            pitch = st.median(o["neck"][1] for o in sel)
            gx = st.median(o["true_left"][0] for o in sel)
            gy = st.median(o["true_left"][1] for o in sel)
            err = st.median(o["err_px"] for o in sel)
            print(f"{str(k):15} {name:18} {yaw:+.3f}, {pitch:.3f}          {gx:4.0f}, {gy:4.0f}       {err:.2f}")


if __name__ == "__main__":
    main()
