"""An FR3 over the real libfranka protocol: pylibfranka against franky-sim, real processes.

`sens-fr3-sim` (franky-sim with the nominal box in its hand, on a free loopback address
127.0.0.N, N >= 20, slowed 4x: the machine's two cores are shared), on their own ROS domain:

* `controller_node` owning the FR3 (`hardware:=fr3`, what sens-bringup starts): it holds the
  arm, `sens-execute` runs an INIT to success, a Panda trajectory is refused, and the
  simulator dying mid-run aborts the goal and ends the controller with libfranka's error;
* the older design, `franka_bridge_node` (backend fr3) with the controller over topics:
  killing the controller mid-run, the bridge stops the robot and exits 1 within its
  watchdog; killing the simulator, a fresh bridge exits 1 with libfranka's error.
* `sens-campaign --robot fr3 --franky-sim` runs and records a bag on the robot's clock in
  which an outside reader (`outside_reader`: rosbags, Pinocchio) finds the campaign's error.

And, offline, the FR3 backend's calls against a stand-in pylibfranka (the call order libfranka
requires: one command per read cycle, motion_finished at the end). Skipped only when
pylibfranka or franky-sim is not installed.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import types

import numpy as np
import pytest
import yaml

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy starts any DDS

from outside_reader import (  # noqa: E402
    SAME_STATE_M,
    ee_position,
    final_error,
    messages,
    sensplan,
    stamp_ns,
)
from ros_harness import (  # noqa: E402
    DISCOVERY_S,
    RELIABLE,
    Client,
    campaign,
    claim_domains,
    node_env,
    processes,
    stop,
)
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from sens_bridge.fr3_sim import start_franky_sim  # noqa: E402
from sens_bridge.franka_bridge import STOPPED, BridgeConfig, TorqueBridge  # noqa: E402
from sens_core.dynamics import Dynamics  # noqa: E402
from sens_core.payload import N_PARAMS, PARAM_NAMES, UncertainPayload  # noqa: E402
from sens_core.payload_file import read_payload_file  # noqa: E402
from sens_core.robot import Robot  # noqa: E402
from sens_core.trajectory import Trajectory, TrajectorySpec  # noqa: E402
from sens_plant.backends import FR3Backend  # noqa: E402
from sens_ros.messages import trajectory_to_msg  # noqa: E402

SLOWDOWN = 4.0  # wall ms per simulated ms
WATCHDOG_S = 0.5  # the bridge's command_timeout here (wall time: 125 robot cycles)
_DOMAINS = claim_domains(3)
# How far a controller row's log time (the latest state before it in publication order) may
# be from its own t: machine load, not a property. The controller's outbox thread publishes
# behind its loop when the machine is busy (2.4 s seen beside a full test suite). Bound
# loosely, it still tells robot time (seconds since the simulator started) from the epoch.
LAG_NS = 10_000_000_000


def _min_snap(robot: Robot, offset, duration: float, q0=None) -> Trajectory:
    """The minimum-snap reference from joints q0 (default the ready pose) to EE + offset (m)."""
    q0 = robot.ready_joints if q0 is None else np.asarray(q0, dtype=float)
    pos, R = (np.asarray(o) for o in Dynamics(robot).ee_pose(q0))
    spec = TrajectorySpec(pos.ravel(), pos.ravel() + np.asarray(offset), duration)
    spline = spec.spline()
    coeffs = spline.min_cost(*spec.constraints(spline))
    return Trajectory(spline, coeffs, q0, R, spec, robot=robot.name)


def _bridge_args(host: str) -> list[str]:
    return [
        *("-p", "robot:=fr3", "-p", "backend:=fr3", "-p", f"robot_ip:={host}"),
        *("-p", "enable_torque_control:=true", "-p", f"command_timeout:={WATCHDOG_S}"),
    ]


@pytest.fixture(scope="module")
def fr3_sim(tmp_path_factory):
    pytest.importorskip("pylibfranka", reason="pylibfranka (pip install pylibfranka) missing")
    pytest.importorskip("franky_sim", reason="franky-sim (pip install franky-sim) missing")
    log_dir = tmp_path_factory.mktemp("fr3")
    proc, host = start_franky_sim(log_dir, ["--slowdown", str(SLOWDOWN)])
    try:
        yield proc, host, log_dir
    finally:
        stop(proc)


def _current_joints(client: Client) -> np.ndarray:
    """The arm's joints now (a fresh subscription: the client's own queue lags behind)."""
    latest = []
    sub = client.node.create_subscription(
        JointState, "joint_states", lambda m: latest.append(np.array(m.position)), RELIABLE
    )
    client.spin_until(lambda: len(latest) > 5, 10.0, "a fresh joint state")
    client.node.destroy_subscription(sub)
    return latest[-1]


def _wait_for_the_hold(client: Client) -> None:
    """The controller holds the arm: it answers the bridge's states (a goal before its first
    state is refused, "no joint state received yet", and a new venv starts slowly)."""
    held = []
    sub = client.node.create_subscription(
        Float64MultiArray, "effort_commands", lambda m: held.append(m), RELIABLE
    )
    client.spin_until(lambda: len(held) > 5, DISCOVERY_S, "the controller's hold commands")
    client.node.destroy_subscription(sub)


def _execute(domain: int, path, *extra) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "sens_controller.execute", str(path), "--json", *extra]
    return subprocess.run(cmd, env=node_env(domain), capture_output=True, text=True, timeout=90)


def _controller_args(host: str) -> list[str]:
    """The controller owning the FR3 (`hardware`), as sens-bringup starts it. A slowed
    simulator's states come late by wall time; their stamps stay 1 ms apart."""
    return [
        *("-p", "robot:=fr3", "-p", "hardware:=fr3", "-p", f"robot_ip:={host}"),
        *("-p", "enable_torque_control:=true", "-p", f"command_timeout:={WATCHDOG_S}"),
        # robot time: beside a full suite the slowed simulator's states came 23 ms apart
        *("-p", "stale_timeout:=0.1"),
    ]


