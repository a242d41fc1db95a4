"""Conversions between the planner's types and the sens_msgs interfaces (no node, no rclpy).

`BezierTrajectory` carries the curve itself: degree, segment durations and the control points
row-major (segment, point, dim), i.e. `traj.spline.control_points(traj.coeffs)`, plus the
start joints, the reference orientation R_ref (quaternion) and t̄. `trajectory_from_msg`
rebuilds a `TrajectorySpec` from the curve: start = r_d(0), target = r_d(t̄), velocity =
ṙ_d(t_w) (waypoint kind), duration, segments, degree. A final orientation fixed by the
original spec is not in the message: the rebuilt spec leaves it free. The planning method is
not in the message either: the rebuilt trajectory's `method` is "message".
"""

from __future__ import annotations

import array
from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

from sens_core import limits
from sens_core.bezier import PiecewiseBezier
from sens_core.control_law import TASK_DIM
from sens_core.payload import default_delta
from sens_core.robot import DEFAULT_ROBOT, NS_PER_S, robot_names, shared_robot
from sens_core.trajectory import TBAR_FINAL, TBAR_WAYPOINT, Trajectory, TrajectorySpec
from sens_msgs.msg import BezierTrajectory, PayloadParameters, Tube

_TBAR_TO_MSG = {
    TBAR_FINAL: BezierTrajectory.TBAR_FINAL,
    TBAR_WAYPOINT: BezierTrajectory.TBAR_WAYPOINT,
}
TBAR_FROM_MSG = {v: k for k, v in _TBAR_TO_MSG.items()}  # the defined tbar_kind values
_TIME_TOL_S = 1e-6  # t̄ of a TBAR_FINAL message must equal t_f to this


def trajectory_to_msg(traj: Trajectory, stamp=None) -> BezierTrajectory:
    """The trajectory as a BezierTrajectory (its robot's base and EE frames, e.g. panda_link0,
    panda_hand_tcp)."""
    robot = shared_robot(traj.robot)
    msg = BezierTrajectory()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = robot.base_frame
    msg.robot = robot.name
    msg.ee_frame = robot.ee_frame
    msg.joint_names = list(robot.joint_names)
    msg.start_positions = [float(x) for x in np.asarray(traj.start_joints).reshape(-1)]
    x, y, z, w = pin.Quaternion(np.asarray(traj.reference_orientation, float)).coeffs()
    msg.reference_orientation.x, msg.reference_orientation.y = float(x), float(y)
    msg.reference_orientation.z, msg.reference_orientation.w = float(z), float(w)
    msg.dimension = traj.spline.dim
    msg.degree = traj.spline.degree
    msg.segment_durations = [float(T) for T in traj.spline.durations]
    msg.control_points = traj.spline.control_points(traj.coeffs).reshape(-1).tolist()
    msg.tbar_kind = _TBAR_TO_MSG[traj.spec.tbar_kind]
    msg.tbar = float(traj.spec.tbar)
    msg.integral_action = bool(traj.integral)
    nominal = traj.planned_nominal
    msg.payload_nominal = [] if nominal is None else nominal.tolist()
    compensated = traj.planned_friction_compensation
    none = np.zeros(2 * robot.nq)  # the paper's law (filled: see BezierTrajectory.msg)
    msg.friction_compensation = (none if compensated is None else compensated).tolist()
    return msg


