"""SALAD aggregation (optimal-transport assignment of patch features to clusters, plus a global token) as the
released ImLPR code configures it: no dropout, 3 Sinkhorn iterations, a dust-bin row initialised to 1.

Descriptor layout (dimension token_dim + num_clusters * cluster_dim, 256 + 64 * 128 = 8448 by default):
    [ normalize(t) | V normalised over its cluster_dim axis, flattened dimension-major ]
i.e. element token_dim + d * num_clusters + c holds feature d of cluster c; the whole vector is then
L2-normalised. Parameter names are those of the released `pooling.` module.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

SINKHORN_ITERATIONS = 3


def sinkhorn_log_assignment(scores: torch.Tensor, dust_bin: torch.Tensor,
                            iterations: int = SINKHORN_ITERATIONS, reg: float = 1.0) -> torch.Tensor:
    """Log transport plan of m clusters (+ a dust-bin row) against n patches, scaled by (n + m).

    scores (B, m, n) -> (B, m + 1, n), the dust-bin row last. Marginals: every cluster row log a = -log(n + m),
    the dust-bin row -log(n + m) + log(n - m), every patch column log b = -log(n + m); each iteration updates
    the row potentials first, then the column potentials. Needs n > m.
    """
    batch, m, n = scores.shape
    if n <= m:
        raise ValueError(f"SALAD needs more patches than clusters, got {n} patches for {m} clusters")
    cost = torch.cat([scores, dust_bin.to(scores.dtype).expand(batch, 1, n)], dim=1) / reg
    norm = -math.log(n + m)
    log_a = torch.full((m + 1,), norm, dtype=cost.dtype, device=cost.device)
    log_a[-1] += math.log(n - m)
    log_b = torch.full((n,), norm, dtype=cost.dtype, device=cost.device)
    u = torch.zeros(batch, m + 1, dtype=cost.dtype, device=cost.device)
    v = torch.zeros(batch, n, dtype=cost.dtype, device=cost.device)
    for _ in range(iterations):
        u = log_a - torch.logsumexp(cost + v.unsqueeze(1), dim=2)
        v = log_b - torch.logsumexp(cost + u.unsqueeze(2), dim=1)
    return cost + u.unsqueeze(2) + v.unsqueeze(1) - norm


class SALAD(nn.Module):
    def __init__(self, channels: int, num_clusters: int = 64, cluster_dim: int = 128, token_dim: int = 256):
        super().__init__()
        self.num_clusters = num_clusters
        self.cluster_dim = cluster_dim
        self.token_dim = token_dim
        self.token_features = nn.Sequential(nn.Linear(channels, 512), nn.ReLU(), nn.Linear(512, token_dim))
        self.cluster_features = nn.Sequential(
            nn.Conv2d(channels, 512, 1), nn.ReLU(), nn.Conv2d(512, cluster_dim, 1))
        self.score = nn.Sequential(nn.Conv2d(channels, 512, 1), nn.ReLU(), nn.Conv2d(512, num_clusters, 1))
        self.dust_bin = nn.Parameter(torch.tensor(1.0))

    @property
    def output_dim(self) -> int:
        return self.token_dim + self.num_clusters * self.cluster_dim

    def forward(self, features: torch.Tensor, token: torch.Tensor) -> torch.Tensor:
        """features (B, C, H', W'), global token (B, C) -> unit-norm descriptor (B, output_dim)."""
        f = self.cluster_features(features).flatten(2)  # (B, l, n)
        assignment = sinkhorn_log_assignment(self.score(features).flatten(2), self.dust_bin).exp()[:, :-1]
        clusters = torch.einsum("bln,bmn->blm", f, assignment)  # (B, l, m): feature d of cluster c at [d, c]
        descriptor = torch.cat([
            F.normalize(self.token_features(token), dim=-1),
            F.normalize(clusters, dim=1).flatten(1),
        ], dim=-1)
        return F.normalize(descriptor, dim=-1)
