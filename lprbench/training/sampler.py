"""Who is whose positive, and the MinkLoc3Dv2-style batch sampler built on it.

Positives are samples within `positive_radius` (10 m) in x-y of each other, negatives are samples farther than
`negative_radius` (30 m); in between is neither. Only samples of one group (one dataset and world frame:
`pose_frame`) are compared — positions of different frames mean nothing to each other — so a sample of another
group is always a negative. Distances are 2-D (x, y), inclusive (`<=`), as in the released tuple generator.

A batch is built as pairs (anchor, one random positive of the anchor), so that every sample of a batch has at
least one positive in it; a scan is used at most once per batch. Batches are a pure function of (seed, epoch):
a resumed run regenerates exactly the batches it would have had.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


class Places:
    """Positions (x, y in metres, world frame of the sample's group) of the N training samples.

    `positives[i]` (sorted, i excluded) and `non_negatives[i]` (sorted, i included) are index arrays."""

    def __init__(self, positions: np.ndarray, groups: np.ndarray | None = None, *,
                 positive_radius: float = 10.0, negative_radius: float = 30.0):
        positions = np.asarray(positions, dtype=np.float64)
        if positions.ndim != 2 or positions.shape[1] < 2:
            raise ValueError(f"positions must be (N, 2) or (N, 3), got {positions.shape}")
        if not 0 < positive_radius <= negative_radius:
            raise ValueError(f"need 0 < positive_radius <= negative_radius, got {positive_radius}, "
                             f"{negative_radius}")
        self.xy = positions[:, :2].copy()
        self.groups = np.zeros(len(self.xy), np.int64) if groups is None else np.asarray(groups, np.int64)
        if self.groups.shape != (len(self.xy),):
            raise ValueError(f"groups must be ({len(self.xy)},), got {self.groups.shape}")
        self.positive_radius = float(positive_radius)
        self.negative_radius = float(negative_radius)
        self.positives = self._within(self.positive_radius, include_self=False)
        self.non_negatives = self._within(self.negative_radius, include_self=True)

    def __len__(self) -> int:
        return len(self.xy)

    def _within(self, radius: float, include_self: bool) -> list[np.ndarray]:
        out: list[np.ndarray] = [np.empty(0, np.int64)] * len(self.xy)
        for g in np.unique(self.groups):
            members = np.flatnonzero(self.groups == g)
            tree = cKDTree(self.xy[members])
            # the tree's candidates (with slack) are re-tested with the same formula the batch masks use, so
            # that the lists and `masks` agree exactly at the boundary
            for local, cand in enumerate(tree.query_ball_point(self.xy[members], radius * (1 + 1e-9) + 1e-9)):
                i = members[local]
                cand = members[np.asarray(cand, np.int64)]
                keep = _distance(self.xy[cand], self.xy[i]) <= radius
                if not include_self:
                    keep &= cand != i
                out[i] = np.sort(cand[keep])
        return out

    def masks(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(positives, negatives) boolean (B, B) masks of the samples `batch` (indices), rows = queries."""
        batch = np.asarray(batch, np.int64)
        xy = self.xy[batch]
        d = _distance(xy[:, None, :], xy[None, :, :])
        same = self.groups[batch][:, None] == self.groups[batch][None, :]
        distinct = batch[:, None] != batch[None, :]
        positives = same & (d <= self.positive_radius) & distinct
        negatives = ~(same & (d <= self.negative_radius))
        return positives, negatives

    def distances(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """x-y distance (m) between samples a[i] and b[i]."""
        return _distance(self.xy[np.asarray(a)], self.xy[np.asarray(b)])


def _distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    diff = a - b
    return np.sqrt((diff * diff).sum(-1))


class _Pool:
    """A set with O(1) membership, removal and uniform random choice (swap-with-last removal)."""

    def __init__(self, items: np.ndarray):
        self.items = [int(i) for i in items]
        self.where = {item: k for k, item in enumerate(self.items)}

    def __len__(self) -> int:
        return len(self.items)

    def __contains__(self, item: int) -> bool:
        return item in self.where

    def choose(self, rng: np.random.Generator) -> int:
        return self.items[int(rng.integers(len(self.items)))]

    def remove(self, item: int) -> None:
        k = self.where.pop(item)
        last = self.items.pop()
        if k != len(self.items):
            self.items[k] = last
            self.where[last] = k


class BatchSampler:
    """Batches of `batch_size` sample indices laid out as pairs [a0, p0, a1, p1, ...].

    As MinkLoc3Dv2's sampler: an anchor is drawn uniformly from the samples not yet used this epoch; its
    positive is drawn from its unused positives, or, when all are used, from those not already in the current
    batch (MinkLoc3Dv2 then draws from all its positives and may repeat a scan within a batch; here a scan is
    never repeated); an anchor without any such positive is dropped for the epoch. The last, smaller batch is
    kept when it holds at least two pairs (negatives need another pair). `max_batches` caps an epoch.
    """

    def __init__(self, places: Places, batch_size: int, seed: int = 0, max_batches: int | None = None):
        if batch_size < 4 or batch_size % 2:
            raise ValueError(f"batch_size must be even and >= 4 (two pairs), got {batch_size}")
        self.places = places
        self.batch_size = int(batch_size)
        self.seed = int(seed)
        self.max_batches = max_batches

    def batches(self, epoch: int) -> list[np.ndarray]:
        rng = np.random.default_rng([self.seed, int(epoch), 0x5A3])
        unused = _Pool(np.arange(len(self.places)))
        batches: list[np.ndarray] = []
        current: list[int] = []
        in_batch: set[int] = set()
        while True:
            if len(current) >= self.batch_size or len(unused) == 0:
                if len(current) >= 4:
                    batches.append(np.asarray(current, np.int64))
                    if self.max_batches is not None and len(batches) >= self.max_batches:
                        break
                current, in_batch = [], set()
                if len(unused) == 0:
                    break
            anchor = unused.choose(rng)
            unused.remove(anchor)
            positives = self.places.positives[anchor]
            fresh = [int(p) for p in positives if p in unused]
            if fresh:
                positive = fresh[int(rng.integers(len(fresh)))]
                unused.remove(positive)
            else:
                free = [int(p) for p in positives if p not in in_batch]
                if not free:
                    continue
                positive = free[int(rng.integers(len(free)))]
            current += [anchor, positive]
            in_batch.update((anchor, positive))
        return batches
