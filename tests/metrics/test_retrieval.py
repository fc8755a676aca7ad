"""Retrieval against brute force: the blocked (and symmetric, and prefix-masked) L2 search, the faiss backend,
the cache of searches, the float64 refinement, and true neighbours on positions."""

from __future__ import annotations

import numpy as np
import pytest

from lprbench.errors import DataError, UsageError
from lprbench.retrieval import CachedSearch, FaissSearch, L2Search, refine_head, search, true_neighbours


def brute(db, q, k, prefix=None):
    """Full distance matrix in float64, masked by prefix, sorted (ties by row)."""
    d = np.sqrt(((q[:, None, :].astype(np.float64) - db[None, :, :]) ** 2).sum(axis=2))
    if prefix is not None:
        d[np.arange(db.shape[0])[None, :] >= prefix[:, None]] = np.inf
    order = np.lexsort((np.broadcast_to(np.arange(db.shape[0]), d.shape), d), axis=1)[:, :k]
    dist = np.take_along_axis(d, order, axis=1)
    ids = np.where(np.isfinite(dist), order, -1)
    if k > db.shape[0]:
        pad = k - db.shape[0]
        ids = np.pad(ids, ((0, 0), (0, pad)), constant_values=-1)
        dist = np.pad(dist, ((0, 0), (0, pad)), constant_values=np.inf)
    return ids, dist


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(7)
    db = rng.standard_normal((300, 24)).astype(np.float32)
    q = rng.standard_normal((130, 24)).astype(np.float32)
    prefix = rng.integers(0, 301, 130)
    prefix[:3] = [0, 300, 1]
    return db, q, prefix


@pytest.mark.parametrize("k", [1, 7, 64])
@pytest.mark.parametrize("masked", [False, True])
def test_l2_search_matches_brute_force(data, k, masked):
    db, q, prefix = data
    p = prefix if masked else None
    ids, dist, yaw = L2Search(block=64).search(db, q, k, p)  # 64-row blocks: many merges
    ref_ids, ref_dist = brute(db, q, k, p)
    assert yaw is None and ids.dtype == np.int64 and dist.dtype == np.float32
    assert np.array_equal(ids, ref_ids)
    np.testing.assert_allclose(dist, ref_dist, rtol=1e-5, atol=1e-5)


def test_symmetric_search_matches_brute_force(data):
    db = data[0][:250]
    ids, dist, _ = L2Search(block=64).search(db, db, 9)  # queries ARE the database: triangle blocks
    ref_ids, ref_dist = brute(db, db, 9)
    assert np.array_equal(ids, ref_ids)
    assert np.all(ids[:, 0] == np.arange(250))  # each row's nearest is itself
    # |q|^2 + |x|^2 - 2 q.x cancels near 0: a self-distance carries ~sqrt(eps |x|^2) (refine_head fixes it)
    assert np.all(dist[:, 0] < 1e-2)
    np.testing.assert_allclose(dist[:, 1:], ref_dist[:, 1:], rtol=1e-5)


def test_padding_when_fewer_rows_are_allowed(data):
    db, q, _ = data
    ids, dist, _ = L2Search().search(db[:5], q[:4], 8, np.array([0, 2, 5, 5]))
    assert (ids[0] == -1).all() and np.isinf(dist[0]).all()
    assert (ids[1, :2] >= 0).all() and (ids[1, 2:] == -1).all()
    assert (ids[2, :5] >= 0).all() and (ids[2, 5:] == -1).all() and np.isinf(dist[2, 5:]).all()
    assert sorted(ids[3, :5]) == [0, 1, 2, 3, 4]


def test_faiss_backend_equals_exact_search(data):
    pytest.importorskip("faiss")
    db, q, prefix = data
    for p in (None, prefix):
        ids, dist, _ = FaissSearch(group_spread=40).search(db, q, 10, p)
        ref_ids, ref_dist, _ = L2Search().search(db, q, 10, p)
        assert np.array_equal(ids, ref_ids)
        np.testing.assert_allclose(dist, ref_dist, rtol=1e-4, atol=1e-4)
    ids, _, _ = search(db, q, 3, backend="faiss")
    assert np.array_equal(ids, brute(db, q, 3)[0])


def test_unknown_backend_lists_valid_ones(data):
    with pytest.raises(UsageError, match="faiss, numpy"):
        search(data[0], data[1], 3, backend="annoy")


