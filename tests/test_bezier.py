"""Piecewise Bézier: derivatives, continuity, fixed values, snap cost, minimum-snap INIT (17).

References are independent of the module: finite differences, scipy's BPoly, left/right
evaluation across breakpoints, adaptive quadrature, and the Hermite interpolant.
"""

import numpy as np
import pytest
from scipy import integrate
from scipy.interpolate import BPoly

from sens_core.bezier import PiecewiseBezier, affine_parametrization, stack

DURATIONS = (0.7, 1.3, 0.5)


@pytest.fixture
def curve() -> PiecewiseBezier:
    return PiecewiseBezier(degree=9, durations=DURATIONS, dim=6)


def interior_times(curve, per_segment=7, margin=0.1):
    """Times strictly inside each segment, away from the breakpoints."""
    u = np.linspace(margin, 1 - margin, per_segment)
    t0, T = curve.breakpoints[:-1], np.asarray(curve.durations)
    return (t0[:, None] + T[:, None] * u).ravel()


def test_layout_and_breakpoints(curve):
    assert (curve.n_segments, curve.n_points, curve.n_coeffs) == (3, 30, 180)
    assert np.allclose(curve.breakpoints, [0, 0.7, 2.0, 2.5]) and curve.t_final == 2.5
    a = np.arange(curve.n_coeffs, dtype=float)
    assert np.array_equal(curve.control_points(a)[1, 2], a[(10 + 2) * 6 : (10 + 3) * 6])


def test_values_are_bpoly_and_endpoints_are_control_points(curve, rng):
    a = rng.normal(size=curve.n_coeffs)
    P = curve.control_points(a)
    ref = BPoly(P.transpose(1, 0, 2), curve.breakpoints)
    t = interior_times(curve)
    for r in range(5):
        expected = ref.derivative(r)(t) if r else ref(t)
        assert np.allclose(curve.evaluate(a, t, r), expected, rtol=1e-10, atol=1e-9)
    # A Bézier segment starts at its first control point; at a breakpoint the later one is used.
    assert np.allclose(curve.evaluate(a, curve.breakpoints[:-1]), P[:, 0])
    assert np.allclose(curve.evaluate(a, curve.t_final), P[-1, -1])


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_derivatives_match_central_differences(curve, rng, order):
    a = rng.normal(size=curve.n_coeffs)
    t, h = interior_times(curve), 1e-5
    fd = (curve.evaluate(a, t + h, order - 1) - curve.evaluate(a, t - h, order - 1)) / (2 * h)
    exact = curve.evaluate(a, t, order)
    assert np.max(np.abs(fd - exact)) < 1e-6 * np.max(np.abs(exact))


def test_basis_is_vectorized_and_orders_above_degree_vanish(curve):
    t = np.linspace(0, curve.t_final, 2200)
    B = curve.basis(t, 2)
    assert B.shape == (2200, curve.n_points)
    assert np.allclose(curve.basis(t, 0).sum(axis=1), 1.0)  # partition of unity
    assert not np.any(curve.basis(t, 10))


def jumps(curve, a, max_order=4, eps=1e-9):
    """Relative jump of each derivative order across each interior breakpoint, (n_bp, orders)."""
    grid = np.linspace(0, curve.t_final, 301)
    out = np.empty((curve.n_segments - 1, max_order + 1))
    for k, tb in enumerate(curve.breakpoints[1:-1]):
        for r in range(max_order + 1):
            scale = np.max(np.abs(curve.evaluate(a, grid, r)))
            left, right = curve.evaluate(a, tb - eps, r), curve.evaluate(a, tb + eps, r)
            out[k, r] = np.max(np.abs(left - right)) / scale
    return out


