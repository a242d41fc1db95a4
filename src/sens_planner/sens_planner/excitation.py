"""An excitation trajectory: the reference of a spec whose nominal closed-loop run tells the
most about the payload (docs/identification.md, "An excitation trajectory").

The measure is the payload's information over the run: with torque residuals of unit
variance per second, least squares on the rows u - τ_arm = Y(q, q̇, q̈) p (identification.rows,
linearised about p_c in the payload layout) has the information

    F = D (∫ Yᵀ Y dt) D,     D = diag(δ_p),   predicted std of p_i ∝ δ_i √((F⁻¹)_ii),

scaled by the ellipsoid's half-widths so that no parameter's unit dominates the conditioning
(log det F itself is scale-free). The design maximises log det F (D-optimal), subject to:
  * every parameter's predicted variance (F⁻¹)_ii at most INIT's: no parameter is bought
    with another (log det alone trades rcy for the inertia's thousandfold gains);
  * every limit of a plan, as local OPT keeps them (`OptProblem`): torque and joint tubes,
    joint speeds and tilt of the nominal run, snap within max_snap_ratio of INIT's;
  * the joint speeds of the closed loop carrying the payloads that `perturbed_speeds`
    finds worst (scenarios, within SCENARIO_SPEED_MARGIN of the limits at the planning step).
    An excitation crosses the Panda's shoulder-straight configuration (q2 = 0, joints 1 and
    3 coaxial), where the self-motion of a light payload's run spins joint 3 at several
    times its limit while the first-order tube predicts 1.6: the check is made a constraint,
    a round at a time, with the worst payloads of the last round's result added.

The variables are local OPT's: the null-space coordinates z of M a = b from INIT, whitened by
the snap cost; the solver is SLSQP (nlopt) with exact gradients, reverse-mode AD through the
nominal rollout (∂ log det F = tr(F⁻¹ ∂F): one sweep seeded with F⁻¹) and the scenarios'.
The result is evaluated like any plan on the 1 kHz loop (`Planner.evaluate`) and its
information recomputed from `identification.rows` of that run: the same F to 1 % for the
excitation. Traj1's INIT never turns the EE, so the little it says of the inertia comes from
the loop's own tracking ripple, more of it at the 5 ms planning step than at 1 kHz (its
inertia stds 5 times smaller): the per-parameter bound there is tighter than it need be.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import casadi as cs
import nlopt
import numpy as np

from sens_core.building import compile_loops
from sens_core.identification import RunData, dynamic_jacobian, rows
from sens_core.payload import N_PARAMS
from sens_core.robot import CONTROL_PERIOD_NS
from sens_core.trajectory import Trajectory, TrajectorySpec

from .config import Progress
from .errors import PlanningError
from .evaluation import Evaluation, PlanResult
from .local_opt import ACTIVE_MARGIN, OptProblem, smooth_max
from .planner import OPT_PIECES, Planner

EXCITE = "excite"  # the trajectory's method
# What the excitation runs of the loop's compiled code: local OPT's, and the scenarios' step
EXCITE_PIECES = (*OPT_PIECES, "compiled_step_with_reverse")
# Each round's SLSQP gets this many times max_iterations (Traj1: the predicted stds' geometric
# mean at 0.039 of INIT's after 30 evaluations, 0.0387 after 60).
ITERATIONS_FACTOR = 3
MAX_ROUNDS = 4  # rounds of scenarios (Traj1 needs 2)
# A scenario's joint speeds are kept this far (fraction of the limit) below it on the 5 ms
# planning loop, for the 1 kHz check and the payloads between the scenarios.
SCENARIO_SPEED_MARGIN = 0.10
# SLSQP comes onto an active constraint from outside (1e-5 over the snap bound after 60
# evaluations): it is given every constraint this much tighter, so its last iterates are in.
INSIDE = 1e-3
# What an excitation's file records in its info (and sens-plan --excite prints)
EXCITE_INFO = (
    "information_log_det",
    "information_log_det_init",
    "predicted_std_ratio",
    "iterations",
    "rounds",
    "scenarios",
    "speed_peak",
    "solve_seconds",
    "constraints_ok",
)
# Payloads nearer than this (in the ellipsoid's unit ball) count as one scenario.
SAME_SCENARIO = 0.2


def information(planner: Planner, ev: Evaluation) -> np.ndarray:
    """F (10, 10) of an evaluated run (1 kHz): the information about the payload (layout,
    scaled by δ_p) of the rows `identification.rows` makes of its states, per unit torque
    variance per second."""
    ro, nq = ev.rollout, planner.robot.nq
    stamps = np.arange(len(ro.x)) * CONTROL_PERIOD_NS
    if not np.allclose(np.diff(ro.t), CONTROL_PERIOD_NS * 1e-9):
        raise ValueError("the information is measured on the 1 kHz loop's evaluation")
    u = np.vstack([ro.u, np.full((1, nq), np.nan)])  # the last state answers no command
    Y_pi, _, _ = rows(
        planner.robot, RunData(stamps, ro.q, ro.v, u), planner.config.payload.placement
    )
    Y = (
        Y_pi
        @ dynamic_jacobian(planner.config.payload.nominal)
        @ np.diag(planner.config.payload.delta)
    )
    return Y.T @ Y * CONTROL_PERIOD_NS * 1e-9


def log_det(F: np.ndarray) -> float:
    sign, value = np.linalg.slogdet(F)
    return float(value) if sign > 0 else -np.inf


def predicted_std(F: np.ndarray) -> np.ndarray:
    """√((F⁻¹)_ii): each parameter's std relative to its δ, per unit noise (any unit: only
    ratios of two runs' are compared)."""
    return np.sqrt(np.diag(np.linalg.inv(F)))


