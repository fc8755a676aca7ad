"""What a trainable method gives the shared trainer.

The trainer (lprbench.training.trainer) owns everything generic: the batch sampler (pairs of positives within
10 m, negatives beyond 30 m), multi-staged back-propagation in chunks, the optimiser recipes and schedule,
seeding, checkpoints with resume, the loss log, and the distributed path. A method owns what is specific to it:
its network, how a batch's samples become network inputs (projection, augmentation), what supervision it mines
beyond the batch masks (ImLPR: patch correspondences), and its loss. It provides that as a `TrainingTask`.

A method `m` (Method.trainable = True) is trainable by `lprbench train --method m` when it has a training
module satisfying `TrainingRecipe`: a dataclass `TrainConfig` of its training options (the `--set` keys that
are not the method's own config; a field `cache`, if it has one, receives the run's cache folder) and
`build_task(method, data, config, device) -> TrainingTask`. The module is `training` in the package of the
Method class: methods/imlpr/method.py -> methods/imlpr/training.py; the single-module methods
(methods/<name>.py) share methods/training.py. The method instance comes from the registry with
its config (architecture, initial weights); what is trained is `task.network`, and what the trainer saves is
`task.network.state_dict()` under "state_dict" plus `task.checkpoint_fields()`, so the method's weights reader
can rebuild the architecture (ImLPR: "imlpr_config").

Determinism contract: every random draw of a batch (augmentation, sampling inside the loss) must come from
`batch.seed` / the `generator` the trainer passes, never from global state, and `prepare` must give the same
plan on every process. Then a run is a function of (data, configs, seed), and resuming at an epoch or
changing the number of processes reproduces the uninterrupted single-process run (up to float summation
order).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol, Sequence, runtime_checkable

import numpy as np
import torch

from .samples import TrainingSet


@dataclass(frozen=True)
class Batch:
    """One global batch, the same on every process."""

    epoch: int  # 0-based
    step: int  # 0-based, within the epoch
    indices: np.ndarray  # (B,) int64 sample indices into the TrainingSet, laid out [a0, p0, a1, p1, ...]
    positives: np.ndarray  # (B, B) bool, row = query: within the positive radius (x-y), not itself
    negatives: np.ndarray  # (B, B) bool: beyond the negative radius, or of another group
    seed: tuple[int, ...]  # entropy for np.random.default_rng / SeedSequence: (run seed, epoch, step)

    def rng(self, *extra: int) -> np.random.Generator:
        """A generator for one purpose of this batch (`extra` names it, e.g. (0, j) for sample j's augmentation)."""
        return np.random.default_rng([*self.seed, *extra])


@runtime_checkable
class TrainingTask(Protocol):
    """A method's side of training; see the module docstring."""

    network: torch.nn.Module  # forward(inputs of a chunk) -> tensor or tuple of tensors, batch first

    def config(self) -> dict[str, Any]:
        """Every option that determines training (recorded; a resume must match it). JSON-serialisable."""

    def checkpoint_fields(self) -> dict[str, Any]:
        """Extra top-level entries of every saved weights file, for the method's weights reader."""

    def prepare(self, batch: Batch) -> Any:
        """The batch's plan: cheap, deterministic, identical on every process (e.g. augmentation parameters,
        which scan pairs get a patch loss)."""

    def inputs(self, plan: Any, start: int, stop: int) -> torch.Tensor:
        """Network inputs of batch rows [start, stop) (this process's shard), on the CPU."""

    def targets(self, plan: Any, part: int, parts: int) -> list:
        """Part `part` of `parts` of the batch's mined supervision, as a list of picklable items; the trainer
        concatenates every part's list (in part order) and passes the result to `loss`. [] when none."""

    def loss(self, outputs: Sequence[torch.Tensor], plan: Any, targets: list,
             generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        """(total loss, terms) on the outputs of the WHOLE batch (rows in batch order). `terms` holds each loss
        term and any statistic worth logging, as floats; `generator` (CPU) is the same on every process."""


class TrainingRecipe(Protocol):
    """The `training` module of a trainable method's package."""

    TrainConfig: type  # dataclass of training options, JSON-serialisable (asdict)
    build_task: Callable[..., TrainingTask]  # (method, data: TrainingSet, config, device: torch.device)


__all__ = ["Batch", "TrainingRecipe", "TrainingSet", "TrainingTask"]
