"""The inference pipeline on Python onnxruntime: the reference the Rust ``Pipeline`` must match.

Same steps as ``models/src/pipeline.rs``: per eye, coarse gaze on the full image → argmax patch
(first maximum on ties) → fine gaze on the crop at that patch → Eq. 1–2 (``geometry.eq1_2``);
then the state ``arm ++ gaze ++ neck``, the foveal crops at the gaze, ACT, and the neck graph.

``python -m kubi_train.pipeline DIR --bench N [--threads T]`` times it and prints JSON (used by
``cargo bench -p kubi-models --bench pipeline``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from . import geometry
from .contract import GRID, crop_for_width


def test_image(width: int, height: int, eye: int) -> np.ndarray:
    """The deterministic test image both languages build (``models/src/testimage.rs``)."""
    y, x = np.mgrid[0:height, 0:width].astype(np.int64)
    c = np.arange(3, dtype=np.int64)[None, None, :]
    v = (x[..., None] * 7 + y[..., None] * 13 + c * 61 + eye * 101 + (x * y)[..., None] % 29) % 256
    return v.astype(np.uint8)


class OrtPipeline:
    def __init__(self, model_dir: str | Path, threads: int | None = None):
        import onnxruntime as ort

        self.dir = Path(model_dir)
        self.manifest = json.loads((self.dir / "manifest.json").read_text())
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
        self.sessions = {
            name: ort.InferenceSession(str(self.dir / spec["file"]), opts, providers=["CPUExecutionProvider"])
            for name, spec in self.manifest["graphs"].items()
        }
        self.width = self.manifest["image"]["width"]
        self.height = self.manifest["image"]["height"]
        self.crop = self.manifest["crop"]
        if self.crop != crop_for_width(self.width):
            raise ValueError(f"{self.dir}: manifest crop {self.crop}, but width {self.width} takes "
                             f"{crop_for_width(self.width)} (re-export with this kubi_train)")

    def run(self, name: str, *inputs: np.ndarray) -> np.ndarray:
        spec = self.manifest["graphs"][name]
        feeds = {i["name"]: x for i, x in zip(spec["inputs"], inputs)}
        return self.sessions[name].run(None, feeds)[0]

    def gaze_eye(self, image: np.ndarray) -> dict:
        w, h, c = self.width, self.height, self.crop
        logits = self.run("gaze_coarse", image[None])[0]
        k = int(np.argmax(logits))
        i, j = k % GRID, k // GRID
        x0, y0 = geometry.patch_crop_origin(i, j, w, h, c)
        xy = self.run("gaze_fine", geometry.crop(image, x0, y0, c)[None])[0]
        gx, gy = geometry.eq1_2(i, j, float(xy[0]), float(xy[1]), w, h, c)
        return {"logits": logits, "patch": k, "crop_origin": [x0, y0], "fine_xy": xy, "gaze": [gx, gy]}

    def infer(self, left: np.ndarray, right: np.ndarray, arm: np.ndarray, neck: np.ndarray | None,
              gaze: np.ndarray | None = None) -> dict:
        """The whole pipeline on one observation. ``gaze`` (left x, y, right x, y px), when given,
        replaces the gaze nets' prediction in the crops, ACT's state and the neck's input (a
        diagnosis: ACT without the gaze error); ``eyes`` still holds what the gaze nets saw."""
        eyes = {"left": self.gaze_eye(left), "right": self.gaze_eye(right)}
        if gaze is None:
            gaze = np.asarray(eyes["left"]["gaze"] + eyes["right"]["gaze"], dtype=np.float32)
        else:
            gaze = np.asarray(gaze, dtype=np.float32)
        with_neck = "neck" in self.manifest["graphs"]
        parts = [np.asarray(arm, np.float32), gaze] + ([np.asarray(neck, np.float32)] if with_neck else [])
        state = np.concatenate(parts)
        fov_l, org_l = geometry.foveal_crop(left, float(gaze[0]), float(gaze[1]), self.crop)
        fov_r, org_r = geometry.foveal_crop(right, float(gaze[2]), float(gaze[3]), self.crop)
        eyes["left"]["fov_origin"] = list(org_l)
        eyes["right"]["fov_origin"] = list(org_r)
        arm_chunk = self.run("act", fov_l[None], fov_r[None], state[None])[0]
        neck_chunk = None
        if with_neck:
            # Contract 4: a neck graph with a third input takes the predicted gaze.
            extra = (gaze[None],) if neck_takes_gaze(self.manifest) else ()
            neck_chunk = self.run("neck", left[None], right[None], *extra)[0]
        return {"eyes": eyes, "gaze": gaze, "state": state, "arm_chunk": arm_chunk, "neck_chunk": neck_chunk}


def neck_takes_gaze(manifest: dict) -> bool:
    """The neck graph has contract 4's third input, the gaze (``Manifest::neck_inputs`` in Rust)."""
    neck = manifest["graphs"].get("neck")
    return neck is not None and [t["name"] for t in neck["inputs"]][2:] == ["gaze"]


def _bench(p: OrtPipeline, iters: int, warmup: int) -> dict:
    left, right = test_image(p.width, p.height, 0), test_image(p.width, p.height, 1)
    arm = np.array([0.4, -0.2, 0.3, 1, 0, 0, 0, -1, 0, 0], np.float32)
    neck = np.array([0.1, 0.3], np.float32)
    for _ in range(warmup):
        p.infer(left, right, arm, neck)
    times = []
    per_graph: dict[str, list[float]] = {}
    for _ in range(iters):
        t0 = time.perf_counter()
        p.infer(left, right, arm, neck)
        times.append(time.perf_counter() - t0)
    # Per-graph medians, one call each per iteration (the pipeline calls the gaze graphs twice).
    c = p.crop
    feeds = {
        "gaze_coarse": (left[None],),
        "gaze_fine": (np.ascontiguousarray(left[None, :c, :c]),),
        "act": (np.ascontiguousarray(left[None, :c, :c]), np.ascontiguousarray(right[None, :c, :c]),
                np.zeros((1, len(p.manifest["state"])), np.float32)),
        "neck": (left[None], right[None]) + ((np.zeros((1, 4), np.float32),) if neck_takes_gaze(p.manifest) else ()),
    }
    for name in p.manifest["graphs"]:
        ts = []
        for _ in range(max(3, iters // 2)):
            t0 = time.perf_counter()
            p.run(name, *feeds[name])
            ts.append(time.perf_counter() - t0)
        per_graph[name] = ts
    med = lambda xs: float(np.median(xs)) * 1e3  # noqa: E731
    return {
        "iters": iters,
        "pipeline_median_ms": med(times),
        "pipeline_min_ms": float(np.min(times)) * 1e3,
        "graph_median_ms": {k: med(v) for k, v in per_graph.items()},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model_dir")
    ap.add_argument("--bench", type=int, default=10, metavar="N", help="timed iterations")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=None, help="onnxruntime intra-op threads")
    args = ap.parse_args(argv)
    p = OrtPipeline(args.model_dir, args.threads)
    print(json.dumps(_bench(p, args.bench, args.warmup)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
