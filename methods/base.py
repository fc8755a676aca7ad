"""The method interface: what every LPR method declares and does.

A method turns a batch of scans into float32 descriptors. Most give L2-normalised vectors compared by
Euclidean distance (retrieval's default). A method may instead bring its own search (`search()` returns an
object with retrieval's searcher signature, e.g. Scan Context's ring-key candidates + column-shift re-ranking),
which may also estimate yaw. Methods import nothing from retrieval or protocols: a custom search is duck-typed.
"""

from __future__ import annotations

import abc
import dataclasses
import hashlib
from pathlib import Path
from typing import Any, ClassVar, Protocol, Sequence

import numpy as np

from lprbench.config import from_overrides as config_from_overrides
from lprbench.data.types import Scan
from lprbench.errors import UsageError

INPUTS = ("points", "range_image", "bev")


class Search(Protocol):
    """What retrieval calls. `prefix[q]`, when given, is how many leading database rows query q may match
    (databases are in time order, so a time exclusion is a prefix). Returns (ids, distances, yaw), each
    (Q, k); ids padded with -1 and distances with +inf where fewer than k rows are allowed; yaw is None or
    radians (the rotation that best aligns the database scan to the query)."""

    def search(self, database: np.ndarray, queries: np.ndarray, k: int,
               prefix: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]: ...


@dataclasses.dataclass(frozen=True)
class LocalFeatures:
    """One scan's local features for geometric re-ranking (lprbench.rerank): P patches (or keypoints), each
    with a unit-norm feature and a 3-D point in the scan's sensor frame (metres)."""

    features: np.ndarray  # (P, C) float16 or float32, unit L2 norm per row
    points: np.ndarray  # (P, 3) float32 m, sensor frame (x forward, y left, z up)
    cells: np.ndarray  # (P,) int64 where each came from (e.g. row-major patch index), for inspection
    ground: np.ndarray | None = None  # (P,) bool: on the ground as the method judges it (None: not judged)

    def __post_init__(self):
        p = self.features.shape[0]
        if self.features.ndim != 2 or self.points.shape != (p, 3) or self.cells.shape != (p,) or (
                self.ground is not None and self.ground.shape != (p,)):
            raise ValueError(f"local features {self.features.shape}, points {self.points.shape}, cells "
                             f"{self.cells.shape}: expected (P, C), (P, 3), (P,) and ground (P,) or None")


@dataclasses.dataclass
class MethodConfig:
    """Base of every method's typed config. Subclasses add fields; all values are JSON-serialisable."""

    batch_size: int = 8
    weights: str | None = None  # path of a local weights file, where the method takes one

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_overrides(cls, overrides: dict[str, str] | None = None, **kwargs) -> "MethodConfig":
        """Build from `key=value` strings (the CLI's --set), converting each to the field's type."""
        return config_from_overrides(cls, overrides, **kwargs)


class Method(abc.ABC):
    """One LPR method. Subclasses set the class attributes and implement `describe`."""

    name: ClassVar[str]  # lower-case registry name, e.g. "scancontext"
    input: ClassVar[str]  # one of INPUTS
    trainable: ClassVar[bool] = False
    needs_weights: ClassVar[bool] = False
    gpu: ClassVar[bool] = False  # can use CUDA when present
    paper: ClassVar[str] = ""  # citation
    Config: ClassVar[type[MethodConfig]] = MethodConfig

    def __init__(self, config: MethodConfig | None = None):
        self.config = config or self.Config()

    @classmethod
    def availability(cls, config: MethodConfig | None = None) -> tuple[bool, str]:
        """Whether the method can run on this machine with `config` (None: the defaults, which is what
        `lprbench methods` lists), and if not why (missing optional dependency or weights). Must not raise and
        must not import heavy optional dependencies that may be missing."""
        return True, ""

    @abc.abstractmethod
    def describe(self, scans: Sequence[Scan]) -> np.ndarray:
        """Descriptors of a batch of scans: (B, D) float32."""

    # -- extraction in two steps (lprbench.loader): prepare() per scan in loader workers, finish() per batch --

    def prepare(self, scan: Scan) -> Any:
        """The per-scan CPU part of describing (the projection: a view, sampled points, ...), run in the
        extraction's worker processes: deterministic, and its result picklable. finish(prepare(s) for s in a
        batch) equals describe(batch). Default: the scan itself (the workers only load; describe runs in
        finish)."""
        return scan

    def prepare_yawed(self, scan: Scan, angles_deg: Sequence[float]) -> list[Any]:
        """prepare() of the scan turned counter-clockwise about z by each angle (lprbench.views.yaw.rotate_scan),
        for the yaw sweep. A method whose projection has a costly rotation-invariant part computes it once here."""
        from lprbench.views.yaw import rotate_scan

        return [self.prepare(rotate_scan(scan, a)) for a in angles_deg]

    def finish(self, prepared: Sequence[Any]) -> np.ndarray:
        """Descriptors (B, D) float32 of a batch of prepare() results: the network step, in the main process."""
        return self.describe(list(prepared))

    def for_workers(self) -> "Method":
        """What the loader workers receive (pickled) to call prepare() with."""
        return self

    def search(self) -> Search | None:
        """A custom search, or None for exact Euclidean retrieval on the descriptors."""
        return None

    @property
    def has_local_features(self) -> bool:
        """Whether the method gives local features: it does when it overrides `local_features`."""
        return type(self).local_features is not Method.local_features

    def local_features(self, scans: Sequence[Scan]) -> list[LocalFeatures]:
        """Per-scan local features for geometric re-ranking, computed from the scans as describe() sees
        them. A method gives them by overriding this (`has_local_features`); the pipeline refuses a re-ranker
        that needs them before any work, and any other caller gets the same refusal here."""
        raise UsageError(f"{self.name} gives no per-scan local features (imlpr does): nothing to re-rank "
                         "geometrically")

    @property
    def descriptor_dim(self) -> int | None:
        return None

    def fingerprint(self) -> dict[str, Any]:
        """Everything that determines the descriptors: the cache key and the run's config.json use it."""
        return {
            "method": self.name,
            "config": self.config.to_dict(),
            "weights_sha256": file_sha256(self.config.weights) if self.config.weights else None,
        }


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()
