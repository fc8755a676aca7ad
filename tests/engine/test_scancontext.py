"""Scan Context against slow references written from the paper (Kim & Kim, IROS 2018) and the authors' C++."""

from __future__ import annotations

import math

import numpy as np
import pytest
from engine_worlds import HEIGHT, SENSOR, pillar_world, rot_z, scan_at

from lprbench.data.types import Scan
from lprbench.errors import UsageError
from lprbench.methods.registry import create_method
from lprbench.methods.scancontext import ScanContextSearch


def reference_descriptor(xyz: np.ndarray, h: float, rings=20, sectors=60, max_radius=80.0) -> np.ndarray:
    """Point by point, as SCManager::makeScancontext: ring = ceil(r / R * Nr), sector = ceil(theta / 360 * Ns),
    both clamped to [1, N] and 1-based; maximum of z + h; empty bins 0."""
    desc = np.full((rings, sectors), -1000.0)
    for x, y, z in xyz.astype(np.float64):
        r = math.hypot(x, y)
        if r > max_radius:
            continue
        theta = math.degrees(math.atan2(y, x)) % 360.0
        ring = max(min(rings, math.ceil(r / max_radius * rings)), 1)
        sector = max(min(sectors, math.ceil(theta / 360.0 * sectors)), 1)
        desc[ring - 1, sector - 1] = max(desc[ring - 1, sector - 1], z + h)
    desc[desc == -1000.0] = 0.0
    return desc


def reference_distance(q: np.ndarray, c: np.ndarray) -> tuple[float, int]:
    """Paper eq. (5)-(6): min over column shifts n of 1 - mean over non-empty column pairs of the cosine between
    column j of the query and column j of the candidate shifted right by n (circshift)."""
    best, best_shift = math.inf, 0
    for n in range(q.shape[1]):
        shifted = np.roll(c, n, axis=1)  # circshift: column j moves to j + n
        nq, ns = np.linalg.norm(q, axis=0), np.linalg.norm(shifted, axis=0)
        both = (nq > 0) & (ns > 0)
        cosines = (q[:, both] * shifted[:, both]).sum(axis=0) / (nq[both] * ns[both])
        d = 1.0 - cosines.mean() if both.any() else 1.0
        if d < best:
            best, best_shift = d, n
    return best, best_shift


def reference_search(db: np.ndarray, queries: np.ndarray, k: int, prefix, candidates=10):
    """Ring key = row mean; the `max(k, candidates)` nearest ring keys among the allowed rows (brute force),
    re-ranked by reference_distance."""
    out = []
    for qi, q in enumerate(queries):
        allowed = len(db) if prefix is None else int(prefix[qi])
        keys = db[:allowed].mean(axis=2)
        d = np.linalg.norm(keys - q.mean(axis=1), axis=1)
        pool = np.argsort(d, kind="stable")[:max(k, candidates)]
        scored = sorted(((reference_distance(q, db[j]), j) for j in pool), key=lambda t: t[0][0])
        out.append([(j, dist, shift) for (dist, shift), j in scored[:k]])
    return out


@pytest.fixture(scope="module")
def world():
    return pillar_world(3)


@pytest.fixture(scope="module")
def scans(world):
    rng = np.random.default_rng(1)
    poses = []
    for i in range(40):
        T = np.eye(4)
        T[:3, :3] = rot_z(0.37 * i)
        T[:2, 3] = [2.0 * i - 40.0, 5.0 * math.sin(i)]
        poses.append(T)
    return [Scan(scan_at(world, T, rng), sensor=SENSOR) for T in poses]


def test_descriptor_matches_point_by_point_reference(scans):
    m = create_method("scancontext")
    got = m.describe(scans[:3])
    assert got.shape == (3, 1200) and got.dtype == np.float32
    for g, s in zip(got, scans[:3]):
        np.testing.assert_allclose(g.reshape(20, 60), reference_descriptor(s.xyz, HEIGHT), rtol=0, atol=1e-5)


def test_descriptor_bins_by_hand():
    m = create_method("scancontext", {"sensor_height": "2.0"})
    # r = 1 m at 3 deg -> ring 0 sector 0; r = 4.5 m at 90 deg -> ring 1, sector ceil(15) - 1 = 14;
    # r = 79.9 m at 359 deg -> ring 19 sector 59; r = 81 m is dropped
    pts = np.array([[math.cos(math.radians(3)), math.sin(math.radians(3)), 0.5],
                    [math.cos(math.radians(3)), math.sin(math.radians(3)), -0.5],
                    [0.0, 4.5, 1.0],
                    [79.9 * math.cos(math.radians(359)), 79.9 * math.sin(math.radians(359)), 3.0],
                    [81.0, 0.0, 9.0]], np.float32)
    d = m.describe([Scan(pts)])[0].reshape(20, 60)
    expected = np.zeros((20, 60))
    expected[0, 0], expected[1, 14], expected[19, 59] = 2.5, 3.0, 5.0
    np.testing.assert_allclose(d, expected, atol=1e-6)


