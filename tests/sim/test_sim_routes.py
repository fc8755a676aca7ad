"""Routes and scene changes: what place recognition needs of the sessions, checked on the ground-truth poses."""

from __future__ import annotations

import numpy as np

from lprbench.sim.changes import session_scene
from lprbench.sim.materials import MATERIAL_ID
from lprbench.sim.town import build_town


def _positions_headings(world, k, step=1.0):
    t = np.arange(0.0, world.config.duration, step)
    poses = world.sensor_poses(k, t)
    forward = poses[:, :2, 0]  # the OS2's x axis points forward
    return t, poses[:, :3, 3], np.arctan2(forward[:, 1], forward[:, 0])


def test_sessions_revisit_places_more_than_a_minute_apart(long_world):
    """The intra-session protocol skips the first 90 s and the 60 s before each query: there must be queries
    with a true neighbour (10 m) in the allowed past."""
    for k in range(3):
        t, p, _ = _positions_headings(long_world, k)
        queries = np.flatnonzero(t >= 90)
        revisits = 0
        for q in queries:
            past = t <= t[q] - 60
            revisits += bool((np.linalg.norm(p[past] - p[q], axis=1) < 10).any())
        assert revisits / len(queries) > 0.15, k


def test_sessions_overlap_and_some_traversals_run_the_other_way(long_world):
    """Every later session shares streets with an earlier one, and drives some of them the other way."""
    tracks = [_positions_headings(long_world, k)[1:] for k in range(3)]
    for k in (1, 2):
        p, h = tracks[k]
        near_any = np.zeros(len(p), bool)
        against = np.zeros(len(p), bool)
        for p_old, h_old in tracks[:k]:
            close = np.linalg.norm(p[:, None, :2] - p_old[None, :, :2], axis=2) < 10  # brute force, (n, m)
            turned = np.abs(np.angle(np.exp(1j * (h[:, None] - h_old[None, :])))) > np.radians(135)
            near_any |= close.any(axis=1)
            against |= (close & turned).any(axis=1)
        assert near_any.mean() > 0.2, k
        assert against.mean() > 0.03, k


def test_motion_is_smooth_at_city_speed_with_stops_and_heading_along_the_path(long_world):
    dt = 0.1
    for k in range(3):
        poses = long_world.sensor_poses(k)
        assert len(poses) == 3000
        assert np.allclose(np.diff(long_world.timestamps(k)), dt, atol=1e-6)
        step = np.diff(poses[:, :2, 3], axis=0)
        speed = np.linalg.norm(step, axis=1) / dt
        assert speed.max() <= 10.5 and 4.0 < speed.mean() < 9.0
        assert (speed < 0.01).mean() > 0.01  # it stands still at times (start, red lights)
        moving = speed > 2.0
        travel = np.arctan2(step[moving, 1], step[moving, 0])
        forward = poses[:-1][moving][:, :2, 0]
        yaw = np.arctan2(forward[:, 1], forward[:, 0])
        assert np.percentile(np.abs(np.angle(np.exp(1j * (travel - yaw)))), 99) < np.radians(3)
        accel = np.diff(speed) / dt
        assert np.percentile(np.abs(accel), 99.5) < 3.0
        yaw_all = np.unwrap(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))
        assert np.abs(np.diff(yaw_all)).max() < np.radians(8)  # no heading jumps (0.1 s)
        # the sensor stays level within a degree and at its mounting height
        assert np.degrees(np.arccos(np.clip(poses[:, 2, 2], -1, 1))).max() < 1.0
        assert np.allclose(poses[:, 2, 3], long_world.sensor.height, atol=0.05)


def test_scene_changes_between_sessions_and_not_within_one():
    town = build_town(seed=7)
    a, b, a_again = session_scene(town, 7, 0), session_scene(town, 7, 1), session_scene(town, 7, 0)
    assert np.array_equal(a.mesh.vertices, a_again.mesh.vertices)
    # cars: some slots change occupancy; the long-term parked cars are the same cars in the same places
    occupied_a, occupied_b = set(a.car_slots.tolist()), set(b.car_slots.tolist())
    assert occupied_a != occupied_b
    common = sorted(occupied_a & occupied_b)
    same = [s for s in common
            if np.allclose(a.cars[a.car_slots == s], b.cars[b.car_slots == s])]
    assert 0 < len(same) < len(common)
    # vegetation: other crowns (season and growth), some trees gone or new
    assert a.season != b.season
    shared_trees = np.intersect1d(a.tree_sites, b.tree_sites)
    assert len(shared_trees) < max(len(a.tree_sites), len(b.tree_sites))
    ra = a.trees[np.searchsorted(a.tree_sites, shared_trees), 2]
    rb = b.trees[np.searchsorted(b.tree_sites, shared_trees), 2]
    assert not np.allclose(ra, rb)
    assert len(a.hedges) == len(town.hedge_sites) > 0
    assert not np.allclose(a.hedges[:, 5], b.hedges[:, 5])


def test_town_has_the_promised_parts():
    town = build_town(seed=0)
    g = town.graph
    degrees = np.bincount(g.edges.ravel(), minlength=len(g.nodes))
    assert (degrees == 4).sum() >= 6 and (degrees == 3).any()  # intersections and T-junctions
    assert degrees[g.roundabout] == 4
    assert len(town.parking_slots) > 100 and len(town.tree_sites) > 100
    names = set(np.unique(town.static.material).tolist())
    for part in ("asphalt", "paint", "concrete", "plaster", "glass", "metal", "sign", "fence", "grass"):
        assert MATERIAL_ID[part] in names, part
    # buildings of varied footprint and height
    v = town.static.vertices
    assert v[:, 2].max() > 30 and np.percentile(v[:, 2], 50) < 15
    assert np.array_equal(build_town(seed=0).static.vertices, v)
