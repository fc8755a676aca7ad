"""The NCLT adapter: raw scaling, laser ids to rings, NED body poses composed with the Velodyne extrinsic, and
the z-up rotation checked against a hand-built case."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from datafixtures import nclt_date, nclt_raw, pose, rx, ry, rz
from lprbench.data import load_dataset

U0 = 1_326_030_975_000_000  # 2012-01-08, microseconds
BODY = dict(x=10.0, y=20.0, z=-2.0, roll=0.02, pitch=-0.01, heading=0.5)  # NED: z = -2 is 2 m up


def _gt_rows(n=40, nan_rows=3):
    """100 Hz ground truth from U0 - 50 ms, the body moving north 1 m/s; the first rows are NaN."""
    rows = []
    for k in range(n):
        ut = U0 - 50_000 + k * 10_000
        if k < nan_rows:
            rows.append((ut, "nan", "nan", "nan", "nan", "nan", "nan"))
            continue
        dt = (ut - U0) / 1e6
        rows.append((ut, BODY["x"] + dt, BODY["y"], BODY["z"], BODY["roll"], BODY["pitch"], BODY["heading"]))
    return rows


def _scan():
    # a Velodyne-frame point (z down) at exactly representable raw values, then two more with other laser ids
    return [(nclt_raw(3.0), nclt_raw(-1.5), nclt_raw(0.8), 200, 0),
            (nclt_raw(-10.0), nclt_raw(4.0), nclt_raw(1.0), 17, 1),
            (nclt_raw(0.5), nclt_raw(0.25), nclt_raw(-0.5), 255, 31),
            (nclt_raw(1.0), nclt_raw(1.0), nclt_raw(1.0), 9, 6)]


def test_hand_built_ned_point_lands_at_the_z_up_world_point(tmp_path, caplog):
    nclt_date(tmp_path, "2012-01-08", [U0, U0 + 100_000], [_scan(), _scan()], _gt_rows())
    with caplog.at_level(logging.WARNING, logger="lprbench.data"):
        ds = load_dataset(f"nclt:{tmp_path}/2012-01-08")
    assert "skipped 3 ground-truth row(s) with NaN" in caplog.text and "line 1" in caplog.text
    s = ds.sessions[0]
    assert (s.name, s.sensor, s.format, s.fields) == ("2012-01-08", "hdl-32e", "nclt", ("intensity", "ring"))
    np.testing.assert_allclose(s.timestamps, [U0 / 1e6, U0 / 1e6 + 0.1])
    scan = s.load(0)

    # z-up sensor-frame points are R_x(pi) of the z-down ones: (x, -y, -z)
    np.testing.assert_allclose(scan.xyz[0], [3.0, 1.5, -0.8], atol=1e-5)

    d = math.radians
    T_wb = pose(rz(BODY["heading"]) @ ry(BODY["pitch"]) @ rx(BODY["roll"]), [BODY["x"], BODY["y"], BODY["z"]])
    T_bv = pose(rz(d(-90.703)) @ ry(d(0.166)) @ rx(d(0.807)), [0.002, -0.004, -0.957])
    p_ned = (T_wb @ T_bv @ np.array([3.0, -1.5, 0.8, 1.0]))[:3]
    expected = np.array([p_ned[0], -p_ned[1], -p_ned[2]])  # R_x(pi) of the NED world point
    T = s.poses[0]
    np.testing.assert_allclose(T[:3, :3] @ scan.xyz[0] + T[:3, 3], expected, atol=1e-5)
    assert np.isclose(np.linalg.det(T[:3, :3]), 1.0)  # a rotation, not a mirror
    # z is up: the Velodyne sits 0.957 m above a body 2 m above the datum
    assert abs(T[2, 3] - 2.957) < 0.02
    # and the world's north/east map to +x / -y: the body moved north by 0.1 m between the scans
    np.testing.assert_allclose(s.poses[1][:3, 3] - s.poses[0][:3, 3], [0.1, 0.0, 0.0], atol=1e-9)


def test_laser_ids_map_to_elevation_ordered_rings(tmp_path):
    nclt_date(tmp_path, "2012-01-15", [U0], [_scan()], _gt_rows(), gt_in_date_folder=True)
    scan = load_dataset(f"nclt:{tmp_path}/2012-01-15").sessions[0].load(0)
    # HDL-32E: even ids are the 16 lowest beams in order (-30.67 .. -10.67), odd ids the 16 highest
    ring = [i // 2 if i % 2 == 0 else 16 + i // 2 for i in (0, 1, 31, 6)]
    assert scan.fields["ring"].tolist() == ring == [0, 16, 31, 3]
    np.testing.assert_array_equal(scan.fields["intensity"], [200, 17, 255, 9])
    np.testing.assert_allclose(scan.xyz[1], [-10.0, -4.0, -1.0], atol=1e-5)


def test_several_dates_share_one_frame_and_accumulate(tmp_path):
    for date in ("2012-01-08", "2012-01-22"):
        nclt_date(tmp_path, date, [U0 + k * 100_000 for k in range(3)], [_scan()] * 3, _gt_rows(60))
    ds = load_dataset(f"nclt:{tmp_path}?sessions=2012-01-08,2012-01-22")
    assert len({s.pose_frame for s in ds.sessions}) == 1
    assert ds.params.accumulate  # as the paper for NCLT
    sub = ds.frames[0].load(0)
    assert sub.accumulated and set(sub.fields) == {"intensity"}
    assert ds.sessions[0].params["body_to_velodyne_xyz_rpy_deg"] == [0.002, -0.004, -0.957, 0.807, 0.166, -90.703]
    with pytest.raises(Exception, match="ground truth of 2012-02-02 not found"):
        (tmp_path / "2012-02-02" / "velodyne_sync").mkdir(parents=True)
        (tmp_path / "2012-02-02" / "velodyne_sync" / f"{U0}.bin").write_bytes(b"")
        load_dataset(f"nclt:{tmp_path}/2012-02-02")