def test_cached_search_serves_repeats_and_smaller_k(data):
    db, q, prefix = data
    calls = []

    class Counting(L2Search):
        def search(self, *a, **kw):
            calls.append(1)
            return super().search(*a, **kw)

    cached = CachedSearch(Counting())
    first = cached.search(db, q, 12, prefix)
    again = cached.search(db, q, 5, prefix.copy())  # equal prefix values, smaller k: from memory
    assert len(calls) == 1
    assert np.array_equal(again[0], first[0][:, :5])
    cached.search(db, q, 5, None)  # a different prefix: searched
    cached.search(db.copy(), q, 5, prefix)  # a different array: searched
    assert len(calls) == 3


def test_refine_head_gives_float64_distances(data):
    db, q, _ = data
    ids, dist, _ = L2Search().search(db, q, 6)
    rids, rdist = refine_head(db, q, ids, dist, head=3)
    exact = np.sqrt(((q[:, None, :].astype(np.float64) - db[rids[:, :3]].astype(np.float64)) ** 2).sum(axis=2))
    np.testing.assert_allclose(rdist[:, :3], exact, rtol=1e-14)
    assert np.array_equal(rids[:, 3:], ids[:, 3:])
    cos_ids, cos = refine_head(db, q, ids, dist, head=2, metric="cosine")
    x = db[cos_ids[:, :2]].astype(np.float64)
    qq = q.astype(np.float64)[:, None]
    ref = 1 - (x * qq).sum(2) / (np.linalg.norm(x, axis=2) * np.linalg.norm(qq, axis=2))
    np.testing.assert_allclose(cos[:, :2], ref, rtol=1e-12)


@pytest.mark.parametrize("bad", ["nan", "dims", "k", "prefix"])
def test_bad_search_input(data, bad):
    db, q, _ = data
    if bad == "nan":
        q = q.copy()
        q[17, 3] = np.nan
        with pytest.raises(DataError, match="row 17"):
            L2Search().search(db, q, 3)
    elif bad == "dims":
        with pytest.raises(UsageError, match="dimensions differ"):
            L2Search().search(db, q[:, :10], 3)
    elif bad == "k":
        with pytest.raises(UsageError, match="positive integer"):
            L2Search().search(db, q, 0)
    else:
        with pytest.raises(UsageError, match="prefix"):
            L2Search().search(db, q, 3, np.full(q.shape[0], 301))


# ------------------------------------------------------------------------------------------ true neighbours
def test_true_neighbours_match_brute_force():
    rng = np.random.default_rng(1)
    db = rng.uniform(0, 60, (400, 3))
    q = rng.uniform(0, 60, (150, 3))
    for dims, strict in ((2, False), (3, False), (3, True)):
        nb = true_neighbours(db, q, 7.5, dims=dims, strict=strict)
        d = np.linalg.norm(q[:, None, :dims] - db[None, :, :dims], axis=2)
        within = d < 7.5 if strict else d <= 7.5
        for i in range(150):
            assert list(nb.indices[nb.indptr[i]:nb.indptr[i + 1]]) == list(np.flatnonzero(within[i]))
        assert np.array_equal(nb.counts(), within.sum(axis=1))
        limit = rng.integers(0, 401, 150)
        assert np.array_equal(nb.counts(limit), (within & (np.arange(400)[None] < limit[:, None])).sum(axis=1))
        cols = rng.integers(-1, 400, (150, 9))
        expected = np.where(cols >= 0, np.take_along_axis(within, np.maximum(cols, 0), axis=1), False)
        assert np.array_equal(nb.contains(np.arange(150)[:, None], cols), expected)


def test_true_neighbours_boundary_and_dimensions():
    db = np.array([[10.0, 0, 0], [0, 0, 30.0], [3.0, 4.0, 0.0]])
    q = np.zeros((1, 3))
    # exactly 10 m counts with <=, not with <; z is ignored in 2-D
    assert list(true_neighbours(db, q, 10.0, dims=2).indices) == [0, 1, 2]
    assert list(true_neighbours(db, q, 10.0, dims=3).indices) == [0, 2]
    assert list(true_neighbours(db, q, 10.0, dims=2, strict=True).indices) == [1, 2]
    assert list(true_neighbours(db, q, 5.0, dims=2, strict=True).indices) == [1]  # (3, 4): exactly 5 m
    assert list(true_neighbours(db, q, 5.0, dims=2).indices) == [1, 2]
