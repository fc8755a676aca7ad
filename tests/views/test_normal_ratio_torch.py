"""The torch normal ratio (the GPU path, k-NN included) against the NumPy path and scipy's k-d tree, on the CPU."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from test_normal_ratio import shapes
from views_reference import read_ouster

from lprbench.views.normal_ratio import normal_ratio
from lprbench.views.normal_ratio_torch import nearest_neighbours, normal_ratio_torch


def real_xyz(path, step: int = 1) -> np.ndarray:
    rec = read_ouster(path)
    return np.stack([rec["x"], rec["y"], rec["z"]], 1)[::step]


def shell_around(centre, count: int = 3000, seed: int = 5) -> np.ndarray:
    """A lone point inside a thick spherical shell (radii 10-11 m, all distinct): every chunk box of the shell
    is nearer the centre than its 16th nearest point, so no certificate short of all points holds there."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    shell = direction * rng.uniform(10, 11, (count, 1))
    return np.concatenate([[[0.0, 0.0, 0.0]], shell]) + centre


def adversarial_clouds() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    base = shapes(4).astype(np.float64)
    return {
        "clusters 10 km apart": np.concatenate([base, base[::3] + [1e4, 0, 0], base[::5] - [0, 1e4, 3e3]]),
        "each point three times": np.repeat(shapes(5)[::2], 3, axis=0),
        "1e5 m from the origin": base + [1e5, -1e5, 50.0],
        "a lone point inside a shell": shell_around([3.0, -2.0, 1.0]),
        "a few points in a far cloud": np.concatenate([base, rng.uniform(-500, 500, (30, 3))]),
        "16 points": rng.uniform(0, 1, (16, 3)),
        "17 points": rng.uniform(0, 1, (17, 3)),
        "18 points": rng.uniform(0, 1, (18, 3)),
    }


def test_equals_the_numpy_path_on_shapes_far_points_and_duplicates():
    rng = np.random.default_rng(3)
    xyz = np.concatenate([shapes(), shapes(2)[:50], rng.uniform(-500, 500, (30, 3)).astype(np.float32)])
    # small blocks: many blocks of query chunks, the block boundaries inside the shapes
    got = normal_ratio_torch(xyz, block_elements=1 << 13)
    want = normal_ratio(xyz)
    assert got.dtype == np.float32 and got.shape == want.shape
    assert np.abs(got - want).max() < 1e-3
    assert (got[-30:] == 0).all()  # neighbours hundreds of metres away: the far value
    assert len(normal_ratio_torch(xyz[:15])) == 15 and (normal_ratio_torch(xyz[:15]) == 0).all()  # <= k points
    assert len(normal_ratio_torch(xyz[:0])) == 0


@pytest.mark.parametrize("name", list(adversarial_clouds()))
def test_equals_the_numpy_path_on_adversarial_clouds(name):
    xyz = adversarial_clouds()[name]
    got, want = normal_ratio_torch(xyz), normal_ratio(xyz)
    assert np.abs(got - want).max() < 1e-3, name


def test_the_fallbacks_run_and_stay_exact(real_scan_path):
    """The lone point inside the shell fails the first certificate and the wider search: brute force answers
    it, and its neighbours are the shell's 15 innermost points. Part of a real scan sends some queries to the
    wider search only."""
    xyz = shell_around([0.0, 0.0, 0.0])
    found = nearest_neighbours(torch.as_tensor(xyz), 16)
    assert found.brute_force >= 1 and found.fallback >= found.brute_force
    innermost = np.argsort(np.linalg.norm(xyz, axis=1))[:16]
    assert set(found.indices[0].tolist()) == set(innermost.tolist())
    found = nearest_neighbours(torch.as_tensor(real_xyz(real_scan_path, 8).astype(np.float64)), 16)
    assert found.fallback > found.brute_force == 0


def same_up_to_ties(xyz, found, tree_d, tree_i) -> np.ndarray:
    """Rows whose neighbours are the k-d tree's as points (a twin may stand in for its twin), asserting that
    every other row's 16th distance is tied with the 17th (either may be taken) and that the distances are the
    tree's."""
    d = np.sqrt(found.d2.numpy())
    np.testing.assert_allclose(d, tree_d[:, :16], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(np.sqrt(((xyz[found.indices.numpy()] - xyz[:, None]) ** 2).sum(axis=2)), d)
    ours, theirs = np.sort(xyz[found.indices.numpy()], axis=1), np.sort(xyz[tree_i[:, :16]], axis=1)
    same = (ours == theirs).all(axis=(1, 2))
    tied = np.isclose(tree_d[:, 15], tree_d[:, 16], rtol=1e-12, atol=0)
    assert (same | tied).all()
    return same


@pytest.mark.parametrize("name", ["shapes", "clusters 10 km apart", "each point three times", "real"])
def test_neighbours_are_those_of_a_kd_tree_up_to_ties(name, real_scan_path):
    xyz = real_xyz(real_scan_path, 8) if name == "real" else (shapes(6) if name == "shapes"
                                                              else adversarial_clouds()[name])
    xyz = np.asarray(xyz, np.float64)
    tree_d, tree_i = cKDTree(xyz).query(xyz, 17)  # one more: whether the 16th distance is tied
    found = nearest_neighbours(torch.as_tensor(xyz), 16, block_elements=1 << 15)
    assert same_up_to_ties(xyz, found, tree_d, tree_i).mean() > 0.99  # ties are the exception
    if name == "real":
        return
    # A search too narrow for most certificates: the wider search and brute force answer, as exactly.
    narrow = nearest_neighbours(torch.as_tensor(xyz), 16, chunk=8, candidate_chunks=2, preselect=3)
    assert narrow.fallback > len(xyz) / 4
    same_up_to_ties(xyz, narrow, tree_d, tree_i)


def test_blocks_bound_the_largest_temporary():
    """The largest single allocation (torch's profiler) stays within block_elements float64 values, or the
    (N, k + 1) results; with larger blocks it grows (the bound is what limits it)."""
    xyz = shapes(1)
    results = len(xyz) * 16 * 8

    def largest_allocation(block_elements):
        with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU], profile_memory=True) as prof:
            got = normal_ratio_torch(xyz, block_elements=block_elements)
        return max(e.cpu_memory_usage for e in prof.events()), got

    small, got_small = largest_allocation(1 << 13)
    large, got_large = largest_allocation(1 << 20)
    assert small <= max(8 << 13, results)
    assert large > 4 * max(8 << 13, results)
    np.testing.assert_array_equal(got_small, got_large)


def test_equals_the_numpy_path_on_part_of_the_real_scan(real_scan_path):
    xyz = real_xyz(real_scan_path, 8)  # 15k points of a real street: ties, edges, far
    got, want = normal_ratio_torch(xyz), normal_ratio(xyz)
    within = np.abs(got - want) <= 0.01
    assert within.mean() >= 0.999, within.mean()


@pytest.mark.slow
def test_equals_the_numpy_path_on_the_whole_real_scan(real_scan_path):
    xyz = real_xyz(real_scan_path)
    found = nearest_neighbours(torch.as_tensor(xyz.astype(np.float64)), 16)
    assert found.brute_force == 0 and found.fallback < 0.02 * len(xyz)  # the work stays near N x candidates
    got, want = normal_ratio_torch(xyz), normal_ratio(xyz)
    within = np.abs(got - want) <= 0.01
    assert within.mean() >= 0.999, within.mean()
