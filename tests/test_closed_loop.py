"""Control law (6)-(7), the discrete closed loop and its exact sensitivities.

References: Pinocchio-backed forward dynamics, central finite differences of the same
closed loop, and the MuJoCo simulator running the same law.
"""

import numpy as np
import pytest

from sens_core.closed_loop import ClosedLoop
from sens_core.control_law import Gains
from sens_core.friction import SMOOTHING, JointFriction
from sens_core.pipeline import pipelined
from sens_core.robot import READY_JOINTS, Robot
from sens_core.trajectory import Trajectory, TrajectorySpec
from sens_plant.mujoco_arm import MujocoArm

DT = 1e-3


@pytest.fixture(scope="module")
def loop(closed_loop):
    assert closed_loop.dt == DT
    return closed_loop


def make_trajectory(dynamics, offset=(0.1, 0.25, -0.15), duration=2.2, segments=4):
    pos, R = (np.asarray(o) for o in dynamics.ee_pose(READY_JOINTS))
    spec = TrajectorySpec(
        pos.ravel(), pos.ravel() + np.asarray(offset), duration, segments=segments
    )
    spline = spec.spline()
    return Trajectory(spline, spline.min_cost(*spec.constraints(spline)), READY_JOINTS, R, spec)


def x0_of(loop, q0):
    return np.r_[q0, np.zeros(loop.nx - loop.nq)]


@pytest.mark.parametrize("integral", [False, True])
def test_law_linearizes_the_task_exactly(dynamics, loop, uncertain_payload, rng, integral):
    """With the plant at p_c: J_s q̈ + J̇_s q̇ = s̈_d + D ė + K e + K_I z, where q̈ = FD(u) and
    ė = ṡ_d - (J_s q̇ - dt/2·J̇_s q̇), the task velocity of the half step before."""
    gains = Gains.paper(integral)
    p_c = uncertain_payload.nominal
    for _ in range(10):
        q = READY_JOINTS + 0.2 * rng.standard_normal(7)
        v, z = rng.standard_normal(7), 0.01 * rng.standard_normal(6)
        ref, R_ref = rng.standard_normal(18), np.eye(3)
        out = loop.law.function(q, v, z, ref, R_ref, p_c, gains.vector(), DT, np.zeros(14))
        tau, z_next, s = (np.asarray(o).ravel() for o in out)
        qdd = np.asarray(dynamics.forward_dynamics(q, v, tau, p_c)).ravel()
        _, J, Jdot_v = (np.asarray(o) for o in dynamics.task(q, v, R_ref))
        Jdot_v = Jdot_v.ravel()
        ds = J @ v - DT / 2 * Jdot_v
        expected = ref[12:] + gains.D_s * (ref[6:12] - ds) + gains.K_s * (ref[:6] - s)
        expected += gains.K_I * z
        task_acc = J @ qdd + Jdot_v
        assert np.abs(task_acc - expected).max() <= 1e-8 * max(1, np.abs(expected).max())
        assert np.allclose(z_next, z + DT * (ref[:6] - s), atol=1e-15)


@pytest.mark.parametrize("integral", [False, True])
def test_sensitivity_equals_finite_differences(dynamics, loop, uncertain_payload, integral):
    """Π and Θ of the nominal run equal central differences of perturbed runs of the same loop."""
    traj = make_trajectory(dynamics, duration=0.6)
    refs = traj.references(DT)
    gains = Gains.paper(integral).vector()
    p_c, delta = uncertain_payload.nominal, uncertain_payload.delta
    x0, R = x0_of(loop, READY_JOINTS), traj.reference_orientation
    nominal = loop.simulate(x0, refs, R, p_c, gains)
    for j in range(len(p_c)):
        step = 1e-3 * max(delta[j], 0.1)  # tiny δ (inertias) would drown in round-off
        plus = loop.simulate(x0, refs, R, p_c, gains, p=p_c + step * np.eye(10)[j])
        minus = loop.simulate(x0, refs, R, p_c, gains, p=p_c - step * np.eye(10)[j])
        Pi_fd = (plus.x - minus.x) / (2 * step)
        Theta_fd = (plus.u - minus.u) / (2 * step)
        XPi_fd = (plus.X - minus.X) / (2 * step)
        for exact, fd in [
            (nominal.Pi[..., j], Pi_fd),
            (nominal.Theta[..., j], Theta_fd),
            (nominal.XPi[..., j], XPi_fd),
        ]:
            assert np.linalg.norm(exact - fd) <= 1e-5 * np.linalg.norm(fd), j


