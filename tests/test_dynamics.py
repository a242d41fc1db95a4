"""CasADi dynamics and kinematics against Pinocchio, with random payloads folded into link 7."""

import numpy as np
import pinocchio as pin
import pytest

from sens_core.dynamics import Dynamics

N_STATES = 50
TOL = 1e-9


def reference(robot, p, placement=None):
    """Pinocchio model + data with the payload (Pinocchio's own Inertia arithmetic)."""
    model = robot.model_with_payload(p, placement)
    return model, model.createData()


def random_states(robot, rng, n):
    for _ in range(n):
        yield (
            rng.uniform(robot.q_min, robot.q_max),
            rng.standard_normal(robot.nq),
            rng.standard_normal(robot.nq),
        )


def as_np(x):
    return np.array(x, dtype=float).squeeze()


@pytest.mark.parametrize("rotated", [False, True])
def test_dynamics_match_pinocchio(robot, uncertain_payload, rng, rotated):
    placement = (
        pin.SE3(pin.exp3(np.array([0.3, -0.2, 0.5])), np.array([0.01, -0.02, 0.03]))
        if rotated
        else pin.SE3.Identity()
    )
    dyn = Dynamics(robot, placement)
    payloads = uncertain_payload.sample(N_STATES, rng)
    errors = {"rnea": 0.0, "crba": 0.0, "aba": 0.0, "g": 0.0, "Cv": 0.0}
    for p, (q, v, a) in zip(payloads, random_states(robot, rng, N_STATES), strict=True):
        model, data = reference(robot, p, placement)
        tau = pin.rnea(model, data, q, v, a)
        errors["rnea"] = max(errors["rnea"], np.abs(as_np(dyn.rnea(q, v, a, p)) - tau).max())
        B = pin.crba(model, data, q)
        errors["crba"] = max(errors["crba"], np.abs(as_np(dyn.mass_matrix(q, p)) - B).max())
        qdd = pin.aba(model, data, q, v, tau)
        got = as_np(dyn.forward_dynamics(q, v, tau, p))
        errors["aba"] = max(errors["aba"], np.abs(got - qdd).max() / max(1.0, np.abs(qdd).max()))
        g = pin.computeGeneralizedGravity(model, data, q)
        errors["g"] = max(errors["g"], np.abs(as_np(dyn.gravity(q, p)) - g).max())
        cv = pin.rnea(model, data, q, v, np.zeros(robot.nq)) - g
        errors["Cv"] = max(errors["Cv"], np.abs(as_np(dyn.coriolis(q, v, p)) - cv).max())
    assert max(errors.values()) <= TOL, errors


def test_kinematics_match_pinocchio(robot, dynamics, rng):
    model, data = robot.model, robot.model.createData()
    fid = robot.ee_frame_id
    worst = 0.0
    for q, v, _ in random_states(robot, rng, N_STATES):
        pin.forwardKinematics(model, data, q, v, np.zeros(robot.nq))
        oMf = pin.updateFramePlacement(model, data, fid)
        pos, R = dynamics.ee_pose(q)
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
        acc = pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        worst = max(
            worst,
            np.abs(as_np(pos) - oMf.translation).max(),
            np.abs(as_np(R) - oMf.rotation).max(),
            np.abs(as_np(dynamics.ee_jacobian(q)) - J).max(),
            np.abs(as_np(dynamics.ee_jdot_v(q, v)) - acc.vector).max(),
        )
    assert worst <= TOL


def test_task_is_rotation_vector_with_analytic_jacobian(robot, dynamics, rng):
    """s = (r_e, log3(R_refᵀ R_e)), J_s = [J_v; Jlog3 · J_ω(LOCAL)], J̇_s q̇ by finite differences."""
    model, data = robot.model, robot.model.createData()
    fid = robot.ee_frame_id
    for k, (q, v, _) in enumerate(random_states(robot, rng, N_STATES)):
        pin.forwardKinematics(model, data, q)
        oMf = pin.updateFramePlacement(model, data, fid)
        R_e = oMf.rotation
        # Identity (where every trajectory starts) and random references up to ~1.5 rad away.
        R_ref = R_e if k % 5 == 0 else R_e @ pin.exp3(rng.uniform(-0.9, 0.9, 3))
        s, J_s, jdot_v = (as_np(x) for x in dynamics.task(q, v, R_ref))
        rel = R_ref.T @ R_e
        assert np.abs(s[:3] - oMf.translation).max() <= TOL
        assert np.abs(s[3:] - pin.log3(rel)).max() <= TOL
        J_local = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        J_world = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
        assert np.abs(J_s[:3] - J_world[:3]).max() <= TOL
        assert np.abs(J_s[3:] - pin.Jlog3(rel) @ J_local[3:]).max() <= 1e-8
        # J̇_s q̇ = d/dt (J_s(q(t))) q̇ along q(t) = q + t v: central difference.
        eps = 1e-6
        Jp = as_np(dynamics.task(q + eps * v, v, R_ref)[1])
        Jm = as_np(dynamics.task(q - eps * v, v, R_ref)[1])
        fd = (Jp - Jm) @ v / (2 * eps)
        assert np.abs(jdot_v - fd).max() <= 1e-6 * max(1.0, np.abs(fd).max())


def test_last_link_inertia_is_paper_formula(robot, dynamics, uncertain_payload, rng):
    """(2)-(4) in CasADi equal Pinocchio's Inertia sum, for nominal and sampled payloads."""
    for p in [uncertain_payload.nominal, *uncertain_payload.sample(20, rng)]:
        model, _ = reference(robot, p)
        Y = model.inertias[robot.last_joint]
        m, c, inertia = (as_np(x) for x in dynamics.last_link_inertia(p))
        assert abs(m - Y.mass) <= 1e-12
        assert np.abs(c - Y.lever).max() <= 1e-12
        assert np.abs(inertia - Y.inertia).max() <= 1e-12
