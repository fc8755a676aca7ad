"""The BEV image: hand-computed cases, the released BEVPlace pipeline (open3d voxel_down_sample + per-point
binning, written out here) and its behaviour under 90-degree rotations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from views_reference import read_ouster

from lprbench.data.types import Scan
from lprbench.errors import UsageError
from lprbench.views.bev import BEVConfig, bev_image

GRID = BEVConfig(voxel_anchor="grid")


def hand_cloud() -> np.ndarray:
    pts = [
        # cell (100, 100): x, y in [0, 0.4): three height voxels (z 0.1, 0.5, 0.9) and a second point in one
        (0.1, 0.1, 0.1), (0.1, 0.1, 0.5), (0.1, 0.1, 0.9), (0.15, 0.12, 0.12),
        # cell (101, 100): x in [-0.4, 0): one voxel -> dropped as a single
        (-0.1, 0.3, 0.0),
    ]
    # cell (88, 106): x = 5.0 -> floor(12.5) = 12, y = -2.1 -> floor(-5.25) = -6; twelve voxels -> capped at 10
    pts += [(5.0, -2.1, 0.2 + 0.4 * m) for m in range(12)]
    # cell (200, 1): x = -39.9 -> floor(-99.75) = -100, y = 39.9 -> 99; two voxels
    pts += [(-39.9, 39.9, 0.1), (-39.9, 39.9, 0.5)]
    # cell (1, 100): a single voxel at x = 39.99
    pts += [(39.99, 0.1, 0.0)]
    # outside the crop (|x|, |y|, |z| < 40 strictly)
    pts += [(40.0, 0.1, 0.0), (0.1, -40.0, 0.0), (0.1, 0.1, 45.0), (-41.0, 3.0, 1.0)]
    return np.array(pts, np.float32)


def test_hand_computed_counts():
    image = bev_image(hand_cloud(), GRID)
    assert image.shape == (201, 201) and image.dtype == np.float32
    expected = np.zeros((201, 201), np.float32)
    # max count 10 -> x 10 = 100 -> / 100 * 255; 3 -> 76.5 rounds (half to even) to 76; 2 -> 51
    expected[100, 100] = 76
    expected[88, 106] = 255
    expected[200, 1] = 51
    np.testing.assert_array_equal(image, expected)

    raw = bev_image(hand_cloud(), dataclasses.replace(GRID, quantize=False, drop_single=False))
    expected = np.zeros((201, 201), np.float32)
    expected[100, 100] = 76.5
    expected[88, 106] = 255
    expected[200, 1] = 51
    expected[101, 100] = 25.5
    expected[1, 100] = 25.5
    np.testing.assert_array_equal(raw, expected)


def test_centred_grid_cells():
    # centred: row = 100 - floor(x / 0.4 + 0.5); x = 0.1 -> 100, x = -0.1 -> 100, x = 0.3 -> 99
    cloud = np.array([(0.1, 0.1, 0.1), (-0.1, -0.1, 0.5), (0.3, 0.1, 0.1), (0.3, 0.1, 0.5)], np.float32)
    image = bev_image(cloud, dataclasses.replace(GRID, grid="centred", quantize=False))
    assert image[100, 100] == 255 and image[99, 100] == 255 and np.count_nonzero(image) == 2


def test_empty_and_scan_input():
    assert not bev_image(np.zeros((0, 3), np.float32)).any()
    assert not bev_image(np.array([[50.0, 0, 0]], np.float32)).any()  # nothing in the crop: zeros, not NaN
    cloud = hand_cloud()
    np.testing.assert_array_equal(bev_image(Scan(cloud)), bev_image(cloud))
    with pytest.raises(UsageError):
        BEVConfig(grid="corner")


def released_bev(points: np.ndarray) -> np.ndarray:
    """BEVPlace's getBEV, step by step as published: crop, open3d voxel_down_sample(0.4), per-point binning with
    a cap of 10, counts <= 1 -> 0, x 10, / max * 255, and the PNG round trip (uint8 rounding)."""
    import cv2
    import open3d as o3d

    p = points[(np.abs(points[:, 0]) < 40) & (np.abs(points[:, 1]) < 40) & (np.abs(points[:, 2]) < 40)]
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(p.astype(np.float64))
    voxels = np.asarray(cloud.voxel_down_sample(voxel_size=0.4).points)
    image = np.zeros((201, 201), np.uint8)
    for x, y, _ in voxels:
        col = 100 - int(np.floor(y / 0.4))
        row = 100 - int(np.floor(x / 0.4))
        if image[row, col] < 10:
            image[row, col] += 1
    image[image <= 1] = 0
    image = image * 10
    image = image / np.max(image) * 255
    ok, png = cv2.imencode(".png", image)  # float64 in, as cv2.imwrite gets it: OpenCV converts to uint8
    return cv2.imdecode(png, cv2.IMREAD_GRAYSCALE).astype(np.float32)


def test_min_bound_anchor_equals_released_pipeline(real_scan_path):
    rec = read_ouster(real_scan_path)
    xyz = np.stack([rec["x"], rec["y"], rec["z"]], 1)
    np.testing.assert_array_equal(bev_image(xyz), released_bev(xyz))
    rng = np.random.default_rng(3)
    cloud = np.concatenate([rng.uniform(-45, 45, (3000, 3)) * [1, 1, 0.1],
                            rng.normal([5, 5, 0], [0.3, 0.3, 1.5], (2000, 3))]).astype(np.float32)
    np.testing.assert_array_equal(bev_image(cloud), released_bev(cloud))


def test_png_rounding_is_half_to_even():
    import cv2

    values = np.array([[0.5, 1.5, 2.5, 76.5, 127.5, 254.5]])
    ok, png = cv2.imencode(".png", values)  # OpenCV's own float64 -> uint8 conversion
    assert np.rint(values).tolist() == [[0, 2, 2, 76, 128, 254]]
    assert cv2.imdecode(png, cv2.IMREAD_GRAYSCALE).tolist() == [[0, 2, 2, 76, 128, 254]]


def _turn(cloud: np.ndarray, quarter_turns: int) -> np.ndarray:
    """Rotate by quarter_turns * 90 degrees counter-clockwise about z — exact in floating point."""
    out = cloud.copy()
    for _ in range(quarter_turns):
        out = np.stack([-out[:, 1], out[:, 0], out[:, 2]], 1)
    return out


@pytest.fixture(scope="module")
def cloud():
    rng = np.random.default_rng(7)
    c = np.concatenate([rng.uniform(-45, 45, (20000, 3)) * [1, 1, 0.08],
                        rng.normal([12, -7, 0], [0.5, 0.5, 1.5], (3000, 3)),
                        rng.normal([-20, 3, 0], [2.0, 0.2, 1.0], (3000, 3))]).astype(np.float32)
    assert not (np.mod(c[:, :2] / 0.4, 1) == 0).any()  # no point on a cell boundary
    return c


def test_quarter_turns_rotate_the_active_part_exactly(cloud):
    base = bev_image(cloud, GRID)
    assert not base[0].any() and not base[:, 0].any()  # row 0 and column 0 need x or y >= 40 m
    for k in (1, 2, 3):
        turned = bev_image(_turn(cloud, k), GRID)
        np.testing.assert_array_equal(turned[1:, 1:], np.rot90(base[1:, 1:], k))
        assert not np.array_equal(turned, np.rot90(base, k))  # the whole 201 x 201 grid is off by a pixel


def test_quarter_turns_rotate_the_centred_grid_exactly(cloud):
    config = dataclasses.replace(GRID, grid="centred")
    base = bev_image(cloud, config)
    for k in (1, 2, 3):
        np.testing.assert_array_equal(bev_image(_turn(cloud, k), config), np.rot90(base, k))


def test_min_bound_voxels_are_not_rotation_equivariant(cloud):
    base = bev_image(cloud)
    turned = bev_image(_turn(cloud, 1))
    assert not np.array_equal(turned[1:, 1:], np.rot90(base[1:, 1:]))
