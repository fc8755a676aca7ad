"""Slow reference implementations written from the convention specs (protocols.md), with the structure of the
released ImLPR evaluation: a KD-tree on the descriptors queried one query at a time, the positives' KD-tree
rebuilt per query on the scans that query may match, Python loops over candidates and over thresholds.
They share no code with lprbench.metrics; the tests and the scoring benchmark compare the fast path to them.
Also: a synthetic looping trajectory with revisits (positions, times, place-coded descriptors)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from sklearn.neighbors import KDTree


def loop_session(n: int, dims: int, seed: int = 0, laps: int = 4, step_m: float = 3.0, dt_s: float = 0.5,
                 noise: float = 0.55, aliased: float = 0.15, drift: float = 0.0):
    """n keyframes driving `laps` times round a circle, `step_m` apart and `dt_s` apart in time.

    Descriptors are unit vectors: the code of the 5 m place bin (a fraction `aliased` of bins share the code
    of another bin: perceptual aliasing), plus Gaussian noise of relative size `noise`, plus `drift` times a
    component varying smoothly in time (scans close in time look alike, as consecutive LiDAR scans do)."""
    rng = np.random.default_rng(seed)
    circumference = n / laps * step_m
    radius = circumference / (2 * np.pi)
    arc = (np.arange(n) * step_m) % circumference
    angle = arc / radius
    lateral = rng.normal(0.0, 1.0, n)
    pos = np.stack([(radius + lateral) * np.cos(angle), (radius + lateral) * np.sin(angle),
                    rng.normal(0.0, 0.2, n)], axis=1)
    ts = 1000.0 + np.arange(n) * dt_s
    bins = (arc // 5.0).astype(int)
    n_bins = bins.max() + 1
    codes = rng.standard_normal((n_bins, dims)).astype(np.float32)
    alias = rng.random(n_bins) < aliased
    codes[alias] = codes[rng.integers(0, n_bins, alias.sum())]
    basis = rng.standard_normal((16, dims)).astype(np.float32) / np.sqrt(dims)
    periods = rng.uniform(20.0, 120.0, 16)
    phases = rng.uniform(0, 2 * np.pi, 16)
    desc = np.empty((n, dims), dtype=np.float32)
    for start in range(0, n, 2048):  # chunks keep the benchmark's peak memory low
        sl = slice(start, min(start + 2048, n))
        smooth = np.sin(2 * np.pi * ts[sl, None] / periods[None, :] + phases[None, :]).astype(np.float32)
        chunk = (codes[bins[sl]] / np.sqrt(dims)
                 + noise * rng.standard_normal((sl.stop - sl.start, dims), dtype=np.float32) / np.sqrt(dims)
                 + drift * (smooth @ basis) / 4.0)
        desc[sl] = chunk / np.linalg.norm(chunk, axis=1, keepdims=True)
    return desc, ts, pos


def imlpr_reference(db_desc, db_ts, db_pos, q_desc, q_ts, q_pos, *, intra: bool, radius: float = 10.0,
                    queries=None, tree: KDTree | None = None) -> dict:
    """The released per-query evaluation. Returns per-query outcomes and the pair's R@1 / R@N / max F1."""
    n_db = len(db_desc)
    num_neighbors = 30
    threshold_k = max(int(round(n_db / 1000.0)), 1)
    thresholds = np.linspace(0, 1, 1000)
    kd_tree = tree if tree is not None else KDTree(np.asarray(db_desc, dtype=np.float64))
    k = min(max(200, num_neighbors, threshold_k), n_db)
    init_time = min(db_ts)
    recall = np.zeros(num_neighbors)
    one_percent = 0
    tp = np.zeros(1000)
    fp = np.zeros(1000)
    tn = np.zeros(1000)
    fn = np.zeros(1000)
    evaluated = 0
    outcome = {}
    for i in (range(len(q_desc)) if queries is None else queries):
        if intra and q_ts[i] - init_time < 90:
            outcome[i] = ("initial_window", None, None)
            continue
        if intra:
            allowed = [j for j in range(n_db) if db_ts[j] < q_ts[i] - 60]
        else:
            allowed = list(range(n_db))
        if allowed:
            positions = cKDTree(np.asarray([db_pos[j][:2] for j in allowed]))  # rebuilt for every query
            true_neighbors = {allowed[j] for j in positions.query_ball_point(q_pos[i][:2], radius)}
        else:
            true_neighbors = set()
        if not true_neighbors:
            outcome[i] = ("no_true_neighbour", None, None)
            continue
        distances, indices = kd_tree.query(np.asarray([q_desc[i]], dtype=np.float64), k=k)
        indices, distances = list(indices[0]), list(distances[0])
        if intra:
            kept = [(j, d) for j, d in zip(indices, distances) if db_ts[j] < q_ts[i] - 60]
            indices = [j for j, _ in kept]
            distances = [d for _, d in kept]
            if not indices:
                outcome[i] = ("filtered_out", None, None)
                continue
        evaluated += 1
        for j, idx in enumerate(indices[:num_neighbors]):
            if idx in true_neighbors:
                recall[j] += 1
                break
        if set(indices[:threshold_k]) & true_neighbors:
            one_percent += 1
        first, first_d = indices[0], distances[0]
        for t, th in enumerate(thresholds):
            if first_d < th:
                if first in true_neighbors:
                    tp[t] += 1
                else:
                    fp[t] += 1
            else:
                if first in true_neighbors:
                    fn[t] += 1
                else:
                    tn[t] += 1
        outcome[i] = ("", int(first), float(first_d))
    precision = tp / (tp + fp + 1e-8)
    rec = tp / (tp + fn + 1e-8)
    f1 = 2 * precision * rec / (precision + rec + 1e-8)
    cumulative = np.cumsum(recall) / evaluated if evaluated else np.zeros(num_neighbors)
    return {"outcome": outcome, "evaluated": evaluated, "recall": cumulative,
            "recall@0.1%": one_percent / evaluated if evaluated else None,
            "max_f1": float(np.max(f1)), "max_f1_threshold": float(thresholds[int(np.argmax(f1))])}


