"""The normal ratio against a brute-force per-point reference (views_reference.normal_ratio_of)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from views_reference import normal_ratio_of, read_ouster

from lprbench.views.normal_ratio import log_scale, normal_ratio, normal_ratio_raster, singular_value_ratio


def shapes(seed: int = 0) -> np.ndarray:
    """Noisy plane, noisy line, a corner, a blob, and exactly flat / exactly straight pieces (thin
    neighbourhoods: the closed-form eigenvalues hand over to LAPACK there)."""
    rng = np.random.default_rng(seed)
    plane = np.c_[rng.uniform(0, 2, (300, 2)), rng.normal(0, 0.005, 300)] + [0, 0, 1]
    line = np.c_[rng.uniform(0, 3, 150), rng.normal(0, 0.002, (150, 2))] + [5, 0, 0]
    corner = np.r_[np.c_[rng.uniform(0, 1, (150, 2)), np.zeros(150)],
                   np.c_[rng.uniform(0, 1, 150), np.zeros(150), rng.uniform(0, 1, 150)]] + [0, 5, 0]
    blob = rng.normal([-5, -5, 0], 0.3, (200, 3))
    flat = np.c_[rng.uniform(0, 1, (150, 2)), np.zeros(150)] + [20, 20, 0]
    straight = np.c_[rng.uniform(0, 1, 100), np.zeros((100, 2))] + [-20, 20, 3]
    return np.concatenate([plane, line, corner, blob, flat, straight]).astype(np.float32)


def test_matches_per_point_reference():
    xyz = shapes()
    got = normal_ratio(xyz)
    want = np.array([normal_ratio_of(xyz, i) for i in range(len(xyz))])
    assert got.dtype == np.float32 and got.shape == (len(xyz),)
    assert np.abs(got - want).max() < 1e-3
    assert got.max() > 200  # the exactly flat and straight pieces reach the 1e-5 floor


def test_far_neighbourhoods_and_tiny_clouds():
    rng = np.random.default_rng(1)
    sparse = rng.uniform(-500, 500, (40, 3)).astype(np.float32)  # neighbours hundreds of metres apart
    np.testing.assert_array_equal(singular_value_ratio(sparse), np.full(40, 0.7))
    np.testing.assert_array_equal(normal_ratio(sparse), np.zeros(40, np.float32))  # log1p(0.7) < 0.7 -> 0
    np.testing.assert_array_equal(singular_value_ratio(sparse[:15]), np.full(15, 0.7))  # fewer than k + 1
    assert len(normal_ratio(np.zeros((0, 3), np.float32))) == 0


def test_duplicates_do_not_change_the_value():
    xyz = shapes(2)
    twice = np.concatenate([xyz, xyz[:50]])
    want = np.array([normal_ratio_of(twice, i) for i in range(len(twice))])
    assert np.abs(normal_ratio(twice) - want).max() < 1e-3


def test_log_scale_endpoints():
    e = math.e
    values = log_scale(np.array([0.7, 1.0, e ** 0.7 - 1, e ** 13 - 1, 1e9, e ** 6.85 - 1]))
    np.testing.assert_allclose(values, [0, 0, 0, 255, 255, 127.5], atol=1e-3)
    assert values.dtype == np.float32


def test_raster_approximation_on_a_regular_grid():
    # A plane sampled on a regular grid, one point per pixel: window neighbours are the true neighbours here
    # (the 3 x 7 window's 20 points hold the 15 nearest), so the approximation equals the exact value up to its
    # float32 moments.
    rng = np.random.default_rng(4)
    rows, cols = 12, 40
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    xyz = np.stack([10 + rng.normal(0, 0.003, i.shape), 0.05 * j, 0.1 * i], -1).reshape(-1, 3)[1:]
    r, c = i.ravel()[1:], j.ravel()[1:]  # pixel (0, 0) left empty
    approx = normal_ratio_raster(xyz, r, c, (rows, cols), window=(1, 3))
    assert approx.shape == (rows, cols) and approx[0, 0] == 0
    exact = np.r_[0, normal_ratio(xyz)].reshape(rows, cols)
    inner = np.zeros((rows, cols), bool)
    inner[3:-3, 6:-6] = True  # away from the sides (columns wrap: the grid is not a full turn)
    assert np.abs(approx[inner] - exact[inner]).max() < 0.01
    with pytest.raises(ValueError):
        normal_ratio_raster(xyz, r, c, (rows, cols), window=(1, 1))  # 8 neighbours < k = 15


def test_raster_approximation_on_the_real_scan(real_scan_path):
    """The approximation's deviation from the exact channel, as documented in lprbench/views/__init__.py."""
    rec = read_ouster(real_scan_path)
    xyz = np.stack([rec["x"], rec["y"], rec["z"]], 1)
    a = np.arctan2(xyz[:, 1], xyz[:, 0])
    a = np.where(a < 0, a + np.float32(2 * np.pi), a)
    col = (a / np.float32(2 * np.pi) * np.float32(1021)).astype(int)
    keep = col < 1021
    xyz, row, col = xyz[keep], rec["ring"][keep].astype(int), col[keep]
    exact = np.zeros((128, 1021), np.float32)
    np.maximum.at(exact, (row, col), normal_ratio(xyz))
    occupied = np.zeros((128, 1021), bool)
    occupied[row, col] = True
    deviation = np.abs(normal_ratio_raster(xyz, row, col, (128, 1021)) - exact)[occupied]
    print(f"\napprox (3, 1) window: mean |dev| {deviation.mean():.2f}, median {np.median(deviation):.2f}, "
          f"p90 {np.percentile(deviation, 90):.2f}, within 1: {(deviation < 1).mean():.3f}")
    assert deviation.mean() < 15 and np.median(deviation) < 7


def test_threads_do_not_change_results():
    xyz = np.concatenate([shapes(seed) for seed in range(10)])  # more than one block of points
    np.testing.assert_array_equal(normal_ratio(xyz, workers=1), normal_ratio(xyz, workers=2))
    rows, cols = np.divmod(np.arange(len(xyz)), 600)
    args = (xyz, rows, cols, (int(rows.max()) + 1, 600))
    np.testing.assert_array_equal(normal_ratio_raster(*args, workers=1), normal_ratio_raster(*args, workers=2))


@pytest.mark.parametrize("offset", [1e5, 1e7])
def test_float64_input_far_from_the_origin(offset):
    # The k-NN and the moments work on float64 coordinate differences. In float32, 1e5 m out, rounding would
    # move points by ~4 mm, more than the gaps between neighbours of the shapes, and 1e7 m out it would merge
    # whole shapes into a few points.
    xyz = shapes().astype(np.float64) + [offset, -offset, 0.0]
    want = np.array([normal_ratio_of(xyz, i) for i in range(len(xyz))])
    assert np.abs(normal_ratio(xyz) - want).max() < 1e-3


@pytest.mark.parametrize("n", [16, 17, 18])
def test_clouds_of_just_over_k_points(n):
    xyz = shapes()[:n]
    want = np.array([normal_ratio_of(xyz, i) for i in range(n)])
    assert np.abs(normal_ratio(xyz) - want).max() < 1e-3
