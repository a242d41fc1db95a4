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

The uncertain set (`uncertain`) is the payload (the paper) or the payload and the joints'
Coulomb friction, θ = [p, F_c] in blockdiag(W_p, diag(δF_c²)), with the arm's friction in the
closed loop (sens_core/friction.py); the nominal run then stops off the target (dry friction
holds it), and the predicted errors are those of that bias plus the first-order spread.
"""

from __future__ import annotations

import reprlib
import time
from collections.abc import Callable
from functools import cached_property

import casadi as cs
import nlopt
import numpy as np

from sens_core import limits
from sens_core.building import compile_loops
from sens_core.closed_loop import ClosedLoop, Rollout
from sens_core.dynamics import Dynamics
from sens_core.friction import PAYLOAD, UNCERTAIN_SETS, uncertain_shape
from sens_core.robot import Robot
from sens_core.trajectory import TBAR_FINAL, Trajectory, TrajectorySpec
from sens_core.tubes import mean_error, sensitivity_norm, tube_radii

from . import posture_search
from .config import PlannerConfig, Progress, nlopt_algorithm
from .errors import PlanningError
from .evaluation import Evaluation, PlanResult
from .local_opt import OptProblem
from .objectives import norm_rows, objective_named
from .workers import Workers, scaled_progress

# Where random targets are drawn (m, base frame): in front of the robot, table height and up.
RANDOM_TARGET_BOX = ([0.30, -0.35, 0.20], [0.60, 0.35, 0.55])
# A waypoint plan (t_w) converges more slowly than a final-time one: its local OPT gets this
# many times max_iterations (Traj3's cost: 0.90 of INIT's after 30 iterations, 0.70 after 60;
# Traj1's: 0.50 after 20, 0.48 after 30).
WAYPOINT_ITERATIONS = 3


# What local OPT runs of the loop's compiled code (OptProblem: the rollouts and their reverse)
OPT_PIECES = ("compiled_sensitivity_step", "compiled_direction_step")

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
        if self.config.uncertain not in UNCERTAIN_SETS:
            raise PlanningError(
                f"uncertain must be one of {list(UNCERTAIN_SETS)}, "
                f"got {reprlib.repr(self.config.uncertain)}"
            )
        compensate = self.config.friction_compensation
        if self.config.friction is not None and self.config.uncertain == PAYLOAD and not compensate:
            raise PlanningError(
                "a friction nominal is for uncertain payload+friction or friction compensation"
            )
        if self.config.coulomb_delta is not None and self.config.uncertain == PAYLOAD:
            raise PlanningError("a Coulomb half-width is for uncertain payload+friction")
        self.dynamics = dynamics or Dynamics(
            Robot(self.config.robot), payload_placement=self.config.payload.placement
        )
        self.robot = self.dynamics.robot
        # the controller's 1 kHz, with the friction the uncertain set models or the law
        # compensates
        self.exec_loop = ClosedLoop.for_uncertain(
            self.dynamics, self.config.uncertain, compensate=compensate
        )
        # W_θ of the uncertain set (the payload's W, or with the Coulomb box beside it)
        delta = self.config.coulomb_delta
        delta = (
            self.robot.coulomb_delta
            if delta is None
            else limits.check_vector("coulomb_delta", delta, self.robot.nq, limits.JOINT_FRICTION)
        )
        friction = self.exec_loop.uncertain_friction
        self.W = uncertain_shape(self.config.payload.W, delta if friction else None)
        self.plan_loop = self.exec_loop.at_step(self.config.plan_dt)  # the same Functions
        self._workers: Workers | None = None

    def warm_up(self) -> None:
        """Load the compiled code now (seconds, otherwise in the first plan, where a stop
        cannot reach it yet) and start OPT's worker processes (they load in the background)."""
        traj = self._warm_up_reference()
        self.evaluate(traj)
        self._evaluate_on(traj, self.plan_loop)
        posture_search.orientations(self.config, traj.spec)  # its imports: not in a budget
        if self.config.workers > 0 and self.config.search_starts > 1:
            self._worker_pool()

    def warm_up_local_opt(self) -> None:
        """Load local OPT's compiled code now: one problem's graph, built on the warm-up
        reference and dropped (a worker process, while its parent screens the candidates)."""
        OptProblem(self, self._warm_up_reference())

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
            raise PlanningError(f"unknown method {reprlib.repr(method)}; choose init or opt")
        nlopt_algorithm(solver or self.config.solver)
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
        """The loop's nominal p_c (the payload's, and the friction model's) and the gains."""
        p_c = self.exec_loop.nominal_inputs(self.config.payload.nominal, self.config.friction)
        return p_c, self.config.gains.vector()

    def compensated_friction(self) -> list | None:
        """[F_c, F_v] the controller's law compensates in this planner's loop, or None."""
        if not self.exec_loop.compensate:
            return None
        friction = self.config.friction or self.robot.friction
        return [*friction.coulomb, *friction.viscous]

    def _theta_c(self) -> np.ndarray:
        """θ_c: the nominal payload, and the nominal Coulomb friction when it is uncertain."""
        return self._law_inputs()[0][: self.exec_loop.n_theta]

    def _bias(self, ro: Rollout, k_bar: int, spec: TrajectorySpec) -> np.ndarray | None:
        """The nominal run's [r_e - r_d, v_e] at t̄ with friction in the model (dry friction
        holds it off the target); None for the frictionless model."""
        if self.exec_loop.friction is None:
            return None
        return ro.X[k_bar] - np.r_[spec.target, np.zeros(3)]

    def _evaluation(self, ro: Rollout, k_bar: int, traj: Trajectory) -> Evaluation:
        W = self.W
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
        tilt = traj.max_tilt(ro.t[1] - ro.t[0])
        bias = self._bias(ro, k_bar, spec)
        return Evaluation(
            rollout=ro,
            tbar_index=k_bar,
            norm=float(sensitivity_norm(S[rows], W)),
            mean_error=mean_error(S[:3], W, bias=None if bias is None else bias[:3]),
            mean_velocity_error=mean_error(S[3:6], W, bias=None if bias is None else bias[3:]),
            ee_tube=tube_radii(ro.XPi, W),
            torque_tube=torque_tube,
            joint_tube=joint_tube,
            torque_margin=float(torque_margin),
            joint_margin=float(joint_margin),
            speed_margin=float(speed_margin),
            tilt=tilt,
            p_nominal=self.config.payload.nominal,
            tilt_ok=spec.max_tilt is None or tilt <= spec.max_tilt + TILT_TOLERANCE,
            bias=bias,
            W=W,
            spec=spec,
            velocity_time_scale=self.config.velocity_time_scale,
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
        if method == "opt":  # gcc, the first time on a machine (a minute), is not OPT's budget
            compile_loops([self.plan_loop], names=OPT_PIECES)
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
            uncertain=self.config.uncertain,  # and what else: the joints' friction
            friction_compensation=self.compensated_friction(),  # what the law adds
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
        nlopt_algorithm(solver)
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
                report = scaled_progress(progress, scale, start)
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
        points for the joint speeds (`perturbed_speeds`), or of the nominal run.

        The first-order tube alone misjudges: Traj1's INIT tube exceeds the limits by 41 %
        and no run aborts (true-payload peak 0.77), while a random target's OPT whose tube
        exceeds them 6-fold diverges (peak 5.4) and 20 of 30 of its runs aborted.
        """
        nominal = float(np.max(np.abs(ev.rollout.v) / self.robot.v_max))
        return max(nominal, float(self.perturbed_speeds(traj, ev)[1].max()))

    def perturbed_speeds(self, traj: Trajectory, ev: Evaluation) -> tuple[np.ndarray, np.ndarray]:
        """θ (2 nq, n_θ) at the ellipsoid's worst points for the joint speeds and the largest
        |q̇_i| / V_i of the closed loop carrying each (inf: it diverged): for each joint i,
        where its first-order speed tube comes nearest the limit, Δp = ±W s / √(sᵀ W s) with
        s = ∂q̇_i/∂p there (14 nominal-cost runs; a few joints chosen by the tube missed
        Traj1's worst one)."""
        robot, loop, ro = self.robot, self.exec_loop, ev.rollout
        W = self.W
        p_c, gains = self._law_inputs()
        v, S = ro.v, ro.Pi[:, robot.nq : 2 * robot.nq]
        reach = (np.abs(v) + tube_radii(S, W)) / robot.v_max
        refs = traj.references(loop.dt)
        run = loop.rollout_function(len(refs), sensitivity=False)
        x0 = np.r_[traj.start_joints, np.zeros(loop.nx - robot.nq)]
        thetas, peaks = [], []
        for i in range(robot.nq):
            s = S[int(np.argmax(reach[:, i])), i]
            dp = W @ s / np.sqrt(s @ W @ s + 1e-300)
            for sign in (1.0, -1.0):
                theta = self._theta_c() + sign * dp
                xs = np.asarray(
                    run(x0, refs.T, traj.reference_orientation, theta, p_c, gains, loop.dt)[0]
                )
                speeds = np.abs(xs[robot.nq : 2 * robot.nq]).T / robot.v_max
                thetas.append(theta)
                peaks.append(float(np.max(speeds)) if np.all(np.isfinite(xs)) else np.inf)
        return np.array(thetas), np.array(peaks)

    def starts(
        self, init: Trajectory, should_stop: Callable[[], bool] | None = None
    ) -> list[tuple[Trajectory, float]]:
        """The local OPTs' starts, best first, with their objective relative to INIT's
        (posture_search.starts)."""
        return posture_search.starts(self, init, should_stop)

    @cached_property
    def static_offset(self) -> cs.Function:
        return posture_search.static_offset_function(self.dynamics)

    def _worker_pool(self) -> Workers:
        if self._workers is None:
            self._workers = Workers(Planner, self.config)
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
        algorithm = nlopt_algorithm(solver)
        problem = OptProblem(self, init)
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
