"""The MulRan adapter against folders written byte by byte: rings by index, both layouts, base->LiDAR poses."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from datafixtures import mulran_column_scan, mulran_sequence, pose, rx, ry, rz
from lprbench.data import load_dataset

T0 = 1_566_000_000_000_000_000
# large global coordinates, as MulRan's: float64 must survive
ORIGIN = np.array([353_123.123456789, 4_026_456.987654321, 19.5])


def _community_extrinsic():
    d = math.radians
    return pose(rz(d(179.6654)) @ ry(d(0.0003)) @ rx(d(0.0001)), [1.7042, -0.021, 1.8047])


def _sequence(root, name="DCC01", raw_layout=False, n=4, data_stamp=None):
    stamps = [T0 + i * 100_000_000 for i in range(n)]
    returns = {3: (5.0, 1.0, 0.5, 300.0), 64 + 10: (-2.0, 4.0, 1.0, 5000.0), 127: (0.5, -7.0, -1.25, 1.0)}
    scans = [mulran_column_scan(2, returns) for _ in range(n)]
    # poses at other instants than the scans (every 50 ms, offset by 20 ms): interpolation is needed
    pose_stamps = [T0 - 20_000_000 + k * 50_000_000 for k in range(2 * n + 2)]
    base = [pose(rz(0.1 * k), ORIGIN + [2.0 * k, 0.5 * k, 0.0]) for k in range(len(pose_stamps))]
    return mulran_sequence(root, name, stamps, scans, pose_stamps, base, raw_layout=raw_layout,
                           data_stamp=data_stamp), base, pose_stamps


@pytest.mark.parametrize("raw_layout", [False, True])
def test_rings_by_index_and_no_returns_dropped(tmp_path, raw_layout):
    _sequence(tmp_path, raw_layout=raw_layout)
    ds = load_dataset(f"mulran:{tmp_path}/DCC01")
    s = ds.sessions[0]
    assert (s.name, s.place, s.sensor, s.format, s.fields) == ("DCC01", "DCC", "os1-64", "mulran",
                                                              ("intensity", "ring"))
    scan = s.load(0)
    np.testing.assert_array_equal(scan.xyz, [[5.0, 1.0, 0.5], [-2.0, 4.0, 1.0], [0.5, -7.0, -1.25]])
    np.testing.assert_array_equal(scan.fields["ring"], [3, 10, 63])  # index mod 64, before dropping zeros
    np.testing.assert_array_equal(scan.fields["intensity"], [300.0, 5000.0, 1.0])
    assert not ds.params.accumulate


def test_poses_are_interpolated_base_times_extrinsic(tmp_path):
    _, base, pose_stamps = _sequence(tmp_path)
    s = load_dataset(f"mulran:{tmp_path}/DCC01").sessions[0]
    assert s.poses.dtype == np.float64
    # scan 1 at T0 + 100 ms lies 2/5 of the way from the pose at T0 + 80 ms (k = 2) to T0 + 130 ms (k = 3)
    w = 0.4
    B = pose(rz(0.1 * (2 + w)), ORIGIN + [2.0 * (2 + w), 0.5 * (2 + w), 0.0])
    expected = B @ _community_extrinsic()
    # float64 epoch seconds resolve ~0.24 us: at this fixture's 2 rad/s and 41 m/s that allows ~5e-7 rad, ~1e-5 m
    np.testing.assert_allclose(s.poses[1][:3, :3], expected[:3, :3], atol=2e-6)
    np.testing.assert_allclose(s.poses[1][:3, 3], expected[:3, 3], rtol=0, atol=3e-5)
    # a point of the scan reaches the world through base x extrinsic
    p = np.array([5.0, 1.0, 0.5])
    np.testing.assert_allclose(s.poses[1][:3, :3] @ p + s.poses[1][:3, 3], (expected @ np.append(p, 1))[:3],
                               atol=3e-5)
    ident = load_dataset(f"mulran:{tmp_path}/DCC01?extrinsic=identity&association=nearest").sessions[0]
    np.testing.assert_allclose(ident.poses[1], base[2], atol=1e-9)  # nearest: T0 + 80 ms
    assert ident.params["base_to_lidar_xyz_rpy_deg"] == [0.0] * 6


def test_sessions_and_data_stamp_cross_check(tmp_path, caplog):
    _sequence(tmp_path, "DCC01")
    _sequence(tmp_path, "DCC02", raw_layout=True,
              data_stamp=[(T0, "ouster"), (T0 + 5, "radar"), (T0 + 100_000_000, "ouster"), (T0 + 42, "ouster")])
    with caplog.at_level(logging.WARNING, logger="lprbench.data"):
        ds = load_dataset(f"mulran:{tmp_path}?sessions=DCC01,DCC02")
    assert [s.name for s in ds.sessions] == ["DCC01", "DCC02"]
    assert len({s.pose_frame for s in ds.sessions}) == 1
    assert ds.name == "mulran-DCC"
    assert "1 ouster scan(s) listed here have no file" in caplog.text and f"{T0 + 42}.bin" in caplog.text
