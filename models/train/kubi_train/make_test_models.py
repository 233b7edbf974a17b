"""Random-weight exported models + reference outputs, for the Rust tests and benches.

``python -m kubi_train.make_test_models OUT`` writes ``OUT/neck/`` and ``OUT/no_neck/``, each with
the small networks' ONNX graphs (``tiny_vit`` / ``tiny_cnn`` backbones, 320×240 images, so
56×56 crops: ``contract.crop_for_width(320)``), a
``manifest.json`` and a ``reference.json``: the inputs (deterministic test images, see
``pipeline.test_image``, and a fixed state) and every intermediate and final output of the
Python onnxruntime pipeline, so Rust checks parity without Python at test time. Seeded: the
same command gives the same weights. ``--full`` writes the full-size architectures (ResNet18,
ViT-S/14, ACT's default sizes; 1280×720, crop 224) for benchmarks instead (~240 MB; not committed).

The committed copy lives in ``models/testdata/``; regenerate it with
``models/train/.venv/bin/python -m kubi_train.make_test_models models/testdata``
(run from ``models/train``, or with ``PYTHONPATH=models/train``) after changing a network or
the contract, and commit the result.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from . import nets as nets_mod
from .contract import ARM_DIM, crop_for_width, state_dim
from .export import export_all
from .pipeline import OrtPipeline, test_image

REFERENCE_ARM = [0.42, -0.18, 0.31, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.25]
REFERENCE_NECK = [0.15, 0.4]


def set_statistics(n: nets_mod.Nets, width: int, height: int) -> None:
    """Non-trivial standardisation buffers, so the tests exercise the in-graph normalisation."""
    s = state_dim(n.neck is not None)
    mean = np.zeros(s, np.float32)
    std = np.ones(s, np.float32)
    mean[:3], std[:3] = [0.45, -0.15, 0.2], [0.1, 0.1, 0.1]
    mean[10:14] = [width / 2, height / 2] * 2
    std[10:14] = [width / 4, height / 4] * 2
    if n.neck is not None:
        mean[14:], std[14:] = [0.0, 0.4], [0.4, 0.3]
        n.neck.out.set([0.0, 0.01], [0.02, 0.02])
        if n.neck.gaze_std is not None:
            n.neck.gaze_std.set(mean[10:14], std[10:14])
    n.act.state_std.set(mean, std)
    n.act.action_std.set(list(mean[:ARM_DIM]), list(std[:ARM_DIM]))


def reference(model_dir: Path, width: int, height: int) -> dict:
    p = OrtPipeline(model_dir)
    left, right = test_image(width, height, 0), test_image(width, height, 1)
    with_neck = "neck" in p.manifest["graphs"]
    neck = REFERENCE_NECK if with_neck else None
    r = p.infer(left, right, np.asarray(REFERENCE_ARM, np.float32), None if neck is None else np.asarray(neck))

    def eye(e):
        return {
            "logits": [float(v) for v in e["logits"]],
            "patch": e["patch"],
            "crop_origin": e["crop_origin"],
            "fine_xy": [float(v) for v in e["fine_xy"]],
            "gaze": [float(v) for v in e["gaze"]],
            "fov_origin": e["fov_origin"],
        }

    return {
        "about": "inputs and Python onnxruntime outputs of kubi_train.pipeline; see make_test_models.py",
        "image": "pipeline.test_image(width, height, eye): (7x + 13y + 61c + 101eye + (x*y) % 29) % 256",
        "width": width,
        "height": height,
        "arm_state": REFERENCE_ARM,
        "neck": neck,
        "left": eye(r["eyes"]["left"]),
        "right": eye(r["eyes"]["right"]),
        "state": [float(v) for v in r["state"]],
        "arm_chunk": r["arm_chunk"].tolist(),
        "neck_chunk": None if r["neck_chunk"] is None else r["neck_chunk"].tolist(),
    }


def write(out: Path, full: bool, width: int, height: int, seed: int, quiet: bool = False) -> None:
    for with_neck in (True, False):
        torch.manual_seed(seed)
        cfg = nets_mod.NetsConfig.full(with_neck) if full else nets_mod.NetsConfig.small(with_neck)
        # The small test models' neck takes the gaze (contract 4, as the cpu profile's does), so
        # the Rust tests run that input; the full-size one is the paper's, images only.
        cfg.neck_gaze = with_neck and not full
        n = nets_mod.build(cfg, crop_for_width(width))
        set_statistics(n, width, height)
        d = out / ("neck" if with_neck else "no_neck")
        info = {"purpose": "random weights for tests/benchmarks", "seed": seed}
        export_all(n, d, width, height, info=info, seed=seed, quiet=quiet)
        ref = reference(d, width, height)
        (d / "reference.json").write_text(json.dumps(ref, indent=1) + "\n")
        if not quiet:
            print(f"make_test_models: wrote {d}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--full", action="store_true", help="full-size architectures at 1280×720 (benchmarks)")
    ap.add_argument("--width", type=int)
    ap.add_argument("--height", type=int)
    ap.add_argument("--seed", type=int, default=1234)
    args = ap.parse_args(argv)
    width = args.width or (1280 if args.full else 320)
    height = args.height or (720 if args.full else 240)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    write(args.out, args.full, width, height, args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