def test_fr3_in_the_controller_runs_refuses_a_panda_trajectory_and_ends_with_its_robot(fr3_sim):
    """The controller owns the FR3 (no bridge, no topic in the loop): it holds the arm and
    publishes its states and commands; sens-execute runs an INIT to success, and again after
    moving the arm back to its start (--move-to-start: the joint move); a Panda
    trajectory is refused; the simulator dying mid-run aborts the goal with libfranka's
    error, and the controller stops the robot and exits 1."""
    sim, host, log_dir = fr3_sim
    domain = _DOMAINS[0]
    fr3, panda = Robot("fr3"), Robot("panda")
    traj = _min_snap(fr3, (0.05, 0.10, -0.08), 1.5)
    panda_traj = _min_snap(panda, (0.05, 0.10, -0.08), 1.5)
    traj.save(log_dir / "fr3.traj.json")
    panda_traj.save(log_dir / "panda.traj.json")
    with processes(
        domain, log_dir, ("sens_controller.controller_node", _controller_args(host))
    ) as (ctl,):
        client = Client(domain, record_commands=False)
        try:
            client.wait_for_controller()
            _wait_for_the_hold(client)
            done = _execute(domain, log_dir / "fr3.traj.json")
            assert done.returncode == 0, done.stdout + done.stderr
            result = json.loads(done.stdout)
            assert result["success"] and result["status"] == "succeeded"
            # franky-sim's joint friction (~1 N·m) holds the arm off the target: mm, not µm
            assert 1e-5 < result["position_error_norm"] < 0.01
            # The states published while sens-execute ran (1.5 s of robot time: > 1000), as
            # fast as this process takes them: a loaded machine only delays them.
            client.spin_until(lambda: len(client.states) > 1000, 30.0, "the run's states")
            stamps = np.array([s[0] for s in client.states])
            # Robot time in 1 ms steps; a cycle the loop missed on this shared machine is a
            # 2 ms step (the run's own stale_timeout, 100 ms, bounds the gaps it accepts).
            steps = np.diff(stamps[10:])  # torque control's start takes a few cycles
            assert len(stamps) > 1000 and np.all(stamps % 1_000_000 == 0) and steps.min() > 0
            assert np.mean(steps > 1_000_000) < 0.1, np.unique(steps, return_counts=True)

            # The arm is where the run left it, not at the start: run again from the start
            # after the controller's slow, checked joint move, as a robot never reset does.
            assert not client.send(trajectory_to_msg(traj)).accepted  # not at its start
            again = _execute(domain, log_dir / "fr3.traj.json", "--move-to-start")
            assert again.returncode == 0, again.stdout + again.stderr
            assert "moved to the start: moved in" in again.stderr
            assert json.loads(again.stdout)["success"]

            refused = _execute(domain, log_dir / "panda.traj.json")
            assert refused.returncode == 2 and "planned for robot 'panda'" in refused.stderr
            handle = client.send(trajectory_to_msg(panda_traj))  # past sens-execute's check
            assert not handle.accepted

            # The simulator dies mid-run: the goal aborts with the robot's error.
            here = _current_joints(client)  # where the first run left the arm
            progress = []
            handle = client.send(
                trajectory_to_msg(_min_snap(fr3, (0.0, 0.0, 0.03), 5.0, here)),
                feedback=lambda m: progress.append(m.feedback.time_from_start),
            )
            assert handle.accepted
            client.spin_until(lambda: progress and progress[-1] > 0.3, 30.0, "the run to go on")
            sim.kill()
            sim.wait()
            _, ended = client.result(handle, 15.0)
            ctl.wait(timeout=15)
        finally:
            client.close()
    log = (log_dir / "controller_node.log").read_text()
    assert "planned for robot 'panda', this controller drives 'fr3'" in log
    # Whichever sees it first: the goal's own 1 s without states, or libfranka's timeout.
    assert not ended.success and "aborted" in ended.message
    assert "no joint state" in ended.message or "the robot stopped" in ended.message
    assert ctl.returncode == 1 and "libfranka" in log, log[-3000:]
    loop = json.loads(log.split("torque control loop: ")[-1].splitlines()[0])
    print(f"FR3 in the controller (franky-sim slowed {SLOWDOWN:g}x): {result['message']}; {loop}")
    assert loop["steps"] > 1000 and loop["held_steps"] == 0  # every state got its command


