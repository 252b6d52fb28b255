"""Shared fixtures: the three arms, loaded once per session, and a seeded generator."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

# The suite is deterministic: every property test draws its examples from a fixed seed (a
# clean-clone CI run once drew a random example that made the test process allocate 24 GB
# and be OOM-killed, not reproduced since). HYPOTHESIS_PROFILE=explore searches at random.
settings.register_profile("default", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

# Import the working tree even when the editable install is missing or stale (a stale
# setuptools finder once resolved ``aprmpc`` to an empty namespace package).
ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import aprmpc  # noqa: E402

ROBOT_NAMES = ("three_link", "ur5", "panda")


@pytest.fixture(scope="session")
def robots() -> dict[str, aprmpc.RobotModel]:
    """Every known arm, loaded once per session (example-robot-data loads are slow)."""
    return {name: aprmpc.load_robot(name) for name in ROBOT_NAMES}


@pytest.fixture(scope="session")
def three_link(robots) -> aprmpc.RobotModel:
    """The paper's three-link arm."""
    return robots["three_link"]


@pytest.fixture(scope="session")
def ur5(robots) -> aprmpc.RobotModel:
    """The UR5 from example-robot-data."""
    return robots["ur5"]


@pytest.fixture(scope="session")
def panda(robots) -> aprmpc.RobotModel:
    """The Panda from example-robot-data, fingers locked."""
    return robots["panda"]


@pytest.fixture(params=ROBOT_NAMES)
def robot(request, robots) -> aprmpc.RobotModel:
    """Each of the three arms in turn."""
    return robots[request.param]


@pytest.fixture
def rng() -> np.random.Generator:
    """A freshly seeded generator, so every test sees the same numbers."""
    return np.random.default_rng(20250101)


@pytest.fixture
def sample_state(rng):
    """A function ``robot -> (q, v, tau)`` drawing random states from the seeded ``rng``.

    ``q`` lies strictly inside the joint limits (5 % margin), ``v`` within half the speed
    limits and ``tau`` within a fifth of the torque limits.
    """

    def draw(robot: aprmpc.RobotModel, margin: float = 0.05):
        span = robot.q_max - robot.q_min
        q = rng.uniform(robot.q_min + margin * span, robot.q_max - margin * span)
        v = rng.uniform(-0.5, 0.5, robot.nv) * robot.v_max
        tau = rng.uniform(-0.2, 0.2, robot.nv) * robot.tau_max
        return q, v, tau

    return draw
