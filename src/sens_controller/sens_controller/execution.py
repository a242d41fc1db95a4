"""What the controller does with each joint state (ROS-free): track, hold, refuse, abort.

One command per joint state. While a trajectory runs, the reference time is the state's stamp
minus the stamp of the first state after the trajectory started, and the torque is the one
control law (6)-(7), `ControlLaw(dynamics).function`, at the nominal payload p_c; z integrates
with the law's z_next at `control_period` (the planner's discretisation). After t_f +
extra_time the run succeeds and the law keeps holding the final reference until the next
run. Without a trajectory (idle, after a cancel or a fault) the arm is held by gravity
compensation and damping, u = g(q, p_c) - hold_damping·q̇. Torques are clamped to ±tau_max.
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

from dataclasses import dataclass, field

import casadi as cs
import numpy as np

from sens_planner.closed_loop import ClosedLoop
from sens_planner.compiled import compiled
from sens_planner.control_law import CONTROL_PERIOD_S, TASK_DIM, Gains
from sens_planner.dynamics import Dynamics
from sens_planner.payload import NOMINAL, check_physical
from sens_planner.trajectory import Trajectory

RUNNING, SUCCEEDED, ABORTED, CANCELED = "running", "succeeded", "aborted", "canceled"
_ON_GRID_S = 1e-9  # a reference time this close to k·control_period uses the precomputed row


@dataclass(frozen=True)
class ControllerConfig:
    gains: Gains = field(default_factory=Gains.paper)
    payload_nominal: np.ndarray = field(default_factory=NOMINAL.copy)
    control_period: float = CONTROL_PERIOD_S  # s
    stale_timeout: float = 0.005  # s of stamp gap
    hold_damping: float = 5.0  # N·m·s/rad
    extra_time: float = 0.0  # s tracked after t_f before the run reports
    start_tolerance: float = 0.02  # rad, |q_start - q| per joint
    hold_when_idle: bool = True  # answer states with the damping hold while no run is running

    def __post_init__(self):
        object.__setattr__(self, "payload_nominal", check_physical(self.payload_nominal))
        for name in ("control_period", "stale_timeout"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0 s")
        for name in ("hold_damping", "extra_time", "start_tolerance"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0")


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
        loop = ClosedLoop(self.dynamics, self.config.control_period)
        self.law = loop.law.function  # the one control law, built once
        # One call per state: the law's Function applied symbolically (same expression graph)
        # and the closed loop's EE state X = [r_e, v_e], compiled to C (cached on disk): at
        # 1 kHz the interpreted graph would take most of the period.
        ins = [cs.SX.sym(self.law.name_in(i), self.law.sparsity_in(i)) for i in range(8)]
        X = loop.ee_state_sx(cs.vertcat(ins[0], ins[1]))
        self.step = compiled(
            cs.Function(
                "controller_step",
                ins,
                [*self.law(*ins), X],
                self.law.name_in(),
                [*self.law.name_out(), "X"],
            )
        )
        self.nq = loop.nq
        self.tau_max = self.dynamics.robot.tau_max
        self.run: Run | None = None  # running, or holding its final reference
        self.configure(self.config)
        self.last_stamp_ns: int | None = None
        self.answered_ns: int | None = None  # stamp of the last state given a command
        self.last_q: np.ndarray | None = None  # last valid joint positions

    def configure(self, config: ControllerConfig) -> None:
        """Use `config` from the next state on (gains, p_c and periods are inputs of the
        compiled law: nothing is rebuilt). ValueError while a trajectory runs."""
        if self.run is not None and self.run.status == RUNNING:
            raise ValueError("cannot reconfigure while a trajectory runs")
        self.config = config
        # Constant inputs of the law, converted once.
        self._p_c = cs.DM(config.payload_nominal)
        self._gains = cs.DM(config.gains.vector())
        self._dt = cs.DM(config.control_period)

    def reset(self) -> None:
        """Forget the run and the last state: the next state starts an independent history."""
        self.run, self.last_stamp_ns, self.answered_ns, self.last_q = None, None, None, None

    # ---- runs ------------------------------------------------------------------------------
    def check(self, traj: Trajectory) -> str | None:
        """Why `traj` cannot start from the current state, or None."""
        if self.run is not None and self.run.status == RUNNING:
            return "another trajectory is running"
        if self.last_q is None:
            return "no joint state received yet"
        return self.check_start(traj, self.last_q)

    def check_start(self, traj: Trajectory, q: np.ndarray) -> str | None:
        """Why `traj` cannot start from joints q, or None."""
        start = np.asarray(traj.start_joints, dtype=float).reshape(-1)
        if start.shape != (self.nq,) or not np.all(np.isfinite(start)):
            return f"start joints must be {self.nq} finite values"
        far = np.abs(start - q)
        if far.max() > self.config.start_tolerance:
            j = int(far.argmax())
            return (
                f"start joints are {far[j]:.4f} rad from the current joints on joint {j + 1} "
                f"(tolerance {self.config.start_tolerance} rad)"
            )
        return None

    def start(self, traj: Trajectory) -> Run:
        """Begin `traj` at the next joint state; ValueError with the reason if it cannot."""
        reason = self.check(traj)
        if reason is not None:
            raise ValueError(reason)
        end = traj.duration + self.config.extra_time
        self.run = Run(traj, self.config.control_period, end)
        return self.run

    def cancel(self, run: Run) -> None:
        if run is self.run and run.status == RUNNING:
            run.finish(CANCELED, Outcome(False, f"canceled at t = {run.t:.3f} s"))
            self.run = None

    def abort(self, reason: str) -> None:
        """End the running trajectory (if any) with `reason`; the arm goes to the damping hold."""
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
        self.last_q = q
        tracking = self.run is not None and self.run.t0_ns is not None
        if tracking and stamp_ns < previous:
            self.abort("joint state time went backwards (simulator reset?)")
        elif tracking and (stamp_ns - previous) * 1e-9 > self.config.stale_timeout:
            gap = (stamp_ns - previous) * 1e-9
            self.abort(f"stale joint state: {gap * 1e3:.1f} ms since the previous one")
        if self.run is None or (self.run.status != RUNNING and not self.config.hold_when_idle):
            return self._idle(q, v)
        return self._track(self.run, stamp_ns, q, v)

    def _idle(self, q: np.ndarray, v: np.ndarray):
        """The damping hold's answer, or None with hold_when_idle off."""
        return (self._hold(q, v), None, None) if self.config.hold_when_idle else None

    def _hold(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """u = g(q, p_c) - hold_damping·q̇, clamped."""
        g = np.asarray(self.dynamics.gravity(q, self.config.payload_nominal)).ravel()
        return np.clip(g - self.config.hold_damping * v, -self.tau_max, self.tau_max)

    def _reference(self, run: Run, t: float) -> np.ndarray:
        if t > run.traj.duration:
            return run.held
        k = round(t / self.config.control_period)
        if k < len(run.refs) and abs(t - k * self.config.control_period) < _ON_GRID_S:
            return run.refs[k]
        return run.traj.at([t], self.config.control_period)[0]

    def _track(self, run: Run, stamp_ns: int, q: np.ndarray, v: np.ndarray):
        cfg = self.config
        if run.t0_ns is None:  # the first state of the run: t = 0
            reason = self.check_start(run.traj, q)
            if reason is not None:
                self.abort(f"the arm moved before the start: {reason}")
                return self._idle(q, v)
            run.t0_ns = stamp_ns
        t = (stamp_ns - run.t0_ns) / 1e9
        ref = self._reference(run, t)
        out = self.step(q, v, run.z, ref, run.R_ref, self._p_c, self._gains, self._dt)
        tau, z_next, s, X = (np.asarray(o).ravel() for o in out)
        run.z, run.t = z_next, t
        run.tracking_error = float(np.linalg.norm(ref[:3] - s[:3]))
        if run.status == RUNNING:
            tbar = run.traj.spec.tbar
            if abs(t - tbar) < run.nearest_tbar[0]:
                run.nearest_tbar = (abs(t - tbar), X, t)
            if t >= run.end_time - 0.5 * cfg.control_period:
                run.finish(SUCCEEDED, self._outcome(run))
        return np.clip(tau, -self.tau_max, self.tau_max), np.r_[t, ref], np.r_[t, X]

    def _outcome(self, run: Run) -> Outcome:
        _, X, t_near = run.nearest_tbar
        tbar = run.traj.spec.tbar
        # v_e of a state is the velocity of the half step before it (semi-implicit Euler),
        # what the law tracks: compare it with ṡ_d half a step earlier, as `Trajectory.at`.
        desired = run.traj.at([tbar], self.config.control_period)[0]
        dr, dv = X[:3] - desired[:3], X[3:] - desired[TASK_DIM : TASK_DIM + 3]
        return Outcome(
            True,
            f"executed {run.end_time:.3f} s; at t̄ = {tbar:.3f} s (sample {t_near:.3f} s) "
            f"EE position error {np.linalg.norm(dr) * 1e3:.3f} mm, "
            f"velocity error {np.linalg.norm(dv) * 1e3:.3f} mm/s",
            dr,
            dv,
        )