def test_fr3_behind_the_bridge_runs_and_the_bridge_stops_it_when_its_controller_dies(tmp_path):
    """The older design (sens-bringup --split): franka_bridge_node owns the FR3 and relays
    it over topics; killing the controller mid-run, the bridge's watchdog stops the robot
    and the bridge exits 1; a dead simulator ends a fresh bridge with libfranka's error."""
    pytest.importorskip("pylibfranka", reason="pylibfranka (pip install pylibfranka) missing")
    pytest.importorskip("franky_sim", reason="franky-sim (pip install franky-sim) missing")
    sim, host = start_franky_sim(tmp_path, ["--slowdown", str(SLOWDOWN)])
    domain, fr3 = _DOMAINS[1], Robot("fr3")
    controller = ["-p", "robot:=fr3", "-p", "stale_timeout:=0.02"]
    try:
        with processes(
            domain,
            tmp_path,
            ("sens_bridge.franka_bridge_node", _bridge_args(host)),
            ("sens_controller.controller_node", controller),
        ) as (bridge, ctl):
            client = Client(domain, record_commands=False)
            try:
                client.wait_for_controller()
                _wait_for_the_hold(client)
                here = _current_joints(client)
                handle = client.send(trajectory_to_msg(_min_snap(fr3, (0, 0, 0.03), 5.0, here)))
                assert handle.accepted
                n = len(client.states)  # 300 states of the run itself (not of the hold before)
                client.spin_until(lambda: len(client.states) > n + 300, 30.0, "the run to go on")
                ctl.kill()
                killed = time.monotonic()
                bridge.wait(timeout=10)
                exited = time.monotonic() - killed
            finally:
                client.close()
        log = (tmp_path / "franka_bridge_node.log").read_text()
        assert bridge.returncode == 1 and "no valid torque command" in log
        assert "robot stopped" in log
        assert exited < WATCHDOG_S + 2.0, exited  # the watchdog, then the process's exit
        loop = json.loads(log.split("torque control loop: ")[-1].splitlines()[0])
        assert loop["steps"] > 300 and loop["period_p50_ms"] < 20 * SLOWDOWN

        with processes(
            domain, tmp_path, ("sens_bridge.franka_bridge_node", _bridge_args(host))
        ) as (bridge,):
            client = Client(domain, record_commands=False)
            try:
                client.spin_until(lambda: len(client.states) > 10, DISCOVERY_S, "the states")
            finally:
                client.close()
            sim.kill()
            sim.wait()
            bridge.wait(timeout=15)  # libfranka gives up after ~1 s without the robot's packets
        log = (tmp_path / "franka_bridge_node.log").read_text()
        assert bridge.returncode == 1 and "libfranka" in log, log
    finally:
        stop(sim)


