"""Scoring benchmark (on demand: `make bench`, or pytest -m benchmark -s tests/benchmarks/test_scoring_bench.py).

Intra-session scoring under `imlpr` of 15,000 keyframes x 8448 dims (unit descriptors on a looping synthetic
trajectory with revisits). Targets: <= 30 s and <= 3 GB peak memory on 2 cores, >= 50x faster than the
released structure (a descriptor KD-tree queried per query, the positives' KD-tree rebuilt per query, a
per-threshold loop), which is timed on a random subsample of queries and extrapolated, with identical R@1 and
max F1 on that subsample. Each fast run is a fresh process; its peak memory is VmHWM (the kernel's resident
high-water mark), reset once the data are built and read after scoring. Each run also times one
2048 x 2048 x 8448 product first: the machine's state (0.77 s on the idle 2-core development machine; the
search performs the equivalent of 27 of them, the symmetric half of 15000^2 x 8448).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "metrics"))  # the slow reference lives with the metrics tests

N, DIMS, LAPS, SEED = 15000, 8448, 10, 0
DATA = dict(n=N, dims=DIMS, seed=SEED, laps=LAPS, drift=1.0)
RUNS = 3
SUBSAMPLE = 40


def _vm(key: str) -> int:
    """A /proc/self/status figure in MiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1]) // 1024
    raise RuntimeError(f"{key} not in /proc/self/status")


def _worker(out: str) -> None:
    """One fast scoring run in this process; writes its figures and the subsample's records to `out`."""
    from metrics_slow_reference import loop_session

    from lprbench.metrics import Side, evaluate_pair

    t0 = time.perf_counter()
    desc, ts, pos = loop_session(**DATA)
    data_s = time.perf_counter() - t0
    data_mib = _vm("VmRSS")
    calib = desc[:2048]  # the machine's state now: one 2048 x 2048 x 8448 product (idle 2 cores here: 0.77 s)
    t0 = time.perf_counter()
    calib @ desc[2048:4096].T
    gemm_s = time.perf_counter() - t0
    del calib
    with open("/proc/self/clear_refs", "w") as f:  # reset the high-water mark: measure scoring alone
        f.write("5")
    s = Side("loop", desc, ts, pos)
    t0, c0 = time.perf_counter(), time.process_time()
    result = evaluate_pair(s, s, intra=True, convention="imlpr", radius=10.0)
    score_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    rec = result.records
    np.savez(out, skip=rec.skip, top1=rec.top1_id, top1_distance=rec.top1_distance, correct=rec.correct,
             first_hit_rank=rec.first_hit_rank)
    print(json.dumps({"score_s": score_s, "cpu_s": cpu_s, "gemm_s": gemm_s, "load": os.getloadavg()[0], "data_s": data_s, "data_mib": data_mib, "peak_mib": _vm("VmHWM"),
                      "metrics": result.metrics}))


@pytest.mark.benchmark
@pytest.mark.timeout(3600)  # the released structure's KD-tree alone takes a minute or more
def test_intra_scoring_15000_x_8448(tmp_path):
    from metrics_slow_reference import imlpr_reference, loop_session
    from sklearn.neighbors import KDTree

    from lprbench.metrics.curves import imlpr_curve

    cores = len(os.sched_getaffinity(0))
    runs = []
    for i in range(RUNS):
        out = tmp_path / f"run{i}.npz"
        proc = subprocess.run([sys.executable, __file__, str(out)], capture_output=True, text=True, check=True)
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    fast_s = statistics.median(r["score_s"] for r in runs)
    peak = max(r["peak_mib"] for r in runs)
    fast = np.load(tmp_path / "run0.npz")
    metrics = runs[0]["metrics"]

    # the released structure, on a random subsample of queries (skipped ones included, as they occur)
    desc, ts, pos = loop_session(**DATA)
    t0 = time.perf_counter()
    tree = KDTree(desc.astype(np.float64))
    build_s = time.perf_counter() - t0
    queries = np.sort(np.random.default_rng(1).choice(N, SUBSAMPLE, replace=False))
    per_query = []
    outcomes = {}
    for q in queries:
        t0 = time.perf_counter()
        ref = imlpr_reference(desc, ts, pos, desc, ts, pos, intra=True, queries=[int(q)], tree=tree)
        per_query.append(time.perf_counter() - t0)
        outcomes[int(q)] = ref["outcome"][int(q)]
    slow_s = build_s + statistics.mean(per_query) * N

    # identical outcomes on the subsample, and so identical R@1 and max F1 over it
    for q, (reason, top1, d) in outcomes.items():
        assert fast["skip"][q] == reason, q
        if reason == "":
            assert fast["top1"][q] == top1, q
            assert abs(fast["top1_distance"][q] - d) <= 1e-12 * max(1.0, d), q
    evaluated = [q for q, (reason, _, _) in outcomes.items() if reason == ""]
    assert len(evaluated) >= 10
    ref_all = imlpr_reference(desc, ts, pos, desc, ts, pos, intra=True, queries=evaluated, tree=tree)
    fast_r1 = float(np.mean(fast["first_hit_rank"][evaluated] == 0))
    fast_f1 = imlpr_curve(fast["top1_distance"][evaluated], fast["correct"][evaluated]).best()[0]
    assert fast_r1 == ref_all["recall"][0]
    assert fast_f1 == ref_all["max_f1"]

    ratio = slow_s / fast_s
    print(f"\nintra-session scoring, imlpr, {N} x {DIMS} (synthetic loop, {LAPS} laps), {cores} cores")
    each = ", ".join(f"{r['score_s']:.1f} s (cpu {r['cpu_s']:.1f} s, load {r['load']:.1f}, "
                     f"2048x2048x8448 product {r['gemm_s']:.2f} s)" for r in runs)
    print(f"  fast path: median {fast_s:.1f} s over {RUNS} runs: {each}"
          f"  [target <= 30 s: {'met' if fast_s <= 30 else 'NOT met'}]")
    print(f"  peak resident memory: {peak} MiB while scoring (the data alone: {runs[0]['data_mib']} MiB)"
          f"  [target <= 3072 MiB: {'met' if peak <= 3072 else 'NOT met'}]")
    print(f"  released structure: KD-tree build {build_s:.1f} s + median {statistics.median(per_query) * 1e3:.0f} ms "
          f"(mean {statistics.mean(per_query) * 1e3:.0f} ms) per query x {N} = {slow_s:.0f} s (extrapolated "
          f"from {SUBSAMPLE} queries)")
    print(f"  speed-up: {ratio:.0f}x  [target >= 50x: {'met' if ratio >= 50 else 'NOT met'}]")
    print(f"  subsample ({len(evaluated)} evaluated of {SUBSAMPLE}): R@1 {fast_r1:.4f} = {ref_all['recall'][0]:.4f}, "
          f"max F1 {fast_f1:.6f} = {ref_all['max_f1']:.6f}")
    print(f"  whole session: evaluated {metrics['queries_evaluated']}, skipped {metrics['queries_skipped']}, "
          f"R@1 {metrics['recall@1']:.4f}, max F1 {metrics['max_f1']:.4f}, grid coverage {metrics['grid_coverage']:.3f}")


if __name__ == "__main__":
    _worker(sys.argv[1])
