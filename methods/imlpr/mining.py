"""Patch correspondences between two range images of nearby places (ImLPR's positive patch mining).

lprbench's implementation of the released procedure, written from its description:
  1. Back-project both (H, W) range images (metres) on a fixed grid: column c at azimuth 2 pi c / W
     (linspace(0, 2 pi, W, endpoint=False)), row r at elevation linspace(11.5 deg, -10.1 deg, H,
     endpoint=False)[r]; empty pixels (range 0) become points at the origin, kept as the released code keeps them.
  2. Relative pose T (scan 2 -> scan 1) initialised with the ground truth of these (rolled) images, refined by
     open3d point-to-point ICP of the 0.4 m voxelised clouds (threshold 0.8 m, 200 iterations) — done once per
     scan pair on the un-augmented images and cached (training.py), or per batch (`relpose=per-batch`).
  3. Scan 2's points are mapped by T and re-rendered in scan 1's grid keeping the MAXIMUM range per pixel.
  4. Each 14 x 14 patch of image 1 gets as target the patch of image 2 that most of the scan-2 points landing
     in it come from (ties: the lowest target index).
  5. A pair (p1, target) is positive when at least half of p1's pixels are non-zero both in image 1 and in the
     re-rendered image, and the robust mean of d = |r1 - r2| over those pixels is below 0.8 m: the mean over
     d <= median(d) + 1.4826 MAD(d) (one-sided, as the released code computes it).
Modes:
  - `released`: the range check of step 5 reads the re-rendered image at the TARGET patch's index (r2, c2) —
    but that image is in scan 1's grid, so the right index is (r1, c1). This makes the number of pairs depend
    on the relative yaw (few pairs unless the two images are nearly aligned). Pixels are binned as the
    released code does: np.digitize against the sample angles, so column c takes azimuths [az[c], az[c + 1])
    and row r elevations [el[r + 1], el[r]) — the back-projection's sample angles are bin edges, and float
    rounding decides whether a back-projected pixel lands in its own row or the one above.
  - `corrected`: the check at (r1, c1), and pixels binned to the nearest sample angle (so that a
    back-projected image re-renders onto itself).
Patch grid coordinates are of the UNPADDED image: (H / 14) x (W / 14) = 9 x 73.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from lprbench.errors import UsageError, choices_message

MODES = ("released", "corrected")
MAD_SCALE = 1.4826


@dataclass(frozen=True)
class MiningConfig:
    mode: str = "released"  # released | corrected (see the module docstring)
    fov_up_deg: float = 11.5  # elevation of row 0
    fov_down_deg: float = -10.1  # elevation the rows step towards (excluded: endpoint=False)
    voxel: float = 0.4  # m, ICP voxel size
    icp_threshold: float = 0.8  # m, ICP correspondence distance
    icp_iterations: int = 200
    patch: int = 14  # px
    min_valid: float = 0.5  # fraction of a patch's pixels valid in both images
    max_range_diff: float = 0.8  # m, robust mean range difference

    def __post_init__(self):
        if self.mode not in MODES:
            raise UsageError(choices_message("patch mining mode", self.mode, MODES))
        if not 0 < self.min_valid <= 1:
            raise UsageError(f"patch min_valid={self.min_valid}: must be in (0, 1]")

    def record(self) -> dict:
        return asdict(self)


def azimuths(width: int) -> np.ndarray:
    return np.linspace(0.0, 2.0 * np.pi, width, endpoint=False)


def elevations(height: int, config: MiningConfig) -> np.ndarray:
    return np.linspace(np.radians(config.fov_up_deg), np.radians(config.fov_down_deg), height, endpoint=False)


def backproject(ranges: np.ndarray, config: MiningConfig) -> np.ndarray:
    """(H, W) ranges in metres -> (H * W, 3) float64 points, row-major; range 0 gives the origin."""
    h, w = ranges.shape
    az = azimuths(w)[None, :]
    el = elevations(h, config)[:, None]
    r = ranges.astype(np.float64)
    return np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)],
                    axis=-1).reshape(-1, 3)


def transform(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def pixels(points: np.ndarray, height: int, width: int, config: MiningConfig) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) of each point in the (height, width) grid, clipped to it (see the module docstring)."""
    az = np.mod(np.arctan2(points[:, 1], points[:, 0]), 2.0 * np.pi)
    el = np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1]))
    if config.mode == "released":
        col = np.clip(np.digitize(az, azimuths(width)) - 1, 0, width - 1)
        row = np.clip(np.digitize(el, elevations(height, config)) - 1, 0, height - 1)
    else:
        step_az = 2.0 * np.pi / width
        step_el = (np.radians(config.fov_up_deg) - np.radians(config.fov_down_deg)) / height
        col = np.rint(az / step_az).astype(np.int64) % width
        row = np.clip(np.rint((np.radians(config.fov_up_deg) - el) / step_el).astype(np.int64), 0, height - 1)
    return row, col


def render_max(rows: np.ndarray, cols: np.ndarray, ranges: np.ndarray, height: int, width: int) -> np.ndarray:
    """(height, width) image of the largest of the `ranges` binned to each pixel (rows, cols); 0 where none."""
    image = np.zeros(height * width, np.float64)
    np.maximum.at(image, rows * width + cols, ranges)
    return image.reshape(height, width)


