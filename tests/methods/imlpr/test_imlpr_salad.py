"""SALAD: log-space Sinkhorn against a slow reference written from the formula, and the descriptor layout."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lprbench.methods.imlpr.salad import SALAD, sinkhorn_log_assignment


def slow_sinkhorn(scores: np.ndarray, dust_bin: float, iterations: int = 3) -> np.ndarray:
    """One batch item, float64, explicit log-sum-exp, loops over rows and columns.

    Plan K = [scores; dust_bin row] (m + 1, n); marginals a_i = 1/(n+m) for clusters, (n-m)/(n+m) for the
    dust bin, b_j = 1/(n+m) for patches; per iteration rows first, then columns; returns log P + log(n + m)."""
    m, n = scores.shape
    k = np.vstack([scores, np.full((1, n), dust_bin)])

    def lse(values):
        top = max(values)
        return top + math.log(sum(math.exp(v - top) for v in values))

    log_a = [-math.log(n + m)] * m + [-math.log(n + m) + math.log(n - m)]
    log_b = [-math.log(n + m)] * n
    u = [0.0] * (m + 1)
    v = [0.0] * n
    for _ in range(iterations):
        u = [log_a[i] - lse([k[i, j] + v[j] for j in range(n)]) for i in range(m + 1)]
        v = [log_b[j] - lse([k[i, j] + u[i] for i in range(m + 1)]) for j in range(n)]
    return np.array([[k[i, j] + u[i] + v[j] + math.log(n + m) for j in range(n)] for i in range(m + 1)])


def test_sinkhorn_equals_slow_reference():
    g = torch.Generator().manual_seed(0)
    scores = 3 * torch.randn(3, 5, 17, generator=g)
    dust = torch.tensor(0.7)
    ours = sinkhorn_log_assignment(scores, dust)
    assert ours.shape == (3, 6, 17)
    for b in range(3):
        np.testing.assert_allclose(ours[b].numpy(), slow_sinkhorn(scores[b].double().numpy(), 0.7),
                                   rtol=0, atol=2e-5)


def test_sinkhorn_batch_of_one_and_iteration_count():
    scores = torch.randn(1, 4, 9, generator=torch.Generator().manual_seed(2))
    one = sinkhorn_log_assignment(scores, torch.tensor(1.0), iterations=1)
    np.testing.assert_allclose(one[0].numpy(), slow_sinkhorn(scores[0].double().numpy(), 1.0, 1), atol=2e-5)
    assert not torch.allclose(one, sinkhorn_log_assignment(scores, torch.tensor(1.0)), atol=1e-4)


def test_sinkhorn_needs_more_patches_than_clusters():
    with pytest.raises(ValueError, match="more patches than clusters"):
        sinkhorn_log_assignment(torch.zeros(1, 8, 8), torch.tensor(1.0))


def slow_descriptor(salad: SALAD, features: torch.Tensor, token: torch.Tensor) -> np.ndarray:
    """One batch item by explicit loops: V[d, c] = sum_i P[c, i] F[d, i]; element 256 + d*m + c."""
    m, l = salad.num_clusters, salad.cluster_dim
    with torch.no_grad():
        f = salad.cluster_features(features[None])[0].flatten(1).double().numpy()  # (l, n)
        s = salad.score(features[None])[0].flatten(1).double().numpy()  # (m, n)
        t = salad.token_features(token[None])[0].double().numpy()
    p = np.exp(slow_sinkhorn(s, float(salad.dust_bin.detach())))[:m]
    v = np.zeros((l, m))
    for d in range(l):
        for c in range(m):
            v[d, c] = sum(p[c, i] * f[d, i] for i in range(f.shape[1]))
    v /= np.linalg.norm(v, axis=0, keepdims=True)
    out = np.zeros(salad.token_dim + l * m)
    out[:salad.token_dim] = t / np.linalg.norm(t)
    for d in range(l):
        for c in range(m):
            out[salad.token_dim + d * m + c] = v[d, c]
    return out / np.linalg.norm(out)


def test_descriptor_layout_and_norm():
    torch.manual_seed(0)
    salad = SALAD(channels=12, num_clusters=5, cluster_dim=6, token_dim=7).eval()
    with torch.no_grad():
        salad.dust_bin.fill_(0.3)  # a trained value, so the test sees the dust bin used
    features = torch.randn(2, 12, 3, 4)
    token = torch.randn(2, 12)
    out = salad(features, token)
    assert out.shape == (2, 7 + 5 * 6) and salad.output_dim == 37
    torch.testing.assert_close(out.norm(dim=1), torch.ones(2))
    for b in range(2):
        np.testing.assert_allclose(out[b].detach().numpy(), slow_descriptor(salad, features[b], token[b]),
                                   rtol=0, atol=1e-5)


def test_released_parameter_names_and_no_dropout():
    salad = SALAD(channels=384)
    shapes = {k: tuple(v.shape) for k, v in salad.state_dict().items()}
    assert shapes == {
        "token_features.0.weight": (512, 384), "token_features.0.bias": (512,),
        "token_features.2.weight": (256, 512), "token_features.2.bias": (256,),
        "cluster_features.0.weight": (512, 384, 1, 1), "cluster_features.0.bias": (512,),
        "cluster_features.2.weight": (128, 512, 1, 1), "cluster_features.2.bias": (128,),
        "score.0.weight": (512, 384, 1, 1), "score.0.bias": (512,),
        "score.2.weight": (64, 512, 1, 1), "score.2.bias": (64,),
        "dust_bin": (),
    }
    assert salad.dust_bin.item() == 1.0
    assert salad.output_dim == 8448
    assert not any(isinstance(m, torch.nn.Dropout) for m in salad.modules())
