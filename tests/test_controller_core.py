"""sens_controller.torque_controller without ROS: the controller core driving MuJoCo in process.

The core, fed the simulator's states with 1 ms stamps, must reproduce the planner's
in-process `ClosedLoop` (same law, same discretisation), with and without integral action
and with a perturbed payload; and it must refuse, hold and abort as documented.
"""

import math

import numpy as np
import pytest

from sens_controller.torque_controller import (
    ABORTED,
    CANCELED,
    RUNNING,
    SUCCEEDED,
    ControllerConfig,
    TorqueController,
)
from sens_core.control_law import Gains
from sens_core.payload import NOMINAL, UncertainPayload
from sens_core.robot import READY_JOINTS
from sens_core.trajectory import TBAR_WAYPOINT, Trajectory, TrajectorySpec
from sens_plant.mujoco_arm import MujocoArm

DT = 1e-3
STEP_NS = 1_000_000


def _trajectory(dynamics, duration=2.2, offset=(0.1, 0.25, -0.15), **kwargs) -> Trajectory:
    pos, R = (np.asarray(o) for o in dynamics.ee_pose(READY_JOINTS))
    spec = TrajectorySpec(pos.ravel(), pos.ravel() + offset, duration, **kwargs)
    spline = spec.spline()
    return Trajectory(spline, spline.min_cost(*spec.constraints(spline)), READY_JOINTS, R, spec)


@pytest.fixture(scope="module")
def sim(robot):
    return MujocoArm(robot)


def _drive(core, sim, steps, stamp0=0):
    """Run `steps` states of the sim through the core; the stamp after the last."""
    for k in range(steps):
        tau, _, _ = core.update(stamp0 + k * STEP_NS, sim.q, sim.v)
        sim.step(tau)
    return stamp0 + steps * STEP_NS


@pytest.mark.parametrize(
    "integral, payload",
    [(False, None), (True, None), (True, NOMINAL * np.r_[1.15, 1, 1, 1.04, [1.1] * 6])],
)
def test_core_reproduces_the_closed_loop(dynamics, closed_loop, sim, integral, payload):
    gains = Gains.paper(integral)
    core = TorqueController(ControllerConfig(gains=gains), dynamics)
    traj = _trajectory(dynamics, duration=1.0)
    N = round(traj.duration / DT)
    p = NOMINAL if payload is None else payload
    sim.set_payload(p)
    sim.reset(READY_JOINTS)
    stamp = _drive(core, sim, 3)  # idle hold first: the run starts at the next state
    x0 = np.r_[sim.q, sim.v, np.zeros(6)]
    run = core.start(traj)
    stamp = _drive(core, sim, N, stamp)
    assert run.status == RUNNING  # t_f is the state after the N-th
    z_N = run.z.copy()
    core.update(stamp, sim.q, sim.v)
    assert run.status == SUCCEEDED and run.outcome.success
    assert closed_loop.dt == DT
    ro = closed_loop.simulate(
        x0, traj.references(DT)[:N], traj.reference_orientation, NOMINAL, gains.vector(), p=p
    )
    assert np.abs(sim.q - ro.q[-1]).max() <= 1e-9
    assert np.abs(z_N - ro.x[-1, 14:]).max() <= 1e-12
    # The outcome is the EE error at t̄ = t_f, from this very state.
    pos = np.asarray(dynamics.ee_pose(sim.q)[0]).ravel()
    assert np.allclose(run.outcome.position_error, pos - traj.spec.target, atol=1e-12)
    if payload is None:
        assert np.linalg.norm(run.outcome.position_error) < 1e-4
    else:
        assert 1e-4 < np.linalg.norm(run.outcome.position_error) < 2e-2
    # After t_f the final reference is held: the arm stays on the target.
    _drive(core, sim, 200, stamp + STEP_NS)
    pos = np.asarray(dynamics.ee_pose(sim.q)[0]).ravel()
    assert core.run is run and np.linalg.norm(pos - traj.spec.target) < 2e-2
    sim.set_payload(NOMINAL)


