"""The vectorised threshold sweeps against per-threshold loops, and the grids' strict / non-strict acceptance."""

from __future__ import annotations

import numpy as np
import pytest

from lprbench.metrics.curves import (IMLPR_THRESHOLDS, LOGG3D_THRESHOLDS, average_precision, exact_curve,
                                     imlpr_curve, logg3d_curve, recall_at_full_precision)


def test_imlpr_grid_accepts_strictly_below():
    # d = 0 is not below t_0 = 0; d = 1 is never accepted (t_999 = 1); d = 50/999 only from j = 51
    c = imlpr_curve(np.array([0.0, 1.0, 50 / 999]), np.array([True, True, False]))
    assert (c.tp[0], c.tp[1], c.tp[999]) == (0, 1, 1)
    assert (c.fp[50], c.fp[51]) == (0, 1)
    assert c.fn[999] == 1 and c.tn[0] == 1


def test_logg3d_grid_starts_at_one_thousandth():
    c = logg3d_curve(np.array([0.001, 0.0]), np.array([1.0, 50.0]), np.array([True, False]))
    assert (c.tp[0], c.tp[1]) == (0, 1)  # 0.001 is not below t_0 = 0.001
    assert c.fp[0] == 1  # d = 0 is accepted everywhere; 50 m > 20 m: a false positive
    assert c.precision[0] == 0.0 and c.f1[0] == 0.0  # TP = 0 -> P = R = F1 = 0, as released


def test_exact_curve_accepts_at_its_own_score():
    c = exact_curve(np.array([0.2, 0.5, np.inf]), np.array([True, False, False]), np.array([True, True, False]))
    assert list(c.thresholds) == [0.2, 0.5]  # the never-matched query (inf) adds no threshold
    assert list(c.tp) == [1, 1] and list(c.fp) == [0, 1] and list(c.fn) == [1, 0] and list(c.tn) == [1, 1]


def loop_counts(d, positive, negative, pos_if_rejected, thresholds, strict=True):
    """Per-threshold loop (the released structure)."""
    out = []
    for t in thresholds:
        acc = d < t if strict else d <= t
        out.append(((acc & positive).sum(), (acc & negative).sum(), (~acc & pos_if_rejected).sum(),
                    (~acc & ~pos_if_rejected).sum()))
    return np.array(out).T


@pytest.mark.parametrize("seed", [0, 1])
def test_vectorised_counts_equal_the_threshold_loop(seed):
    rng = np.random.default_rng(seed)
    n = 300
    d = rng.uniform(0, 1.3, n)
    d[:20] = IMLPR_THRESHOLDS[rng.integers(0, 1000, 20)]  # exactly on grid points
    correct = rng.random(n) < 0.6
    geo = rng.uniform(0, 40, n)
    revisit = correct | (rng.random(n) < 0.3)

    c = imlpr_curve(d, correct)
    tp, fp, fn, tn = loop_counts(d, correct, ~correct, correct, IMLPR_THRESHOLDS)
    assert np.array_equal(c.tp, tp) and np.array_equal(c.fp, fp)
    assert np.array_equal(c.fn, fn) and np.array_equal(c.tn, tn)

    c = logg3d_curve(d, geo, revisit)
    tp, fp, fn, tn = loop_counts(d, geo <= 3, geo > 20, revisit, LOGG3D_THRESHOLDS)
    assert np.array_equal(c.tp, tp) and np.array_equal(c.fp, fp)
    assert np.array_equal(c.fn, fn) and np.array_equal(c.tn, tn)

    c = exact_curve(d, correct & revisit, revisit)
    thresholds = np.unique(d)
    tp, fp, fn, tn = loop_counts(d, correct & revisit, ~(correct & revisit), revisit, thresholds, strict=False)
    assert np.array_equal(c.tp, tp) and np.array_equal(c.fp, fp)
    assert np.array_equal(c.fn, fn) and np.array_equal(c.tn, tn)
    assert np.all(np.diff(c.recall) >= 0)


def test_average_precision_and_full_precision_recall():
    # sorted: T T F T F: R = 1/3 2/3 2/3 1 1 (3 revisits, all correct when matched); P = 1 1 2/3 3/4 3/5
    d = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    correct = np.array([True, True, False, True, False])
    revisit = np.array([True, True, False, True, False])
    c = exact_curve(d, correct, revisit)
    assert average_precision(c) == pytest.approx(1 / 3 + 1 / 3 + 1 / 3 * 3 / 4)
    assert recall_at_full_precision(c) == pytest.approx(2 / 3)
