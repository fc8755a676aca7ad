"""The training recipe of the single-module learned baselines: bevplace++, overlaptransformer, salad, boq and
minkloc3dv2 (lprbench.training.task: the trainer looks for a `training` module in the package of a method's
class, and for these methods that package is lprbench.methods).

Each of them is a `ViewMethod` (lprbench.methods.learned): a sample's projection (`view`: BEV image, range
image, sampled points) is computed once per training sample and kept in memory (`cache_views`), and every
batch row is then augmented from its own generator (`batch.rng(0, row)`) plus, where the method has one, an
augmentation drawn once per batch (`batch.rng(1)`). What is trained is the method's own network, so the saved
`model.pth` ({"state_dict": ...}) is what `--set weights=...` of the same method loads.

Losses (`loss=`):
  - `tsap` (default, the same for every method, as the ImLPR paper trains its baselines): Truncated Smooth-AP
    of lprbench.training.tsap on the batch's positives (<= 10 m) and negatives (> 30 m);
  - `published`: the method's own published loss (`published_loss` of its class), computed within the batch:
      bevplace++  triplet, Euclidean distances, margin 0.3, the row's pair partner as positive and its hardest
                  negative in the batch (the authors mine the hardest of 10 negatives over the training set);
      overlaptransformer  triplet, squared distances, margin 0.5, the farthest of the row's positives in the
                  batch, summed over 6 negatives drawn from the batch (the authors: 6 positives, 6 negatives);
      salad, boq  Multi-Similarity (alpha 1, beta 50, base 0) on the pairs kept by the Multi-Similarity miner
                  (epsilon 0.1), cosine similarity, averaged over rows (pytorch-metric-learning's defaults
                  as both papers configure them);
      minkloc3dv2  Truncated Smooth-AP, i.e. the default.
"""

from __future__ import annotations

import dataclasses
import threading
from typing import Any, Sequence

import numpy as np
import torch

from lprbench.errors import UsageError, choices_message
from lprbench.methods.learned import ViewMethod
from lprbench.training.task import Batch, TrainingSet
from lprbench.training.tsap import pairwise_similarity, truncated_smooth_ap

LOSSES = ("tsap", "published")


@dataclasses.dataclass
class TrainConfig:
    loss: str = "tsap"  # tsap | published (the method's own, see the module docstring)
    tau: float = 0.01  # TSAP temperature
    positives_per_query: int = 4  # TSAP
    margin: float | None = None  # triplet margin of loss=published; None: the method's published margin
    augment: bool = True  # the method's training augmentation
    cache_views: bool = True  # keep every sample's projection in memory

    def __post_init__(self):
        if self.loss not in LOSSES:
            raise UsageError(choices_message("baseline training loss", self.loss, LOSSES))
        if self.tau <= 0 or self.positives_per_query < 1:
            raise UsageError("need tau > 0 and positives_per_query >= 1")


def partners(n: int) -> torch.Tensor:
    """Row of each row's pair partner in a batch laid out [a0, p0, a1, p1, ...]."""
    rows = torch.arange(n)
    return rows + 1 - 2 * (rows % 2)


