"""Ellipsoids (12)-(13), the sensitivity norm (14) and tube radii (15).

A sensitivity S = ∂y/∂p (m x 10) maps the parameter ellipsoid Δpᵀ W⁻¹ Δp ≤ 1 onto the
ellipsoid Δyᵀ (S W Sᵀ)⁻¹ Δy ≤ 1; its extent along component i is the tube radius
r_i = sqrt((S W Sᵀ)_ii), the largest |Δy_i| over the parameter ellipsoid (to first order).
"""

from __future__ import annotations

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
