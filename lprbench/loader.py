"""Overlapped extraction: scans loaded and projected in worker processes, the network run in the main process.

    workers: load scan -> method.prepare (or prepare_yawed for the yaw sweep's angles)   [torch DataLoader, spawn]
    main:    batch the prepared scans -> method.finish (the network; pinned, non-blocking copies on CUDA)

`prepared(...)` yields the jobs' results in job order whatever the number of workers, so the batches the main
process forms — and hence the descriptors — are the same as with workers=0, which runs everything in the main
process (tested). Workers receive `method.for_workers()` (learned methods without their network) and the dataset,
pickled; they start with the spawn method (safe beside CUDA and threads). Prepared arrays cross to the main
process in shared memory: a list of arrays of one shape as one tensor (`_Shared`), prepared objects that name
their arrays (`loader_arrays`) with those arrays in one byte tensor (`_Packed`); anything else is pickled. An
expected problem in a worker (a lprbench error: bad scan file, ...) is raised again in the main process with its
type and message.

Stage times (`Stages`): load and projection are summed in the workers (worker-seconds: with several workers
they overlap the network and each other), network, search and scoring in the main process; `wait` is the time
the main process spent waiting for the workers, `extract` the wall time of whole extractions (cache reads
included), `scoring` the protocols' time less extraction and search.
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Sequence

from lprbench.errors import LprbenchError, UsageError

log = logging.getLogger("lprbench.loader")

STAGES = ("load", "project", "network", "wait", "extract", "search", "scoring")
PREFETCH = 2  # jobs each worker prepares ahead


@dataclass
class Stages:
    """Seconds and counts per stage of a run: load and project per scan, network per scan and angle, search
    and scoring per evaluated pair."""

    seconds: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(STAGES, 0))
    workers: int = 0

    def add(self, stage: str, seconds: float, count: int = 1) -> None:
        self.seconds[stage] += seconds
        self.counts[stage] += count

    @contextlib.contextmanager
    def timed(self, stage: str, count: int = 1):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add(stage, time.perf_counter() - start, count)

    def to_dict(self) -> dict[str, Any]:
        """The record in config.json: per stage total seconds, count and milliseconds per item."""
        return {"workers": self.workers, **{
            s: {"seconds": round(self.seconds[s], 4), "count": self.counts[s],
                "ms_each": round(1000 * self.seconds[s] / self.counts[s], 3) if self.counts[s] else None}
            for s in STAGES}}

    def summary(self) -> str:
        """One line for run.log."""
        parts = [f"{s} {self.seconds[s]:.2f} s / {self.counts[s]}" for s in STAGES if self.counts[s]]
        return f"stage times ({self.workers} loader workers): " + (", ".join(parts) or "nothing timed")


def available_cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


AUTO_MIN_JOBS = 32  # an automatic choice uses no worker below this many scans: process starts cost seconds


def default_workers() -> int:
    """Loader worker processes by default: one per core left beside the main process (0 on a single core)."""
    return max(0, available_cores() - 1)


def workers_for(workers: int | None, jobs: int) -> int:
    """The workers an extraction of `jobs` scans uses: as given, or (None) the default for enough scans (and
    `prepared` then also requires a method with a projection step that can be sent to a spawned process)."""
    if workers is None:
        return default_workers() if jobs >= AUTO_MIN_JOBS else 0
    return max(0, min(int(workers), jobs if jobs > 1 else 0))


def add_workers_option(parser) -> None:
    """The `--workers N` option of the commands that extract (run, extract)."""
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="loader worker processes that read and project scans while the network runs "
                             f"(default: cores - 1, here {default_workers()}, for extractions of at least "
                             f"{AUTO_MIN_JOBS} scans by a method with a projection step; 0: all in the main "
                             "process)")


def check_workers(workers: int | None) -> int | None:
    """--workers as given (None: automatic, see workers_for), refusing a negative count."""
    if workers is not None and workers < 0:
        raise UsageError(f"--workers must be 0 or more, got {workers}")
    return workers


@dataclass(frozen=True)
class Job:
    """One scan to prepare: frame k of session s, at the given yaw angles (None: unrotated, prepare()), or
    with each of the given degradations (lprbench.data.degrade; None: clean)."""

    session: int
    frame: int
    angles: tuple[float, ...] | None = None
    degradations: tuple | None = None


def prepared(method, dataset, jobs: Sequence[Job], *, workers: int | None = 0, stages: Stages | None = None,
             load: Callable[[Any, int], tuple[Any, Any]] | None = None) -> Iterator[tuple[Job, list[Any], Any]]:
    """(job, [prepared per angle], extra) for every job, in job order; load and projection in `workers`
    processes (None: automatic, workers_for). load(frames, k) -> (scan, extra) reads a sample (a top-level function, so that it pickles;
    default: frames.load(k), extra None)."""
    stages = stages if stages is not None else Stages()
    task = _Prepare(method.for_workers(), dataset, list(jobs), load or plain_load)
    automatic = workers is None
    workers = workers_for(workers, len(jobs))
    if automatic and workers and not (_projects(method) and _spawnable(task)):
        workers = 0
    stages.workers = max(stages.workers, workers)
    results = _in_workers(task, workers) if workers else (task[i] for i in range(len(task)))
    for job, result in zip(jobs, _timed_wait(results, stages)):
        if isinstance(result, _Raised):
            result.reraise()
        items, extra, load_s, project_s = result
        if isinstance(items, _Shared):
            items = items.arrays()
        elif isinstance(items, _Packed):
            items = items.unpacked()
        stages.add("load", load_s)
        stages.add("project", project_s)
        yield job, items, extra


def _projects(method) -> bool:
    """Whether the method has a projection step of its own (it overrides Method.prepare); without one the
    workers would only read files, which costs less than starting them."""
    from lprbench.methods.base import Method

    return type(method).prepare is not Method.prepare


def _spawnable(task: "_Prepare") -> bool:
    """Whether a spawned worker can rebuild the task: it pickles, and none of its classes lives in __main__ (a
    script's own method or dataset class, which a spawned process cannot import). The automatic choice
    falls back to the main process otherwise; an explicit --workers N does not."""
    classes = [type(task.method), type(task.dataset)] + [type(f) for f in getattr(task.dataset, "frames", [])]
    if any(c.__module__ == "__main__" for c in classes):
        log.info("loader: %s is defined in __main__; extracting without worker processes",
                 next(c.__name__ for c in classes if c.__module__ == "__main__"))
        return False
    try:
        pickle.dumps(task)
    except Exception as e:  # whatever the object raises: the extraction then simply runs here
        log.info("loader: the extraction cannot be sent to worker processes (%s); extracting without them", e)
        return False
    return True


def plain_load(frames, k: int) -> tuple[Any, None]:
    return frames.load(k), None


def _timed_wait(results: Iterator, stages: Stages) -> Iterator:
    while True:
        start = time.perf_counter()
        try:
            result = next(results)
        except StopIteration:
            return
        stages.add("wait", time.perf_counter() - start)
        yield result


def _in_workers(task: "_Prepare", workers: int) -> Iterator:
    from torch.utils.data import DataLoader

    loader = DataLoader(task, batch_size=None, shuffle=False, num_workers=workers, collate_fn=_unchanged,
                        multiprocessing_context="spawn", prefetch_factor=PREFETCH)
    yield from loader


def _unchanged(item):
    return item


class _Prepare:
    """The workers' task (a map-style dataset for torch's DataLoader): job i -> (prepared, load s, project s)."""

    def __init__(self, method, dataset, jobs: list[Job], load: Callable):
        self.method, self.dataset, self.jobs, self.load = method, dataset, jobs, load

    def __len__(self) -> int:
        return len(self.jobs)

    def __getitem__(self, i: int):
        job = self.jobs[i]
        try:
            start = time.perf_counter()
            scan, extra = self.load(self.dataset.frames[job.session], job.frame)
            loaded = time.perf_counter()
            if job.degradations is not None:
                items = [self.method.prepare(d.sample(self.dataset.frames[job.session], job.frame, scan))
                         for d in job.degradations]
            elif job.angles is None:
                items = [self.method.prepare(scan)]
            else:
                items = self.method.prepare_yawed(scan, job.angles)
            return _shared(items), extra, loaded - start, time.perf_counter() - loaded
        except LprbenchError as e:
            return _Raised(type(e), str(e), dict(e.__dict__))


@dataclass
class _Shared:
    """A job's prepared arrays (one shape and dtype) as one torch tensor, which torch's worker queue hands to
    the main process through shared memory; numpy arrays would be pickled through a pipe. For a 24-angle yaw
    sweep of range images (39 MB per scan) that cost the main process ~110 ms of CPU per scan here, against
    ~8 ms through shared memory. The arrays come back bit for bit, as views of the tensor's memory."""

    tensor: Any

    def arrays(self) -> list:
        return list(self.tensor.numpy())