def triplet_loss(embeddings: torch.Tensor, positives: torch.Tensor, negatives: torch.Tensor, *, margin: float,
                 squared: bool, positive: str, negatives_used: str, num_negatives: int = 6,
                 generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """Triplet loss within a batch, averaged over rows that have a positive and a negative.

    positive: "partner" (the row's pair partner) or "hardest" (its farthest positive); negatives_used:
    "hardest" (max over negatives of the hinge, i.e. the nearest negative) or "sample" (the hinge summed over
    `num_negatives` negatives drawn uniformly with `generator`)."""
    d = -pairwise_similarity(embeddings, "euclidean")
    if squared:
        d = d * d
    n = len(embeddings)
    pos = positives.to(embeddings.device, torch.bool)
    neg = negatives.to(embeddings.device, torch.bool)
    if positive == "partner":
        partner = partners(n).to(embeddings.device)
        d_pos = d.gather(1, partner[:, None]).squeeze(1)
        has_pos = pos.gather(1, partner[:, None]).squeeze(1)
    else:
        d_pos = d.masked_fill(~pos, float("-inf")).max(1).values
        has_pos = pos.any(1)
    hinge = (margin + d_pos[:, None] - d).clamp_min(0.0)
    if negatives_used == "hardest":
        per_row = hinge.masked_fill(~neg, float("-inf")).max(1).values
    else:
        keys = torch.rand(n, n, generator=generator).to(embeddings.device).masked_fill(~neg, float("inf"))
        picked = torch.zeros_like(neg)
        order = keys.argsort(1)[:, :num_negatives]
        picked.scatter_(1, order, True)
        picked &= neg
        per_row = (hinge * picked).sum(1)
    rows = has_pos & neg.any(1)
    if not bool(rows.any()):
        return embeddings.sum() * 0.0, {"triplet_rows": 0.0}
    loss = per_row[rows].mean()
    active = float((per_row[rows] > 0).float().mean())
    return loss, {"triplet_rows": float(rows.sum()), "active_fraction": active}


def multi_similarity_loss(embeddings: torch.Tensor, positives: torch.Tensor, negatives: torch.Tensor, *,
                          alpha: float = 1.0, beta: float = 50.0, base: float = 0.0,
                          epsilon: float = 0.1) -> tuple[torch.Tensor, dict[str, float]]:
    """Multi-Similarity loss (Wang et al. 2019) on the pairs its miner keeps, cosine similarity.

    Miner: a positive pair (a, p) is kept when s_ap - epsilon < max_n s_an, a negative pair (a, n) when
    s_an + epsilon > min_p s_ap. Loss of row a: log(1 + sum_p exp(-alpha (s_ap - base))) / alpha +
    log(1 + sum_n exp(beta (s_an - base))) / beta over its kept pairs (0 without any); mean over rows."""
    unit = torch.nn.functional.normalize(embeddings, dim=1)
    s = unit @ unit.t()
    pos = positives.to(s.device, torch.bool)
    neg = negatives.to(s.device, torch.bool)
    hardest_neg = s.detach().masked_fill(~neg, float("-inf")).max(1, keepdim=True).values
    hardest_pos = s.detach().masked_fill(~pos, float("inf")).min(1, keepdim=True).values
    keep_pos = pos & (s.detach() - epsilon < hardest_neg)
    keep_neg = neg & (s.detach() + epsilon > hardest_pos)

    def soft_term(x: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        # log(1 + sum exp(x)) over kept entries, stably: logsumexp over [0, kept x]
        x = x.masked_fill(~keep, float("-inf"))
        return torch.logsumexp(torch.cat([torch.zeros_like(x[:, :1]), x], dim=1), dim=1)

    loss_rows = soft_term(-alpha * (s - base), keep_pos) / alpha + soft_term(beta * (s - base), keep_neg) / beta
    return loss_rows.mean(), {"mined_positive_pairs": float(keep_pos.sum()),
                              "mined_negative_pairs": float(keep_neg.sum())}


class BaselineTask:
    """A TrainingTask for one ViewMethod (see the module docstring)."""

    def __init__(self, method: ViewMethod, data: TrainingSet, config: TrainConfig, device: torch.device):
        if not isinstance(method, ViewMethod):
            raise UsageError(f"method {method.name!r} has no per-scan view to train from")
        self.method = method
        self.data = data
        self.train_config = config
        self.network = method.network
        self._views: dict[int, np.ndarray] = {}
        self._lock = threading.Lock()
        self.preparation = method.prepare_training(self.view, len(data))

    def config(self) -> dict[str, Any]:
        return {"method": self.method.name, "method_config": self.method.config.to_dict(),
                "initialisation": self.method.initialisation(), "preparation": self.preparation,
                "train": dataclasses.asdict(self.train_config),
                "loss": self.loss_spec(),
                "augmentation": self.method.augmentation() if self.train_config.augment else {}}

    def checkpoint_fields(self) -> dict[str, Any]:
        return {"method": self.method.name, "method_config": self.method.config.to_dict()}

    def loss_spec(self) -> dict[str, Any]:
        if self.train_config.loss == "tsap":
            return {"kind": "tsap", "tau": self.train_config.tau,
                    "positives_per_query": self.train_config.positives_per_query}
        spec = dict(self.method.published_loss)
        if spec["kind"] == "tsap":
            spec.update(tau=self.train_config.tau, positives_per_query=self.train_config.positives_per_query)
        if spec["kind"] == "triplet" and self.train_config.margin is not None:
            spec["margin"] = self.train_config.margin
        return spec

    def view(self, index: int) -> np.ndarray:
        if not self.train_config.cache_views:
            return self.method.view(self.data.load(index))
        with self._lock:
            cached = self._views.get(index)
        if cached is None:
            cached = self.method.view(self.data.load(index))
            with self._lock:
                self._views[index] = cached
        return cached

    def prepare(self, batch: Batch) -> dict[str, Any]:
        shared = self.method.shared_augmentation(batch.rng(1)) if self.train_config.augment else None
        return {"batch": batch, "shared": shared}

    def inputs(self, plan: dict[str, Any], start: int, stop: int):
        batch: Batch = plan["batch"]
        samples = []
        for row in range(start, stop):
            rng = batch.rng(0, row) if self.train_config.augment else None
            samples.append(self.method.sample(self.view(int(batch.indices[row])), rng, plan["shared"]))
        return self.method.collate(samples)

    def targets(self, plan: dict[str, Any], part: int, parts: int) -> list:
        return []

    def loss(self, outputs: Sequence[torch.Tensor], plan: dict[str, Any], targets: list,
             generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        batch: Batch = plan["batch"]
        embeddings = outputs[0]
        positives, negatives = torch.as_tensor(batch.positives), torch.as_tensor(batch.negatives)
        spec = self.loss_spec()
        if spec["kind"] == "tsap":
            loss, stats = truncated_smooth_ap(embeddings, positives, negatives, tau=spec["tau"],
                                              positives_per_query=spec["positives_per_query"])
        elif spec["kind"] == "triplet":
            loss, stats = triplet_loss(embeddings, positives, negatives, margin=spec["margin"],
                                       squared=spec["squared"], positive=spec["positive"],
                                       negatives_used=spec["negatives"], num_negatives=spec.get("num_negatives", 6),
                                       generator=generator)
        else:
            loss, stats = multi_similarity_loss(embeddings, positives, negatives, alpha=spec["alpha"],
                                                beta=spec["beta"], base=spec["base"], epsilon=spec["epsilon"])
        return loss, {spec["kind"]: float(loss.detach()), **stats}


def build_task(method: ViewMethod, data: TrainingSet, config: TrainConfig, device: torch.device) -> BaselineTask:
    return BaselineTask(method, data, config, device)


__all__ = ["BaselineTask", "TrainConfig", "build_task", "multi_similarity_loss", "partners", "triplet_loss"]
