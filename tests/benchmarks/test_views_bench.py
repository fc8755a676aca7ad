"""Speed of the views on the real OS2-128 scan, and the released generator's structure measured side by side.

Run: .venv/bin/python -m pytest tests/benchmarks/test_views_bench.py -m benchmark -s -q
Prints medians; asserts only that outputs agree, never timings.

The released structure (preprocess/generate_riv_images.py): one scikit-learn k-d tree query for all points,
then a Python loop over the points with one numpy SVD each for the normal ratio, and a Python loop over the
points for each channel's pooling. Its loops are timed on a subsample and scaled to the whole scan (they are
linear in the number of points); its k-NN query and the resizes are timed whole.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import time

import cv2
import numpy as np
import pytest

from lprbench.data.types import Scan
from lprbench.views.bev import BEVConfig, bev_image
from lprbench.views.neighbourhoods import neighbourhoods
from lprbench.views.normal_ratio import normal_ratio
from lprbench.views.range_image import pixel_coordinates, preset, range_image

pytestmark = pytest.mark.benchmark

SUBSAMPLE = 4000
OUSTER = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("t", "<u4"),
                   ("reflectivity", "<u2"), ("ring", "<u2"), ("ambient", "<u2")])


def _median_ms(fn, repeats: int = 7, warmup: int = 1) -> float:
    """Median wall-clock milliseconds of fn()."""
    return _medians(fn, repeats, warmup)[0]


def _medians(fn, repeats: int = 7, warmup: int = 1) -> tuple[float, float]:
    """Median wall-clock and median CPU (all threads) milliseconds of fn(). On a shared machine the CPU time is
    the steadier figure: the wall time of a quiet 2-core run lies between CPU / 2 and CPU."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return 1000 * statistics.median(wall), 1000 * statistics.median(cpu)


def _machine() -> str:
    return f"{len(os.sched_getaffinity(0))} cores, load average {os.getloadavg()[0]:.1f}"


@pytest.fixture(scope="module")
def scan(real_scan_path) -> Scan:
    rec = np.fromfile(real_scan_path, dtype=OUSTER)
    xyz = np.stack([rec["x"], rec["y"], rec["z"]], 1)
    return Scan(xyz, {"reflectivity": rec["reflectivity"], "ring": rec["ring"], "intensity": rec["intensity"]},
                format="helipr-ouster", sensor="os2-128")


def _released_normal_loop(points: np.ndarray, distances: np.ndarray, indices: np.ndarray, which) -> list[float]:
    """The released compute_normals loop body (k = 15, 15 m) for the points `which`, scaled as released."""
    out = []
    for i in which:
        neighbour_distances = distances[i][1:]
        neighbours = points[indices[i][1:]].copy()
        if np.max(neighbour_distances) > 15.0:
            ratio = 0.7
        else:
            neighbours -= np.mean(neighbours, axis=0)
            s = np.linalg.svd(neighbours, full_matrices=False, compute_uv=False)
            ratio = float(np.max(s)) / float(np.min(s) + 1e-5)
        out.append(ratio)
    v = np.asarray(out, np.float32)
    return np.clip(255.0 * (np.log1p(v) - 0.7) / (13.0 - 0.7), 0.0, 255.0).astype(np.float32)


def _released_pool_loop(rows, cols, values, which, image):
    for i in which:
        image[rows[i], cols[i]] = max(image[rows[i], cols[i]], float(values[i]))


