"""Cheap synthetic scans for the method-level tests: an analytic ray cast of a street with boxes.

The scene (metres, world frame = sensor frame at yaw 0): ground z = -1.9, street walls y = -9.13 and y = +11.07
between x = -45.3 and +45.3, end walls at x = -45.3 and +45.3, and a dozen boxes of random size and reflectivity. A
scan is cast with a sensor preset's beam table (ring = beam index, the Ouster order: ring 0 highest) over
`columns` azimuths, then rotated by `yaw` about z, i.e. the sensor turned by -yaw: the same place seen from
another heading. Per-point fields follow the HeLiPR Ouster layout (reflectivity, intensity, ring, time).
"""

from __future__ import annotations

import numpy as np

from lprbench.data.types import Scan
from lprbench.sensors import get_sensor

GROUND = -1.9


def _boxes(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = 12
    centre = np.stack([rng.uniform(-40, 40, n), rng.uniform(-8, 10, n), np.full(n, GROUND)], 1)
    size = np.stack([rng.uniform(0.5, 4, n), rng.uniform(0.5, 3, n), rng.uniform(0.5, 5, n)], 1)
    far = np.abs(centre[:, 1]) > 2.5  # keep the sensor's own lane free
    # walls off the 0.4 m BEV cell boundaries, so that rotations by 90 degrees keep every point's cell
    lo = np.concatenate([centre[far] - size[far] * [0.5, 0.5, 0], [[-46, -10, GROUND - 1], [-46, 11.07, GROUND - 1],
                                                                    [-46, -10, GROUND - 1], [45.3, -10, GROUND - 1]]])
    hi = np.concatenate([centre[far] + size[far] * [0.5, 0.5, 1], [[46, -9.13, 12], [46, 12, 12],
                                                                    [-45.3, 12, 12], [46, 12, 12]]])
    reflect = np.concatenate([rng.uniform(20, 250, far.sum()), [80, 120, 60, 160]])
    return lo, hi, reflect


def street_scan(seed: int = 0, yaw: float = 0.0, sensor: str = "os2-128", columns: int = 1024,
                offset: tuple[float, float] = (0.0, 0.0)) -> Scan:
    """The street of `seed` seen from `offset` (x, y), its points rotated by `yaw` radians about z."""
    model = get_sensor(sensor)
    el = np.radians(np.asarray(model.elevations_deg))
    az = np.arange(columns) * 2 * np.pi / columns
    ring = np.repeat(np.arange(len(el)), columns)
    e, a = el[ring], np.tile(az, len(el))
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], 1)
    origin = np.array([offset[0], offset[1], 0.0])
    lo, hi, reflect = _boxes(seed)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo[None] - origin) / d[:, None]
        t2 = (hi[None] - origin) / d[:, None]
    near = np.nanmax(np.minimum(t1, t2), axis=2)
    far = np.nanmin(np.maximum(t1, t2), axis=2)
    # inside a box (the enclosing walls) the exit is the hit; from outside the entry
    t_box = np.where(near > 0, near, far)
    t_box = np.where((far >= np.maximum(near, 0)) & (t_box > 0), t_box, np.inf)
    with np.errstate(divide="ignore"):
        t_ground = np.where(d[:, 2] < 0, (GROUND - origin[2]) / d[:, 2], np.inf)
    t_all = np.concatenate([t_box, t_ground[:, None]], axis=1)
    hit = np.argmin(t_all, axis=1)
    t = t_all[np.arange(len(d)), hit]
    keep = np.isfinite(t) & (t > model.min_range) & (t < model.max_range)
    xyz = d[keep] * t[keep, None]
    c, s = np.cos(yaw), np.sin(yaw)
    xyz = xyz @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
    values = np.append(reflect, 30.0)[hit[keep]]
    return Scan(xyz.astype(np.float32),
                {"reflectivity": values.astype(np.uint16), "intensity": values.astype(np.uint16),
                 "ring": ring[keep].astype(np.uint16), "time": np.zeros(int(keep.sum()), np.float32)},
                sensor=sensor, format="helipr-ouster" if sensor == "os2-128" else "helipr-velodyne")
