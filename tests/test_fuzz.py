"""Property-based fuzzing (hypothesis) of every door: plan service, execute action (message
and file), trajectory files, /joint_states and /effort_commands, against real nodes.

Properties, for every generated input: the node answers within a bound and stays alive;
nothing outside the documented ranges (issue #10: durations in (0.1, 60] s, known enum
values, finite numbers, targets in reach, unit quaternions, ...) is accepted; every command
the controller sends is finite and within the torque limits; the lockstep sim steps only on
a command stamped for its state. The budget is bounded in `make test`; `make bench`
(bench/fuzz_bench.py) runs it SENSPLAN_FUZZ_SCALE times longer and writes the counts to
SENSPLAN_FUZZ_REPORT.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy starts any DDS

from geometry_msgs.msg import Point, Vector3  # noqa: E402
from ros_harness import DISCOVERY_S, Client, claim_domains, processes  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray, MultiArrayDimension  # noqa: E402

from sens_core.payload import NOMINAL  # noqa: E402
from sens_core.robot import REACH_M, READY_JOINTS, SHOULDER_M  # noqa: E402
from sens_core.trajectory import Trajectory, TrajectorySpec  # noqa: E402
from sens_msgs.action import ExecuteTrajectory  # noqa: E402
from sens_msgs.msg import PayloadParameters  # noqa: E402
from sens_msgs.srv import PlanTrajectory  # noqa: E402
from sens_ros.messages import effort_command, trajectory_from_msg, trajectory_to_msg  # noqa: E402

SCALE = int(os.environ.get("SENSPLAN_FUZZ_SCALE", "1"))
COUNTS: Counter = Counter()  # what the fuzz run did, for the bench's report
_DOMAINS = claim_domains(3)
TAU_MAX = np.array([87.0] * 4 + [12.0] * 3)
STEP_NS = 1_000_000


def fuzz_settings(examples: int):
    return settings(
        max_examples=examples * SCALE,
        deadline=None,
        database=None,
        derandomize=SCALE == 1,  # make test: the same inputs every run
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )


EXTREME = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-300, 0.0, -0.0])


def number(low: float, high: float):
    """A value of [low, high] or one of the values that broke nodes, or any float."""
    return st.one_of(st.floats(low, high), EXTREME, st.floats(allow_nan=True))


# ---- oracles: the ranges, written out independently of limits.py --------------------
def _finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


def _target_ok(r) -> bool:
    r = np.asarray(r, float)
    return (
        np.all(np.isfinite(r))
        and np.linalg.norm(r - SHOULDER_M) <= REACH_M
        and r[2] >= 0
        and np.hypot(r[0], r[1]) >= 0.15
    )


def plan_request_valid(req) -> bool:
    t, v, p = req.target, req.velocity, req.payload
    numbers = [t.x, t.y, t.z, v.x, v.y, v.z, req.t_w, req.duration, req.time_budget]
    numbers += [*req.start_joints, *p.values, *p.delta, req.max_tilt]
    return (
        _finite(*numbers)
        and req.tbar_kind in (0, 1)
        and req.objective in ("", "expected", "worst-case")
        and req.solver in ("", "gradient", "mma", "ccsaq", "cobyla")
        and (not req.limit_tilt or 0 <= req.max_tilt <= math.pi)
        and (req.duration == 0 or 0.1 < req.duration <= 60)
        and (req.time_budget == 0 or 0 < req.time_budget <= 600)
        and _target_ok([t.x, t.y, t.z])
    )


def trajectory_valid(traj: Trajectory) -> bool:
    durations = np.asarray(traj.spline.durations)
    return bool(
        traj.spline.dim == 6
        and 1 <= len(durations) <= 16
        and np.all((durations > 0.1) & (durations <= 60))
        and 0.1 < durations.sum() <= 60
        and np.all(np.isfinite(traj.coeffs))
        and np.abs(traj.coeffs).max() <= 10
        and np.allclose(traj.reference_orientation.T @ traj.reference_orientation, np.eye(3))
    )


# ---- the trajectory file (in process) -------------------------------------------------------
JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=4),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)


@pytest.fixture(scope="module")
def traj1(dynamics) -> Trajectory:
    pos, R = (np.asarray(o) for o in dynamics.ee_pose(READY_JOINTS))
    spec = TrajectorySpec(pos.ravel(), [0.45, 0.30, 0.30])
    spline = spec.spline()
    return Trajectory(spline, spline.min_cost(*spec.constraints(spline)), READY_JOINTS, R, spec)


def _mutated_file(good: dict, data) -> object:
    """Generated JSON, or the good file with 0-3 fields (top level or spec) replaced by
    generated JSON or with one number in them changed."""
    if data.draw(st.integers(0, 4)) == 0:
        return data.draw(JSON)
    out = json.loads(json.dumps(good))
    for _ in range(data.draw(st.integers(0, 3))):
        nested = isinstance(out["spec"], dict) and data.draw(st.booleans())
        where = out["spec"] if nested else out
        key = data.draw(st.sampled_from(sorted(where) + ["extra"]))
        value = np.asarray(where.get(key), dtype=object).reshape(-1)
        numeric = value.size > 0 and all(isinstance(v, int | float) for v in value)
        if numeric and data.draw(st.booleans()):
            value[data.draw(st.integers(0, value.size - 1))] = data.draw(number(-2, 2))
            where[key] = value.reshape(np.shape(where[key])).tolist()
        else:
            where[key] = data.draw(JSON | number(-2, 100))
    return out


@fuzz_settings(300)
@given(data=st.data())
def test_fuzz_trajectory_files(traj1, data):
    content = _mutated_file(traj1.to_dict(), data)
    COUNTS["file inputs"] += 1
    try:
        back = Trajectory.from_dict(content)
    except ValueError as err:  # the only way a file is refused, with a message
        assert str(err)
        COUNTS["file inputs refused"] += 1
        return
    assert trajectory_valid(back), content


# ---- plan service ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def planner(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("fuzz_planner")
    with processes(_DOMAINS[0], log_dir, ("sens_planner.planner_node", [])) as procs:
        client = Client(_DOMAINS[0], record_commands=False)
        try:
            yield client, procs[0]
        finally:
            client.close()


PAYLOADS = st.one_of(
    st.builds(
        lambda i, v: PayloadParameters(values=np.r_[NOMINAL[:i], v, NOMINAL[i + 1 :]].tolist()),
        st.integers(0, 9),
        number(-1, 3),
    ),
    st.builds(lambda d: PayloadParameters(delta=[d] + [0.0] * 9), number(0, 1)),
)
# A valid request (a target in front of the robot, INIT) with 0-3 of its fields replaced.
PLAN_FIELDS = {
    "target": st.tuples(number(-1, 1), number(-1, 1), number(-0.2, 1.2)),
    "tbar_kind": st.integers(0, 255),
    "t_w": number(0, 3),
    "velocity": st.tuples(number(-2, 2), number(-2, 2), number(-2, 2)),
    "duration": number(0, 70),
    "payload": PAYLOADS,
    "method": st.sampled_from(["bogus", "INIT", "init\x00"]),
    "objective": st.sampled_from(["", "expected", "worst-case", "worst_case", "Expected"]),
    "solver": st.sampled_from(["", "gradient", "cobyla", "snopt", "gradient "]),
    "tilt": st.tuples(st.booleans(), number(-0.5, 3.5)),  # limit_tilt, max_tilt
    "time_budget": number(0, 700),
    "start_joints": st.one_of(
        st.lists(number(-0.1, 0.1), min_size=7, max_size=7).map(
            lambda d: (READY_JOINTS + np.asarray(d)).tolist()
        ),
        st.lists(number(-3, 3), max_size=9),
    ),
}


@st.composite
def plan_requests(draw):
    target = draw(st.tuples(st.floats(0.3, 0.6), st.floats(-0.35, 0.35), st.floats(0.2, 0.55)))
    fields = {"target": target, "method": "init"}
    for name in draw(st.lists(st.sampled_from(sorted(PLAN_FIELDS)), max_size=3, unique=True)):
        fields[name] = draw(PLAN_FIELDS[name])  # methods: never a valid OPT (seconds each)
    req = PlanTrajectory.Request()
    for name, value in fields.items():
        if name == "target":
            value = Point(x=value[0], y=value[1], z=value[2])
        elif name == "velocity":
            value = Vector3(x=value[0], y=value[1], z=value[2])
        elif name == "tilt":
            req.limit_tilt, req.max_tilt = value
            continue
        setattr(req, name, value)
    return req


@fuzz_settings(60)
@given(request=plan_requests())
def test_fuzz_plan_service(planner, request):
    client, proc = planner
    response = client.call(PlanTrajectory, "/sens_planner/plan", request, answer_s=30.0)
    assert proc.poll() is None, "the planner died"
    assert response.message
    COUNTS["plan requests"] += 1
    if response.success:
        COUNTS["plan requests planned"] += 1
        assert plan_request_valid(request), (request, response.message)
        assert trajectory_valid(trajectory_from_msg(response.trajectory))
    else:
        COUNTS["plan requests refused"] += 1


# ---- execute action and /joint_states against the controller --------------------------------
@pytest.fixture(scope="module")
def controller(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("fuzz_controller")
    with processes(_DOMAINS[1], log_dir, ("sens_controller.controller_node", [])) as procs:
        client = Client(_DOMAINS[1])
        try:
            client.wait_for_controller()
            fake = {"stamp": 0}

            def offer(q=READY_JOINTS, v=None):
                fake["stamp"] += STEP_NS
                return client.offer(fake["stamp"], q, v)

            assert any(offer() is not None for _ in range(5))
            yield client, procs[0], offer, fake
        finally:
            client.close()
            print((log_dir / "controller_node.log").read_text()[-3000:])


def _command_ok(tau) -> bool:
    return (
        tau is not None
        and tau.shape == (7,)
        and np.all(np.isfinite(tau))
        and np.all(np.abs(tau) <= TAU_MAX)
    )


FIELDS = {
    "control_points": st.builds(lambda i, v: ("index", i, v), st.integers(0, 191), number(-1, 1)),
    "segment_durations": st.lists(number(0, 2), max_size=20),
    "degree": st.integers(0, 2**32 - 1),
    "dimension": st.integers(0, 2**32 - 1),
    "tbar_kind": st.integers(0, 255),
    "tbar": number(0, 3),
    "start_positions": st.lists(number(-3, 3), max_size=9),
    # the arm and its frames: this controller's, the other arm's, unknown or garbage
    "robot": st.sampled_from(["", "panda", "fr3", "ur5", "Panda", "panda\t", "x" * 300]),
    "ee_frame": st.sampled_from(["", "panda_hand_tcp", "fr3_hand_tcp", "world"]),
    "joint_names": st.one_of(
        st.just([f"panda_joint{i}" for i in (7, 6, 5, 4, 3, 2, 1)]),
        st.just([f"fr3_joint{i}" for i in range(1, 8)]),
        st.lists(st.text(max_size=12), max_size=8),
    ),
    "quaternion": st.tuples(number(-1, 1), number(-1, 1), number(-1, 1), number(-1, 1)),
    "shift": st.tuples(number(-0.05, 0.05), number(-0.05, 0.05), number(-0.05, 0.05)),
}


def _mutated_goal(traj: Trajectory, data) -> ExecuteTrajectory.Goal:
    msg = trajectory_to_msg(traj)
    for name in data.draw(st.lists(st.sampled_from(sorted(FIELDS)), min_size=0, max_size=3)):
        value = data.draw(FIELDS[name])
        if name == "control_points":
            _, i, v = value
            points = list(msg.control_points)
            points[i % len(points)] += v
            msg.control_points = points
        elif name == "quaternion":
            o = msg.reference_orientation
            o.x, o.y, o.z, o.w = value
        elif name == "shift":
            msg.control_points = [
                c + value[i % 6] if i % 6 < 3 else c for i, c in enumerate(msg.control_points)
            ]
        else:
            setattr(msg, name, value)
    return ExecuteTrajectory.Goal(trajectory=msg)


@fuzz_settings(40)
@given(data=st.data())
def test_fuzz_execute_action(controller, traj1, dynamics, data, tmp_path_factory):
    client, proc, offer, _ = controller
    if data.draw(st.booleans()):
        goal = _mutated_goal(traj1, data)
    else:  # a file: generated content, or a path that is no regular file
        path = tmp_path_factory.mktemp("goal") / "trajectory.json"
        path.write_text(json.dumps(_mutated_file(traj1.to_dict(), data)))
        other = data.draw(st.sampled_from([str(path), str(path), "/dev/zero", "/", "/nonexistent"]))
        goal = ExecuteTrajectory.Goal(trajectory_file=other)
    handle = client.answer(client.action.send_goal_async(goal), 5.0, "goal response")
    COUNTS["execute goals"] += 1
    if handle.accepted:
        COUNTS["execute goals accepted"] += 1
        traj = (
            Trajectory.load(goal.trajectory_file)
            if goal.trajectory_file
            else trajectory_from_msg(goal.trajectory)
        )
        assert trajectory_valid(traj)
        assert traj.robot == "panda"  # the controller's arm (an FR3 goal is refused)
        pos = np.asarray(dynamics.ee_pose(READY_JOINTS)[0]).ravel()
        assert np.linalg.norm(traj.sample([0.0])[0, :3] - pos) <= 0.01  # starts at the hand
        for _ in range(3):
            assert _command_ok(offer())
        client.answer(handle.cancel_goal_async(), 5.0, "cancel response")
        client.result(handle, 5.0, drive=offer)
    else:
        COUNTS["execute goals rejected"] += 1
    assert proc.poll() is None, "the controller died"
    tau = offer()
    assert _command_ok(tau), tau
    COUNTS["commands checked"] += 1


JOINT_STATES = st.builds(
    lambda names, q, v, gap: (names, q, v, gap),
    st.one_of(
        st.just([f"panda_joint{i + 1}" for i in range(7)]),
        st.permutations([f"panda_joint{i + 1}" for i in range(7)]),
        st.lists(st.text(max_size=12), max_size=8),
    ),
    st.lists(number(-2.5, 2.5), max_size=9),
    st.lists(number(-1, 1), max_size=9),
    st.integers(-(10**9), 10**9),  # stamp gap to the previous state, ns (back, stale, repeated)
)


@fuzz_settings(100)
@given(state=JOINT_STATES)
def test_fuzz_joint_states(controller, state):
    """Whatever the joint state, the controller's command (if any) is finite and limited."""
    client, proc, offer, fake = controller
    names, q, v, gap = state
    fake["stamp"] = max(fake["stamp"] + gap, 0)
    msg = JointState(name=names, position=q, velocity=v)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(fake["stamp"], 1_000_000_000)
    n = len(client.commands)
    client.state_pub.publish(msg)
    try:
        client.spin_until(lambda: len(client.commands) > n, 0.5, "a command")
    except TimeoutError:
        pass  # no command is a valid answer to a state the controller cannot use
    for tau in client.commands[n:]:
        assert _command_ok(tau), tau
    assert proc.poll() is None, "the controller died"
    assert _command_ok(offer())  # a good state after it is answered
    COUNTS["joint states"] += 1


