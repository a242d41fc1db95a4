"""The discrete closed loop and its sensitivity to the payload parameters.

Plant (5) with the true payload p, controller (6)-(7) with the nominal p_c, torque held over
one period h and integrated by semi-implicit Euler, exactly as the MuJoCo simulator steps:

    u_k = law(x_k, ref_k, p_c),  v⁺ = v + h·FD(q, v, u_k, p),  q⁺ = q + h·v⁺,  z⁺ = z + h(s_d - s)

State x = [q, v, z] (z: integral state of (7), carried even when K_I = 0). The sensitivity
Π = ∂x/∂p at p = p_c of this step map is propagated exactly (no finite differences):

    Π⁺ = (F_x + F_u ∂u/∂x) Π + F_p,     Θ = ∂u/∂p = (∂u/∂x) Π   (9)

and the EE-state sensitivity (8) is ᵡΠ_p = (∂X/∂x) Π for X = [r_e, v_e]. At p = p_c the
plant's acceleration under u(x) is the controller's q̈_c(x) for every x, so F_x + F_u ∂u/∂x
is the derivative of the step with q̈_c, and F_p = -h B⁻¹ ∂(B q̈ + C q̇ + g)/∂p.

With joint friction (`friction`, sens_core/friction.py) the plant is

    (B + I_a) q̈ + C q̇ + g + τ_f(q̇) = u,   τ_f = F_c ⊙ tanh(q̇/ε) + F_v ⊙ q̇,

stepped linearly implicit in τ_f, τ_f(v⁺) ≈ τ_f(v) + h D (v⁺ - v) with D = ∂τ_f/∂q̇ (stable at
the planner's 5 ms, where explicit Euler with ε = 5 mrad/s is not), so that at p = p_c

    q̈ = q̈_c - M_h⁻¹ ((I_a + h D) q̈_c + τ_f(v)),   M_h = B + I_a + h D.

The parameters θ are the payload's p, and with `uncertain_friction` also each joint's F_c.
The plant's residual G(q, v, q̈, θ) = ID(q, v, q̈, p) + (I_a + h D) q̈ + τ_f(v) is linear in
θ, so F_θ = -h M_h⁻¹ ∂G/∂θ as above (with friction None, G = ID and M_h = B: the paper's
loop, the same expressions as before friction existed). With friction the nominal model's
input p_c is [p_c, F_c, F_v, I_a] (`nominal_inputs`): the friction's values are inputs, not
constants of the compiled code, so an identified friction needs no compile of its own.

`direction_step` is the same recursion for one column π = Π b (a direction b of parameter
space), with directional derivatives: what a gradient of vᵀ ᵡΠ b needs (the planner's λmax).
`simulate` runs the compiled sensitivity step in a C loop that writes into numpy arrays
(`compiled.Accumulator`); the CasADi `mapaccum` rollouts are for graphs that need AD.
"""

from __future__ import annotations

import copy
import reprlib
import threading
from dataclasses import dataclass

import casadi as cs
import numpy as np

from .building import built_once, compile_loops, compiled_on_demand, compiled_once
from .compiled import CASADI_LOCK, REVERSE_RARELY_USED, Accumulator, Batch, Call, compiled
from .control_law import N_GAINS, REF_DIM, TASK_DIM, ControlLaw, chol_solve, friction_torque_sx
from .dynamics import Dynamics
from .friction import PAYLOAD, PAYLOAD_AND_FRICTION, SMOOTHING, UNCERTAIN_SETS, JointFriction
from .payload import N_PARAMS
from .pipeline import CHUNKS, MIN_CHUNK, pipelined
from .robot import CONTROL_PERIOD_S

EE_STATE_DIM = 6  # X = [r_e, v_e]


