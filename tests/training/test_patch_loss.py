"""Patch-InfoNCE: shapes, the negative exclusion (paper) and its fallback (released), against a slow reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lprbench.methods.imlpr.patch_loss import PatchLossConfig, admissible_negatives, patch_infonce

ROWS, COLS = 9, 73


def brute_admissible(positives, rows=ROWS, cols=COLS, vr=3, vc=20):
    out = set()
    for r in range(rows):
        for c in range(cols):
            if (r, c) in positives:
                continue
            if all(abs(r - pr) > vr or min(abs(c - pc), cols - abs(c - pc)) > vc for pr, pc in positives):
                out.add(r * cols + c)
    return out


def test_admissible_negatives_match_brute_force():
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 5):
        positives = {(int(r), int(c)) for r, c in zip(rng.integers(0, ROWS, n), rng.integers(0, COLS, n))}
        cells = torch.tensor([r * COLS + c for r, c in sorted(positives)])
        got = set(torch.nonzero(admissible_negatives(cells, ROWS, COLS, PatchLossConfig())).flatten().tolist())
        assert got == brute_admissible(positives)
    # circular: a positive at column 0 excludes columns 53..72 as well
    got = admissible_negatives(torch.tensor([0]), ROWS, COLS, PatchLossConfig())
    assert not got[53] and got[52] and not got[20] and got[21]


def cos(a, b):
    norms = math.sqrt(sum(x * x for x in a)) * math.sqrt(sum(y * y for y in b))
    return sum(x * y for x, y in zip(a, b)) / max(norms, 1e-8)


def reference_loss(f0, f1, pairs, tau=0.2):
    """-mean over positives of log softmax(class 0) of [cos(p0, p1), cos(p0, n1_j), cos(p1, n0_j)] / tau, with
    the negatives every admissible patch (the test keeps their number <= 64, so all are drawn)."""
    f0, f1 = f0[..., 2:-2], f1[..., 2:-2]
    at = lambda f, r, c: [float(v) for v in f[:, r, c]]  # noqa: E731
    pos0 = {(r0, c0) for r0, c0, _, _ in pairs}
    pos1 = {(r1, c1) for _, _, r1, c1 in pairs}
    neg1 = sorted(brute_admissible(pos1))
    neg0 = sorted(brute_admissible(pos0))
    assert 0 < len(neg1) <= 64 and 0 < len(neg0) <= 64
    terms = []
    for r0, c0, r1, c1 in pairs:
        a, b = at(f0, r0, c0), at(f1, r1, c1)
        logits = [cos(a, b)] + [cos(a, at(f1, n // COLS, n % COLS)) for n in neg1] + \
                 [cos(b, at(f0, n // COLS, n % COLS)) for n in neg0]
        logits = [v / tau for v in logits]
        m = max(logits)
        terms.append(-(logits[0] - m - math.log(sum(math.exp(v - m) for v in logits))))
    return sum(terms) / len(terms)


def features(seed, channels=6):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, channels, ROWS, COLS + 4, generator=g, dtype=torch.float64)


PAIRS = np.array([[2, 5, 2, 0], [6, 5, 6, 0], [2, 35, 2, 30], [6, 35, 6, 30], [2, 35, 6, 0]])  # 18 admissible


def test_matches_slow_reference_when_the_exclusion_leaves_few_negatives():
    f0, f1 = features(1), features(2)
    loss, stats = patch_infonce(f0, f1, [PAIRS], PatchLossConfig(), torch.Generator().manual_seed(0))
    assert float(loss) == pytest.approx(reference_loss(f0[0], f1[0], PAIRS.tolist()), abs=1e-9)
    assert stats["patch_image_pairs"] == 1 and stats["patch_negative_fallbacks"] == 0


def test_more_than_192_positives_are_drawn_with_replacement():
    rng = np.random.default_rng(0)
    many = np.stack([rng.integers(0, 9, 300), rng.integers(0, 73, 300), rng.integers(0, 9, 300),
                     rng.integers(0, 73, 300)], 1)
    f0, f1 = features(3), features(4)
    config = PatchLossConfig(negative_mode="released")
    loss, stats = patch_infonce(f0, f1, [many], config, torch.Generator().manual_seed(5))
    assert stats["patch_negative_fallbacks"] == 2  # 300 positives leave no admissible patch on either side
    # the same generator stream: 192 draws with replacement first
    chosen = torch.randint(300, (192,), generator=torch.Generator().manual_seed(5))
    assert len(set(chosen.tolist())) < 192
    assert torch.isfinite(loss)


def test_released_falls_back_and_paper_skips_when_nothing_is_admissible():
    spread = np.array([[r, c, r, c] for r in (1, 7) for c in range(0, 73, 20)])
    assert not admissible_negatives(torch.tensor(spread[:, 0] * COLS + spread[:, 1]), ROWS, COLS,
                                    PatchLossConfig()).any()
    f0 = features(5).requires_grad_(True)
    f1 = features(6)
    loss, stats = patch_infonce(f0, f1, [spread], PatchLossConfig(negative_mode="released"),
                                torch.Generator().manual_seed(0))
    assert stats["patch_negative_fallbacks"] == 2 and float(loss.detach()) > 0
    loss, stats = patch_infonce(f0, f1, [spread], PatchLossConfig(negative_mode="paper"),
                                torch.Generator().manual_seed(0))
    assert stats["patch_pairs_skipped"] == 1 and float(loss.detach()) == 0.0
    loss.backward()  # a zero that keeps the graph
    assert f0.grad is not None and (f0.grad == 0).all()


def test_batch_of_image_pairs_averages_and_gradients_reach_only_used_patches():
    f0 = torch.cat([features(7), features(8)]).requires_grad_(True)
    f1 = torch.cat([features(9), features(10)])
    loss, stats = patch_infonce(f0, f1, [PAIRS, np.zeros((0, 4), int)], PatchLossConfig(),
                                torch.Generator().manual_seed(0))
    assert stats["patch_image_pairs"] == 1
    assert float(loss.detach()) == pytest.approx(reference_loss(f0[0].detach(), f1[0], PAIRS.tolist()), abs=1e-9)
    loss.backward()
    assert (f0.grad[1] == 0).all()  # the pair without positives gets nothing
    assert (f0.grad[0, :, :, :2] == 0).all() and (f0.grad[0, :, :, -2:] == 0).all()  # dropped pad columns
