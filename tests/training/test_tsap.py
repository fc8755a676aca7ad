"""Truncated Smooth-AP against a slow reference written from the formula (MinkLoc3Dv2's definition)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lprbench.training.tsap import pairwise_similarity, truncated_smooth_ap


def reference_tsap(x: np.ndarray, pos: np.ndarray, neg: np.ndarray, tau=0.01, k=4) -> float:
    """Per query: the k most similar positives i; rank among positives 1 + sum_{j in P, j != i} H(s_j - s_i),
    among all 1 + sum over P \\ {i} and N; H(x) = 1 / (1 + exp(clamp(-x / tau, -50, 50))); AP = mean ratio
    over the chosen (real) positives; loss = 1 - mean AP over queries with a positive."""
    n = len(x)
    s = -np.array([[math.sqrt(sum((a - b) ** 2 for a, b in zip(x[q], x[z]))) for z in range(n)] for q in range(n)])

    def h(v):
        return 1.0 / (1.0 + math.exp(min(max(-v / tau, -50.0), 50.0)))

    aps = []
    for q in range(n):
        positives = [z for z in range(n) if pos[q, z]]
        if not positives:
            continue
        chosen = sorted(positives, key=lambda z: -s[q, z])[:k]
        ratios = []
        for i in chosen:
            r_p = 1.0 + sum(h(s[q, j] - s[q, i]) for j in positives if j != i)
            r_all = r_p + sum(h(s[q, j] - s[q, i]) for j in range(n) if neg[q, j])
            ratios.append(r_p / r_all)
        aps.append(sum(ratios) / len(ratios))
    return 1.0 - sum(aps) / len(aps)


def random_case(seed: int, n=14, d=6, scale=0.05):
    rng = np.random.default_rng(seed)
    # descriptors near a few centres so that similarity differences are of the order of tau (and some beyond
    # the clamp), positions on a line so that masks have 10-30 m "neither" pairs
    x = rng.normal(size=(n, d)) * scale + rng.normal(size=(3, d))[rng.integers(0, 3, n)] * 0.1
    position = np.sort(rng.uniform(0, 80, n))
    dist = np.abs(position[:, None] - position[None, :])
    pos = (dist <= 10) & ~np.eye(n, dtype=bool)
    neg = dist > 30
    return x, pos, neg


@pytest.mark.parametrize("seed", range(5))
def test_matches_slow_reference(seed):
    x, pos, neg = random_case(seed)
    loss, stats = truncated_smooth_ap(torch.tensor(x), torch.tensor(pos), torch.tensor(neg))
    assert float(loss) == pytest.approx(reference_tsap(x, pos, neg), abs=1e-9)
    assert 0.0 <= stats["ap"] <= 1.0


def test_fewer_positives_than_k_and_queries_without_positives():
    x, pos, neg = random_case(7, n=10)
    pos[:] = False
    pos[0, 1] = pos[1, 0] = True  # one pair only; every other query has no positive
    neg = ~pos & ~np.eye(10, dtype=bool)
    loss, _ = truncated_smooth_ap(torch.tensor(x), torch.tensor(pos), torch.tensor(neg))
    assert float(loss) == pytest.approx(reference_tsap(x, pos, neg), abs=1e-9)


def test_perfect_ranking_gives_zero_loss_and_gradients_are_finite():
    # two tight clusters far apart: every positive ranks far ahead of every negative (beyond the clamp)
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(size=(4, 3)) * 1e-3, rng.normal(size=(4, 3)) * 1e-3 + 5.0])
    group = np.repeat([0, 1], 4)
    pos = (group[:, None] == group[None, :]) & ~np.eye(8, dtype=bool)
    neg = group[:, None] != group[None, :]
    emb = torch.tensor(x, requires_grad=True)
    loss, stats = truncated_smooth_ap(emb, torch.tensor(pos), torch.tensor(neg))
    assert float(loss.detach()) == pytest.approx(0.0, abs=1e-12)
    assert stats["batch_recall@1"] == 1.0
    loss.backward()
    assert torch.isfinite(emb.grad).all()


def test_similarity_is_minus_euclidean_with_zero_diagonal_gradient():
    x = torch.randn(5, 4, dtype=torch.float64, requires_grad=True)
    s = pairwise_similarity(x)
    assert torch.allclose(s, -torch.cdist(x, x), atol=1e-7)
    s.diagonal().sum().backward()
    assert torch.equal(x.grad, torch.zeros_like(x))


def test_gradient_direction_pulls_positive_in():
    # a query whose positive is ranked behind a negative: a gradient step must improve the loss
    x = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.9, 0.1], [5.0, 5.0]], dtype=torch.float64, requires_grad=True)
    pos = torch.tensor([[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]], dtype=torch.bool)
    neg = torch.tensor([[0, 0, 1, 1], [0, 0, 1, 1], [1, 1, 0, 1], [1, 1, 1, 0]], dtype=torch.bool)
    loss, _ = truncated_smooth_ap(x, pos, neg, tau=0.1)
    loss.backward()
    with torch.no_grad():
        after, _ = truncated_smooth_ap(x - 0.05 * x.grad, pos, neg, tau=0.1)
    assert float(after) < float(loss.detach())