@dataclass
class Rollout:
    """One closed-loop run over references at t_k = k·h, k = 0..N-1.

    x: (N+1, nx) states [q, v, z] at t_0..t_N; at t_k, k < N: u (N, nq) torques (N·m),
    X (N, 6) EE position (m) and linear velocity (m/s), base frame; with sensitivities
    Pi (N+1, nx, 10) = ∂x/∂p, Theta (N, nq, 10) = ∂u/∂p, XPi (N, 6, 10) = ∂X/∂p.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    X: np.ndarray
    Pi: np.ndarray | None = None
    Theta: np.ndarray | None = None
    XPi: np.ndarray | None = None

    @property
    def nq(self) -> int:
        return self.u.shape[1]

    @property
    def q(self) -> np.ndarray:
        return self.x[:, : self.nq]

    @property
    def v(self) -> np.ndarray:
        """Joint velocities (N+1, nq), rad/s."""
        return self.x[:, self.nq : 2 * self.nq]


class ClosedLoop:
    """Step map, sensitivity step and whole-horizon rollouts of the controlled robot."""

    def __init__(
        self,
        dynamics: Dynamics | None = None,
        dt: float = CONTROL_PERIOD_S,
        friction: JointFriction | None = None,
        uncertain_friction: bool = False,
        compensate: bool = False,
    ):
        """`friction`: the plant's joint friction (None: the paper's frictionless joints);
        `uncertain_friction`: each joint's Coulomb friction joins the payload in θ;
        `compensate`: the law adds the nominal friction's τ_f(q̇) (`ControlLaw.torque_sx`)."""
        if not dt > 0:
            raise ValueError(f"time step must be positive, got {dt}")
        self.dynamics = dynamics or Dynamics()
        self.law = ControlLaw(self.dynamics)
        self.dt = dt
        self.nq = self.dynamics.nq
        self.nx = 2 * self.nq + TASK_DIM
        if friction is not None and friction.nq != self.nq:
            raise ValueError(f"friction of {friction.nq} joints for an arm of {self.nq}")
        if uncertain_friction and friction is None:
            raise ValueError("uncertain friction needs the joints' nominal friction")
        if compensate and friction is None:
            raise ValueError("friction compensation needs the joints' nominal friction")
        self.compensate = compensate
        self.friction = friction  # the default nominal friction of `nominal_inputs`
        self.uncertain_friction = uncertain_friction
        self.n_theta = N_PARAMS + (self.nq if uncertain_friction else 0)  # θ = [p, F_c]
        # the nominal model's parameters p_c: the payload's, and [F_c, F_v, I_a] with friction
        self.n_nominal = N_PARAMS + (3 * self.nq if friction is not None else 0)
        # What this loop builds (Functions, C loops, rollouts), shared with its `at_step` copies.
        self._built: dict[str, object] = {}
        self._rollouts: dict[tuple, cs.Function] = {}
        self._build_lock = threading.Lock()  # guards _piece_locks
        self._piece_locks: dict[str, threading.Lock] = {}

    @classmethod
    def for_uncertain(
        cls,
        dynamics: Dynamics,
        uncertain: str = PAYLOAD,
        dt: float = CONTROL_PERIOD_S,
        compensate: bool = False,
    ) -> ClosedLoop:
        """The loop an uncertain set plans with (friction.UNCERTAIN_SETS): the paper's
        frictionless one, or the arm's friction with its Coulomb values in θ; with
        `compensate`, the arm's friction in the plant and compensated by the law."""
        if uncertain not in UNCERTAIN_SETS:
            raise ValueError(
                f"uncertain must be one of {list(UNCERTAIN_SETS)}, got {reprlib.repr(uncertain)}"
            )
        uncertain_friction = uncertain == PAYLOAD_AND_FRICTION
        friction = dynamics.robot.friction if uncertain_friction or compensate else None
        return cls(dynamics, dt, friction, uncertain_friction, compensate)

    def at_step(self, dt: float) -> ClosedLoop:
        """This closed loop at time step dt, sharing everything built so far and later (no
        Function depends on dt: it is an input)."""
        if not dt > 0:
            raise ValueError(f"time step must be positive, got {dt}")
        other = copy.copy(self)  # the same dicts and lock
        other.dt = dt
        return other

    def _symbols(self):
        return (
            cs.SX.sym("x", self.nx),
            cs.SX.sym("ref", REF_DIM),
            cs.SX.sym("R_ref", 3, 3),
            cs.SX.sym("p_c", self.n_nominal),
            cs.SX.sym("gains", N_GAINS),
            cs.SX.sym("dt"),
        )

    def _advance(self, x, qdd, s, ref, h):
        n = self.nq
        v_next = x[n : 2 * n] + h * qdd
        z_next = self.law.integral_step_sx(x[2 * n :], ref, s, h)
        return cs.vertcat(x[:n] + h * v_next, v_next, z_next)

    def nominal_inputs(
        self, payload: np.ndarray, friction: JointFriction | None = None
    ) -> np.ndarray:
        """The input p_c of this loop's Functions: the payload's nominal, and with friction
        the joints' [F_c, F_v, I_a] (`friction`, default the loop's own)."""
        if self.friction is None:
            return np.asarray(payload, dtype=float)
        return np.r_[payload, (friction or self.friction).vector]

    def _payload(self, p_c):
        """The payload's part of p_c (all of it without friction: the paper's graphs)."""
        return p_c if self.friction is None else p_c[:N_PARAMS]

    def _friction_terms(self, p_c):
        """(F_c, F_v, I_a) of the nominal friction in p_c."""
        n = self.nq
        return tuple(p_c[N_PARAMS + k * n : N_PARAMS + (k + 1) * n] for k in range(3))

    def _friction_sx(self, v, p_c, h, coulomb=None):
        """(τ_f(v), I_a + h D(v)) of the nominal friction in p_c, its Coulomb replaced by
        `coulomb` (the plant's, when it is uncertain)."""
        F_c, F_v, I_a = self._friction_terms(p_c)
        F_c = F_c if coulomb is None else coulomb
        slope = cs.tanh(v / SMOOTHING)
        D = F_c * (1 - slope**2) / SMOOTHING + F_v
        return friction_torque_sx(v, F_c, F_v), I_a + h * D

    def _law(self, q, v, z, ref, R_ref, p_c, gains, h):
        """The law (6)-(7) at the nominal p_c, compensating its friction when `compensate`."""
        compensated = self._friction_terms(p_c)[:2] if self.compensate else None
        return self.law.torque_sx(q, v, z, ref, R_ref, self._payload(p_c), gains, h, compensated)

    def _coulomb(self, theta):
        """The plant's Coulomb friction in θ when uncertain (None: the nominal's)."""
        return theta[N_PARAMS:] if self.uncertain_friction else None

    def _plant_qdd(self, q, v, u, p, p_c, h):
        """The plant's q̈ under torque u, carrying θ = p (payload, and F_c when uncertain;
        the rest of its friction is the nominal's)."""
        dyn = self.dynamics
        if self.friction is None:
            return dyn.forward_dynamics_sx(q, v, u, p)
        tau_f, extra = self._friction_sx(v, p_c, h, self._coulomb(p))
        M_h = dyn.mass_matrix_sx(q, p[:N_PARAMS]) + cs.diag(extra)
        return cs.solve(M_h, u - dyn.nonlinear_sx(q, v, p[:N_PARAMS]) - tau_f)

    def _nominal_qdd(self, q, v, qdd_c, p_c, h):
        """(q̈, R): the plant's q̈ at θ = θ_c under the law's torque, whose q̈_c is the
        nominal rigid body's, and the Cholesky factor R of M_h (B without friction)."""
        B = self.dynamics.mass_matrix_sx(q, self._payload(p_c))
        if self.friction is None:
            return qdd_c, cs.chol(B)
        tau_f, extra = self._friction_sx(v, p_c, h)
        R = cs.chol(B + cs.diag(extra))
        # u = B q̈_c + C q̇ + g (+ τ_f(v) when the law compensates it: at θ_c it cancels)
        rest = extra * qdd_c if self.compensate else extra * qdd_c + tau_f
        return qdd_c - chol_solve(R, rest), R

    def _residual_sx(self, q, v, qdd, theta, p_c, h):
        """G(q, v, q̈, θ): the torque the plant carrying θ needs for q̈ (linear in θ)."""
        G = self.dynamics.rnea_sx(q, v, qdd, theta[:N_PARAMS])
        if self.friction is None:
            return G
        tau_f, extra = self._friction_sx(v, p_c, h, self._coulomb(theta))
        return G + extra * qdd + tau_f

    def _qdd_theta(self, q, v, qdd, R, p_c, h):
        """q̈_θ = -M_h⁻¹ ∂G/∂θ at θ_c = p_c[:n_theta] (n, n_theta): [p_c, F_c] or p_c."""
        theta = cs.SX.sym("theta", self.n_theta)
        G = self._residual_sx(q, v, qdd, theta, p_c, h)
        dG = cs.substitute(cs.jacobian(G, theta), theta, p_c[: self.n_theta])
        return -chol_solve(R, dG)

    def _qdd_direction(self, q, v, qdd, R, p_c, h, b):
        """q̈_θ b, by a directional derivative."""
        theta = cs.SX.sym("theta", self.n_theta)
        G = self._residual_sx(q, v, qdd, theta, p_c, h)
        dG = cs.substitute(cs.jtimes(G, theta, b), theta, p_c[: self.n_theta])
        return -chol_solve(R, dG)

    def ee_state_sx(self, x):
        """X = [r_e, v_e]: EE position and linear velocity, base frame."""
        q, v = x[: self.nq], x[self.nq : 2 * self.nq]
        pos, _ = self.dynamics.ee_pose_sx(q)
        return cs.vertcat(pos, cs.jtimes(pos, q, v))

    @built_once
    def step(self) -> cs.Function:
        """closed_loop_step(x, ref, R_ref, p, p_c, gains, dt) -> (x_next, u, X): the plant
        carrying θ = p (the true payload, and F_c when friction is uncertain)."""
        x, ref, R_ref, p_c, gains, dt = self._symbols()
        p = cs.SX.sym("p", self.n_theta)
        n = self.nq
        q, v, z = x[:n], x[n : 2 * n], x[2 * n :]
        u, s, _ = self._law(q, v, z, ref, R_ref, p_c, gains, dt)
        qdd = self._plant_qdd(q, v, u, p, p_c, dt)
        x_next = self._advance(x, qdd, s, ref, dt)
        return cs.Function(
            "closed_loop_step",
            [x, ref, R_ref, p, p_c, gains, dt],
            [x_next, u, self.ee_state_sx(x)],
            ["x", "ref", "R_ref", "p", "p_c", "gains", "dt"],
            ["x_next", "u", "X"],
        )

    @built_once
    def sensitivity_step(self) -> cs.Function:
        """The nominal closed loop (p = p_c) and its sensitivities, all at the current step.

        sensitivity_step(x, Pi, ref, R_ref, p_c, gains, dt) -> (x_next, Pi_next, u, Theta, X, XPi)
        """
        x, ref, R_ref, p_c, gains, h = self._symbols()
        Pi = cs.SX.sym("Pi", self.nx, self.n_theta)
        n = self.nq
        q, v, z = x[:n], x[n : 2 * n], x[2 * n :]
        u, s, qdd_c = self._law(q, v, z, ref, R_ref, p_c, gains, h)
        qdd, R = self._nominal_qdd(q, v, qdd_c, p_c, h)
        x_next = self._advance(x, qdd, s, ref, h)
        # (∂/∂x) Π for y = (u, q̈), as ∂y/∂q Π_q + ∂y/∂q̇ Π_v + ∂y/∂z Π_z: 7 + 7 cheap + 6
        # trivial directions cost about half of 10 directional derivatives over all of x.
        y = cs.vertcat(u, qdd)
        Pi_q0, Pi_v0, Pi_z0 = Pi[:n, :], Pi[n : 2 * n, :], Pi[2 * n :, :]
        d = cs.jacobian(y, q) @ Pi_q0 + cs.jacobian(y, v) @ Pi_v0 + cs.jacobian(y, z) @ Pi_z0
        Theta, dqdd = d[:n, :], d[n:, :]
        # F_θ: q̈_θ = -M_h⁻¹ ∂G/∂θ at (q, v, q̈), θ = θ_c (G is linear in the payload's
        # dynamic parameters and in F_c, so this is cheap).
        qdd_p = self._qdd_theta(q, v, qdd, R, p_c, h)
        Pi_v = Pi_v0 + h * (dqdd + qdd_p)
        Pi_q = Pi_q0 + h * Pi_v
        Pi_z = Pi_z0 - h * (cs.jacobian(s, q) @ Pi_q0)
        X = self.ee_state_sx(x)
        XPi = cs.jacobian(X, q) @ Pi_q0 + cs.jacobian(X, v) @ Pi_v0
        outputs = [x_next, cs.vertcat(Pi_q, Pi_v, Pi_z), u, Theta, X, XPi]
        return cs.Function(
            "sensitivity_step",
            [x, Pi, ref, R_ref, p_c, gains, h],
            outputs,
            ["x", "Pi", "ref", "R_ref", "p_c", "gains", "dt"],
            ["x_next", "Pi_next", "u", "Theta", "X", "XPi"],
        )

    @built_once
    def direction_step(self) -> cs.Function:
        """The nominal closed loop and its sensitivity along one parameter direction b.

        direction_step(x, pi, ref, R_ref, p_c, gains, dt, b) -> (x_next, pi_next), with
        pi = Π b: the same recursion as `sensitivity_step` for one column (directional
        derivatives instead of Jacobians, about a third of the operations). A cost whose
        adjoint on Π is rank one, vᵀ ᵡΠ b as in the gradient of λmax, needs only this.
        """
        x, ref, R_ref, p_c, gains, h = self._symbols()
        pi = cs.SX.sym("pi", self.nx)
        b = cs.SX.sym("b", self.n_theta)
        n = self.nq
        q, v, z = x[:n], x[n : 2 * n], x[2 * n :]
        u, s, qdd_c = self._law(q, v, z, ref, R_ref, p_c, gains, h)
        qdd, R = self._nominal_qdd(q, v, qdd_c, p_c, h)
        x_next = self._advance(x, qdd, s, ref, h)
        pi_q0, pi_v0, pi_z0 = pi[:n], pi[n : 2 * n], pi[2 * n :]
        dqdd = cs.jtimes(qdd, x, pi)
        qdd_b = self._qdd_direction(q, v, qdd, R, p_c, h, b)
        pi_v = pi_v0 + h * (dqdd + qdd_b)
        pi_q = pi_q0 + h * pi_v
        pi_z = pi_z0 - h * cs.jtimes(s, q, pi_q0)
        outputs = [x_next, cs.vertcat(pi_q, pi_v, pi_z)]
        return cs.Function(
            "direction_step",
            [x, pi, ref, R_ref, p_c, gains, h, b],
            outputs,
            ["x", "pi", "ref", "R_ref", "p_c", "gains", "dt", "b"],
            ["x_next", "pi_next"],
        )

    @built_once
    def nominal_step(self) -> cs.Function:
        """nominal_step(x, ref, R_ref, p_c, gains, dt) -> x_next: the nominal closed loop
        (p = p_c), the same expression as sensitivity_step's x_next."""
        x, ref, R_ref, p_c, gains, h = self._symbols()
        n = self.nq
        q, v = x[:n], x[n : 2 * n]
        u, s, qdd_c = self._law(q, v, x[2 * n :], ref, R_ref, p_c, gains, h)
        qdd, _ = self._nominal_qdd(q, v, qdd_c, p_c, h)
        return cs.Function(
            "nominal_step",
            [x, ref, R_ref, p_c, gains, h],
            [self._advance(x, qdd, s, ref, h)],
            ["x", "ref", "R_ref", "p_c", "gains", "dt"],
            ["x_next"],
        )

    @built_once
    def step_jacobians(self) -> cs.Function:
        """What sensitivity_step multiplies Π with, at one state (no Π: steps independent).

        step_jacobians(x, ref, R_ref, p_c, gains, dt) -> (u, X, Yq, Yv, Yz, qdd_p, S_q, X_q,
        X_v): y = (u, q̈) and its Jacobians Y· w.r.t. q, v, z, F_θ's q̈_θ, ∂s/∂q, ∂X/∂q, ∂X/∂v.
        """
        x, ref, R_ref, p_c, gains, h = self._symbols()
        n = self.nq
        q, v, z = x[:n], x[n : 2 * n], x[2 * n :]
        u, s, qdd_c = self._law(q, v, z, ref, R_ref, p_c, gains, h)
        qdd, R = self._nominal_qdd(q, v, qdd_c, p_c, h)
        y = cs.vertcat(u, qdd)
        qdd_p = self._qdd_theta(q, v, qdd, R, p_c, h)
        X = self.ee_state_sx(x)
        outputs = [u, X, cs.jacobian(y, q), cs.jacobian(y, v), cs.jacobian(y, z), qdd_p]
        outputs += [cs.jacobian(s, q), cs.jacobian(X, q), cs.jacobian(X, v)]
        return cs.Function(
            "step_jacobians",
            [x, ref, R_ref, p_c, gains, h],
            [cs.densify(o) for o in outputs],
            ["x", "ref", "R_ref", "p_c", "gains", "dt"],
            ["u", "X", "Yq", "Yv", "Yz", "qdd_p", "S_q", "X_q", "X_v"],
        )

    @built_once
    def sensitivity_recursion(self) -> cs.Function:
        """sensitivity_recursion(Pi, Yq, Yv, Yz, qdd_p, S_q, X_q, X_v, dt) -> (Pi_next, Theta,
        XPi): sensitivity_step's update of Π from step_jacobians' outputs (same expressions)."""
        n, nz = self.nq, self.nx - 2 * self.nq
        Pi = cs.SX.sym("Pi", self.nx, self.n_theta)
        Yq, Yv, Yz = (
            cs.SX.sym("Yq", 2 * n, n),
            cs.SX.sym("Yv", 2 * n, n),
            cs.SX.sym("Yz", 2 * n, nz),
        )
        qdd_p, S_q = cs.SX.sym("qdd_p", n, self.n_theta), cs.SX.sym("S_q", nz, n)
        X_q, X_v = cs.SX.sym("X_q", EE_STATE_DIM, n), cs.SX.sym("X_v", EE_STATE_DIM, n)
        h = cs.SX.sym("dt")
        Pi_q0, Pi_v0, Pi_z0 = Pi[:n, :], Pi[n : 2 * n, :], Pi[2 * n :, :]
        d = Yq @ Pi_q0 + Yv @ Pi_v0 + Yz @ Pi_z0
        Theta, dqdd = d[:n, :], d[n:, :]
        Pi_v = Pi_v0 + h * (dqdd + qdd_p)
        Pi_q = Pi_q0 + h * Pi_v
        Pi_z = Pi_z0 - h * (S_q @ Pi_q0)
        XPi = X_q @ Pi_q0 + X_v @ Pi_v0
        ins = [Pi, Yq, Yv, Yz, qdd_p, S_q, X_q, X_v, h]
        return cs.Function(
            "sensitivity_recursion",
            ins,
            [cs.vertcat(Pi_q, Pi_v, Pi_z), Theta, XPi],
            ["Pi", "Yq", "Yv", "Yz", "qdd_p", "S_q", "X_q", "X_v", "dt"],
            ["Pi_next", "Theta", "XPi"],
        )

    @compiled_once
    def _nominal_accumulator(self) -> Accumulator:
        return Accumulator(self.nominal_step)

    @compiled_once
    def _plant_accumulator(self) -> Accumulator:
        return Accumulator(self.step)

    @compiled_once
    def _jacobians_batch(self) -> Batch:
        return Batch(self.step_jacobians)

    @compiled_once
    def _recursion_accumulator(self) -> Accumulator:
        return Accumulator(self.sensitivity_recursion)

    @built_once
    def ee_direction(self) -> cs.Function:
        """ee_direction(x, pi) -> ᵡΠ b = (∂X/∂x) pi for pi = Π b."""
        x, pi = cs.SX.sym("x", self.nx), cs.SX.sym("pi", self.nx)
        return cs.Function(
            "ee_direction", [x, pi], [cs.jtimes(self.ee_state_sx(x), x, pi)], ["x", "pi"], ["Xpi"]
        )

    @compiled_once
    def compiled_direction_step(self) -> cs.Function:
        return compiled(self.direction_step, reverse=True)

    def direction_rollout_function(self, n_steps: int, every_step: bool = False) -> cs.Function:
        """n_steps of the compiled direction step: (x0, pi0, refs, R_ref, p_c, gains, dt, b)
        -> (x_N, pi_N), the state and directional sensitivity after the last step, or
        (nx, n_steps) of both after every step."""
        key = (n_steps, "direction", every_step)
        body = self.compiled_direction_step  # before CASADI_LOCK: the locks' order
        with CASADI_LOCK:
            if key not in self._rollouts:
                self._rollouts[key] = self._build_direction_rollout(body, n_steps, every_step)
            return self._rollouts[key]

    @staticmethod
    def _build_direction_rollout(body, n_steps: int, every_step: bool) -> cs.Function:
        accum = body.mapaccum(f"direction_step_x{n_steps}", n_steps, 2)
        ins = [cs.MX.sym(body.name_in(i), body.sparsity_in(i)) for i in range(body.n_in())]
        refs = cs.MX.sym("refs", REF_DIM, n_steps)
        mapped = [ins[0], ins[1], refs] + [cs.repmat(i, 1, n_steps) for i in ins[3:]]
        ins[2] = refs
        xs, pis = accum(*mapped)
        outs = [xs, pis] if every_step else [xs[:, -1], pis[:, -1]]
        return cs.Function(f"direction_rollout_{n_steps}", ins, outs)

    @compiled_once
    def compiled_sensitivity_step(self) -> cs.Function:
        return compiled(self.sensitivity_step, reverse=REVERSE_RARELY_USED)

    @compiled_once
    def compiled_step(self) -> cs.Function:
        return compiled(self.step)

    @compiled_on_demand
    def compiled_step_with_reverse(self) -> cs.Function:
        """`step` and its reverse: rollouts carrying another θ than θ_c that a gradient
        flows through (an excitation's scenarios, sens_planner.excitation); 11x faster than
        the symbolic step's (22 vs 254 ms for Traj1's gradient at 5 ms)."""
        return compiled(self.step, reverse=True)

    @built_once
    def controller_step(self) -> cs.Function:
        """controller_step(q, v, z, ref, R_ref, p_c, gains, dt, friction) -> (tau, z_next, s,
        X): the one law (6)-(7) (`ControlLaw.function`) and the EE state X = [r_e, v_e], what
        the controller runs per state."""
        law = self.law.function
        ins = [cs.SX.sym(law.name_in(i), law.sparsity_in(i)) for i in range(law.n_in())]
        X = self.ee_state_sx(cs.vertcat(ins[0], ins[1]))
        return cs.Function(
            "controller_step", ins, [*law(*ins), X], law.name_in(), [*law.name_out(), "X"]
        )

    @compiled_once
    def compiled_controller_step(self) -> Call:
        """controller_step compiled, on fixed buffers (`compiled.Call`): at 1 kHz the
        interpreted graph, or CasADi's call of the compiled one, would take most of the
        period. One caller at a time."""
        return Call(self.controller_step)

    def compile(self, threads: int = 2) -> None:
        """Build every compiled piece now, `threads` gcc at a time (each cached on disk by
        content: on a machine that built them once, this loads them in milliseconds)."""
        compile_loops([self], threads)

    def rollout_function(self, n_steps: int, sensitivity: bool = True) -> cs.Function:
        key = (n_steps, sensitivity)
        body = self.compiled_sensitivity_step if sensitivity else self.compiled_step
        with CASADI_LOCK:  # (after the compiled piece's lock: the locks' order)
            if key not in self._rollouts:  # building a long mapaccum takes ~0.1 s: keep it
                self._rollouts[key] = self._build_rollout(body, n_steps, sensitivity)
            return self._rollouts[key]

    @staticmethod
    def _build_rollout(body, n_steps: int, sensitivity: bool) -> cs.Function:
        """N steps of the compiled step (mapaccum); refs is an (18, N) input, the rest fixed.

        Inputs: x0[, Pi0], refs, R_ref[, p], p_c, gains. Outputs: the step's outputs over
        the N steps, stacked horizontally (states after each step).
        """
        n_accum = 2 if sensitivity else 1
        accum = body.mapaccum(f"{body.name()}_x{n_steps}", n_steps, n_accum)
        ins = [cs.MX.sym(body.name_in(i), body.sparsity_in(i)) for i in range(body.n_in())]
        mapped = [
            ins[i] if i < n_accum else cs.repmat(ins[i], 1, n_steps) for i in range(body.n_in())
        ]
        refs = cs.MX.sym("refs", REF_DIM, n_steps)
        mapped[n_accum] = refs  # the reference is the one input that changes per step
        ins[n_accum] = refs
        return cs.Function(f"rollout_{n_steps}", ins, accum(*mapped))

    def nominal_states(self, x0, refs, R_ref, p_c, gains) -> np.ndarray:
        """(N+1, nx) states of the nominal run (p = p_c) over refs (N, 18) from x0: the first
        of `simulate`'s passes alone, ~1/8 of its work (the planner's screening)."""
        refs = np.ascontiguousarray(refs, dtype=float)
        x = np.empty((refs.shape[0] + 1, self.nx))
        x[0] = x0
        self._nominal_accumulator.run(
            len(refs), 1, [x[0], refs, R_ref, p_c, gains, self.dt], [x[1:]]
        )
        return x

    def simulate(
        self,
        x0: np.ndarray,
        refs: np.ndarray,
        R_ref: np.ndarray,
        p_c: np.ndarray,
        gains: np.ndarray,
        p: np.ndarray | None = None,
    ) -> Rollout:
        """Run the loop over refs (N, 18) from x0, at the step `dt` of this closed loop.

        With p None: the nominal run (p = p_c) with its sensitivities. With a payload p:
        the run of the plant carrying p, without sensitivities.
        """
        refs = np.asarray(refs, dtype=float)
        N = refs.shape[0]
        x0 = np.asarray(x0, dtype=float)
        t = self.dt * np.arange(N + 1)
        if p is not None:  # one C loop of the plant's step (no per-length build)
            x, u = np.empty((N + 1, self.nx)), np.empty((N, self.nq))
            X = np.empty((N, EE_STATE_DIM))
            x[0] = x0
            inputs = [x0, refs, R_ref, p, p_c, gains, self.dt]
            self._plant_accumulator.run(N, 1, inputs, [x[1:], u, X])
            return Rollout(t, x, u, X)
        # Three C loops write straight into numpy arrays: the nominal states (sequential,
        # an eighth of the work), the Jacobians at every state (independent: SIMD lanes), and
        # the cheap recursion of Π. Pipelined over chunks of steps on two threads: chunk c's
        # Jacobians need only its states, its recursion only its Jacobians and Π at its start.
        # Step k's column-major (rows x 10) blocks are the C-order (10, rows) slices [k].
        nx, nq, nz = self.nx, self.nq, self.nx - 2 * self.nq
        x = np.empty((N + 1, nx))
        x[0] = x0
        fixed = [R_ref, p_c, gains, self.dt]
        jac = self._jacobians_batch
        u, X = np.empty((N, nq)), np.empty((N, EE_STATE_DIM))
        J = [np.empty((N, r * c)) for r, c in [(2 * nq, nq), (2 * nq, nq), (2 * nq, nz)]]
        n_theta = self.n_theta
        J += [np.empty((N, r * c)) for r, c in [(nq, n_theta), (nz, nq), (6, nq), (6, nq)]]
        Pi = np.empty((N + 1, n_theta, nx))
        Pi[0] = 0.0
        Theta, XPi = np.empty((N, n_theta, nq)), np.empty((N, n_theta, EE_STATE_DIM))
        steps = max(-(-N // CHUNKS), MIN_CHUNK)
        size = jac.lanes * -(-steps // jac.lanes)  # whole SIMD blocks of the Batch
        bounds = [*range(0, N, size), N]

        def nominal(c):
            c0, c1 = bounds[c], bounds[c + 1]
            self._nominal_accumulator.run(
                c1 - c0, 1, [x[c0], refs[c0:c1], *fixed], [x[c0 + 1 : c1 + 1]]
            )

        def jacobians(c):
            jac.run([x[:N], refs, *fixed], [u, X, *J], bounds[c], bounds[c + 1])

        def recursion(c):
            c0, c1 = bounds[c], bounds[c + 1]
            self._recursion_accumulator.run(
                c1 - c0,
                1,
                [Pi[c0].ravel(), *(j[c0:c1] for j in J), self.dt],  # ravel: Π's memory order
                [Pi[c0 + 1 : c1 + 1], Theta[c0:c1], XPi[c0:c1]],
            )

        pipelined(len(bounds) - 1, nominal, jacobians, recursion)
        return Rollout(
            t=t,
            x=x,
            u=u,
            X=X,
            Pi=Pi.transpose(0, 2, 1),
            Theta=Theta.transpose(0, 2, 1),
            XPi=XPi.transpose(0, 2, 1),
        )
