"""The model contract's constants, shared by training, export and the manifest.

Rust reads the same facts from ``manifest.json`` (``models/src/manifest.rs``); change both
together and bump ``CONTRACT_VERSION`` when a graph's inputs or outputs change meaning.
"""

#: 2: every graph has a dynamic batch axis (``-1`` first in the manifest's shapes); 1 had batch 1.
CONTRACT_VERSION = 2

#: Side of the square the full image is resized to (inside the graphs) and of every crop.
RESIZE = 224
CROP = 224
#: The coarse gaze grid: 16×16 patches of the resized image (ViT/14 on 224 → 16).
GRID = 16

#: ACT's arm chunk and the neck chunk (steps ahead), and the step between entries.
ARM_CHUNK = 50
NECK_CHUNK = 10
DT_S = 1.0 / 30.0

#: Arm action / arm state: the paper's 10-D end-effector pose.
ARM_DIM = 10
GAZE_DIM = 4
NECK_DIM = 2

#: (name, unit) of each state entry, in order; the no-neck variant drops the last two.
ARM_LAYOUT = [
    ("x", "m"),
    ("y", "m"),
    ("z", "m"),
    ("r00", "1"),
    ("r10", "1"),
    ("r20", "1"),
    ("r01", "1"),
    ("r11", "1"),
    ("r21", "1"),
    ("gripper", "0 open .. 1 closed"),
]
GAZE_LAYOUT = [("gaze_xl", "px"), ("gaze_yl", "px"), ("gaze_xr", "px"), ("gaze_yr", "px")]
NECK_LAYOUT = [("neck_yaw", "rad"), ("neck_pitch", "rad, positive down")]


def state_layout(with_neck: bool) -> list[tuple[str, str]]:
    """The ACT state vector: arm pose, gaze (both eyes, pixels), and the neck when present."""
    return ARM_LAYOUT + GAZE_LAYOUT + (NECK_LAYOUT if with_neck else [])


def state_dim(with_neck: bool) -> int:
    return len(state_layout(with_neck))
