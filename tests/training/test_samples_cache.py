"""The training set's sample index and groups, and the relative-pose cache."""

from __future__ import annotations

import numpy as np
import pytest

from lprbench.errors import DataError
from lprbench.training.relpose_cache import RelPoseCache
from lprbench.training.samples import TrainingSet

from training_toy import ToyDataset, ToyFrames


def test_samples_groups_and_manifest():
    a, b = ToyDataset(k=6), ToyDataset(k=4)
    b.frames.append(ToyFrames("other", k=3))
    b.frames[-1].pose_frame = "elsewhere"  # another world frame: never a positive of the others
    data = TrainingSet([a, b])
    assert len(data) == 6 + 4 + 3
    assert data.index[6].tolist() == [1, 0, 0] and data.index[-1].tolist() == [1, 1, 2]
    assert data.groups.tolist() == [0] * 6 + [1] * 4 + [2] * 3  # datasets never share a frame
    assert data.ids[0] == "toy-loop/toy/0000"
    places = data.places()
    assert all(data.groups[j] == data.groups[i] for i in range(len(data)) for j in places.positives[i])
    manifest = data.manifest()
    assert manifest["samples"] == 13 and [d["name"] for d in manifest["datasets"]] == ["toy-loop", "toy-loop"]
    assert TrainingSet([a]).hash != TrainingSet([a, b]).hash


def test_relpose_cache_on_disk_inverse_and_damage(tmp_path):
    T = np.eye(4)
    T[:3, 3] = (1, 2, 3)
    cache = RelPoseCache(tmp_path, {"data": "x", "voxel": 0.4})
    calls = []
    assert np.array_equal(cache.get_or_compute(5, 1234, lambda: calls.append(1) or T), T)
    assert np.array_equal(cache.get_or_compute(5, 1234, lambda: calls.append(1) or T), T) and calls == [1]
    again = RelPoseCache(tmp_path, {"data": "x", "voxel": 0.4})  # a new process finds it on disk
    assert np.allclose(again.get(1234, 5), np.linalg.inv(T))
    assert RelPoseCache(tmp_path, {"data": "x", "voxel": 0.5}).get(5, 1234) is None  # another key
    path = next(tmp_path.rglob("5_1234.npy"))
    path.write_bytes(b"garbage")
    with pytest.raises(DataError, match="5_1234.npy"):
        RelPoseCache(tmp_path, {"data": "x", "voxel": 0.4}).get(5, 1234)
