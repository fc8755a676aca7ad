"""The synthetic world the baseline tests train and evaluate on, loaded once and kept in memory.

Two 40-s sessions of lprbench's procedural town (seed 0) with an OS1-64, read as `mulran` (single scans; the
Velodyne format would be accumulated into submaps, 50 scans each): 69 and 66 keyframes 3 m apart, in one world
frame; 53 keyframes of the second session lie within 10 m of a keyframe of the first, and 47 of the first within
10 m of one of the second.

Recall@1 is computed here from the definition, independently of lprbench.metrics, inter-session in both
directions: for every keyframe of one session with a keyframe of the other within 10 m (x-y), is the nearest
keyframe of the other session in descriptor space (Euclidean) one of those? Averaged over the 100 queries.
With `rotate_queries` every query's cloud is first turned by a random yaw (seeded): the place seen from
another heading, which the yaw augmentation of training (or the network's construction) must handle.
"""

from __future__ import annotations

import functools
import threading

import numpy as np
from scipy.spatial import cKDTree

from lprbench.data import load_dataset
from lprbench.training.samples import TrainingSet

SPEC = "synth:town?sessions=2&sensor=os1-64&seed=0&duration=40"
RADIUS = 10.0


class MemoSet(TrainingSet):
    """A TrainingSet whose scans are ray cast once per test session."""

    def __init__(self, datasets):
        super().__init__(datasets)
        self._scans: dict[int, object] = {}
        self._lock = threading.Lock()

    def load(self, i: int):
        with self._lock:
            scan = self._scans.get(i)
        if scan is None:
            scan = super().load(i)
            with self._lock:
                self._scans[i] = scan
        return scan


@functools.lru_cache(maxsize=1)
def world() -> MemoSet:
    return MemoSet([load_dataset(SPEC)])


def session_rows(data: MemoSet, session: int) -> np.ndarray:
    return np.flatnonzero(data.index[:, 1] == session)


def query_yaws(data: MemoSet) -> np.ndarray:
    return np.random.default_rng(1).uniform(0.0, 2.0 * np.pi, len(data))


_VIEWS: dict = {}


def _view(method, data: MemoSet, i: int, yaw: float) -> np.ndarray:
    """method.view of sample i turned by `yaw`, cached per method name and view-relevant config."""
    settings = tuple(sorted((k, str(v)) for k, v in method.config.to_dict().items() if k != "weights"))
    key = (method.name, settings, i, yaw)
    if key not in _VIEWS:
        scan = data.load(i)
        if yaw:
            c, s = np.cos(yaw), np.sin(yaw)
            scan = scan.transformed(np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]))
        _VIEWS[key] = method.view(scan)
    return _VIEWS[key]


def _describe(method, data: MemoSet, rows: np.ndarray, yaws: np.ndarray | None) -> np.ndarray:
    out = []
    for start in range(0, len(rows), 16):
        chunk = rows[start:start + 16]
        views = [_view(method, data, int(i), float(yaws[i]) if yaws is not None else 0.0) for i in chunk]
        out.append(method.embed(method.collate([method.sample(v) for v in views])))
    return np.concatenate(out)


def recall_at_1(method, data: MemoSet, *, rotate_queries: bool = False) -> float:
    """Inter-session R@1 of `method` over the queries of both directions (see the module docstring)."""
    rows = [session_rows(data, 0), session_rows(data, 1)]
    yaws = query_yaws(data) if rotate_queries else None
    database = [_describe(method, data, r, None) for r in rows]
    queries = [_describe(method, data, r, yaws) for r in rows] if rotate_queries else database
    hits = []
    for q, db in ((1, 0), (0, 1)):
        xy_db, xy_q = data.positions[rows[db], :2], data.positions[rows[q], :2]
        true = cKDTree(xy_db).query_ball_point(xy_q, RADIUS)
        dist = ((queries[q][:, None, :] - database[db][None, :, :]) ** 2).sum(-1)
        top1 = dist.argmin(1)
        hits += [top1[k] in t for k, t in enumerate(true) if t]
    return float(np.mean(hits))
