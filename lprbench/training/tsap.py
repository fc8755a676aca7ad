"""Truncated Smooth-AP (MinkLoc3Dv2; used by ImLPR as its global loss).

For query q, its positives P (within 10 m) and negatives N (beyond 30 m) in the batch, similarity s = -||g_q - g_z||:
take the k = 4 most similar positives i of q; the smooth rank of i among the positives is
r_P(i) = 1 + sum_{j in P, j != i} sigmoid((s_j - s_i) / tau) (j counts when ranked ahead of i), and among positives
and negatives r(i) = r_P(i) + sum_{j in N} sigmoid((s_j - s_i) / tau); AP_q is the mean of r_P / r over those
positives that exist (a query with fewer than k positives averages over what it has), and the loss is 1 - the
mean AP_q over queries with at least one positive. The sigmoid is 1 / (1 + exp(clamp(-(s_j - s_i) / tau, -50, 50))).
Samples that are neither (10-30 m) and the query itself are ignored. (The paper's appendix writes the step as
(1 + exp(x / tau))^-1 of x = d(q,i) - d(q,j), the opposite sign; the released code is what is implemented.)
"""

from __future__ import annotations

import torch


def pairwise_similarity(x: torch.Tensor, similarity: str = "euclidean") -> torch.Tensor:
    """(B, B) similarity: -Euclidean distance (default) or the dot product ("cosine" on unit vectors).

    The distance is sqrt(max(|a|^2 + |b|^2 - 2ab, 0)) with a zero (and a zero gradient, never NaN) where the
    squared distance is 0, e.g. on the diagonal."""
    if similarity == "cosine":
        return x @ x.t()
    if similarity != "euclidean":
        raise ValueError(f"similarity must be 'euclidean' or 'cosine', got {similarity!r}")
    sq = (x * x).sum(1)
    d2 = (sq[:, None] + sq[None, :] - 2.0 * (x @ x.t())).clamp_min(0.0)
    positive = d2 > 0
    return -torch.where(positive, torch.sqrt(torch.where(positive, d2, torch.ones_like(d2))), torch.zeros_like(d2))


def truncated_smooth_ap(embeddings: torch.Tensor, positives_mask: torch.Tensor, negatives_mask: torch.Tensor, *,
                        tau: float = 0.01, positives_per_query: int = 4, similarity: str = "euclidean",
                        clamp: float = 50.0) -> tuple[torch.Tensor, dict[str, float]]:
    """Loss (scalar tensor) and statistics: ap, positives_per_query, best_positive_ranking (mean number of
    negatives ranked ahead of a query's closest positive), batch_recall@1 (fraction of queries with a positive
    whose closest positive beats every negative; MinkLoc3Dv2's "recall" counts rank <= 1 instead), and
    avg_embedding_norm.

    embeddings (B, D); positives_mask, negatives_mask (B, B) bool, row = query."""
    device = embeddings.device
    pos = positives_mask.to(device=device, dtype=torch.bool)
    neg = negatives_mask.to(device=device, dtype=torch.bool)
    s = pairwise_similarity(embeddings, similarity)
    k = min(positives_per_query, s.shape[1])

    ranked = s.detach().masked_fill(~pos, float("-inf"))
    top = torch.topk(ranked, k=k, dim=1, largest=True, sorted=True).indices  # (B, k)

    # diff[q, i, z] = s[q, z] - s[q, top[q, i]]: how far z ranks ahead of the i-th chosen positive
    diff = s.unsqueeze(1) - s.gather(1, top).unsqueeze(2)
    step = 1.0 / (1.0 + torch.exp((-diff / tau).clamp(-clamp, clamp)))

    not_itself = torch.ones_like(step).scatter(2, top.unsqueeze(2), 0.0)
    rank_pos = (step * pos.unsqueeze(1) * not_itself).sum(2) + 1.0
    rank_all = rank_pos + (step * neg.unsqueeze(1)).sum(2)
    ratio = rank_pos / rank_all

    valid = pos.gather(1, top)  # chosen positives that really are positives
    n_valid = valid.sum(1)
    queries = n_valid > 0
    if not bool(queries.any()):
        # no query has a positive: nothing to rank; a zero that keeps the graph
        loss = embeddings.sum() * 0.0
        ap = torch.zeros((), device=device)
    else:
        ap = ((ratio * valid)[queries].sum(1) / n_valid[queries]).mean()
        loss = 1.0 - ap

    with torch.no_grad():
        hard_rank = ((diff[:, 0] > 0) & neg).sum(1)[queries].float()
        stats = {
            "ap": float(ap.detach()),
            "positives_per_query": float(pos.sum(1).float().mean()),
            "best_positive_ranking": float(hard_rank.mean()) if len(hard_rank) else 0.0,
            "batch_recall@1": float((hard_rank == 0).float().mean()) if len(hard_rank) else 0.0,
            "avg_embedding_norm": float(embeddings.norm(dim=1).mean()),
        }
    return loss, stats