def test_sensor_height_comes_from_the_preset_and_is_required_without_one():
    pts = np.array([[5.0, 0.0, 0.0]], np.float32)
    m = create_method("scancontext")
    assert m.describe([Scan(pts, sensor="hdl-32e")])[0].max() == pytest.approx(1.2)
    with pytest.raises(UsageError, match="sensor_height"):
        m.describe([Scan(pts)])


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0, 93.0, 181.0, 275.5, -47.0])
def test_rotated_scan_gets_its_yaw_within_a_sector(scans, yaw_deg):
    m = create_method("scancontext")
    base = scans[5]
    rotated = Scan((base.xyz.astype(np.float64) @ rot_z(math.radians(yaw_deg)).T).astype(np.float32), sensor=SENSOR)
    d = m.describe([base, rotated])
    ids, dist, yaw = m.search().search(d[:1], d[1:], k=1)
    assert ids[0, 0] == 0
    error = (math.degrees(yaw[0, 0]) - yaw_deg + 180.0) % 360.0 - 180.0
    assert abs(error) <= 6.0 + 1e-6  # one sector
    if yaw_deg % 6 == 0:  # a whole number of sectors: the bins move as a block
        assert dist[0, 0] < 0.02


def test_identical_scans_have_distance_zero(scans):
    m = create_method("scancontext")
    d = m.describe(scans[:4])
    ids, dist, yaw = m.search().search(d, d, k=1)
    np.testing.assert_array_equal(ids[:, 0], np.arange(4))
    np.testing.assert_allclose(dist[:, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(yaw[:, 0], 0.0)


def _check_against_reference(d, queries, k, prefix, candidates=10):
    search = ScanContextSearch(candidates=candidates)
    ids, dist, yaw = search.search(d, queries, k, prefix)
    ref = reference_search(d.reshape(-1, 20, 60).astype(np.float64), queries.reshape(-1, 20, 60).astype(np.float64),
                           k, prefix, candidates)
    for qi, rows in enumerate(ref):
        n = len(rows)
        assert (ids[qi, n:] == -1).all() and np.isinf(dist[qi, n:]).all()
        np.testing.assert_allclose(dist[qi, :n], [r[1] for r in rows], atol=1e-5)
        np.testing.assert_array_equal(ids[qi, :n], [r[0] for r in rows])
        shift = np.array([r[2] for r in rows])
        expected_yaw = np.where(shift < 30, shift, shift - 60) * (2 * math.pi / 60)
        np.testing.assert_allclose(yaw[qi, :n], expected_yaw, atol=1e-6)


def test_search_matches_brute_force_reference(scans):
    d = create_method("scancontext").describe(scans)
    _check_against_reference(d[:30], d[30:], k=3, prefix=None)


def test_prefix_search_matches_brute_force_reference(scans):
    d = create_method("scancontext").describe(scans)
    prefix = np.array([0, 1, 5, 12, 20, 30, 30, 3, 17, 25])
    _check_against_reference(d[:30], d[30:], k=4, prefix=prefix)


def test_k_above_candidates_reranks_k_and_pads_beyond_the_database(scans):
    d = create_method("scancontext").describe(scans[:14])
    _check_against_reference(d[:12], d[12:], k=12, prefix=None, candidates=5)
    ids, dist, yaw = ScanContextSearch().search(d[:12], d[12:], k=20)
    assert ids.shape == (2, 20) and (ids[:, 12:] == -1).all() and np.isinf(dist[:, 12:]).all()
    assert (yaw[:, 12:] == 0).all()


def test_no_common_column_gives_distance_one():
    q = np.zeros((1, 20, 60), np.float32)
    c = np.zeros((1, 20, 60), np.float32)
    q[0, :, :10] = 1.0
    ids, dist, _ = ScanContextSearch().search(c.reshape(1, -1), q.reshape(1, -1), k=1)
    assert ids[0, 0] == 0 and dist[0, 0] == pytest.approx(1.0)


def test_occupancy_ring_key_option(scans):
    m = create_method("scancontext", {"ring_key": "occupancy"})
    d = m.describe(scans[:6])
    keys = m.search()._keys(d.reshape(-1, 20, 60).astype(np.float64))
    np.testing.assert_allclose(keys, (d.reshape(-1, 20, 60) != 0).mean(axis=2))
    with pytest.raises(UsageError, match="ring_key"):
        create_method("scancontext", {"ring_key": "median"})


def test_search_rejects_descriptors_of_another_shape():
    with pytest.raises(UsageError, match="1200"):
        ScanContextSearch().search(np.zeros((3, 100), np.float32), np.zeros((1, 100), np.float32), k=1)
