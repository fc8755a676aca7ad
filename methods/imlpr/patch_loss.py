"""Patch-InfoNCE: contrastive loss on the local features of positive patch pairs of two range images.

For an image pair with local features F0, F1 (C, 9, 77) and mined positive patch pairs (r0, c0, r1, c1) (grid of
the unpadded image): the two padded patch columns on each side are dropped (9 x 73, matching the mining grid);
more than 192 pairs -> 192 drawn uniformly WITH replacement, else all; 64 negatives are drawn without
replacement from F1 for the anchors in F0, among the patches of F1 farther than 3 rows or 20 columns
(circular over the 73 columns) from EVERY positive patch of F1 (and not a positive), and likewise 64 from F0
around the positives of F0. With too few such patches, all that exist are used. When none is left:
  - `released`: the released code falls back to drawing from ALL patches (positives included) — in practice
    the exclusion then never applies (it leaves nothing once there are a few dozen positives);
  - `paper`: the exclusion always applies; the image pair is left out of the loss.
Logits per positive: [cos(F0_p, F1_p), cos(F0_p, F1_n) for the 64, cos(F1_p, F0_n) for the 64] / 0.2; one
cross-entropy with class 0 per image pair, averaged over image pairs that contribute.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from lprbench.errors import UsageError, choices_message

NEGATIVE_MODES = ("released", "paper")


@dataclass(frozen=True)
class PatchLossConfig:
    positives: int = 192  # cap on positive pairs per image pair (drawn with replacement above it)
    negatives: int = 64  # per side
    temperature: float = 0.2
    exclude_rows: int = 3  # negatives farther than this many patch rows ...
    exclude_cols: int = 20  # ... or columns from every positive
    circular: bool = True  # column distance around the cylinder
    negative_mode: str = "released"  # released (fallback to all patches) | paper (exclusion always)
    drop_columns: int = 2  # padded patch columns dropped on each side of the feature map

    def __post_init__(self):
        if self.negative_mode not in NEGATIVE_MODES:
            raise UsageError(choices_message("Patch-InfoNCE negative mode", self.negative_mode, NEGATIVE_MODES))

    def record(self) -> dict:
        return asdict(self)


def admissible_negatives(positive_cells: torch.Tensor, rows: int, cols: int, config: PatchLossConfig) -> torch.Tensor:
    """(rows * cols,) bool: patches farther than the exclusion box from every positive cell (row-major
    indices `positive_cells`), positives themselves excluded."""
    cells = torch.arange(rows * cols)
    dr = (cells[:, None] // cols - positive_cells[None, :] // cols).abs()
    dc = (cells[:, None] % cols - positive_cells[None, :] % cols).abs()
    if config.circular:
        dc = torch.minimum(dc, cols - dc)
    near = ((dr <= config.exclude_rows) & (dc <= config.exclude_cols)).any(dim=1)
    near[positive_cells] = True
    return ~near


def patch_infonce(f0: torch.Tensor, f1: torch.Tensor, pairs: Sequence[np.ndarray], config: PatchLossConfig,
                  generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
    """Loss over image pairs: f0, f1 (P, C, H', W') local features of the pairs' first and second images;
    pairs[i] (M_i, 4) int (r0, c0, r1, c1). Returns (loss, statistics); a zero that keeps the graph when no
    image pair contributes."""
    d = config.drop_columns
    f0 = f0[..., d:f0.shape[-1] - d]
    f1 = f1[..., d:f1.shape[-1] - d]
    _, channels, rows, cols = f0.shape
    losses = []
    fallbacks = skipped = used = 0
    for i, found in enumerate(pairs):
        found = torch.as_tensor(np.asarray(found, np.int64).reshape(-1, 4))
        if len(found) == 0:
            continue
        if len(found) > config.positives:
            found = found[torch.randint(len(found), (config.positives,), generator=generator)]
        cell0 = found[:, 0] * cols + found[:, 1]
        cell1 = found[:, 2] * cols + found[:, 3]
        picked = []
        for cells in (cell1, cell0):  # negatives in F1 for the anchors of F0, then in F0 for those of F1
            candidates = torch.nonzero(admissible_negatives(cells, rows, cols, config)).flatten()
            if len(candidates) == 0:
                if config.negative_mode == "paper":
                    break
                fallbacks += 1
                candidates = torch.arange(rows * cols)
            take = min(len(candidates), config.negatives)
            picked.append(candidates[torch.randperm(len(candidates), generator=generator)[:take]])
        if len(picked) < 2:
            skipped += 1
            continue
        a = f0[i].reshape(channels, -1).t()  # (cells, C)
        b = f1[i].reshape(channels, -1).t()
        dev = a.device
        anchor0, anchor1 = a[cell0.to(dev)], b[cell1.to(dev)]
        negatives1, negatives0 = b[picked[0].to(dev)], a[picked[1].to(dev)]
        positive = F.cosine_similarity(anchor0, anchor1, dim=1)
        versus1 = F.cosine_similarity(anchor0[:, None], negatives1[None], dim=2)
        versus0 = F.cosine_similarity(anchor1[:, None], negatives0[None], dim=2)
        logits = torch.cat([positive[:, None], versus1, versus0], dim=1) / config.temperature
        target = torch.zeros(len(logits), dtype=torch.long, device=dev)
        losses.append(F.cross_entropy(logits, target))
        used += 1
    stats = {"patch_image_pairs": float(used), "patch_positives": float(sum(len(p) for p in pairs)),
             "patch_negative_fallbacks": float(fallbacks), "patch_pairs_skipped": float(skipped)}
    if not losses:
        return (f0.sum() + f1.sum()) * 0.0, stats
    return torch.stack(losses).mean(), stats
