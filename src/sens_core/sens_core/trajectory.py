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
from functools import cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from . import limits
from .bezier import PiecewiseBezier, stack
from .control_law import TASK_DIM
from .files import read_regular_file
from .robot import CONTROL_PERIOD_S, DEFAULT_ROBOT, Robot, robot_names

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
        """Every field inside its range of `limits` (InvalidInput naming it otherwise)."""
        start = limits.check_vector("start_position", self.start_position, 3)
        object.__setattr__(self, "start_position", start)
        object.__setattr__(self, "target", limits.check_target("target", self.target))
        duration = limits.DURATION_S.check("duration", self.duration)
        object.__setattr__(self, "duration", duration)
        limits.check_choice("tbar_kind", self.tbar_kind, {TBAR_FINAL: 0, TBAR_WAYPOINT: 1})
        segments = limits.check_integer("segments", self.segments, limits.SEGMENTS)
        object.__setattr__(self, "segments", segments)
        object.__setattr__(
            self, "degree", limits.check_integer("degree", self.degree, limits.DEGREE)
        )
        limits.SEGMENT_DURATION_S.check("duration / segments", duration / segments)
        if self.tbar_kind == TBAR_WAYPOINT:
            t_w = limits.Range(0.0, duration, "s", low_open=True, high_open=True).check(
                "t_w", self.t_w
            )
            velocity = np.zeros(3) if self.velocity is None else self.velocity
            object.__setattr__(self, "t_w", t_w)
            object.__setattr__(self, "velocity", limits.check_speed("velocity", velocity))
        if self.final_orientation is not None:
            phi = limits.check_vector("final_orientation", self.final_orientation, 3)
            limits.Range(0.0, np.pi, "rad", high_open=True).check(
                "final_orientation angle", np.linalg.norm(phi)
            )
            object.__setattr__(self, "final_orientation", phi)
        if self.max_tilt is not None:
            tilt = limits.MAX_TILT_RAD.check("max_tilt", self.max_tilt)
            object.__setattr__(self, "max_tilt", tilt)
            phi = self.final_orientation
            if tilt == 0 and phi is not None and np.linalg.norm(phi[:2]) > 0:
                raise limits.InvalidInput("a final orientation that tilts the EE with max_tilt = 0")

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
    robot: str = DEFAULT_ROBOT  # the arm it was planned for (robot.py); only its controller runs it

    @property
    def duration(self) -> float:
        return self.spline.t_final

    @property
    def planned_nominal(self) -> np.ndarray | None:
        """p_c of the payload it was planned for (from the planner's record, or a message's
        payload_nominal), or None when not stated (older files)."""
        record = self.info.get("payload")
        nominal = record.get("nominal") if isinstance(record, dict) else None
        nominal = self.info.get("payload_nominal") if nominal is None else nominal
        return None if nominal is None else np.asarray(nominal, dtype=float)

    @property
    def planned_friction_compensation(self) -> np.ndarray | None:
        """[F_c, F_v] of the joints' friction the law it was planned for compensates (the
        planner's record, or a message's friction_compensation), None for the paper's law."""
        compensated = self.info.get("friction_compensation")
        return None if not compensated else np.asarray(compensated, dtype=float)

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

    def max_tilt(self, dt: float = CONTROL_PERIOD_S) -> float:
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
            "robot": self.robot,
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
    def from_dict(cls, data) -> Trajectory:
        """The trajectory a decoded file describes; InvalidInput (a ValueError) naming the
        field otherwise: the structure against FILE_SCHEMA, every value against `limits`."""
        error = next(iter(file_validator().iter_errors(data)), None)
        if error is not None:
            where = error.json_path.removeprefix("$").lstrip(".") or "the file"
            raise limits.InvalidInput(f"{FORMAT} file: {where}: {error.message}")
        dimension = limits.check_choice("dimension", data["dimension"], {TASK_DIM: TASK_DIM})
        durations = limits.check_segment_durations("segment_durations", data["segment_durations"])
        spline = PiecewiseBezier(
            limits.check_integer("degree", data["degree"], limits.DEGREE), durations, dimension
        )
        coeffs = limits.check_vector(
            "control_points", data["control_points"], spline.n_coeffs, limits.CONTROL_POINT
        )
        quat = limits.check_unit_quaternion(
            "reference_orientation_xyzw", data["reference_orientation_xyzw"]
        )
        robot = Robot(data.get("robot", DEFAULT_ROBOT))  # files before the field: the Panda's
        spec = TrajectorySpec(**data["spec"])
        if abs(spec.duration - spline.t_final) > 1e-9 * spline.t_final:
            raise limits.InvalidInput(
                f"spec.duration = {spec.duration:g} s is not the sum of segment_durations "
                f"({spline.t_final:g} s)"
            )
        return cls(
            spline=spline,
            coeffs=coeffs,
            start_joints=limits.check_vector(
                "start_joints", data["start_joints"], robot.ready_joints.size
            ),
            reference_orientation=pin.Quaternion(quat).toRotationMatrix(),
            spec=spec,
            integral=data["integral_action"],
            method=data.get("method", "init"),
            info=data.get("info", {}),
            robot=robot.name,
        )

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        """Read a trajectory file: a regular file of at most MAX_FILE_BYTES (FIFOs, devices
        and directories are refused before anything is read), then `from_dict`."""
        try:
            text = read_regular_file(Path(path), MAX_FILE_BYTES)
            data = json.loads(text)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
            raise limits.InvalidInput(f"cannot read trajectory {path}: {err}") from err
        return cls.from_dict(data)


