"""The reference s_d(a, t): boundary conditions M a = b, presets, sampling, and the file format.

s_d = (r_d, φ_d): EE position (base frame, m) and rotation vector (rad) relative to the
reference orientation R_ref, the EE orientation at the start configuration. Boundary
conditions:
  * start at rest on the start pose: s(0) = (r_0, 0), ṡ(0) = s̈(0) = 0;
  * t̄ = t_f: at rest on the target, r(t_f) = target, ṡ(t_f) = s̈(t_f) = 0;
  * t̄ = t_w < t_f: through the target with a velocity, r(t_w) = target, ṙ(t_w) = v_w,
    then stop anywhere, ṡ(t_f) = s̈(t_f) = 0;
  * final orientation free (the paper's choice) or fixed;
  * with max_tilt = 0, the EE z-axis never tilts: only rotations about it (the others are
    held at 0); a max_tilt > 0 is an inequality that the optimizer keeps (planner.py);
  * continuity of derivatives 0..4 (up to snap) at the segment junctions.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from .bezier import PiecewiseBezier, stack
from .control_law import TASK_DIM

FORMAT = "sensplan-trajectory"
FORMAT_VERSION = 1
TBAR_FINAL, TBAR_WAYPOINT = "tf", "tw"


# The paper's three cases, from the ready pose (EE at about [0.307, 0, 0.487] m). Targets
# are base-frame positions (m); the paper does not give its own.
PRESETS = {
    "traj1": {"target": [0.45, 0.30, 0.30], "tbar": TBAR_FINAL},
    "traj2": {"target": [0.50, -0.25, 0.35], "tbar": TBAR_FINAL},
    "traj3": {
        "target": [0.50, 0.0, 0.30],
        "tbar": TBAR_WAYPOINT,
        "t_w": 1.2,
        "velocity": [0.3, 0.0, 0.0],
    },
}


def tilt_cosine(phi, lib=np):
    """cos of the EE z-axis tilt from its start direction, for rotation vectors φ (3, N).

    R_e = R_ref exp(φ), so the tilt is the angle between exp(φ) e_z and e_z:
    cos = cos θ + (1 - cos θ) φ_z² / θ², written smooth at θ = 0 (θ² offset by 1e-12) so
    that CasADi (lib=casadi) can differentiate it.
    """
    theta = lib.sqrt(phi[0, :] ** 2 + phi[1, :] ** 2 + phi[2, :] ** 2 + 1e-12)
    sinc_half = lib.sin(theta / 2) / (theta / 2)
    return lib.cos(theta) + 0.5 * sinc_half**2 * phi[2, :] ** 2


@dataclass(frozen=True)
class TrajectorySpec:
    """What a trajectory must do; `constraints()` turns it into M a = b."""

    start_position: np.ndarray  # r_0, base frame, m
    target: np.ndarray  # r_d(t̄), base frame, m
    duration: float = 2.2  # t_f, s
    tbar_kind: str = TBAR_FINAL
    t_w: float | None = None  # s, with TBAR_WAYPOINT
    velocity: np.ndarray | None = None  # v_d(t_w), m/s, with TBAR_WAYPOINT
    final_orientation: np.ndarray | None = None  # rotation vector at t_f; None = free
    # Largest angle (rad) of the EE z-axis from its start direction at any time; None = free.
    max_tilt: float | None = None
    segments: int = 4
    degree: int = 7

    def __post_init__(self):
        for name in ("start_position", "target"):
            value = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if value.shape != (3,) or not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be 3 finite numbers (m)")
            object.__setattr__(self, name, value)
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be a positive number of seconds, got {self.duration}")
        if self.tbar_kind not in (TBAR_FINAL, TBAR_WAYPOINT):
            raise ValueError(f"t̄ must be {TBAR_FINAL!r} or {TBAR_WAYPOINT!r}")
        if self.tbar_kind == TBAR_WAYPOINT:
            if self.t_w is None or not (0 < self.t_w < self.duration):
                raise ValueError(f"t_w must lie strictly inside (0, {self.duration}) s")
            velocity = np.asarray(
                self.velocity if self.velocity is not None else np.zeros(3), float
            ).reshape(-1)
            if velocity.shape != (3,) or not np.all(np.isfinite(velocity)):
                raise ValueError("velocity must be 3 finite numbers (m/s)")
            object.__setattr__(self, "velocity", velocity)
        if self.final_orientation is not None:
            phi = np.asarray(self.final_orientation, dtype=float).reshape(-1)
            if phi.shape != (3,) or not np.all(np.isfinite(phi)) or np.linalg.norm(phi) >= np.pi:
                raise ValueError("final orientation must be a rotation vector of angle < π")
            object.__setattr__(self, "final_orientation", phi)
        if self.max_tilt is not None:
            if not (np.isfinite(self.max_tilt) and 0 <= self.max_tilt <= np.pi):
                raise ValueError(f"max_tilt must be in [0, π] rad, got {self.max_tilt}")
            object.__setattr__(self, "max_tilt", float(self.max_tilt))
            if self.max_tilt == 0 and self.final_orientation is not None:
                if np.linalg.norm(self.final_orientation[:2]) > 0:
                    raise ValueError("a final orientation that tilts the EE with max_tilt = 0")
        if self.segments < 1 or self.degree < 5:
            raise ValueError("need at least 1 segment of degree >= 5 (continuity up to snap)")

    @classmethod
    def preset(cls, name: str, start_position, **overrides) -> TrajectorySpec:
        """The spec of preset `name` (PRESETS) from `start_position`; fields may be overridden."""
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}")
        p = PRESETS[name]
        fields = {
            "target": p["target"],
            "tbar_kind": p["tbar"],
            "t_w": p.get("t_w"),
            "velocity": p.get("velocity"),
        }
        return cls(start_position=start_position, **{**fields, **overrides})

    @property
    def tbar(self) -> float:
        return self.duration if self.tbar_kind == TBAR_FINAL else float(self.t_w)

    def spline(self) -> PiecewiseBezier:
        return PiecewiseBezier(
            self.degree, (self.duration / self.segments,) * self.segments, TASK_DIM
        )

    def constraints(self, spline: PiecewiseBezier | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(M, b) with M a = b the boundary and continuity conditions listed above."""
        sp = spline or self.spline()
        tf, pos, rot = self.duration, [0, 1, 2], [3, 4, 5]
        rows = [
            sp.continuity(4),
            sp.fix(0.0, 0, np.r_[self.start_position, np.zeros(3)]),
            sp.fix(0.0, 1, 0.0),
            sp.fix(0.0, 2, 0.0),
            sp.fix(tf, 1, 0.0),
            sp.fix(tf, 2, 0.0),
        ]
        if self.tbar_kind == TBAR_FINAL:
            rows.append(sp.fix(tf, 0, self.target, dims=pos))
        else:
            rows.append(sp.fix(self.t_w, 0, self.target, dims=pos))
            rows.append(sp.fix(self.t_w, 1, self.velocity, dims=pos))
        if self.max_tilt == 0:
            rows.append(sp.hold_zero(rot[:2]))
            if self.final_orientation is not None:
                rows.append(sp.fix(tf, 0, self.final_orientation[2], dims=rot[2:]))
        elif self.final_orientation is not None:
            rows.append(sp.fix(tf, 0, self.final_orientation, dims=rot))
        return stack(*rows)


