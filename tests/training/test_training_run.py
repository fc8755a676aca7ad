"""A short ImLPR training run on the synthetic town (tiny backbone, CPU, fixed seed): the loss falls and
R@1 of yaw-rotated queries rises above the untrained model's.

R@1 here: every keyframe is a query, rotated by a random yaw (its range image rolled by a random number of
columns, seeded), against the un-rotated descriptors of all OTHER keyframes; a hit when the nearest lies within
10 m (x-y). This needs no revisit between sessions (the synthetic routes change with the world's options), and
untrained networks are poor at it, since the ViT's absolute position embedding breaks the aggregation's
invariance to column shifts — which the roll augmentation trains.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lprbench.data import load_dataset
from lprbench.methods.imlpr.training import TrainConfig, build_task
from lprbench.methods.registry import create_method
from lprbench.training.samples import TrainingSet
from lprbench.training.trainer import TrainerConfig, train
from lprbench.views.range_image import pad_wrap

SPEC = "synth:town?sessions=2&sensor=os1-64&duration=30&seed=5"
TINY = {"backbone": "tiny", "num_clusters": "16", "cluster_dim": "16", "token_dim": "32", "device": "cpu"}
MARGIN = 0.1  # measured: 0.61 -> 0.80 (41 queries) with this spec, seed and schedule


def recall_at_1(method, images, xy, shifts) -> float:
    database = method.describe_images(np.stack([pad_wrap(image, 28) for image in images]))
    queries = method.describe_images(np.stack([pad_wrap(np.roll(image, s, axis=1), 28)
                                               for image, s in zip(images, shifts)]))
    d = np.linalg.norm(queries[:, None] - database[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    nearest = d.argmin(axis=1)
    return float(np.mean(np.linalg.norm(xy - xy[nearest], axis=1) <= 10.0))


@pytest.mark.slow
def test_training_lowers_the_loss_and_raises_recall(tmp_path):
    data = TrainingSet([load_dataset(SPEC)])
    assert len(data) >= 30, f"{SPEC} has only {len(data)} keyframes"
    method = create_method("imlpr", TINY, weights="random", seed=0)
    task = build_task(method, data, TrainConfig(mining="corrected", cache=str(tmp_path / "cache")),
                      torch.device("cpu"))
    images = [task.images[i] for i in range(len(data))]
    xy = data.positions[:, :2]
    shifts = np.random.default_rng(1).integers(0, 1022, len(data))
    before = recall_at_1(method, images, xy, shifts)

    summary = train(task, data, TrainerConfig(epochs=4, batch_size=16, chunk=16, recipe="paper", lr=1e-3, seed=0),
                    tmp_path / "run")
    losses = [e["loss"] for e in summary["epochs"]]
    assert losses[-1] < losses[0] - 0.5, losses
    trained = create_method("imlpr", TINY, weights=str(tmp_path / "run" / "model.pth"))
    after = recall_at_1(trained, images, xy, shifts)
    print(f"R@1 of yaw-rotated queries: {before:.3f} untrained -> {after:.3f} trained; loss per epoch {losses}; "
          f"{summary['seconds']:.0f} s")
    assert after >= before + MARGIN, (before, after)