@pytest.mark.parametrize("integral", [False, True])
def test_mujoco_runs_the_planners_closed_loop(
    dynamics, loop, uncertain_payload, robot, rng, integral
):
    """Nominal: MuJoCo = planner to round-off. Perturbed by 10 % of δp: ΔX = XΠp Δp within 5 %."""
    traj = make_trajectory(dynamics)
    refs = traj.references(DT)
    gains = Gains.paper(integral).vector()
    p_c, R = uncertain_payload.nominal, traj.reference_orientation
    nominal = loop.simulate(x0_of(loop, READY_JOINTS), refs, R, p_c, gains)
    sim = MujocoArm(robot)
    law = loop.law.function

    def run(p):
        sim.set_payload(p)
        sim.reset(READY_JOINTS)
        z = np.zeros(6)
        for ref in refs:
            tau, z, _ = law(sim.q, sim.v, z, ref, R, p_c, gains, DT, np.zeros(2 * loop.nq))
            sim.step(np.asarray(tau).ravel())
        pos = np.asarray(dynamics.ee_pose(sim.q)[0]).ravel()
        return sim.q, pos

    q_nom, pos_nom = run(p_c)
    assert np.abs(q_nom - nominal.x[-1, :7]).max() <= 1e-9
    # The nominal payload tracks the reference all the way and lands on the target.
    assert np.linalg.norm(nominal.X[:, :3] - refs[:, :3], axis=1).max() <= 1e-6
    assert np.linalg.norm(pos_nom - traj.spec.target) <= 1e-6
    XPi_final = loop.simulate(
        x0_of(loop, READY_JOINTS), np.vstack([refs, refs[-1]]), R, p_c, gains
    ).XPi[-1]
    for _ in range(3):
        dp = 0.1 * uncertain_payload.delta * rng.choice([-1.0, 1.0], 10)
        _, pos = run(p_c + dp)
        actual, predicted = pos - pos_nom, XPi_final[:3] @ dp
        assert np.linalg.norm(actual - predicted) <= 0.05 * np.linalg.norm(actual)


def test_direction_step_is_one_column_of_the_sensitivity(
    dynamics, closed_loop, uncertain_payload, rng
):
    """Π b from the one-direction recursion equals the full Π times b (and ᵡΠ b likewise)."""
    loop = closed_loop.at_step(5e-3)
    traj = make_trajectory(dynamics, duration=0.6)
    refs = traj.references(loop.dt)
    gains = Gains.paper(True).vector()
    p_c, R = uncertain_payload.nominal, traj.reference_orientation
    x0 = x0_of(loop, READY_JOINTS)
    full = loop.simulate(x0, refs, R, p_c, gains)
    b = rng.normal(size=10) * uncertain_payload.delta
    k = len(refs) - 1
    x_k, pi_k = loop.direction_rollout_function(k)(
        x0, np.zeros(loop.nx), refs[:k].T, R, p_c, gains, loop.dt, b
    )
    assert np.allclose(np.asarray(x_k).ravel(), full.x[k], rtol=0, atol=1e-12)
    expected = full.Pi[k] @ b
    assert np.linalg.norm(np.asarray(pi_k).ravel() - expected) <= 1e-10 * np.linalg.norm(expected)
    Xpi = np.asarray(loop.ee_direction(x_k, pi_k)).ravel()
    expected = full.XPi[k] @ b  # X at t_k, from the state after k steps
    assert np.linalg.norm(Xpi - expected) <= 1e-10 * np.linalg.norm(expected)