def trajectory_from_msg(
    msg: BezierTrajectory, joint_names: Sequence[str] | None = None
) -> Trajectory:
    """The Trajectory a BezierTrajectory describes, for the robot it names (empty: the Panda);
    ValueError saying what is wrong otherwise. Whether that robot is the one at hand is the
    executor's check (`TorqueController.check_start`).

    Start joints are returned in the order of `joint_names` (default the robot's); an empty
    `joint_names` in the message means that order already.
    """
    known = {name: name for name in robot_names()}
    arm = shared_robot(limits.check_choice("robot", msg.robot or DEFAULT_ROBOT, known))
    names = tuple(joint_names) if joint_names is not None else arm.joint_names
    if msg.header.frame_id not in ("", arm.base_frame):
        raise ValueError(
            f"trajectory frame must be {arm.base_frame!r}, got {msg.header.frame_id!r}"
        )
    if msg.ee_frame not in ("", arm.ee_frame):
        raise ValueError(f"trajectory EE frame must be {arm.ee_frame!r}, got {msg.ee_frame!r}")
    if len(msg.segment_durations) == 0 or len(msg.control_points) == 0:
        raise ValueError("trajectory is empty (no segments or no control points)")
    dimension = limits.check_choice("dimension", msg.dimension, {TASK_DIM: TASK_DIM})
    durations = limits.check_segment_durations("segment_durations", msg.segment_durations)
    degree = limits.check_integer("degree", msg.degree, limits.DEGREE)
    spline = PiecewiseBezier(degree, durations, dimension)
    coeffs = limits.check_vector(
        "control_points", msg.control_points, spline.n_coeffs, limits.CONTROL_POINT
    )

    start = limits.check_vector("start_positions", msg.start_positions, len(names))
    if len(msg.joint_names):
        if sorted(msg.joint_names) != sorted(names):
            raise ValueError(f"joint_names must be {list(names)}, got {list(msg.joint_names)}")
        order = [list(msg.joint_names).index(n) for n in names]
        start = start[order]

    o = msg.reference_orientation
    quat = limits.check_unit_quaternion("reference_orientation", [o.x, o.y, o.z, o.w])
    R_ref = pin.Quaternion(quat).toRotationMatrix()

    kind = limits.check_choice("tbar_kind", msg.tbar_kind, TBAR_FROM_MSG)
    tf = spline.t_final
    tbar = limits.check_vector("tbar", [msg.tbar], 1)[0]
    if kind == TBAR_FINAL and abs(tbar - tf) > _TIME_TOL_S:
        raise ValueError(f"tbar ({tbar} s) of a TBAR_FINAL trajectory must be its duration {tf} s")
    tbar = tf if kind == TBAR_FINAL else tbar
    if kind == TBAR_WAYPOINT and not 0.0 < tbar < tf:
        raise ValueError(f"tbar ({tbar} s) of a TBAR_WAYPOINT trajectory must lie in (0, {tf}) s")

    sample = np.hstack([spline.evaluate(coeffs, [0.0, tbar], k) for k in range(2)])
    spec = TrajectorySpec(
        start_position=sample[0, :3],
        target=sample[1, :3],
        duration=tf,
        tbar_kind=kind,
        t_w=None if kind == TBAR_FINAL else float(tbar),
        velocity=None if kind == TBAR_FINAL else sample[1, TASK_DIM : TASK_DIM + 3],
        segments=spline.n_segments,
        degree=spline.degree,
    )
    info = {}
    if len(msg.payload_nominal):
        nominal, _ = limits.check_payload(msg.payload_nominal)
        info["payload_nominal"] = nominal.tolist()
    if len(msg.friction_compensation):
        compensated = limits.check_vector(
            "friction_compensation", msg.friction_compensation, 2 * arm.nq, limits.JOINT_FRICTION
        )
        if np.any(compensated):  # zeros: the paper's law
            info["friction_compensation"] = compensated.tolist()
    return Trajectory(
        spline,
        coeffs,
        start,
        R_ref,
        spec,
        bool(msg.integral_action),
        "message",
        info=info,
        robot=arm.name,
    )


def payload_to_msg(
    values: np.ndarray, delta: np.ndarray | None = None, frame_id: str | None = None
) -> PayloadParameters:
    """PayloadParameters of p (layout of payload.py) in frame_id (default: the default arm's
    EE frame); delta defaults to (10)'s half-widths."""
    frame_id = shared_robot().ee_frame if frame_id is None else frame_id
    values, delta = limits.check_payload(values, delta)
    delta = default_delta(values) if delta is None else delta
    return PayloadParameters(frame_id=frame_id, values=values.tolist(), delta=delta.tolist())