# ---- /effort_commands against the lockstep sim ----------------------------------------------
@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("fuzz_sim")
    args = ["-p", "mode:=lockstep", "-p", "publish_clock:=false"]
    with processes(_DOMAINS[2], log_dir, ("panda_sim.sim_node", args)) as procs:
        client = Client(_DOMAINS[2], record_commands=False)
        try:
            client.spin_until(lambda: len(client.states) > 0, DISCOVERY_S, "the first state")
            client.spin_until(
                lambda: client.cmd_pub.get_subscription_count() > 0, DISCOVERY_S, "the sim"
            )
            yield client, procs[0]
        finally:
            client.close()


COMMANDS = st.builds(
    lambda data, label, offset: (data, label, offset),
    st.one_of(
        st.lists(st.floats(-10, 10), min_size=7, max_size=7),
        st.lists(number(-100, 100), max_size=10),
    ),
    st.one_of(st.none(), st.text(max_size=20), st.just("stamp_ns=")),
    st.one_of(st.just(0), st.none(), st.integers(-5, 5), st.integers(-(2**63), 2**63 - 1)),
)


@fuzz_settings(150)
@given(command=COMMANDS)
def test_fuzz_effort_commands(sim, command):
    """A command steps the sim if and only if it is 7 finite torques stamped for the state
    the sim waits on (offset 0); then exactly once."""
    client, proc = sim
    values, label, offset = command
    stamp = client.states[-1][0]
    if offset is not None:
        msg = effort_command([0.0] * 7, stamp + offset * STEP_NS)
        msg.data = [float(x) for x in values]
    else:
        msg = Float64MultiArray(data=[float(x) for x in values])
        if label is not None:
            msg.layout.dim = [MultiArrayDimension(label=label, size=len(values))]
    n = len(client.states)
    client.cmd_pub.publish(msg)
    client.spin_until(lambda: len(client.states) > n, 1.0, "a state")  # re-offers ~every 0.1 s
    valid = offset == 0 and len(values) == 7 and all(math.isfinite(x) for x in values)
    if valid:  # its step, perhaps after a re-offer that was already on its way
        client.spin_until(lambda: client.states[-1][0] != stamp, 1.0, "the step")
    stamps = {s[0] for s in client.states[n:]}
    assert stamps <= ({stamp, stamp + STEP_NS} if valid else {stamp}), (stamps, stamp, valid)
    assert proc.poll() is None, "the sim died"
    COUNTS["effort commands"] += 1
    COUNTS["effort commands that stepped"] += valid


def test_fuzz_report():
    """The counts of this run (and a file for the bench, if asked for)."""
    print(dict(COUNTS))
    path = os.environ.get("SENSPLAN_FUZZ_REPORT")
    if path:
        with open(path, "w") as f:
            json.dump({"scale": SCALE, **COUNTS}, f, indent=1)
