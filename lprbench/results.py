"""The run folder: everything needed to trust and reproduce one evaluation.

    <out>/<dataset>/<method>/<protocol>/<YYYYmmdd-HHMMSS>[-N]/
                        <dataset>: `dataset_part` — the short name and the first 8 hex digits of the manifest
                        hash (`synth-town-os1-64-3fa2c1d0`), '+'-joined for several datasets, so that runs on
                        different data never share a path
        config.json     effective configuration (see `config_record`)
        metrics.json    {"protocol", "convention", "method", "dataset", "pairs": [...], "average": {...}, ...}
        records/<database>__<query>[__r<radius>][__yaw<deg>]/   per-query records (PairResult.save)
        run.log         the log of the run
    <out>/<dataset>/<method>/<protocol>/latest -> the newest run folder

A run folder is never overwritten: a second run in the same second gets a -2, -3 ... suffix. It is built in a
hidden staging folder beside it (`.<name>.partial-<pid>`) and renamed into place when complete, so a killed run
leaves no half-written run folder; stale staging folders of dead processes are removed by the next run there.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import platform
import shutil
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from lprbench import __version__
from lprbench.atomic import write_json
from lprbench.errors import DataError
from lprbench.locks import pid_alive

LOG = logging.getLogger("lprbench.results")

# distributions whose versions are recorded when installed (torch-family only when already imported)
_PACKAGES = ("numpy", "scipy", "pandas", "faiss-cpu", "open3d", "opencv-python-headless", "numba", "tqdm")
_IMPORTED_PACKAGES = {"torch": "torch", "torchvision": "torchvision", "timm": "timm", "safetensors": "safetensors"}


class RunFolder:
    """A run folder under construction. Use `create`, write into `.path`, then `finish()`."""

    def __init__(self, parent: Path, name: str):
        self.parent = parent
        self.name = name
        self.path = parent / f".{name}.partial-{os.getpid()}"

    @classmethod
    def create(cls, out: str | os.PathLike, dataset: str, method: str, protocol: str) -> "RunFolder":
        parent = Path(out) / dataset / method / protocol
        parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_staging(parent)
        folder = cls(parent, time.strftime("%Y%m%d-%H%M%S"))
        folder.path.mkdir(parents=True)  # parents again: a failed run beside us may just have removed them
        return folder

    @contextlib.contextmanager
    def logging(self) -> Iterator[None]:
        """Send the `lprbench` loggers' records to run.log for the duration (warnings also to stderr, unless the
        application configured logging itself)."""
        handler = _RunLog(self.path / "run.log", encoding="utf-8")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        handlers = [handler]
        if not logging.getLogger().handlers:  # with a handler of ours present, logging's last resort is silent
            stderr = logging.StreamHandler(sys.stderr)
            stderr.setLevel(logging.WARNING)
            stderr.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
            handlers.append(stderr)
        root = logging.getLogger("lprbench")
        previous = root.level
        for h in handlers:
            root.addHandler(h)
        if root.level == logging.NOTSET or root.level > logging.INFO:
            root.setLevel(logging.INFO)
        try:
            yield
        finally:
            for h in handlers:
                root.removeHandler(h)
                h.close()
            root.setLevel(previous)
        if handler.error is not None:  # run.log lost lines (a full disk): the run folder is not complete
            raise handler.error

    def write_json(self, name: str, obj: Any) -> None:
        write_json(self.path / name, _finite(obj))

    def records_dir(self, name: str) -> Path:
        return self.path / "records" / name

    def finish(self) -> Path:
        """Move the staging folder to its final, never-used name and point `latest` at it."""
        for attempt in range(1, 1000):
            final = self.parent / (self.name if attempt == 1 else f"{self.name}-{attempt}")
            if final.exists() or final.is_symlink():
                continue
            try:
                os.rename(self.path, final)
            except OSError:
                if final.exists():  # another run took the name between the check and the rename
                    continue
                raise
            _point_latest(self.parent, final.name)
            self.path = final
            return final
        raise RuntimeError(f"no free run folder name for {self.name} in {self.parent}")

    def discard(self) -> None:
        """Remove the staging folder, and the <dataset>/<method>/<protocol> folders when it leaves them empty."""
        shutil.rmtree(self.path, ignore_errors=True)
        parent = self.parent
        for _ in range(3):
            try:
                parent.rmdir()  # only when empty: another run's folders are never touched
            except OSError:
                break
            parent = parent.parent


class _RunLog(logging.FileHandler):
    """run.log; a failed write (a full disk) is kept and raised when the run ends, instead of logging's
    traceback on stderr and a silently incomplete log."""

    error: OSError | None = None

    def handleError(self, record: logging.LogRecord) -> None:
        e = sys.exc_info()[1]
        if isinstance(e, OSError):
            self._keep(e)
        else:
            super().handleError(record)

    def close(self) -> None:
        try:
            super().close()  # flushes
        except OSError as e:
            self._keep(e)

    def _keep(self, e: OSError) -> None:
        if self.error is None:
            self.error = e if e.filename is not None else OSError(e.errno, e.strerror, self.baseFilename)


def _point_latest(parent: Path, name: str) -> None:
    tmp = parent / f".latest.{os.getpid()}"
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    os.symlink(name, tmp)
    try:
        os.replace(tmp, parent / "latest")
    except BaseException as e:  # an OSError, or a signal between the two calls: never leave the temporary link
        tmp.unlink(missing_ok=True)
        if not isinstance(e, OSError):
            raise
        latest = parent / "latest"
        why = "is a real folder" if latest.is_dir() and not latest.is_symlink() else (e.strerror or str(e))
        raise DataError(latest, f"{why}, where lprbench keeps the link to the newest run: not updated. The run "
                                f"folder {parent / name} is complete; move {latest} away") from None


def _remove_stale_staging(parent: Path) -> None:
    for p in parent.glob(".*.partial-*"):
        pid = p.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not pid_alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)


def dataset_part(name: str, manifest_hash: str | None) -> str:
    """The run-folder path part of one dataset: `synth-town-os1-64-3fa2c1d0` (the name alone without a hash).
    The manifest hash is the data's identity (spec, parameters, file names, poses), not where it lies."""
    return f"{name}-{manifest_hash[:8]}" if manifest_hash else name


def versions() -> dict[str, str]:
    """Versions of lprbench, Python and the installed packages that shape results."""
    out = {"lprbench": __version__, "python": platform.python_version()}
    for dist in _PACKAGES:
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[dist] = metadata.version(dist)
    for module, dist in _IMPORTED_PACKAGES.items():
        if module in sys.modules:
            with contextlib.suppress(metadata.PackageNotFoundError):
                out[dist] = metadata.version(dist)
    return out


def config_record(*, command: list[str], method: dict, protocol: dict, convention: dict, datasets: list[dict],
                  descriptors: list[dict], label: str | None = None) -> dict[str, Any]:
    """config.json: command (argv), created (local ISO time), label (`run --label`, or null), versions, method
    (name, config, weights_sha256, untrained, input, search), protocol (name, config), convention (name, its
    settings and the parameters it applied), datasets (spec, name, hash, params), descriptors (the descriptor
    sets read: path, key)."""
    return {
        "command": list(command),
        "label": label,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "versions": versions(),
        "method": method,
        "protocol": protocol,
        "convention": convention,
        "datasets": datasets,
        "descriptors": descriptors,
    }


def _finite(obj: Any) -> Any:
    """JSON has no NaN: a non-finite float becomes null (metrics never produce one; this keeps files valid)."""
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        LOG.warning("a non-finite value was written as null")
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj
