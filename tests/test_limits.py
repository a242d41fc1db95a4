"""The validation layer (`sens_core.limits`) at every door it guards, without ROS processes.

Each case is an input from issue #10 that crashed a node, was accepted, or was refused with a
message that said nothing: it must now raise a ValueError naming the field, its value and
the allowed range.
"""

import json
import math
import os
from types import SimpleNamespace

import numpy as np
import pytest
from geometry_msgs.msg import Point, Vector3

from sens_core import limits
from sens_core.payload import NOMINAL, default_delta
from sens_core.plant import select_payload
from sens_core.robot import READY_JOINTS, Robot, robot_names
from sens_core.trajectory import MAX_FILE_BYTES, Trajectory, TrajectorySpec
from sens_msgs.srv import PlanTrajectory
from sens_ros.messages import (
    payload_from_msg,
    payload_to_msg,
    plan_request_kind,
    trajectory_from_msg,
    trajectory_to_msg,
)

START = np.array([0.307, 0.0, 0.487])  # about the EE at the ready pose
TARGET = [0.45, 0.30, 0.30]


@pytest.fixture(scope="module")
def traj1(dynamics):
    pos, R = dynamics.ee_pose(READY_JOINTS)
    spec = TrajectorySpec(np.asarray(pos).ravel(), TARGET)
    spline = spec.spline()
    coeffs = spline.min_cost(*spec.constraints(spline))
    return Trajectory(spline, coeffs, READY_JOINTS.copy(), np.asarray(R), spec)


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        (
            {"duration": 1e300},
            r"duration = 1e\+300 s is outside \(0.1, 60\] s",
        ),  # was OverflowError
        ({"duration": 1e6}, r"duration = 1e\+06 s is outside"),  # was MemoryError
        ({"duration": 1e-6}, r"duration = 1e-06 s is outside"),  # was planned and executed
        ({"duration": math.nan}, "duration = nan is not finite"),
        ({"duration": 0.3}, r"duration / segments = 0.075 s is outside \(0.1, 60\] s"),
        ({"target": [0.0, 0.0, 0.0]}, "inside the base column"),  # was "Eigenvalues did not..."
        ({"target": [0.5, 0.0, -0.1]}, "below the mounting plane"),
        ({"target": [0.4, math.nan, 0.3]}, r"target\[1\] = nan is not finite"),
        ({"segments": 0}, r"segments = 0 is outside \[1, 16\]"),
        ({"segments": 2.5}, "segments must be an integer"),
        ({"degree": 4}, r"degree = 4 is outside \[5, 15\]"),
        ({"degree": 1000}, r"degree = 1000 is outside"),
        ({"tbar_kind": "later"}, "tbar_kind = 'later' is not one of 'tf', 'tw'"),
        ({"tbar_kind": "tw", "t_w": None, "velocity": [0.3, 0, 0]}, "t_w must be a number"),
        ({"tbar_kind": "tw", "t_w": 3.0}, r"t_w = 3 s is outside \(0, 2.2\) s"),
        (
            {"tbar_kind": "tw", "t_w": 1.0, "velocity": [1e300, 0, 0]},  # was "Eigenvalues..."
            r"velocity\[0\] = 1e\+300 m/s is outside \[-1.7, 1.7\] m/s",
        ),
        ({"tbar_kind": "tw", "t_w": 1.0, "velocity": [1.3, 1.3, 0]}, r"\|velocity\| = 1.83848 m/s"),
        ({"final_orientation": [4.0, 0, 0]}, r"final_orientation angle = 4 rad is outside"),
    ],
)
def test_spec_refuses_fields_out_of_range(changes, words):
    with pytest.raises(limits.InvalidInput, match=words):
        TrajectorySpec(**{"start_position": START, "target": TARGET, **changes})


@pytest.mark.parametrize("name", robot_names())
def test_reach_is_the_arms_own(name):
    """The envelope comes from the arm's description entry, not from the default arm."""
    arm = Robot(name)
    edge = arm.shoulder_m + np.array([arm.reach_m - 1e-3, 0.0, 0.0])
    assert np.array_equal(limits.check_reach("target", edge, arm), edge)
    with pytest.raises(limits.InvalidInput, match=rf"outside the {name}'s reach envelope"):
        limits.check_reach("target", edge + [2e-3, 0.0, 0.0], arm)
    shorter = SimpleNamespace(name="short", shoulder_m=arm.shoulder_m, reach_m=0.5)
    with pytest.raises(limits.InvalidInput, match=r"0.854 m from the shoulder.*<= 0.5 m"):
        limits.check_reach("target", edge, shorter)


def test_ranges_print_their_ends():
    assert str(limits.DURATION_S) == "(0.1, 60] s" and str(limits.SEGMENTS) == "[1, 16]"
    assert limits.DURATION_S.contains(60.0) and not limits.DURATION_S.contains(0.1)


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("tbar_kind", 2, "tbar_kind = 2 is not one of 0, 1"),  # was planned as TBAR_FINAL
        ("tbar_kind", 255, "tbar_kind = 255"),
        ("t_w", math.nan, r"t_w\[0\] = nan is not finite"),  # unused with TBAR_FINAL: ignored
        ("velocity", Vector3(x=math.nan), r"velocity\[0\] = nan is not finite"),
        ("target", Point(x=math.inf, y=0.0, z=0.3), r"target\[0\] = inf is not finite"),
        ("start_joints", [0.0, math.nan], r"start_joints\[1\] = nan"),
        ("duration", 1e300, r"duration = 1e\+300 s is outside \(0.1, 60\] s"),
        ("time_budget", 1e9, r"time_budget = 1e\+09 s is outside \(0, 600\] s"),
        ("time_budget", -1.0, "time_budget = -1 s is outside"),
    ],
)
def test_plan_requests_are_checked_whole(field, value, words):
    request = PlanTrajectory.Request(target=Point(x=0.45, y=0.3, z=0.3), method="init")
    assert plan_request_kind(request) == "tf"
    setattr(request, field, value)
    with pytest.raises(limits.InvalidInput, match=words):
        plan_request_kind(request)


@pytest.mark.parametrize(
    ("index", "value", "words"),
    [
        (0, 1e300, r"payload m = 1e\+300 kg is outside \(0, 5\] kg"),  # was "Eigenvalues..."
        (0, 0.0, r"payload m = 0 kg is outside"),
        (2, -0.5, r"payload rcy = -0.5 m is outside \[-0.3, 0.3\] m"),
        (9, 1e300, r"payload Izz = 1e\+300 kg·m² is outside"),
        (4, math.nan, "payload values\\[4\\] = nan is not finite"),
    ],
)
def test_payload_values_are_bounded(index, value, words):
    msg = payload_to_msg(NOMINAL)
    msg.values[index] = value
    with pytest.raises(limits.InvalidInput, match=words):
        payload_from_msg(msg)
    values = NOMINAL.copy()
    values[index] = value
    with pytest.raises(limits.InvalidInput, match=words):
        select_payload(values)


def test_payload_delta_is_bounded():
    msg = payload_to_msg(NOMINAL)
    msg.delta[0] = 1e300  # was "Eigenvalues did not converge" from the planner
    with pytest.raises(limits.InvalidInput, match=r"payload delta m = 1e\+300 kg is outside"):
        payload_from_msg(msg)
    msg.delta[0] = -1.0
    with pytest.raises(limits.InvalidInput, match="payload delta m = -1 kg"):
        payload_from_msg(msg)
    assert np.array_equal(payload_from_msg(payload_to_msg(NOMINAL))[1], default_delta(NOMINAL))


def test_campaign_size_is_bounded_before_drawing():
    with pytest.raises(limits.InvalidInput, match=r"n_samples = 4.29497e\+09 is outside"):
        select_payload(NOMINAL, sample=3, n_samples=2**32 - 1)  # was a 320 GiB MemoryError
    assert select_payload(NOMINAL, sample=3, n_samples=30).shape == (10,)


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"segment_durations": [1e7] * 4}, r"segment_durations\[0\] = 1e\+07 s is outside"),
        ({"segment_durations": [1e-7] * 4}, r"segment_durations\[0\] = 1e-07 s is outside"),
        ({"segment_durations": [0.55] * 40}, r"number of segment_durations = 40 is outside"),
        ({"degree": 99}, r"degree = 99 is outside \[5, 15\]"),
        ({"dimension": 7}, "dimension = 7 is not one of 6"),
        ({"tbar_kind": 2}, "tbar_kind = 2 is not one of 0, 1"),
    ],
)
def test_messages_refuse_what_the_file_refuses(traj1, changes, words):
    msg = trajectory_to_msg(traj1)
    for key, value in changes.items():
        setattr(msg, key, value)
    with pytest.raises(limits.InvalidInput, match=words):
        trajectory_from_msg(msg)


def test_messages_refuse_huge_control_points_and_zero_quaternion(traj1):
    msg = trajectory_to_msg(traj1)
    msg.control_points[20] = 1e300  # the controller published a NaN torque
    with pytest.raises(limits.InvalidInput, match=r"control_points\[20\] = 1e\+300 m or rad"):
        trajectory_from_msg(msg)
    msg = trajectory_to_msg(traj1)
    msg.reference_orientation.x = msg.reference_orientation.y = 0.0
    msg.reference_orientation.z = msg.reference_orientation.w = 0.0
    with pytest.raises(limits.InvalidInput, match=r"unit quaternion: \|q\| = 0"):
        trajectory_from_msg(msg)


# ---- the trajectory file --------------------------------------------------------------------
def _file_cases(traj: Trajectory) -> list[tuple[object, str]]:
    good = traj.to_dict()
    header = {k: good[k] for k in ("format", "version")}

    def changed(**fields):
        return {**good, **fields}

    return [
        (None, "the file: None is not of type 'object'"),
        ([], r"the file: \[\] is not of type 'object'"),
        ("x", "the file: 'x' is not of type 'object'"),
        (header, "'degree' is a required property"),
        (changed(degree=None), "degree: None is not of type 'integer'"),
        (changed(spec={}), "spec: 'start_position' is a required property"),
        (changed(spec={**good["spec"], "colour": 1}), "spec: Additional properties"),
        (changed(dimension=3), "dimension = 3 is not one of 6"),
        (changed(dimension=7), "dimension = 7 is not one of 6"),
        (changed(control_points=[[1e300] * 6] * 32), r"control_points\[0\] = 1e\+300"),
        (changed(reference_orientation_xyzw=[0, 0, 0, 0]), r"unit quaternion: \|q\| = 0"),
        (changed(segment_durations=[1e7] * 4), r"segment_durations\[0\] = 1e\+07 s"),
        (changed(start_joints=[0.0] * 3), "start_joints: expected 7 values, got 3"),
        (changed(control_points=[[0.0] * 6] * 31), "control_points: expected 192 values"),
        (changed(control_points=[[0.0] * 6, [0.0]]), "control_points must be 192 numbers"),
        (changed(spec={**good["spec"], "duration": 2.0}), "spec.duration = 2 s is not the sum"),
        (changed(spec={**good["spec"], "tbar_kind": 7}), r"spec.tbar_kind: 7 is not one of"),
        (changed(integral_action="yes"), "integral_action: 'yes' is not of type 'boolean'"),
    ]


def test_file_reader_refuses_malformed_content(traj1):
    assert Trajectory.from_dict(json.loads(json.dumps(traj1.to_dict()))).spline.dim == 6
    for data, words in _file_cases(traj1):
        with pytest.raises(limits.InvalidInput, match=words):
            Trajectory.from_dict(data)


def test_file_reader_refuses_what_is_not_a_regular_file(traj1, tmp_path):
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)  # nobody writes: a blocking open would hang the controller
    for path in (fifo, "/dev/zero", tmp_path):
        with pytest.raises(limits.InvalidInput, match="not a regular file"):
            Trajectory.load(path)
    big = tmp_path / "big.json"
    big.write_text(" " * (MAX_FILE_BYTES + 1))
    with pytest.raises(limits.InvalidInput, match="larger than"):
        Trajectory.load(big)
    with pytest.raises(limits.InvalidInput, match="cannot read"):
        Trajectory.load(tmp_path / "missing.json")
    nested = tmp_path / "nested.json"
    nested.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(limits.InvalidInput):
        Trajectory.load(nested)
    good = traj1.save(tmp_path / "good.json")
    assert np.array_equal(Trajectory.load(good).coeffs, traj1.coeffs)


