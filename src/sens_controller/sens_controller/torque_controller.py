"""What the controller does with each joint state (ROS-free): track, hold, refuse, abort.

One command per joint state. While a trajectory runs, the reference time is the state's stamp
minus the stamp of the first state after the trajectory started, and the torque is the one
control law (6)-(7), `ControlLaw(dynamics).function`, at the nominal payload p_c; z integrates
with the law's z_next at the 1 kHz control period (the planner's discretisation). After t_f +
extra_time the run succeeds. Without a running trajectory (idle, after a run, a cancel or a
fault) the arm is held where the hold began: gravity compensation, a joint spring and
damping, u = g(q, p_c) + hold_stiffness·(q_h - q) - hold_damping·q̇, q_h the joints of the
hold's first state. (The law's null space has damping only: holding the final reference
with it, the arm drifted 0.03 rad in 15 s on franky-sim, and a plan made from the joints
of its start was refused by then.) Torques are clamped to ±tau_max.
With `hold_when_idle` off, only a running trajectory is answered: a lockstep simulator then
stands still between runs, so a run starts exactly at the state the simulator was reset to
(deterministic experiments; on a real robot, keep it on).

Safety: a state with NaN/inf or a wrong size, a gap between consecutive stamps larger than
`stale_timeout`, or time running backwards aborts the running trajectory with the reason
and falls back to the damping hold (from the last valid joint positions if the state is
unusable). Gaps count from the first state of a run on (the wait between acceptance and that
state is not part of the run), and that first state must still be within `start_tolerance`
of the start joints. A state with the stamp of the last answered one is a re-offer and gets
no second command (a lockstep simulator would step twice); a re-offered state that was not
answered (idle, hold_when_idle off) is answered once a run has started. Stamps that go back
(a simulator reset) start over: none of them counts as answered.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import casadi as cs
import numpy as np
import pinocchio as pin

from sens_core.closed_loop import ClosedLoop
from sens_core.control_law import REF_DIM, TASK_DIM, Gains, friction_torque_sx
from sens_core.dynamics import Dynamics
from sens_core.friction import JointFriction
from sens_core.payload import NOMINAL, check_physical
from sens_core.robot import CONTROL_PERIOD_S
from sens_core.trajectory import Trajectory

from .joint_move import MAX_ERROR_RAD, MOVE_SPEED, JointMove, check_move
from .parameters import CONTROLLER

RUNNING, SUCCEEDED, ABORTED, CANCELED = "running", "succeeded", "aborted", "canceled"
_ON_GRID_S = 1e-9  # a reference time this close to k·period uses the precomputed row
NOMINAL_RTOL = 1e-9  # a plan's p_c and the law's are the same numbers, up to their printing


def _values(p) -> str:
    return "[" + " ".join(f"{x:.6g}" for x in np.asarray(p, float)) + "]"


def _compensated(config) -> list | None:
    """[F_c, F_v] the law of `config` compensates, None for the paper's law."""
    friction = config.friction_compensation
    return None if friction is None else [*friction.coulomb, *friction.viscous]


def setting(name: str):
    """A ControllerConfig field: controller_node's parameter `name`, its default and what it
    allows the schema's (`parameters.CONTROLLER`)."""
    return field(default_factory=lambda: CONTROLLER[name].default, metadata={"parameter": name})


@dataclass(frozen=True)
class ControllerConfig:
    gains: Gains = field(default_factory=Gains.paper)
    payload_nominal: np.ndarray = field(default_factory=NOMINAL.copy)
    # the joints' friction the law compensates (None: the paper's law); fixed per controller
    friction_compensation: JointFriction | None = None
    stale_timeout: float = setting("stale_timeout")
    hold_damping: float = setting("hold_damping")
    hold_stiffness: float = setting("hold_stiffness")
    extra_time: float = setting("extra_time")
    start_tolerance: float = setting("start_tolerance")
    hold_when_idle: bool = setting("hold_when_idle")
    start_position_tolerance: float = setting("start_position_tolerance")
    start_orientation_tolerance: float = setting("start_orientation_tolerance")
    max_tracking_error: float = setting("max_tracking_error")

    @classmethod
    def settings(cls) -> tuple[str, ...]:
        """The names of the fields that are controller parameters (all but gains and p_c)."""
        return tuple(f.metadata["parameter"] for f in fields(cls) if "parameter" in f.metadata)

    def __post_init__(self):
        object.__setattr__(self, "payload_nominal", check_physical(self.payload_nominal))
        for name in self.settings():  # InvalidInput naming the setting, its value and range
            CONTROLLER[name].check(getattr(self, name))


