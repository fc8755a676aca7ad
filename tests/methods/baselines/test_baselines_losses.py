"""The baselines' published losses, computed by hand on small batches, and the training task's plumbing."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
import torch

from lprbench.errors import UsageError
from lprbench.methods.training import (BaselineTask, TrainConfig, multi_similarity_loss, partners,
                                       triplet_loss)
from lprbench.training.task import Batch

# four samples on a line: 0 and 1 are one place, 2 and 3 another
EMB = torch.tensor([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0], [3.5, 0.0]])
POS = torch.tensor([[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]], dtype=torch.bool)
NEG = ~POS & ~torch.eye(4, dtype=torch.bool)


def test_partners_of_the_pair_layout():
    assert partners(6).tolist() == [1, 0, 3, 2, 5, 4]


def test_bevplace_triplet_partner_and_hardest_negative():
    """Euclidean, margin 0.3: row 0: d+ = 1, hardest d- = 3 -> 0; row 1: d+ = 1, d- = 2 -> 0;
    row 2: d+ = 0.5, d- = 2 -> 0; all zero. With margin 1.8: rows 0..3 give 0, 0.8, 0.3, 0 -> mean 0.275."""
    loss, _ = triplet_loss(EMB, POS, NEG, margin=0.3, squared=False, positive="partner", negatives_used="hardest")
    assert float(loss) == pytest.approx(0.0)
    loss, stats = triplet_loss(EMB, POS, NEG, margin=1.8, squared=False, positive="partner",
                               negatives_used="hardest")
    assert float(loss) == pytest.approx((0 + 0.8 + 0.3 + 0) / 4, abs=1e-6)
    assert stats["triplet_rows"] == 4


def test_overlaptransformer_triplet_squared_summed_over_negatives():
    """Squared, margin 5, every negative used (num_negatives >= 2): row 0: d+ = 1, d- = 9, 12.25 -> 0 + 0;
    row 1: 1 + 5 - 4 = 2 and 1 + 5 - 6.25 < 0 -> 2; row 2: 0.25 + 5 - 9 < 0, 0.25 + 5 - 4 = 1.25;
    row 3: 0.25 + 5 - 12.25 < 0, 0.25 + 5 - 6.25 < 0 -> 0. Mean (0 + 2 + 1.25 + 0) / 4."""
    loss, _ = triplet_loss(EMB, POS, NEG, margin=5.0, squared=True, positive="hardest", negatives_used="sample",
                           num_negatives=6, generator=torch.Generator().manual_seed(0))
    assert float(loss) == pytest.approx(3.25 / 4, abs=1e-6)


def test_triplet_gradient_is_finite_at_coincident_embeddings():
    emb = torch.zeros(4, 3, requires_grad=True)
    loss, _ = triplet_loss(emb, POS, NEG, margin=0.3, squared=False, positive="partner", negatives_used="hardest")
    loss.backward()
    assert torch.isfinite(emb.grad).all() and float(loss.detach()) == pytest.approx(0.3)


def test_multi_similarity_by_hand():
    """Unit embeddings at angles 0, 0.2, 1.0, 1.3 rad; cosine similarities s = cos(difference)."""
    angles = torch.tensor([0.0, 0.2, 1.0, 1.3])
    emb = torch.stack([torch.cos(angles), torch.sin(angles)], 1)
    got, stats = multi_similarity_loss(emb, POS, NEG, alpha=1.0, beta=50.0, base=0.0, epsilon=0.1)
    s = np.cos(angles.numpy()[:, None] - angles.numpy()[None, :])
    rows = []
    for a in range(4):
        pos = [p for p in range(4) if POS[a, p]]
        neg = [n for n in range(4) if NEG[a, n]]
        keep_p = [p for p in pos if s[a, p] - 0.1 < max(s[a, n] for n in neg)]
        keep_n = [n for n in neg if s[a, n] + 0.1 > min(s[a, p] for p in pos)]
        rows.append(math.log(1 + sum(math.exp(-s[a, p]) for p in keep_p))
                    + math.log(1 + sum(math.exp(50 * s[a, n]) for n in keep_n)) / 50)
    assert float(got) == pytest.approx(np.mean(rows), rel=1e-5)
    assert stats["mined_positive_pairs"] >= 0


class _Data:
    """TrainingSet-like: sample i's 'scan' is its index (the fake method's view reads it)."""

    def __init__(self):
        self.loads = []

    def load(self, i):
        self.loads.append(i)
        return i


class _Method:
    """ViewMethod-like: view = a constant image, sample = view + noise from the row's generator."""

    name = "fake"
    published_loss = {"kind": "triplet", "margin": 0.3, "squared": False, "positive": "partner",
                      "negatives": "hardest"}
    network = torch.nn.Identity()

    class config:
        @staticmethod
        def to_dict():
            return {"x": 1}

    def initialisation(self):
        return {"kind": "random", "seed": 0}

    def view(self, scan):
        return np.full((2,), float(scan), np.float32)

    def shared_augmentation(self, rng):
        return {"offset": float(rng.normal())}

    def sample(self, view, rng=None, shared=None):
        return view if rng is None else view + rng.normal(size=2).astype(np.float32) + shared["offset"]

    def collate(self, samples):
        return torch.from_numpy(np.stack(samples))

    def augmentation(self):
        return {"noise": 1}


def _task(**settings) -> BaselineTask:
    """A task around the fake method (the constructor insists on a real ViewMethod, so it is bypassed)."""
    task = BaselineTask.__new__(BaselineTask)
    task.method, task.data, task.train_config = _Method(), _Data(), TrainConfig(**settings)
    task.network = task.method.network
    task._views, task._lock, task.preparation = {}, threading.Lock(), {}
    return task


def test_inputs_are_a_function_of_the_batch_seed_and_views_are_cached():
    task = _task()
    batch = Batch(0, 0, np.array([5, 6, 7, 8]), np.zeros((4, 4), bool), np.zeros((4, 4), bool), (0, 0, 0))
    a = task.inputs(task.prepare(batch), 0, 4)
    b = task.inputs(task.prepare(batch), 0, 4)
    assert torch.equal(a, b) and a.shape == (4, 2)
    assert task.data.loads == [5, 6, 7, 8]  # the second batch used the cached views
    shard = task.inputs(task.prepare(batch), 2, 4)
    assert torch.equal(shard, a[2:])  # a row's augmentation does not depend on the shard
    other = Batch(0, 1, batch.indices, batch.positives, batch.negatives, (0, 0, 1))
    assert not torch.equal(task.inputs(task.prepare(other), 0, 4), a)
    plain = _task(augment=False)
    assert torch.equal(plain.inputs(plain.prepare(batch), 0, 4), torch.tensor([[5.0] * 2, [6.0] * 2, [7.0] * 2, [8.0] * 2]))


def test_loss_choice_and_recorded_spec():
    assert _task().loss_spec() == {"kind": "tsap", "tau": 0.01, "positives_per_query": 4}
    spec = _task(loss="published", margin=0.5).loss_spec()
    assert spec["kind"] == "triplet" and spec["margin"] == 0.5
    task = _task(loss="published")
    batch = Batch(0, 0, np.arange(4), POS.numpy(), NEG.numpy(), (0, 0, 0))
    loss, terms = task.loss([EMB], task.prepare(batch), [], torch.Generator())
    assert float(loss) == pytest.approx(0.0) and "triplet" in terms
    assert task.checkpoint_fields() == {"method": "fake", "method_config": {"x": 1}}
    with pytest.raises(UsageError):
        TrainConfig(loss="lazy")
