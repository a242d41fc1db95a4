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
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as cs
import numpy as np

from .compiled import compiled
from .control_law import CONTROL_PERIOD_S, N_GAINS, REF_DIM, TASK_DIM, ControlLaw, chol_solve
from .dynamics import Dynamics
from .payload import N_PARAMS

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


def _split_columns(matrix: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """(rows, cols·N) horizontally stacked blocks -> (N, rows, cols)."""
    return np.asarray(matrix).reshape(rows, -1, cols).transpose(1, 0, 2)


class ClosedLoop:
    """Step map, sensitivity step and whole-horizon rollouts of the controlled robot."""

    def __init__(self, dynamics: Dynamics | None = None, dt: float = CONTROL_PERIOD_S):
        if not dt > 0:
            raise ValueError(f"time step must be positive, got {dt}")
        self.dynamics = dynamics or Dynamics()
        self.law = ControlLaw(self.dynamics)
        self.dt = dt
        self.nq = self.dynamics.nq
        self.nx = 2 * self.nq + TASK_DIM
        self._rollouts: dict[tuple[int, bool], cs.Function] = {}

    def _symbols(self):
        return (
            cs.SX.sym("x", self.nx),
            cs.SX.sym("ref", REF_DIM),
            cs.SX.sym("R_ref", 3, 3),
            cs.SX.sym("p_c", N_PARAMS),
            cs.SX.sym("gains", N_GAINS),
            cs.SX.sym("dt"),
        )

    def _advance(self, x, qdd, s, ref, h):
        n = self.nq
        v_next = x[n : 2 * n] + h * qdd
        z_next = self.law.integral_step_sx(x[2 * n :], ref, s, h)
        return cs.vertcat(x[:n] + h * v_next, v_next, z_next)

    def ee_state_sx(self, x):
        """X = [r_e, v_e]: EE position and linear velocity, base frame."""
        q, v = x[: self.nq], x[self.nq : 2 * self.nq]
        pos, _ = self.dynamics.ee_pose_sx(q)
        return cs.vertcat(pos, cs.jtimes(pos, q, v))

    @cached_property
    def step(self) -> cs.Function:
        """closed_loop_step(x, ref, R_ref, p, p_c, gains, dt) -> (x_next, u, X): true payload p."""
        x, ref, R_ref, p_c, gains, dt = self._symbols()
        p = cs.SX.sym("p", N_PARAMS)
        n = self.nq
        q, v, z = x[:n], x[n : 2 * n], x[2 * n :]
        u, s, _ = self.law.torque_sx(q, v, z, ref, R_ref, p_c, gains)
        qdd = self.dynamics.forward_dynamics_sx(q, v, u, p)
        x_next = self._advance(x, qdd, s, ref, dt)
        return cs.Function(
            "closed_loop_step",
            [x, ref, R_ref, p, p_c, gains, dt],
            [x_next, u, self.ee_state_sx(x)],
            ["x", "ref", "R_ref", "p", "p_c", "gains", "dt"],
            ["x_next", "u", "X"],
        )

    @cached_property
    def sensitivity_step(self) -> cs.Function:
        """The nominal closed loop (p = p_c) and its sensitivities, all at the current step.

        sensitivity_step(x, Pi, ref, R_ref, p_c, gains, dt) -> (x_next, Pi_next, u, Theta, X, XPi)
        """
        x, ref, R_ref, p_c, gains, h = self._symbols()
        Pi = cs.SX.sym("Pi", self.nx, N_PARAMS)
        dyn, n = self.dynamics, self.nq
        q, v, z = x[:n], x[n : 2 * n], x[2 * n :]
        u, s, qdd = self.law.torque_sx(q, v, z, ref, R_ref, p_c, gains)
        x_next = self._advance(x, qdd, s, ref, h)
        # (∂/∂x) Π for y = (u, q̈_c), as ∂y/∂q Π_q + ∂y/∂q̇ Π_v + ∂y/∂z Π_z: 7 + 7 cheap + 6
        # trivial directions cost about half of 10 directional derivatives over all of x.
        y = cs.vertcat(u, qdd)
        Pi_q0, Pi_v0, Pi_z0 = Pi[:n, :], Pi[n : 2 * n, :], Pi[2 * n :, :]
        d = cs.jacobian(y, q) @ Pi_q0 + cs.jacobian(y, v) @ Pi_v0 + cs.jacobian(y, z) @ Pi_z0
        Theta, dqdd = d[:n, :], d[n:, :]
        # F_p: q̈_p = -B⁻¹ ∂ID/∂p at (q, v, q̈_c), p = p_c (ID is linear in the payload's
        # dynamic parameters, so this is cheap).
        p = cs.SX.sym("p", N_PARAMS)
        dID_dp = cs.substitute(cs.jacobian(dyn.rnea_sx(q, v, qdd, p), p), p, p_c)
        qdd_p = -chol_solve(cs.chol(dyn.mass_matrix_sx(q, p_c)), dID_dp)
        Pi_v = Pi_v0 + h * (dqdd + qdd_p)
        Pi_q = Pi_q0 + h * Pi_v
        Pi_z = Pi_z0 - h * (cs.jacobian(s, q) @ Pi_q0)
        X = self.ee_state_sx(x)
        XPi = cs.jacobian(X, q) @ Pi_q0 + cs.jacobian(X, v) @ Pi_v0
        outputs = cs.cse([x_next, cs.vertcat(Pi_q, Pi_v, Pi_z), u, Theta, X, XPi])
        return cs.Function(
            "sensitivity_step",
            [x, Pi, ref, R_ref, p_c, gains, h],
            outputs,
            ["x", "Pi", "ref", "R_ref", "p_c", "gains", "dt"],
            ["x_next", "Pi_next", "u", "Theta", "X", "XPi"],
        )

    @cached_property
    def compiled_sensitivity_step(self) -> cs.Function:
        return compiled(self.sensitivity_step, reverse=True)

    @cached_property
    def compiled_step(self) -> cs.Function:
        return compiled(self.step)

    def rollout_function(self, n_steps: int, sensitivity: bool = True) -> cs.Function:
        key = (n_steps, sensitivity)
        if key not in self._rollouts:  # building a long mapaccum takes ~0.1 s: keep it
            self._rollouts[key] = self._build_rollout(n_steps, sensitivity)
        return self._rollouts[key]

    def _build_rollout(self, n_steps: int, sensitivity: bool) -> cs.Function:
        """N steps of the compiled step (mapaccum); refs is an (18, N) input, the rest fixed.

        Inputs: x0[, Pi0], refs, R_ref[, p], p_c, gains. Outputs: the step's outputs over
        the N steps, stacked horizontally (states after each step).
        """
        body = self.compiled_sensitivity_step if sensitivity else self.compiled_step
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
        f = self.rollout_function(N, sensitivity=p is None)
        fixed = [R_ref, p_c, gains, self.dt] if p is None else [R_ref, p, p_c, gains, self.dt]
        first = [x0, np.zeros((self.nx, N_PARAMS))] if p is None else [x0]
        out = [o.full() for o in f(*first, refs.T, *fixed)]
        t = self.dt * np.arange(N + 1)
        if p is not None:
            xs, us, Xs = out
            return Rollout(t, np.vstack([x0, xs.T]), us.T, Xs.T)
        xs, Pis, us, Thetas, Xs, XPis = out
        return Rollout(
            t=t,
            x=np.vstack([x0, xs.T]),
            u=us.T,
            X=Xs.T,
            Pi=np.concatenate([first[1][None], _split_columns(Pis, self.nx, N_PARAMS)]),
            Theta=_split_columns(Thetas, self.nq, N_PARAMS),
            XPi=_split_columns(XPis, EE_STATE_DIM, N_PARAMS),
        )