# ---- offline: the backend's libfranka calls ----------------------------------------------------
def _stand_in_pylibfranka(monkeypatch):
    """A `pylibfranka` module with the calls the bindings have, recording them."""
    log = []

    class State:
        def __init__(self, ms):
            self.q, self.dq, self.tau_J = [0.1] * 7, [0.0] * 7, [1.0] * 7
            self.time = types.SimpleNamespace(to_sec=lambda: ms / 1e3)

    class Torques:
        def __init__(self, tau):
            self.tau, self.motion_finished = list(tau), False

    class Control:
        ms = 10

        def readOnce(self):
            log.append(("readOnce",))
            Control.ms += 1
            return State(Control.ms), None

        def writeOnce(self, command):
            log.append(("writeOnce", command.tau, command.motion_finished))

    class Robot:
        def __init__(self, ip, realtime):
            log.append(("Robot", ip, realtime))

        def read_once(self):
            log.append(("read_once",))
            return State(5)

        def set_load(self, mass, com, inertia):
            log.append(("set_load", mass))

        def start_torque_control(self):
            log.append(("start_torque_control",))
            return Control()

    module = types.ModuleType("pylibfranka")
    module.Robot, module.Torques = Robot, Torques
    module.RealtimeConfig = types.SimpleNamespace(kIgnore="kIgnore")
    monkeypatch.setitem(sys.modules, "pylibfranka", module)
    return log


@pytest.mark.timeout(400)
def test_sens_campaign_runs_on_franky_sim(tmp_path, log_dir):
    """`sens-campaign --robot fr3 --franky-sim`: Traj1's INIT planned here, run through the
    controller and the bridge on a franky-sim with the drawn payload in its hand, recorded;
    summary, report and bag say so. franky-sim has friction our model has not: the error is
    millimetres (2.4 mm on average in the bench), not the MuJoCo sim's 0.6. With a payload
    file (a box 10 % heavier): planned for it, drawn in it, and the controller's p_c is its
    nominal (or the controller would refuse the plan)."""
    pytest.importorskip("pylibfranka", reason="pylibfranka (pip install pylibfranka) missing")
    pytest.importorskip("franky_sim", reason="franky-sim (pip install franky-sim) missing")
    out = tmp_path / "campaign"
    nominal = UncertainPayload().nominal * np.r_[1.1, np.ones(N_PARAMS - 1)]
    box = tmp_path / "box.yaml"
    box.write_text(
        yaml.safe_dump({"payload": dict(zip(PARAM_NAMES, nominal.tolist(), strict=True))})
    )
    args = ["--robot", "fr3", "--franky-sim", "--cases", "init", "--runs", "1", "--out", str(out)]
    args += ["--sim-priority", "40"]  # the simulator under SCHED_FIFO where permitted
    campaign(_DOMAINS[2], log_dir / "campaign.log", *args, "--payload-file", str(box), timeout=360)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["path"] == "franky-sim" and summary["failed"] == []
    (case,) = summary["cases"]
    assert case["case"] == "init" and case["runs"] == 1
    assert 1e-4 < case["position_error_mean"] < 10e-3  # friction: not the prediction, but near
    assert all(0.0 <= f <= 1.0 for f in case["tube_coverage_xyz"])
    assert "| init |" in (out / "report.md").read_text()
    (sim_log,) = out.glob("fr3_sim_*.log")
    assert re.search(r"SCHED_FIFO 40 scheduling|no real-time scheduling", sim_log.read_text())
    bag = out / "init" / "run_000.mcap"
    meta = sensplan(bag)
    assert meta["robot"] == "fr3" and meta["path"] == "franky-sim"
    traj = Trajectory.load(out / "init.traj.json")
    assert traj.planned_nominal.tolist() == nominal.tolist()
    drawn = np.array(meta["payload"].split(), float)
    assert np.allclose(drawn, read_payload_file(box, "fr3").sample(1, np.random.default_rng(0))[0])
    # One clock for every topic, franky-sim's robot time (each simulator starts near 0), not
    # the epoch: states logged at their stamps, the rest at the latest state's the recorder
    # took (the controller's rows may come a few steps before or after the states they
    # answer, stamped start + t), the robot for viewers at the first state's.
    msgs = messages(bag)
    states = msgs["/joint_states"]
    stamps = np.array([stamp_ns(m.header) for _, m in states])
    start = int(meta["start_ns"])
    assert np.array_equal([log for log, _ in states], stamps) and np.all(np.diff(stamps) > 0)
    assert stamps[0] < start < stamps[-1] < 600e9
    for topic, logged in msgs.items():
        times = np.array([log for log, _ in logged])
        assert stamps[0] - LAG_NS <= times.min() and times.max() <= stamps[-1], topic
    for topic in ("/sens_controller/reference", "/sens_controller/ee_state"):
        lag = [log - start - round(m.data[0] * 1e9) for log, m in msgs[topic]]
        assert max(map(abs, lag)) <= LAG_NS, topic
    # EE rows are the FK of the states stamped start + t, all along the run.
    fk = ee_position(msgs["/robot_description"][0][1].data, meta["ee_frame"])
    by_stamp = {stamp_ns(m.header): m for _, m in states}
    rows = [m.data for _, m in msgs["/sens_controller/ee_state"]]
    worst = max(np.abs(fk(by_stamp[start + round(r[0] * 1e9)]) - r[1:4]).max() for r in rows)
    assert worst <= SAME_STATE_M
    # So an outside reader finds the campaign's own final error from the bag alone.
    (error,) = case["errors"]
    outside = final_error(bag)
    print(
        f"franky-sim final error: outside reader {np.linalg.norm(outside) * 1e3:.6f} mm, "
        f"campaign {np.linalg.norm(error['position']) * 1e3:.6f} mm, "
        f"largest difference {np.abs(outside - error['position']).max():.2g} m; "
        f"EE rows vs FK at start + t: {worst:.2g} m over {len(rows)} rows"
    )
    assert np.abs(outside - error["position"]).max() <= SAME_STATE_M
    bad = [sys.executable, "-m", "sens_experiments.campaign", "--franky-sim"]  # the Panda
    refused = subprocess.run(bad, env=node_env(_DOMAINS[2]), capture_output=True, text=True)
    assert refused.returncode == 2 and "--franky-sim needs --robot fr3" in refused.stderr
    refused = subprocess.run(
        [*bad[:-1], "--sim-priority", "40"],
        env=node_env(_DOMAINS[2]),
        capture_output=True,
        text=True,
    )
    assert refused.returncode == 2 and "--sim-priority is for --franky-sim" in refused.stderr


