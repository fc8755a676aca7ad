"""Rotations, pose tables and the association of scans with poses, against hand-built cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from datafixtures import axis_angle, pose, rx, ry, rz
from lprbench.data.poses import (Association, associate, euler_to_rotation, invert, pose_from_xyz_rpy,
                                 quaternion_to_rotation, read_table, rotation_to_quaternion)
from lprbench.errors import DataError, UsageError


def test_quaternion_x_y_z_w_matches_rodrigues():
    rng = np.random.default_rng(0)
    for _ in range(20):
        axis, angle = rng.normal(size=3), rng.uniform(-math.pi, math.pi)
        R, q = axis_angle(axis, angle)
        np.testing.assert_allclose(quaternion_to_rotation(np.array([q]))[0], R, atol=1e-12)
        # a non-unit quaternion is the same rotation
        np.testing.assert_allclose(quaternion_to_rotation(np.array([q]) * 3.0)[0], R, atol=1e-12)
        back = rotation_to_quaternion(R[None])[0]
        np.testing.assert_allclose(np.abs(back @ np.array(q)), 1.0, atol=1e-12)


def test_euler_is_rz_ry_rx():
    roll, pitch, yaw = 0.3, -0.2, 2.5
    np.testing.assert_allclose(euler_to_rotation(roll, pitch, yaw), rz(yaw) @ ry(pitch) @ rx(roll), atol=1e-12)
    T = pose_from_xyz_rpy(1, 2, 3, 10, 20, 30)
    np.testing.assert_allclose(T[:3, :3], rz(math.radians(30)) @ ry(math.radians(20)) @ rx(math.radians(10)),
                               atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(invert(T) @ T, np.eye(4), atol=1e-12)


def _poses_along_x(xs, yaws=None):
    yaws = yaws if yaws is not None else [0.0] * len(xs)
    return np.stack([pose(rz(y), [x, 0, 0]) for x, y in zip(xs, yaws)])


def test_nearest_within_tolerance_and_drop():
    pose_times = np.array([0.0, 1.0, 2.0, 3.0])
    poses = _poses_along_x([0, 10, 20, 30])
    scans = np.array([0.04, 0.96, 1.5, 2.2, 3.05, 3.5])
    kept, got = associate(scans, pose_times, poses, Association("nearest", 0.1))
    assert kept.tolist() == [0, 1, 4]
    assert got[:, 0, 3].tolist() == [0, 10, 30]
    kept, got = associate(scans, pose_times, poses, Association("nearest", 0.3))
    assert kept.tolist() == [0, 1, 3, 4]
    assert got[:, 0, 3].tolist() == [0, 10, 20, 30]


def test_interpolation_linear_and_slerp():
    pose_times = np.array([0.0, 1.0])
    poses = np.stack([pose(np.eye(3), [0, 0, 0]), pose(rz(math.pi / 2), [10, 4, 0])])
    kept, got = associate(np.array([0.25, 0.95]), pose_times, poses, Association("interpolate", 0.5))
    assert kept.tolist() == [0, 1]
    np.testing.assert_allclose(got[0][:3, 3], [2.5, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(got[0][:3, :3], rz(math.pi / 8), atol=1e-12)
    np.testing.assert_allclose(got[1][:3, :3], rz(0.95 * math.pi / 2), atol=1e-12)


def test_interpolation_keeps_the_tolerance_and_never_extrapolates():
    pose_times = np.array([0.0, 1.0])
    poses = _poses_along_x([0, 10])
    kept, got = associate(np.array([0.5, 1.05, -0.2]), pose_times, poses, Association("interpolate", 0.1))
    assert kept.tolist() == [1]  # 0.5 is 0.5 s from both poses; -0.2 too far before the first
    np.testing.assert_allclose(got[0][:3, 3], [10, 0, 0])  # the end pose, not 10.5


def test_association_options():
    assert Association.from_options({}, "nearest") == Association("nearest", 0.1)
    assert Association.from_options({"association": "interpolate", "tolerance": "0.02"}, "nearest") == \
        Association("interpolate", 0.02)
    with pytest.raises(UsageError, match="nearest"):
        Association.from_options({"association": "spline"}, "nearest")
    with pytest.raises(UsageError, match="tolerance"):
        Association.from_options({"tolerance": "-1"}, "nearest")


def test_read_table_skips_header_comments_and_names_lines(tmp_path):
    p = tmp_path / "t.txt"
    p.write_text("timestamp x y\n# comment\n\n1 2 3\n4 5 6\n")
    values, lines = read_table(p, 3, delimiter=None, what="table")
    assert values.tolist() == [[1, 2, 3], [4, 5, 6]]
    assert lines.tolist() == [4, 5]
    p.write_text("1 2 3\n4 5\n")
    with pytest.raises(DataError, match=r"t\.txt, line 2: expected 3 space-separated numbers, found 2"):
        read_table(p, 3, delimiter=None, what="table")
    p.write_text("1,2,3\n4,5,6\n7,x,9\n")
    with pytest.raises(DataError, match=r"line 3: not a number: 'x'"):
        read_table(p, 3, delimiter=",", what="table")