def test_simulate_equals_casadis_own_rollout(dynamics, loop, uncertain_payload):
    """simulate's three C passes (nominal states, SIMD-batched Jacobians on two threads, Π
    recursion) give what CasADi's mapaccum of the compiled sensitivity step gives."""
    traj = make_trajectory(dynamics, duration=0.3, segments=2)
    refs = traj.references(DT)
    gains = Gains.paper(True).vector()
    p_c, R = uncertain_payload.nominal, traj.reference_orientation
    x0 = x0_of(loop, READY_JOINTS)
    fast = loop.simulate(x0, refs, R, p_c, gains)
    N = len(refs)
    xs, Pis, us, Thetas, Xs, XPis = (
        np.asarray(o)
        for o in loop.rollout_function(N)(x0, np.zeros((loop.nx, 10)), refs.T, R, p_c, gains, DT)
    )
    for got, want in [
        (fast.x[1:], xs.T),
        (fast.u, us.T),
        (fast.X, Xs.T),
        (fast.Pi[1:], Pis.reshape(loop.nx, N, 10).transpose(1, 0, 2)),
        (fast.Theta, Thetas.reshape(loop.nq, N, 10).transpose(1, 0, 2)),
        (fast.XPi, XPis.reshape(6, N, 10).transpose(1, 0, 2)),
    ]:
        assert np.abs(got - want).max() <= 1e-12 * max(np.abs(want).max(), 1.0)


def test_batch_evaluates_every_operation_like_the_scalar_code(rng):
    """compiled.Batch (generated code rewritten to SIMD lanes) against CasADi's own
    evaluation, for the kinds of operation the rewriter knows, n not a multiple of lanes; an
    operation it does not know is refused, not compiled."""
    import casadi as cs

    from sens_core.compiled import Batch

    x, c = cs.SX.sym("x", 3), cs.SX.sym("c")
    y = cs.vertcat(
        cs.sqrt(x[0] ** 2 + 1) * cs.sin(x[1]) - cs.cos(x[2]) / (2 + x[0] ** 2),
        cs.if_else(x[0] < x[1], cs.exp(x[2]), cs.log(1 + x[1] ** 2)),
        x[0] * cs.tanh(x[1]) + cs.atan2(x[2], c) + cs.acos(cs.tanh(x[0])) * c,
        cs.logic_and(x[0] <= x[2], x[1] != 0) + cs.logic_not(x[0] == x[1]) - 3.5e-3 * x[2],
    )
    f = cs.Function("batch_probe", [x, c], [y, cs.jacobian(y, x)])
    batch = Batch(f, quiet=True)
    n = 11
    xs = rng.normal(size=(n, 3))
    xs[3, 1] = xs[3, 0]  # equal inputs: the comparisons' other branch
    out = [np.empty((n, 4)), np.empty((n, 12))]
    batch.run([xs, 0.7], out)
    for k in range(n):
        value, jac = (np.asarray(o) for o in f(xs[k], 0.7))
        assert np.array_equal(out[0][k], value.ravel(order="F"))
        assert np.array_equal(out[1][k], jac.ravel(order="F"))
    with pytest.raises(NotImplementedError, match="casadi_fabs"):
        Batch(cs.Function("batch_refused", [x], [cs.fabs(x)]), quiet=True)


def test_at_step_shares_the_functions_and_runs_at_its_own_step(dynamics, loop, uncertain_payload):
    """A loop at another dt reuses what was built (no ~1 s rebuild) and steps by its own dt:
    the same as a loop built at that dt from scratch."""
    coarse = loop.at_step(5e-3)
    assert (coarse.dt, loop.dt) == (5e-3, DT)
    assert coarse.step is loop.step and coarse.law is loop.law
    traj = make_trajectory(dynamics, duration=0.4, segments=2)
    refs = traj.references(coarse.dt)
    p_c = uncertain_payload.nominal
    args = (x0_of(loop, READY_JOINTS), refs, traj.reference_orientation, p_c)
    heavy = p_c * np.r_[1.2, np.ones(9)]
    shared = coarse.simulate(*args, Gains.paper().vector(), p=heavy)
    fresh = ClosedLoop(dynamics, 5e-3).simulate(*args, Gains.paper().vector(), p=heavy)
    np.testing.assert_array_equal(shared.x, fresh.x)
    np.testing.assert_allclose(shared.t[-1], (len(refs)) * 5e-3)