@dataclass
class Trajectory:
    """A planned reference: spline + coefficients, and what executing it needs."""

    spline: PiecewiseBezier
    coeffs: np.ndarray  # a, layout of bezier.py
    start_joints: np.ndarray  # q_0, rad
    reference_orientation: np.ndarray  # R_ref, 3x3, EE axes in the base frame
    spec: TrajectorySpec
    integral: bool = False  # plan made for K_I != 0
    method: str = "init"
    info: dict = field(default_factory=dict)  # norms, tubes at t̄, solve time, ...

    @property
    def duration(self) -> float:
        return self.spline.t_final

    def sample(self, times: np.ndarray) -> np.ndarray:
        """(len(times), 18): [s_d, ṡ_d, s̈_d] at times; held at rest at s_d(t_f) after t_f."""
        times = np.asarray(times, dtype=float)
        inside = np.clip(times, 0.0, self.duration)
        out = np.hstack([self.spline.evaluate(self.coeffs, inside, k) for k in range(3)])
        out[times > self.duration, TASK_DIM:] = 0.0
        return out

    def references(self, dt: float, until: float | None = None) -> np.ndarray:
        """(N+1, 18): `at` t_k = k·dt for t_k in [0, until] (default t_f), both ends in."""
        until = self.duration if until is None else until
        return self.at(dt * np.arange(int(round(until / dt)) + 1), dt)

    def max_tilt(self, dt: float = 1e-3) -> float:
        """Largest tilt (rad) of the reference's EE z-axis from its start direction."""
        times = np.arange(int(round(self.duration / dt)) + 1) * dt
        phi = self.spline.evaluate(self.coeffs, times)[:, 3:6].T
        return float(np.arccos(np.clip(tilt_cosine(phi), -1.0, 1.0)).max())

    def at(self, times: np.ndarray, dt: float) -> np.ndarray:
        """(len(times), 18): what a loop stepping every dt tracks at times: s_d and s̈_d at
        the times, ṡ_d half a step earlier, where the velocities of a semi-implicit Euler
        step live (see `ControlLaw.torque_sx`)."""
        out = self.sample(times)
        earlier = self.sample(np.asarray(times, dtype=float) - dt / 2)
        out[:, TASK_DIM : 2 * TASK_DIM] = earlier[:, TASK_DIM : 2 * TASK_DIM]
        return out

    # ---- file format -------------------------------------------------------------------
    def to_dict(self) -> dict:
        spec = {k: _plain(v) for k, v in asdict(self.spec).items()}
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "method": self.method,
            "integral_action": self.integral,
            "degree": self.spline.degree,
            "segment_durations": list(self.spline.durations),
            "dimension": self.spline.dim,
            "control_points": self.spline.control_points(self.coeffs).tolist(),
            "start_joints": _plain(self.start_joints),
            "reference_orientation_xyzw": _plain(
                pin.Quaternion(self.reference_orientation).coeffs()
            ),
            "spec": spec,
            "info": self.info,
        }

    @classmethod
    def from_dict(cls, data: dict) -> Trajectory:
        if data.get("format") != FORMAT:
            raise ValueError(f"not a {FORMAT} file")
        if data.get("version") != FORMAT_VERSION:
            raise ValueError(f"unsupported {FORMAT} version {data.get('version')}")
        spline = PiecewiseBezier(
            int(data["degree"]), tuple(data["segment_durations"]), int(data["dimension"])
        )
        coeffs = np.asarray(data["control_points"], dtype=float).reshape(-1)
        if coeffs.size != spline.n_coeffs or not np.all(np.isfinite(coeffs)):
            raise ValueError("control points do not match degree, segments and dimension")
        quat = pin.Quaternion(np.asarray(data["reference_orientation_xyzw"], dtype=float))
        quat.normalize()
        return cls(
            spline=spline,
            coeffs=coeffs,
            start_joints=np.asarray(data["start_joints"], dtype=float),
            reference_orientation=quat.toRotationMatrix(),
            spec=TrajectorySpec(**data["spec"]),
            integral=bool(data["integral_action"]),
            method=data.get("method", "init"),
            info=data.get("info", {}),
        )

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"cannot read trajectory {path}: {err}") from err
        return cls.from_dict(data)


def _plain(value):
    """JSON-ready copy of numpy arrays and scalars."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value
