"""Routes of the sessions: drives on the street graph, with smooth ground-truth motion.

A session drives a walk on the street graph in the right-hand lane: at intersections it goes straight or turns
(no U-turns, except round the roundabout, where it circulates counter-clockwise). The lane polyline is
smoothed (Gaussian along arc length), which rounds the corners into turns of a few metres' radius. A speed
profile along it respects a cruise speed per street (5-10 m/s), a lateral-acceleration limit in turns, and
acceleration and braking limits; the vehicle starts from rest and stops at some stop lines (red lights) for
a few seconds. Heading follows the path's tangent; pitch and roll follow the longitudinal and lateral
accelerations (a car squats and leans), a fraction of a degree.

Walks are drawn at random and kept when they serve place recognition: the session must revisit places it saw
more than a minute earlier (loops), and overlap the earlier sessions, partly in the opposite direction. The
first walk of a fixed number of tries that meets the targets is kept (else the best-scoring), so the choice is
deterministic for a seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

from lprbench.sim.town import StreetGraph, TownConfig

TAG_ROUTE = 4  # seed-sequence tag of the route of one session
TAG_DEPOT = 5  # stream shared by all sessions: where they start


@dataclass(frozen=True)
class RouteConfig:
    speed_min: float = 5.0  # m/s, cruise speed range per street
    speed_max: float = 10.0
    lateral_accel: float = 2.0  # m/s^2, sets the speed in turns
    accel: float = 1.2  # m/s^2
    decel: float = 2.0  # m/s^2
    stop_probability: float = 0.3  # chance of stopping at a stop line (red light)
    stop_min: float = 3.0  # s
    stop_max: float = 15.0
    start_wait: float = 3.0  # s at rest before driving off
    smoothing: float = 3.0  # m, Gaussian sigma along arc length (turn radius of a few metres)
    step: float = 0.25  # m, spacing of the dense path samples
    tilt_per_accel: float = 0.005  # rad of pitch / roll per m/s^2 of acceleration
    # acceptance targets (fractions of 1 Hz samples of the session)
    revisit_radius: float = 8.0  # m
    revisit_gap: float = 60.0  # s: a revisit is of a place seen at least this long before
    skip_start: float = 90.0  # s: revisits are counted only after this (the intra-session protocol's start)
    target_intra: float = 0.25
    target_inter: float = 0.35
    target_opposite: float = 0.08
    target_opposite_inter: float = 0.05  # of a later session's samples, driven against an earlier session's
    tries: int = 48


@dataclass(frozen=True)
class Trajectory:
    """Vehicle base motion of one session: dense arc-length samples and the time at which each is reached."""

    path: np.ndarray  # (K, 2) x, y of the lane centre, metres
    arc: np.ndarray  # (K,) arc length, metres
    heading: np.ndarray  # (K,) unwrapped yaw, radians
    pitch: np.ndarray  # (K,) radians
    roll: np.ndarray  # (K,) radians
    knot_times: np.ndarray  # (M,) seconds from the session start, strictly increasing
    knot_arc: np.ndarray  # (M,) arc length reached at those times (repeats while stopped)
    knot_speed: np.ndarray  # (M,) m/s at those times; constant acceleration between knots
    nodes: tuple[int, ...]  # the walk's intersections in order (the drive may end before the last)

    @property
    def duration(self) -> float:
        return float(self.knot_times[-1])

    def state(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """x, y, yaw, pitch, roll at times t (seconds from the session start, clamped to the drive)."""
        s = self.arc_at(t)
        return {
            "x": np.interp(s, self.arc, self.path[:, 0]),
            "y": np.interp(s, self.arc, self.path[:, 1]),
            "yaw": np.interp(s, self.arc, self.heading),
            "pitch": np.interp(s, self.arc, self.pitch),
            "roll": np.interp(s, self.arc, self.roll),
        }

    def arc_at(self, t: np.ndarray) -> np.ndarray:
        """Arc length at times t: between knots the speed changes linearly (constant acceleration), so the
        position is quadratic in time; linear interpolation would make the speed jump at every knot."""
        kt, ks, kv = self.knot_times, self.knot_arc, self.knot_speed
        t = np.clip(np.asarray(t, np.float64), kt[0], kt[-1])
        j = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 2)
        tau = t - kt[j]
        accel = (kv[j + 1] - kv[j]) / (kt[j + 1] - kt[j])
        return np.minimum(ks[j] + kv[j] * tau + 0.5 * accel * tau * tau, ks[j + 1])

    def base_poses(self, t: np.ndarray) -> np.ndarray:
        """(n, 4, 4) poses of the vehicle base (x forward, y left, z up, on the ground) at times t."""
        st = self.state(t)
        cy, sy = np.cos(st["yaw"]), np.sin(st["yaw"])
        cp, sp = np.cos(st["pitch"]), np.sin(st["pitch"])
        cr, sr = np.cos(st["roll"]), np.sin(st["roll"])
        T = np.zeros((len(cy), 4, 4))
        # R = Rz(yaw) Ry(pitch) Rx(roll)
        T[:, 0, 0] = cy * cp
        T[:, 0, 1] = cy * sp * sr - sy * cr
        T[:, 0, 2] = cy * sp * cr + sy * sr
        T[:, 1, 0] = sy * cp
        T[:, 1, 1] = sy * sp * sr + cy * cr
        T[:, 1, 2] = sy * sp * cr - cy * sr
        T[:, 2, 0] = -sp
        T[:, 2, 1] = cp * sr
        T[:, 2, 2] = cp * cr
        T[:, 0, 3] = st["x"]
        T[:, 1, 3] = st["y"]
        T[:, 3, 3] = 1.0
        return T


def plan_sessions(graph: StreetGraph, town_config: TownConfig, seed: int, sessions: int, duration: float,
                  config: RouteConfig = RouteConfig()) -> list[Trajectory]:
    """The routes of sessions 0..sessions-1, each lasting `duration` seconds."""
    depot_rng = np.random.default_rng(np.random.SeedSequence([seed, TAG_DEPOT]))
    # every session sets off from the same place in the same direction (as recordings of one place do), and
    # goes its own way from the first intersection on
    depot = int(depot_rng.choice(_central_nodes(graph)))
    first = int(depot_rng.choice(graph.neighbours(depot)))
    routes: list[Trajectory] = []
    for k in range(sessions):
        rng = np.random.default_rng(np.random.SeedSequence([seed, TAG_ROUTE, k]))
        best, best_score = None, -1.0
        for _ in range(config.tries):
            candidate = _drive(graph, town_config, config, rng, depot, first, duration)
            score, ok = _score(candidate, routes, duration, config)
            if ok:
                best = candidate
                break
            if score > best_score:
                best, best_score = candidate, score
        routes.append(best)
    return routes


def _central_nodes(graph: StreetGraph) -> np.ndarray:
    d = np.linalg.norm(graph.nodes - graph.nodes.mean(axis=0), axis=1)
    return np.flatnonzero(d <= np.quantile(d, 0.4))


# ---------------------------------------------------------------- walk and path

def _walk(graph: StreetGraph, rng, start: int, first: int, n_edges: int) -> list[int]:
    """Intersections visited from `start` via `first`: straight 45 %, turns otherwise, U-turns only round the
    roundabout (where they are legal)."""
    nodes = [start, first]
    while len(nodes) < n_edges + 1:
        prev, here = nodes[-2], nodes[-1]
        options = [int(n) for n in graph.neighbours(here) if n != prev]
        if here == graph.roundabout:
            options.append(prev)
        u = graph.nodes[here] - graph.nodes[prev]
        weights = []
        for n in options:
            v = graph.nodes[n] - graph.nodes[here]
            cos = float(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)))
            weights.append(0.45 if cos > 0.7 else (0.12 if cos < -0.7 else 0.3))
        w = np.array(weights)
        nodes.append(options[int(rng.choice(len(options), p=w / w.sum()))])
    return nodes


def _lane_polyline(graph: StreetGraph, config: TownConfig, nodes: list[int], start_fraction: float) -> np.ndarray:
    """Corner points of the right-hand lane along the walk (before smoothing)."""
    lo = config.lane_offset
    pts = []
    p0, p1 = graph.nodes[nodes[0]], graph.nodes[nodes[1]]
    u0 = (p1 - p0) / np.linalg.norm(p1 - p0)
    pts.append(p0 + (p1 - p0) * start_fraction + _right(u0) * lo)
    for i in range(1, len(nodes) - 1):
        a, c, b = graph.nodes[nodes[i - 1]], graph.nodes[nodes[i]], graph.nodes[nodes[i + 1]]
        u = (c - a) / np.linalg.norm(c - a)
        v = (b - c) / np.linalg.norm(b - c)
        if nodes[i] == graph.roundabout:
            r = graph.roundabout_lane
            d = np.sqrt(r * r - lo * lo)
            entry = c - u * d + _right(u) * lo
            exit_ = c + v * d + _right(v) * lo
            a_in = np.arctan2(*(entry - c)[::-1])
            a_out = np.arctan2(*(exit_ - c)[::-1])
            sweep = (a_out - a_in) % (2 * np.pi)
            if sweep < 0.5:  # a U-turn round the island is a full circle less the lane change
                sweep += 2 * np.pi
            arc = a_in + np.linspace(0.0, sweep, max(4, int(sweep / np.radians(8))))
            pts.extend(c + r * np.stack([np.cos(arc), np.sin(arc)], axis=1))
        elif abs(_cross(u, v)) < 1e-6:  # straight on
            continue
        else:  # corner: where the incoming and outgoing lane lines cross
            pa, pb = c + _right(u) * lo, c + _right(v) * lo
            t = _cross(pb - pa, v) / _cross(u, v)
            pts.append(pa + u * t)
    a, b = graph.nodes[nodes[-2]], graph.nodes[nodes[-1]]
    u = (b - a) / np.linalg.norm(b - a)
    pts.append(b + _right(u) * lo)
    return np.array(pts)


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    """z of the cross product of two 2-D vectors."""
    return float(a[0] * b[1] - a[1] * b[0])


def _right(u: np.ndarray) -> np.ndarray:
    return np.array([u[1], -u[0]])


def _resample(poly: np.ndarray, step: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    poly = poly[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    q = np.arange(0.0, s[-1], step)
    return np.stack([np.interp(q, s, poly[:, 0]), np.interp(q, s, poly[:, 1])], axis=1)


def _drive(graph: StreetGraph, town_config: TownConfig, config: RouteConfig, rng, depot: int, first: int,
           duration: float) -> Trajectory:
    """One random drive of `duration` seconds from the depot towards `first`."""
    mean_edge = float(np.mean(np.linalg.norm(np.diff(graph.nodes[graph.edges], axis=1)[:, 0], axis=1)))
    n_edges = int(duration * config.speed_max / mean_edge) + 3
    while True:  # a walk is long enough at top speed throughout; stops and turns only shorten the drive
        trajectory = _drive_walk(graph, town_config, config, rng, _walk(graph, rng, depot, first, n_edges))
        if trajectory.duration >= duration:
            return _truncate(trajectory, duration)
        n_edges *= 2


def _drive_walk(graph: StreetGraph, town_config: TownConfig, config: RouteConfig, rng,
                nodes: list[int]) -> Trajectory:
    corners = _lane_polyline(graph, town_config, nodes, rng.uniform(0.2, 0.5))
    dense = _resample(corners, config.step)
    sigma = config.smoothing / config.step
    path = np.stack([gaussian_filter1d(dense[:, 0], sigma, mode="nearest"),
                     gaussian_filter1d(dense[:, 1], sigma, mode="nearest")], axis=1)
    d = np.diff(path, axis=0)
    ds = np.linalg.norm(d, axis=1)
    arc = np.concatenate([[0.0], np.cumsum(ds)])
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    heading = np.concatenate([heading, heading[-1:]])
    curvature = np.gradient(heading, arc)

    # speed limit: cruise speed of the street, and the lateral-acceleration limit in turns
    seg_len = np.linalg.norm(np.diff(graph.nodes[np.array(nodes)], axis=0), axis=1)
    cruise_knots = rng.uniform(config.speed_min + 1.0, config.speed_max, len(seg_len))
    edge_arc = np.concatenate([[0.0], np.cumsum(seg_len)]) * (arc[-1] / max(seg_len.sum(), 1e-9))
    cruise = cruise_knots[np.clip(np.searchsorted(edge_arc, arc, side="right") - 1, 0, len(seg_len) - 1)]
    cruise = gaussian_filter1d(cruise, 20.0 / config.step, mode="nearest")
    v_lim = np.minimum(cruise, np.sqrt(config.lateral_accel / np.maximum(np.abs(curvature), 1e-6)))

    # stops: at rest at the start, and at some stop lines (12 m before the intersection's centre)
    stops = {0: config.start_wait}
    tree = cKDTree(path)
    for i in range(1, len(nodes) - 1):
        if nodes[i] == graph.roundabout or rng.random() > config.stop_probability:
            continue
        _, near = tree.query(graph.nodes[nodes[i]])
        j = int(np.searchsorted(arc, arc[near] - (graph.clearance[nodes[i]] + 6.0)))
        if 0 < j < len(arc) - 1:
            stops[j] = rng.uniform(config.stop_min, config.stop_max)
    v2 = v_lim ** 2
    for j in stops:
        v2[j] = 0.0
    # acceleration / braking limits: v^2 rises or falls at most 2 a per metre; a running minimum does both
    # passes of the usual recursion at once
    v2 = np.minimum.accumulate(v2 - 2 * config.accel * arc) + 2 * config.accel * arc
    v2 = (np.minimum.accumulate((v2 + 2 * config.decel * arc)[::-1]) - 2 * config.decel * arc[::-1])[::-1]
    v = np.sqrt(np.maximum(v2, 0.0))
    dt = 2 * ds / np.maximum(v[:-1] + v[1:], 1e-3)
    t = np.concatenate([[0.0], np.cumsum(dt)])

    # knots: the dense samples, each stop adding its wait (a second knot at the same arc length)
    stop_idx = np.array(sorted(stops), int)
    waits = np.array([stops[j] for j in stop_idx])
    t_leave = t + np.cumsum(np.bincount(stop_idx, waits, len(arc)))  # leaving each sample
    knot_t = np.concatenate([t_leave, t_leave[stop_idx] - waits])  # ... and arriving at each stop
    knot_s = np.concatenate([arc, arc[stop_idx]])
    knot_v = np.concatenate([v, np.zeros(len(stop_idx))])
    order = np.lexsort((knot_s, knot_t))
    knot_t, knot_s, knot_v = knot_t[order], knot_s[order], knot_v[order]

    # pitch and roll from the accelerations (smoothed: suspension does not jump)
    a_long = np.gradient(v2, arc) / 2
    a_lat = v2 * curvature
    smooth = 2.0 / config.step
    pitch = -config.tilt_per_accel * gaussian_filter1d(a_long, smooth, mode="nearest")
    roll = config.tilt_per_accel * gaussian_filter1d(a_lat, smooth, mode="nearest")

    return Trajectory(path, arc, heading, pitch, roll, knot_t, knot_s, knot_v, tuple(nodes))


def _truncate(tr: Trajectory, duration: float) -> Trajectory:
    """Keep the drive up to `duration` seconds (and the path up to where it then is)."""
    s_end = float(tr.arc_at(np.array([duration]))[0])
    k = int(np.searchsorted(tr.arc, s_end)) + 2
    m = int(np.searchsorted(tr.knot_times, duration)) + 2
    return Trajectory(tr.path[:k], tr.arc[:k], tr.heading[:k], tr.pitch[:k], tr.roll[:k], tr.knot_times[:m],
                      tr.knot_arc[:m], tr.knot_speed[:m], tr.nodes)


# ---------------------------------------------------------------- acceptance

def revisit_stats(positions: np.ndarray, headings: np.ndarray, times: np.ndarray,
                  others: list[tuple[np.ndarray, np.ndarray]], config: RouteConfig = RouteConfig()) -> dict:
    """Fractions of a session's samples (1 Hz is plenty) that serve place recognition.

    intra: samples after `skip_start` with a sample of the same session within `revisit_radius` taken at least
    `revisit_gap` earlier; inter: samples within the radius of another session's; opposite: samples with such a
    neighbour (same or other session) whose heading differs by more than 135 degrees; opposite_inter: the same,
    counting other sessions' neighbours only.
    """
    r = config.revisit_radius
    tree = cKDTree(positions)
    pairs = tree.query_pairs(r, output_type="ndarray")
    intra = np.zeros(len(positions), bool)
    opposite = np.zeros(len(positions), bool)
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]  # i < j, times increasing with index
        gap = times[j] - times[i] >= config.revisit_gap
        late = gap & (times[j] >= config.skip_start)
        intra[j[late]] = True
        opp = gap & (np.abs(np.angle(np.exp(1j * (headings[j] - headings[i])))) > np.radians(135))
        opposite[j[opp]] = True
        opposite[i[opp]] = True
    inter = np.zeros(len(positions), bool)
    opposite_inter = np.zeros(len(positions), bool)
    for pos, head in others:
        pairs = tree.sparse_distance_matrix(cKDTree(pos), r, output_type="ndarray")
        i, j = pairs["i"], pairs["j"]
        inter[i] = True
        dh = np.abs(np.angle(np.exp(1j * (headings[i] - head[j]))))
        opposite_inter[i[dh > np.radians(135)]] = True
    opposite |= opposite_inter
    counted = times >= config.skip_start
    return {
        "intra": float(intra[counted].mean()) if counted.any() else 0.0,
        "inter": float(inter.mean()) if others else 0.0,
        "opposite": float(opposite.mean()),
        "opposite_inter": float(opposite_inter.mean()) if others else 0.0,
    }


def _samples(tr: Trajectory, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(0.0, duration, 1.0)
    st = tr.state(t)
    return np.stack([st["x"], st["y"]], axis=1), st["yaw"], t


def _score(candidate: Trajectory, earlier: list[Trajectory], duration: float, config: RouteConfig):
    """(score, all targets met). Targets a drive this short cannot meet (a revisit needs the 90 s start and a
    minute's gap) are not asked of it."""
    pos, head, t = _samples(candidate, duration)
    others = [_samples(o, duration)[:2] for o in earlier]
    st = revisit_stats(pos, head, t, others, config)
    parts = []
    if duration >= config.skip_start + config.revisit_gap:
        parts += [min(st["intra"] / config.target_intra, 1.0), min(st["opposite"] / config.target_opposite, 1.0)]
    if earlier and duration >= config.revisit_gap:
        parts += [min(st["inter"] / config.target_inter, 1.0),
                  min(st["opposite_inter"] / config.target_opposite_inter, 1.0)]
    return float(sum(parts)), all(p >= 1.0 for p in parts)
