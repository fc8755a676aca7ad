"""What the learned baselines share: a seeded torch network behind the Method interface.

A learned method builds its network from its typed config (the random initialisation is seeded by
`config.seed`, so an untrained model is reproducible and its descriptors can be cached), optionally loads a
whole-network checkpoint (`config.weights`), turns scans into the network's input (`inputs`) and describes
them in batches of `config.batch_size` on `config.device`. Training (lprbench.training) uses the same
`network`, `inputs` and forward pass, so what is trained is exactly what is evaluated.

Checkpoints are read with ImLPR's reader (methods/imlpr/weights.py: torch pickle or safetensors, unwrapped
from "state_dict"/"model", a DataParallel `module.` prefix stripped) and loaded strictly: a missing,
unexpected or mis-shaped key is one DataError that names them.
"""

from __future__ import annotations

import abc
import contextlib
import copy
import dataclasses
import importlib.util
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import torch
from torch import nn

from lprbench.data.types import Scan
from lprbench.errors import UsageError
from lprbench.methods.base import Method, MethodConfig


RANDOM_WEIGHTS = "random"  # `weights=random`: the untrained network (what `lprbench train` starts from)


@dataclasses.dataclass
class LearnedConfig(MethodConfig):
    seed: int = 0  # seeds the random initialisation (and any deterministic sampling of the input)
    device: str = "auto"  # auto (cuda when present, else cpu) | cpu | cuda | cuda:N


def resolve_device(name: str) -> torch.device:
    """`auto` -> the first CUDA device when one is present, else the CPU; anything else as torch spells it."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise UsageError(f"device {name!r}: expected auto, cpu, cuda or cuda:N") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise UsageError(f"device {name!r} asked for, but this machine has no CUDA device")
    return device


@contextlib.contextmanager
def seeded(seed: int) -> Iterator[None]:
    """Run a block under torch's global generator seeded with `seed`, restoring the caller's state after."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def count_parameters(module: nn.Module, trainable_only: bool = False) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def needs_weights_message(name: str, missing: str | None = None) -> str:
    """Why a learned method cannot run without weights, and the two ways on (the `lprbench methods` reason)."""
    head = f"weights file {missing} not found" if missing else "needs weights"
    return (f"{head}: pass --set weights=FILE (a checkpoint, e.g. DIR/model.pth written by `lprbench train "
            f"--method {name} --dataset SPEC --out DIR`), or --set weights={RANDOM_WEIGHTS} to try the pipeline "
            f"with an untrained network (its results are labelled untrained)")


def weights_availability(name: str, config) -> tuple[bool, str]:
    """(True, "") when `config.weights` is `random` or an existing file; else (False, needs_weights_message)."""
    from pathlib import Path

    weights = getattr(config, "weights", None) if config is not None else None
    if weights == RANDOM_WEIGHTS:
        return True, ""
    if not weights:
        return False, needs_weights_message(name)
    if not Path(weights).expanduser().exists():
        return False, needs_weights_message(name, str(weights))
    return True, ""


def modules_present(*names: str) -> tuple[bool, str]:
    """(True, "") when every module can be found, else (False, why) — without importing them."""
    for name in names:
        try:
            found = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:  # a parent package is absent
            found = False
        if not found:
            return False, f"module {name!r} is not installed or not present"
    return True, ""


def range_image_preset(scan: Scan, name: str = "auto"):
    """The range-image preset a method uses for `scan`: `name`, or with "auto" the one the scan's format calls
    for (lprbench.views.presets.preset_for: its format, "-accumulated" for submaps)."""
    from lprbench.views.presets import preset, preset_for

    return preset_for(scan) if name == "auto" else preset(name)


def range_image_records(name: str = "auto") -> dict[str, Any]:
    """The settings of every range-image preset `name` may pick, for fingerprints."""
    from lprbench.views.presets import PRESETS, preset

    names = sorted(PRESETS) if name == "auto" else [name]
    return {n: dataclasses.asdict(preset(n)) for n in names}