def test_continuity_constraints_make_derivatives_continuous(curve, rng):
    M, b = curve.continuity(4)
    assert M.shape == (2 * 5 * 6, curve.n_coeffs) and not np.any(b)
    a0, N = affine_parametrization(M, b)
    assert N.shape == (curve.n_coeffs, curve.n_coeffs - M.shape[0])
    assert np.allclose(N.T @ N, np.eye(N.shape[1])) and np.allclose(M @ N, 0, atol=1e-9)
    for _ in range(3):
        a = a0 + N @ rng.normal(size=N.shape[1])
        assert np.allclose(M @ a, b, atol=1e-9)
        assert np.all(jumps(curve, a) < 1e-6)
    # Without the constraints every order jumps.
    assert np.all(jumps(curve, rng.normal(size=curve.n_coeffs)) > 1e-3)


def test_rest_to_rest_and_waypoint_with_velocity_hold(curve, rng):
    p0, pf, pw, vw = (rng.normal(size=6) for _ in range(4))
    tw = 1.6  # inside the second segment, not a breakpoint
    tf = curve.t_final
    M, b = stack(
        curve.continuity(4),
        curve.fix(0.0, 0, p0),
        curve.fix(0.0, 1, 0.0),
        curve.fix(0.0, 2, 0.0),
        curve.fix(tf, 0, pf),
        curve.fix(tf, 1, 0.0),
        curve.fix(tf, 2, 0.0),
        curve.fix(tw, 0, pw),
        curve.fix(tw, 1, vw[:3], dims=[0, 1, 2]),
    )
    a0, N = affine_parametrization(M, b)
    for a in (a0, a0 + N @ rng.normal(size=N.shape[1]), curve.min_cost(M, b)):
        assert np.allclose(curve.evaluate(a, [0.0, tf]), [p0, pf])
        for r in (1, 2):
            assert np.allclose(curve.evaluate(a, [0.0, tf], r), 0, atol=1e-8)
        assert np.allclose(curve.evaluate(a, tw), pw)
        assert np.allclose(curve.evaluate(a, tw, 1)[0, :3], vw[:3])
    # dims=[0, 1, 2] leaves the rotational velocity at tw free.
    spread = [curve.evaluate(a0 + N @ rng.normal(size=N.shape[1]), tw, 1)[0, 3:] for _ in range(2)]
    assert not np.allclose(*spread)


@pytest.mark.parametrize("order", [2, 4])
def test_cost_matrix_is_the_integral(curve, rng, order):
    H = curve.cost_matrix(order)
    assert H.shape == (curve.n_coeffs, curve.n_coeffs) and np.allclose(H, H.T)
    assert np.min(np.linalg.eigvalsh(H)) > -1e-9 * np.max(np.abs(H))
    a = rng.normal(size=curve.n_coeffs)

    def integrand(t):
        return float(np.sum(curve.evaluate(a, t, order) ** 2))

    # One adaptive quadrature per segment (the integrand jumps at the breakpoints).
    bp = curve.breakpoints
    reference = sum(integrate.quad(integrand, bp[j], bp[j + 1], epsrel=1e-12)[0] for j in range(3))
    assert a @ H @ a == pytest.approx(reference, rel=1e-9)


def test_min_cost_is_optimal(curve, rng):
    tf = curve.t_final
    M, b = stack(
        curve.continuity(4),
        curve.fix(0.0, 0, rng.normal(size=6)),
        curve.fix(0.0, 1, 0.0),
        curve.fix(0.0, 2, 0.0),
        curve.fix(tf, 0, rng.normal(size=6)),
        curve.fix(tf, 1, 0.0),
        curve.fix(tf, 2, 0.0),
        curve.fix(1.6, 0, rng.normal(size=6)),
    )
    a, H = curve.min_cost(M, b), curve.cost_matrix(4)
    _, N = affine_parametrization(M, b)
    assert np.allclose(M @ a, b, atol=1e-9)
    gradient = N.T @ (H @ a)
    assert np.max(np.abs(gradient)) < 1e-9 * np.max(np.abs(H)) * np.max(np.abs(a))
    cost = a @ H @ a
    for scale in (1e-3, 1.0):
        for _ in range(5):
            da = N @ (scale * rng.normal(size=N.shape[1]))
            increase = (a + da) @ H @ (a + da) - cost
            assert increase > 0
            assert increase == pytest.approx(da @ H @ da, rel=1e-6)


