"""Ellipsoids (12)-(13), the sensitivity norm (14), tube radii (15) and expected errors.

A sensitivity S = ∂y/∂p (m x 10) maps the parameter ellipsoid Δpᵀ W⁻¹ Δp ≤ 1 onto the
ellipsoid Δyᵀ (S W Sᵀ)⁻¹ Δy ≤ 1; its extent along component i is the tube radius
r_i = sqrt((S W Sᵀ)_ii), the largest |Δy_i| over the parameter ellipsoid (to first order).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def ellipsoid_matrix(S: np.ndarray, W: np.ndarray) -> np.ndarray:
    """S W Sᵀ, the shape matrix of (12)/(13); S may carry leading (time) axes."""
    return S @ W @ np.swapaxes(S, -1, -2)


def sensitivity_norm(S: np.ndarray, W: np.ndarray) -> np.ndarray:
    """‖S‖_W = λmax(S W Sᵀ) of (14)."""
    return np.linalg.eigvalsh(ellipsoid_matrix(S, W))[..., -1]


def tube_radii(S: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Tube radius of every component of y, (15): shape S.shape[:-1]."""
    return np.sqrt(np.einsum("...ij,jk,...ik->...i", S, W, S))


def expected_squared_error(S: np.ndarray, W: np.ndarray) -> np.ndarray:
    """E‖S Δp‖² for Δp uniform inside the ellipsoid (11): tr(S W Sᵀ) / (n_p + 2).

    A point u uniform in the unit ball of R^n has E[u uᵀ] = I / (n + 2), and the campaigns'
    Δp = diag(δ_p) u, so E[Δp Δpᵀ] = W / (n_p + 2).
    """
    return np.trace(ellipsoid_matrix(S, W), axis1=-2, axis2=-1) / (S.shape[-1] + 2)


@lru_cache(maxsize=4)
def _unit_ball(n: int, dim: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, dim))
    u *= (rng.random((n, 1)) ** (1.0 / dim)) / np.linalg.norm(u, axis=1, keepdims=True)
    u.flags.writeable = False
    return u


def ellipsoid_factor(W: np.ndarray) -> np.ndarray:
    """L with W = L Lᵀ, so Δp = L u maps the unit ball onto the ellipsoid (11): diag(δ_p)
    for the paper's box (its square roots, exactly), the Cholesky factor otherwise."""
    W = np.asarray(W, dtype=float)
    diagonal = np.diag(np.diag(W))
    return np.sqrt(diagonal) if np.array_equal(W, diagonal) else np.linalg.cholesky(W)


def first_order_errors(
    S: np.ndarray, W: np.ndarray, n_samples: int = 20000, bias: np.ndarray | None = None
) -> np.ndarray:
    """‖bias + S Δp‖ at fixed draws Δp uniform inside the ellipsoid (11) (the same draws on
    every call, so plans compare without noise); `bias`: the nominal run's own error (a
    model with friction stops off the target), none by default."""
    u = _unit_ball(n_samples, S.shape[-1])
    errors = u @ ellipsoid_factor(W).T @ S.T
    return np.linalg.norm(errors if bias is None else errors + bias, axis=1)


def mean_error(
    S: np.ndarray, W: np.ndarray, n_samples: int = 20000, bias: np.ndarray | None = None
) -> float:
    """First-order E‖bias + S Δp‖ over the ellipsoid (11): no closed form, a Monte Carlo
    mean of `first_order_errors` (~0.3 % standard error at 20 000 draws)."""
    return float(first_order_errors(S, W, n_samples, bias).mean())