class LearnedMethod(Method):
    """A Method whose descriptors come from a torch network. Subclasses implement `build_network` and
    `inputs`; the network's forward pass returns L2-normalised descriptors (B, D)."""

    trainable = True
    needs_weights = True  # run / extract refuse an unset `weights`: an untrained network never runs silently
    gpu = True
    Config = LearnedConfig
    # modules the method needs beyond torch; availability() checks them without importing
    requires: tuple[str, ...] = ()

    def __init__(self, config: LearnedConfig | None = None):
        super().__init__(config)
        self.device = resolve_device(self.config.device)
        with seeded(self.config.seed):
            self.network = self.build_network()
        self.weights_sha256: str | None = None
        if self.config.weights and self.config.weights != RANDOM_WEIGHTS:
            self.load_weights(self.config.weights)
        self.network.to(self.device).eval()

    @classmethod
    def availability(cls, config=None) -> tuple[bool, str]:
        """Its modules are present and `config.weights` names a file or `random` (unset: unavailable, so that
        `lprbench methods` says "needs weights" and `run` exits 4 saying how to get them)."""
        found, why = modules_present(*cls.requires)
        if not found:
            return False, why
        return weights_availability(cls.name, config)

    @property
    def untrained(self) -> bool:
        """True when no checkpoint was loaded (weights=random): run folders record it, tables say so."""
        return self.weights_sha256 is None

    @abc.abstractmethod
    def build_network(self) -> nn.Module:
        """The network, randomly initialised (under the config's seed) or from a backbone's weights."""

    @abc.abstractmethod
    def inputs(self, scans: Sequence[Scan]) -> Any:
        """The network's input for a batch of scans, on the CPU (a tensor or an object with `.to(device)`)."""

    def adapt_state_dict(self, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Hook: map a checkpoint's state dict onto this network's names (e.g. drop the authors' unused keys)."""
        return state

    def load_weights(self, path: str) -> None:
        from lprbench.methods.imlpr.weights import load_state, read_checkpoint

        checkpoint = read_checkpoint(path)
        load_state(self.network, self.adapt_state_dict(checkpoint.state_dict), checkpoint.path)
        self.weights_sha256 = checkpoint.sha256

    def describe(self, scans: Sequence[Scan]) -> np.ndarray:
        """(B, D) float32 L2-normalised descriptors, computed in eval mode without gradients."""
        size = max(1, int(self.config.batch_size))
        out = [self.embed(self.inputs(scans[start:start + size])) for start in range(0, len(scans), size)]
        if not out:
            return np.zeros((0, self.descriptor_dim or 0), np.float32)
        return np.ascontiguousarray(np.concatenate(out), dtype=np.float32)

    def embed(self, batch: Any) -> np.ndarray:
        """The network step alone: descriptors (B, D) float32 of a batch that `inputs` made (timed apart from the
        projection by `lprbench bench`)."""
        self.network.eval()
        with torch.inference_mode():
            return self.network(self.to_device(batch)).float().cpu().numpy()

    def to_device(self, batch: Any) -> Any:
        """The batch on the method's device; on CUDA a tensor goes through pinned memory with a non-blocking
        copy, so that the copy overlaps the work queued before it (one already there stays as it is)."""
        if self.device.type == "cuda" and isinstance(batch, torch.Tensor) and batch.device.type == "cpu":
            return batch.pin_memory().to(self.device, non_blocking=True)
        return batch.to(self.device)

    def for_workers(self) -> "LearnedMethod":
        """A shallow copy without the network: the workers only project."""
        clone = copy.copy(self)
        clone.__dict__.pop("network", None)
        return clone

    @property
    def parameter_count(self) -> int:
        return count_parameters(self.network)

    def fingerprint(self) -> dict[str, Any]:
        # the checkpoint's hash was taken when it was read: large files are not hashed twice
        return {
            "method": self.name,
            "config": self.config.to_dict(),
            "weights_sha256": self.weights_sha256,
            "initialisation": self.initialisation(),
            "parameters": self.parameter_count,
        }

    def initialisation(self) -> dict[str, Any]:
        """How the network's weights started before any checkpoint was loaded (recorded in fingerprint())."""
        return {"kind": "random", "seed": self.config.seed}


class ViewMethod(LearnedMethod):
    """A learned method whose input is built per scan in two steps, so that training can cache the costly one:
    `view(scan)` (the projection: a BEV or range image, sampled points; deterministic, cacheable) and
    `sample(view, rng, shared)` (the network's array for one scan; with a generator it applies the method's
    training augmentation, with None it is the evaluation input; `shared` holds the augmentation drawn once per
    batch by `shared_augmentation`), then `collate(samples)` batches them."""

    @abc.abstractmethod
    def view(self, scan: Scan) -> np.ndarray:
        """The scan's projection (deterministic)."""

    @abc.abstractmethod
    def sample(self, view: np.ndarray, rng: np.random.Generator | None = None,
               shared: dict[str, Any] | None = None) -> np.ndarray:
        """One scan's network array; augmented for training when `rng` is given."""

    @abc.abstractmethod
    def collate(self, samples: Sequence[np.ndarray]) -> Any:
        """The network input of a batch of samples, on the CPU."""

    def shared_augmentation(self, rng: np.random.Generator) -> dict[str, Any] | None:
        """Augmentation parameters drawn once per training batch and applied to all its samples (none here)."""
        return None

    def augmentation(self) -> dict[str, Any]:
        """What `sample(view, rng)` does in training (recorded with the training run)."""
        return {}

    def prepare_training(self, view_of: Callable[[int], np.ndarray], count: int) -> dict[str, Any]:
        """Hook run once before training on `count` samples whose views `view_of(i)` gives (e.g. BEVPlace++'s
        NetVLAD initialisation); returns what it did, recorded with the run. Nothing by default."""
        return {}

    def inputs(self, scans: Sequence[Scan]) -> Any:
        return self.collate([self.prepare(scan) for scan in scans])

    def prepare(self, scan: Scan) -> np.ndarray:
        return self.sample(self.view(scan))

    def views_yawed(self, scan: Scan, angles_deg: Sequence[float]) -> list[np.ndarray]:
        """view() of the scan turned about z by each angle (the yaw sweep's view hook: a view with a costly
        rotation-invariant part, such as the range image's exact normal ratio, overrides it to compute that once)."""
        from lprbench.views.yaw import rotate_scan

        return [self.view(rotate_scan(scan, a)) for a in angles_deg]

    def prepare_yawed(self, scan: Scan, angles_deg: Sequence[float]) -> list[np.ndarray]:
        return [self.sample(view) for view in self.views_yawed(scan, angles_deg)]

    def finish(self, prepared: Sequence[np.ndarray]) -> np.ndarray:
        return np.ascontiguousarray(self.embed(self.collate(list(prepared))), dtype=np.float32)