# ---- command lines: numbers of every option through limits.argument -------------------------
def _command_lines():
    from sens_bridge import fr3_sim
    from sens_bringup import bringup
    from sens_controller import execute
    from sens_experiments import campaign, identify, render
    from sens_ros import replay

    return {  # option -> (main, the arguments before it)
        "sens-execute --timeout": (execute.main, ["x.json"]),
        "sens-bringup --ready-timeout": (bringup.parse_args, []),
        "sens-bringup --stop-timeout": (bringup.parse_args, []),
        "sens-fr3-sim --slowdown": (fr3_sim.main, []),
        "sens-fr3-sim --sample": (fr3_sim.main, []),
        "sens-fr3-sim --n-samples": (fr3_sim.main, []),
        "sens-fr3-sim --seed": (fr3_sim.main, []),
        "sens-render --fps": (render.main, ["bags"]),
        "sens-render --speed": (render.main, ["bags"]),
        "sens-render --magnify": (render.main, ["bags"]),
        "sens-replay --rate": (replay.main, ["sens-replay", "x.mcap"]),
        "sens-replay --clock": (replay.main, ["sens-replay", "x.mcap"]),
        "sens-replay --delay": (replay.main, ["sens-replay", "x.mcap"]),
        "sens-replay --start-offset": (replay.main, ["sens-replay", "x.mcap"]),
        "sens-campaign --runs": (campaign.main, []),
        "sens-campaign --workers": (campaign.main, []),
        "sens-campaign --seed": (campaign.main, []),
        "sens-campaign --max-tilt": (campaign.main, []),
        "sens-campaign --random-targets": (campaign.main, []),
        "sens-execute --move-speed": (execute.main, ["x.json"]),
        "sens-identify --runs": (identify.main, ["--excite"]),
    }


BAD_NUMBERS = ["nan", "inf", "-1", "1e300", "0", "x"]
VALID = {  # the bad numbers that are good for these options
    **dict.fromkeys(["--seed", "--delay", "--start-offset", "--max-tilt"], {"0"}),
    "--sample": {"-1", "0"},
}


@pytest.mark.parametrize(
    "option, value",
    [
        (o, v)
        for o in sorted(_command_lines())
        for v in BAD_NUMBERS
        if v not in VALID.get(o.split()[1], set())
    ],
)
def test_command_lines_refuse_numbers_out_of_range(option, value, capsys, tmp_path, monkeypatch):
    """A usage error (exit 2) naming the option and its range, before any work starts."""
    monkeypatch.chdir(tmp_path)  # where an accepted command would write
    main, before = _command_lines()[option]
    flag = option.split()[1]
    with pytest.raises(SystemExit) as stop:
        main([*before, flag, value])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}" in err and ("is outside" in err or "is not" in err), err


def test_the_robot_protocol_and_the_excitation_refuse_what_does_not_go_together(capsys):
    """sens-campaign's robot path (--robot-ip) and excite case, sens-identify --excite: what
    does not go together is a usage error naming why, before any node or robot is touched."""
    from sens_experiments.config import ROBOT_PATH, parse
    from sens_experiments.identify import main as identify_main

    for argv, words in (
        (["--operator"], "--operator needs --robot-ip"),
        (["--robot-ip", "127.0.0.9", "--ros"], "not with --ros"),
        (["--robot-ip", "127.0.0.9", "--plant-friction"], "MuJoCo plant"),
        (["--attach"], "--attach needs --ros or --robot-ip"),
        (["--ros", "--cases", "init,excite"], "excite is planned here"),
    ):
        with pytest.raises(SystemExit):
            parse(argv)
        assert words in capsys.readouterr().err, argv
    config = parse(["--robot-ip", "127.0.0.9", "--attach", "--cases", "excite", "--operator"])
    assert (config.path, config.attach, config.operator) == (ROBOT_PATH, True, True)
    for argv, words in (
        (["--excite", "run.mcap"], "or --excite"),
        ([], "or --excite"),
        (["run.mcap", "--runs", "3"], "are --excite's"),
        (["run.mcap", "--robot-ip", "127.0.0.9"], "are --excite's"),
    ):
        with pytest.raises(SystemExit):
            identify_main(argv)
        assert words in capsys.readouterr().err, argv