def test_single_segment_with_snap_fixed_is_the_hermite_interpolant(rng):
    T = 1.7
    curve = PiecewiseBezier(degree=9, durations=(T,), dim=3)
    ends = rng.normal(size=(2, 5, 3))  # (end, derivative order 0..4, dim)
    M, b = stack(*(curve.fix(t, r, ends[k, r]) for k, t in enumerate((0.0, T)) for r in range(5)))
    a = curve.min_cost(M, b)
    t = np.linspace(0, T, 50)
    for k in range(3):
        ref = BPoly.from_derivatives([0.0, T], [ends[0, :, k], ends[1, :, k]])
        for r in range(5):
            expected = ref.derivative(r)(t) if r else ref(t)
            assert np.allclose(curve.evaluate(a, t, r)[:, k], expected, rtol=1e-8, atol=1e-8)


def test_min_cost_refuses_a_free_low_degree_polynomial(curve):
    # Continuity and positions only: a global cubic in each dimension still costs no snap.
    M, b = stack(curve.continuity(4), curve.fix(0.0, 0, 0.0), curve.fix(curve.t_final, 0, 1.0))
    with pytest.raises(ValueError, match="degree < 4"):
        curve.min_cost(M, b)
    # No continuity: each segment keeps its own cubic free, even with rest-to-rest ends.
    M, b = stack(*(curve.fix(t, r, 0.0) for t in (0.0, curve.t_final) for r in range(3)))
    with pytest.raises(ValueError, match="not unique"):
        curve.min_cost(M, b)


def test_inconsistent_constraints_are_refused_redundant_ones_accepted(curve):
    M, b = stack(curve.fix(1.0, 0, 1.0), curve.fix(1.0, 0, 2.0))
    with pytest.raises(ValueError, match="inconsistent"):
        affine_parametrization(M, b)
    with pytest.raises(ValueError, match="inconsistent"):
        curve.min_cost(M, b)
    M, b = stack(curve.fix(1.0, 0, 1.0), curve.fix(1.0, 0, 1.0), curve.continuity(4))
    a0, N = affine_parametrization(M, b)
    assert N.shape[1] == curve.n_coeffs - 6 - 60
    assert np.allclose(curve.evaluate(a0, 1.0), 1.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(degree=0, durations=(1.0,)),
        dict(degree=3, durations=()),
        dict(degree=3, durations=(1.0, 0.0)),
        dict(degree=3, durations=(1.0, -1.0)),
        dict(degree=3, durations=(1.0, np.nan)),
        dict(degree=3, durations=(np.inf,)),
        dict(degree=3, durations=(1.0,), dim=0),
        dict(degree=2.5, durations=(1.0,)),
    ],
)
def test_invalid_construction_is_refused(kwargs):
    with pytest.raises(ValueError):
        PiecewiseBezier(**kwargs)


def test_invalid_use_is_refused(curve):
    with pytest.raises(ValueError, match="must lie in"):
        curve.basis([-0.01, 1.0])
    with pytest.raises(ValueError, match="must lie in"):
        curve.evaluate(np.zeros(curve.n_coeffs), curve.t_final + 1e-3)
    curve.basis([curve.t_final * (1 + 1e-12)])  # round-off past t_final is fine
    with pytest.raises(ValueError, match="entries"):
        curve.fix(1.0, 0, np.ones(4))
    with pytest.raises(ValueError, match="dims"):
        curve.fix(1.0, 0, 0.0, dims=[6])
    with pytest.raises(ValueError, match="a must have"):
        curve.evaluate(np.zeros(10), 0.0)
