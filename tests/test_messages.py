"""sens_ros.messages: Trajectory <-> BezierTrajectory, payload <-> PayloadParameters."""

import math
from dataclasses import replace

import numpy as np
import pytest

from sens_core.payload import NOMINAL, UncertainPayload, default_delta
from sens_core.robot import READY_JOINTS
from sens_core.trajectory import TBAR_WAYPOINT, Trajectory, TrajectorySpec
from sens_msgs.msg import BezierTrajectory
from sens_ros.messages import (
    payload_from_msg,
    payload_to_msg,
    trajectory_from_msg,
    trajectory_to_msg,
)


def _trajectory(dynamics, **spec_kwargs) -> Trajectory:
    pos, R = (np.asarray(o) for o in dynamics.ee_pose(READY_JOINTS))
    spec = TrajectorySpec(pos.ravel(), pos.ravel() + [0.1, 0.25, -0.15], **spec_kwargs)
    spline = spec.spline()
    return Trajectory(spline, spline.min_cost(*spec.constraints(spline)), READY_JOINTS, R, spec)


@pytest.fixture(scope="module")
def traj1(dynamics):
    return _trajectory(dynamics)


@pytest.fixture(scope="module")
def traj3(dynamics):
    return _trajectory(dynamics, tbar_kind=TBAR_WAYPOINT, t_w=1.4, velocity=[0.2, 0.0, 0.1])


@pytest.mark.parametrize("name", ["traj1", "traj3"])
def test_round_trip(request, name):
    traj = request.getfixturevalue(name)
    msg = trajectory_to_msg(traj)
    assert msg.header.frame_id == "panda_link0" and msg.ee_frame == "panda_hand_tcp"
    assert len(msg.control_points) == traj.coeffs.size and msg.dimension == 6
    back = trajectory_from_msg(msg)
    assert np.array_equal(back.coeffs, traj.coeffs)
    assert back.spline == traj.spline
    assert np.array_equal(back.start_joints, traj.start_joints)
    assert np.abs(back.reference_orientation - traj.reference_orientation).max() < 1e-15
    t = np.linspace(0, traj.duration + 0.5, 57)
    assert np.array_equal(back.sample(t), traj.sample(t))
    # The spec is rebuilt from the curve: same boundary conditions, so the same INIT.
    spec, orig = back.spec, traj.spec
    assert (spec.tbar_kind, spec.segments, spec.degree) == (orig.tbar_kind, 4, 7)
    assert spec.duration == pytest.approx(orig.duration, abs=1e-12)
    assert np.allclose(spec.start_position, orig.start_position, atol=1e-12)
    assert np.allclose(spec.target, orig.target, atol=1e-12)
    if orig.tbar_kind == TBAR_WAYPOINT:
        assert spec.t_w == orig.t_w and np.allclose(spec.velocity, orig.velocity, atol=1e-12)
    M, b = spec.constraints(back.spline)
    assert np.abs(M @ traj.coeffs - b).max() < 1e-9


def test_joint_order_follows_the_names(traj1):
    msg = trajectory_to_msg(traj1)
    msg.joint_names = list(reversed(msg.joint_names))
    msg.start_positions = list(reversed(msg.start_positions))
    assert np.array_equal(trajectory_from_msg(msg).start_joints, READY_JOINTS)


def _broken(traj, **changes) -> BezierTrajectory:
    msg = trajectory_to_msg(traj)
    for key, value in changes.items():
        setattr(msg, key, value)
    return msg


@pytest.mark.parametrize(
    "changes, words",
    [
        ({"segment_durations": [], "control_points": []}, "empty"),
        ({"dimension": 3}, "dimension"),
        ({"degree": 4}, "degree"),
        ({"segment_durations": [0.55, 0.55, 0.55, -0.55]}, r"outside \(0.1, 60\] s"),
        ({"segment_durations": [0.55, 0.55, math.nan, 0.55]}, "finite"),
        ({"control_points": [0.0] * 191}, "192"),
        ({"start_positions": [0.0] * 6}, "7 values"),
        ({"start_positions": [math.nan] * 7}, "finite"),
        ({"joint_names": ["a"] * 7}, "joint_names"),
        ({"tbar_kind": 7}, "tbar_kind"),
        ({"tbar": 1.0}, "TBAR_FINAL"),
        ({"tbar_kind": 1, "tbar": 2.2}, "TBAR_WAYPOINT"),
        ({"ee_frame": "panda_link8"}, "EE frame"),
    ],
)
def test_invalid_messages_are_refused(traj1, changes, words):
    with pytest.raises(ValueError, match=words):
        trajectory_from_msg(_broken(traj1, **changes))


def test_nan_control_point_and_bad_quaternion_are_refused(traj1):
    msg = trajectory_to_msg(traj1)
    msg.control_points[17] = math.nan
    with pytest.raises(ValueError, match="finite"):
        trajectory_from_msg(msg)
    msg = trajectory_to_msg(traj1)
    msg.reference_orientation.w = 2.0
    with pytest.raises(ValueError, match="unit quaternion"):
        trajectory_from_msg(msg)


def test_a_trajectory_message_carries_the_nominal_payload_it_was_planned_for(traj1):
    traj = replace(traj1, info={})
    assert len(trajectory_to_msg(traj).payload_nominal) == 0  # not stated
    assert trajectory_from_msg(trajectory_to_msg(traj)).planned_nominal is None
    heavier = NOMINAL * np.r_[1.5, [1] * 9]
    traj.info["payload"] = UncertainPayload(heavier).to_record()
    msg = trajectory_to_msg(traj)
    assert np.array_equal(trajectory_from_msg(msg).planned_nominal, heavier)
    for bad, reason in (([1.0] * 9, "10"), ([math.nan, *heavier[1:]], "finite")):
        msg.payload_nominal = bad
        with pytest.raises(ValueError, match=reason):
            trajectory_from_msg(msg)


def test_a_trajectory_message_carries_the_friction_its_law_compensates(traj1):
    traj = replace(traj1, info={})
    msg = trajectory_to_msg(traj)
    assert list(msg.friction_compensation) == [0.0] * 14  # none, filled
    assert trajectory_from_msg(msg).planned_friction_compensation is None
    msg.friction_compensation = []  # a sender that leaves it empty: none either
    assert trajectory_from_msg(msg).planned_friction_compensation is None
    compensated = np.linspace(0.1, 1.4, 14)
    traj.info["friction_compensation"] = compensated.tolist()
    msg = trajectory_to_msg(traj)
    assert np.array_equal(trajectory_from_msg(msg).planned_friction_compensation, compensated)
    for bad, reason in (([1.0] * 13, "14"), ([-1.0] * 14, ">= 0|0"), ([math.inf] * 14, "finite")):
        msg.friction_compensation = bad
        with pytest.raises(ValueError, match=f"friction_compensation.*({reason})"):
            trajectory_from_msg(msg)


def test_payload_round_trip():
    msg = payload_to_msg(NOMINAL)
    values, delta = payload_from_msg(msg)
    assert np.array_equal(values, NOMINAL) and np.array_equal(delta, default_delta(NOMINAL))
    msg.delta[0] = -1.0
    with pytest.raises(ValueError, match="delta"):
        payload_from_msg(msg)
    with pytest.raises(ValueError, match="10 values"):
        payload_to_msg(NOMINAL[:9])
