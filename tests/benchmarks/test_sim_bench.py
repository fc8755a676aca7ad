"""Simulator benchmark (run with `make bench`): ray casting one OS2-128 scan (131,072 beams) of the default town,
target <= 60 ms median on 2 cores. It prints the median wall and CPU time, the split between the ray cast and
the rest, and the machine's load; it asserts nothing about time."""

from __future__ import annotations

import os
import statistics
import time

import numpy as np
import pytest

from lprbench.sim import lidar
from lprbench.sim.world import World, WorldConfig

pytestmark = pytest.mark.benchmark


def _median_ms(fn, items) -> tuple[float, float]:
    wall, cpu = [], []
    for item in items:
        w, c = time.perf_counter(), time.process_time()
        fn(item)
        wall.append((time.perf_counter() - w) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
    return statistics.median(wall), statistics.median(cpu)


def test_simulate_one_os2_128_scan():
    world = World(WorldConfig(seed=0, sessions=1, sensor="os2-128", duration=300.0))
    world.render(0, 0)  # builds the scene (once per world and session) outside the timing
    scans = np.linspace(50, 2950, 40).astype(int)  # spread over the drive: streets, intersections, stops
    wall, cpu = _median_ms(lambda i: world.render(0, int(i)), scans)
    points = int(np.median([len(world.render(0, int(i)).xyz) for i in scans[:5]]))

    b = lidar.beams(world.sensor, world.lidar)
    scene = world.scene(0)
    rays = [lidar._rays(b, world.sensor_poses(0, i * 0.1 + b.column_times)) for i in scans]
    cast_wall, cast_cpu = _median_ms(lambda r: scene.cast(r), rays)
    print(f"\n[sim bench] one OS2-128 scan ({b.blocked.size} beams, ~{points} returns): median {wall:.1f} ms wall, "
          f"{cpu:.1f} ms CPU (target <= 60 ms); of which the first ray cast {cast_wall:.1f} ms wall, "
          f"{cast_cpu:.1f} ms CPU (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