@dataclass
class Outcome:
    """Result of a run: EE errors (actual - desired, base frame) at the sample nearest t̄."""

    success: bool
    message: str
    position_error: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m
    velocity_error: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s


class Run:
    """One trajectory being executed; `outcome` is set when it ends (status not RUNNING)."""

    def __init__(self, traj: Trajectory, dt: float, end_time: float):
        self.traj = traj
        self.refs = traj.references(dt)  # (K, 18): reference at k·dt, 0 <= k·dt <= t_f
        self.held = traj.sample([np.inf])[0]  # at rest on s_d(t_f), for t > t_f
        self.R_ref = cs.DM(np.asarray(traj.reference_orientation, dtype=float))
        self.end_time = end_time  # s
        self.status = RUNNING
        self.t0_ns: int | None = None
        self.t = 0.0  # reference time of the latest state, s
        self.tracking_error = 0.0  # |r_d - r_e| of the latest state, m
        self.z = np.zeros(TASK_DIM)
        self.nearest_tbar = (np.inf, None, None)  # (|t - t̄|, X = [r_e, v_e], t)
        self.outcome: Outcome | None = None

    @property
    def progress(self) -> float:
        return min(self.t / self.end_time, 1.0) if self.end_time > 0 else 1.0

    def finish(self, status: str, outcome: Outcome) -> None:
        if self.status == RUNNING:
            self.status, self.outcome = status, outcome


