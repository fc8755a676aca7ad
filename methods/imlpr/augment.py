"""ImLPR's training augmentations, in the released order: roll, pad, mask the padded image.

  1. Roll: np.roll of the 1022 image columns by `shift` ~ U{0..1021} (content moves towards higher columns,
     i.e. counter-clockwise), which the released code counts as a yaw of shift / 1022 * 2 pi. (The view's
     angular period is 1021 columns, so this is a yaw only to within one column; as released.)
  2. Cylindrical padding to 126 x 1078 (lprbench.views.range_image.pad_wrap, 28 columns each side).
  3. Masks on the PADDED image, multiplying every channel (the pads are masked independently of the columns
     they copy):
       - square blocks: one side s ~ U{1..14} per image, int((H W // s^2) ratio) blocks, ratio ~ U[0, 0.4),
         top-left corners uniform over the positions where the block fits;
       - one vertical band of width ~ U{1..int(0.3 W)} from a column ~ U{0..W-1}, wrapping modulo W;
       - lines: randint(0, int(H W ratio / W) + 1) rectangles, ratio ~ U[0, 0.1), each 1-14 rows x 1-140
         columns from a uniform corner, clipped at the image border (no wrap).
The released code updates the pose of a rolled image as R_z(-yaw) R, a rotation in the WORLD frame
(`released_rolled_pose`). The exact transform of the rolled image's points is p' = R_z(yaw) p in the sensor
frame, i.e. pose T R_z(-yaw); the two agree when R is a pure yaw (level ground). Relative poses for patch mining
are composed exactly (`rolled_relative_pose`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WIDTH = 1022  # columns of the range image
WRAP = 28  # padding columns on each side
MAX_BLOCK = 14
BLOCK_RATIO = 0.4
BAND_RATIO = 0.3
LINE_RATIO = 0.1
MAX_LINE_ROWS = 14
MAX_LINE_COLUMNS = 140


@dataclass(frozen=True)
class AugmentSwitches:
    """Which augmentations run (the paper's ExpD ablation); all on in training by default."""

    roll: bool = True
    blocks: bool = True
    band: bool = True
    lines: bool = True


@dataclass(frozen=True)
class Augmentation:
    """The random draws of one sample's augmentation; `apply` is deterministic given them."""

    shift: int  # columns rolled
    blocks: np.ndarray  # (n, 3) int: row, column, side of each square block (padded-image coordinates)
    band: tuple[int, int] | None  # (first column, width) of the band, or None
    lines: np.ndarray  # (n, 4) int: row, column, rows, columns of each line

    @property
    def yaw(self) -> float:
        """Radians, as the released code counts the roll."""
        return self.shift / WIDTH * 2.0 * np.pi


def draw(rng: np.random.Generator, height: int, switches: AugmentSwitches = AugmentSwitches()) -> Augmentation:
    """Draw one sample's augmentation for a `height` x 1022 image (masks live on the height x 1078 padding)."""
    h, w = height, WIDTH + 2 * WRAP
    shift = int(rng.integers(0, WIDTH)) if switches.roll else 0
    blocks = np.zeros((0, 3), np.int64)
    if switches.blocks:
        ratio = rng.uniform(0.0, BLOCK_RATIO)
        side = int(rng.integers(1, MAX_BLOCK + 1))
        count = int(max(1, h * w // (side * side)) * ratio)
        if count > 0 and side <= min(h, w):
            rows = rng.integers(0, h - side + 1, count)
            cols = rng.integers(0, w - side + 1, count)
            blocks = np.stack([rows, cols, np.full(count, side)], axis=1)
    band = None
    if switches.band:
        width = int(rng.integers(1, max(1, int(w * BAND_RATIO)) + 1))
        band = (int(rng.integers(0, w)), width)
    lines = np.zeros((0, 4), np.int64)
    if switches.lines:
        ratio = rng.uniform(0.0, LINE_RATIO)
        most = int((h * w * ratio) / w)
        if most > 0:
            count = int(rng.integers(0, most + 1))
            lines = np.array([(rng.integers(0, h), rng.integers(0, w), rng.integers(1, MAX_LINE_ROWS + 1),
                               rng.integers(1, MAX_LINE_COLUMNS + 1)) for _ in range(count)],
                             np.int64).reshape(-1, 4)
    return Augmentation(shift, blocks, band, lines)


def mask(aug: Augmentation, height: int) -> np.ndarray:
    """The (height, 1078) float32 mask of 0 (masked) and 1."""
    h, w = height, WIDTH + 2 * WRAP
    keep = np.ones((h, w), np.float32)
    for row, col, side in aug.blocks:
        keep[row:row + side, col:col + side] = 0.0
    if aug.band is not None:
        start, width = aug.band
        keep[:, (start + np.arange(width)) % w] = 0.0
    for row, col, rows, cols in aug.lines:
        keep[row:min(row + rows, h), col:min(col + cols, w)] = 0.0
    return keep


def apply(image: np.ndarray, aug: Augmentation) -> np.ndarray:
    """(H, 1022, C) image -> the augmented (H, 1078, C) image: rolled, wrap-padded, masked (same dtype/scale)."""
    from lprbench.views.range_image import pad_wrap

    if image.ndim != 3 or image.shape[1] != WIDTH:
        raise ValueError(f"expected an (H, {WIDTH}, C) range image, got {image.shape}")
    rolled = np.roll(image, aug.shift, axis=1)
    padded = pad_wrap(rolled, WRAP)
    return padded * mask(aug, image.shape[0])[:, :, None].astype(padded.dtype)


def rz(angle: float) -> np.ndarray:
    """4 x 4 rotation about z by `angle` radians."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    return out


def released_rolled_pose(pose: np.ndarray, yaw: float) -> np.ndarray:
    """The released update of a rolled image's pose: rotation R_z(-yaw) R (world frame), translation kept."""
    out = np.array(pose, np.float64, copy=True)
    out[:3, :3] = rz(-yaw)[:3, :3] @ out[:3, :3]
    return out


def rolled_relative_pose(relative: np.ndarray, yaw1: float, yaw2: float) -> np.ndarray:
    """T mapping rolled image 2's back-projected points to rolled image 1's, from T mapping unrolled 2 to
    unrolled 1: R_z(yaw1) T R_z(-yaw2) (a roll by yaw rotates the image's points by R_z(yaw))."""
    return rz(yaw1) @ np.asarray(relative, np.float64) @ rz(-yaw2)