def test_waypoint_outcome_uses_tbar(dynamics, sim):
    traj = _trajectory(dynamics, tbar_kind=TBAR_WAYPOINT, t_w=1.4, velocity=[0.2, 0.0, 0.1])
    core = TorqueController(dynamics=dynamics)
    sim.reset(READY_JOINTS)
    _drive(core, sim, 1)
    run = core.start(traj)
    _drive(core, sim, round(traj.duration / DT) + 1, STEP_NS)
    assert run.status == SUCCEEDED
    assert "t̄ = 1.400 s (sample 1.400 s)" in run.outcome.message
    assert np.linalg.norm(run.outcome.velocity_error) < 1e-3


def test_refusals_and_aborts(dynamics):
    core = TorqueController(dynamics=dynamics)
    traj = _trajectory(dynamics)
    assert "no joint state" in core.check(traj)
    q, v = READY_JOINTS.copy(), np.zeros(7)
    g = np.asarray(dynamics.gravity(q, NOMINAL)).ravel()
    tau, ref, ee = core.update(0, q, v + 0.1)
    assert np.allclose(tau, g - 5.0 * 0.1) and ref is None and ee is None  # idle hold
    assert core.update(0, q, v) is None  # the same stamp again: no second command
    far = _trajectory(dynamics)
    far.start_joints = READY_JOINTS + 0.03
    assert "0.0300 rad" in core.check(far)
    with pytest.raises(ValueError, match="tolerance"):
        core.start(far)

    # NaN state: hold from the last valid joints, abort.
    run = core.start(traj)
    assert "running" in core.check(traj)
    core.update(1 * STEP_NS, q, v)
    tau, _, _ = core.update(2 * STEP_NS, np.r_[math.nan, q[1:]], v)
    assert np.allclose(tau, g) and run.status == ABORTED and "NaN" in run.outcome.message
    assert core.run is None

    # A stamp gap larger than stale_timeout: damping hold, abort.
    run = core.start(traj)
    core.update(3 * STEP_NS, q, v)
    tau, ref, _ = core.update(9 * STEP_NS, q, v + 0.2)
    assert np.allclose(tau, g - 5.0 * 0.2) and ref is None
    assert (
        run.status == ABORTED and "stale" in run.outcome.message and "6.0 ms" in run.outcome.message
    )

    # Time running backwards (a simulator reset) aborts too; cancel ends a run.
    run = core.start(traj)
    core.update(10 * STEP_NS, q, v)
    core.update(0, q, v)
    assert run.status == ABORTED and "backwards" in run.outcome.message
    run = core.start(traj)
    core.update(STEP_NS, q, v)
    core.cancel(run)
    assert run.status == CANCELED and core.run is None

    # Torques are clamped to the limits.
    run = core.start(traj)
    core.update(2 * STEP_NS, q, v)
    tau, _, _ = core.update(3 * STEP_NS, q + 0.01, v + 50.0)
    assert np.all(np.abs(tau) <= dynamics.robot.tau_max) and np.any(
        np.abs(tau) == dynamics.robot.tau_max
    )


def test_without_idle_hold_a_run_starts_at_the_offered_state(dynamics):
    """hold_when_idle off: no command while idle, so a lockstep sim stands still; the
    unanswered state, offered again with its stamp, starts the run; after the run, silence."""
    config = ControllerConfig(hold_when_idle=False, extra_time=0.0)
    core = TorqueController(config, dynamics=dynamics)
    traj = _trajectory(dynamics, duration=0.2, offset=(0.001, 0, 0), segments=1)
    q, v = READY_JOINTS.copy(), np.zeros(7)
    assert core.update(0, q, v) is None  # idle: silent, but the state is known
    run = core.start(traj)
    tau, ref, _ = core.update(0, q, v)  # the re-offer of the same stamp starts the run
    assert ref[0] == 0.0 and run.t0_ns == 0
    assert core.update(0, q, v) is None  # now it was answered: no second command
    for k in range(1, 201):
        assert core.update(k * STEP_NS, q, v) is not None
    assert run.status == SUCCEEDED
    assert core.update(201 * STEP_NS, q, v) is None  # finished: silent again
    # Reconfiguring works between runs, not during one.
    core.configure(ControllerConfig(gains=Gains.paper(True), hold_when_idle=True))
    assert core.update(202 * STEP_NS, q, v) is not None  # holds the final reference now
    core.start(traj)
    with pytest.raises(ValueError, match="while a trajectory runs"):
        core.configure(config)


