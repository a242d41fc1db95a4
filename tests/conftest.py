"""Shared fixtures: the frozen robot description and the CasADi model are built once per run."""

import numpy as np
import pytest

from sens_planner.dynamics import Dynamics
from sens_planner.payload import UncertainPayload
from sens_planner.robot import Robot


@pytest.fixture(scope="session")
def robot() -> Robot:
    return Robot()


@pytest.fixture(scope="session")
def dynamics(robot) -> Dynamics:
    return Dynamics(robot)


@pytest.fixture(scope="session")
def uncertain_payload() -> UncertainPayload:
    return UncertainPayload()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20241203)