class ExcitationProblem:
    """The excitation's CasADi graphs from one start: z -> F (information), the per-parameter
    constraint, the scenarios' speeds; and local OPT's constraints (`limits`)."""

    def __init__(self, planner: Planner, init: Trajectory):
        self.planner = planner
        self.limits = OptProblem(planner, init)  # the constraints of any plan, and z
        self.init = init
        loop, robot = planner.plan_loop, planner.robot
        nq, dt = robot.nq, loop.dt
        z = cs.MX.sym("z", self.limits.n_z)
        refs = self.limits.references(z)
        n_steps = refs.shape[1]
        x0 = np.r_[init.start_joints, np.zeros(loop.nx - nq)]
        p_c, gains = planner._law_inputs()
        self._step_inputs = (init.reference_orientation, p_c, gains, dt)
        xs, _ = loop.direction_rollout_function(n_steps, every_step=True)(
            x0, np.zeros(loop.nx), refs, *self._step_inputs, np.zeros(loop.n_theta)
        )
        x = cs.horzcat(cs.DM(x0), xs)  # the states x_0 .. x_N
        v = x[nq : 2 * nq, :]
        a = (v[:, 1:] - v[:, :-1]) / dt  # q̈_k: the step from v_k to v_(k+1), as `rows` has it
        gram = self._gram_function(planner)
        F = dt * gram.map("excite_gram", "serial", n_steps, [3], [0])(
            x[:nq, :-1], v[:, :-1], a, p_c[:N_PARAMS]
        )
        self._information = cs.Function("excite_information", [z], [F])
        self._reverse: dict[int, cs.Function] = {}  # by its number of seeds
        self._z, self._refs, self._x0 = z, refs, x0
        self.F_init = np.asarray(self._information(np.zeros(self.n_z)))
        self.log_det_init = log_det(self.F_init)
        self._variance_init = predicted_std(self.F_init) ** 2
        self._cache: dict = {}
        self.scenarios: list[tuple[cs.Function, cs.Function | None]] = []  # speeds, gradient
        self.thetas: list[np.ndarray] = []  # the scenarios' payloads

    @staticmethod
    def _gram_function(planner: Planner) -> cs.Function:
        """(q, q̇, q̈, p) -> D Yᵀ Y D, Y = ∂ID/∂p: one state's rows, in the payload layout."""
        dyn = planner.dynamics
        q, v, a = (cs.SX.sym(name, dyn.nq) for name in ("q", "v", "a"))
        p = cs.SX.sym("p", N_PARAMS)
        Y = cs.jacobian(dyn.rnea_sx(q, v, a, p), p) @ cs.diag(planner.config.payload.delta)
        return cs.Function("excite_state_gram", [q, v, a, p], [Y.T @ Y])

    @property
    def n_z(self) -> int:
        return self.limits.n_z

    def F(self, z: np.ndarray) -> np.ndarray:
        return self._at(z)["F"]

    def _at(self, z: np.ndarray) -> dict:
        """F at z, its inverse, the cost and the log-variance ratios; the gradients once
        asked for (the last z's kept: cost, constraints and progress ask at the same z)."""
        key = z.tobytes()
        if key not in self._cache:
            F = np.asarray(self._information(z))
            values = {"F": F, "cost": 1e6, "ratios": np.full(N_PARAMS, 1e6)}
            if np.isfinite(log_det(F)):  # else the loop diverged, or F lost rank: far off
                inverse = np.linalg.inv(F)
                values.update(
                    inverse=0.5 * (inverse + inverse.T),
                    cost=(self.log_det_init - log_det(F)) / (2 * N_PARAMS),
                    ratios=np.log(np.diag(inverse) / self._variance_init),
                )
            self._cache = {key: values}
        return self._cache[key]

    def _gradients(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The cost's gradient and the log-variance ratios' (10, n_z), in one reverse sweep
        of F seeded with each one's ∂/∂F: -F⁻¹ / (2 n_p) for the cost (∂ log det F =
        tr(F⁻¹ ∂F)), -F⁻¹ e_i e_iᵀ F⁻¹ / (F⁻¹)_ii for parameter i. A parameter farther than
        ACTIVE_MARGIN inside its bound is screened like local OPT's constraints (zero)."""
        at = self._at(z)
        if "grad" not in at:
            grads = np.zeros((1 + N_PARAMS, self.n_z))
            if "inverse" in at:
                inverse = at["inverse"]
                near = np.flatnonzero(at["ratios"] > -ACTIVE_MARGIN)
                seeds = [-inverse / (2 * N_PARAMS)]
                seeds += [-np.outer(inverse[:, i], inverse[i]) / inverse[i, i] for i in near]
                if len(seeds) not in self._reverse:
                    self._reverse[len(seeds)] = self._information.reverse(len(seeds))
                swept = np.asarray(self._reverse[len(seeds)](z, at["F"], np.hstack(seeds))).T
                grads[0], grads[1 + near] = swept[0], swept[1:]
            at["grad"] = grads
        return at["grad"][0], at["grad"][1:]

    def cost(self, z: np.ndarray, with_grad: bool):
        """log of the geometric mean of the predicted stds relative to INIT's,
        (log det F_init - log det F) / (2 n_p), and its gradient."""
        return self._at(z)["cost"], (self._gradients(z)[0] if with_grad else None)

    def parameters(self, z: np.ndarray, with_grad: bool):
        """log((F⁻¹)_ii / INIT's) for each parameter (<= 0: known at least as well as from
        INIT), and their gradients (10, n_z)."""
        return self._at(z)["ratios"], (self._gradients(z)[1] if with_grad else None)

    def add_scenario(self, theta: np.ndarray) -> bool:
        """Keep the joint speeds of the run carrying θ within the limits (less the margin);
        False (nothing added) when a scenario as near as SAME_SCENARIO has them already."""
        cfg, robot, loop = self.planner.config, self.planner.robot, self.planner.plan_loop
        W = self.planner.W
        for other in self.thetas:
            if np.sqrt((theta - other) @ np.linalg.solve(W, theta - other)) < SAME_SCENARIO:
                return False
        n_steps = self._refs.shape[1]
        R_ref, p_c, gains, dt = self._step_inputs
        run = loop.compiled_step_with_reverse.mapaccum(f"excite_scenario_{n_steps}", n_steps, 1)
        xs = run(self._x0, self._refs, R_ref, theta, p_c, gains, dt)[0]
        v = xs[robot.nq : 2 * robot.nq, :]
        V = cs.DM((1 - SCENARIO_SPEED_MARGIN) * robot.v_max)
        g = smooth_max(cs.vertcat(cs.vec(v / V - 1), cs.vec(-v / V - 1)), cfg.ks_rho)
        self.scenarios.append((cs.Function("excite_scenario", [self._z], [g]), None))
        self.thetas.append(np.array(theta))
        return True

    def scenario_constraint(self, k: int):
        """Scenario k's smooth max of its normalized joint speeds (<= 0 feasible), screened
        like local OPT's constraints (its gradient's sweep only when it comes near)."""

        def constraint(z: np.ndarray, with_grad: bool):
            function, gradient = self.scenarios[k]
            value = float(function(z))
            if not with_grad:
                return value, None
            if value < -ACTIVE_MARGIN:
                return value, np.zeros(self.n_z)
            if gradient is None:
                z_sym = self._z
                gradient = cs.Function(
                    "excite_scenario_grad", [z_sym], [cs.gradient(function(z_sym), z_sym)]
                )
                self.scenarios[k] = (function, gradient)
            return value, np.asarray(gradient(z)).ravel()

        return constraint

    def trajectory(self, z: np.ndarray, info: dict) -> Trajectory:
        init = self.init
        return Trajectory(
            init.spline,
            self.limits.coeffs(z),
            init.start_joints,
            init.reference_orientation,
            init.spec,
            init.integral,
            EXCITE,
            info,
            init.robot,
        )