def test_a_reset_sim_is_answered_again_from_its_first_stamp(dynamics):
    """A lockstep sim reset to time 0 offers stamps the controller answered before the reset
    (here: held at 0 ms, then told to stop holding at 1 ms): they are new states."""
    core = TorqueController(ControllerConfig(extra_time=0.0), dynamics=dynamics)
    q, v = READY_JOINTS.copy(), np.zeros(7)
    assert core.update(0, q, v) is not None  # holding
    core.configure(ControllerConfig(hold_when_idle=False, extra_time=0.0))
    assert core.update(STEP_NS, q, v) is None  # idle and silent: the sim waits at 1 ms
    run = core.start(_trajectory(dynamics, duration=0.2, offset=(0.001, 0, 0), segments=1))
    assert core.update(0, q, v) is not None and run.t0_ns == 0  # reset: time 0 again
    assert core.update(0, q, v) is None  # its re-offer


def test_config_is_checked():
    with pytest.raises(ValueError, match="stale_timeout"):
        ControllerConfig(stale_timeout=0.0)
    with pytest.raises(ValueError, match="mass"):
        ControllerConfig(payload_nominal=np.r_[-2.0, NOMINAL[1:]])
    for name in ("hold_stiffness", "hold_damping"):
        for bad in (math.nan, math.inf, -1.0):
            with pytest.raises(ValueError, match=name):
                ControllerConfig(**{name: bad})


# ---- a trajectory is checked against the arm before it moves it (issue #10) -------------------
def _shifted(traj: Trajectory, dx: float) -> Trajectory:
    """The same curve moved by dx along x (start joints unchanged)."""
    points = traj.spline.control_points(traj.coeffs).copy()
    points[..., 0] += dx
    return Trajectory(
        traj.spline, points.reshape(-1), traj.start_joints, traj.reference_orientation, traj.spec
    )


def test_a_trajectory_planned_for_another_nominal_payload_is_refused(dynamics):
    # A plan is robust around the p_c it was planned for: run with another p_c in the law,
    # it is robust around the wrong point. Unstated (older files): taken.
    core = TorqueController(dynamics=dynamics)
    core.update(0, READY_JOINTS, np.zeros(7))
    traj = _trajectory(dynamics)
    assert traj.planned_nominal is None and core.check(traj) is None
    traj.info["payload"] = UncertainPayload().to_record()
    assert core.check(traj) is None
    heavier = UncertainPayload(NOMINAL * np.r_[1.5, [1] * 9])
    traj.info["payload"] = heavier.to_record()
    reason = core.check(traj)
    assert "planned for the nominal payload [3 " in reason and "p_c is [2 " in reason
    with pytest.raises(ValueError, match="payload_nominal"):
        core.start(traj)
    traj.info["payload"] = {"nominal": heavier.nominal[:9].tolist()}  # a file's, cut short
    assert "planned for the nominal payload" in core.check(traj)
    core.configure(ControllerConfig(payload_nominal=heavier.nominal))
    traj.info["payload"] = heavier.to_record()
    assert core.check(traj) is None


def test_a_trajectory_planned_for_another_friction_compensation_is_refused(dynamics, robot):
    # A plan's predictions hold for the law it was planned for: a compensating controller
    # takes only plans for its compensation, and the paper's law only plans without one.
    friction = robot.friction
    compensated = [*friction.coulomb, *friction.viscous]
    paper, compensating = (
        TorqueController(ControllerConfig(friction_compensation=f), dynamics)
        for f in (None, friction)
    )
    traj = _trajectory(dynamics)
    for core in (paper, compensating):
        core.update(0, READY_JOINTS, np.zeros(7))
    assert paper.check(traj) is None
    assert "compensating no friction, this controller compensates [" in compensating.check(traj)
    traj.info["friction_compensation"] = compensated
    assert compensating.check(traj) is None
    assert "this controller compensates none" in paper.check(traj)
    traj.info["friction_compensation"] = [0.5 * c for c in compensated]
    assert "planned for a law compensating the friction [" in compensating.check(traj)
    with pytest.raises(ValueError, match="fixed when it is built"):
        paper.configure(ControllerConfig(friction_compensation=friction))
    # The goal check rolls out the compensated loop: its torques carry the compensation.
    x0, refs = np.r_[READY_JOINTS, np.zeros(13)], traj.references(DT)
    args = (traj.reference_orientation, Gains.paper().vector(), NOMINAL)
    rollouts = [
        core.loop.simulate(x0, refs, args[0], core.loop.nominal_inputs(NOMINAL), *args[1:])
        for core in (paper, compensating)
    ]
    assert np.abs(rollouts[1].u - rollouts[0].u).max() > 0.5 * friction.coulomb.min()


