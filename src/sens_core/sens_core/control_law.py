"""The task-space torque law (6) with integral action (7), written once.

Its one source is `ControlLaw.torque_sx`. The controller node (process `controller_node`)
evaluates it at 1 kHz as `ControlLaw(dynamics).function`, compiled to C; the planner's
closed loop (`closed_loop.ClosedLoop`) builds its step from the same expressions and
differentiates it (closed-loop sensitivity). It is always evaluated at the nominal payload
p_c (an input), never at the true one.

Task s = (r_e, φ_e): EE position (base frame) and rotation vector φ_e = log3(R_refᵀ R_e)
of the EE orientation relative to a reference orientation R_ref (the trajectory's start).
The orientation error is the difference of rotation vectors, s_d - s, as in the paper, and
J_s = ∂s/∂q is the analytic Jacobian of that representation, so ṡ = J_s q̇ exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import casadi as cs
import numpy as np

from .dynamics import Dynamics
from .friction import SMOOTHING
from .payload import N_PARAMS

TASK_DIM = 6
REF_DIM = 3 * TASK_DIM  # s_d, ṡ_d, s̈_d
# Null-space damping k_d (1/s), not given in the paper. At 10 the Panda's self-motion drifts
# up to 0.9 rad over Traj1 even at the nominal payload and, for some payloads of the
# ellipsoid, grows until joint 3 hits its limit; at 30 the worst of 30 draws stays at 0.7 rad.
NULL_SPACE_DAMPING = 30.0
# The paper's task gains (Sec. V): diagonals of K_s, D_s and, with integral action, K_I.
PAPER_K_S, PAPER_D_S, PAPER_K_I = 480.0, 60.0, 60.0


def _diag6(value) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (TASK_DIM,)).copy()
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"gains must be finite and >= 0, got {value!r}")
    return arr


@dataclass(frozen=True)
class Gains:
    """Gains of (6)-(7): diagonals of K_s, D_s, K_I (1/s², 1/s, 1/s³), null-space damping k_d (1/s).

    The paper's values; k_d is not given there. K_I = 0 switches the integral action off.
    """

    K_s: np.ndarray = field(default_factory=lambda: np.full(TASK_DIM, PAPER_K_S))
    D_s: np.ndarray = field(default_factory=lambda: np.full(TASK_DIM, PAPER_D_S))
    K_I: np.ndarray = field(default_factory=lambda: np.zeros(TASK_DIM))
    k_d: float = NULL_SPACE_DAMPING

    def __post_init__(self):
        for name in ("K_s", "D_s", "K_I"):
            object.__setattr__(self, name, _diag6(getattr(self, name)))
        if not np.isfinite(self.k_d) or self.k_d < 0:
            raise ValueError(f"k_d must be finite and >= 0, got {self.k_d!r}")

    @classmethod
    def paper(cls, integral: bool = False, k_d: float = NULL_SPACE_DAMPING) -> Gains:
        """K_s = 480 I6, D_s = 60 I6, and K_I = 60 I6 when `integral`."""
        return cls(K_I=np.full(TASK_DIM, PAPER_K_I if integral else 0.0), k_d=k_d)

    @property
    def integral(self) -> bool:
        return bool(np.any(self.K_I > 0))

    def vector(self) -> np.ndarray:
        """[K_s, D_s, K_I, k_d]: the `gains` input of the CasADi functions."""
        return np.concatenate([self.K_s, self.D_s, self.K_I, [self.k_d]])


N_GAINS = 3 * TASK_DIM + 1


def chol_solve(R, b):
    """x with RᵀR x = b, for an upper-triangular R (forward then back substitution)."""
    n = R.shape[0]
    y = [None] * n
    for i in range(n):
        acc = b[i, :]
        for k in range(i):
            acc = acc - R[k, i] * y[k]
        y[i] = acc / R[i, i]
    x = [None] * n
    for i in reversed(range(n)):
        acc = y[i]
        for k in range(i + 1, n):
            acc = acc - R[i, k] * x[k]
        x[i] = acc / R[i, i]
    return cs.vertcat(*x)


def friction_torque_sx(v, F_c, F_v):
    """τ_f(q̇) = F_c ⊙ tanh(q̇/ε) + F_v ⊙ q̇: the joints' friction as the closed loop models it
    and as the law compensates it (sens_core/friction.py)."""
    return F_c * cs.tanh(v / SMOOTHING) + F_v * v


def spd_solve(A, b):
    """A⁻¹ b for a symmetric positive definite A (Cholesky)."""
    return chol_solve(cs.chol(A), b)


class ControlLaw:
    """Law (6)-(7) as CasADi expressions and one named Function."""

    def __init__(self, dynamics: Dynamics):
        self.dynamics = dynamics

    def torque_sx(self, q, v, z, ref, R_ref, p_c, gains, dt, compensated=None):
        """(u, s, q̈_c): torque of (6), task s(q), and q̈_c = B⁻¹(u - C q̇ - g) at p_c.

        `compensated` (F_c, F_v): the joints' friction the law adds as a feed-forward,
        u + τ_f(q̇) at the measured q̇ (None: the paper's law; q̈_c stays the rigid body's).

        z = ∫(s_d - s)dt is the integral state of (7). q̈_c is the joint acceleration the
        nominal model predicts under u (the plant's when p = p_c); the sensitivity uses it.
        Law (6) at the control period dt, as a semi-implicit Euler plant steps (MuJoCo's,
        the planner's): q_k = q_k-1 + dt·q̇_k, so q̇_k is the velocity of the half step
        before, and so is the velocity feedback, ṡ = J_s q̇ - dt/2·J̇_s q̇ = (s_k - s_k-1)/dt
        + O(dt²), against ṡ_d half a step earlier (`Trajectory.at`). Taken at t_k, both
        would be O(dt) offsets (a 2.5e-5 m tracking bias on Traj1 at 1 kHz, against 4e-7).
        """
        dyn = self.dynamics
        K_s, D_s, K_I, k_d = gains[0:6], gains[6:12], gains[12:18], gains[18]
        s_d, ds_d, dds_d = ref[0:6], ref[6:12], ref[12:18]
        s = dyn.task_sx(q, R_ref)
        J = cs.jacobian(s, q)
        Jv = J @ v
        Jdot_v = cs.jtimes(cs.jtimes(s, q, v), q, v)  # J̇_s q̇ = d²s/dt² at q̈ = 0
        B = dyn.mass_matrix_sx(q, p_c)
        n = dyn.nonlinear_sx(q, v, p_c)  # C(q, q̇, p_c) q̇ + g(q, p_c)
        R_B = cs.chol(B)  # B = R_Bᵀ R_B
        Binv_JT = chol_solve(R_B, J.T)  # B⁻¹ J_sᵀ, so J_s B⁻¹ = Binv_JTᵀ
        ds = Jv - dt / 2 * Jdot_v  # the half step's task velocity (see above)
        y = dds_d + D_s * (ds_d - ds) + K_s * (s_d - s) + K_I * z - Jdot_v
        # (J_s B⁻¹)† y = (J_s B⁻¹)ᵀ (J_s B⁻² J_sᵀ)⁻¹ y  (Moore-Penrose)
        w_task = spd_solve(Binv_JT.T @ Binv_JT, y)
        # P⊥ τ_N with τ_N = -k_d B q̇ and P⊥ = I - J_sᵀ J̄_sᵀ, J̄_s = B⁻¹J_sᵀ Λ, Λ = (J_s B⁻¹ J_sᵀ)⁻¹:
        # P⊥ B q̇ = B q̇ - J_sᵀ Λ J_s q̇.
        w_null = spd_solve(J @ Binv_JT, Jv)
        u = Binv_JT @ w_task + n - k_d * (B @ v - J.T @ w_null)
        qdd_c = chol_solve(R_B, Binv_JT @ w_task) + k_d * (Binv_JT @ w_null - v)
        if compensated is not None:
            u = u + friction_torque_sx(v, *compensated)
        return u, s, qdd_c

    @staticmethod
    def integral_step_sx(z, ref, s, dt):
        """z⁺ = z + dt (s_d - s): the integral of (7), forward Euler at the control period."""
        return z + dt * (ref[0:6] - s)

    @cached_property
    def function(self) -> cs.Function:
        """control_law(q, v, z, ref, R_ref, p_c, gains, dt, friction) -> (tau, z_next, s);
        `friction` = [F_c, F_v] (2 nq) is what the law compensates (zeros: the paper's law)."""
        n = self.dynamics.nq
        q, v = cs.SX.sym("q", n), cs.SX.sym("v", n)
        z, ref = cs.SX.sym("z", TASK_DIM), cs.SX.sym("ref", REF_DIM)
        R_ref = cs.SX.sym("R_ref", 3, 3)
        p_c, gains = cs.SX.sym("p_c", N_PARAMS), cs.SX.sym("gains", N_GAINS)
        dt, friction = cs.SX.sym("dt"), cs.SX.sym("friction", 2 * n)
        compensated = (friction[:n], friction[n:])
        tau, s, _ = self.torque_sx(q, v, z, ref, R_ref, p_c, gains, dt, compensated)
        return cs.Function(
            "control_law",
            [q, v, z, ref, R_ref, p_c, gains, dt, friction],
            [tau, self.integral_step_sx(z, ref, s, dt), s],
            ["q", "v", "z", "ref", "R_ref", "p_c", "gains", "dt", "friction"],
            ["tau", "z_next", "s"],
        )
