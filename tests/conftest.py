"""Shared fixtures (the frozen robot description and the CasADi model are built once per run)
and the test tiers: every marker is applied here, from `TIERS`, not in the test files.

`make test-fast` runs what none of the tiers below takes (the model, the law, the closed
loop and its sensitivities against finite differences, a small OPT, messages, validation,
the recording round trip); `make test` runs everything.
"""

import gc
import json
import os
import resource
import time
from fnmatch import fnmatch
from pathlib import Path

import numpy as np
import pytest

from sens_core.closed_loop import ClosedLoop
from sens_core.dynamics import Dynamics
from sens_core.payload import UncertainPayload
from sens_core.robot import Robot

# DDS stays on loopback for a bare `pytest` too (the Makefile exports it; CI calls make).
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
HERE = Path(__file__).parent
# marker: (why, the test ids it takes: "file.py::test_name[params]", `*` any characters).
TIERS = {
    "ros": (
        "starts ROS 2 nodes as processes (DDS on loopback)",
        [
            "test_nodes.py::*", "test_planner_node.py::*", "test_bringup.py::*",
            "test_replay.py::*", "test_ros_campaign.py::*", "test_fuzz.py::*",
            "test_bridge.py::test_node_*",
        ],
    ),
    "fr3": (
        "1 kHz of wall time, one at a time: the FR3 against franky-sim, a robot in the controller",
        ["test_fr3.py::*", "test_bridge.py::test_realtime_*"],
    ),
    "ray": ("starts a local Ray instance", ["test_pools.py::*"]),
    "colcon": ("builds the workspace with colcon", ["test_colcon.py::*"]),
    "slow": (
        "whole campaigns, worker pools, renders, CLIs in subprocesses",
        [
            "test_campaign.py::*", "test_render.py::*", "test_processes.py::*",
            "test_objective.py::test_worker_processes_*",
            "test_objective.py::test_max_tilt_holds_along_the_nominal_run*",
            "test_objective.py::test_perturbed_speed_peak_*",
            "test_planner.py::test_local_opt_lowers_its_objective_within_the_limits[worst-case]",
            "test_planner.py::test_cli_*", "test_scene.py::test_bags_without_the_scene_*",
            "test_imports.py::test_importing_every_module_*",
            "test_identification.py::test_sens_identify_*",
            "test_closed_loop.py::test_with_friction_the_closed_loop_stops_where_*",
            "test_closed_loop.py::test_with_friction_compensated_*",
            "test_objective.py::test_with_friction_the_expected_cost_adds_*",
            "test_excitation.py::test_the_*", "test_excitation.py::test_on_mujoco_*",
        ],
    ),
}  # fmt: skip
# The groups of tests that take longest (make test, 2026-12-22), started first on the three
# workers (`make test` keeps this order: --no-loadscope-reorder), so the run does not end
# waiting on one of them; the 1 kHz tier first of all, as it waits on wall time.
LONGEST_FIRST = [
    "fr3", "test_campaign.py", "test_bringup.py", "test_pools.py", "test_planner_node.py",
    "test_fuzz.py", "test_nodes.py", "test_ros_campaign.py", "test_objective.py",
]  # fmt: skip


def pytest_configure(config):
    for marker, (why, _) in TIERS.items():
        config.addinivalue_line("markers", f"{marker}: {why}")


_GROUP = pytest.StashKey[str]()


def pytest_collection_modifyitems(config, items):
    used = set()
    for item in items:
        test_id = f"{item.path.name}::{item.name}"
        for marker, (_, patterns) in TIERS.items():
            matched = {p for p in patterns if fnmatch(test_id, p.replace("[", "[[]"))}
            if matched:
                item.add_marker(marker)
                used |= matched
        # xdist's `loadgroup`: a file's tests on one worker (its module fixtures start once),
        # and the 1 kHz tier's on one worker, one test at a time.
        group = "fr3" if item.get_closest_marker("fr3") else item.path.name
        item.add_marker(pytest.mark.xdist_group(group))
        item.stash[_GROUP] = group
    rank = {group: k for k, group in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.stash[_GROUP], len(rank)))  # stable: in-file order
    # A pattern that takes no test (a renamed one) would silently move it to the fast tier.
    if {item.path.name for item in items} >= {f.name for f in HERE.glob("test_*.py")}:
        stale = [p for _, patterns in TIERS.values() for p in patterns if p not in used]
        if stale:
            raise pytest.UsageError(f"TIERS patterns that match no test: {stale}")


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
    from sens_experiments.cases import CASES
    from sens_experiments.planning import case_planner, plan_case
    from sens_experiments.runs import simulate_run, tube_markers

    out = tmp_path_factory.mktemp("campaign")
    samples = UncertainPayload().sample(2, np.random.default_rng(0))
    spec = TrajectorySpec.preset("traj1", case_planner(False).start_pose(READY_JOINTS)[0])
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


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """With SENSPLAN_TEST_CPU=FILE, one JSON line per test: its wall time and the CPU seconds
    of this process and of the children it reaped (nodes, compilers, simulators), where the
    suite's time goes on 2 cores (`tools/test_cpu.py FILE` sums them)."""
    path = os.environ.get("SENSPLAN_TEST_CPU")
    if not path:
        return (yield)
    before = _cpu_now()
    try:
        return (yield)
    finally:
        after = _cpu_now()
        row = {"test": item.nodeid} | {k: after[k] - before[k] for k in before}
        with open(path, "a") as out:
            out.write(json.dumps(row) + "\n")


def _cpu_now() -> dict:
    own, children = (
        resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
    )
    return {
        "wall": time.monotonic(),
        "cpu_self": own.ru_utime + own.ru_stime,
        "cpu_children": children.ru_utime + children.ru_stime,
    }


@pytest.fixture(autouse=True)
def _collect_ros_garbage():
    """Free this test's rclpy objects now: a later test that forks (a process pool) must not
    collect them in its children, where their finalizers touch DDS state the fork broke."""
    yield
    gc.collect()