def test_a_curve_that_does_not_start_at_the_hand_is_refused(dynamics):
    core = TorqueController(dynamics=dynamics)
    traj = _trajectory(dynamics)
    assert core.check_start(traj, READY_JOINTS) is None
    # Was accepted (start joints match) and ran with a 523 mm error at 118 rad/s.
    reason = core.check_start(_shifted(traj, 0.3), READY_JOINTS)
    assert reason is not None and "the curve starts 300.0 mm and 0.000 rad from" in reason
    assert core.check_start(_shifted(traj, 0.005), READY_JOINTS) is None  # within 10 mm


def test_nominal_run_must_keep_the_arm_limits(dynamics):
    core = TorqueController(dynamics=dynamics)
    still = np.zeros(7)
    assert core.check_motion(_trajectory(dynamics), READY_JOINTS, still) is None
    fast = _trajectory(dynamics, duration=0.5, segments=2)  # 0.3 m in 0.5 s
    reason = core.check_motion(fast, READY_JOINTS, still)
    assert reason is not None and "its nominal run needs joint" in reason
    assert "of the torque limit" in reason or "of the velocity limit" in reason
    reason = core.check_motion(_shifted(_trajectory(dynamics), 0.008), READY_JOINTS, still)
    assert reason is None  # 8 mm at the start: tracked, no violation
    strict = TorqueController(ControllerConfig(max_tracking_error=0.005), dynamics=dynamics)
    reason = strict.check_motion(_shifted(_trajectory(dynamics), 0.008), READY_JOINTS, still)
    assert reason is not None and "off the curve at t = 0.000 s" in reason


def test_tracking_error_and_joint_speed_abort_into_the_hold(dynamics):
    core = TorqueController(dynamics=dynamics)
    q, v = READY_JOINTS.copy(), np.zeros(7)
    core.update(0, q, v)  # the current joints
    run = core.start(_trajectory(dynamics))
    k = 1
    while run.status == RUNNING:  # the arm does not follow: the error grows to the bound
        tau, ref, _ = core.update(k * STEP_NS, q, v)
        k += 1
    assert run.status == ABORTED and "tracking error" in run.outcome.message
    assert 49.0 <= run.tracking_error * 1e3 <= 51.0 and ref is None
    assert np.allclose(tau, core._hold(q, v))  # the state that aborted got the hold
    run = core.start(_trajectory(dynamics))
    core.update(k * STEP_NS, q, v)
    fast = np.zeros(7)
    fast[0] = 2.5  # joint 1's limit is 2.175 rad/s
    tau, ref, _ = core.update((k + 1) * STEP_NS, q, fast)
    assert (
        run.status == ABORTED and "joint 1 at 2.500 rad/s, beyond its limit" in run.outcome.message
    )
    assert ref is None and np.allclose(tau, core._hold(q, fast))


def test_a_non_finite_torque_is_never_returned(dynamics):
    core = TorqueController(dynamics=dynamics)
    q, v = READY_JOINTS.copy(), np.zeros(7)
    core.update(0, q, v)
    run = core.start(_trajectory(dynamics))
    core.step.inputs[5][:] = np.nan  # a NaN nominal payload in the law: a NaN torque
    tau, ref, _ = core.update(STEP_NS, q, v)
    assert run.status == ABORTED and "non-finite torque" in run.outcome.message
    assert np.all(np.isfinite(tau)) and ref is None


