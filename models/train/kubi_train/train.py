"""Training CLI: the three networks from a :class:`data.Dataset`, then ONNX export.

``python -m kubi_train.train --out OUT [--size small|full] [--no-neck] [--steps N] ...``

The data: kubi recordings (``--data DIR[,DIR…]``, folders or files of ``*.mcap`` episodes as
``kubi record`` / ``kubi collect`` write them, read by :mod:`kubi_train.recording`; by default only
episodes whose outcome is ``success``, ``--outcomes`` widens that) or
:class:`data.SyntheticDataset` (``--data synthetic``). Every step draws one batch of frames from the training
episodes (90/10 split by episode, as the paper) and takes one Adam step for each network:

- coarse gaze: cross-entropy over the 256 patches, both eyes, frames with a valid gaze;
- fine gaze: L1 on (x, y) in the crop at the *labelled* patch, in units of the crop side (the
  model's, ``contract.crop_for_width`` of the image width);
- ACT: L1 on the standardised 50×10 chunk (padding masked) + 10 · KL (ACT's loss);
- neck: L1 on the standardised 10×2 delta chunk (padding masked).

``--init CHECKPOINT --train-nets act`` (a comma list of coarse, fine, act, neck) goes on training
only those networks from an earlier run; the others keep the checkpoint's weights, byte for byte
in the export, and their losses are not computed. ``--init-nets coarse,fine,neck`` takes only
those from the checkpoint (with ``--train-nets act``: a new ACT beside an earlier run's gaze and
neck).

Writes ``OUT/metrics.json`` (config, losses every ``--log-every`` steps, test-split metrics),
``OUT/checkpoint.pt`` (state dicts + config) and ``OUT/onnx/`` (graphs + manifest.json).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from . import data as data_mod
from . import nets as nets_mod
from .contract import pixels_per_rad
from .export import export_all


def _t(x: np.ndarray, device: torch.device) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x)).to(device, non_blocking=True)


def to_device(b: dict[str, np.ndarray], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: _t(v, device) for k, v in b.items()}


#: Columns of the ACT state that ``--state-noise`` perturbs: gaze (px, both eyes) and neck (rad).
GAZE_COLS = slice(10, 14)
NECK_COLS = slice(14, 16)


def reasons(skipped: list[tuple[str, str]]) -> str:
    """``why × count`` for each reason an episode was skipped (``none`` without any)."""
    counts: dict[str, int] = {}
    for _, why in skipped:
        counts[why] = counts.get(why, 0) + 1
    return ", ".join(f"{why} × {n}" for why, n in counts.items()) or "none"


#: The networks: the names ``--train-nets``/``--init-nets`` and the loss log use → the
#: checkpoint's module names (``Nets.modules``).
MODULE = {"coarse": "gaze_coarse", "fine": "gaze_fine", "act": "act", "neck": "neck"}
NETS = tuple(MODULE)


def net_list(flag: str, arg: str) -> frozenset[str]:
    """A ``--train-nets``/``--init-nets`` value: a non-empty comma list of ``NETS`` names."""
    names = frozenset(x.strip() for x in arg.split(",") if x.strip())
    if not names or names - set(NETS):
        raise SystemExit(f"train: {flag} {arg!r}: expected a comma list of {', '.join(NETS)}")
    return names


def train_nets(arg: str | None, with_neck: bool, init: str | None) -> frozenset[str] | None:
    """``--train-nets``: ``None`` (all) or the named subset, checked: known names, the neck only
    with the neck variant, and a subset only with ``--init`` (a frozen net must come from
    somewhere)."""
    if arg is None:
        return None
    names = net_list("--train-nets", arg)
    if "neck" in names and not with_neck:
        raise SystemExit("train: --train-nets neck: the no-neck variant has no neck network")
    if init is None:
        raise SystemExit("train: --train-nets needs --init (the other networks' weights come from it)")
    return names


def noisy_state(state: torch.Tensor, state_noise: tuple[float, float], generator: torch.Generator | None,
                consistent: tuple[float, float] | None = None) -> torch.Tensor:
    """ACT's state with Gaussian noise: ``state_noise[0]`` px on the gaze columns,
    ``state_noise[1]`` rad on the neck's (with one). ``consistent`` (fx, fy, px per rad): the
    neck's noise δ also moves the gaze as the apple would move in the image when the head points
    δ off — fx·cos(pitch)·δyaw to the right (yaw turns about the vertical, seen through a camera
    pitched down), −fy·δpitch (pitching down moves the scene up) — in both eyes."""
    st = state.clone()
    noise = torch.randn(st.shape, generator=generator).to(st.device)
    st[:, GAZE_COLS] += state_noise[0] * noise[:, GAZE_COLS]
    if st.shape[1] >= NECK_COLS.stop:
        d = state_noise[1] * noise[:, NECK_COLS]
        st[:, NECK_COLS] += d
        if consistent is not None:
            fx, fy = consistent
            dx = fx * torch.cos(state[:, NECK_COLS.start + 1]) * d[:, 0]
            dy = -fy * d[:, 1]
            st[:, GAZE_COLS] += torch.stack([dx, dy, dx, dy], dim=1)
    return st


def losses(n: nets_mod.Nets, b: dict[str, np.ndarray], device: torch.device = torch.device("cpu"),
           neck_weighting: float | None = None, state_noise: tuple[float, float] | None = None,
           generator: torch.Generator | None = None,
           only: frozenset[str] | None = None,
           consistent: tuple[float, float] | None = None) -> dict[str, torch.Tensor]:
    """Each network's loss on one batch (a dict from ``Samples.batch``), computed on ``device``
    (where the networks are).

    ``neck_weighting`` (ε, rad): weight each frame's neck loss by ε + how far the head moves over
    its chunk, normalised to mean 1 in the batch — the importance-weighted form of drawing frames
    in proportion to the head's motion (``finetune_neck``): most frames hold a fixated head, and
    on uniformly weighted frames the net learns the median (too little motion where the head
    should turn). ``state_noise`` (gaze px, neck rad): Gaussian noise on ACT's gaze and neck
    inputs (training only), so that the arm does not hang on their exact values — in closed
    loop they come from the learned gaze and neck and differ from the demonstrations'.
    ``consistent`` (fx, fy px per rad, ``contract.pixels_per_rad``): the neck noise also moves
    the gaze inputs as the apple would move in the image when the head points that far off
    (``--state-noise-consistent``), so the pair still points at the same apple and ACT learns
    where it is from the two together, not from the neck alone. ``only``:
    the networks (``NETS`` names) whose losses to compute; all by default."""
    want = (lambda k: True) if only is None else only.__contains__
    bt = to_device(b, device)
    if state_noise is not None and any(s > 0 for s in state_noise):
        bt["state"] = noisy_state(bt["state"], state_noise, generator, consistent)
    out: dict[str, torch.Tensor] = {}
    # With translation augmentation (``--gaze-shift-prob``) the gaze nets see shifted copies;
    # ACT and the neck see the frames as recorded.
    if want("coarse") or want("fine"):
        coarse, fine = gaze_losses(n, bt)
        out.update({k: v for k, v in (("coarse", coarse), ("fine", fine)) if want(k)})
    if want("act"):
        out["act"], _ = n.act.loss(bt["fov_left"], bt["fov_right"], bt["state"], bt["arm"], bt["arm_pad"])
    if n.neck is not None and want("neck"):
        gaze = bt["state"][:, GAZE_COLS] if n.neck.gaze_input else None
        pred = n.neck.forward_normalised(bt["left"], bt["right"], gaze)
        target = n.neck.out.norm(bt["neck"])
        m = (~bt["neck_pad"]).unsqueeze(-1).float()
        if neck_weighting is None:
            out["neck"] = ((pred - target).abs() * m).sum() / (m.sum() * 2).clamp_min(1)
        else:
            per = ((pred - target).abs() * m).sum(dim=(1, 2)) / (m.sum(dim=(1, 2)) * 2).clamp_min(1)
            w = neck_weighting + (bt["neck"].abs() * m).sum(dim=(1, 2))
            out["neck"] = (per * w).sum() / w.sum().clamp_min(1e-9)
    return out


def gaze_losses(n: nets_mod.Nets, bt: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """The gaze nets' losses on a batch on the nets' device: coarse cross-entropy (the left eye
    for the first half of the batch, the right for the rest) and fine L1 in crop sides, over
    frames with a valid gaze. The images are ``gaze_left``/``gaze_right`` where the batch has
    them (translation augmentation), else ``left``/``right``."""
    # The coarse net sees one eye per frame: the two views are near copies, and the full-image
    # ViT is the most expensive network to train; the fine net and ACT still see both.
    h = bt["left"].shape[0] // 2
    valid = bt["gaze_valid"]
    full = torch.cat([bt.get("gaze_left", bt["left"])[:h], bt.get("gaze_right", bt["right"])[h:]])
    patch = torch.cat([bt["patch"][:h, 0], bt["patch"][h:, 1]])
    ce = F.cross_entropy(n.coarse(full), patch, reduction="none")
    coarse = (ce * valid).sum() / valid.sum().clamp_min(1)
    valid = valid.repeat(2)
    crops = torch.cat([bt["fine_left"], bt["fine_right"]])
    xy = torch.cat([bt["fine_xy"][:, 0], bt["fine_xy"][:, 1]])
    l1 = (n.fine(crops) - xy).abs().mean(dim=1) / n.crop
    return coarse, (l1 * valid).sum() / valid.sum().clamp_min(1)


@torch.no_grad()
def evaluate(n: nets_mod.Nets, samples: data_mod.Samples, batch: int,
             device: torch.device = torch.device("cpu")) -> dict[str, float]:
    """Test-split metrics: patch accuracy, gaze error (px, Eq. 1–2 on the predicted patch is not
    used here: fine error at the labelled patch), and the losses."""
    for m in n.modules().values():
        m.eval()
    sums: dict[str, float] = {}
    count = 0
    for start in range(0, len(samples), batch):
        ns = list(range(start, min(start + batch, len(samples))))
        b = samples.batch(ns)
        bt = to_device(b, device)
        for k, v in losses(n, b, device).items():
            sums[f"{k}_loss"] = sums.get(f"{k}_loss", 0.0) + float(v) * len(ns)
        full = torch.cat([bt["left"], bt["right"]])
        patch = torch.cat([bt["patch"][:, 0], bt["patch"][:, 1]])
        acc = (n.coarse(full).argmax(dim=1) == patch).float().mean()
        crops = torch.cat([bt["fine_left"], bt["fine_right"]])
        xy = torch.cat([bt["fine_xy"][:, 0], bt["fine_xy"][:, 1]])
        err = (n.fine(crops) - xy).norm(dim=1).mean()
        sums["patch_accuracy"] = sums.get("patch_accuracy", 0.0) + float(acc) * len(ns)
        sums["fine_error_px"] = sums.get("fine_error_px", 0.0) + float(err) * len(ns)
        count += len(ns)
    for m in n.modules().values():
        m.train()
    return {k: v / max(count, 1) for k, v in sums.items()}


def pick_device(name: str) -> torch.device:
    """``auto``: the first CUDA GPU when PyTorch sees one, else the CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"train: --device {name}: PyTorch sees no CUDA GPU")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise SystemExit(f"train: --device {name}: PyTorch sees {torch.cuda.device_count()} GPU(s)")
    return dev