def _solve(
    problem: ExcitationProblem,
    z0: np.ndarray,
    iterations: int,
    time_budget: float,
    progress: Callable[[Progress], None] | None,
    should_stop: Callable[[], bool] | None,
    started: float,
    count: list[int],
) -> np.ndarray | None:
    """One round of SLSQP from z0: the feasible z of the lowest cost found, or None."""
    limits = problem.limits
    constraints = [limits.tube_constraint, limits.nominal_constraint, limits.smoothness]
    constraints += [problem.scenario_constraint(k) for k in range(len(problem.scenarios))]
    best = {"z": None, "cost": np.inf}

    def worst(z):  # <= 0: feasible
        scalar = max(c(z, False)[0] for c in constraints)
        return max(scalar, float(problem.parameters(z, False)[0].max()))

    def objective(z, grad):
        if should_stop is not None and should_stop():
            raise nlopt.ForcedStop
        cost, g = problem.cost(z, grad.size > 0)
        if grad.size:
            grad[:] = g
        count[0] += 1
        violation = worst(z)
        if violation <= 0 and cost < best["cost"]:
            best.update(z=z.copy(), cost=cost)
        if progress is not None:
            elapsed = time.perf_counter() - started
            progress(Progress(count[0], float(np.exp(cost)), violation, elapsed, EXCITE))
        return cost

    def scalar(function):
        def value(z, grad):
            v, g = function(z, grad.size > 0)
            if grad.size:
                grad[:] = g
            return v + INSIDE

        return value

    def per_parameter(result, z, grad):
        values, g = problem.parameters(z, grad.size > 0)
        result[:] = values + INSIDE
        if grad.size:
            grad[:] = g

    opt = nlopt.opt(nlopt.LD_SLSQP, problem.n_z)
    opt.set_min_objective(objective)
    for function in constraints:
        opt.add_inequality_constraint(scalar(function), 1e-6)
    opt.add_inequality_mconstraint(per_parameter, np.full(N_PARAMS, 1e-6))
    opt.set_lower_bounds(-limits.z_bound)
    opt.set_upper_bounds(limits.z_bound)
    opt.set_maxeval(iterations)
    opt.set_maxtime(time_budget)
    opt.set_ftol_rel(problem.planner.config.ftol_rel)
    try:
        opt.optimize(z0)
    except (nlopt.ForcedStop, nlopt.RoundoffLimited, RuntimeError):
        pass  # keep the best feasible point found so far
    return best["z"]