MAX_FILE_BYTES = 1 << 20  # a 16-segment degree-15 trajectory is about 60 kB of JSON
_NUMBERS = {"type": "array", "items": {"type": "number"}}
_VECTOR3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
# The structure of a trajectory file (JSON Schema); the ranges are `limits`'.
FILE_SCHEMA = {
    "type": "object",
    "required": [
        "format",
        "version",
        "degree",
        "segment_durations",
        "dimension",
        "control_points",
        "start_joints",
        "reference_orientation_xyzw",
        "integral_action",
        "spec",
    ],
    "additionalProperties": False,
    "properties": {
        "format": {"const": FORMAT},
        "version": {"const": FORMAT_VERSION},
        "robot": {"enum": list(robot_names())},  # absent: the Panda (files before the field)
        "method": {"type": "string"},
        "integral_action": {"type": "boolean"},
        "degree": {"type": "integer"},
        "segment_durations": _NUMBERS,
        "dimension": {"type": "integer"},
        "control_points": {"type": "array"},  # nested (segment, point, dim): limits checks
        "start_joints": _NUMBERS,
        "reference_orientation_xyzw": {**_NUMBERS, "minItems": 4, "maxItems": 4},
        "info": {"type": "object"},
        "spec": {
            "type": "object",
            "required": ["start_position", "target"],
            "additionalProperties": False,
            "properties": {
                "start_position": _VECTOR3,
                "target": _VECTOR3,
                "duration": {"type": "number"},
                "tbar_kind": {"enum": [TBAR_FINAL, TBAR_WAYPOINT]},
                "t_w": {"type": ["number", "null"]},
                "velocity": {"anyOf": [_VECTOR3, {"type": "null"}]},
                "final_orientation": {"anyOf": [_VECTOR3, {"type": "null"}]},
                "max_tilt": {"type": ["number", "null"]},
                "segments": {"type": "integer"},
                "degree": {"type": "integer"},
            },
        },
    },
}


@cache
def file_validator():
    """The schema's validator, built on the first file read (jsonschema's import and the
    build: a tenth of a second most processes never need; the controller builds it at start)."""
    import jsonschema

    return jsonschema.Draft202012Validator(FILE_SCHEMA)


def _plain(value):
    """JSON-ready copy of numpy arrays and scalars."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value