def payload_from_msg(
    msg: PayloadParameters, ee_frame: str | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(values, delta) of a PayloadParameters in the robot's EE frame `ee_frame` (default: the
    default arm's), inside `limits.check_payload`'s ranges."""
    ee_frame = shared_robot().ee_frame if ee_frame is None else ee_frame
    if msg.frame_id not in ("", ee_frame):
        raise ValueError(f"payload frame must be {ee_frame!r}, got {msg.frame_id!r}")
    return limits.check_payload(msg.values, msg.delta)


def plan_request_kind(request) -> str:
    """The t̄ kind of a PlanTrajectory request, after checking every number it carries is
    finite (used or not: NaN in an unused field is a malformed request) and the optional
    duration and time budget (0 = the node's default) are inside their ranges."""
    kind = limits.check_choice("tbar_kind", request.tbar_kind, TBAR_FROM_MSG)
    limits.check_vector("start_joints", request.start_joints, len(request.start_joints))
    t, v = request.target, request.velocity
    limits.check_vector("target", [t.x, t.y, t.z], 3)
    limits.check_vector("velocity", [v.x, v.y, v.z], 3)
    limits.check_vector("t_w", [request.t_w], 1)
    limits.check_vector("max_tilt", [request.max_tilt], 1)
    for name, allowed in (("duration", limits.DURATION_S), ("time_budget", limits.TIME_BUDGET_S)):
        if getattr(request, name) != 0:
            allowed.check(name, getattr(request, name))
    return kind


def tube_to_msg(names, times, nominal, radius) -> Tube:
    """Tube of len(times) samples of the named components, row-major (time, component)."""
    nominal, radius = np.asarray(nominal, float), np.asarray(radius, float)
    shape = (len(times), len(names))
    if nominal.shape != shape or radius.shape != shape:
        raise ValueError(f"tube arrays must be {shape}, got {nominal.shape} and {radius.shape}")
    return Tube(
        names=list(names),
        times=np.asarray(times, float).tolist(),
        nominal=nominal.reshape(-1).tolist(),
        radius=radius.reshape(-1).tolist(),
    )


def tube_from_msg(msg: Tube) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """(names, times, nominal, radius) of a Tube, arrays shaped (time, component)."""
    n_t, n_c = len(msg.times), len(msg.names)
    nominal = np.asarray(msg.nominal, float)
    radius = np.asarray(msg.radius, float)
    if nominal.size != n_t * n_c or radius.size != n_t * n_c:
        raise ValueError("tube nominal/radius do not match names x times")
    return (
        list(msg.names),
        np.asarray(msg.times),
        nominal.reshape(n_t, n_c),
        radius.reshape(n_t, n_c),
    )


# ---- torque commands: the state they answer -------------------------------------------------
# A command stays the ros2_control forward effort controller's std_msgs/Float64MultiArray of
# the 7 torques; its one layout dimension is labelled with the stamp of the joint state it
# answers, which the lockstep sim matches against the state it waits on (other consumers,
# the bridge and the recordings' readers, look at `data` only).
_STAMP_LABEL = "stamp_ns="


def effort_command(tau, stamp_ns: int, msg: Float64MultiArray | None = None) -> Float64MultiArray:
    """The command of torques tau (N·m) answering the joint state stamped stamp_ns; written
    into `msg` (a command this function made before) when given: at 1 kHz building a fresh
    message every time costs about 40 µs more per command."""
    if msg is None:
        msg = Float64MultiArray(layout=MultiArrayLayout(dim=[MultiArrayDimension()]))
    dim = msg.layout.dim[0]
    dim.label, dim.size, dim.stride = f"{_STAMP_LABEL}{int(stamp_ns)}", len(tau), len(tau)
    msg.data = array.array("d", tau)
    return msg


def effort_command_stamp(msg: Float64MultiArray) -> int | None:
    """The stamp (ns) of the state a command answers, or None for an unstamped command."""
    if len(msg.layout.dim) != 1 or not msg.layout.dim[0].label.startswith(_STAMP_LABEL):
        return None
    try:
        return int(msg.layout.dim[0].label[len(_STAMP_LABEL) :])
    except ValueError:
        return None


# ---- stamps ------------------------------------------------------------------------------------
def set_stamp(header, stamp_ns: int) -> None:
    """A std_msgs/Header's stamp set to `stamp_ns` (ns)."""
    header.stamp.sec, header.stamp.nanosec = divmod(int(stamp_ns), NS_PER_S)


def stamp_of(header) -> int:
    """A std_msgs/Header's stamp in ns."""
    return header.stamp.sec * NS_PER_S + header.stamp.nanosec


# ---- joint states ------------------------------------------------------------------------------
def joint_state(msg: JointState, stamp_ns: int, q, v, effort) -> JointState:
    """`msg` (names set once) refilled with one state: stamp (ns), rad, rad/s, N·m. Arrays go
    in as array('d'), which the generated setters take as they are (a list is checked value
    by value: most of a 1 kHz publish's time)."""
    set_stamp(msg.header, stamp_ns)
    msg.position = array.array("d", q)
    msg.velocity = array.array("d", v)
    msg.effort = array.array("d", effort)
    return msg