def standard_reference(desc, ts, pos, *, radius: float = 10.0, start_skip_s: float = 90.0,
                       exclude_s: float = 60.0) -> dict:
    """lprbench's `standard` convention on one intra session, from its definition, one query at a time."""
    n = len(desc)
    d64 = np.asarray(desc, dtype=np.float64)
    k1 = max(int(round(n / 100.0)), 1)
    rows = []  # (top-1 distance, correct, revisit)
    hits = {1: 0, 5: 0, "1%": 0}
    revisits = 0
    top1 = {}
    for i in range(n):
        if ts[i] - min(ts) < start_skip_s:
            continue
        allowed = [j for j in range(n) if ts[j] < ts[i] - exclude_s]
        truth = {j for j in allowed if np.hypot(*(pos[i][:2] - pos[j][:2])) <= radius}
        revisit = bool(truth)
        revisits += revisit
        if not allowed:
            rows.append((np.inf, False, revisit))
            top1[i] = -1
            continue
        dist = np.sqrt(((d64[allowed] - d64[i]) ** 2).sum(axis=1))
        ranked = [allowed[j] for j in np.argsort(dist, kind="stable")]
        top1[i] = ranked[0]
        if revisit:
            for n_, key in ((1, 1), (5, 5), (k1, "1%")):
                hits[key] += any(j in truth for j in ranked[:n_])
        rows.append((float(dist.min()), ranked[0] in truth, revisit))
    finite = sorted({d for d, _, _ in rows if np.isfinite(d)})
    best, best_t, ap, prev_r, r_full = 0.0, None, 0.0, 0.0, 0.0
    for t in finite:  # the exact PR curve, one threshold at a time
        tp = sum(1 for d, c, _ in rows if d <= t and c)
        fp = sum(1 for d, c, _ in rows if d <= t and not c)
        fn = sum(1 for d, _, v in rows if d > t and v)
        p = tp / (tp + fp)
        r = tp / (tp + fn) if tp else 0.0
        f1 = 2 * p * r / (p + r) if tp else 0.0
        if f1 > best:
            best, best_t = f1, t
        ap += (r - prev_r) * p
        prev_r = r
        if fp == 0 and tp > 0:
            r_full = max(r_full, r)
    return {"top1": top1, "evaluated": len(rows), "revisits": revisits,
            "recall@1": hits[1] / revisits, "recall@5": hits[5] / revisits, "recall@1%": hits["1%"] / revisits,
            "max_f1": best, "max_f1_threshold": best_t, "ap": ap, "recall@100%precision": r_full}


def with_stop(desc, ts, pos, at: int, count: int, dt_s: float = 0.25, seed: int = 0):
    """Append a stop: `count` scans taken every dt_s at the place of row `at`, looking like it (plus a change
    common to the stop, say parked cars) and very much like each other. For most of them the 200 nearest
    descriptors are the stop's own scans, all within 60 s or in the future: the `imlpr` convention's
    filtered_out case, although an older visit of the place exists."""
    rng = np.random.default_rng(seed)
    dims = desc.shape[1]
    common = rng.standard_normal(dims).astype(np.float32)
    extra = (desc[at] + 0.4 * common / np.linalg.norm(common)
             + 0.02 * rng.standard_normal((count, dims)).astype(np.float32) / np.sqrt(dims))
    extra /= np.linalg.norm(extra, axis=1, keepdims=True)
    t_extra = ts[-1] + dt_s * np.arange(1, count + 1)
    p_extra = np.repeat(pos[at][None], count, axis=0) + rng.normal(0, 0.3, (count, 3))
    return (np.concatenate([desc, extra.astype(np.float32)]), np.concatenate([ts, t_extra]),
            np.concatenate([pos, p_extra]))
