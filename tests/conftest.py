"""Shared fixtures: the frozen robot description and the CasADi model are built once per run."""

import gc
from pathlib import Path

import numpy as np
import pytest

from sens_core.closed_loop import ClosedLoop
from sens_core.dynamics import Dynamics
from sens_core.payload import UncertainPayload
from sens_core.robot import Robot


@pytest.fixture(scope="session")
def robot() -> Robot:
    return Robot()


@pytest.fixture(scope="session")
def dynamics(robot) -> Dynamics:
    return Dynamics(robot)


@pytest.fixture(scope="session")
def closed_loop(dynamics) -> ClosedLoop:
    """The 1 kHz closed loop; `closed_loop.at_step(dt)` shares its built Functions."""
    return ClosedLoop(dynamics)


@pytest.fixture(scope="session")
def uncertain_payload() -> UncertainPayload:
    return UncertainPayload()


@pytest.fixture(scope="session")
def recorded_campaign(tmp_path_factory) -> Path:
    """A campaign folder as sens-campaign records it: Traj1 INIT and INIT_i, 2 runs each,
    run in this process (no worker start-up), with a report.md."""
    from sens_core.robot import READY_JOINTS
    from sens_core.trajectory import TrajectorySpec
    from sens_experiments.campaign import CASES, _planner, plan_case, simulate_run, tube_markers

    out = tmp_path_factory.mktemp("campaign")
    samples = UncertainPayload().sample(2, np.random.default_rng(0))
    spec = TrajectorySpec.preset("traj1", _planner(False).start_pose(READY_JOINTS)[0])
    for name in ("init", "init_i"):
        case = CASES[name]
        traj, tubes, _ = plan_case(case, spec, READY_JOINTS, "gradient")
        traj.save(out / f"{name}.traj.json")
        (out / name).mkdir()
        for i, p in enumerate(samples):
            bag = out / name / f"run_{i:03d}.mcap"
            simulate_run(case, traj, i, p, bag, 0, tube_markers(tubes, traj))
    (out / "report.md").write_text("# a campaign report\n")
    return out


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