def test_a_failing_pass_stops_both_threads_of_the_pipeline():
    """An error in any pass of any chunk reaches the caller, from whichever thread ran it."""
    for failing in range(3):
        for chunk in (0, 3):
            calls = []

            def pass_(i, c, failing=failing, chunk=chunk, calls=calls):
                if (i, c) == (failing, chunk):
                    raise RuntimeError(f"pass {i} chunk {c}")
                calls.append((i, c))

            with pytest.raises(RuntimeError, match=f"pass {failing} chunk {chunk}"):
                pipelined(6, *(lambda c, i=i: pass_(i, c) for i in range(3)))
            assert (failing, chunk) not in calls and len(calls) < 18
    order = []
    pipelined(6, *(lambda c, i=i: order.append((i, c)) for i in range(3)))
    assert sorted(order) == [(i, c) for i in range(3) for c in range(6)]
    at = order.index  # nominal(c) -> jacobians(c) -> recursion(c); the sequential passes in c
    for c in range(6):
        assert at((0, c)) < at((1, c)) < at((2, c))
        assert c == 0 or (at((0, c - 1)) < at((0, c)) and at((2, c - 1)) < at((2, c)))


# ---- joint friction: the plant's dry and viscous friction and armature (sens_core.friction)
def symbolic_runs(loop, x0, refs, R, p_c, gains, thetas):
    """The uncompiled step's runs (CasADi's own mapaccum, no gcc): states and EE states of
    the plant carrying each θ of `thetas`, and the nominal run's Π, Θ and ᵡΠ (p_c: the loop's
    `nominal_inputs`)."""
    N, args = len(refs), (refs.T, R)
    runs = []
    for theta in thetas:
        xs, _, Xs = loop.step.mapaccum(N)(x0, *args, theta, p_c, gains, loop.dt)
        runs.append((np.asarray(xs).T, np.asarray(Xs).T))
    out = loop.sensitivity_step.mapaccum("sensitivity", N, 2)(
        x0, np.zeros((loop.nx, loop.n_theta)), *args, p_c, gains, loop.dt
    )
    xs, Pis, _, Thetas, _, XPis = (np.asarray(o) for o in out)
    n = loop.n_theta
    Pi = Pis.reshape(loop.nx, N, n).transpose(1, 0, 2)
    return runs, xs.T, Pi, Thetas.reshape(loop.nq, N, n).transpose(1, 0, 2), XPis


@pytest.mark.parametrize(("dt", "compensate"), [(DT, False), (5e-3, False), (5e-3, True)])
def test_with_friction_the_sensitivity_to_payload_and_coulomb_equals_finite_differences(
    dynamics, robot, uncertain_payload, dt, compensate
):
    """With friction in the plant and its Coulomb values in θ: Π of the nominal run equals
    central differences of runs with each θ_j perturbed, at the controller's period and at
    the planner's 5 ms (where only the linearly implicit friction is stable), also with the
    law compensating the nominal friction, and the one-direction recursion is one column of
    it. The nominal friction is an input (here half the FR3's, not the Panda's own: every
    term of it non-zero)."""
    loop = ClosedLoop(dynamics, dt, robot.friction, uncertain_friction=True, compensate=compensate)
    assert loop.n_theta == 10 + robot.nq
    traj = make_trajectory(dynamics, duration=0.4, segments=2)
    refs, R = traj.references(dt), traj.reference_orientation
    gains = Gains.paper(True).vector()
    fr3 = Robot("fr3").friction
    friction = JointFriction(0.5 * fr3.coulomb, fr3.viscous, 0.5 * fr3.armature)
    p_c = loop.nominal_inputs(uncertain_payload.nominal, friction)
    theta_c = p_c[: loop.n_theta]
    scale = np.r_[np.maximum(uncertain_payload.delta, 0.1), 0.3 * friction.coulomb]
    # Smaller steps than the frictionless test's: near rest tanh(q̇/ε) bends the runs, and
    # the central difference's error (∝ step², measured) is 100x larger at 1e-3.
    steps = 1e-4 * scale
    thetas = [theta_c + s * e for j, s in enumerate(steps) for e in (np.eye(len(steps))[j],)]
    thetas += [theta_c - s * e for j, s in enumerate(steps) for e in (np.eye(len(steps))[j],)]
    runs, x_nominal, Pi, Theta, _ = symbolic_runs(loop, x0_of(loop, READY_JOINTS), refs, R, p_c,
                                                  gains, [theta_c, *thetas])  # fmt: skip
    assert np.abs(runs[0][0] - x_nominal).max() <= 1e-12  # θ_c is the nominal plant
    n = len(steps)
    for j, s in enumerate(steps):
        fd = (runs[1 + j][0] - runs[1 + n + j][0]) / (2 * s)
        assert np.linalg.norm(Pi[..., j] - fd) <= 1e-5 * np.linalg.norm(fd), j
    # The friction's columns matter: a Coulomb change moves the arm (not a zero column).
    assert np.linalg.norm(Pi[..., 10:]) > 1e-3 * np.linalg.norm(Pi[..., :10])
    b = scale * np.random.default_rng(3).choice([-1.0, 1.0], n)
    x_k, pi_k = loop.direction_step.mapaccum("direction", len(refs), 2)(
        x0_of(loop, READY_JOINTS), np.zeros(loop.nx), refs.T, R, p_c, gains, dt, b
    )
    expected = Pi[-1] @ b
    got = np.asarray(pi_k)[:, -1]
    assert np.linalg.norm(got - expected) <= 1e-10 * np.linalg.norm(expected)


