"""ONNX export of the trained networks, the ``manifest.json`` beside them, and verification.

``export_all(nets, out_dir, width, height)`` writes ``gaze_coarse.onnx``, ``gaze_fine.onnx``,
``act.onnx`` and (neck variant) ``neck.onnx``, checks each against PyTorch on random inputs with
onnxruntime (max abs diff printed and stored in the manifest's ``info``), and writes the
manifest Rust reads (``models/src/manifest.rs``; described in ``docs/models.md``).

Every graph has a dynamic batch axis (the first; ``-1`` in the manifest's shapes, so the server
can batch observations from several robots) and fixed other axes; images enter as
``[B, H, W, 3]`` uint8 RGB in raw units; resize and normalisation happen inside. The crops are
``[B, crop, crop, 3]`` with ``crop = contract.crop_for_width(W)`` (the manifest's ``crop``); the
networks must have been built for that side (``Nets.crop``), else the export refuses. The check runs
each graph at batch 1 and at batch 3. The exporter is torch's default (``dynamo=True``,
needs onnxscript); when that is unavailable or fails, the legacy TorchScript exporter
(``dynamo=False``) is used and the manifest says which.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import torch

from . import contract
from .nets import ActInference, Nets

OPSET = 18
#: The batch axis in the manifest's shapes: any size.
BATCH = -1
#: Batch sizes of the export's example inputs and of its check.
EXPORT_BATCH = 2
CHECK_BATCHES = (1, 3)
#: Largest max |ORT − torch| an export may show on the check (float32 graphs differ by ~1e-4 at
#: worst here: the full-size coarse gaze, 9.8e-5); more means a broken graph.
MAX_EXPORT_DIFF = 1e-3


def graph_specs(width: int, height: int, with_neck: bool, neck_gaze: bool = False) -> dict[str, dict]:
    """Input/output names, shapes and dtypes of each graph (the contract); ``ValueError`` for an
    image size the models cannot take. ``neck_gaze``: the neck graph's third input ``gaze``
    (``[B, 4]`` px, the pipeline's predicted gaze; contract 4)."""
    s = contract.state_dim(with_neck)
    b = BATCH
    full = [b, height, width, 3]
    side = contract.check_image_size(width, height)
    crop = [b, side, side, 3]

    def t(name, shape, dtype):
        return {"name": name, "shape": shape, "dtype": dtype}

    specs = {
        "gaze_coarse": {
            "file": "gaze_coarse.onnx",
            "inputs": [t("image", full, "uint8")],
            "outputs": [t("logits", [b, contract.GRID * contract.GRID], "float32")],
        },
        "gaze_fine": {
            "file": "gaze_fine.onnx",
            "inputs": [t("crop", crop, "uint8")],
            "outputs": [t("xy", [b, 2], "float32")],
        },
        "act": {
            "file": "act.onnx",
            "inputs": [t("left", crop, "uint8"), t("right", crop, "uint8"), t("state", [b, s], "float32")],
            "outputs": [t("arm_chunk", [b, contract.ARM_CHUNK, contract.ARM_DIM], "float32")],
        },
    }
    if with_neck:
        specs["neck"] = {
            "file": "neck.onnx",
            "inputs": [t("left", full, "uint8"), t("right", full, "uint8")]
            + ([t("gaze", [b, 4], "float32")] if neck_gaze else []),
            "outputs": [t("neck_chunk", [b, contract.NECK_CHUNK, contract.NECK_DIM], "float32")],
        }
    return specs


def concrete(shape: list[int], batch: int) -> list[int]:
    """A spec shape with the batch axis set."""
    return [batch if d == BATCH else d for d in shape]


def example_inputs(spec: dict, seed: int, batch: int = 1) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for inp in spec["inputs"]:
        shape = concrete(inp["shape"], batch)
        if inp["dtype"] == "uint8":
            out.append(rng.integers(0, 256, shape, dtype=np.uint8))
        else:
            out.append(rng.normal(0, 1, shape).astype(np.float32))
    return out


def _export_one(module: torch.nn.Module, args: tuple, path: Path, spec: dict) -> str:
    names_in = [i["name"] for i in spec["inputs"]]
    names_out = [o["name"] for o in spec["outputs"]]
    errors = []
    for dynamo in (True, False):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                kwargs = dict(
                    input_names=names_in, output_names=names_out, opset_version=OPSET, dynamo=dynamo
                )
                if dynamo:
                    batch = torch.export.Dim("batch", min=1, max=1024)
                    kwargs.update(external_data=False, optimize=True, verbose=False,
                                  dynamic_shapes=tuple({0: batch} for _ in args))
                else:
                    kwargs.update(dynamic_axes={n: {0: "batch"} for n in names_in + names_out})
                torch.onnx.export(module, args, str(path), **kwargs)
            return "dynamo" if dynamo else "torchscript"
        except Exception as e:  # noqa: BLE001 - report both exporters' errors
            errors.append(f"dynamo={dynamo}: {type(e).__name__}: {e}")
    raise RuntimeError(f"exporting {path.name} failed:\n" + "\n".join(errors))


def verify(path: Path, module: torch.nn.Module, inputs: list[np.ndarray], spec: dict) -> float:
    """Max abs difference between onnxruntime and PyTorch on ``inputs``."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got_in = [(i.name, i.type) for i in sess.get_inputs()]
    want_in = [i["name"] for i in spec["inputs"]]
    if [n for n, _ in got_in] != want_in:
        raise RuntimeError(f"{path.name}: inputs {got_in}, expected {want_in}")
    feeds = {i["name"]: x for i, x in zip(spec["inputs"], inputs)}
    ort_out = sess.run([o["name"] for o in spec["outputs"]], feeds)
    with torch.no_grad():
        ref = module(*[torch.from_numpy(x) for x in inputs])
    ref = ref if isinstance(ref, (tuple, list)) else (ref,)
    diff = 0.0
    batch = inputs[0].shape[0]
    for a, b, o in zip(ort_out, ref, spec["outputs"]):
        if list(a.shape) != concrete(o["shape"], batch):
            raise RuntimeError(f"{path.name}: output {o['name']} has shape {a.shape}, expected {o['shape']}")
        diff = max(diff, float(np.max(np.abs(a - b.numpy()))))
    return diff


def manifest(width: int, height: int, with_neck: bool, specs: dict, info: dict) -> dict:
    return {
        "contract_version": contract.CONTRACT_VERSION,
        "variant": "neck" if with_neck else "no_neck",
        "image": {"width": width, "height": height},
        "resize": contract.RESIZE,
        "crop": contract.check_image_size(width, height),
        "grid": contract.GRID,
        "arm_chunk": contract.ARM_CHUNK,
        "neck_chunk": contract.NECK_CHUNK if with_neck else 0,
        "dt_s": contract.DT_S,
        "normalisation_in_graphs": True,
        "state": [{"name": n, "unit": u} for n, u in contract.state_layout(with_neck)],
        "graphs": specs,
        "info": info,
    }


def export_all(nets: Nets, out_dir: str | os.PathLike, width: int, height: int,
               info: dict | None = None, seed: int = 0, quiet: bool = False) -> dict:
    """Export every network of ``nets`` to ``out_dir``; returns the manifest written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with_neck = nets.neck is not None
    specs = graph_specs(width, height, with_neck, with_neck and nets.neck.gaze_input)
    if nets.crop != contract.crop_for_width(width):
        raise ValueError(
            f"the networks were built for {nets.crop}×{nets.crop} crops; {width}-wide images take "
            f"{contract.crop_for_width(width)} (contract.crop_for_width)"
        )
    modules = {
        "gaze_coarse": nets.coarse,
        "gaze_fine": nets.fine,
        "act": ActInference(nets.act),
    }
    if with_neck:
        modules["neck"] = nets.neck
    report = {}
    for k, (name, module) in enumerate(modules.items()):
        module.eval()
        spec = specs[name]
        inputs = example_inputs(spec, seed + k, EXPORT_BATCH)
        args = tuple(torch.from_numpy(x) for x in inputs)
        path = out / spec["file"]
        exporter = _export_one(module, args, path, spec)
        diff = max(verify(path, module, example_inputs(spec, seed + 100 + k, b), spec) for b in CHECK_BATCHES)
        if not diff <= MAX_EXPORT_DIFF:
            raise RuntimeError(
                f"{spec['file']}: onnxruntime and PyTorch disagree by {diff:.3g} (> {MAX_EXPORT_DIFF}) "
                f"on random inputs: the export ({exporter}) is wrong"
            )
        size = path.stat().st_size
        report[name] = {"exporter": exporter, "max_abs_diff_vs_torch": diff, "bytes": size}
        if not quiet:
            print(f"export: {name:12s} {exporter:11s} {size / 1e6:8.2f} MB  ort vs torch max|diff| = {diff:.2e}")
    meta = dict(info or {})
    meta.update({"nets": nets.config.to_dict(), "export": report, "opset": OPSET, "torch": torch.__version__})
    m = manifest(width, height, with_neck, specs, meta)
    (out / "manifest.json").write_text(json.dumps(m, indent=2) + "\n")
    return m
