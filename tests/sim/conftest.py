"""Small synthetic worlds shared by the simulator tests (built once per test session)."""

from __future__ import annotations

import pytest

from lprbench.sim.world import World, WorldConfig


@pytest.fixture(scope="session")
def short_world() -> World:
    """Two 3-second OS2-128 sessions of the default town, seed 3."""
    return World(WorldConfig(seed=3, sessions=2, sensor="os2-128", duration=3.0))


@pytest.fixture(scope="session")
def long_world() -> World:
    """Three 300-second sessions (routes only are used: planning is cheap, nothing is rendered)."""
    return World(WorldConfig(seed=0, sessions=3, sensor="os2-128", duration=300.0))
