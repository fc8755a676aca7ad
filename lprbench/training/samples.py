"""The training samples: every keyframe (or submap) of every session of the datasets given, in order.

Sample i is keyframe k of session s of dataset d (`index[i] = (d, s, k)`), with its pose in that session's
world frame. Samples are compared for positives only within one group = one dataset and one `pose_frame`
(sessions of one place recorded in one world frame): positions of different frames mean nothing to each other.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Sequence

import numpy as np

from lprbench.data.types import Scan

from .sampler import Places


class TrainingSet:
    """The samples of `datasets` (lprbench.data.Dataset: `.spec`, `.name`, `.hash`, `.frames`)."""

    def __init__(self, datasets: Sequence[Any]):
        if not datasets:
            raise ValueError("a training set needs at least one dataset")
        self.datasets = list(datasets)
        index, poses, groups, ids = [], [], [], []
        group_of: dict[tuple[int, str], int] = {}
        for d, dataset in enumerate(self.datasets):
            for s, frames in enumerate(dataset.frames):
                k = np.arange(len(frames), dtype=np.int64)
                index.append(np.stack([np.full_like(k, d), np.full_like(k, s), k], axis=1))
                poses.append(np.asarray(frames.poses, np.float64).reshape(-1, 4, 4))
                group = group_of.setdefault((d, frames.pose_frame), len(group_of))
                groups.append(np.full(len(frames), group, np.int64))
                ids += [f"{dataset.name}/{frames.name}/{frames.id(int(j))}" for j in k]
        self.index = np.concatenate(index) if index else np.zeros((0, 3), np.int64)
        self.poses = np.concatenate(poses) if poses else np.zeros((0, 4, 4))
        self.groups = np.concatenate(groups) if groups else np.zeros(0, np.int64)
        self.ids = ids
        self.hash = hashlib.sha256(json.dumps([ds.hash for ds in self.datasets]).encode()).hexdigest()

    def __len__(self) -> int:
        return len(self.index)

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) metres, each in its group's world frame."""
        return self.poses[:, :3, 3]

    def frames_of(self, i: int):
        d, s, _ = self.index[i]
        return self.datasets[d].frames[s]

    def load(self, i: int) -> Scan:
        """Sample i's points in the frame of `poses[i]`."""
        d, s, k = (int(v) for v in self.index[i])
        return self.datasets[d].frames[s].load(k)

    def places(self, positive_radius: float = 10.0, negative_radius: float = 30.0) -> Places:
        return Places(self.positions, self.groups, positive_radius=positive_radius,
                      negative_radius=negative_radius)

    def manifest(self) -> dict[str, Any]:
        """What the training data was, for the run's recorded config: specs, names, hashes, sample counts."""
        return {
            "hash": self.hash,
            "samples": len(self),
            "datasets": [{"spec": ds.spec, "name": ds.name, "hash": ds.hash,
                          "sessions": [{"name": f.name, "place": f.place, "pose_frame": f.pose_frame,
                                        "samples": len(f)} for f in ds.frames]} for ds in self.datasets],
        }