# Per run, |model - MuJoCo| / |MuJoCo's miss| (measured, 4 draws each): the FR3 (franky-sim's
# friction, with armature and viscous terms) 6-10 %; the Panda (Gaz et al.'s smaller Coulomb,
# no armature) 15-56 %: its light joints stick and slip where MuJoCo's soft friction
# constraint (default solref, solimp) creeps 4 % of the free motion
# (test_mujoco_arm.py); with a stiff MuJoCo constraint the Panda's gap is 9-28 %.
FRICTION_MODEL_GAP = {"fr3": 0.12, "panda": 0.6}
COMPENSATED_GAP_M = 4e-4


@pytest.mark.parametrize("name", ["panda", "fr3"])
def test_with_friction_the_closed_loop_stops_where_mujocos_dry_friction_does(name, rng):
    """The model's smooth, linearly implicit friction against MuJoCo's dry friction (a
    constraint), the same law on the same reference, perturbed payloads: MuJoCo's arm stops
    short of the target, and the model's final error is within FRICTION_MODEL_GAP of that
    miss, at least twice as close as the frictionless model's."""
    from sens_core.dynamics import Dynamics
    from sens_core.payload import UncertainPayload

    robot = Robot(name)
    dynamics = Dynamics(robot)
    pos, R = (np.asarray(o) for o in dynamics.ee_pose(robot.ready_joints))
    spec = TrajectorySpec(pos.ravel(), pos.ravel() + [0.1, 0.25, -0.15], 2.2, segments=4)
    spline = spec.spline()
    traj = Trajectory(spline, spline.min_cost(*spec.constraints(spline)), robot.ready_joints,
                      R, spec)  # fmt: skip
    refs = traj.references(DT)
    gains = Gains.paper().vector()
    payload = UncertainPayload()
    thetas = payload.sample(3, rng)
    finals = {}
    for friction in (robot.friction, None):
        loop = ClosedLoop(dynamics, DT, friction=friction)
        p_c = loop.nominal_inputs(payload.nominal)
        runs, *_ = symbolic_runs(loop, x0_of(loop, robot.ready_joints), refs, R, p_c, gains,
                                 thetas)  # fmt: skip
        # X is at the last step's start; the sim's state is after it
        finals[friction is None] = [X[-1, :3] + DT * X[-1, 3:] - spec.target for _, X in runs]
    sim = MujocoArm(robot, robot.friction)
    law = loop.law.function
    for k, p in enumerate(thetas):
        sim.set_payload(p)
        sim.reset(robot.ready_joints)
        z = np.zeros(6)
        for ref in refs:
            tau, z, _ = law(
                sim.q, sim.v, z, ref, R, payload.nominal, gains, DT, np.zeros(2 * loop.nq)
            )
            sim.step(np.asarray(tau).ravel())
        miss = np.asarray(dynamics.ee_pose(sim.q)[0]).ravel() - spec.target
        gap, frictionless_gap = (np.linalg.norm(finals[f][k] - miss) for f in (False, True))
        assert np.linalg.norm(miss) > 3e-4  # friction holds the arm off the target
        assert gap <= FRICTION_MODEL_GAP[name] * np.linalg.norm(miss), (finals[False][k], miss)
        assert frictionless_gap > 2 * gap


