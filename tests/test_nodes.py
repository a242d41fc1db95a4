"""sim_node and controller_node as real processes, real DDS on loopback, own ROS domain.

* lockstep sim + controller: a Traj1-like INIT trajectory executed through the action server
  reaches its target and reproduces the in-process `ClosedLoop` run step for step;
* the sim alone, driven by this test: one 1 ms step per command, bad commands ignored,
  payload and reset services;
* the controller alone against a fake sim played by this test: refusals and aborts.

Every process gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a random ROS_DOMAIN_ID in
100..200 (one per fixture), and is always stopped: SIGINT, then SIGKILL after 5 s.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy starts any DDS

from action_msgs.msg import GoalStatus  # noqa: E402
from ros_harness import DISCOVERY_S, Client, claim_domains, node_env, processes  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from sens_core.control_law import Gains  # noqa: E402
from sens_core.payload import NOMINAL, UncertainPayload  # noqa: E402
from sens_core.robot import READY_JOINTS  # noqa: E402
from sens_core.trajectory import Trajectory, TrajectorySpec  # noqa: E402
from sens_msgs.action import ExecuteTrajectory  # noqa: E402
from sens_msgs.srv import SetPayload  # noqa: E402
from sens_plant.mujoco_arm import MujocoArm  # noqa: E402
from sens_ros.messages import effort_command, trajectory_to_msg  # noqa: E402

DT = 1e-3
STEP_NS = 1_000_000


_DOMAINS = claim_domains(6)
PARAMS = Path(__file__).resolve().parents[1] / "src/sens_bringup/config/sensplan.yaml"


def _traj1(dynamics, offset=(0.1, 0.25, -0.15), start=READY_JOINTS, duration=2.2) -> Trajectory:
    """Traj1-like INIT: minimum snap from the EE pose at `start`, t̄ = t_f = 2.2 s."""
    pos, R = (np.asarray(o) for o in dynamics.ee_pose(start))
    spec = TrajectorySpec(pos.ravel(), pos.ravel() + np.asarray(offset), duration)
    spline = spec.spline()
    coeffs = spline.min_cost(*spec.constraints(spline))
    return Trajectory(spline, coeffs, np.asarray(start, float), R, spec)


class Noise:
    """Garbage on /effort_commands from a second publisher, as issue #10 sent it (NaN, wrong
    sizes), plus well-formed commands for no current state (unstamped, an earlier stamp, a
    much later one), a burst of 5 every `every` steps of sim time the client has seen. It
    wedged the lockstep loop: it took the controller's place in the sim's one-deep queue.
    The later stamp is one no state of the run has: this client lags the sim, and a command
    stamped for the sim's current state is a valid command whoever sends it (a CI run lagged
    5 steps and stepped the sim). Paced by sim time, not wall time: a fast machine runs the
    same trajectory in fewer seconds and must get the same noise."""

    def __init__(self, client: Client, every: int = 20):
        self.client, self.every, self.bursts = client, every, np.zeros(0, np.int64)  # stamps

    def __call__(self) -> None:
        stamp = self.client.states[-1][0] if self.client.states else 0
        if len(self.bursts) and stamp - self.bursts[-1] < self.every * STEP_NS:
            return
        self.bursts = np.append(self.bursts, stamp)
        for bad in (
            effort_command([math.nan] * 7, stamp),
            effort_command([1.0] * 3, stamp),
            Float64MultiArray(data=[50.0] * 7),
            effort_command([50.0] * 7, stamp - STEP_NS),
            effort_command([50.0] * 7, stamp + 10**6 * STEP_NS),  # 1000 s on
        ):
            self.client.cmd_pub.publish(bad)


# ---- (a) lockstep sim + controller -----------------------------------------------------------
@pytest.mark.timeout(150)
def test_traj1_reaches_target_and_reproduces_closed_loop_through_garbage(
    dynamics, closed_loop, log_dir
):
    """With garbage on /effort_commands the run is the in-process closed loop's, to
    round-off: no garbage command ever stepped the sim (a quiet run proves nothing more)."""
    traj = _traj1(dynamics)
    sim = ("panda_sim.sim_node", ["-p", "mode:=lockstep"])
    ctl = ("sens_controller.controller_node", [])
    with processes(_DOMAINS[0], log_dir, sim, ctl):
        client = Client(_DOMAINS[0], record_commands=False)  # a lighter load on the loop
        try:
            client.wait_for_action()
            loop_runs = lambda: len(client.states) > 0 and client.states[-1][0] > 0  # noqa: E731
            client.spin_until(loop_runs, DISCOVERY_S, "the sim stepping on commands")
            feedback = []
            handle = client.send(trajectory_to_msg(traj), lambda f: feedback.append(f.feedback))
            assert handle.accepted
            wall = time.monotonic()
            n_before = len(client.states)
            drive = Noise(client)
            status, result = client.result(handle, 90.0, drive=drive)
            wall = time.monotonic() - wall
            n_during = len(client.states) - n_before
        finally:
            client.close()
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    rate = n_during / wall
    print(f"lockstep rate while executing: {rate:.0f} Hz ({n_during} steps in {wall:.2f} s)")
    print(f"result: {result.message}")
    assert result.position_error_norm <= 1e-3
    assert len(feedback) >= 10 and feedback[-1].progress > 0.9

    # Stamps: one state per 1 ms step, none skipped or duplicated while the goal ran.
    stamps = np.array([s[0] for s in client.states])
    moving = np.unique(stamps)
    assert np.all(np.diff(moving) == STEP_NS)

    # The in-process closed loop of the same trajectory, from the recorded start state.
    by_stamp = {s[0]: s for s in client.states}
    q_rec = np.array([by_stamp[s][1] for s in moving])
    N = round(traj.duration / DT)
    loop = closed_loop
    assert loop.dt == DT
    gains = Gains.paper().vector()
    refs = traj.references(DT)[:N]
    x0 = np.r_[q_rec[0], by_stamp[moving[0]][2], np.zeros(6)]  # at rest, held before the goal
    nominal = loop.simulate(x0, refs, traj.reference_orientation, NOMINAL, gains, p=NOMINAL)
    # The run starts at the first state after acceptance, which this test does not see: try
    # every state up to where the arm starts to move. One step off already misses by ~1e-4.
    first = np.flatnonzero(np.abs(q_rec - q_rec[0]).max(axis=1) > 1e-7)[0]
    starts = range(max(first - 400, 0), min(first + 1, len(q_rec) - N))
    errs = np.array([np.abs(q_rec[k : k + N + 1] - nominal.q).max() for k in starts])
    k0, err = starts[int(errs.argmin())], errs.min()
    assert np.sort(errs)[1] > 1e-5  # the alignment is unambiguous
    q_final = q_rec[k0 + N]
    pos_rec = np.asarray(dynamics.ee_pose(q_final)[0]).ravel()
    pos_cl = np.asarray(dynamics.ee_pose(nominal.q[-1])[0]).ravel()
    print(
        f"reproduction: max |q - q_closed_loop| = {err:.2e} rad over {N} steps, "
        f"final EE {np.linalg.norm(pos_rec - pos_cl):.2e} m"
    )
    assert err <= 1e-6
    # The noise went on while the arm moved: a burst every `every` steps the client saw.
    during = np.count_nonzero((drive.bursts >= moving[k0]) & (drive.bursts <= moving[k0 + N]))
    print(f"noise: {5 * during} garbage commands while the arm moved")
    assert during >= N // drive.every // 2  # the client may lag the sim's end
    assert np.abs(q_final - nominal.q[-1]).max() <= 1e-6
    assert np.linalg.norm(pos_rec - pos_cl) <= 1e-6
    assert np.linalg.norm(pos_rec - traj.spec.target) <= 1e-3


@pytest.mark.timeout(150)
@pytest.mark.parametrize("victim", ["controller", "sim"])
def test_a_restarted_node_rejoins_the_lockstep_loop(dynamics, log_dir, victim):
    """kill -9 of the controller or the sim: the loop stops (the sim holds its state until
    a command comes; a dead sim sends nothing), the node started anew rejoins, the loop
    steps again (a new sim from stamp 0), and a goal runs to the target."""
    nodes = {
        "sim": ("panda_sim.sim_node", ["-p", "mode:=lockstep"]),
        "controller": ("sens_controller.controller_node", []),
    }
    with processes(_DOMAINS[4], log_dir, *nodes.values()) as procs:
        client = Client(_DOMAINS[4], record_commands=False)
        try:
            client.wait_for_action()
            client.spin_until(lambda: len(client.states) > 100, DISCOVERY_S, "the loop stepping")
            procs[list(nodes).index(victim)].kill()
            procs[list(nodes).index(victim)].wait()
            client.spin_for(0.5)  # what was on its way
            n = len(client.states)
            client.spin_for(1.0)
            stamps = [s[0] for s in client.states[n:]]
            assert all(stamp <= client.states[n - 1][0] for stamp in stamps)  # no step
            (log_dir / "restarted").mkdir()
            with processes(_DOMAINS[4], log_dir / "restarted", nodes[victim]):
                n = len(client.states)
                stepping = lambda: len({s[0] for s in client.states[n:]}) > 100  # noqa: E731
                client.spin_until(stepping, DISCOVERY_S, f"the restarted {victim}")
                goal = trajectory_to_msg(_traj1(dynamics, start=client.states[-1][1]))
                for attempt in range(4):  # a goal sent before its server matched is lost
                    try:
                        handle = client.send(goal)
                        break
                    except TimeoutError:
                        if attempt == 3:
                            raise
                assert handle.accepted
                status, result = client.result(handle, DISCOVERY_S)  # lockstep: load-bound
        finally:
            client.close()
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.position_error_norm <= 1e-3


# The names of the threads of a controller's process with its node, and once the node is
# destroyed and rclpy shut down.
_LEFT_BEHIND = """
import json, os, rclpy
from sens_controller.controller_node import ControllerNode
tasks = "/proc/self/task"
names = lambda: [open(f"{tasks}/{t}/comm").read().strip() for t in os.listdir(tasks)]
rclpy.init()
node = ControllerNode()
with_node = names()
node.destroy_node()
rclpy.try_shutdown()
print(json.dumps([with_node, names()]))
"""
PARTICIPANT_THREADS = ("dds.udp.", "dds.ev.", "dds.asyn.")  # Fast DDS names them so


def test_a_destroyed_controller_leaves_no_dds_participant_to_the_exit_handlers():
    """Its DDS participant (Fast DDS's receive, event and send threads) goes with the node.
    One left to the exit handlers was torn down among them and corrupted the heap:
    `malloc_consolidate(): unaligned fastbin chunk detected` at exit."""
    out = subprocess.run(
        [sys.executable, "-c", _LEFT_BEHIND],
        env=node_env(_DOMAINS[5]),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    with_node, after = json.loads(out.stdout.splitlines()[-1])
    participant = lambda names: [n for n in names if n.startswith(PARTICIPANT_THREADS)]  # noqa: E731
    assert participant(with_node)
    assert not participant(after), after


# ---- (c) the sim alone, driven by this test --------------------------------------------------
@pytest.mark.timeout(40)
def test_sim_lockstep_one_step_per_command(robot, log_dir):
    reference = MujocoArm(robot)  # the same model in process: states must match bit for bit
    rng = np.random.default_rng(3)
    sim = ("panda_sim.sim_node", ["-p", "mode:=lockstep", "-p", "publish_clock:=false"])
    with processes(_DOMAINS[1], log_dir, sim):
        client = Client(_DOMAINS[1])
        try:
            client.spin_until(lambda: len(client.states) > 0, DISCOVERY_S, "the first state")
            client.spin_until(
                lambda: client.cmd_pub.get_subscription_count() > 0, DISCOVERY_S, "the sim"
            )
            stamp0, q0, v0, _ = client.states[-1]
            assert np.array_equal(q0, READY_JOINTS) and not np.any(v0)
            reference.set_payload(NOMINAL)  # as sim_node does at start-up
            reference.reset(READY_JOINTS)
            for k in range(1, 41):
                n, waiting = len(client.states), stamp0 + (k - 1) * STEP_NS
                tau = rng.uniform(-0.5, 0.5, 7) + reference.bias_forces()
                command = effort_command(tau, waiting)
                client.cmd_pub.publish(command)
                stepped = lambda n=n, w=waiting: any(s[0] != w for s in client.states[n:])  # noqa: E731
                # Sent again for each re-offer of the waiting state, as the controller does (a
                # first command can go before the sim's reader has matched: lost under load);
                # a command for a state the sim has stepped from is ignored.
                offers = lambda n=n: len(client.states) - n  # noqa: E731
                sent = [offers()]

                def again(command=command, offers=offers, sent=sent):
                    if offers() > sent[0]:
                        sent[0] = offers()
                        client.cmd_pub.publish(command)

                client.spin_until(stepped, 2.0, f"state {k}", between=again)
                # A re-offer of the waiting state may still be on its way (it is sent after
                # ~100 ms without a command): it repeats that state; the next one is the step.
                arrived = client.states[n:]
                step = next(i for i, s in enumerate(arrived) if s[0] != waiting)
                assert all(s[0] == waiting for s in arrived[:step])
                reference.step(tau)
                stamp, q, v, effort = arrived[step]
                assert stamp == stamp0 + k * STEP_NS
                assert np.array_equal(effort, tau)
                assert np.array_equal(q, reference.q) and np.array_equal(v, reference.v)
            # Bad commands step nothing: only re-offers (same stamp, ~every 100 ms) follow.
            n = len(client.states)
            waited = stamp0 + 40 * STEP_NS
            for bad in (
                effort_command([0.0] * 6, waited),
                effort_command([math.nan] + [0.0] * 6, waited),
                Float64MultiArray(data=[0.0] * 7),  # unstamped
                effort_command([0.0] * 7, waited - STEP_NS),  # for the state before
            ):
                client.cmd_pub.publish(bad)
            # Two re-offers, each after >= 100 ms without a command (republish_s): bad
            # commands that made the sim publish would bring more, sooner. A slow machine
            # only spaces them further.
            t0 = time.monotonic()
            client.spin_until(lambda: len(client.states) >= n + 2, 2.0, "two re-offers")
            reoffers = client.states[n:]
            assert len(reoffers) <= 1 + (time.monotonic() - t0) / 0.08
            assert {s[0] for s in reoffers} == {stamp0 + 40 * STEP_NS}

            # Payload service: a draw of the campaign, then reset; a non-physical payload.
            request = SetPayload.Request(sample=3, seed=7, reset=True)
            response = client.call(SetPayload, "/panda_sim/set_payload", request)
            assert response.success, response.message
            expected = UncertainPayload().sample(30, np.random.default_rng(7))[3]
            assert np.array_equal(response.applied, expected)
            client.spin_until(lambda: client.states[-1][0] == 0, 2.0, "the reset state")
            bad = SetPayload.Request(values=[-1.0] + [0.0] * 9)
            response = client.call(SetPayload, "/panda_sim/set_payload", bad)
            assert not response.success and "payload m = -1 kg" in response.message
            huge = SetPayload.Request(sample=3, n_samples=2**32 - 1)  # was a 320 GiB MemoryError
            response = client.call(SetPayload, "/panda_sim/set_payload", huge)
            assert not response.success and "n_samples = 4.29497e+09 is outside" in response.message
            # Trigger reset after a step: back to time 0 and the initial joints.
            client.cmd_pub.publish(effort_command([0.0] * 7, 0))
            client.spin_until(lambda: client.states[-1][0] == STEP_NS, 2.0, "one step")
            response = client.call(Trigger, "/panda_sim/reset", Trigger.Request())
            assert response.success
            client.spin_until(lambda: client.states[-1][0] == 0, 2.0, "the reset state")
            assert np.array_equal(client.states[-1][1], READY_JOINTS)
        finally:
            client.close()


# ---- (b) the controller alone, against a fake sim played by this test ------------------------
class FakeSim:
    """Joint states at READY_JOINTS, stamps 1 ms apart unless told; one command back each."""

    def __init__(self, client: Client):
        self.client, self.stamp = client, 0

    def offer(self, q=READY_JOINTS, gap_ns: int = STEP_NS, v=None):
        self.stamp += gap_ns
        return self.client.offer(self.stamp, q, v)


@pytest.fixture(scope="module")
def controller(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("controller")
    params = ["--params-file", str(PARAMS)]  # the one shipped parameter file
    with processes(_DOMAINS[2], log_dir, ("sens_controller.controller_node", params)):
        client = Client(_DOMAINS[2])
        try:
            client.wait_for_controller()
            fake = FakeSim(client)
            # The controller now knows the current joints. Offered again if unanswered, as
            # the sim does: the first one can go before the controller's reader has matched.
            assert any(fake.offer() is not None for _ in range(5))
            yield client, fake
        finally:
            client.close()
            print((log_dir / "controller_node.log").read_text()[-4000:])


def _hold_torque(dynamics, q, v=None, damping=5.0):
    v = np.zeros(7) if v is None else np.asarray(v)
    return np.asarray(dynamics.gravity(q, NOMINAL)).ravel() - damping * v


@pytest.mark.timeout(30)
def test_idle_holds_with_gravity_and_damping(controller, dynamics):
    client, fake = controller
    v = np.linspace(-0.1, 0.1, 7)
    tau = fake.offer(v=v)
    assert np.allclose(tau, _hold_torque(dynamics, READY_JOINTS, v), atol=1e-9)


@pytest.mark.timeout(30)
def test_invalid_goals_are_rejected(controller, dynamics, tmp_path):
    client, fake = controller
    good = trajectory_to_msg(_traj1(dynamics))
    nan = trajectory_to_msg(_traj1(dynamics))
    nan.control_points[5] = math.nan
    short = trajectory_to_msg(_traj1(dynamics))
    short.control_points = short.control_points[:-1]
    no_joints = trajectory_to_msg(_traj1(dynamics))
    no_joints.start_positions = no_joints.start_positions[:6]
    far = READY_JOINTS + np.r_[0, 0, 0.05, 0, 0, 0, 0]
    far_msg = trajectory_to_msg(_traj1(dynamics, start=far))
    for name, msg in [("NaN", nan), ("sizes", short), ("joints", no_joints), ("far", far_msg)]:
        assert not client.send(msg).accepted, name
        fake.offer()
    empty = ExecuteTrajectory.Goal(trajectory_file=str(tmp_path / "missing.json"))
    future = client.action.send_goal_async(empty)
    assert not client.answer(future, 5.0, "goal response").accepted
    # A valid goal from a file is accepted (then canceled).
    path = _traj1(dynamics).save(tmp_path / "traj1.json")
    future = client.action.send_goal_async(ExecuteTrajectory.Goal(trajectory_file=str(path)))
    handle = client.answer(future, 5.0, "goal response")
    assert handle.accepted
    for _ in range(5):
        assert fake.offer() is not None
    assert not client.send(good).accepted  # busy: one trajectory at a time
    client.answer(handle.cancel_goal_async(), 5.0, "cancel response")
    status, result = client.result(handle, 5.0, drive=fake.offer)
    assert status == GoalStatus.STATUS_CANCELED and "canceled" in result.message


@pytest.mark.timeout(30)
def test_joint_moves_are_checked_before_they_begin_and_can_be_canceled(controller, robot):
    """~/move_joints: a goal outside the joint limits, of the wrong size, or too fast is
    refused before anything moves; a valid one (joints named in another order) is accepted,
    commands torques while it runs, and is canceled on request."""
    client, fake = controller
    beyond = READY_JOINTS.copy()
    beyond[3] = robot.q_max[3]
    for positions, speed in ((beyond, 0.0), (READY_JOINTS[:6], 0.0), (READY_JOINTS, 5.0)):
        assert not client.send_move(positions, 5.0, speed).accepted
        fake.offer()
    names = list(robot.joint_names)[::-1]
    handle = client.send_move((READY_JOINTS + 0.05)[::-1], 5.0, joint_names=names)
    assert handle.accepted
    assert all(fake.offer() is not None for _ in range(5))
    client.answer(handle.cancel_goal_async(), 5.0, "cancel response")
    status, result = client.result(handle, 5.0, drive=fake.offer)
    assert status == GoalStatus.STATUS_CANCELED and "canceled" in result.message
    assert len(result.final_positions) == 7


def _hostile_files(traj: Trajectory, tmp_path: Path) -> dict[str, Path]:
    """Trajectory files from issue #10 that crashed (segfault, exit 1) or stalled the node."""
    good = traj.to_dict()
    contents = {
        "null": None,
        "list": [],
        "string": "x",
        "header only": {k: good[k] for k in ("format", "version")},
        "null degree": {**good, "degree": None},
        "empty spec": {**good, "spec": {}},
        "extra-key spec": {**good, "spec": {**good["spec"], "colour": "red"}},
        "dimension 3": {**good, "dimension": 3},
        "dimension 7": {**good, "dimension": 7},
    }
    files = {}
    for name, data in contents.items():
        files[name] = tmp_path / f"{name.replace(' ', '_')}.json"
        files[name].write_text(json.dumps(data))
    os.mkfifo(tmp_path / "fifo")
    files.update(fifo=tmp_path / "fifo", zero=Path("/dev/zero"), directory=tmp_path)
    return files


@pytest.mark.timeout(60)
def test_hostile_goals_are_rejected_and_the_node_serves_on(controller, dynamics, tmp_path):
    """Each goal is rejected within a bounded time, no command comes from it, and the node
    answers the next state: it neither died nor stalled (a FIFO blocked it for 30 s)."""
    client, fake = controller
    traj = _traj1(dynamics)
    goals = {
        name: ExecuteTrajectory.Goal(trajectory_file=str(path))
        for name, path in _hostile_files(traj, tmp_path).items()
    }
    shifted = trajectory_to_msg(traj)  # start joints right, the curve 0.3 m off the hand
    shifted.control_points = [c + 0.3 * (i % 6 == 0) for i, c in enumerate(shifted.control_points)]
    huge = trajectory_to_msg(traj)  # made the controller publish a NaN torque
    huge.control_points = [1e300] * len(huge.control_points)
    instant = trajectory_to_msg(traj)  # 1e-6 s: executed as a step, 319 mm error
    instant.segment_durations = [2.5e-7] * 4
    for name, msg in [("shifted", shifted), ("1e300", huge), ("1e-6 s", instant)]:
        goals[name] = ExecuteTrajectory.Goal(trajectory=msg)
    for name, goal in goals.items():
        t0 = time.monotonic()
        handle = client.answer(client.action.send_goal_async(goal), 5.0, f"response to {name}")
        assert not handle.accepted, name
        assert time.monotonic() - t0 < 2.0, name
        assert fake.offer() is not None, f"no answer after the {name} goal"
    # The nominal run is checked too (on a worker thread): too fast for the torque limits.
    assert not client.send(_fast_msg(dynamics)).accepted
    assert fake.offer() is not None
    # The node still executes a valid goal.
    handle = client.send(trajectory_to_msg(traj))
    assert handle.accepted
    for _ in range(5):
        assert fake.offer() is not None
    client.answer(handle.cancel_goal_async(), 5.0, "cancel response")
    status, _ = client.result(handle, 5.0, drive=fake.offer)
    assert status == GoalStatus.STATUS_CANCELED


def _fast_msg(dynamics):
    """0.3 m in 0.5 s: its nominal run needs more torque or speed than the Panda has."""
    pos, R = (np.asarray(o) for o in dynamics.ee_pose(READY_JOINTS))
    spec = TrajectorySpec(pos.ravel(), pos.ravel() + [0.1, 0.25, -0.15], 0.5, segments=2)
    spline = spec.spline()
    traj = Trajectory(spline, spline.min_cost(*spec.constraints(spline)), READY_JOINTS, R, spec)
    return trajectory_to_msg(traj)


@pytest.mark.timeout(60)
def test_tracking_error_aborts_into_the_hold(controller, dynamics):
    """An arm that does not follow (the fake sim stays put) aborts at 50 mm of error."""
    client, fake = controller
    handle = client.send(trajectory_to_msg(_traj1(dynamics)))
    assert handle.accepted
    status, result = client.result(handle, 30.0, drive=fake.offer)
    assert status == GoalStatus.STATUS_ABORTED
    assert "tracking error" in result.message and "max_tracking_error 50 mm" in result.message
    tau = fake.offer()
    assert np.allclose(tau, _hold_torque(dynamics, READY_JOINTS), atol=1e-9)


@pytest.mark.timeout(30)
def test_nan_state_holds_and_aborts(controller, dynamics):
    client, fake = controller
    handle = client.send(trajectory_to_msg(_traj1(dynamics)))
    assert handle.accepted
    for _ in range(10):
        tau = fake.offer()
        assert tau is not None and np.all(np.abs(tau) <= dynamics.robot.tau_max)
    bad = READY_JOINTS.copy()
    bad[2] = math.nan
    tau = fake.offer(q=bad)
    assert np.allclose(tau, _hold_torque(dynamics, READY_JOINTS), atol=1e-9)  # last valid q
    status, result = client.result(handle, 5.0, drive=fake.offer)
    assert status == GoalStatus.STATUS_ABORTED
    assert "NaN" in result.message and not result.success


@pytest.mark.timeout(30)
def test_stale_state_aborts(controller, dynamics):
    client, fake = controller
    handle = client.send(trajectory_to_msg(_traj1(dynamics)))
    assert handle.accepted
    for _ in range(10):
        assert fake.offer() is not None
    tau = fake.offer(gap_ns=6 * STEP_NS)  # 6 ms since the previous state > stale_timeout
    assert np.allclose(tau, _hold_torque(dynamics, READY_JOINTS), atol=1e-9)
    status, result = client.result(handle, 5.0, drive=fake.offer)
    assert status == GoalStatus.STATUS_ABORTED
    assert "stale" in result.message


@pytest.mark.timeout(60)
def test_a_stopped_controller_answers_its_running_goal(dynamics, log_dir):
    """SIGINT (bringup stopping the stack) mid-goal: the client gets the aborted result
    instead of waiting for ever."""
    with processes(_DOMAINS[3], log_dir, ("sens_controller.controller_node", [])) as procs:
        client = Client(_DOMAINS[3])
        try:
            client.wait_for_controller()
            fake = FakeSim(client)
            assert any(fake.offer() is not None for _ in range(5))
            handle = client.send(trajectory_to_msg(_traj1(dynamics)))
            assert handle.accepted
            result_future = handle.get_result_async()  # asked for before the stop, as clients do
            for _ in range(5):
                fake.offer()
            procs[0].send_signal(signal.SIGINT)
            response = client.answer(result_future, 10.0, "the result of the stopped goal")
            status, result = response.status, response.result
        finally:
            client.close()
    assert status == GoalStatus.STATUS_ABORTED
    assert "controller_node is shutting down" in result.message
