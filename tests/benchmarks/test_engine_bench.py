"""Engine benchmarks (run with `make bench`): Scan Context end to end, and its prefix-search strategy.

Timings are printed; the end-to-end figure checks the issue's target (>= 20 scans/s on a 3,000-scan session)
on the process's CPU time, which other jobs sharing the machine do not inflate.
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from lprbench.cache import Cache
from lprbench.data.formats import RECORD_DTYPES
from lprbench.data.types import Scan
from lprbench.methods.registry import create_method
from lprbench.methods.scancontext import ScanContextSearch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "engine"))
from engine_worlds import FakeDataset, FakeFrames  # noqa: E402

pytestmark = pytest.mark.benchmark


class RealScanFrames(FakeFrames):
    """A 3,000-sample session built from the real OS2-128 scan: sample k is one of 16 random 90 % subsets of its
    points, turned by a place-dependent yaw, along a 1.2 km loop driven twice. Real point count and layout,
    generated in about a millisecond, so that the benchmark times Scan Context rather than the data."""

    def __init__(self, xyz: np.ndarray, samples: int = 3000):
        laps, radius = 2, 190.0
        angle = np.linspace(0, 2 * math.pi * laps, samples, endpoint=False)
        poses = np.tile(np.eye(4), (samples, 1, 1))
        poses[:, 0, 3], poses[:, 1, 3] = radius * np.cos(angle), radius * np.sin(angle)
        c, s = np.cos(angle + math.pi / 2), np.sin(angle + math.pi / 2)
        poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = c, -s, s, c
        super().__init__("real-loop", "loop", 0.4 * np.arange(samples), poses, None)
        rng = np.random.default_rng(0)
        self.variants = [xyz[rng.random(len(xyz)) < 0.9] for _ in range(16)]

    def load(self, k: int) -> Scan:
        # a place-dependent yaw so that different places give different descriptors
        yaw = 2 * math.pi * ((k % 1500) / 1500.0)
        c, s = math.cos(yaw), math.sin(yaw)
        pts = self.variants[k % 16] @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]], np.float32)
        return Scan(pts, {}, float(self.timestamps[k]), "os2-128")


def test_scancontext_end_to_end_3000_scans(real_scan_path, tmp_path):
    from lprbench import pipeline

    records = np.fromfile(real_scan_path, dtype=RECORD_DTYPES["helipr-ouster"])
    xyz = np.stack([records["x"], records["y"], records["z"]], axis=1).astype(np.float32)
    frames = RealScanFrames(xyz)
    dataset = FakeDataset("bench-real-loop", [frames])
    dataset.hash = hashlib.sha256(b"bench-real-loop-3000").hexdigest()
    method = create_method("scancontext")
    c0 = time.process_time()
    t0 = time.perf_counter()
    from lprbench.extract import extract

    extract(method, dataset, cache=Cache(tmp_path / "cache"), progress=False)
    t1 = time.perf_counter()
    pipeline.run(method, "intra", dataset, out=tmp_path / "results", cache=Cache(tmp_path / "cache"),
                 progress=False, echo=lambda _: None)
    t2 = time.perf_counter()
    cpu = time.process_time() - c0
    n = len(frames)
    rate = n / (t2 - t0)
    load = os.getloadavg()[0]
    print(f"\nScan Context end to end, {n} scans of ~{int(0.9 * len(xyz))} points, intra protocol, imlpr "
          f"convention: extraction {t1 - t0:.1f} s ({n / (t1 - t0):.1f} scans/s), scoring {t2 - t1:.1f} s, "
          f"total {t2 - t0:.1f} s = {rate:.1f} scans/s (target >= 20); CPU time {cpu:.1f} s = {n / cpu:.1f} "
          f"scans per CPU-second; 1-min load average {load:.1f} on {os.cpu_count()} cores")
    # CPU time is what the process itself used: on a machine shared with other jobs wall time overstates the
    # cost, while an unshared run's wall time is at most its CPU time (BLAS uses both cores)
    assert n / cpu >= 20


def test_ring_key_prefix_strategies():
    """Ring-key candidates under a per-query time prefix: a KD-tree per query (the obvious port of the C++
    loop, timed on a subsample and extrapolated) against ScanContextSearch's blocked exact distances."""
    rng = np.random.default_rng(0)
    n, pool = 15_000, 10
    keys = np.cumsum(rng.normal(0, 0.05, (n, 20)), axis=0) + rng.normal(0, 0.2, (n, 20))
    prefix = np.maximum(0, np.arange(n) - 150)  # an intra-session exclusion of the last 150 samples
    search = ScanContextSearch(candidates=pool)

    t = time.perf_counter()
    blocked = search._candidates(keys, keys, pool, prefix)
    t_blocked = time.perf_counter() - t

    sample = rng.choice(np.flatnonzero(prefix >= pool), 200, replace=False)
    t = time.perf_counter()
    for q in sample:
        _, ids = cKDTree(keys[:prefix[q]]).query(keys[q], k=pool)
        assert set(ids.tolist()) == set(blocked[q].tolist())
    t_tree = (time.perf_counter() - t) / len(sample) * n

    t = time.perf_counter()
    search._candidates(keys, keys, pool, None)
    t_full_tree = time.perf_counter() - t
    print(f"\nring-key candidates, {n} queries x {n} keys, top {pool}: blocked exact with prefix {t_blocked:.2f} s; "
          f"KD-tree per query with prefix ~{t_tree:.1f} s (extrapolated from {len(sample)}), "
          f"{t_tree / t_blocked:.0f}x slower; one KD-tree without prefix {t_full_tree:.2f} s")
