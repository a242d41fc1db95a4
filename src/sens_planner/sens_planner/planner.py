"""INIT (17) and OPT (16): plan a Bézier reference whose closed-loop sensitivity is minimal at t̄.

OPT searches the trajectories that satisfy M a = b, a = a_INIT + N z (N: orthonormal basis
of the null space of M), for the smallest norm (14) of ᵡΠ_p(t̄), subject to the input tubes
inside the torque limits and the joint tubes inside the joint limits at every time step.
The constraints are aggregated into one smooth maximum (Kreisselmeier-Steinhauser), an
upper bound of the true worst margin, so a feasible OPT is feasible step by step. Exact
gradients come from reverse-mode AD through the whole rollout; for λmax with eigenvector v,
∂λ = vᵀ (∂A) v, which is the gradient of vᵀ ᵡΠ b for a fixed parameter direction b, so the
cost's sweep runs through one sensitivity column (the closed loop's direction step) instead
of all ten. Optimization rollouts use `plan_dt` (5 ms by default); every reported figure is
re-evaluated on the 1 kHz loop that the controller runs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as cs
import nlopt
import numpy as np

from .bezier import affine_parametrization
from .closed_loop import ClosedLoop, Rollout
from .control_law import CONTROL_PERIOD_S, REF_DIM, TASK_DIM, Gains
from .dynamics import Dynamics
from .payload import N_PARAMS, UncertainPayload
from .robot import REACH_M, READY_JOINTS, SHOULDER_M
from .trajectory import TBAR_FINAL, Trajectory, TrajectorySpec
from .tubes import sensitivity_norm, tube_radii

SOLVERS = {
    "gradient": nlopt.LD_SLSQP,
    "mma": nlopt.LD_MMA,
    "ccsaq": nlopt.LD_CCSAQ,
    "cobyla": nlopt.LN_COBYLA,
}


# Where random targets are drawn (m, base frame): in front of the robot, table height and up.
RANDOM_TARGET_BOX = ([0.30, -0.35, 0.20], [0.60, 0.35, 0.55])
ACTIVE_MARGIN = 0.05  # constraints this far (fraction of the limit) from active are screened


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


class PlanningError(ValueError):
    """A request the planner cannot satisfy (unreachable, infeasible limits, ...)."""


@dataclass(frozen=True)
class Progress:
    iteration: int
    cost: float  # norm at t̄ relative to INIT's
    worst_constraint: float  # smooth max of the normalized constraints (<= 0: feasible)
    elapsed: float


@dataclass(frozen=True)
class PlannerConfig:
    gains: Gains = field(default_factory=Gains.paper)
    payload: UncertainPayload = field(default_factory=UncertainPayload)
    exec_dt: float = CONTROL_PERIOD_S
    plan_dt: float = 5e-3
    solver: str = "gradient"
    max_iterations: int = 200
    time_budget: float = 60.0  # s
    ftol_rel: float = 1e-5  # stop when an iteration improves the norm by less than this
    ks_rho: float = 200.0
    joint_margin: float = 0.05  # rad kept from each joint limit
    # OPT's snap cost (17) may grow to this many times INIT's: without a bound the optimizer
    # buys sensitivity with high-frequency references (snap x1000) that the 5 ms planning
    # loop does not resolve and a real arm would not follow.
    max_snap_ratio: float = 25.0


@dataclass
class Evaluation:
    """A trajectory rolled out on the nominal closed loop, with its tubes (15)."""

    rollout: Rollout
    tbar_index: int
    norm: float  # (14) at t̄
    ee_tube: np.ndarray  # (N, 6) radii of [r_e, v_e]
    torque_tube: np.ndarray  # (N, 7)
    joint_tube: np.ndarray  # (N+1, 7)
    torque_margin: float  # min over t, i of (U_i - |u_i| - r_i) / U_i
    joint_margin: float  # min over t, i of the distance of q_i ± r_i to its limits, rad

    @property
    def tube_at_tbar(self) -> np.ndarray:
        return self.ee_tube[self.tbar_index]

    @property
    def constraints_ok(self) -> bool:
        return self.torque_margin >= 0 and self.joint_margin >= 0


@dataclass
class PlanResult:
    """INIT, the returned trajectory (INIT or OPT) and both evaluated on the 1 kHz loop."""

    init: Trajectory
    trajectory: Trajectory
    init_evaluation: Evaluation
    evaluation: Evaluation
    solve_seconds: float


class Planner:
    """Frozen models + configuration; `init`, `evaluate` and `optimize` are the operations."""

    def __init__(self, config: PlannerConfig | None = None, dynamics: Dynamics | None = None):
        self.config = config or PlannerConfig()
        self.dynamics = dynamics or Dynamics(payload_placement=self.config.payload.placement)
        self.robot = self.dynamics.robot
        self.exec_loop = ClosedLoop(self.dynamics, self.config.exec_dt)
        self.plan_loop = ClosedLoop(self.dynamics, self.config.plan_dt)

    # ---- problem set-up ------------------------------------------------------------------
    def start_pose(self, start_joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q0 = self.robot.check_joints(start_joints)
        pos, R = self.dynamics.ee_pose(q0)
        return np.asarray(pos).ravel(), np.asarray(R)

    def check(
        self, spec: TrajectorySpec, start_joints: np.ndarray, method="init", solver=None
    ) -> np.ndarray:
        """The cheap checks of a request (milliseconds): the start joints, or PlanningError."""
        q0 = self.robot.check_joints(start_joints)
        if np.linalg.norm(spec.target - SHOULDER_M) > REACH_M:
            raise PlanningError(f"target {spec.target.tolist()} is out of reach ({REACH_M} m)")
        if np.linalg.norm(spec.start_position - self.start_pose(q0)[0]) > 1e-9:
            raise PlanningError("spec start position is not the EE position at the start joints")
        if method not in ("init", "opt"):
            raise PlanningError(f"unknown method {method!r}; choose init or opt")
        _algorithm(solver or self.config.solver)
        return q0

    def random_targets(self, n: int, seed: int, start_joints=READY_JOINTS) -> list[np.ndarray]:
        """n targets drawn uniformly in RANDOM_TARGET_BOX (m, base frame) whose INIT from
        start_joints exists and keeps the torque and joint limits (the paper's random set)."""
        rng = np.random.default_rng(seed)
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

    def init(self, spec: TrajectorySpec, start_joints: np.ndarray) -> Trajectory:
        """INIT (17): minimum snap subject to M a = b, nominal torques checked on the 1 kHz loop."""
        q0 = self.check(spec, start_joints)
        _, R_ref = self.start_pose(q0)
        spline = spec.spline()
        try:
            coeffs = spline.min_cost(*spec.constraints(spline))
        except ValueError as err:
            raise PlanningError(f"boundary conditions: {err}") from err
        traj = Trajectory(spline, coeffs, q0, R_ref, spec, self.config.gains.integral, "init")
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
        loop = self.exec_loop if dt is None else ClosedLoop(self.dynamics, dt)
        refs = traj.references(loop.dt)
        x0 = np.r_[traj.start_joints, np.zeros(loop.nx - self.robot.nq)]
        ro = loop.simulate(x0, refs, traj.reference_orientation, *self._law_inputs())
        return self._evaluation(ro, int(round(traj.spec.tbar / loop.dt)), norm_rows(traj.spec))

    def _law_inputs(self):
        return self.config.payload.nominal, self.config.gains.vector()

    def _evaluation(self, ro: Rollout, k_bar: int, rows: slice) -> Evaluation:
        W = self.config.payload.W
        robot = self.robot
        torque_tube = tube_radii(ro.Theta, W)
        joint_tube = tube_radii(ro.Pi[:, : robot.nq], W)
        torque_margin = np.min((robot.tau_max - np.abs(ro.u) - torque_tube) / robot.tau_max)
        q = ro.q
        joint_margin = np.min(
            np.minimum(q - joint_tube - robot.q_min, robot.q_max - q - joint_tube)
        )
        return Evaluation(
            rollout=ro,
            tbar_index=k_bar,
            norm=float(sensitivity_norm(ro.XPi[k_bar, rows], W)),
            ee_tube=tube_radii(ro.XPi, W),
            torque_tube=torque_tube,
            joint_tube=joint_tube,
            torque_margin=float(torque_margin),
            joint_margin=float(joint_margin),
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
        traj, ev = init, init_ev
        if method == "opt":
            traj = self.optimize(init, solver, progress, should_stop, time_budget)
            ev = self.evaluate(traj)
        solve_seconds = time.perf_counter() - start
        traj.info.update(
            norm_init=init_ev.norm,
            norm=ev.norm,
            tube_radius=ev.tube_at_tbar[:3].tolist(),
            solve_seconds=solve_seconds,
            constraints_ok=ev.constraints_ok,
        )
        return PlanResult(init, traj, init_ev, ev, solve_seconds)

    # ---- OPT -----------------------------------------------------------------------------
    def optimize(
        self,
        init: Trajectory,
        solver: str | None = None,
        progress: Callable[[Progress], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        time_budget: float | None = None,
    ) -> Trajectory:
        """OPT (16) from INIT; returns the best feasible trajectory found (INIT if none better)."""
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
            worst = max(problem.constraint(z, False)[0], problem.smoothness(z, False)[0])
            if worst <= 0 and cost < best["cost"]:
                best.update(z=z.copy(), cost=cost)
            if progress is not None:
                progress(Progress(iteration, cost, worst, time.perf_counter() - start))
            return cost

        def constraint(z, grad):
            value, g = problem.constraint(z, grad.size > 0)
            if grad.size:
                grad[:] = g
            return value

        def smoothness(z, grad):
            value, g = problem.smoothness(z, grad.size > 0)
            if grad.size:
                grad[:] = g
            return value

        opt.set_min_objective(objective)
        opt.add_inequality_constraint(constraint, 1e-6)
        opt.add_inequality_constraint(smoothness, 1e-6)
        opt.set_lower_bounds(-problem.z_bound)
        opt.set_upper_bounds(problem.z_bound)
        opt.set_maxeval(cfg.max_iterations)
        opt.set_maxtime(time_budget)
        opt.set_ftol_rel(cfg.ftol_rel)
        if solver == "cobyla":
            opt.set_initial_step(0.2 * problem.z_bound)
        try:
            opt.optimize(z0)
        except (nlopt.ForcedStop, nlopt.RoundoffLimited, RuntimeError):
            pass  # keep the best feasible point found so far
        opt_traj = Trajectory(
            init.spline,
            problem.coeffs(best["z"]),
            init.start_joints,
            init.reference_orientation,
            init.spec,
            init.integral,
            "opt",
            {"iterations": iteration, "solver": solver},
        )
        return opt_traj


class _OptProblem:
    """The CasADi graph of OPT for one INIT: z -> (ᵡΠ_p(t̄), aggregated constraint)."""

    def __init__(self, planner: Planner, init: Trajectory):
        cfg, robot = planner.config, planner.robot
        loop = planner.plan_loop
        self.planner = planner
        spline, spec = init.spline, init.spec
        M, b = spec.constraints(spline)
        _, N = affine_parametrization(M, b)
        # Decision variables w, whitened by the snap cost (17): with S = NᵀHN = V Λ Vᵀ and
        # a = a_INIT + N V Λ^(-1/2) w, the snap cost is J_INIT + |w|² (INIT is its minimum),
        # so a unit step in w is the same snap increase in every direction, and the bound
        # J ≤ max_snap_ratio · J_INIT is the ball |w|² ≤ (max_snap_ratio - 1) J_INIT.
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
        delta_sq = cfg.payload.delta[None, :] ** 2

        def radii(stacked, rows):
            """Tube radii (rows, N) of horizontally stacked (rows x 10) sensitivities, (15)."""
            sq = cs.reshape(stacked**2, rows * N_PARAMS, -1)  # block k -> column k
            select = cs.DM(np.kron(delta_sq, np.eye(rows)))  # Σ_j S_ij² δ_j², W diagonal
            return cs.sqrt(select @ sq + 1e-30)

        U = cs.DM(robot.tau_max)
        r_u = radii(Thetas, robot.nq)
        g_torque = cs.vertcat((us + r_u) / U - 1, (-us + r_u) / U - 1)
        q = xs[: robot.nq, :]
        r_q = radii(Pis[: robot.nq, :], robot.nq)  # rows 0..nq-1 of every block
        span = cs.DM(robot.q_max - robot.q_min)
        q_hi = cs.DM(robot.q_max - cfg.joint_margin)
        q_lo = cs.DM(robot.q_min + cfg.joint_margin)
        g_joint = cs.vertcat((q + r_q - q_hi) / span, (q_lo - q + r_q) / span)
        G = cs.vertcat(cs.vec(g_torque), cs.vec(g_joint))
        g_max = cs.mmax(G)
        rho = cfg.ks_rho
        ks = g_max + cs.log(cs.sum1(cs.exp(rho * (G - g_max)))) / rho

        self._forward = cs.Function("opt_forward", [z], [XPi_bar, ks])
        self._reverse = None  # built at the first constraint gradient (often none is needed)
        # Gradient of the cost: ∂λmax = 2 vᵀ ∂ᵡΠ(t̄) W ᵡΠᵀ v, with v and b = W ᵡΠᵀ v held
        # fixed, is the gradient of vᵀ ᵡΠ(t̄) b = vᵀ (∂X/∂x) Π b: the adjoint on Π is rank
        # one, so the one sensitivity column Π b (ClosedLoop.direction_step) carries it
        # exactly, up to t̄ only. Its reverse sweep is a quarter of the operations of the
        # full step's and stays in cache: ~9x faster (17 vs 150 ms on Traj1 at 5 ms).
        v_sym = cs.MX.sym("v", XPi_bar.shape[0])
        b_sym = cs.MX.sym("b", N_PARAMS)
        zeros = np.zeros(loop.nx)
        x_bar, pi_bar = x0, zeros
        if k_bar > 0:
            x_bar, pi_bar = loop.direction_rollout_function(k_bar)(
                x0, zeros, refs[:, :k_bar], init.reference_orientation, p_c, gains, dt, b_sym
            )
        Xpi = loop.ee_direction(x_bar, pi_bar)[norm_rows(spec)]
        value = cs.dot(v_sym, Xpi)
        self._cost_gradient = cs.Function(
            "opt_cost_gradient", [z, v_sym, b_sym], [cs.gradient(value, z)]
        )
        self.W = cfg.payload.W
        self._cache: dict = {}
        self.norm_init = float(sensitivity_norm(self._eval(np.zeros(self.n_z))[0], self.W))

    def coeffs(self, z: np.ndarray) -> np.ndarray:
        return self.a_init + self.N @ z

    def _eval(self, z: np.ndarray):
        key = z.tobytes()
        if key not in self._cache:
            XPi, ks = (np.asarray(o) for o in self._forward(z))
            self._cache = {key: (XPi, ks.item())}
        return self._cache[key]

    def cost(self, z: np.ndarray, with_grad: bool):
        """Norm (14) at t̄ relative to INIT's, and its gradient."""
        XPi, ks = self._eval(z)
        if not np.all(np.isfinite(XPi)):  # the loop diverged: far outside the feasible set
            return 1e6, (np.zeros(self.n_z) if with_grad else None)
        A = XPi @ self.W @ XPi.T
        lam, vecs = np.linalg.eigh(A)
        cost = lam[-1] / self.norm_init
        if not with_grad:
            return cost, None
        v = vecs[:, -1]
        b = 2.0 * self.W @ XPi.T @ v / self.norm_init  # ∂λ = 2 vᵀ ∂XΠ W XΠᵀ v
        grad = self._cost_gradient(z, v, b)
        return cost, np.asarray(grad).ravel()

    def smoothness(self, z: np.ndarray, with_grad: bool):
        """|w|² / radius² - 1 (<= 0: snap cost within max_snap_ratio of INIT's), gradient."""
        value = z @ z / self._w_radius_sq - 1.0
        return value, (2 * z / self._w_radius_sq if with_grad else None)

    def constraint(self, z: np.ndarray, with_grad: bool):
        """Smooth max of the normalized torque and joint constraints (<= 0 feasible), gradient.

        Far from active (below -ACTIVE_MARGIN) the gradient is reported as zero, which
        drops the constraint from the solver's local model and saves a reverse sweep;
        once a step brings it near, its exact gradient is computed again.
        """
        XPi, ks = self._eval(z)
        if not with_grad:
            return ks, None
        if ks < -ACTIVE_MARGIN:
            return ks, np.zeros(self.n_z)
        if self._reverse is None:
            self._reverse = self._forward.reverse(1)
        grad = self._reverse(z, XPi, ks, np.zeros_like(XPi), 1.0)
        return ks, np.asarray(grad).ravel()
