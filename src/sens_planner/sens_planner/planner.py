"""INIT (17) and OPT (16): plan a Bézier reference whose closed-loop sensitivity is minimal at t̄.

Two objectives of ᵡΠ_p(t̄) (docs/planning.md, "Which objective"):
  * "worst-case", the paper's norm (14): λmax(ᵡΠ W ᵡΠᵀ), the worst direction of the error
    ellipsoid. At t_f that is the payload mass's vertical gravity, which no trajectory removes.
  * "expected" (the default): the first-order expected squared error under the uniform
    sampling of the ellipsoid that campaigns use, tr(ᵡΠ W ᵡΠᵀ) / (n_p + 2), on the position
    (t_f), or on position and velocity·τ (t_w, τ = `velocity_time_scale` s). It is what users
    measure, and the final posture can lower it by a third.

A local solver started from INIT does not find a reorientation of a radian, so OPT is a global
search (`search_starts`): final orientations are screened by the static offset their min-snap
reference ends in, the best re-ranked on the sensitivity rollout, and local OPT runs from the
best few, in worker processes. Local OPT searches the trajectories that satisfy M a = b,
a = a_start + N z (N: orthonormal basis of the null space of M), for the smallest objective
of ᵡΠ_p(t̄), subject to the input tubes inside the torque limits, the joint tubes inside the
joint limits and the EE tilt within `max_tilt` at every time step. The constraints are
aggregated into one smooth maximum (Kreisselmeier-Steinhauser), an
upper bound of the true worst margin, so a feasible OPT is feasible step by step. Exact
gradients come from reverse-mode AD through the whole rollout; for λmax with eigenvector v,
∂λ = vᵀ (∂A) v, which is the gradient of vᵀ ᵡΠ b for a fixed parameter direction b, so the
cost's sweep runs through one sensitivity column (the closed loop's direction step) instead
of all ten; the trace is the sum of such terms over the rows (one sweep per row).
Optimization rollouts use `plan_dt` (5 ms by default); every reported figure is
re-evaluated on the 1 kHz loop that the controller runs.
"""

from __future__ import annotations

import multiprocessing
import queue
import signal
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from functools import cached_property

import casadi as cs
import nlopt
import numpy as np
from scipy.stats import qmc

from sens_core import limits
from sens_core.bezier import affine_parametrization
from sens_core.closed_loop import ClosedLoop, Rollout
from sens_core.control_law import REF_DIM, TASK_DIM, Gains
from sens_core.dynamics import Dynamics
from sens_core.payload import N_PARAMS, UncertainPayload
from sens_core.processes import exit_with_parent
from sens_core.robot import DEFAULT_ROBOT, Robot
from sens_core.trajectory import TBAR_FINAL, Trajectory, TrajectorySpec, tilt_cosine
from sens_core.tubes import expected_squared_error, mean_error, sensitivity_norm, tube_radii

SOLVERS = {
    "gradient": nlopt.LD_SLSQP,
    "mma": nlopt.LD_MMA,
    "ccsaq": nlopt.LD_CCSAQ,
    "cobyla": nlopt.LN_COBYLA,
}
WORST_CASE, EXPECTED = "worst-case", "expected"


# Where random targets are drawn (m, base frame): in front of the robot, table height and up.
RANDOM_TARGET_BOX = ([0.30, -0.35, 0.20], [0.60, 0.35, 0.55])
ACTIVE_MARGIN = 0.05  # constraints this far (fraction of the limit) from active are screened
# A waypoint plan (t_w) converges more slowly than a final-time one: its local OPT gets this
# many times max_iterations (Traj3's cost: 0.90 of INIT's after 30 iterations, 0.70 after 60;
# Traj1's: 0.50 after 20, 0.48 after 30).
WAYPOINT_ITERATIONS = 3


def _algorithm(solver: str) -> int:
    """The nlopt algorithm of a solver name, or PlanningError."""
    if solver not in SOLVERS:
        raise PlanningError(f"unknown solver {solver!r}; choose from {', '.join(SOLVERS)}")
    return SOLVERS[solver]


def norm_rows(spec: TrajectorySpec) -> slice:
    """Rows of X = [r_e, v_e] whose sensitivity the norm (14) measures at t̄.

    As in the paper's Sect. IV: the EE position for t̄ = t_f (Traj1, Traj2: at rest on the
    target), position and linear velocity for t̄ = t_w (Traj3: passing with a velocity).
    """
    return slice(0, 3) if spec.tbar_kind == TBAR_FINAL else slice(0, 6)


class Objective:
    """What OPT minimises of the sensitivity at t̄, ᵡΠ(t̄)'s rows `norm_rows`: its name (the
    one requests, files and the CLI use), the rows' weights, its value for a weighted
    sensitivity X, and the directions of its gradient (every objective here is a sum of
    terms vᵀ X W Xᵀ v, scaled)."""

    name: str

    def weights(self, spec: TrajectorySpec, time_scale: float) -> np.ndarray:
        return np.ones(norm_rows(spec).stop)

    def value(self, X: np.ndarray, W: np.ndarray) -> float:
        raise NotImplementedError

    def of(self, evaluation: Evaluation) -> float:
        """Its value at t̄ of an evaluated trajectory."""
        raise NotImplementedError

    def gradient_terms(self, X: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, float]:
        """(the v of its terms as rows, their scale)."""
        raise NotImplementedError


class WorstCase(Objective):
    """The paper's norm (14): λmax of X W Xᵀ, position and velocity as they are."""

    name = WORST_CASE

    def value(self, X, W):
        return float(sensitivity_norm(X, W))

    def of(self, evaluation):
        return evaluation.norm

    def gradient_terms(self, X, W):
        _, vecs = np.linalg.eigh(X @ W @ X.T)
        return vecs[:, -1:].T, 1.0  # λmax's eigenvector


class Expected(Objective):
    """The first-order expected squared error over the ellipsoid, tr(X W Xᵀ)/(n + 2); at t_w
    E(‖Δr‖² + τ²‖Δv‖²): the velocity rows weighted by τ (s)."""

    name = EXPECTED

    def weights(self, spec, time_scale):
        w = super().weights(spec, time_scale)
        w[3:] = time_scale
        return w

    def value(self, X, W):
        return float(expected_squared_error(X, W))

    def of(self, evaluation):
        return evaluation.expected

    def gradient_terms(self, X, W):
        return np.eye(X.shape[0]), 1.0 / (N_PARAMS + 2)  # e_i