def test_with_friction_compensated_the_arm_lands_where_the_model_says(rng):
    """The law compensating the FR3's nominal friction adds τ_f(q̇) = F_c tanh(q̇/ε) + F_v q̇
    to the paper's torque. On MuJoCo with that friction (dry, exact), what friction does to
    the final error shrinks more than 3x (measured 5-14x: against the frictionless plant
    under the paper's law), and the compensated closed loop predicts where the arm lands to
    within COMPENSATED_GAP_M (what still sticks: 0.02-0.27 mm over 8 draws, measured)."""
    from sens_core.dynamics import Dynamics
    from sens_core.payload import UncertainPayload

    robot = Robot("fr3")
    dynamics, friction = Dynamics(robot), robot.friction
    pos, R = (np.asarray(o) for o in dynamics.ee_pose(robot.ready_joints))
    spec = TrajectorySpec(pos.ravel(), pos.ravel() + [0.1, 0.25, -0.15], 2.2, segments=4)
    spline = spec.spline()
    traj = Trajectory(spline, spline.min_cost(*spec.constraints(spline)), robot.ready_joints,
                      R, spec)  # fmt: skip
    refs, gains, payload = traj.references(DT), Gains.paper().vector(), UncertainPayload()
    loop = ClosedLoop(dynamics, DT, friction, compensate=True)
    law, compensated = loop.law.function, np.r_[friction.coulomb, friction.viscous]
    q, v = robot.ready_joints + 0.1, rng.normal(0.0, 0.01, robot.nq)
    args = (np.zeros(6), refs[0], R, payload.nominal, gains, DT)
    with_it, without = (np.asarray(law(q, v, *args, c)[0]) for c in (compensated, 0 * compensated))
    expected = friction.coulomb * np.tanh(v / SMOOTHING) + friction.viscous * v
    np.testing.assert_allclose((with_it - without).ravel(), expected, rtol=1e-12, atol=1e-12)
    thetas = payload.sample(3, rng)
    runs, *_ = symbolic_runs(loop, x0_of(loop, robot.ready_joints), refs, R,
                             loop.nominal_inputs(payload.nominal), gains, thetas)  # fmt: skip
    plants = {"friction": MujocoArm(robot, friction), "none": MujocoArm(robot)}
    for (_, X), p in zip(runs, thetas, strict=True):
        misses = []
        for plant, law_adds in (("friction", compensated), ("friction", 0), ("none", 0)):
            sim = plants[plant]
            sim.set_payload(p)
            sim.reset(robot.ready_joints)
            z, adds = np.zeros(6), law_adds * np.ones(2 * robot.nq)
            for ref in refs:
                tau, z, _ = law(sim.q, sim.v, z, ref, R, payload.nominal, gains, DT, adds)
                sim.step(np.asarray(tau).ravel())
            misses.append(np.asarray(dynamics.ee_pose(sim.q)[0]).ravel() - spec.target)
        miss, uncompensated, frictionless = misses
        by_friction = np.linalg.norm(uncompensated - frictionless)
        assert np.linalg.norm(miss - frictionless) < by_friction / 3, (miss, frictionless)
        model = X[-1, :3] + DT * X[-1, 3:] - spec.target
        assert np.linalg.norm(model - miss) <= COMPENSATED_GAP_M, (model, miss)


def test_a_loop_with_zero_friction_is_the_papers_loop(dynamics, robot, uncertain_payload):
    """The friction's values are inputs of the loop's functions (an identified friction needs
    no code of its own): with all of them zero it runs the frictionless loop's states."""
    traj = make_trajectory(dynamics, duration=0.3, segments=2)
    refs, R = traj.references(DT), traj.reference_orientation
    gains, p = Gains.paper().vector(), uncertain_payload.sample(1, np.random.default_rng(5))[0]
    x0 = x0_of(ClosedLoop(dynamics), READY_JOINTS)
    states = []
    for friction in (None, JointFriction.none(robot.nq)):
        loop = ClosedLoop(dynamics, DT, friction=None if friction is None else robot.friction)
        p_c = loop.nominal_inputs(uncertain_payload.nominal, friction)
        states.append(symbolic_runs(loop, x0, refs, R, p_c, gains, [p])[0][0][0])
    assert np.abs(states[0] - states[1]).max() <= 1e-12