def test_the_hold_keeps_the_arm_where_it_began_against_a_wrong_payload(dynamics, sim):
    """After a run the arm is held where the hold began: against a payload 50 % heavier than
    p_c it sags by about a spring's deflection and stays there; with damping alone
    (stiffness 0) it falls away."""
    heavy = NOMINAL * np.r_[1.5, [1.0] * 9]
    sag = {}
    for stiffness in (50.0, 0.0):
        core = TorqueController(ControllerConfig(hold_stiffness=stiffness), dynamics)
        sim.set_payload(heavy)
        sim.reset(READY_JOINTS)
        stamp = _drive(core, sim, 3)
        run = core.start(_trajectory(dynamics, duration=1.0, offset=(0.03, 0.03, -0.03)))
        stamp = _drive(core, sim, 1001, stamp)
        assert run.status == SUCCEEDED, run.outcome
        q_end, largest = sim.q.copy(), 0.0
        for _ in range(20):  # 2 s of hold
            stamp = _drive(core, sim, 100, stamp)
            largest = max(largest, np.abs(sim.q - q_end).max())
        sag[stiffness] = largest
    # 1 kg more at ~0.6 m: ~6 N·m on the shoulder, 50 N·m/rad: ~0.12 rad (the wrist less).
    assert sag[50.0] < 0.2 and sag[0.0] > 3 * sag[50.0], sag


@pytest.mark.parametrize("name", ["panda", "fr3"])
def test_a_joint_move_brings_the_arm_back_to_a_start_slowly_and_checked(name):
    """A robot that is never reset gets back to a run's start by a joint move: from where a
    run left it (joints 0.1-0.5 rad off), on MuJoCo with the arm's dry friction and a payload
    that is not the nominal, every joint lands within start_tolerance / 2 of the goal, no
    joint goes faster than the move's speed, and a trajectory from those joints may start
    there. A goal outside the limits, a speed beyond a quarter of the slowest joint's limit,
    or a move during a run is refused before anything moves."""
    from sens_core.dynamics import Dynamics
    from sens_core.robot import Robot

    robot = Robot(name)
    dynamics = Dynamics(robot)
    core = TorqueController(dynamics=dynamics)
    sim = MujocoArm(robot, robot.friction)
    sim.set_payload(NOMINAL * np.r_[1.2, 1, 1, 1.05, [1.1] * 6])
    goal = robot.ready_joints
    sim.reset(goal + np.array([0.3, -0.2, 0.25, 0.3, -0.3, 0.4, 0.5])[: robot.nq])
    stamp = _drive(core, sim, 3)
    move = core.move_to(goal, speed=0.2)
    assert move.duration == pytest.approx(1.875 * 0.5 / 0.2)
    peak = 0.0
    for k in range(round(move.end_time / DT) + 1):
        tau, ref, _ = core.update(stamp + k * STEP_NS, sim.q, sim.v)
        assert ref is None  # no task-space rows: a move is not a run
        sim.step(tau)
        peak = max(peak, float(np.abs(sim.v).max()))
        if move.status != RUNNING:
            break
    assert move.status == SUCCEEDED, move.outcome
    assert np.abs(sim.q - goal).max() <= core.config.start_tolerance / 2
    assert peak <= 0.2 * 1.1
    pos, R = (np.asarray(o) for o in dynamics.ee_pose(goal))
    spec = TrajectorySpec(pos.ravel(), pos.ravel() + [0.05, 0.05, 0.0], 1.0)
    spline = spec.spline()
    traj = Trajectory(spline, spline.min_cost(*spec.constraints(spline)), goal, R, spec,
                      robot=name)  # fmt: skip
    core.update(stamp + (k + 1) * STEP_NS, sim.q, sim.v)
    assert core.check(traj) is None
    beyond = goal.copy()
    beyond[1] = robot.q_max[1] - 0.01
    for args, words in (((beyond,), "joint 2's goal"), ((goal, 1.0), "speed must be in")):
        with pytest.raises(ValueError, match=words):
            core.move_to(*args)
    core.start(traj)
    with pytest.raises(ValueError, match="another trajectory is running"):
        core.move_to(goal)