def _shared(items: list) -> list | _Shared | _Packed:
    """In a loader worker, `items` as _Shared where they are numpy arrays of one shape and a dtype torch has, as
    _Packed where they are objects naming their arrays (`_packed`); unchanged otherwise (other items, or in the
    main process, where nothing crosses a pipe)."""
    import numpy as np
    import torch
    from torch.utils.data import get_worker_info

    worker = get_worker_info()
    if worker is None or not items:
        return items
    if not all(isinstance(x, np.ndarray) for x in items):
        return _packed(items, worker.num_workers)
    # every worker may have PREFETCH jobs in flight, and one more in the making
    in_flight = (PREFETCH + 1) * worker.num_workers * sum(x.nbytes for x in items)
    if len({(x.shape, x.dtype) for x in items}) != 1 or not _room_in_shared_memory(in_flight):
        return items
    try:
        return _Shared(torch.from_numpy(np.stack(items)))
    except (TypeError, ValueError):  # a dtype torch has not (unicode, objects; byte order not native)
        return items


@dataclass
class _Packed:
    """Prepared objects that name their arrays (a class attribute `loader_arrays`: the attributes holding numpy
    arrays or further such objects; e.g. ImLPR's images with the normal channel left to the device), with
    those arrays moved into one byte tensor, which crosses to the main process through shared memory as
    _Shared's does. An object reached twice (the yaw sweep's angles share one scan's points) stays one object,
    its arrays sent once."""

    items: list
    buffer: Any  # (bytes,) uint8 tensor
    layout: list  # per array: (offset, dtype, shape)

    def unpacked(self) -> list:
        import numpy as np

        data = self.buffer.numpy()
        arrays = [data[o:o + np.dtype(d).itemsize * int(np.prod(sh))].view(d).reshape(sh) for o, d, sh in self.layout]
        return _swap_arrays(self.items, lambda slot: arrays[slot.index], {})