@pytest.mark.timeout(300)
def test_sens_campaign_runs_the_real_robot_protocol_on_one_franky_sim(tmp_path, log_dir):
    """`sens-campaign --robot fr3 --robot-ip HOST`: the paper's real-robot protocol on one
    franky-sim that is never restarted (as a lab runs a real arm). One controller owns it for
    the whole campaign; each run starts from a checked joint move back to its start joints,
    and is recorded. The box does not change: the runs are the same experiment, and land
    within a few tenths of a millimetre of each other."""
    pytest.importorskip("pylibfranka", reason="pylibfranka (pip install pylibfranka) missing")
    pytest.importorskip("franky_sim", reason="franky-sim (pip install franky-sim) missing")
    out = tmp_path / "campaign"
    # the simulator under SCHED_FIFO where permitted, as a robot's own controller runs (at
    # normal priority beside a full suite one of its reads took 63 ms: the watchdog stopped it)
    sim, host = start_franky_sim(log_dir, ["--priority", "40"])
    try:
        args = ["--robot", "fr3", "--robot-ip", host, "--cases", "init", "--runs", "2"]
        campaign(_DOMAINS[1], log_dir / "campaign.log", *args, "--out", str(out), timeout=240)
        assert sim.poll() is None  # the one simulator served every run
    finally:
        stop(sim)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["path"] == "robot" and summary["failed"] == []
    (case,) = summary["cases"]
    assert case["runs"] == 2
    errors = np.array([r["position"] for r in case["errors"]])
    assert np.all(np.linalg.norm(errors, axis=1) < 10e-3)
    assert np.ptp(errors, axis=0).max() < 0.5e-3, errors  # one box, one experiment
    assert len(list((out / "init").glob("run_*.mcap"))) == 2
    log = (out / "controller.log").read_text()
    assert log.count("goal done: moved in") == 2  # each run began with its joint move


