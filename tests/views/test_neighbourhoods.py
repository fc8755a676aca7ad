"""The leaf-shared exact k-NN (lprbench.views.neighbourhoods) against scipy's cKDTree, and its moments against
NumPy's from the neighbours it names."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from test_normal_ratio import shapes
from views_reference import read_ouster

from lprbench.views.neighbourhoods import LEAF_SIZE, neighbourhoods

K = 15


def check_against_ckdtree(points: np.ndarray, k: int = K) -> None:
    """Members are the k nearest others (the set; any order) wherever the k + 1-th distance is not tied with
    the k + 2-th, the farthest distance is exact everywhere, and the moments are those of the members."""
    moments, farthest, members = neighbourhoods(points, k)
    take = min(k + 2, len(points))
    distances, nearest = cKDTree(points).query(points, k=take)
    np.testing.assert_allclose(farthest, distances[:, k], rtol=1e-14, atol=0)
    untied = distances[:, k] < distances[:, k + 1] if take > k + 1 else np.ones(len(points), bool)
    # each point's own index is among the k + 1 nearest (at distance 0): the others are its members
    ours = np.sort(np.c_[members, np.arange(len(points))], axis=1)
    theirs = np.sort(nearest[:, :k + 1], axis=1)
    no_twin = distances[:, 1] > 0  # with an exact twin either copy may be the one dropped
    same = untied & no_twin
    np.testing.assert_array_equal(ours[same], theirs[same])
    offsets = points[members] - points[:, None]
    offsets -= offsets.mean(axis=1, keepdims=True)
    want = np.einsum("nka,nkb->nab", offsets, offsets)
    entries = np.stack([want[:, a, b] for a, b in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))], axis=1)
    scale = np.abs(entries).max(axis=1, keepdims=True) + 1e-300
    assert (np.abs(moments - entries) / scale).max() < 1e-12


def test_shapes_clusters_and_a_far_outlier():
    rng = np.random.default_rng(0)
    clusters = np.concatenate([rng.normal(c, 0.05, (60, 3)) for c in rng.uniform(-50, 50, (8, 3))])
    outlier = [[1e4, 0.0, 0.0]]  # alone on its side of the root's cut: its home subtree is nearly everything
    check_against_ckdtree(np.concatenate([shapes().astype(np.float64), clusters, outlier]))


def test_duplicates_in_bulk():
    # 3 x LEAF_SIZE copies of one point cannot be split: one leaf larger than LEAF_SIZE, all its distances 0
    rng = np.random.default_rng(1)
    pile = np.repeat([[1.0, 2.0, 3.0]], 3 * LEAF_SIZE, axis=0)
    points = np.concatenate([pile, rng.uniform(0, 5, (500, 3)), shapes(3).astype(np.float64)[:200]])
    moments, farthest, members = neighbourhoods(points, K)
    assert (farthest[:len(pile)] == 0).all() and (moments[:len(pile)] == 0).all()
    assert (members[:len(pile)] < len(pile)).all()
    check_against_ckdtree(points[len(pile) - 5:])  # five twins: ties at distance 0 only


@pytest.mark.parametrize("n", [K + 1, K + 2, 2 * LEAF_SIZE + 1])
def test_small_clouds(n):
    check_against_ckdtree(np.random.default_rng(n).normal(0, 1, (n, 3)))


def test_fewer_than_k_plus_one_points_is_refused():
    with pytest.raises(ValueError, match="no 15 nearest"):
        neighbourhoods(np.zeros((K, 3)), K)


def test_far_from_the_origin_in_float64():
    check_against_ckdtree(shapes().astype(np.float64) + [1e7, -1e7, 0.0])


def test_threads_do_not_change_results():
    points = np.concatenate([shapes(seed) for seed in range(6)]).astype(np.float64)
    one, three = neighbourhoods(points, K, threads=1), neighbourhoods(points, K, threads=3)
    for a, b in zip(one, three):
        np.testing.assert_array_equal(a, b)


def test_real_scan(real_scan_path):
    rec = read_ouster(real_scan_path)
    check_against_ckdtree(np.stack([rec["x"], rec["y"], rec["z"]], 1).astype(np.float64))
