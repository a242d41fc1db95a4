"""Joint friction: what the arm's joints take from the motor torque besides the rigid bodies.

Per joint j, Coulomb (dry) friction F_c, viscous friction F_v and rotor inertia (armature)
I_a, as MuJoCo's `frictionloss`, `damping` and `armature` and as `sens-identify --friction`
estimates them:

    (B(q) + diag(I_a)) q̈ + C(q, q̇) q̇ + g(q) + τ_f(q̇) = τ,
    τ_f(q̇) = F_c ⊙ tanh(q̇ / ε) + F_v ⊙ q̇.

The sign of dry friction is smoothed with ε = SMOOTHING (rad/s) for the closed-loop model
and its sensitivities (a derivative must exist). At the control period the smooth model
follows MuJoCo's exact dry friction (a constraint that sticks) to 1-3 % in the final error
of a Traj1 run on the FR3 (ε = 0.002-0.005; at 0.02 the arm creeps instead of sticking and
lands 10-20 % closer: docs/planning.md). The nominal values of an arm are in its description
entry (`[friction]`); `sens-identify --friction` measures them on a plant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SMOOTHING = 0.005  # ε, rad/s
TERMS = ("coulomb", "viscous", "armature")  # N·m, N·m·s/rad, kg·m²

# What a plan is robust to (`--uncertain`): the payload's 10 parameters (the paper: a
# frictionless model), or with the joints' friction in the model and each joint's Coulomb
# friction uncertain beside the payload, θ = [p, F_c], in the ellipsoid
# blockdiag(W_p, diag(δF_c²)) (`uncertain_shape`).
PAYLOAD = "payload"
PAYLOAD_AND_FRICTION = "payload+friction"
UNCERTAIN_SETS = (PAYLOAD, PAYLOAD_AND_FRICTION)


def uncertain_shape(W_payload: np.ndarray, coulomb_delta: np.ndarray | None) -> np.ndarray:
    """W_θ: the payload's shape matrix, and with `coulomb_delta` the Coulomb box beside it."""
    if coulomb_delta is None:
        return W_payload
    n_p, n_f = len(W_payload), len(coulomb_delta)
    W = np.zeros((n_p + n_f, n_p + n_f))
    W[:n_p, :n_p] = W_payload
    W[n_p:, n_p:] = np.diag(np.asarray(coulomb_delta, dtype=float) ** 2)
    return W


@dataclass(frozen=True)
class JointFriction:
    """Each joint's Coulomb friction, viscous friction and armature, in joint order."""

    coulomb: np.ndarray
    viscous: np.ndarray
    armature: np.ndarray

    def __post_init__(self):
        sizes = set()
        for term in TERMS:
            values = np.asarray(getattr(self, term), dtype=float).reshape(-1)
            if not np.all(np.isfinite(values)) or np.any(values < 0):
                raise ValueError(f"friction `{term}` must be finite and >= 0, got {values}")
            object.__setattr__(self, term, values)
            sizes.add(values.size)
        if len(sizes) != 1:
            raise ValueError(f"friction terms must have one value per joint, got sizes {sizes}")

    @classmethod
    def of(cls, table: dict, nq: int) -> JointFriction:
        """From a mapping of the three terms to nq values each (a description's `[friction]`,
        a payload file's `friction:`); ValueError saying what is missing or wrong."""
        if not isinstance(table, dict) or set(table) - set(TERMS) - {f"{t}_std" for t in TERMS}:
            raise ValueError(f"friction must map {list(TERMS)} to {nq} values each")
        missing = [t for t in TERMS if t not in table]
        if missing:
            raise ValueError(f"friction lacks {missing}")
        try:
            friction = cls(*(np.array(table[t], dtype=float) for t in TERMS))
        except (TypeError, ValueError) as err:
            raise ValueError(f"friction: {err}") from None
        if friction.nq != nq:
            raise ValueError(f"friction has {friction.nq} joints, the arm {nq}")
        return friction

    @classmethod
    def none(cls, nq: int) -> JointFriction:
        return cls(np.zeros(nq), np.zeros(nq), np.zeros(nq))

    @property
    def nq(self) -> int:
        return self.coulomb.size

    @property
    def vector(self) -> np.ndarray:
        """[F_c, F_v, I_a] (3 nq): the closed loop's friction input."""
        return np.concatenate([self.coulomb, self.viscous, self.armature])

    def to_record(self) -> dict:
        return {t: getattr(self, t).tolist() for t in TERMS}