def make_dataset(args) -> data_mod.Dataset:
    if args.data == "synthetic":
        return data_mod.SyntheticDataset(args.episodes, args.length, args.width, args.height, args.seed)
    from .recording import OUTCOMES, RecordingDataset, RecordingError, out_of_view_at_rest

    outcomes = OUTCOMES if args.outcomes == "all" else tuple(args.outcomes.split(","))
    try:
        exclude = out_of_view_at_rest(args.data.split(",")) if args.drop_out_of_view else {}
        ds = RecordingDataset(args.data.split(","), outcomes,
                              memory_limit_bytes=int(args.frames_memory_gib * (1 << 30)), exclude=exclude)
    except RecordingError as e:
        raise SystemExit(f"train: {e}") from e
    frames = sum(s.frames for s in ds.summaries)
    print(f"train: {len(ds)} recorded episodes ({frames} frames, {ds.image_size[0]}×{ds.image_size[1]}) "
          f"from {args.data}; skipped {len(ds.skipped)} ({reasons(ds.skipped)}); "
          f"{ds.spilled_episodes} episodes' frames memory-mapped from a temporary folder")
    return ds


def train(args) -> dict:
    torch.manual_seed(args.seed)
    if args.threads:
        torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with_neck = not args.no_neck
    cfg = {"full": nets_mod.NetsConfig.full, "cpu": nets_mod.NetsConfig.cpu,
           "small": nets_mod.NetsConfig.small}[args.size](with_neck)
    ds = make_dataset(args)
    train_eps, test_eps = data_mod.split_episodes(len(ds), 0.1, args.seed)
    train_s = data_mod.Samples(ds, with_neck, train_eps)
    test_s = data_mod.Samples(ds, with_neck, test_eps) if test_eps else None
    device = pick_device(args.device)
    crop = train_s.crop  # the model's crop side: contract.crop_for_width of the image width
    n = nets_mod.build(cfg, crop, args.resnet_weights, args.vit_weights)
    stats = train_s.statistics(seed=args.seed)
    n.act.state_std.set(*stats["state"])
    n.act.action_std.set(*stats["arm"])
    if n.neck is not None:
        n.neck.out.set(*stats["neck"])
        if n.neck.gaze_std is not None:
            n.neck.gaze_std.set(stats["state"][0][GAZE_COLS], stats["state"][1][GAZE_COLS])
    for m in n.modules().values():
        m.to(device)
    only = train_nets(args.train_nets, with_neck, args.init)
    modules = n.modules()
    opts = {k: torch.optim.AdamW(modules[MODULE[k]].parameters(), lr=args.lr, weight_decay=1e-4)
            for k in NETS if MODULE[k] in modules and (only is None or k in only)}
    # Cosine decay to a tenth of --lr over the run (constant with --lr-schedule constant).
    def lr_factor(step: int) -> float:
        if args.lr_schedule == "constant":
            return 1.0
        return 0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * min(step, args.steps) / args.steps))

    scheds = {k: torch.optim.lr_scheduler.LambdaLR(o, lr_factor) for k, o in opts.items()}
    if args.init:
        # Warm start: the weights of an earlier run of the same networks (its normalisation
        # buffers are recomputed here from the same split and must agree).
        ck = torch.load(args.init, map_location="cpu", weights_only=False)
        if ck["config"] != cfg.to_dict() or ck.get("crop") != crop:
            raise SystemExit(f"train: --init {args.init}: other networks (config or crop differ)")
        taken = {MODULE[k] for k in (NETS if args.init_nets is None else net_list("--init-nets", args.init_nets))}
        frozen = {MODULE[k] for k in NETS if only is not None and k not in only} & set(modules)
        if frozen - taken:
            raise SystemExit(f"train: {', '.join(sorted(frozen - taken))} neither trained (--train-nets) "
                             f"nor taken from --init (--init-nets)")
        for k, m in n.modules().items():
            if k in taken:
                m.load_state_dict(ck["state_dicts"][k])
                m.to(device)
        print(f"train: weights from {args.init}" + ("" if args.init_nets is None else f" ({', '.join(sorted(taken))})"))
    elif args.init_nets is not None:
        raise SystemExit("train: --init-nets needs --init")
    for m in n.modules().values():
        m.train()
    rng = np.random.default_rng(args.seed)
    # The state noise's own stream (seeded, restored on --resume), so that it does not shift the
    # other draws.
    gen = torch.Generator().manual_seed(args.seed + 1)
    # The gaze augmentation's own stream (seeded, restored on --resume), likewise.
    shift_rng = np.random.default_rng(args.seed + 2)
    log: list[dict] = []
    first = 1
    elapsed_before = 0.0
    state_path = out / "train_state.pt"
    if args.resume and state_path.exists():
        st = torch.load(state_path, map_location="cpu", weights_only=False)
        if st["config"] != cfg.to_dict() or st["steps"] != args.steps or st["crop"] != crop:
            raise SystemExit(f"train: --resume: {state_path} is from another run (config, steps or crop differ)")
        for k, m in n.modules().items():
            m.load_state_dict(st["state_dicts"][k])
            m.to(device)
        for k, o in opts.items():
            o.load_state_dict(st["optimizers"][k])
            scheds[k].load_state_dict(st["schedulers"][k])
        rng.bit_generator.state = st["numpy_rng"]
        torch.set_rng_state(st["torch_rng"])
        if "noise_rng" in st:
            gen.set_state(st["noise_rng"])
        if "shift_rng" in st:
            shift_rng.bit_generator.state = st["shift_rng"]
        log = st["log"]
        first = st["step"] + 1
        elapsed_before = st["elapsed_s"]
        print(f"train: resumed from {state_path} at step {st['step']}")

    def save_state(step: int, elapsed: float) -> None:
        tmp = state_path.with_suffix(".tmp")
        torch.save({"config": cfg.to_dict(), "steps": args.steps, "crop": crop, "step": step,
                    "elapsed_s": elapsed,
                    "state_dicts": {k: m.state_dict() for k, m in n.modules().items()},
                    "optimizers": {k: o.state_dict() for k, o in opts.items()},
                    "schedulers": {k: sc.state_dict() for k, sc in scheds.items()},
                    "numpy_rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                    "noise_rng": gen.get_state(), "shift_rng": shift_rng.bit_generator.state,
                    "log": log}, tmp)
        tmp.replace(state_path)  # atomic: a kill mid-save keeps the previous state

    noise = (args.state_noise_gaze_px, args.state_noise_neck_rad)
    consistent = pixels_per_rad(*ds.image_size) if args.state_noise_consistent else None
    t0 = time.perf_counter() - elapsed_before
    print(f"train: {len(train_s)} frames from {len(train_eps)} episodes (test: {len(test_eps)}), "
          f"size={args.size}, crop={crop}, variant={'neck' if with_neck else 'no_neck'}, steps={args.steps}, device={device}")
    # The gaze nets' shifted copies only where a gaze net trains.
    shift = ((args.gaze_shift_prob, shift_rng)
             if args.gaze_shift_prob > 0 and (only is None or bool(only & {"coarse", "fine"})) else None)
    for step in range(first, args.steps + 1):
        ns = rng.integers(0, len(train_s), args.batch).tolist()
        b = train_s.batch(ns, shift)
        ls = losses(n, b, device, args.neck_weighting, noise, gen, only, consistent)
        for k, opt in opts.items():
            opt.zero_grad(set_to_none=True)
        sum(ls.values()).backward()
        for opt in opts.values():
            opt.step()
        for sc in scheds.values():
            sc.step()
        if step == 1 or step % args.log_every == 0 or step == args.steps:
            row = {"step": step, "elapsed_s": round(time.perf_counter() - t0, 3)}
            row.update({k: round(float(v.detach()), 6) for k, v in ls.items()})
            log.append(row)
            print("train: " + "  ".join(f"{k}={v}" for k, v in row.items()), flush=True)
        if args.resume and (step % args.checkpoint_every == 0 or step == args.steps):
            save_state(step, time.perf_counter() - t0)
    train_s_time = time.perf_counter() - t0
    test_metrics = evaluate(n, test_s, args.batch, device) if test_s else {}
    print(f"train: test {json.dumps(test_metrics)}")
    # Checkpoint and export from the CPU (the exported graphs must not depend on the device).
    for m in n.modules().values():
        m.to("cpu")
    torch.save({"config": cfg.to_dict(), "crop": n.crop, "state_dicts": {k: m.state_dict() for k, m in n.modules().items()},
                "statistics": {k: [v[0].tolist(), v[1].tolist()] for k, v in stats.items()}},
               out / "checkpoint.pt")
    metrics = {
        "args": vars(args),
        "device": str(device),
        "nets": cfg.to_dict(),
        "crop": n.crop,
        "train_frames": len(train_s),
        "train_episodes": train_eps,
        "test_episodes": test_eps,
        "train_seconds": round(train_s_time, 3),
        "log": log,
        "test": test_metrics,
    }
    if not args.no_export:
        w, h = ds.image_size
        m = export_all(n, out / "onnx", w, h, info={"trained_on": args.data, "outcomes": args.outcomes, "steps": args.steps, "seed": args.seed})
        metrics["export"] = m["info"]["export"]
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=str) + "\n")
    print(f"train: wrote {out}/metrics.json, checkpoint.pt" + ("" if args.no_export else ", onnx/"))
    return metrics


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m kubi_train.train", description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--data", default="synthetic",
                    help="recordings: folders or .mcap files, comma-separated; or 'synthetic'")
    ap.add_argument("--frames-memory-gib", type=float, default=2.0,
                    help="recordings: JPEG bytes held in memory; the rest are memory-mapped from a temporary folder")
    ap.add_argument("--outcomes", default="success",
                    help="recordings: episode outcomes to train on, comma-separated (success,failure,unknown) or 'all'")
    ap.add_argument("--episodes", type=int, default=6, help="synthetic: episodes")
    ap.add_argument("--length", type=int, default=40, help="synthetic: frames per episode")
    ap.add_argument("--width", type=int, default=320, help="synthetic: image width")
    ap.add_argument("--height", type=int, default=240, help="synthetic: image height")
    ap.add_argument("--size", choices=["small", "cpu", "full"], default="small",
                    help="network sizes: small (tests, seconds), cpu (the experiment's cpu profile), full (the paper's)")
    ap.add_argument("--no-neck", action="store_true", help="the no-neck variant (no neck net, 14-D state)")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--lr-schedule", choices=["cosine", "constant"], default="cosine",
                    help="cosine: decay to lr/10 over --steps")
    ap.add_argument("--resume", action="store_true",
                    help="save OUT/train_state.pt every --checkpoint-every steps and go on from it when it exists")
    ap.add_argument("--checkpoint-every", type=int, default=250)
    ap.add_argument("--init", default=None, metavar="CHECKPOINT",
                    help="start from an earlier run's checkpoint.pt (same --size and data) instead of random weights")
    ap.add_argument("--init-nets", default=None, metavar="NETS",
                    help="with --init: take only these networks' weights from it (comma list of coarse, "
                         "fine, act, neck); the others start fresh from --seed")
    ap.add_argument("--train-nets", default=None, metavar="NETS",
                    help="with --init: train only these networks (comma list of coarse, fine, act, neck); "
                         "the others keep the checkpoint's weights")
    ap.add_argument("--drop-out-of-view", action="store_true",
                    help="recordings: leave out episodes whose apple no eye saw at the neck's rest pose "
                         "(the paper's no-neck set; read from episodes.jsonl beside the files)")
    ap.add_argument("--neck-weighting", type=float, default=None, metavar="EPS_RAD",
                    help="weight each frame's neck loss by EPS + the head's motion over its chunk "
                         "(the head moves in few frames; unweighted, the net learns too little motion)")
    ap.add_argument("--state-noise-gaze-px", type=float, default=0.0,
                    help="training only: Gaussian noise (px) on ACT's gaze inputs")
    ap.add_argument("--state-noise-neck-rad", type=float, default=0.0,
                    help="training only: Gaussian noise (rad) on ACT's neck inputs")
    ap.add_argument("--state-noise-consistent", action="store_true",
                    help="training only: the neck noise also shifts ACT's gaze inputs by the pixels the "
                         "apple would move in the image (fx·cos(pitch)·δyaw, −fy·δpitch), so the noisy "
                         "neck and gaze still point at the same apple (independent gaze noise on top)")
    ap.add_argument("--gaze-shift-prob", type=float, default=0.0,
                    help="training only: share of frames the gaze nets see shifted with their label "
                         "(finetune_gaze's translation augmentation; the apple then appears anywhere "
                         "in the image, the edges included)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    ap.add_argument("--device", default="auto",
                    help="where to train: auto (a CUDA GPU if PyTorch sees one, else the CPU), cpu, cuda, cuda:N")
    ap.add_argument("--log-every", type=int, default=10)
    ap.add_argument("--resnet-weights", default=None, help="torchvision ResNet18 state dict (.pth)")
    ap.add_argument("--vit-weights", default=None, help="DINOv2 ViT-S/14 state dict (.pth)")
    ap.add_argument("--no-export", action="store_true")
    return ap


def main(argv: list[str] | None = None) -> int:
    train(parser().parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