_OBJECTIVES = {o.name: o for o in (Expected(), WorstCase())}
OBJECTIVES = tuple(_OBJECTIVES)  # their names, the default first


def objective_named(name: str) -> Objective:
    """The objective of a name, or PlanningError naming the known ones."""
    if name not in _OBJECTIVES:
        raise PlanningError(f"unknown objective {name!r}; choose from {', '.join(OBJECTIVES)}")
    return _OBJECTIVES[name]


class PlanningError(ValueError):
    """A request the planner cannot satisfy (unreachable, infeasible limits, ...)."""


@dataclass(frozen=True)
class Progress:
    iteration: int
    cost: float  # objective at t̄ relative to INIT's
    worst_constraint: float  # smooth max of the normalized constraints (<= 0: feasible)
    elapsed: float
    stage: str = "opt"  # "search": screening final postures; "opt": local OPT


@dataclass(frozen=True)
class PlannerConfig:
    robot: str = DEFAULT_ROBOT  # the arm (robot.py)
    gains: Gains = field(default_factory=Gains.paper)
    payload: UncertainPayload = field(default_factory=UncertainPayload)
    plan_dt: float = 5e-3
    objective: str = EXPECTED
    velocity_time_scale: float = 3.0  # s: τ of the expected objective at t_w (docs/planning.md)
    solver: str = "gradient"
    max_iterations: int = 20  # per local OPT; WAYPOINT_ITERATIONS times that at t_w
    time_budget: float = 60.0  # s
    ftol_rel: float = 1e-5  # stop when an iteration improves the norm by less than this
    ks_rho: float = 200.0
    joint_margin: float = 0.05  # rad kept from each joint limit
    # Fraction of each joint's speed limit OPT keeps free on the nominal run (its constraint;
    # with 10 % kept, 1 of 30 Traj1 runs aborted at 2.18 of 2.175 rad/s; with 20 %, none).
    # Not a guarantee: an OPT result is also run at the payloads its first-order speed tubes
    # say are worst (`perturbed_speed_peak`) and dropped when a joint leaves its limit there.
    speed_margin: float = 0.20
    # OPT's snap cost (17) may grow to this many times its start's: without a bound the
    # optimizer buys sensitivity with high-frequency references (snap x1000) that the 5 ms
    # planning loop does not resolve and a real arm would not follow.
    max_snap_ratio: float = 25.0
    # Global search: final orientations screened (quasi-random, up to max_rotation rad from
    # the start's), re-ranked on the sensitivity rollout, local OPT starts (INIT among them
    # when it ranks), and the worker processes that run them (0: in this process).
    search_orientations: int = 256
    search_rollouts: int = 12
    search_starts: int = 2
    max_rotation: float = 1.6
    workers: int = 2


@dataclass
class Evaluation:
    """A trajectory rolled out on the nominal closed loop, with its tubes (15)."""

    rollout: Rollout
    tbar_index: int
    norm: float  # (14) at t̄
    expected: float  # E‖ΔX(t̄)‖² of the expected objective (weighted rows), m²
    mean_error: float  # first-order E‖Δr(t̄)‖ over the ellipsoid, m
    mean_velocity_error: float  # first-order E‖Δv(t̄)‖, m/s
    ee_tube: np.ndarray  # (N, 6) radii of [r_e, v_e]
    torque_tube: np.ndarray  # (N, 7)
    joint_tube: np.ndarray  # (N+1, 7)
    torque_margin: float  # min over t, i of (U_i - |u_i| - r_i) / U_i
    joint_margin: float  # min over t, i of the distance of q_i ± r_i to its limits, rad
    speed_margin: float  # min over t, i of ((1 - speed_margin) V_i - |q̇_i|) / V_i, nominal
    tilt: float  # largest tilt of the reference's EE z-axis from its start direction, rad
    p_nominal: np.ndarray  # p_c of the sensitivities
    tilt_ok: bool = True

    @property
    def tube_at_tbar(self) -> np.ndarray:
        return self.ee_tube[self.tbar_index]

    @property
    def constraints_ok(self) -> bool:
        return (
            self.torque_margin >= 0
            and self.joint_margin >= 0
            and self.speed_margin >= 0
            and self.tilt_ok
        )

    def cost(self, objective: str) -> float:
        return objective_named(objective).of(self)


def speed_warning(peak: float) -> str:
    """What a speed peak over 1 (`Planner.perturbed_speed_peak`) means for a user."""
    return (
        f"at the payload ellipsoid's worst points the joint speeds reach {peak:.2f}x their "
        "limits: runs with such payloads may abort (no better trajectory was found)"
    )


@dataclass
class PlanResult:
    """INIT, the returned trajectory (INIT or OPT) and both evaluated on the 1 kHz loop."""

    init: Trajectory
    trajectory: Trajectory
    init_evaluation: Evaluation
    evaluation: Evaluation
    solve_seconds: float


# The tilt limit's check on the 1 kHz reference allows this much over the planned bound
# (rad): the optimizer keeps it on the 5 ms samples of the reference.
TILT_TOLERANCE = 1e-3