class TorqueController:
    """Joint state in, torque out; holds the current run (if any). Not thread-safe: one thread."""

    def __init__(self, config: ControllerConfig | None = None, dynamics: Dynamics | None = None):
        self.config = config or ControllerConfig()
        self.dynamics = dynamics or Dynamics()
        # The goal check's nominal closed loop: the paper's, or with the compensated friction
        # in the plant and in the law (what a plan for this controller was made with).
        compensated = self.config.friction_compensation
        self.loop = loop = ClosedLoop(
            self.dynamics, CONTROL_PERIOD_S, compensated, compensate=compensated is not None
        )
        self.step = loop.compiled_controller_step  # the one control law (6)-(7), compiled
        self._q, self._v, self._z, self._ref = self.step.inputs[:4]  # written per state
        self.nq = loop.nq
        # The nominal rollout of the goal check, built now (about a second the first time;
        # a build on the checking thread would hold the GIL away from the 1 kHz path).
        x_rest, ref_rest = np.zeros(loop.nx), np.zeros((1, REF_DIM))
        loop.simulate(
            x_rest, ref_rest, np.eye(3), loop.nominal_inputs(NOMINAL), Gains.paper().vector(),
            NOMINAL,
        )  # fmt: skip
        robot = self.dynamics.robot
        # The model's functions the hold and the start check call, built now: built lazily,
        # the first hold built g(q) on the loop's thread (20 ms, the GIL held).
        self.dynamics.gravity(robot.ready_joints, NOMINAL)
        self.dynamics.ee_pose(robot.ready_joints)
        self.tau_max, self.v_max = robot.tau_max, robot.v_max
        self.q_min, self.q_max = robot.q_min, robot.q_max
        self.run: Run | None = None  # running, or ended (the arm held since)
        self._hold_q: np.ndarray | None = None  # joints the hold holds (None: the next ones)
        self.configure(self.config)
        self.last_stamp_ns: int | None = None
        self.answered_ns: int | None = None  # stamp of the last state given a command
        self.last_q: np.ndarray | None = None  # last valid joint positions
        self.last_v: np.ndarray | None = None  # and velocities

    def configure(self, config: ControllerConfig) -> None:
        """Use `config` from the next state on (gains, p_c and periods are inputs of the
        compiled law: nothing is rebuilt). ValueError while a trajectory runs."""
        if self.run is not None and self.run.status == RUNNING:
            raise ValueError("cannot reconfigure while a trajectory runs")
        if _compensated(config) != _compensated(self.config):
            raise ValueError("the friction a controller compensates is fixed when it is built")
        self.config = config
        # Constant inputs of the law (R_ref is the run's: set at its first state).
        self.step.set(5, config.payload_nominal)
        self.step.set(6, config.gains.vector())
        self.step.set(7, CONTROL_PERIOD_S)
        self.step.set(8, _compensated(config) or np.zeros(2 * self.nq))

    def reset(self) -> None:
        """Forget the run and the last state: the next state starts an independent history."""
        self.run, self.last_stamp_ns, self.answered_ns = None, None, None
        self.last_q = self.last_v = self._hold_q = None

    # ---- runs ------------------------------------------------------------------------------
    def check(self, traj: Trajectory) -> str | None:
        """Why `traj` cannot start from the current state, or None."""
        if self.run is not None and self.run.status == RUNNING:
            return "another trajectory is running"
        if self.last_q is None:
            return "no joint state received yet"
        return self.check_start(traj, self.last_q)

    def check_start(self, traj: Trajectory, q: np.ndarray) -> str | None:
        """Why `traj` cannot start from joints q, or None: its start joints, and the start of
        the curve itself, s_d(0), against the EE pose at q (position and rotation vector
        relative to the trajectory's R_ref); a trajectory planned for another arm, or for
        another nominal payload than this controller's p_c, first."""
        robot = self.dynamics.robot.name
        if traj.robot != robot:
            return (
                f"trajectory was planned for robot {traj.robot!r}, this controller drives "
                f"{robot!r}: plan it for {robot!r}"
            )
        cfg = self.config
        planned = traj.planned_nominal
        if planned is not None and (
            planned.shape != cfg.payload_nominal.shape
            or not np.allclose(planned, cfg.payload_nominal, rtol=NOMINAL_RTOL, atol=0.0)
        ):
            return (
                f"trajectory was planned for the nominal payload {_values(planned)}, this "
                f"controller's p_c is {_values(cfg.payload_nominal)}: plan for it, or give "
                "the controller that nominal (payload_nominal, sens-bringup --payload-file)"
            )
        planned, own = traj.planned_friction_compensation, _compensated(cfg)
        if (planned is None) != (own is None) or (
            own is not None and not np.allclose(planned, own, rtol=NOMINAL_RTOL, atol=0.0)
        ):
            said = "no friction" if planned is None else f"the friction {_values(planned)}"
            has = "none" if own is None else _values(own)
            return (
                f"trajectory was planned for a law compensating {said}, this controller "
                f"compensates {has}: plan it for this controller (friction_compensation)"
            )
        start = np.asarray(traj.start_joints, dtype=float).reshape(-1)
        if start.shape != (self.nq,) or not np.all(np.isfinite(start)):
            return f"start joints must be {self.nq} finite values"
        far = np.abs(start - q)
        if far.max() > cfg.start_tolerance:
            j = int(far.argmax())
            return (
                f"start joints are {far[j]:.4f} rad from the current joints on joint {j + 1} "
                f"(tolerance {cfg.start_tolerance} rad)"
            )
        pos, R = (np.asarray(o) for o in self.dynamics.ee_pose(q))
        s0 = traj.sample([0.0])[0]
        dr = float(np.linalg.norm(s0[:3] - pos.ravel()))
        dphi = float(np.linalg.norm(s0[3:TASK_DIM] - pin.log3(traj.reference_orientation.T @ R)))
        if dr > cfg.start_position_tolerance or dphi > cfg.start_orientation_tolerance:
            return (
                f"the curve starts {dr * 1e3:.1f} mm and {dphi:.3f} rad from the EE pose "
                f"(tolerance {cfg.start_position_tolerance * 1e3:g} mm, "
                f"{cfg.start_orientation_tolerance:g} rad)"
            )
        return None

    def check_motion(self, traj: Trajectory, q: np.ndarray, v: np.ndarray) -> str | None:
        """Why the nominal closed loop of `traj` from (q, v) leaves the arm's limits, or None.

        `ClosedLoop.simulate` rolls out the law at p_c over [0, t_f] (the planner's own
        discretisation); every state and torque must be finite, |u| <= tau_max, |q̇| <=
        v_max, q inside its limits and |r_d - r_e| <= max_tracking_error. About 8 ms per s
        of trajectory (compiled C; the ctypes call releases the GIL).
        """
        cfg = self.config
        refs = traj.references(CONTROL_PERIOD_S)
        x0 = np.r_[q, v, np.zeros(TASK_DIM)]
        gains = cfg.gains.vector()
        p_c = self.loop.nominal_inputs(cfg.payload_nominal)  # with the compensated friction
        ro = self.loop.simulate(
            x0, refs, traj.reference_orientation, p_c, gains, cfg.payload_nominal
        )
        if not (np.all(np.isfinite(ro.x)) and np.all(np.isfinite(ro.u))):
            return "its nominal run is not finite"
        checks = [
            ("torque", np.abs(ro.u) / self.tau_max, "of the torque limit"),
            ("speed", np.abs(ro.v) / self.v_max, "of the velocity limit"),
            ("position", self._joint_range_use(ro.q), "of the joint range"),
        ]
        for what, use, of in checks:
            k, j = np.unravel_index(int(np.argmax(use)), use.shape)
            if use[k, j] > 1.0:
                return (
                    f"its nominal run needs joint {j + 1} {what} at {use[k, j]:.0%} {of} "
                    f"(t = {ro.t[k]:.3f} s)"
                )
        error = np.linalg.norm(refs[:, :3] - ro.X[:, :3], axis=1)
        if error.max() > cfg.max_tracking_error:
            k = int(error.argmax())
            return (
                f"its nominal run is {error[k] * 1e3:.0f} mm off the curve at t = {ro.t[k]:.3f} s "
                f"(max_tracking_error {cfg.max_tracking_error * 1e3:g} mm)"
            )
        return None

    def _joint_range_use(self, q: np.ndarray) -> np.ndarray:
        """|q - mid| / half range per joint: > 1 outside the limits."""
        mid, half = (self.q_max + self.q_min) / 2, (self.q_max - self.q_min) / 2
        return np.abs(q - mid) / half

    def prepare(self, traj: Trajectory) -> Run:
        """The run of `traj`, its references sampled (milliseconds of work; no state of the
        controller is touched, so another thread can do it while the loop runs)."""
        return Run(traj, CONTROL_PERIOD_S, traj.duration + self.config.extra_time)

    def start(self, traj: Trajectory | Run) -> Run:
        """Begin `traj` (or its prepared run) at the next joint state; ValueError with the
        reason if it cannot."""
        run = traj if isinstance(traj, Run) else self.prepare(traj)
        reason = self.check(run.traj)
        if reason is not None:
            raise ValueError(reason)
        self.run = run
        return run

    def cancel(self, run: Run) -> None:
        if run is self.run and run.status == RUNNING:
            run.finish(CANCELED, Outcome(False, f"canceled at t = {run.t:.3f} s"))
            self.run = None

    def abort(self, reason: str) -> None:
        """End the running trajectory (if any) with `reason`; the arm goes to the hold."""
        if self.run is not None:
            self.run.finish(ABORTED, Outcome(False, f"aborted at t = {self.run.t:.3f} s: {reason}"))
        self.run = None

    # ---- one joint state -------------------------------------------------------------------
    def update(
        self, stamp_ns: int, q, v
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None] | None:
        """(tau, [t, s_d, ṡ_d, s̈_d] or None, [t, r_e, v_e] or None) for this state.

        None when no command must be sent (a re-offered stamp, no valid state ever, or idle
        with hold_when_idle off).
        """
        out = self._answer(stamp_ns, q, v)
        if out is not None:
            self.answered_ns = stamp_ns
        return out

    def _answer(self, stamp_ns: int, q, v):
        q, v = np.asarray(q, dtype=float).reshape(-1), np.asarray(v, dtype=float).reshape(-1)
        if self.last_stamp_ns is not None and stamp_ns < self.last_stamp_ns:
            self.answered_ns = None  # the sim was reset: its stamps start over
        if stamp_ns == self.answered_ns:
            return None
        previous, self.last_stamp_ns = self.last_stamp_ns, stamp_ns
        if (
            q.shape != (self.nq,)
            or v.shape != (self.nq,)
            or not (np.all(np.isfinite(q)) and np.all(np.isfinite(v)))
        ):
            self.abort("joint state with NaN/inf or wrong size")
            if self.last_q is None:
                return None
            return self._idle(self.last_q, np.zeros(self.nq))
        self.last_q, self.last_v = q, v
        tracking = self.run is not None and self.run.t0_ns is not None
        if tracking and stamp_ns < previous:
            self.abort("joint state time went backwards (simulator reset?)")
        elif tracking and (stamp_ns - previous) * 1e-9 > self.config.stale_timeout:
            gap = (stamp_ns - previous) * 1e-9
            self.abort(f"stale joint state: {gap * 1e3:.1f} ms since the previous one")
        if self.run is None or self.run.status != RUNNING:
            return self._idle(q, v)
        if isinstance(self.run, JointMove):
            return self._move(self.run, stamp_ns, q, v)
        return self._track(self.run, stamp_ns, q, v)

    def _idle(self, q: np.ndarray, v: np.ndarray):
        """The damping hold's answer, or None with hold_when_idle off."""
        return (self._hold(q, v), None, None) if self.config.hold_when_idle else None

    def _hold(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """u = g(q, p_c) + hold_stiffness·(q_h - q) - hold_damping·q̇, clamped; q_h = the
        joints of the hold's first state."""
        if self._hold_q is None:
            self._hold_q = q.copy()
        cfg = self.config
        g = np.asarray(self.dynamics.gravity(q, cfg.payload_nominal)).ravel()
        u = g + cfg.hold_stiffness * (self._hold_q - q) - cfg.hold_damping * v
        return np.clip(u, -self.tau_max, self.tau_max)

    def move_to(self, goal, speed: float = MOVE_SPEED) -> JointMove:
        """Begin a slow joint move to `goal` at the next joint state (joint_move.py: a
        minimum-jerk path at most `speed` rad/s, then settling within start_tolerance / 2 of
        it); ValueError with the reason if it must not begin."""
        if self.run is not None and self.run.status == RUNNING:
            raise ValueError("another trajectory is running")
        if self.last_q is None:
            raise ValueError("no joint state received yet")
        reason = check_move(self.last_q, goal, speed, self.q_min, self.q_max, self.v_max)
        if reason is not None:
            raise ValueError(reason)
        # the joints' friction fed forward along the path: the compensated one, else the arm's
        friction = self.config.friction_compensation or self.dynamics.robot.friction
        tolerance = self.config.start_tolerance / 2
        self.run = JointMove(self.last_q, goal, speed, tolerance, friction)
        return self.run

    def _move(self, move: JointMove, stamp_ns: int, q: np.ndarray, v: np.ndarray):
        if move.t0_ns is None:
            move.t0_ns = stamp_ns
            self._hold_q = None  # the next hold holds where the move leaves the arm
        t = move.t = (stamp_ns - move.t0_ns) / 1e9
        qdd, v_r, off = move.command(q, v, t, CONTROL_PERIOD_S)
        tau = np.asarray(self.dynamics.rnea(q, v, qdd, self.config.payload_nominal)).ravel()
        # friction fed forward at the path's smooth velocity (no chatter at rest)
        friction = move.friction
        tau += np.asarray(friction_torque_sx(v_r, friction.coulomb, friction.viscous)).ravel()
        fast = np.abs(v) / self.v_max
        if not np.all(np.isfinite(tau)) or fast.max() > 1.0 or off > MAX_ERROR_RAD:
            j = int(fast.argmax())
            why = (
                f"joint {j + 1} at {v[j]:.3f} rad/s, beyond its limit" if fast.max() > 1.0
                else f"{off:.3f} rad off its path (at most {MAX_ERROR_RAD})"
            )  # fmt: skip
            self.abort(f"joint move: {why}")
            return self._idle(q, v)
        if t >= move.duration:
            left = float(np.abs(move.goal - q).max())
            if left <= move.tolerance:
                move.finish(SUCCEEDED, Outcome(True, f"moved in {t:.3f} s, {left:.4f} rad off"))
            elif t >= move.end_time:
                self.abort(f"joint move did not settle: {left:.4f} rad from the goal")
                return self._idle(q, v)
        return np.clip(tau, -self.tau_max, self.tau_max), None, None

    def _reference(self, run: Run, t: float) -> np.ndarray:
        if t > run.traj.duration:
            return run.held
        k = round(t / CONTROL_PERIOD_S)
        if k < len(run.refs) and abs(t - k * CONTROL_PERIOD_S) < _ON_GRID_S:
            return run.refs[k]
        return run.traj.at([t], CONTROL_PERIOD_S)[0]

    def _track(self, run: Run, stamp_ns: int, q: np.ndarray, v: np.ndarray):
        if run.t0_ns is None:  # the first state of the run: t = 0
            reason = self.check_start(run.traj, q)
            if reason is not None:
                self.abort(f"the arm moved before the start: {reason}")
                return self._idle(q, v)
            run.t0_ns = stamp_ns
            self._hold_q = None  # the next hold holds where this run leaves the arm
            self.step.set(4, run.R_ref)
        t = (stamp_ns - run.t0_ns) / 1e9
        ref = self._reference(run, t)
        self._q[:], self._v[:], self._z[:], self._ref[:] = q, v, run.z, ref
        tau, z_next, s, X = (out.copy() for out in self.step())
        run.z, run.t = z_next, t
        run.tracking_error = float(np.linalg.norm(ref[:3] - s[:3]))
        reason = self._fault(run, v, tau)
        if reason is not None:  # before any command of this state goes out
            self.abort(reason)
            return self._idle(q, v)
        if run.status == RUNNING:
            tbar = run.traj.spec.tbar
            if abs(t - tbar) < run.nearest_tbar[0]:
                run.nearest_tbar = (abs(t - tbar), X, t)
            if t >= run.end_time - 0.5 * CONTROL_PERIOD_S:
                run.finish(SUCCEEDED, self._outcome(run))
        return np.clip(tau, -self.tau_max, self.tau_max), np.r_[t, ref], np.r_[t, X]

    def _fault(self, run: Run, v: np.ndarray, tau: np.ndarray) -> str | None:
        """Why the run must stop at this state (a non-finite torque, a joint faster than its
        limit, the EE farther than max_tracking_error from the reference), or None."""
        if not np.all(np.isfinite(tau)):
            return "the law gave a non-finite torque"
        fast = np.abs(v) / self.v_max
        if fast.max() > 1.0:
            j = int(fast.argmax())
            return f"joint {j + 1} at {v[j]:.3f} rad/s, beyond its limit {self.v_max[j]:.3f} rad/s"
        if not run.tracking_error <= self.config.max_tracking_error:
            return (
                f"tracking error {run.tracking_error * 1e3:.1f} mm beyond max_tracking_error "
                f"{self.config.max_tracking_error * 1e3:g} mm"
            )
        return None

    def _outcome(self, run: Run) -> Outcome:
        _, X, t_near = run.nearest_tbar
        tbar = run.traj.spec.tbar
        # v_e of a state is the velocity of the half step before it (semi-implicit Euler),
        # what the law tracks: compare it with ṡ_d half a step earlier, as `Trajectory.at`.
        desired = run.traj.at([tbar], CONTROL_PERIOD_S)[0]
        dr, dv = X[:3] - desired[:3], X[3:] - desired[TASK_DIM : TASK_DIM + 3]
        return Outcome(
            True,
            f"executed {run.end_time:.3f} s; at t̄ = {tbar:.3f} s (sample {t_near:.3f} s) "
            f"EE position error {np.linalg.norm(dr) * 1e3:.3f} mm, "
            f"velocity error {np.linalg.norm(dv) * 1e3:.3f} mm/s",
            dr,
            dv,
        )
