"""The fast path against slow per-query reference implementations written from the spec, on random data."""

from __future__ import annotations

import numpy as np
import pytest
from metrics_slow_reference import imlpr_reference, loop_session, standard_reference, with_stop

from lprbench.metrics import Side, evaluate_pair


@pytest.fixture(scope="module")
def session():
    return loop_session(700, 48, seed=3, laps=5, drift=1.0)


def _check_imlpr(result, ref, queries):
    rec = result.records
    for i in queries:
        reason, top1, d = ref["outcome"][i]
        assert rec.skip[i] == reason, i
        if reason == "":
            assert rec.top1_id[i] == top1, i
            assert rec.top1_distance[i] == pytest.approx(d, rel=1e-12, abs=1e-12)
    m = result.metrics
    assert m["queries_evaluated"] == ref["evaluated"]
    # identical, not approximately equal: same counts give the same floats
    assert m["recall@1"] == ref["recall"][0]
    assert m["recall@5"] == ref["recall"][4]
    assert m["recall@25"] == ref["recall"][24]
    assert m["recall@0.1%"] == ref["recall@0.1%"]
    assert m["max_f1"] == ref["max_f1"]
    assert m["max_f1_threshold"] == ref["max_f1_threshold"]


def test_imlpr_intra_matches_reference(session):
    desc, ts, pos = with_stop(*session, at=50, count=260)
    s = Side("loop", desc, ts, pos)
    result = evaluate_pair(s, s, intra=True, convention="imlpr", radius=10.0)
    ref = imlpr_reference(desc, ts, pos, desc, ts, pos, intra=True)
    assert sum(r == "filtered_out" for r, _, _ in ref["outcome"].values()) > 0  # the quirk is exercised
    assert 0.3 < ref["recall"][0] < 0.95 and ref["max_f1"] > 0.3
    _check_imlpr(result, ref, range(len(desc)))


def test_imlpr_inter_matches_reference(session):
    desc, ts, pos = session
    other_desc, other_ts, other_pos = loop_session(500, 48, seed=4, laps=3)
    # a second drive round the same loop: reuse the place codes by mixing the first session's descriptors
    q_desc = (desc[:500] + 0.6 * other_desc) / np.linalg.norm(desc[:500] + 0.6 * other_desc, axis=1, keepdims=True)
    q_desc = q_desc.astype(np.float32)
    q_pos = pos[:500] + np.array([2.0, -1.0, 0.5])
    result = evaluate_pair(Side("db", desc, ts, pos), Side("q", q_desc, other_ts, q_pos), intra=False,
                           convention="imlpr", radius=10.0)
    ref = imlpr_reference(desc, ts, pos, q_desc, other_ts, q_pos, intra=False)
    _check_imlpr(result, ref, range(500))


def test_standard_intra_matches_reference(session):
    desc, ts, pos = session
    desc, ts, pos = desc[:400], ts[:400], pos[:400]
    s = Side("loop", desc, ts, pos)
    m = evaluate_pair(s, s, intra=True, convention="standard", radius=10.0).metrics
    ref = standard_reference(desc, ts, pos)
    assert m["queries_evaluated"] == ref["evaluated"] and m["revisits"] == ref["revisits"]
    for key in ("recall@1", "recall@5", "recall@1%", "max_f1", "max_f1_threshold", "recall@100%precision"):
        assert m[key] == pytest.approx(ref[key], rel=1e-12), key
    assert m["ap"] == pytest.approx(ref["ap"], rel=1e-9)


def test_unsorted_rows_give_the_same_pair(session):
    """Intra pairs are sorted by time internally; records come back in the caller's row order."""
    desc, ts, pos = (a[:300] for a in session)
    perm = np.random.default_rng(0).permutation(300)
    s = Side("loop", desc, ts, pos)
    shuffled = Side("loop", desc[perm], ts[perm], pos[perm])
    for convention in ("imlpr", "standard", "logg3d"):
        a = evaluate_pair(s, s, intra=True, convention=convention)
        b = evaluate_pair(shuffled, shuffled, intra=True, convention=convention)
        assert a.metrics == b.metrics
        # row q of the shuffled records is original row perm[q]; its top-1 names a shuffled row
        top_a = a.records.top1_id[perm]
        top_b = b.records.top1_id
        assert np.array_equal(np.where(top_b >= 0, perm[np.maximum(top_b, 0)], -1), top_a)
        assert np.array_equal(a.records.skip[perm], b.records.skip)
