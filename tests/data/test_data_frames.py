"""Keyframe selection against a slow reference, submap membership, and accumulation geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from datafixtures import pose, rx, rz, to_frame
from lprbench.data.frames import Frames, SubmapParams, select_keyframes, submap_members, voxel_downsample
from lprbench.data.types import Scan, Session


def reference_keyframes(positions, distance):
    """The definition, written as the plain loop."""
    kept = [0]
    for i in range(1, len(positions)):
        if np.linalg.norm(positions[i] - positions[kept[-1]]) > distance:
            kept.append(i)
    return kept


def test_keyframes_hand_case():
    xs = [0, 1, 2, 3, 3.5, 4, 7, 7.1]
    positions = np.array([[x, 0, 0] for x in xs], float)
    assert select_keyframes(positions, 3.0).tolist() == [0, 4, 6]  # 3.0 is not more than 3 m


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("distance", [0.0, 0.5, 3.0, 10.0])
def test_keyframes_match_reference(seed, distance):
    rng = np.random.default_rng(seed)
    n = 3000
    steps = rng.normal(scale=rng.choice([0.05, 0.3, 2.0]), size=(n, 3))
    steps[rng.random(n) < 0.3] = 0.0  # stops
    if seed % 2:
        t = np.linspace(0, 6 * math.pi, n)  # loops over the same ground, distances grow and shrink
        positions = np.stack([30 * np.cos(t), 30 * np.sin(t), 0 * t], axis=1) + np.cumsum(steps * 0.01, axis=0)
    else:
        positions = np.cumsum(steps, axis=0)
    assert select_keyframes(positions, distance).tolist() == reference_keyframes(positions, distance)


def test_keyframes_degenerate():
    assert select_keyframes(np.zeros((0, 3)), 3.0).tolist() == []
    assert select_keyframes(np.zeros((1, 3)), 3.0).tolist() == [0]
    assert select_keyframes(np.zeros((50, 3)), 3.0).tolist() == [0]
    assert select_keyframes(np.zeros((5, 3)), 0.0).tolist() == [0]


def test_submap_members_window_and_stationary():
    t = np.arange(12, dtype=float)  # 1 Hz
    x = np.array([0, 1, 2, 3, 3, 3.05, 3.1, 4, 5, 6, 7, 8], float)
    positions = np.stack([x, 0 * x, 0 * x], axis=1)
    # keyframe 8 (t = 8), window 5 s -> scans 3..8; walking back, 6 is taken and 5, 4, 3 stand within 0.5 m of it
    assert submap_members(t, positions, 8, 5.0, 0.5).tolist() == [6, 7, 8]
    assert submap_members(t, positions, 8, 5.0, 0.0).tolist() == [3, 4, 5, 6, 7, 8]
    assert submap_members(t, positions, 1, 5.0, 0.0).tolist() == [0, 1]
    assert submap_members(t, positions, 0, 5.0, 0.0).tolist() == [0]


@pytest.mark.parametrize("seed", range(4))
def test_submap_members_match_reference(seed):
    rng = np.random.default_rng(seed)
    n = 400
    t = np.cumsum(rng.uniform(0.05, 0.15, n))
    steps = rng.normal(scale=0.2, size=(n, 3))
    steps[rng.random(n) < 0.4] = 0.0
    positions = np.cumsum(steps, axis=0)
    for keyframe in rng.integers(0, n, 20):
        taken = [keyframe]
        for i in range(keyframe - 1, -1, -1):
            if t[i] < t[keyframe] - 5.0:
                break
            if np.linalg.norm(positions[i] - positions[taken[-1]]) >= 0.1:
                taken.append(i)
        assert submap_members(t, positions, keyframe, 5.0, 0.1).tolist() == taken[::-1]


class MemorySession(Session):
    """A session held in memory, for geometry tests."""

    def __init__(self, poses, scans, times, fields=("intensity", "ring")):
        self.name, self.place, self.sensor, self.format = "mem", "mem", "vlp-16", "helipr-velodyne"
        self.pose_frame, self.fields, self.source = "mem", fields, ""
        self.poses = np.asarray(poses, float)
        self.timestamps = np.asarray(times, float)
        self._scans = scans

    def load(self, i):
        return self._scans[i]

    def scan_id(self, i):
        return f"s{i}"


def _world_point_session():
    """Three scans from different poses, each seeing the same world point P (and one point of its own)."""
    P = np.array([12.0, -3.0, 1.5])
    poses = [pose(rz(0.0), [0, 0, 0]), pose(rz(0.4) @ rx(0.05), [2, 1, 0.1]), pose(rz(-0.9), [4, 2.5, 0.3])]
    scans = []
    for i, T in enumerate(poses):
        own = to_frame(T, [i, 5.0, 0.0])
        xyz = np.stack([to_frame(T, P), own]).astype(np.float32)
        scans.append(Scan(xyz, {"intensity": np.array([1.0, 2.0 + i], np.float32),
                                "ring": np.array([3, 4], np.uint16)}, float(i), "vlp-16", "helipr-velodyne"))
    return P, poses, MemorySession(poses, scans, [0.0, 1.0, 2.0])


@pytest.mark.parametrize("reference, ref_index", [("keyframe", 2), ("last", 2), ("first", 0), ("middle", 1)])
def test_accumulated_point_lands_at_one_place(reference, ref_index):
    P, poses, session = _world_point_session()
    frames = Frames(session, keyframe_distance=1.0, accumulated=True,
                    submap=SubmapParams(window=5.0, reference=reference, stationary_threshold=0.1))
    assert frames.indices.tolist() == [0, 1, 2]
    k = 2
    scan = frames.load(k)
    assert scan.accumulated and len(scan) == 6
    assert set(scan.fields) == {"intensity"}  # rings mean nothing in a submap
    np.testing.assert_allclose(frames.poses[k], poses[ref_index])
    expected = to_frame(poses[ref_index], P)
    seen = scan.xyz[[0, 2, 4]]  # P from each of the three scans
    np.testing.assert_allclose(seen, np.tile(expected, (3, 1)), atol=1e-5)
    # and every point, mapped by the submap pose, is where it is in the world
    world = scan.xyz.astype(float) @ frames.poses[k][:3, :3].T + frames.poses[k][:3, 3]
    np.testing.assert_allclose(world[[1, 3, 5]], [[0, 5, 0], [1, 5, 0], [2, 5, 0]], atol=1e-5)
    assert scan.timestamp == 2.0
    assert frames.id(k) == "s2"


def test_single_scan_frames_are_the_scans():
    _, poses, session = _world_point_session()
    frames = Frames(session, keyframe_distance=3.0, accumulated=False)
    assert frames.indices.tolist() == [0, 2]  # scan 1 is 2.24 m from scan 0
    assert not frames.load(1).accumulated
    np.testing.assert_allclose(frames.positions, [[0, 0, 0], [4, 2.5, 0.3]])
    assert frames.load(1) is session.load(2)


def test_voxel_downsample_centroids():
    xyz = np.array([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [1.5, 0.2, 0.2]], np.float32)
    fields = {"intensity": np.array([1.0, 3.0, 5.0], np.float32), "reflectivity": np.array([10, 11, 20], np.uint16)}
    out, f = voxel_downsample(xyz, fields, 1.0)
    order = np.argsort(out[:, 0])
    np.testing.assert_allclose(out[order], [[0.2, 0.2, 0.2], [1.5, 0.2, 0.2]], atol=1e-6)
    np.testing.assert_allclose(f["intensity"][order], [2.0, 5.0])
    assert f["reflectivity"].dtype == np.uint16 and f["reflectivity"][order].tolist() == [10, 20]