def test_fr3_backend_sends_one_command_per_cycle(monkeypatch):
    log = _stand_in_pylibfranka(monkeypatch)
    fr3 = Robot("fr3")
    backend = FR3Backend("127.0.0.20")
    bridge = TorqueBridge(backend, BridgeConfig(enable_torque_control=True), Dynamics(fr3))
    bridge.start()
    bridge.read()
    bridge.command(np.ones(7), 0.0)  # starts torque control; no cycle read yet: kept
    bridge.read()  # cycle 1
    bridge.command(np.ones(7), 0.001)  # its answer
    bridge.read()  # cycle 2: nothing came for it ...
    bridge.read()  # ... so the last command went out again before cycle 3 was read
    bridge.stop()
    sent = np.ones(7) - np.asarray(bridge.gravity(np.full(7, 0.1))).ravel()
    calls = [c[0] for c in log]
    assert calls == [
        "Robot",
        "read_once",  # the stale first state
        "set_load",
        "read_once",
        "start_torque_control",
        "readOnce",
        "writeOnce",  # the answer to cycle 1
        "readOnce",
        "writeOnce",  # held for cycle 2
        "readOnce",
        "writeOnce",  # the bridge's zero torque for cycle 3
        "readOnce",
        "writeOnce",  # zero, motion_finished
    ]
    writes = [c for c in log if c[0] == "writeOnce"]
    np.testing.assert_allclose(writes[0][1], sent, atol=1e-12)
    np.testing.assert_allclose(writes[1][1], sent, atol=1e-12)
    assert writes[2][1] == [0.0] * 7 and not writes[2][2]
    assert writes[3][1] == [0.0] * 7 and writes[3][2]
    assert backend.late == 1 and backend.cycles == 3


def test_fr3_backend_stops_without_waiting_after_a_loop_error(monkeypatch):
    """libfranka's loop raised (a reflex, the link): it has ended, and stopping must not read
    again. A read then waits for a cycle that never comes, GIL held: the node hung."""
    log = _stand_in_pylibfranka(monkeypatch)
    backend = FR3Backend("127.0.0.20")
    bridge = TorqueBridge(backend, BridgeConfig(enable_torque_control=True), Dynamics(Robot("fr3")))
    bridge.start()
    bridge.read()
    bridge.command(np.ones(7), 0.0)
    bridge.read()
    bridge.command(np.ones(7), 0.001)

    def broken():
        log.append(("readOnce",))
        raise RuntimeError("libfranka: communication_constraints_violation")

    backend._control.readOnce = broken
    with pytest.raises(RuntimeError, match="communication"):
        bridge.read()
    before = len(log)
    bridge.stop()
    assert log[before:] == [] and bridge.status == STOPPED


# ---- the robot travels with the trajectory -------------------------------------------------------
def test_the_robot_is_in_files_messages_and_bags(tmp_path):
    from sens_core.limits import InvalidInput
    from sens_ros.messages import trajectory_from_msg
    from sens_ros.recording import run_metadata

    fr3 = Robot("fr3")
    traj = _min_snap(fr3, (0.05, 0.10, -0.08), 1.5)
    msg = trajectory_to_msg(traj)
    assert msg.robot == "fr3" and msg.header.frame_id == "fr3_link0"
    assert msg.ee_frame == "fr3_hand_tcp" and msg.joint_names[0] == "fr3_joint1"
    assert trajectory_from_msg(msg).robot == "fr3"
    msg.robot = "ur5"
    with pytest.raises(InvalidInput, match="robot = 'ur5' is not one of"):
        trajectory_from_msg(msg)
    path = traj.save(tmp_path / "fr3.json")
    assert Trajectory.load(path).robot == "fr3"
    data = json.loads(path.read_text())
    del data["robot"]  # a file from before the field: the Panda's
    assert Trajectory.from_dict(data).robot == "panda"
    with pytest.raises(InvalidInput, match="robot"):
        Trajectory.from_dict({**data, "robot": "ur5"})
    meta = run_metadata(
        "init",
        [0.4, 0.2, 0.3],
        1.5,
        np.r_[2.0, np.zeros(3), 0.01, 0, 0, 0.01, 0, 0.01],
        robot="fr3",
    )
    assert meta["robot"] == "fr3" and meta["urdf"].endswith("description/fr3.urdf")
    assert meta["ee_frame"] == "fr3_hand_tcp"
