"""The normal-ratio channel of the range image: how flat, edge-like or scattered the neighbourhood of a point is.

Definition (ImLPR's released range-image generator): for every point its k = 15 nearest 3-D neighbours, itself
excluded (the first of the k + 1 nearest is dropped; with duplicate points that may be a twin, whose coordinates
are the same). If the farthest of them lies more than 15 m away the ratio is 0.7; otherwise it is the largest
over the smallest singular value (+ 1e-5 m in the denominator) of the centred k x 3 neighbour matrix. The image
value is 255 * (log1p(ratio) - 0.7) / (13 - 0.7), clipped to [0, 255], computed in float32 as the released code
does. Note that 0.7 and every ratio below e^0.7 - 1 = 1.014 (a perfectly isotropic neighbourhood has ratio 1)
come out as 0. Points in metres, any frame (the value is invariant to rigid motions).

Two ways to compute it:
  - `normal_ratio` (exact): the k nearest others of every point and their centred moment matrix by one pass of
    a k-d tree that shares the search among the points of a leaf (lprbench.views.neighbourhoods, compiled by
    numba), and the eigenvalues of those 3 x 3 matrices in closed form (the singular values of the neighbour
    matrix are the square roots of the eigenvalues of its moment matrix). The closed form loses accuracy only
    for thin neighbourhoods (smallest eigenvalue below 1e-4 of the largest); those — about 1 % of a real scan's
    points — are recomputed by LAPACK's SVD of the neighbour matrix itself. Equal to a per-point float64 SVD
    loop within 1e-4 on the 0-255 scale except where k-NN ties pick different neighbours.
  - `normal_ratio_raster` (approximate, for speed): neighbours are taken from the range-image raster instead of
    a k-d tree — for each occupied pixel, the k nearest (in 3-D) of the points in a small window of pixels
    around it. Its measured deviation from the exact channel is documented in `lprbench/views/__init__.py`.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numpy as np

LOG_LOW, LOG_HIGH = 0.7, 13.0  # the released log-scale window
FAR_RATIO = 0.7  # the released value for a neighbourhood wider than max_distance
SV_EPS = 1e-5  # added to the smallest singular value (m)
# Below this eigenvalue ratio the closed-form smallest eigenvalue may lose more than 1e-4 relative accuracy
# (two nearly equal small eigenvalues make the arccos ill-conditioned); such points go to LAPACK.
THIN = 1e-4
ENTRIES = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))  # the six entries of a symmetric 3 x 3 matrix
RASTER_BLOCK = 16  # raster rows per block of the approximation: keeps its work arrays in cache


def log_scale(ratio: np.ndarray) -> np.ndarray:
    """Singular-value ratios -> image values in [0, 255], in float32 as the released scale_log_to_255."""
    v = np.asarray(ratio, dtype=np.float32)
    scaled = np.float32(255.0) * (np.log1p(v) - np.float32(LOG_LOW)) / np.float32(LOG_HIGH - LOG_LOW)
    return np.clip(scaled, np.float32(0.0), np.float32(255.0)).astype(np.float32, copy=False)


def normal_ratio(xyz: np.ndarray, k: int = 15, max_distance: float = 15.0, *, workers: int = -1) -> np.ndarray:
    """Per-point normal ratio on the 0-255 scale, (N,) float32. xyz: (N, 3) in metres."""
    return log_scale(singular_value_ratio(xyz, k, max_distance, workers=workers))


def singular_value_ratio(xyz: np.ndarray, k: int = 15, max_distance: float = 15.0, *,
                         workers: int = -1) -> np.ndarray:
    """Per-point largest / (smallest + 1e-5) singular value of the centred k-neighbour matrix, (N,) float64;
    0.7 where the farthest neighbour is beyond max_distance or the cloud has fewer than k + 1 points."""
    # Imported here: numba's import costs a few tenths of a second, which commands that never project a scan
    # (tables, plots, cache listings) should not pay.
    from lprbench.views.neighbourhoods import neighbourhoods

    xyz = np.asarray(xyz)
    n = len(xyz)
    out = np.full(n, FAR_RATIO)
    if n <= k:  # nobody has k neighbours (the released code raises here; 0.7 is its value for "too sparse")
        return out
    points = np.ascontiguousarray(xyz, dtype=np.float64)
    moments, farthest, members = neighbourhoods(points, k, threads=_threads(workers))
    largest, smallest = _extreme_eigenvalues(moments.T)
    thin = ~(smallest >= THIN * largest)  # also catches NaN
    if thin.any():
        group = points[members[thin]] - points[thin, None]  # offsets from the point: no cancellation 100 m out
        group -= group.mean(axis=1, keepdims=True)
        sv = np.linalg.svd(group, compute_uv=False)
        largest[thin], smallest[thin] = sv[:, 0] ** 2, sv[:, -1] ** 2
    near = farthest <= max_distance
    out[near] = (np.sqrt(largest) / (np.sqrt(np.maximum(smallest, 0.0)) + SV_EPS))[near]
    return out


def _threads(workers: int) -> int:
    """Threads for `workers` (-1: one per core)."""
    if workers < 0:
        return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, workers)


def _for_blocks(fn: Callable[[slice], None], n: int, size: int, workers: int) -> None:
    """fn(block) for consecutive blocks of range(n), on `workers` threads (-1: one per core). numpy releases
    the GIL in the array work, and the blocks write disjoint slices, so the result does not depend on it."""
    blocks = [slice(start, min(start + size, n)) for start in range(0, n, size)]
    workers = _threads(workers)
    if workers <= 1 or len(blocks) <= 1:
        for block in blocks:
            fn(block)
        return
    with ThreadPoolExecutor(min(workers, len(blocks))) as pool:
        list(pool.map(fn, blocks))


def _extreme_eigenvalues(entries) -> tuple[np.ndarray, np.ndarray]:
    """Largest and smallest eigenvalue of symmetric 3 x 3 matrices given by their six entries, in the order
    xx, yy, zz, xy, xz, yz (trigonometric closed form of the characteristic cubic)."""
    a11, a22, a33, a12, a13, a23 = entries
    q = (a11 + a22 + a33) / 3.0
    b11, b22, b33 = a11 - q, a22 - q, a33 - q
    p2 = (b11 * b11 + b22 * b22 + b33 * b33 + 2.0 * (a12 * a12 + a13 * a13 + a23 * a23)) / 6.0
    p = np.sqrt(p2)
    det = b11 * (b22 * b33 - a23 * a23) - a12 * (a12 * b33 - a23 * a13) + a13 * (a12 * a23 - b22 * a13)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(p2 > 0.0, det / (2.0 * p2 * p), 0.0)
    phi = np.arccos(np.clip(r, -1.0, 1.0)) / 3.0
    largest = q + 2.0 * p * np.cos(phi)
    smallest = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    return largest, smallest


def normal_ratio_raster(xyz: np.ndarray, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int],
                        k: int = 15, max_distance: float = 15.0, window: tuple[int, int] = (3, 1), *,
                        workers: int = -1) -> np.ndarray:
    """Approximate normal ratio per pixel of a range-image raster, on the 0-255 scale.

    xyz (N, 3) points with their pixels rows, cols (N,) in a raster of `shape` = (H, P), P columns being one
    azimuth period (columns wrap around); one point per pixel is used (the last one given). window: (rows,
    columns) half-sizes of the pixel window searched for neighbours; the k nearest (in 3-D) of its points stand
    in for the k nearest of the whole cloud. Pixels whose window holds fewer than k points, or whose k-th is
    beyond max_distance, get the far value (0 on the image scale), as do empty ones. Returns (H, P) float32.
    """
    h, p = shape
    dr, dc = window
    offsets = [(i, j) for i in range(-dr, dr + 1) for j in range(-dc, dc + 1) if (i, j) != (0, 0)]
    if len(offsets) < k:
        raise ValueError(f"a {2 * dr + 1} x {2 * dc + 1} window holds {len(offsets)} neighbours, fewer than k = {k}")
    # Empty pixels hold a point 10 km away (not NaN), so that every candidate distance is finite and such a
    # point is only chosen when a window has fewer than k real ones.
    grid = np.full((3, h + 2 * dr, p + 2 * dc), np.float32(1e4), np.float32)
    grid[:, dr + rows, dc + cols] = np.asarray(xyz, np.float32).T
    if dc:
        grid[:, :, :dc] = grid[:, :, p:p + dc]
        grid[:, :, p + dc:] = grid[:, :, dc:2 * dc]
    occupied = np.zeros((h, p), bool)
    occupied[rows, cols] = True
    ratio = np.full((h, p), FAR_RATIO)

    def block_ratio(block: slice) -> None:
        r0, r1 = block.start, block.stop
        centre = grid[:, dr + r0:dr + r1, dc:dc + p]
        offset = np.empty((len(offsets), 3, r1 - r0, p), np.float32)
        for n, (i, j) in enumerate(offsets):
            np.subtract(grid[:, dr + r0 + i:dr + r1 + i, dc + j:dc + j + p], centre, out=offset[n])
        d2 = np.einsum("nchp,nchp->nhp", offset, offset)
        kth = np.partition(d2, k - 1, axis=0)[k - 1]
        # The chosen neighbours: the k nearest (ties at the k-th distance may add a few; the mean takes any
        # count). Float32 moments suffice here; the eigenvalues need float64 (thin neighbourhoods).
        chosen = (d2 <= kth).astype(np.float32)
        count = chosen.sum(axis=0)
        offset *= chosen[:, None]
        first = offset.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            moments = [(np.einsum("nhp,nhp->hp", offset[:, a], offset[:, b])
                        - first[a] * first[b] / count).astype(np.float64)
                       for a, b in ENTRIES]
        largest, smallest = _extreme_eigenvalues(moments)
        near = occupied[r0:r1] & (kth <= np.float32(max_distance) ** 2)
        ratio[r0:r1][near] = (np.sqrt(np.maximum(largest, 0.0)) / (np.sqrt(np.maximum(smallest, 0.0)) + SV_EPS))[near]

    _for_blocks(block_ratio, h, RASTER_BLOCK, workers)
    return log_scale(ratio)
