"""Positives / negatives and the pair batch sampler."""

from __future__ import annotations

import numpy as np
import pytest

from lprbench.training.sampler import BatchSampler, Places


def brute_force(xy, groups, radius, include_self):
    n = len(xy)
    out = []
    for i in range(n):
        out.append([j for j in range(n) if groups[i] == groups[j] and (include_self or i != j)
                    and np.hypot(*(xy[i] - xy[j])) <= radius])
    return out


def test_lists_and_masks_agree_with_brute_force():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 60, (120, 2))
    xy[5] = xy[4] + [10.0, 0.0]  # exactly on the positive radius: counts (<=)
    groups = rng.integers(0, 2, 120)
    places = Places(np.c_[xy, rng.normal(size=120) * 50], groups)  # z is ignored
    assert [list(p) for p in places.positives] == brute_force(xy, groups, 10.0, False)
    assert [list(p) for p in places.non_negatives] == brute_force(xy, groups, 30.0, True)
    batch = rng.choice(120, 40, replace=False)
    pos, neg = places.masks(batch)
    for a, i in enumerate(batch):
        for b, j in enumerate(batch):
            assert pos[a, b] == (j in places.positives[i])
            assert neg[a, b] == (j not in places.non_negatives[i])
    assert not (pos & neg).any()


def trajectory(n=200, spacing=3.0, loops=2):
    # a loop driven `loops` times: every place is revisited, positives come from both passes
    t = np.arange(n) / n * loops * 2 * np.pi
    return np.c_[60 * np.cos(t), 60 * np.sin(t)] + np.random.default_rng(1).normal(0, 0.5, (n, 2))


def test_batches_are_pairs_of_positives_without_repeats():
    places = Places(trajectory())
    sampler = BatchSampler(places, batch_size=16, seed=3)
    batches = sampler.batches(0)
    seen_anchor = set()
    for batch in batches:
        assert len(batch) % 2 == 0 and len(batch) >= 4 and len(batch) <= 16
        assert len(set(batch.tolist())) == len(batch)  # a scan at most once per batch
        for a, p in batch.reshape(-1, 2):
            assert p in places.positives[a]
            assert a not in seen_anchor  # every sample anchors at most once per epoch
            seen_anchor.add(a)
    assert sum(len(b) for b in batches) >= 0.9 * len(places)  # an epoch uses (nearly) every sample


def test_batches_are_a_function_of_seed_and_epoch():
    places = Places(trajectory())
    a, b = BatchSampler(places, 16, seed=3), BatchSampler(places, 16, seed=3)
    assert all(np.array_equal(x, y) for x, y in zip(a.batches(2), b.batches(2)))
    assert not all(np.array_equal(x, y) for x, y in zip(a.batches(2), a.batches(3)))
    assert len(BatchSampler(places, 16, seed=3, max_batches=2).batches(0)) == 2


def test_samples_without_positives_are_never_drawn():
    xy = np.array([[0, 0], [1, 0], [100, 0], [101, 0], [500, 500], [900, 900]], float)
    batches = BatchSampler(Places(xy), 8, seed=0).batches(0)
    used = {int(i) for b in batches for i in b}
    assert used == {0, 1, 2, 3}


def test_rejects_bad_sizes():
    with pytest.raises(ValueError):
        BatchSampler(Places(trajectory()), 5)
    with pytest.raises(ValueError):
        Places(np.zeros((3, 2)), positive_radius=40, negative_radius=30)
