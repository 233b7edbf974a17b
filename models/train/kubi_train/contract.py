"""The model contract's constants, shared by training, export and the manifest.

Rust reads the same facts from ``manifest.json`` (``models/src/manifest.rs``); change both
together and bump ``CONTRACT_VERSION`` when a graph's inputs or outputs change meaning.
"""

#: 4: ``neck.onnx`` may take a third input, ``gaze`` (``[B, 4]`` px: the predicted gaze of both
#: eyes, as ACT's state has it); a 3 manifest (two inputs) still loads;
#: 3: the crop side is ``crop_for_width(image width)`` (the paper's 224 of 1280), not a fixed 224;
#: 2: every graph has a dynamic batch axis (``-1`` first in the manifest's shapes); 1 had batch 1.
CONTRACT_VERSION = 4

#: Side of the square the full image is resized to inside the graphs (the coarse gaze's input).
RESIZE = 224
#: The coarse gaze grid: 16×16 patches of the resized image (ViT/14 on 224 → 16).
GRID = 16

#: The paper's crop: 224 px of a 1280-wide frame (17.5 % of the width).
PAPER_CROP = 224
PAPER_WIDTH = 1280
#: The smallest crop side (the small backbones' convolutions end at 1×1 there).
MIN_CROP = 32
#: The smallest and largest image side the models take.
MIN_IMAGE_SIDE = 64
MAX_IMAGE_SIDE = 8192


#: The camera's field of view per eye (degrees; the ZED Mini's, as ``kubi_protocol::geometry``).
CAMERA_HFOV_DEG = 108.0
CAMERA_VFOV_DEG = 57.0


def pixels_per_rad(width: int, height: int) -> tuple[float, float]:
    """The pinhole focal lengths (fx, fy) in pixels of a ``width``×``height`` image of the
    camera (``kubi_protocol::camera::Intrinsics::from_fov``): near the image centre a turn of
    the camera by δ rad moves the scene by about f·δ px."""
    import math

    return ((width / 2) / math.tan(math.radians(CAMERA_HFOV_DEG) / 2),
            (height / 2) / math.tan(math.radians(CAMERA_VFOV_DEG) / 2))


def crop_for_width(width: int) -> int:
    """Side of every crop (fine gaze, ACT's foveal crops) for images ``width`` wide: the paper's
    share of the width, ``round(224 · width / 1280)`` with halves rounded up (integer arithmetic,
    not Python's round-half-even), at least :data:`MIN_CROP`. 448 → 78, 1280 → 224, 320 → 56.
    ``kubi_models::crop::crop_for_width`` is the same rule (both test the same table)."""
    return max(MIN_CROP, (PAPER_CROP * int(width) + PAPER_WIDTH // 2) // PAPER_WIDTH)


def check_image_size(width: int, height: int) -> int:
    """The crop side for ``width``×``height`` images; ``ValueError`` unless each side is within
    :data:`MIN_IMAGE_SIDE`..:data:`MAX_IMAGE_SIDE` and the crop fits (``crop <= min(w, h)``)."""
    if not (MIN_IMAGE_SIDE <= width <= MAX_IMAGE_SIDE and MIN_IMAGE_SIDE <= height <= MAX_IMAGE_SIDE):
        raise ValueError(f"{width}×{height}: each side must be within {MIN_IMAGE_SIDE}..={MAX_IMAGE_SIDE}")
    crop = crop_for_width(width)
    if crop > min(width, height):
        raise ValueError(
            f"{width}×{height}: the crop for width {width} is {crop}×{crop} (224 px of 1280, the "
            "paper's share), which does not fit in the image"
        )
    return crop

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
