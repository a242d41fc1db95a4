"""Shared fixtures: the frozen robot description and the CasADi model are built once per run."""

import gc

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


@pytest.fixture
def log_dir(tmp_path):
    yield tmp_path
    for log in sorted(tmp_path.glob("*.log")):  # shown by pytest when a test fails
        print(f"---- {log.name}\n{log.read_text()[-4000:]}")


@pytest.fixture(autouse=True)
def _collect_ros_garbage():
    """Free this test's rclpy objects now: a later test that forks (a process pool) must not
    collect them in its children, where their finalizers touch DDS state the fork broke."""
    yield
    gc.collect()