class Planner:
    """Frozen models + configuration; `init`, `evaluate` and `optimize` are the operations.

    With `config.workers` > 0 the planner owns a pool of worker processes for the local
    OPTs of the global search, started at the first OPT: `close()` (or `with`) stops it.
    """

    def __init__(self, config: PlannerConfig | None = None, dynamics: Dynamics | None = None):
        self.config = config or PlannerConfig()
        objective_named(self.config.objective)
        self.dynamics = dynamics or Dynamics(
            Robot(self.config.robot), payload_placement=self.config.payload.placement
        )
        self.robot = self.dynamics.robot
        self.exec_loop = ClosedLoop(self.dynamics)  # the controller's 1 kHz
        self.plan_loop = self.exec_loop.at_step(self.config.plan_dt)  # the same Functions
        self._workers: _Workers | None = None

    def warm_up(self) -> None:
        """Load the compiled code now (seconds, otherwise in the first plan, where a stop
        cannot reach it yet) and start OPT's worker processes (they load in the background)."""
        traj = self._warm_up_reference()
        self.evaluate(traj)
        self._evaluate_on(traj, self.plan_loop)
        if self.config.workers > 0 and self.config.search_starts > 1:
            self._worker_pool()

    def _warm_up_reference(self) -> Trajectory:
        """Traj1's INIT from the ready pose: what loading the compiled code runs once."""
        ready = self.robot.ready_joints
        start, _ = self.start_pose(ready)
        return self.min_snap(TrajectorySpec.preset("traj1", start), ready)

    def close(self) -> None:
        if self._workers is not None:
            self._workers.close()
            self._workers = None

    def __enter__(self) -> Planner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- problem set-up ------------------------------------------------------------------
    def start_pose(self, start_joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q0 = self.robot.check_joints(start_joints)
        pos, R = self.dynamics.ee_pose(q0)
        return np.asarray(pos).ravel(), np.asarray(R)

    def check(
        self, spec: TrajectorySpec, start_joints: np.ndarray, method="init", solver=None
    ) -> np.ndarray:
        """The cheap checks of a request (milliseconds): the start joints, or PlanningError
        (InvalidInput for a target out of this arm's reach)."""
        q0 = self.robot.check_joints(start_joints)
        limits.check_reach("target", spec.target, self.robot)
        if np.linalg.norm(spec.start_position - self.start_pose(q0)[0]) > 1e-9:
            raise PlanningError("spec start position is not the EE position at the start joints")
        if method not in ("init", "opt"):
            raise PlanningError(f"unknown method {method!r}; choose init or opt")
        _algorithm(solver or self.config.solver)
        return q0

    def random_targets(self, n: int, seed: int, start_joints=None) -> list[np.ndarray]:
        """n targets drawn uniformly in RANDOM_TARGET_BOX (m, base frame) whose INIT from
        start_joints exists and keeps the torque and joint limits (the paper's random set)."""
        rng = np.random.default_rng(seed)
        start_joints = self.robot.ready_joints if start_joints is None else start_joints
        start, _ = self.start_pose(start_joints)
        targets: list[np.ndarray] = []
        while len(targets) < n:
            target = rng.uniform(*RANDOM_TARGET_BOX)
            try:
                ev = self.evaluate(self.init(TrajectorySpec(start, target), start_joints))
            except PlanningError:
                continue
            if ev.joint_margin > 0 and ev.torque_margin > 0:
                targets.append(target)
        return targets

    def min_snap(self, spec: TrajectorySpec, start_joints: np.ndarray) -> Trajectory:
        """The minimum-snap reference of spec (17), unchecked; PlanningError if none."""
        _, R_ref = self.start_pose(start_joints)
        spline = spec.spline()
        try:
            coeffs = spline.min_cost(*spec.constraints(spline))
        except ValueError as err:
            raise PlanningError(f"boundary conditions: {err}") from err
        return Trajectory(
            spline,
            coeffs,
            start_joints,
            R_ref,
            spec,
            self.config.gains.integral,
            "init",
            robot=self.robot.name,
        )

    def init(self, spec: TrajectorySpec, start_joints: np.ndarray) -> Trajectory:
        """INIT (17): minimum snap subject to M a = b, nominal torques checked on the 1 kHz loop."""
        traj = self.min_snap(spec, self.check(spec, start_joints))
        ev = self.evaluate(traj)
        worst = np.abs(ev.rollout.u).max(axis=0) / self.robot.tau_max
        if worst.max() > 1.0:
            raise PlanningError(
                "INIT needs more torque than the Panda has (peak "
                f"{worst.max():.0%} of the limit on joint {worst.argmax() + 1}): "
                "a longer duration or a nearer target"
            )
        return traj

    def evaluate(self, traj: Trajectory, dt: float | None = None) -> Evaluation:
        """Nominal closed loop of traj at dt (default: the 1 kHz execution loop) and its tubes."""
        loop = self.exec_loop if dt is None else self.exec_loop.at_step(dt)
        return self._evaluate_on(traj, loop)

    def _evaluate_on(self, traj: Trajectory, loop: ClosedLoop) -> Evaluation:
        refs = traj.references(loop.dt)
        x0 = np.r_[traj.start_joints, np.zeros(loop.nx - self.robot.nq)]
        ro = loop.simulate(x0, refs, traj.reference_orientation, *self._law_inputs())
        if not (np.all(np.isfinite(ro.x)) and np.all(np.isfinite(ro.Pi))):
            raise PlanningError("the nominal closed loop diverges on this reference")
        return self._evaluation(ro, int(round(traj.spec.tbar / loop.dt)), traj)

    def _law_inputs(self):
        return self.config.payload.nominal, self.config.gains.vector()

    def _evaluation(self, ro: Rollout, k_bar: int, traj: Trajectory) -> Evaluation:
        W = self.config.payload.W
        robot, spec = self.robot, traj.spec
        torque_tube = tube_radii(ro.Theta, W)
        joint_tube = tube_radii(ro.Pi[:, : robot.nq], W)
        torque_margin = np.min((robot.tau_max - np.abs(ro.u) - torque_tube) / robot.tau_max)
        q = ro.q
        joint_margin = np.min(
            np.minimum(q - joint_tube - robot.q_min, robot.q_max - q - joint_tube)
        )
        v = ro.x[:, robot.nq : 2 * robot.nq]
        speed_margin = np.min(1 - self.config.speed_margin - np.abs(v) / robot.v_max)
        rows = norm_rows(spec)
        S = ro.XPi[k_bar]
        weights = _OBJECTIVES[EXPECTED].weights(spec, self.config.velocity_time_scale)
        tilt = traj.max_tilt(ro.t[1] - ro.t[0])
        return Evaluation(
            rollout=ro,
            tbar_index=k_bar,
            norm=float(sensitivity_norm(S[rows], W)),
            expected=float(expected_squared_error(weights[:, None] * S[rows], W)),
            mean_error=mean_error(S[:3], W),
            mean_velocity_error=mean_error(S[3:6], W),
            ee_tube=tube_radii(ro.XPi, W),
            torque_tube=torque_tube,
            joint_tube=joint_tube,
            torque_margin=float(torque_margin),
            joint_margin=float(joint_margin),
            speed_margin=float(speed_margin),
            tilt=tilt,
            p_nominal=self.config.payload.nominal,
            tilt_ok=spec.max_tilt is None or tilt <= spec.max_tilt + TILT_TOLERANCE,
        )

    def plan(
        self,
        spec: TrajectorySpec,
        start_joints: np.ndarray,
        method: str = "opt",
        solver: str | None = None,
        progress: Callable[[Progress], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        time_budget: float | None = None,
    ) -> PlanResult:
        """INIT, then OPT when method is "opt"; both evaluated, the result's info filled in."""
        self.check(spec, start_joints, method, solver)
        start = time.perf_counter()
        init = self.init(spec, start_joints)
        init_ev = self.evaluate(init)
        if init_ev.joint_margin < 0:
            raise PlanningError("INIT leaves the joint limits: choose another target or start")
        if not init_ev.tilt_ok:  # max_tilt > 0 with a fixed final orientation beyond it
            raise PlanningError(
                f"INIT tilts the EE by {np.degrees(init_ev.tilt):.1f}° > max_tilt "
                f"{np.degrees(spec.max_tilt):.1f}°: a final orientation within the limit"
            )
        traj, ev = init, init_ev
        if method == "opt":
            traj, ev = self.search(init, init_ev, solver, progress, should_stop, time_budget)
        if "speed_peak" not in traj.info:  # INIT: checked like OPT's results, and reported
            traj.info.update(speed_peak=self.perturbed_speed_peak(traj, ev))
        solve_seconds = time.perf_counter() - start
        objective = self.config.objective
        traj.info.update(
            objective=objective,
            norm_init=init_ev.norm,
            norm=ev.norm,
            cost_init=init_ev.cost(objective),
            cost=ev.cost(objective),
            expected_error_init=init_ev.mean_error,
            expected_error=ev.mean_error,
            tube_radius=ev.tube_at_tbar[:3].tolist(),
            solve_seconds=solve_seconds,
            constraints_ok=ev.constraints_ok,
            payload=self.config.payload.to_record(),  # p_c and the ellipsoid planned for
        )
        return PlanResult(init, traj, init_ev, ev, solve_seconds)

    # ---- global search -------------------------------------------------------------------
    def search(
        self,
        init: Trajectory,
        init_ev: Evaluation | None = None,
        solver: str | None = None,
        progress: Callable[[Progress], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        time_budget: float | None = None,
    ) -> tuple[Trajectory, Evaluation]:
        """OPT: local OPT from the best starts (`starts`), the best result on the 1 kHz loop.

        The result is the feasible trajectory of lowest objective among the local OPTs and
        INIT (INIT when nothing is better), with its 1 kHz evaluation.
        """
        cfg = self.config
        budget = cfg.time_budget if time_budget is None else time_budget
        if not (np.isfinite(budget) and budget > 0):
            raise PlanningError(f"time budget must be a positive number of s, got {budget}")
        solver = solver or cfg.solver
        _algorithm(solver)
        start = time.perf_counter()
        workers = self._worker_pool() if cfg.workers > 0 and cfg.search_starts > 1 else None
        starts = self.starts(init, should_stop)
        if progress is not None:
            progress(Progress(0, starts[0][1], 1.0, time.perf_counter() - start, "search"))
        remaining = max(budget - (time.perf_counter() - start), 1e-3)
        if workers is not None:
            results = workers.optimize(starts, solver, progress, should_stop, remaining, start)
        else:
            results = []
            for k, (traj, scale) in enumerate(starts):
                if should_stop is not None and should_stop():
                    break
                share = max(budget - (time.perf_counter() - start), 1e-3) / (len(starts) - k)
                report = _scaled_progress(progress, scale, start)
                results.append(self.optimize(traj, solver, report, should_stop, share))
        init_ev = init_ev or self.evaluate(init)
        best, best_ev = init, init_ev
        objective = cfg.objective
        for traj in results:
            ev = self.evaluate(traj)
            if ev.constraints_ok and ev.cost(objective) < best_ev.cost(objective):
                traj.info.update(speed_peak=self.perturbed_speed_peak(traj, ev))
                if traj.info["speed_peak"] <= 1.0:
                    best, best_ev = traj, ev
        best.info.update(search_starts=len(starts))
        return best, best_ev

    def perturbed_speed_peak(self, traj: Trajectory, ev: Evaluation) -> float:
        """Largest |q̇_i| / V_i of the closed loop with the payload at the ellipsoid's worst
        points for the joint speeds: for each joint i, where its first-order speed tube comes
        nearest the limit, Δp = ±W s / √(sᵀ W s) with s = ∂q̇_i/∂p there (14 nominal-cost
        runs; a few joints chosen by the tube missed Traj1's worst one).

        The first-order tube alone misjudges: Traj1's INIT tube exceeds the limits by 41 %
        and no run aborts (true-payload peak 0.77), while a random target's OPT whose tube
        exceeds them 6-fold diverges (peak 5.4) and 20 of 30 of its runs aborted.
        """
        robot, loop, ro = self.robot, self.exec_loop, ev.rollout
        W = self.config.payload.W
        p_c, gains = self._law_inputs()
        v, S = ro.v, ro.Pi[:, robot.nq : 2 * robot.nq]
        reach = (np.abs(v) + tube_radii(S, W)) / robot.v_max
        refs = traj.references(loop.dt)
        run = loop.rollout_function(len(refs), sensitivity=False)
        x0 = np.r_[traj.start_joints, np.zeros(loop.nx - robot.nq)]
        peak = float(np.max(np.abs(v) / robot.v_max))
        for i in range(robot.nq):
            s = S[int(np.argmax(reach[:, i])), i]
            dp = W @ s / np.sqrt(s @ W @ s + 1e-300)
            for sign in (1.0, -1.0):
                xs = np.asarray(
                    run(
                        x0, refs.T, traj.reference_orientation, p_c + sign * dp, p_c, gains, loop.dt
                    )[0]
                )
                speeds = np.abs(xs[robot.nq : 2 * robot.nq]).T / robot.v_max
                peak = max(peak, float(np.max(speeds)) if np.all(np.isfinite(xs)) else np.inf)
        return peak

    def starts(
        self, init: Trajectory, should_stop: Callable[[], bool] | None = None
    ) -> list[tuple[Trajectory, float]]:
        """The local OPTs' starts, best first, with their objective relative to INIT's.

        Candidates: INIT, and the min-snap references to quasi-random final orientations
        within `max_rotation` of the start's (about the z-axis only with max_tilt = 0). Stage
        1 ranks them by the static offset K_s e = J_s B⁻¹ Δg where their nominal run stops
        (at t̄), which needs only the nominal loop; stage 2 re-ranks the best on the
        sensitivity rollout (plan_dt), keeping those that meet the constraints there.
        A spec with a fixed final orientation leaves INIT as the only start.
        """
        cfg, spec = self.config, init.spec
        if spec.final_orientation is not None or cfg.search_starts <= 1:
            return [(init, 1.0)]
        loop = self.plan_loop
        q0, R_ref = init.start_joints, init.reference_orientation
        # The min-snap reference is affine in the final orientation φ (b of M a = b is), and
        # so are its samples: a(φ) = a_0 + Σ_k φ_k G_k, refs(φ) likewise, from 4 solves.
        axes = [2] if spec.max_tilt == 0 else [0, 1, 2]
        zero = self.min_snap(replace(spec, final_orientation=np.zeros(3)), q0)
        G = np.array(
            [
                self.min_snap(replace(spec, final_orientation=np.eye(3)[k]), q0).coeffs
                - zero.coeffs
                for k in axes
            ]
        )

        def samples(coeffs):
            return replace(zero, coeffs=coeffs).references(loop.dt, until=spec.tbar)

        refs_0, refs_G = samples(zero.coeffs), np.array([samples(g) for g in G])
        c_max = -1.0 if spec.max_tilt is None else np.cos(spec.max_tilt)
        candidates, refs = [init], [init.references(loop.dt, until=spec.tbar)]
        for phi in self._orientations(spec):
            r = refs_0 + np.tensordot(phi[axes], refs_G, 1)
            if c_max > -1.0 and tilt_cosine(r[:, 3:6].T).min() < c_max - 1e-9:
                continue
            coeffs = zero.coeffs + phi[axes] @ G
            phi_spec = replace(spec, final_orientation=phi)
            candidates.append(replace(zero, coeffs=coeffs, spec=phi_spec, info={}))
            refs.append(r)
        # Stage 1: where each nominal run is at t̄, and the static offset's objective there.
        x0 = np.r_[q0, np.zeros(loop.nx - self.robot.nq)]
        p_c, gains = self._law_inputs()
        q_bar = []
        for r in refs:
            if should_stop is not None and should_stop():
                raise PlanningError("stopped")
            q_bar.append(loop.nominal_states(x0, r[:-1], R_ref, p_c, gains)[-1, : self.robot.nq])
        S = self._static_offsets(np.array(q_bar), R_ref)
        W = cfg.payload.W
        finite = np.all(np.isfinite(S), axis=(1, 2))  # a nominal run that diverged: no
        objective = objective_named(cfg.objective)
        static = np.array(
            [objective.value(s, W) if f else np.inf for s, f in zip(S, finite, strict=True)]
        )
        best = list(np.argsort(static)[: cfg.search_rollouts])
        ranked = [candidates[i] for i in (best if 0 in best else [0, *best])]
        # Stage 2: the objective on the sensitivity rollout, feasible candidates only.
        scored = []
        weights = objective.weights(spec, cfg.velocity_time_scale)
        for traj in ranked:
            try:
                ev = self._evaluate_on(traj, loop)
            except PlanningError:  # diverges
                continue
            S_bar = weights[:, None] * ev.rollout.XPi[ev.tbar_index, norm_rows(spec)]
            if traj is init or ev.constraints_ok:
                scored.append((objective.value(S_bar, W), traj))
        init_value = next((v for v, t in scored if t is init), None)
        if init_value is None:  # INIT diverges at plan_dt: nothing to rank against
            return [(init, 1.0)]
        scored.sort(key=lambda vt: vt[0])
        return [(t, v / init_value) for v, t in scored[: cfg.search_starts]]

    def _orientations(self, spec: TrajectorySpec) -> np.ndarray:
        """Final rotation vectors to screen: a scrambled Sobol set in the ball |φ| ≤
        max_rotation, or on the z-axis segment with max_tilt = 0 (same set every call)."""
        n, r = self.config.search_orientations, self.config.max_rotation
        u = qmc.Sobol(3, seed=0).random(n)
        if spec.max_tilt == 0:
            return np.c_[np.zeros((n, 2)), r * (2 * u[:, 0] - 1)]
        direction = qmc.MultivariateNormalQMC(np.zeros(3), seed=0).random(n)
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        return direction * (r * np.cbrt(u[:, :1]))

    @cached_property
    def _static_offset_function(self) -> cs.Function:
        """(q, R_ref, p_c, K_s) -> ∂e/∂p (3 x 10) of the static offset K_s e = J_s B⁻¹ Δg at q.

        At rest the law (6) with the nominal p_c balances the true gravity when
        (J_s B_c⁻¹)† K_s e = ... i.e. K_s e = J_s B_c⁻¹ (g(q, p) - g(q, p_c)) (BRIEF)."""
        dyn, nq = self.dynamics, self.robot.nq
        q, p = cs.SX.sym("q", nq), cs.SX.sym("p", N_PARAMS)
        R_ref, K_s = cs.SX.sym("R_ref", 3, 3), cs.SX.sym("K_s", TASK_DIM)
        J = dyn.task_jacobian_sx(q, R_ref)
        dg = cs.jacobian(dyn.gravity_sx(q, p), p)
        e = cs.solve(dyn.mass_matrix_sx(q, p), dg)
        S = (J @ e)[:3, :] / K_s[:3]
        return cs.Function("static_offset", [q, R_ref, p, K_s], [S])

    def _static_offsets(self, q: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
        """Static-offset sensitivities (n, 3, 10) at the configurations q (n, nq)."""
        n = len(q)
        f = self._static_offset_function.map(n)
        p_c, K_s = self.config.payload.nominal, self.config.gains.K_s
        out = np.asarray(f(q.T, R_ref, p_c, K_s))  # (3, 10 n)
        return out.reshape(3, n, N_PARAMS).transpose(1, 0, 2)

    def _worker_pool(self) -> _Workers:
        if self._workers is None:
            self._workers = _Workers(self.config)
        return self._workers

    # ---- local OPT -----------------------------------------------------------------------
    def optimize(
        self,
        init: Trajectory,
        solver: str | None = None,
        progress: Callable[[Progress], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        time_budget: float | None = None,
    ) -> Trajectory:
        """Local OPT (16) from `init` (any start meeting its spec); the best feasible
        trajectory found, or the start when nothing feasible is better."""
        cfg = self.config
        solver = solver or cfg.solver
        time_budget = cfg.time_budget if time_budget is None else time_budget
        if not (np.isfinite(time_budget) and time_budget > 0):
            raise PlanningError(f"time budget must be a positive number of s, got {time_budget}")
        algorithm = _algorithm(solver)
        problem = _OptProblem(self, init)
        z0 = np.zeros(problem.n_z)
        opt = nlopt.opt(algorithm, problem.n_z)
        start = time.perf_counter()
        best = {"z": z0, "cost": 1.0}
        iteration = 0

        def objective(z, grad):
            nonlocal iteration
            if should_stop is not None and should_stop():
                raise nlopt.ForcedStop
            cost, g = problem.cost(z, grad.size > 0)
            if grad.size:
                grad[:] = g
            iteration += 1
            worst = max(c(z, False)[0] for c in constraints)
            if worst <= 0 and cost < best["cost"]:
                best.update(z=z.copy(), cost=cost)
            if progress is not None:
                progress(Progress(iteration, cost, worst, time.perf_counter() - start))
            return cost

        constraints = (problem.tube_constraint, problem.nominal_constraint, problem.smoothness)

        def nlopt_constraint(function):
            def value(z, grad):
                v, g = function(z, grad.size > 0)
                if grad.size:
                    grad[:] = g
                return v

            return value

        opt.set_min_objective(objective)
        for function in constraints:
            opt.add_inequality_constraint(nlopt_constraint(function), 1e-6)
        opt.set_lower_bounds(-problem.z_bound)
        opt.set_upper_bounds(problem.z_bound)
        waypoint = init.spec.tbar_kind != TBAR_FINAL
        opt.set_maxeval(cfg.max_iterations * (WAYPOINT_ITERATIONS if waypoint else 1))
        opt.set_maxtime(time_budget)
        opt.set_ftol_rel(cfg.ftol_rel)
        if solver == "cobyla":
            opt.set_initial_step(0.2 * problem.z_bound)
        try:
            opt.optimize(z0)
        except (nlopt.ForcedStop, nlopt.RoundoffLimited, RuntimeError):
            pass  # keep the best feasible point found so far
        final = init.spec.final_orientation
        return Trajectory(
            init.spline,
            problem.coeffs(best["z"]),
            init.start_joints,
            init.reference_orientation,
            init.spec,
            init.integral,
            "opt",
            {
                "iterations": iteration,
                "solver": solver,
                "final_orientation": None if final is None else final.tolist(),
            },
            init.robot,
        )


def _scaled_progress(progress, scale: float, start: float):
    """progress of a local OPT whose start's objective is `scale` times INIT's: costs
    reported relative to INIT, times from `start`."""
    if progress is None:
        return None
    offset = time.perf_counter() - start

    def report(p: Progress):
        progress(Progress(p.iteration, p.cost * scale, p.worst_constraint, p.elapsed + offset))

    return report


def stacked_tube_radii(stacked, rows: int, W: np.ndarray):
    """Tube radii (rows, N) of N horizontally stacked (rows x 10) sensitivities S_k, (15):
    r_i² = (S W Sᵀ)_ii = Σ_j W_jj S_ij² + Σ_j S_ij Σ_k≠j W_jk S_ik (the second sum only for
    an ellipsoid that is not the paper's axis-aligned box)."""
    sq = cs.reshape(stacked**2, rows * N_PARAMS, -1)  # block k -> column k
    r_sq = cs.DM(np.kron(np.diag(W)[None, :], np.eye(rows))) @ sq
    off_diagonal = W - np.diag(np.diag(W))
    if np.any(off_diagonal):
        S = cs.reshape(stacked, rows * N_PARAMS, -1)  # vec(S_k) in column k
        SW = cs.DM(np.kron(off_diagonal, np.eye(rows))) @ S  # vec(S_k W_off)
        r_sq += cs.DM(np.kron(np.ones((1, N_PARAMS)), np.eye(rows))) @ (S * SW)
    return cs.sqrt(r_sq + 1e-30)


class _OptProblem:
    """The CasADi graph of local OPT from one start: z -> (ᵡΠ_p(t̄), aggregated constraint).

    The start is the min-snap reference of its spec (INIT, or a reoriented one of the search).
    """

    def __init__(self, planner: Planner, init: Trajectory):
        cfg, robot = planner.config, planner.robot
        loop = planner.plan_loop
        self.planner = planner
        spline, spec = init.spline, init.spec
        M, b = spec.constraints(spline)
        _, N = affine_parametrization(M, b)
        # Decision variables w, whitened by the snap cost (17): with S = NᵀHN = V Λ Vᵀ and
        # a = a_start + N V Λ^(-1/2) w, the snap cost is J_start + |w|² (the start is its
        # minimum), so a unit step in w is the same snap increase in every direction, and the
        # bound J ≤ max_snap_ratio · J_start is the ball |w|² ≤ (max_snap_ratio - 1) J_start.
        H = spline.cost_matrix(4)
        lam, V = np.linalg.eigh(N.T @ H @ N)
        if lam[0] <= 1e-12 * lam[-1]:
            raise PlanningError("the boundary conditions leave a snap-free direction: no OPT")
        self.a_init = init.coeffs
        self.N = N @ (V / np.sqrt(lam))
        self.n_z = self.N.shape[1]
        self._snap_init = float(init.coeffs @ H @ init.coeffs)
        self._w_radius_sq = (cfg.max_snap_ratio - 1.0) * self._snap_init
        self.z_bound = np.full(self.n_z, np.sqrt(self._w_radius_sq))
        dt = loop.dt
        times = dt * np.arange(int(round(spec.duration / dt)) + 1)
        n_steps = times.size
        k_bar = int(round(spec.tbar / dt))
        basis = [cs.DM(spline.basis(times, k).T) for k in range(3)]  # (n_points, N)

        z = cs.MX.sym("z", self.n_z)
        a = cs.DM(self.a_init) + cs.DM(self.N) @ z
        Ct = cs.reshape(a, TASK_DIM, spline.n_points)  # Cᵀ: column-major view of row-major C
        refs = cs.vertcat(*[Ct @ B for B in basis])
        assert refs.shape == (REF_DIM, n_steps)
        x0 = np.r_[init.start_joints, np.zeros(loop.nx - robot.nq)]
        p_c, gains = planner._law_inputs()
        rollout = loop.rollout_function(n_steps, sensitivity=True)
        xs, Pis, us, Thetas, _, XPis = rollout(
            x0, np.zeros((loop.nx, N_PARAMS)), refs, init.reference_orientation, p_c, gains, dt
        )
        XPi_bar = XPis[norm_rows(spec), k_bar * N_PARAMS : (k_bar + 1) * N_PARAMS]
        W = cfg.payload.W

        def radii(stacked, rows):
            return stacked_tube_radii(stacked, rows, W)

        U = cs.DM(robot.tau_max)
        r_u = radii(Thetas, robot.nq)
        g_torque = cs.vertcat((us + r_u) / U - 1, (-us + r_u) / U - 1)
        q = xs[: robot.nq, :]
        r_q = radii(Pis[: robot.nq, :], robot.nq)  # rows 0..nq-1 of every block
        span = cs.DM(robot.q_max - robot.q_min)
        q_hi = cs.DM(robot.q_max - cfg.joint_margin)
        q_lo = cs.DM(robot.q_min + cfg.joint_margin)
        g_joint = cs.vertcat((q + r_q - q_hi) / span, (q_lo - q + r_q) / span)
        tube = _smooth_max(cs.vertcat(cs.vec(g_torque), cs.vec(g_joint)), cfg.ks_rho)

        # The nominal run's constraints (joint speeds, tilt) have their own gradient: the
        # speed bound is the one active at most OPT points, and its reverse sweep goes through
        # the direction step (pi = 0) instead of the full sensitivity step, ~1/5 the work.
        zeros = np.zeros(loop.nx)
        step_ins = (init.reference_orientation, p_c, gains, dt)

        def nominal_constraint(states):
            v = states[robot.nq : 2 * robot.nq, :]
            V = cs.DM((1 - cfg.speed_margin) * robot.v_max)
            G = [cs.vec(v / V - 1), cs.vec(-v / V - 1)]
            if spec.max_tilt is not None and 0 < spec.max_tilt < np.pi:
                # The reference's tilt on every sample; the loop tracks it to 1e-6 (docs/planning).
                c_max = np.cos(spec.max_tilt)
                G.append(cs.vec((c_max - tilt_cosine(refs[3:6, :], cs)) / (1 - c_max)))
            return _smooth_max(cs.vertcat(*G), cfg.ks_rho)

        direction_xs, _ = loop.direction_rollout_function(n_steps, every_step=True)(
            x0, zeros, refs, *step_ins, np.zeros(N_PARAMS)
        )
        nominal = nominal_constraint(direction_xs)
        self._nominal_gradient = cs.Function(
            "opt_nominal_gradient", [z], [nominal, cs.gradient(nominal, z)]
        )
        self._forward = cs.Function("opt_forward", [z], [XPi_bar, tube, nominal_constraint(xs)])
        self._tube_reverse = None  # built at the first tube gradient (often none is needed)
        # Gradient of the cost: ∂λmax = 2 vᵀ ∂ᵡΠ(t̄) W ᵡΠᵀ v, with v and b = W ᵡΠᵀ v held
        # fixed, is the gradient of vᵀ ᵡΠ(t̄) b = vᵀ (∂X/∂x) Π b: the adjoint on Π is rank
        # one, so the one sensitivity column Π b (ClosedLoop.direction_step) carries it
        # exactly, up to t̄ only. Its reverse sweep is a quarter of the operations of the
        # full step's and stays in cache: ~9x faster (17 vs 150 ms on Traj1 at 5 ms).
        v_sym = cs.MX.sym("v", XPi_bar.shape[0])
        b_sym = cs.MX.sym("b", N_PARAMS)
        x_bar, pi_bar = x0, zeros
        if k_bar > 0:
            x_bar, pi_bar = loop.direction_rollout_function(k_bar)(
                x0, zeros, refs[:, :k_bar], *step_ins, b_sym
            )
        Xpi = loop.ee_direction(x_bar, pi_bar)[norm_rows(spec)]
        value = cs.dot(v_sym, Xpi)
        self._cost_gradient = cs.Function(
            "opt_cost_gradient", [z, v_sym, b_sym], [cs.gradient(value, z)]
        )
        self.W = cfg.payload.W
        self.objective = objective_named(cfg.objective)
        self.weights = self.objective.weights(spec, cfg.velocity_time_scale)
        self._cache: dict = {}
        self.cost_start = self._value(self._eval(np.zeros(self.n_z))[0])

    def coeffs(self, z: np.ndarray) -> np.ndarray:
        return self.a_init + self.N @ z

    def _eval(self, z: np.ndarray):
        """(ᵡΠ(t̄), tube constraint, nominal constraint) at z, the last z's kept."""
        key = z.tobytes()
        if key not in self._cache:
            XPi, tube, nominal = (np.asarray(o) for o in self._forward(z))
            self._cache = {key: (XPi, tube.item(), nominal.item())}
        return self._cache[key]

    def _value(self, XPi: np.ndarray) -> float:
        return self.objective.value(self.weights[:, None] * XPi, self.W)

    def cost(self, z: np.ndarray, with_grad: bool):
        """The objective at t̄ relative to the start's, and its gradient.

        Both are sums of terms vᵀ X b with X = diag(weights) ᵡΠ(t̄): λmax = vᵀ X W Xᵀ v
        (∂λ = 2 vᵀ ∂X W Xᵀ v, v its eigenvector), tr(X W Xᵀ) = Σ_i e_iᵀ X W Xᵀ e_i.
        """
        XPi = self._eval(z)[0]
        if not np.all(np.isfinite(XPi)):  # the loop diverged: far outside the feasible set
            return 1e6, (np.zeros(self.n_z) if with_grad else None)
        X = self.weights[:, None] * XPi
        cost = self._value(XPi) / self.cost_start
        if not with_grad:
            return cost, None
        rows, scale = self.objective.gradient_terms(X, self.W)
        grad = np.zeros(self.n_z)
        for v in rows:
            b = 2.0 * scale * self.W @ X.T @ v / self.cost_start
            grad += np.asarray(self._cost_gradient(z, self.weights * v, b)).ravel()
        return cost, grad

    def smoothness(self, z: np.ndarray, with_grad: bool):
        """|w|² / radius² - 1 (<= 0: snap cost within max_snap_ratio of INIT's), gradient."""
        value = z @ z / self._w_radius_sq - 1.0
        return value, (2 * z / self._w_radius_sq if with_grad else None)

    def tube_constraint(self, z: np.ndarray, with_grad: bool):
        """Smooth max of the normalized torque and joint tube constraints (<= 0 feasible),
        and its gradient.

        Far from active (below -ACTIVE_MARGIN) the gradient is reported as zero, which
        drops the constraint from the solver's local model and saves a reverse sweep of the
        full sensitivity rollout; once a step brings it near, its exact gradient is computed.
        """
        XPi, tube, nominal = self._eval(z)
        if not with_grad:
            return tube, None
        if tube < -ACTIVE_MARGIN:
            return tube, np.zeros(self.n_z)
        if self._tube_reverse is None:
            self._tube_reverse = self._forward.reverse(1)
        seeds = (np.zeros_like(XPi), 1.0, 0.0)
        grad = self._tube_reverse(z, XPi, tube, nominal, *seeds)
        return tube, np.asarray(grad).ravel()

    def nominal_constraint(self, z: np.ndarray, with_grad: bool):
        """Smooth max of the nominal run's constraints (joint speeds, tilt), its gradient;
        screened like the tubes'."""
        nominal = self._eval(z)[2]
        if not with_grad:
            return nominal, None
        if nominal < -ACTIVE_MARGIN:
            return nominal, np.zeros(self.n_z)
        grad = self._nominal_gradient(z)[1]
        return nominal, np.asarray(grad).ravel()


def _smooth_max(G, rho: float):
    """Kreisselmeier–Steinhauser aggregate of the column G: ≥ max(G), within log(n)/rho."""
    g_max = cs.mmax(G)
    return g_max + cs.log(cs.sum1(cs.exp(rho * (G - g_max)))) / rho


# ---- worker processes of the global search ---------------------------------------------------
_worker_state: dict = {}


def _worker_init(config: PlannerConfig, stop, progress) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops us
    exit_with_parent()
    planner = Planner(replace(config, workers=0))
    # Load the compiled code now (~3 s), while the parent screens the candidates: one
    # problem's graph, built on Traj1 from the ready pose and dropped.
    _OptProblem(planner, planner._warm_up_reference())
    _worker_state.update(planner=planner, stop=stop, progress=progress)


def _worker_optimize(job: int, traj: Trajectory, solver: str, budget: float) -> Trajectory:
    planner, stop, out = (_worker_state[k] for k in ("planner", "stop", "progress"))
    return planner.optimize(traj, solver, lambda p: out.put((job, p)), stop.is_set, budget)


class _Workers:
    """Worker processes (spawned: no fork of a process with threads) that run local OPTs
    for one PlannerConfig. A stop event and a progress queue reach them from the parent."""

    def __init__(self, config: PlannerConfig):
        ctx = multiprocessing.get_context("spawn")
        self._stop, self._progress = ctx.Event(), ctx.Queue()
        self._pool = ProcessPoolExecutor(
            config.workers,
            mp_context=ctx,
            initializer=_worker_init,
            initargs=(config, self._stop, self._progress),
        )
        for _ in range(config.workers):  # start loading the models now, not at the first OPT
            self._pool.submit(int)

    def optimize(self, starts, solver, progress, should_stop, budget, t0) -> list[Trajectory]:
        self._stop.clear()
        futures = [
            self._pool.submit(_worker_optimize, k, traj, solver, budget)
            for k, (traj, _) in enumerate(starts)
        ]
        reports = [_scaled_progress(progress, scale, t0) for _, scale in starts]
        iterations = 0
        while True:
            running = not all(f.done() for f in futures)
            if should_stop is not None and should_stop():
                # Answer now with what has finished: a worker still loading its models would
                # keep the caller waiting; the stop event ends the others' work.
                self._stop.set()
                for f in futures:
                    f.cancel()
                done = [f for f in futures if f.done() and not f.cancelled()]
                return [f.result() for f in done if f.exception() is None]
            try:
                job, p = self._progress.get(timeout=0.05 if running else 0)
            except queue.Empty:
                if running:
                    continue
                break  # all done and every report read
            iterations += 1
            if reports[job] is not None:
                reports[job](replace(p, iteration=iterations))
        return [f.result() for f in futures]

    def close(self) -> None:
        """Stop the workers now. A worker still in `_worker_init` (3 s idle, over 10 s on a
        loaded machine) is not waited for: shutdown(wait=True) would, and a planner node
        told to stop was killed by bringup after 10 s for it."""
        self._stop.set()
        workers = list((self._pool._processes or {}).values())  # terminate_workers() in 3.14
        self._pool.shutdown(wait=False, cancel_futures=True)
        for worker in workers:
            worker.terminate()
        for worker in workers:
            worker.join(timeout=5.0)