def excite(
    planner: Planner,
    spec: TrajectorySpec,
    start_joints: np.ndarray,
    progress: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    time_budget: float | None = None,
) -> PlanResult:
    """The excitation of spec from start_joints (module doc), from its INIT, evaluated on
    the 1 kHz loop; PlanningError when no trajectory within the limits tells more than INIT."""
    cfg = planner.config
    budget = cfg.time_budget if time_budget is None else time_budget
    if not (np.isfinite(budget) and budget > 0):
        raise PlanningError(f"time budget must be a positive number of s, got {budget}")
    planner.check(spec, start_joints)
    # gcc, the first time on a machine, is not the excitation's budget
    compile_loops([planner.plan_loop], names=EXCITE_PIECES)
    started = time.perf_counter()
    init = planner.init(spec, start_joints)
    init_ev = planner.evaluate(init)
    # INIT inside the arm's limits; OPT's speed margin it may miss (the FR3's Traj1 INIT uses
    # 80.6 % of a joint's limit against the 80 % kept): SLSQP starts outside, and what it
    # returns is checked against every constraint below.
    within = init_ev.torque_margin >= 0 and init_ev.joint_margin >= 0 and init_ev.tilt_ok
    if not (within and init_ev.speed_margin + cfg.speed_margin >= 0):
        raise PlanningError("INIT of this spec leaves the limits: no excitation starts from it")
    problem = ExcitationProblem(planner, init)
    z0, count, rounds = np.zeros(problem.n_z), [0], 0
    found = None
    while rounds < MAX_ROUNDS:
        rounds += 1
        remaining = budget - (time.perf_counter() - started)
        if remaining <= 0 or (should_stop is not None and should_stop()):
            break
        iterations = cfg.max_iterations * ITERATIONS_FACTOR
        # each round from INIT: the last round's end is far outside the new scenarios (their
        # runs at 60 times the speed limits), and SLSQP did not find its way back from there
        best = _solve(problem, z0, iterations, remaining, progress, should_stop, started, count)
        if best is None:  # from INIT: the next round would find the same
            break
        traj = problem.trajectory(best, {})
        ev = planner.evaluate(traj)
        thetas, peaks = planner.perturbed_speeds(traj, ev)
        peak = max(float(np.max(np.abs(ev.rollout.v) / planner.robot.v_max)), float(peaks.max()))
        if ev.constraints_ok and peak <= 1.0:
            found = traj, ev, peak
            break
        added = [problem.add_scenario(theta) for theta in thetas[peaks > 1.0]]
        if not any(added):  # its scenarios hold already: another round would find the same
            break
    if found is None:
        raise PlanningError(
            f"no excitation within the limits found in {rounds} round(s) of "
            f"{time.perf_counter() - started:.0f} s (a longer time budget, or another spec)"
        )
    traj, ev, peak = found
    F, F_init = information(planner, ev), information(planner, init_ev)
    seconds = time.perf_counter() - started
    traj.info.update(
        objective="log det F",
        information_log_det=log_det(F),
        information_log_det_init=log_det(F_init),
        predicted_std_ratio=(predicted_std(F) / predicted_std(F_init)).tolist(),
        iterations=count[0],
        rounds=rounds,
        scenarios=len(problem.scenarios),
        speed_peak=peak,
        solve_seconds=seconds,
        constraints_ok=ev.constraints_ok,
        tube_radius=ev.tube_at_tbar[:3].tolist(),
        payload=cfg.payload.to_record(),
        uncertain=cfg.uncertain,
        friction_compensation=planner.compensated_friction(),  # what the law adds
    )
    return PlanResult(init, traj, init_ev, ev, seconds)
