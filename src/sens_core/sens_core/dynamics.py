"""Differentiable dynamics of the Panda + payload in CasADi, built from the one robot description.

`pin` 4.1 has no `pinocchio.casadi`, so the recursive Newton-Euler algorithm is written here
on CasADi SX with the numeric joint placements and link inertias of the Pinocchio model;
the payload enters the last link symbolically through (2)-(4). Pinocchio (numeric) is the
reference the tests compare against.

Spatial vectors follow Pinocchio: motion = [linear; angular], force = [linear; angular].
Link inertias are carried as dynamic parameters (m, h = m·c, I_o), with I_o the rotational
inertia about the link frame origin, so that adding the payload is a plain sum.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as cs
import numpy as np
import pinocchio as pin

from .payload import COM, INERTIA, MASS, N_PARAMS
from .robot import Robot

_AXES = {"RX": 0, "RY": 1, "RZ": 2}


def skew(w):
    """Matrix S(w) with S(w) x = w × x."""
    return cs.vertcat(
        cs.horzcat(0, -w[2], w[1]),
        cs.horzcat(w[2], 0, -w[0]),
        cs.horzcat(-w[1], w[0], 0),
    )


def vee(S):
    """Inverse of skew for the skew-symmetric part of S."""
    return 0.5 * cs.vertcat(S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1])


def inertia_from_vector(i6):
    """Symmetric 3x3 inertia from [Ixx, Ixy, Ixz, Iyy, Iyz, Izz]."""
    ixx, ixy, ixz, iyy, iyz, izz = (i6[k] for k in range(6))
    return cs.vertcat(
        cs.horzcat(ixx, ixy, ixz), cs.horzcat(ixy, iyy, iyz), cs.horzcat(ixz, iyz, izz)
    )


def steiner(m, c):
    """m·S(c)ᵀS(c): inertia of a point mass m at c about the origin, (4)."""
    S = skew(c)
    return m * (S.T @ S)


def log3(R):
    """Rotation vector φ (axis·angle) of the rotation matrix R, smooth for angles in [0, π).

    θ = atan2(|v|, (tr R - 1)/2) with v = vee(R) = sin θ · axis, φ = (θ / |v|) v. Near θ = 0
    the factor θ/sin θ is its Taylor series in |v|², so φ and its derivatives stay finite at
    the identity, where trajectories start.
    """
    v = vee(R)
    c = 0.5 * (cs.trace(R) - 1)
    y = cs.dot(v, v)
    small = cs.logic_and(y < 1e-6, c > 0)
    y_safe = cs.if_else(small, 1.0, y)
    s_safe = cs.sqrt(y_safe)
    exact = cs.atan2(s_safe, c) / s_safe
    series = 1 + y / 6 + 3 * y**2 / 40 + 5 * y**3 / 112
    return cs.if_else(small, series, exact) * v


@dataclass(frozen=True)
class _Joint:
    parent: int
    rotation: np.ndarray  # placement in the parent joint frame
    translation: np.ndarray
    axis: int
    mass: float  # link dynamic parameters about the joint frame origin
    first_moment: np.ndarray
    inertia_origin: np.ndarray


def _joints(model: pin.Model) -> list[_Joint]:
    joints = []
    for i in range(1, model.njoints):
        kind = model.joints[i].shortname().removeprefix("JointModel")
        if kind not in _AXES:
            raise NotImplementedError(f"joint {model.names[i]} of type {kind} is not supported")
        Y = model.inertias[i]
        c = Y.lever
        joints.append(
            _Joint(
                parent=model.parents[i],
                rotation=model.jointPlacements[i].rotation.copy(),
                translation=model.jointPlacements[i].translation.copy(),
                axis=_AXES[kind],
                mass=Y.mass,
                first_moment=Y.mass * c,
                inertia_origin=Y.inertia + Y.mass * pin.skew(c).T @ pin.skew(c),
            )
        )
    return joints


class Dynamics:
    """CasADi model of robot + payload: symbolic builders and named, reusable Functions.

    The `*_sx` methods build expressions to compose into larger graphs (control law, closed
    loop); the properties of the same names without suffix are compiled `cs.Function`s.
    """

    def __init__(self, robot: Robot | None = None, payload_placement: pin.SE3 | None = None):
        self.robot = robot or Robot()
        self.payload_placement = payload_placement or pin.SE3.Identity()
        self.nq = self.robot.nq
        self._joints = _joints(self.robot.model)
        self._last = self.robot.last_joint - 1
        ee = self.robot.ee_in_last_joint
        # Payload frame in the last joint frame.
        self._payload_in_last = ee * self.payload_placement
        self._ee_rotation = ee.rotation.copy()
        self._ee_translation = ee.translation.copy()
        self._gravity = self.robot.model.gravity.linear.copy()

    # ---- payload algebra (2)-(4) -----------------------------------------------------------
    def payload_parameters_sx(self, p):
        """Payload dynamic parameters (m, h = m·c, I_o) about the last joint frame origin.

        CoM mapped into the last joint frame; inertia rotated into its axes (4) and shifted
        to its origin by Steiner; both sums of (2)-(3) are then linear in these values.
        """
        R = self._payload_in_last.rotation
        t = self._payload_in_last.translation
        m = p[MASS]
        c = R @ p[COM] + t
        inertia_origin = R @ inertia_from_vector(p[INERTIA]) @ R.T + steiner(m, c)
        return m, m * c, inertia_origin

    def last_link_inertia_sx(self, p):
        """Mass, CoM and inertia about the CoM of the last link with the payload, (2)-(3)."""
        j = self._joints[self._last]
        m_l, h_l, io_l = self.payload_parameters_sx(p)
        m = j.mass + m_l
        c = (j.first_moment + h_l) / m
        return m, c, j.inertia_origin + io_l - steiner(m, c)

    # ---- kinematics ------------------------------------------------------------------------
    def _joint_rotation(self, joint: _Joint, qi):
        c, s = cs.cos(qi), cs.sin(qi)
        a = joint.axis
        b, d = (a + 1) % 3, (a + 2) % 3
        Rq = cs.SX.eye(3)
        Rq[b, b], Rq[b, d], Rq[d, b], Rq[d, d] = c, -s, s, c
        return joint.rotation @ Rq

    def _placements(self, q):
        """Per joint: (rotation, translation) in the parent joint frame, as SX."""
        return [(self._joint_rotation(j, q[i]), j.translation) for i, j in enumerate(self._joints)]

    def ee_pose_sx(self, q):
        """EE position (base frame, m) and rotation matrix (EE axes in the base frame)."""
        R_world = [None] * self.nq
        p_world = [None] * self.nq
        for i, (R, t) in enumerate(self._placements(q)):
            parent = self._joints[i].parent - 1
            if parent < 0:
                R_world[i], p_world[i] = R, cs.SX(t)
            else:
                R_world[i] = R_world[parent] @ R
                p_world[i] = p_world[parent] + R_world[parent] @ t
        R_last, p_last = R_world[self._last], p_world[self._last]
        return p_last + R_last @ self._ee_translation, R_last @ self._ee_rotation

    def ee_jacobian_sx(self, q):
        """Geometric EE Jacobian [linear; angular], base-frame axes (LOCAL_WORLD_ALIGNED)."""
        pos, R = self.ee_pose_sx(q)
        J_lin = cs.jacobian(pos, q)
        J_ang = cs.horzcat(
            *[vee(cs.jacobian(R, q[i]).reshape((3, 3)) @ R.T) for i in range(self.nq)]
        )
        return cs.vertcat(J_lin, J_ang)

    # ---- task s = (r_e, φ_e) used by the controller -----------------------------------------
    def task_sx(self, q, R_ref):
        """Task s = (r_e, φ_e): EE position (m) and rotation vector of R_refᵀ R_e (rad)."""
        pos, R = self.ee_pose_sx(q)
        return cs.vertcat(pos, log3(R_ref.T @ R))

    def task_jacobian_sx(self, q, R_ref):
        """Analytic task Jacobian J_s = ∂s/∂q, so that ṡ = J_s q̇ exactly."""
        return cs.jacobian(self.task_sx(q, R_ref), q)

    def task_bias_sx(self, q, v, R_ref):
        """J̇_s q̇, the task acceleration at zero joint acceleration."""
        Jv = self.task_jacobian_sx(q, R_ref) @ v
        return cs.jacobian(Jv, q) @ v

    # ---- dynamics (5) -------------------------------------------------------------------------
    def rnea_sx(self, q, v, a, p, gravity=True):
        """Inverse dynamics B(q,p) a + C(q,v,p) v + g(q,p) (recursive Newton-Euler)."""
        n = self.nq
        m_l, h_l, io_l = self.payload_parameters_sx(p)
        placements = self._placements(q)
        vel, acc, frc = [None] * n, [None] * n, [None] * n
        a0 = -cs.SX(self._gravity) if gravity else cs.SX.zeros(3)
        for i, (R, t) in enumerate(placements):
            j = self._joints[i]
            parent = j.parent - 1
            if parent < 0:
                v_lin, v_ang = cs.SX.zeros(3), cs.SX.zeros(3)
                a_lin, a_ang = a0, cs.SX.zeros(3)
            else:
                v_lin, v_ang = vel[parent]
                a_lin, a_ang = acc[parent]
            # Motion from parent to child frame (actInv).
            v_ang_c = R.T @ v_ang
            v_lin_c = R.T @ (v_lin - cs.cross(t, v_ang))
            a_ang_c = R.T @ a_ang
            a_lin_c = R.T @ (a_lin - cs.cross(t, a_ang))
            s = cs.SX.zeros(3)
            s[j.axis] = 1
            w_joint = s * v[i]
            # v_i = X v_parent + S q̇,  a_i = X a_parent + S q̈ + v_i × S q̇
            v_ang_i = v_ang_c + w_joint
            v_lin_i = v_lin_c
            a_ang_i = a_ang_c + s * a[i] + cs.cross(v_ang_i, w_joint)
            a_lin_i = a_lin_c + cs.cross(v_lin_i, w_joint)
            vel[i], acc[i] = (v_lin_i, v_ang_i), (a_lin_i, a_ang_i)
            m, h, io = j.mass, cs.SX(j.first_moment), cs.SX(j.inertia_origin)
            if i == self._last:
                m, h, io = m + m_l, h + h_l, io + io_l
            # f = I a + v ×* I v, with I v = (m v - h × ω, I_o ω + h × v)
            p_lin = m * v_lin_i - cs.cross(h, v_ang_i)
            p_ang = io @ v_ang_i + cs.cross(h, v_lin_i)
            f_lin = m * a_lin_i - cs.cross(h, a_ang_i) + cs.cross(v_ang_i, p_lin)
            f_ang = (
                io @ a_ang_i
                + cs.cross(h, a_lin_i)
                + cs.cross(v_ang_i, p_ang)
                + cs.cross(v_lin_i, p_lin)
            )
            frc[i] = [f_lin, f_ang]
        tau = [None] * n
        for i in reversed(range(n)):
            j = self._joints[i]
            f_lin, f_ang = frc[i]
            tau[i] = f_ang[j.axis]
            parent = j.parent - 1
            if parent >= 0:
                R, t = placements[i]
                fl, fa = R @ f_lin, R @ f_ang
                frc[parent][0] = frc[parent][0] + fl
                frc[parent][1] = frc[parent][1] + fa + cs.cross(t, fl)
        return cs.vertcat(*tau)

    def mass_matrix_sx(self, q, p):
        """Joint-space inertia B(q, p), symmetric positive definite."""
        a = cs.SX.sym("a", self.nq)
        zero = cs.SX.zeros(self.nq)
        B = cs.jacobian(self.rnea_sx(q, zero, a, p, gravity=False), a)
        return cs.substitute(B, a, zero)

    def gravity_sx(self, q, p):
        return self.rnea_sx(q, cs.SX.zeros(self.nq), cs.SX.zeros(self.nq), p)

    def nonlinear_sx(self, q, v, p):
        """C(q, v, p) v + g(q, p)."""
        return self.rnea_sx(q, v, cs.SX.zeros(self.nq), p)

    def forward_dynamics_sx(self, q, v, tau, p):
        """q̈ = B(q,p)⁻¹ (τ - C(q,v,p) v - g(q,p))."""
        return cs.solve(self.mass_matrix_sx(q, p), tau - self.nonlinear_sx(q, v, p))

    # ---- named Functions -------------------------------------------------------------------
    def _symbols(self):
        n = self.nq
        return (
            cs.SX.sym("q", n),
            cs.SX.sym("v", n),
            cs.SX.sym("a", n),
            cs.SX.sym("tau", n),
            cs.SX.sym("p", N_PARAMS),
            cs.SX.sym("R_ref", 3, 3),
        )

    @cached_property
    def rnea(self) -> cs.Function:
        q, v, a, _, p, _ = self._symbols()
        return cs.Function(
            "rnea", [q, v, a, p], [self.rnea_sx(q, v, a, p)], ["q", "v", "a", "p"], ["tau"]
        )

    @cached_property
    def mass_matrix(self) -> cs.Function:
        q, _, _, _, p, _ = self._symbols()
        return cs.Function("mass_matrix", [q, p], [self.mass_matrix_sx(q, p)], ["q", "p"], ["B"])

    @cached_property
    def coriolis(self) -> cs.Function:
        """C(q, v, p) v (the brief's correction of (6): the q̇ is there)."""
        q, v, _, _, p, _ = self._symbols()
        cv = self.nonlinear_sx(q, v, p) - self.gravity_sx(q, p)
        return cs.Function("coriolis", [q, v, p], [cv], ["q", "v", "p"], ["Cv"])

    @cached_property
    def gravity(self) -> cs.Function:
        q, _, _, _, p, _ = self._symbols()
        return cs.Function("gravity", [q, p], [self.gravity_sx(q, p)], ["q", "p"], ["g"])

    @cached_property
    def forward_dynamics(self) -> cs.Function:
        q, v, _, tau, p, _ = self._symbols()
        qdd = self.forward_dynamics_sx(q, v, tau, p)
        return cs.Function(
            "forward_dynamics", [q, v, tau, p], [qdd], ["q", "v", "tau", "p"], ["qdd"]
        )

    @cached_property
    def last_link_inertia(self) -> cs.Function:
        p = cs.SX.sym("p", N_PARAMS)
        m, c, inertia = self.last_link_inertia_sx(p)
        return cs.Function(
            "last_link_inertia", [p], [m, c, inertia], ["p"], ["mass", "com", "inertia"]
        )

    @cached_property
    def ee_pose(self) -> cs.Function:
        q = cs.SX.sym("q", self.nq)
        pos, R = self.ee_pose_sx(q)
        return cs.Function("ee_pose", [q], [pos, R], ["q"], ["position", "rotation"])

    @cached_property
    def ee_jacobian(self) -> cs.Function:
        q = cs.SX.sym("q", self.nq)
        return cs.Function("ee_jacobian", [q], [self.ee_jacobian_sx(q)], ["q"], ["J"])

    @cached_property
    def ee_jdot_v(self) -> cs.Function:
        """J̇ q̇ of the geometric Jacobian: EE classical acceleration at zero q̈."""
        q, v = cs.SX.sym("q", self.nq), cs.SX.sym("v", self.nq)
        Jv = self.ee_jacobian_sx(q) @ v
        return cs.Function("ee_jdot_v", [q, v], [cs.jacobian(Jv, q) @ v], ["q", "v"], ["Jdot_v"])

    @cached_property
    def task(self) -> cs.Function:
        q, v, _, _, _, R_ref = self._symbols()
        return cs.Function(
            "task",
            [q, v, R_ref],
            [
                self.task_sx(q, R_ref),
                self.task_jacobian_sx(q, R_ref),
                self.task_bias_sx(q, v, R_ref),
            ],
            ["q", "v", "R_ref"],
            ["s", "J_s", "Jdot_s_v"],
        )
