"""Payload layout, the brief's nominal and uncertainty, physical checks and ellipsoid sampling."""

import numpy as np
import pytest
from scipy import stats

from sens_core.payload import (
    INERTIA,
    N_PARAMS,
    InvalidPayload,
    UncertainPayload,
    check_physical,
    physical_violation,
)

PAPER_INERTIA = np.array([7.4, -0.0001, 0.1, 11.4, -0.005, 1.6]) * 1e-3


def test_uncertainty_is_the_papers(uncertain_payload):
    p, d = uncertain_payload.nominal, uncertain_payload.delta
    assert p[0] == 2.0 and np.allclose(p[1:4], [0, 0, 0.025])
    # Paper's inertia except Izz (see payload.NOMINAL).
    assert np.allclose(p[INERTIA][:5], PAPER_INERTIA[:5])
    assert np.allclose(d[:4], [0.4, 0.03, 0.03, 0.0035])
    assert np.allclose(d[INERTIA], 0.2 * np.abs(p[INERTIA]))
    assert np.allclose(uncertain_payload.W, np.diag(d**2))


@pytest.mark.parametrize(
    "change, reason",
    [
        ([(0, -0.1)], "mass must be positive"),
        ([(0, 0.0)], "mass must be positive"),
        ([(4, -1e-3)], "positive definite"),
        ([(INERTIA, PAPER_INERTIA)], "triangle inequality"),
        ([(3, np.nan)], "finite"),
    ],
)
def test_invalid_payload_refused_with_reason(uncertain_payload, change, reason):
    p = uncertain_payload.nominal.copy()
    for k, value in change:
        p[k] = value
    assert reason in physical_violation(p)
    with pytest.raises(InvalidPayload, match=reason):
        check_physical(p)
    with pytest.raises(InvalidPayload, match=reason):
        UncertainPayload(nominal=p)


def test_wrong_length_refused():
    with pytest.raises(InvalidPayload, match="expected 10"):
        check_physical(np.ones(9))


def test_whole_ellipsoid_is_physical(uncertain_payload):
    """Worst case over the ellipsoid of each diagonal triangle margin stays positive.

    max of cᵀΔp over ΔpᵀW⁻¹Δp ≤ 1 is sqrt(cᵀWc); the products of inertia are ~1e-4 of the
    moments, so the diagonal margins decide.
    """
    p, W = uncertain_payload.nominal, uncertain_payload.W
    for a, b, c in [(4, 7, 9), (4, 9, 7), (7, 9, 4)]:  # Ixx+Iyy-Izz, Ixx+Izz-Iyy, Iyy+Izz-Ixx
        coeff = np.zeros(N_PARAMS)
        coeff[[a, b, c]] = [1, 1, -1]
        margin = coeff @ p - np.sqrt(coeff @ W @ coeff)
        assert margin > 0, (a, b, c, margin)


def test_samples_fill_the_ellipsoid_uniformly(uncertain_payload):
    rng = np.random.default_rng(7)
    samples = uncertain_payload.sample(4000, rng)
    z = (samples - uncertain_payload.nominal) / uncertain_payload.delta
    radius = np.linalg.norm(z, axis=1)
    assert radius.max() <= 1.0
    # Uniform in the 10-ball: radius**10 ~ U(0, 1), directions isotropic (each axis mean 0).
    assert stats.kstest(radius**N_PARAMS, "uniform").pvalue > 1e-3
    assert np.abs(z.mean(axis=0)).max() < 4 * np.sqrt(1 / (N_PARAMS + 2) / len(z))
    assert all(physical_violation(s) is None for s in samples)


def test_non_physical_samples_are_redrawn():
    """With Izz near the bound, part of the ellipsoid is unphysical: samples avoid it."""
    nominal = np.array([2.0, 0, 0, 0.025, *PAPER_INERTIA[:5], 4.5e-3])
    payload = UncertainPayload(nominal=nominal)
    rng = np.random.default_rng(3)
    raw = nominal + rng.uniform(-1, 1, (2000, N_PARAMS)) * payload.delta
    assert any(physical_violation(s) is not None for s in raw)  # the case is real
    samples = payload.sample(500, rng)
    assert all(physical_violation(s) is None for s in samples)
    z = (samples - nominal) / payload.delta
    assert np.linalg.norm(z, axis=1).max() <= 1.0
