"""The campaign through the ROS 2 nodes: the same errors as in process, bags of live topics.

`sens-campaign --ros` starts its own stack (sim lockstep, controller, planner) as processes
in this test's domain, plans through the service, runs each payload through the controller's
action and records the live topics; every one of its runs must equal the in-process run of
the same trajectory and payload (MuJoCo + the controller core) to 1e-6 m. It runs with a
payload file of a box other than the paper's, so the planner's ellipsoid, the controller's
nominal and the draws must all be the file's for the runs to agree.
"""

import json

import numpy as np
import pytest
import yaml
from outside_reader import SAME_STATE_M, final_error
from rclpy.serialization import deserialize_message
from ros_harness import campaign, claim_domains, processes
from std_msgs.msg import Float64MultiArray

from sens_core.payload import PARAM_NAMES, UncertainPayload
from sens_core.payload_file import read_payload_file
from sens_core.robot import Robot
from sens_core.trajectory import Trajectory
from sens_experiments.cases import CASES
from sens_experiments.runs import simulate_run
from sens_ros.bag_reader import load_bag, read_run
from sens_ros.messages import effort_command_stamp

RUNS = 2


def test_ros_campaign_reproduces_the_in_process_runs(tmp_path, log_dir):
    (domain,) = claim_domains(1)
    nominal = UncertainPayload().nominal.copy()
    nominal[0] *= 1.5  # a heavier box, known to ±5 %
    named = lambda v: {n: float(x) for n, x in zip(PARAM_NAMES, v, strict=True)}  # noqa: E731
    box = tmp_path / "box.yaml"
    box.write_text(yaml.safe_dump({"payload": named(nominal), "delta": named(0.05 * abs(nominal))}))
    out = tmp_path / "campaign"
    campaign(
        domain,
        log_dir / "campaign.log",
        "--ros",
        "--payload-file",
        str(box),
        "--cases",
        "init_i",
        "--runs",
        str(RUNS),
        "--out",
        str(out),
    )

    summary = json.loads((out / "summary.json").read_text())
    assert summary["path"] == "ros" and not summary["interrupted"]
    (case,) = summary["cases"]
    traj = Trajectory.load(out / "init_i.traj.json")
    assert UncertainPayload.from_record(traj.info["payload"]).nominal.tolist() == nominal.tolist()
    samples = read_payload_file(box).sample(RUNS, np.random.default_rng(0))
    assert sorted(e["sample"] for e in case["errors"]) == list(range(RUNS))
    for e in case["errors"]:
        p = samples[e["sample"]]
        local = simulate_run(CASES["init_i"], traj, e["sample"], p, nominal=nominal)
        assert np.abs(np.subtract(e["position"], local.position_error)).max() <= 1e-6
        assert np.abs(np.subtract(e["velocity"], local.velocity_error)).max() <= 1e-6
        assert np.linalg.norm(e["position"]) > 1e-5  # a perturbed payload: a real error

    # The bags hold the live topics of exactly the run, with its metadata.
    bag = read_run(out / "init_i" / "run_001.mcap")
    assert bag["complete"] and bag["metadata"]["sample"] == "1"
    # The run starts at sim time 0, and an outside reader finds its final error there.
    assert bag["metadata"]["start_ns"] == "0"
    (error,) = [e["position"] for e in case["errors"] if e["sample"] == 1]
    assert np.abs(final_error(out / "init_i" / "run_001.mcap") - error).max() <= SAME_STATE_M
    assert np.allclose([float(x) for x in bag["metadata"]["payload"].split()], samples[1])
    topics = bag["topics"]
    ee = topics["/sens_controller/ee_state"]["data"]
    steps = round(traj.duration / 1e-3) + 1
    # One command per state; under load the sim re-offers a state that waited 100 ms and
    # the controller sends its command again, which the bag keeps (the same stamp label).
    recorded = load_bag(out / "init_i" / "run_001.mcap")
    (commands,) = [k for k, c in recorded.channels.items() if c.topic == "/effort_commands"]
    answered = [
        effort_command_stamp(deserialize_message(m.data, Float64MultiArray))
        for m in recorded.messages
        if m.channel_id == commands
    ]
    assert len(ee) == len(set(answered)) == steps and answered == sorted(answered)
    assert np.allclose(ee[:, 0], np.arange(steps) * 1e-3)
    states = topics["/joint_states"]
    assert states["stamp_ns"][0] == 0 and np.allclose(states["position"][0], traj.start_joints)
    assert np.all(np.diff(states["stamp_ns"]) >= 0)  # nothing of the previous run
    # Log time is sim time: a state's own stamp; for the controller's answers the stamp of
    # the latest state the recorder took, which is a step or so off the state answered (it
    # takes what waits topic by topic): within 100 ms of it, not wall time.
    assert np.array_equal(states["log_time_ns"], states["stamp_ns"])
    ee_log = topics["/sens_controller/ee_state"]["log_time_ns"]
    assert np.all(np.abs(ee_log - np.round(ee[:, 0] * 1e9)) <= 100_000_000)
    assert np.all(np.diff(ee_log) >= 0)
    assert ee_log[-1] <= states["stamp_ns"][-1]
    # ... and the robot for viewers: /tf of the recorded states at 100 Hz, the latched ones.
    tf = topics["/tf"]["messages"]
    assert len(tf) == (states["stamp_ns"][-1] - states["stamp_ns"][0]) // 10_000_000 + 1
    assert tf[0].transforms[0].header.stamp.sec == 0 and len(tf[0].transforms) == 7
    for topic in ("/robot_description", "/tf_static", "/sens_planner/plan_markers"):
        assert len(topics[topic]["messages"]) == 1