def refine_relative_pose(ranges1: np.ndarray, ranges2: np.ndarray, initial: np.ndarray,
                         config: MiningConfig) -> np.ndarray:
    """T (scan 2 -> scan 1): `initial` refined by point-to-point ICP of the voxelised back-projections."""
    import open3d as o3d

    clouds = []
    for ranges in (ranges1, ranges2):
        cloud = o3d.geometry.PointCloud()
        cloud.points = o3d.utility.Vector3dVector(backproject(ranges, config))
        clouds.append(cloud.voxel_down_sample(voxel_size=config.voxel))
    target, source = clouds
    source.transform(np.asarray(initial, np.float64))
    result = o3d.pipelines.registration.registration_icp(
        source, target, config.icp_threshold, np.eye(4),
        o3d.pipelines.registration.TransformationEstimationPointToPoint(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=config.icp_iterations))
    return np.asarray(result.transformation) @ np.asarray(initial, np.float64)


def majority_targets(rows1: np.ndarray, cols1: np.ndarray, rows2: np.ndarray, cols2: np.ndarray,
                     grid: tuple[int, int], patch: int) -> np.ndarray:
    """For each patch of image 1 (row-major over `grid`), the patch of image 2 most of its points come from,
    or -1 where no point lands. Inputs: per point, its pixel in image 1 and its pixel in image 2."""
    gh, gw = grid
    p1 = (rows1 // patch) * gw + cols1 // patch
    p2 = (rows2 // patch) * gw + cols2 // patch
    n = gh * gw
    codes, counts = np.unique(p1 * n + p2, return_counts=True)
    source, target = codes // n, codes % n
    order = np.lexsort((target, -counts, source))  # per source: highest count first, then lowest target
    source, target = source[order], target[order]
    first = np.r_[True, source[1:] != source[:-1]]
    out = np.full(n, -1, np.int64)
    out[source[first]] = target[first]
    return out


def _patches(image: np.ndarray, patch: int) -> np.ndarray:
    """(H, W) -> (H/patch * W/patch, patch * patch), patches in row-major grid order."""
    h, w = image.shape
    return image.reshape(h // patch, patch, w // patch, patch).transpose(0, 2, 1, 3).reshape(-1, patch * patch)


def positive_pairs(ranges1: np.ndarray, rendered: np.ndarray, targets: np.ndarray,
                   config: MiningConfig) -> np.ndarray:
    """(M, 4) int64 rows (r1, c1, r2, c2) of the positive patch pairs (grid coordinates)."""
    h, w = ranges1.shape
    gw = w // config.patch
    a = _patches(ranges1.astype(np.float64), config.patch)
    b = _patches(rendered.astype(np.float64), config.patch)
    candidates = np.flatnonzero(targets >= 0)
    # released: the re-rendered patch is read at the target's index although it lies in image 1's grid
    read_at = targets[candidates] if config.mode == "released" else candidates
    a, b = a[candidates], b[read_at]
    valid = (a > 0) & (b > 0)
    enough = valid.mean(axis=1) >= config.min_valid
    candidates, a, b, valid = candidates[enough], a[enough], b[enough], valid[enough]
    diff = np.where(valid, np.abs(a - b), np.nan)  # every row has >= 1 valid pixel (min_valid > 0)
    median = np.nanmedian(diff, axis=1)
    mad = np.nanmedian(np.abs(diff - median[:, None]), axis=1)
    inlier = valid & (diff <= (median + MAD_SCALE * mad)[:, None])  # the median pixel always is one
    robust = np.where(inlier, diff, 0.0).sum(axis=1) / inlier.sum(axis=1)
    p1 = candidates[robust < config.max_range_diff]
    p2 = targets[p1]
    return np.stack([p1 // gw, p1 % gw, p2 // gw, p2 % gw], axis=1).astype(np.int64)


def mine(ranges1: np.ndarray, ranges2: np.ndarray, relative: np.ndarray, config: MiningConfig,
         refine: bool = False) -> np.ndarray:
    """Positive patch pairs (M, 4) = (r1, c1, r2, c2) between two (H, W) range images in metres (H and W
    multiples of the patch size), given T mapping scan 2's back-projected points to scan 1's; `refine` runs
    the ICP first (otherwise T is taken as refined already)."""
    h, w = ranges1.shape
    if ranges2.shape != (h, w) or h % config.patch or w % config.patch:
        raise ValueError(f"range images must share a shape divisible by {config.patch}: {ranges1.shape}, "
                         f"{ranges2.shape}")
    T = refine_relative_pose(ranges1, ranges2, relative, config) if refine else np.asarray(relative, np.float64)
    points2 = backproject(ranges2, config)
    moved = transform(points2, T)
    rows1, cols1 = pixels(moved, h, w, config)
    rows2, cols2 = pixels(points2, h, w, config)
    targets = majority_targets(rows1, cols1, rows2, cols2, (h // config.patch, w // config.patch), config.patch)
    rendered = render_max(rows1, cols1, np.linalg.norm(moved, axis=1), h, w)
    return positive_pairs(ranges1, rendered, targets, config)
