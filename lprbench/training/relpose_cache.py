"""On-disk cache of the refined relative pose of sample pairs — what patch mining needs that no augmentation
changes, and the costly part of it (an ICP per pair).

An entry is the 4 x 4 float64 transform T_ij mapping sample j's frame to sample i's (p_i = T_ij p_j), for
sample indices of one TrainingSet. Entries live in `<root>/relpose/<key16>/<i // 1000>/<i>_<j>.npy`, one
atomic file each (so processes of a distributed run and an interrupted run share them safely), where key16
starts the sha256 of the canonical JSON of `key`: the training set's hash (which fixes the sample order) and
every parameter the refinement used (view, voxel size, ICP threshold and iterations, ...). `key.json` in the
folder records that key. Looking up (j, i) when (i, j) is stored returns the inverse.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Callable

import numpy as np

from lprbench.atomic import write_json, write_npy
from lprbench.errors import DataError


class RelPoseCache:
    """Relative poses of sample pairs, in memory and (when `root` is given) on disk."""

    def __init__(self, root: str | Path | None, key: dict[str, Any]):
        self.key = key
        self.digest = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()
        self.folder = None if root is None else Path(root) / "relpose" / self.digest[:16]
        self.memory: dict[tuple[int, int], np.ndarray] = {}
        self.hits = self.misses = 0
        if self.folder is not None and not (self.folder / "key.json").exists():
            write_json(self.folder / "key.json", key)

    def _path(self, i: int, j: int) -> Path:
        return self.folder / str(i // 1000) / f"{i}_{j}.npy"

    def get(self, i: int, j: int) -> np.ndarray | None:
        """T_ij, or None when neither (i, j) nor (j, i) is cached."""
        for (a, b), invert in (((i, j), False), ((j, i), True)):
            value = self.memory.get((a, b))
            if value is None and self.folder is not None:
                path = self._path(a, b)
                if path.exists():
                    value = _read(path)
                    self.memory[(a, b)] = value
            if value is not None:
                return np.linalg.inv(value) if invert else value
        return None

    def put(self, i: int, j: int, transform: np.ndarray) -> None:
        transform = np.asarray(transform, np.float64)
        if transform.shape != (4, 4):
            raise ValueError(f"a relative pose is 4 x 4, got {transform.shape}")
        self.memory[(i, j)] = transform
        if self.folder is not None:
            write_npy(self._path(i, j), transform)

    def get_or_compute(self, i: int, j: int, compute: Callable[[], np.ndarray]) -> np.ndarray:
        value = self.get(i, j)
        if value is None:
            self.misses += 1
            value = np.asarray(compute(), np.float64)
            self.put(i, j, value)
        else:
            self.hits += 1
        return value


def _read(path: Path) -> np.ndarray:
    try:
        value = np.load(path, allow_pickle=False)
    except Exception as e:  # a damaged cache file must say which one
        raise DataError(path, f"unreadable relative-pose cache entry ({type(e).__name__}: {e}); delete it") from None
    if value.shape != (4, 4) or not np.isfinite(value).all():
        raise DataError(path, "relative-pose cache entry is not a finite 4 x 4 transform; delete it")
    return value.astype(np.float64)