def test_ros_campaign_attaches_to_running_nodes(tmp_path, log_dir):
    """--attach: the nodes were started by someone else (the controller holding the arm,
    the sim stepping); the campaign reconfigures them and its run is the in-process one."""
    (domain,) = claim_domains(1)
    out = tmp_path / "attached"
    nodes = [
        ("panda_sim.sim_node", ["-p", "mode:=lockstep"]),
        ("sens_controller.controller_node", []),
        ("sens_planner.planner_node", []),
    ]
    with processes(domain, log_dir, *nodes):
        args = ["--attach", "--cases", "init", "--runs", "1", "--no-record", "--out", str(out)]
        campaign(domain, log_dir / "attached.log", "--ros", *args)
    (case,) = json.loads((out / "summary.json").read_text())["cases"]
    (e,) = case["errors"]
    traj = Trajectory.load(out / "init.traj.json")
    payload = UncertainPayload().sample(1, np.random.default_rng(0))[0]
    local = simulate_run(CASES["init"], traj, 0, payload)
    assert np.abs(np.subtract(e["position"], local.position_error)).max() <= 1e-6


def test_ros_campaign_plans_and_runs_with_friction_through_the_nodes(tmp_path, log_dir):
    """--ros --plant-friction --uncertain payload+friction --friction-compensation on the FR3:
    the sim node's joints carry the arm's friction (the stack's plant_friction), the service
    plans for the set (its `uncertain` field) and for the compensating law (the planner's
    friction_compensation), the controller compensates it (its friction_compensation), and
    every run equals the in-process run on the same plant with the same law."""
    (domain,) = claim_domains(1)
    out = tmp_path / "campaign"
    argv = ["--ros", "--robot", "fr3", "--plant-friction", "--uncertain", "payload+friction"]
    argv += ["--friction-compensation"]
    argv += ["--cases", "init", "--runs", str(RUNS), "--out", str(out), "--no-record"]
    campaign(domain, log_dir / "campaign.log", *argv)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["path"] == "ros" and summary["plant_friction"]
    assert summary["friction_compensation"]
    (case,) = summary["cases"]
    traj = Trajectory.load(out / "init.traj.json")
    # The service planned for the set and the law: its prediction is the in-process
    # planner's, and the plan says what the law compensates (the FR3's description entry).
    assert traj.info["expected_error"] == pytest.approx(case["predicted_position_error_mean"])
    friction = Robot("fr3").friction
    assert traj.planned_friction_compensation.tolist() == [*friction.coulomb, *friction.viscous]
    samples = UncertainPayload().sample(RUNS, np.random.default_rng(0))
    for e in case["errors"]:
        p = samples[e["sample"]]
        local = simulate_run(
            CASES["init"], traj, e["sample"], p, plant_friction=True,
            compensated=tuple(friction.vector),
        )  # fmt: skip
        assert np.abs(np.subtract(e["position"], local.position_error)).max() <= 1e-6
    assert case["position_error_mean"] < 1.2e-3  # uncompensated: 2.4 mm
    # on these draws (two: the payload's spread, not friction's bias, dominates now)
    assert abs(case["predicted_position_error_on_draws"] / case["position_error_mean"] - 1) <= 0.25