@dataclass(frozen=True)
class _Slot:
    index: int


def _packed(items: list, workers: int) -> list | _Packed:
    """In a loader worker, `items` as _Packed where every one names its arrays and there is room; unchanged
    otherwise."""
    import numpy as np
    import torch

    if not all(hasattr(type(x), "loader_arrays") for x in items):
        return items
    arrays: list = []

    def slot(array):
        arrays.append(np.ascontiguousarray(array))
        return _Slot(len(arrays) - 1)

    swapped = _swap_arrays(items, slot, {})
    if any(a.dtype.hasobject or not a.dtype.isnative for a in arrays):
        return items
    offsets = np.cumsum([0] + [-(-a.nbytes // 16) * 16 for a in arrays])  # 16-byte aligned
    if not _room_in_shared_memory((PREFETCH + 1) * workers * int(offsets[-1])):
        return items
    buffer = np.zeros(int(offsets[-1]), np.uint8)
    for a, o in zip(arrays, offsets):
        buffer[o:o + a.nbytes] = a.reshape(-1).view(np.uint8)
    return _Packed(swapped, torch.from_numpy(buffer), [(int(o), a.dtype.str, a.shape) for a, o in zip(arrays, offsets)])


def _swap_arrays(obj, swap, memo: dict):
    """obj with the arrays (or _Slots) its `loader_arrays` attributes hold, recursively, replaced by
    swap(array): a shallow copy of every object on the way, each made once (memo), so what was shared stays
    shared. Lists are swapped item by item; anything else is returned as it is."""
    import copy

    import numpy as np

    if isinstance(obj, list):
        return [_swap_arrays(x, swap, memo) for x in obj]
    if isinstance(obj, (np.ndarray, _Slot)):
        if id(obj) not in memo:
            memo[id(obj)] = (obj, swap(obj))  # the original kept alive: its id is not reused meanwhile
        return memo[id(obj)][1]
    names = getattr(type(obj), "loader_arrays", None)
    if names is None:
        return obj
    if id(obj) not in memo:
        twin = copy.copy(obj)
        memo[id(obj)] = (obj, twin)
        for name in names:
            object.__setattr__(twin, name, _swap_arrays(getattr(obj, name), swap, memo))
    return memo[id(obj)][1]


def _room_in_shared_memory(nbytes: int) -> bool:
    """Whether /dev/shm, where torch's tensors cross to the main process, has nbytes free (a container's
    default 64 MiB would otherwise end the workers with a bus error)."""
    try:
        stat = os.statvfs("/dev/shm")
    except OSError:
        return False
    return stat.f_bavail * stat.f_frsize >= nbytes


@dataclass
class _Raised:
    """An expected error from a worker, carried back by value (some lprbench errors do not unpickle)."""

    kind: type
    message: str
    attributes: dict

    def reraise(self):
        error = self.kind.__new__(self.kind)
        Exception.__init__(error, self.message)
        error.__dict__.update(self.attributes)
        raise error