def test_range_image_exact_vs_released_structure(scan):
    from sklearn.neighbors import NearestNeighbors

    n = len(scan)
    config = preset("helipr-ouster")
    ours_ms, ours_cpu = _medians(lambda: range_image(scan, config))
    ours_normal_ms = _median_ms(lambda: normal_ratio(scan.xyz))
    knn = _knn_side_by_side(scan.xyz.astype(np.float64))

    points = scan.xyz
    t = time.perf_counter()
    distances, indices = NearestNeighbors(n_neighbors=16, algorithm="kd_tree").fit(points).kneighbors(points)
    knn_ms = 1000 * (time.perf_counter() - t)
    which = np.random.default_rng(0).choice(n, SUBSAMPLE, replace=False)
    t = time.perf_counter()
    released_values = _released_normal_loop(points, distances, indices, which)
    loop_ms = 1000 * (time.perf_counter() - t) * n / SUBSAMPLE
    rows, cols = pixel_coordinates(points, scan.fields["ring"], config)
    image = np.zeros((128, 1022), np.float32)
    t = time.perf_counter()
    _released_pool_loop(rows, cols, scan.fields["reflectivity"], which, image)
    pool_ms = 1000 * (time.perf_counter() - t) * n / SUBSAMPLE * 3  # three channels
    resize_ms = 3 * _median_ms(lambda: cv2.resize(image, (1022, 126), interpolation=cv2.INTER_AREA))
    released_normal_ms = knn_ms + loop_ms
    released_ms = released_normal_ms + pool_ms + resize_ms

    # equal output: our per-point values on the subsample against the released loop's
    deviation = np.abs(normal_ratio(points)[which] - released_values)
    print(f"\nrange image, real OS2-128 scan ({n:,} points; {_machine()}):"
          f"\n  lprbench exact:            {ours_ms:7.1f} ms median wall, {ours_cpu:.1f} ms CPU "
          f"(normal ratio alone {ours_normal_ms:.1f} ms wall)"
          f"\n  released structure:        {released_ms:7.1f} ms (k-NN {knn_ms:.0f} + SVD loop {loop_ms:.0f} "
          f"[from {SUBSAMPLE} points] + pooling loops {pool_ms:.0f} + resizes {resize_ms:.1f})"
          f"\n  ratio:                     {released_ms / ours_cpu:7.1f}x whole image by CPU time (the released "
          f"loops are single-threaded: wall = CPU), {released_ms / ours_ms:.1f}x by wall time, "
          f"{released_normal_ms / ours_normal_ms:.1f}x normal ratio alone"
          f"\n  k-NN, CPU, interleaved: lprbench's leaf-shared search with the moments {knn['lprbench']:.1f} ms; "
          f"the query alone of FLANN's exact tree (OpenCV, float32) {knn['flann']:.1f} ms "
          f"({knn['flann'] / knn['lprbench']:.2f}x), of scipy's cKDTree {knn['ckdtree']:.1f} ms "
          f"({knn['ckdtree'] / knn['lprbench']:.2f}x)"
          f"\n  per-point normal ratio vs released loop on the subsample: max |dev| {deviation.max():.2e} "
          f"(0-255 scale), within 0.01: {(deviation <= 0.01).mean():.4f}")
    assert (deviation <= 0.01).mean() >= 0.999


def _knn_side_by_side(points: np.ndarray, k: int = 15) -> dict:
    """Median CPU ms, interleaved in this process, of lprbench's k-NN (with the neighbourhood moments it
    returns) and of the k + 1 nearest by the fastest library trees measured (their trees built beforehand:
    only the query is timed, which favours them)."""
    from scipy.spatial import cKDTree

    flann = cv2.flann_Index(points.astype(np.float32), {"algorithm": 4, "leaf_max_size": 32})  # single k-d tree
    tree = cKDTree(points, leafsize=32, balanced_tree=False)
    runs = {"lprbench": lambda: neighbourhoods(points, k),
            "flann": lambda: flann.knnSearch(points.astype(np.float32), k + 1, params={"eps": 0.0}),
            "ckdtree": lambda: tree.query(points, k=k + 1)}
    times = {name: [] for name in runs}
    for _ in range(5):
        for name, run in runs.items():
            c = time.process_time()
            run()
            times[name].append(1000 * (time.process_time() - c))
    return {name: statistics.median(t) for name, t in times.items()}


def test_range_image_approx(scan):
    exact = range_image(scan, preset("helipr-ouster"))
    occupied = exact[..., 1] > 0
    for window in ((3, 1), (4, 2)):
        config = dataclasses.replace(preset("helipr-ouster"), normal_method="approx", normal_window=window)
        ms, cpu = _medians(lambda: range_image(scan, config))
        approx = range_image(scan, config)
        np.testing.assert_array_equal(approx[..., :2], exact[..., :2])
        dev = np.abs(approx[..., 2] - exact[..., 2])[occupied]
        print(f"\nrange image, approximate normal ratio, window {window} ({_machine()}): {ms:.1f} ms median wall, "
              f"{cpu:.1f} ms CPU; normal channel vs exact over occupied pixels: mean |dev| {dev.mean():.2f}, "
              f"median {np.median(dev):.2f}, p90 {np.percentile(dev, 90):.2f}, p99 {np.percentile(dev, 99):.1f}, "
              f"within 1.0: {(dev <= 1).mean():.3f}")


def test_bev(scan):
    for config in (BEVConfig(), BEVConfig(voxel_anchor="grid")):
        ms, cpu = _medians(lambda: bev_image(scan, config))
        print(f"\nBEV ({config.voxel_anchor} voxels), real OS2-128 scan: {ms:.1f} ms median wall, {cpu:.1f} ms CPU "
              f"({_machine()})")


def test_structured_knn_certificate(scan):
    """How much of the scan a raster-window k-NN could certify exact by the angular bound (issue 10's idea,
    measured, not adopted). Candidates: the points of a window of +-A ring rows x +-B columns (1024 columns of
    0.35 degrees) around a point p; any other point q lies at an angle >= theta from p, with theta the smaller
    of the elevation gap to the rows outside (from the rows' measured elevation extents: rings overlap in
    elevation) and, for q in the band of rows but outside the columns, arccos(1 - cos e_p cos E (1 - cos da))
    (da the azimuth gap to the window's column edges, E the largest |elevation| of the scan); so |p - q| >=
    |p| sin(min(theta, 90 deg)). The window's k + 1 nearest are the exact ones iff the true k + 1-th distance
    (from cKDTree) is below that bound, so the fraction printed is what such a search certifies, the rest
    needing a larger window or the k-d tree."""
    from scipy.spatial import cKDTree

    points = scan.xyz.astype(np.float64)
    ring = scan.fields["ring"].astype(np.int64)
    rings = int(ring.max()) + 1
    kth = cKDTree(points).query(points, k=16)[0][:, -1]
    r = np.linalg.norm(points, axis=1)
    elevation = np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1]))
    azimuth = np.mod(np.arctan2(points[:, 1], points[:, 0]), 2 * np.pi) / (2 * np.pi) * 1024
    column_offset = azimuth - np.floor(azimuth)  # position of p inside its column, in columns
    low, high = np.full(rings, np.inf), np.full(rings, -np.inf)
    np.minimum.at(low, ring, elevation)
    np.maximum.at(high, ring, elevation)
    highest_below = np.maximum.accumulate(high[::-1])[::-1]  # over rings >= i (ring numbers grow downwards)
    lowest_above = np.minimum.accumulate(low)  # over rings <= i
    widest = np.abs(elevation).max()
    lines = []
    for a, b in ((3, 3), (5, 3), (8, 4), (12, 6), (16, 8)):
        below = np.where(ring + a + 1 < rings, highest_below[np.minimum(ring + a + 1, rings - 1)], -np.inf)
        above = np.where(ring - a - 1 >= 0, lowest_above[np.maximum(ring - a - 1, 0)], np.inf)
        theta_e = np.maximum(np.minimum(elevation - below, above - elevation), 0.0)
        gap = np.minimum(column_offset + b, b + 1 - column_offset) * 2 * np.pi / 1024
        theta_a = np.arccos(1 - np.cos(elevation) * np.cos(widest) * (1 - np.cos(gap)))
        bound = r * np.sin(np.minimum(np.minimum(theta_e, theta_a), np.pi / 2))
        certified = (kth < bound) | ((kth > 15.0) & (bound > 15.0))  # beyond 15 m the value is fixed anyway
        lines.append(f"+-{a} rows x +-{b} columns ({(2 * a + 1) * (2 * b + 1)} candidate pixels): "
                     f"{certified.mean():.3f}")
    print("\nstructured k-NN by the angular bound, real OS2-128 scan, fraction of points certified exact:\n  "
          + "\n  ".join(lines))
