"""The physical ranges of every input, and the checks every door uses (one layer, no copies).

TrajectorySpec, the trajectory file reader, the message conversions, `sens-plan`, the plan
service and the simulator's SetPayload all validate through these functions. A violation
raises `InvalidInput` (a ValueError) whose message names the field, its value and the
allowed range, e.g. ``duration = 1e+06 s is outside (0.1, 60] s``.

| quantity | allowed |
|---|---|
| trajectory duration t_f, and each Bézier segment's duration | (0.1, 60] s |
| segments, degree | 1..16, 5..15 |
| control points (position m, rotation vector rad) | finite, abs <= 10 |
| target | within ±2 m, z >= 0, >= 0.15 m from the base axis; plans: in the arm's reach |
| waypoint velocity | finite, norm <= 1.7 m/s (the Panda's Cartesian speed limit) |
| reference orientation quaternion | finite, norm within 1e-3 of 1 (never normalised) |
| planning time budget | (0, 600] s |
| payload values m, rc, I | m in (0, 5] kg, rc in [-0.3, 0.3] m, I entries in [-1, 1] kg·m² |
| payload delta | >= 0 and at most 5 kg, 0.3 m, 1 kg·m² |
| campaign size n_samples, runs per case | 1..10000 |
| how long a command-line client waits (`--timeout`, ...) | (0, 3600] s |
| seeds | 0..2³²-1 |
| enumerations (tbar_kind, ...) | the values the interface defines |
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from .payload import COM, INERTIA, MASS, N_PARAMS, PARAM_NAMES


class InvalidInput(ValueError):
    """An input outside its documented range; the message names field, value and range."""


@dataclass(frozen=True)
class Range:
    """An interval of a physical quantity: [low, high], either end open, in `unit`."""

    low: float
    high: float
    unit: str = ""
    low_open: bool = False
    high_open: bool = False

    def __str__(self) -> str:
        low, high = "(" if self.low_open else "[", ")" if self.high_open else "]"
        return f"{low}{self.low:g}, {self.high:g}{high} {self.unit}".rstrip()

    def contains(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return math.isfinite(value) and above and below

    def check(self, field: str, value) -> float:
        """float(value), or InvalidInput naming field, value and this range."""
        number = _number(field, value)
        if not self.contains(number):
            unit = f" {self.unit}" if self.unit else ""
            raise InvalidInput(f"{field} = {number:g}{unit} is outside {self}")
        return number


DURATION_S = Range(0.1, 60.0, "s", low_open=True)
SEGMENT_DURATION_S = Range(0.1, 60.0, "s", low_open=True)
SEGMENTS = Range(1, 16)
DEGREE = Range(5, 15)  # continuity up to snap needs degree >= 5
CONTROL_POINT = Range(-10.0, 10.0, "m or rad")
TIME_BUDGET_S = Range(0.0, 600.0, "s", low_open=True)
MAX_ITERATIONS = Range(1, 100_000)
WORKERS = Range(0, 64)  # OPT's worker processes
MAX_TILT_RAD = Range(0.0, np.pi, "rad")
MAX_TILT_DEG = Range(0.0, 180.0, "deg")
N_SAMPLES = Range(1, 10_000)
EE_SPEED_M_S = Range(0.0, 1.7, "m/s")
WORKSPACE_M = Range(-2.0, 2.0, "m")  # every coordinate of a target, before its reach
BASE_CLEARANCE_M = 0.15  # targets this close to the base's z axis are inside the base column
QUATERNION_NORM_TOL = 1e-3
PAYLOAD_VALUES = (  # (parameters, range of their values, largest delta)
    (MASS, Range(0.0, 5.0, "kg", low_open=True), 5.0),
    (COM, Range(-0.3, 0.3, "m"), 0.3),
    (INERTIA, Range(-1.0, 1.0, "kg·m²"), 1.0),
)


WAIT_S = Range(0.0, 3600.0, "s", low_open=True)  # how long a command-line client waits
SEED = Range(0, 2**32 - 1)  # numpy's seeds
# A joint's identified friction: Coulomb (N·m), viscous (N·m·s/rad), armature (kg·m²). Each
# is under a Franka joint's torque limit (87 N·m) and the arm's own values (≤ 1.2) by far.
JOINT_FRICTION = Range(0.0, 100.0, "N·m, N·m·s/rad or kg·m²")


def argument(allowed: Range, integer: bool = False) -> Callable[[str], float]:
    """An argparse `type`: the option's number, inside `allowed`. The command lines' share of
    this layer: a bad value is a usage error (exit 2) that names the option and the range."""

    def parse(text: str):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            kind = "an integer" if integer else "a number"
            raise argparse.ArgumentTypeError(f"{text!r} is not {kind}") from None
        if not allowed.contains(value):
            raise argparse.ArgumentTypeError(f"{value:g} is outside {allowed}")
        return value

    return parse


def _number(field: str, value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InvalidInput(f"{field} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise InvalidInput(f"{field} = {number} is not finite")
    return number


def check_integer(field: str, value, allowed: Range) -> int:
    """int(value) for an integral number inside `allowed`, or InvalidInput."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        if not (isinstance(value, float | np.floating) and float(value).is_integer()):
            raise InvalidInput(f"{field} must be an integer in {allowed}, got {value!r}")
    allowed.check(field, value)
    return int(value)


def check_vector(field: str, values, size: int, allowed: Range | None = None) -> np.ndarray:
    """`size` finite floats (each inside `allowed`), or InvalidInput naming the entry."""
    try:
        arr = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError, OverflowError):
        raise InvalidInput(f"{field} must be {size} numbers, got {values!r}") from None
    if arr.size != size:
        raise InvalidInput(f"{field}: expected {size} values, got {arr.size}")
    for i, value in enumerate(arr):
        if allowed is None:
            _number(f"{field}[{i}]", value)
        else:
            allowed.check(f"{field}[{i}]", value)
    return arr


def check_choice(field: str, value, choices: Mapping):
    """choices[value], or InvalidInput listing the defined values."""
    try:
        return choices[value]
    except (KeyError, TypeError):
        known = ", ".join(repr(k) for k in choices)
        raise InvalidInput(f"{field} = {value!r} is not one of {known}") from None


def check_target(field: str, target) -> np.ndarray:
    """A base-frame EE position (m) inside the workspace: above the mounting plane and
    outside the base column; or InvalidInput. Which arm can reach it is `check_reach`'s."""
    r = check_vector(field, target, 3, WORKSPACE_M)
    if r[2] < 0.0:
        raise InvalidInput(f"{field} = {r.tolist()} m is below the mounting plane (z >= 0 m)")
    radial = float(np.hypot(r[0], r[1]))
    if radial < BASE_CLEARANCE_M:
        raise InvalidInput(
            f"{field} = {r.tolist()} m is {radial:.3f} m from the base axis, inside the base "
            f"column (>= {BASE_CLEARANCE_M} m)"
        )
    return r


def check_reach(field: str, target, robot) -> np.ndarray:
    """`check_target`, and within `robot`'s reach (its `reach_m` of its `shoulder_m`)."""
    r = check_target(field, target)
    reach = float(np.linalg.norm(r - robot.shoulder_m))
    if reach > robot.reach_m:
        raise InvalidInput(
            f"{field} = {r.tolist()} m is {reach:.3f} m from the shoulder, outside the "
            f"{robot.name}'s reach envelope (<= {robot.reach_m} m)"
        )
    return r


def check_speed(field: str, velocity) -> np.ndarray:
    """A finite EE velocity (m/s, 3 values) whose norm is inside EE_SPEED_M_S."""
    top = EE_SPEED_M_S.high
    v = check_vector(field, velocity, 3, Range(-top, top, EE_SPEED_M_S.unit))
    EE_SPEED_M_S.check(f"|{field}|", np.linalg.norm(v))
    return v


def check_segment_durations(field: str, durations) -> tuple[float, ...]:
    """Segment durations (s): 1..16 of them, each in SEGMENT_DURATION_S, total in DURATION_S."""
    try:
        count = len(durations)
    except TypeError:
        raise InvalidInput(f"{field} must be a list of durations (s), got {durations!r}") from None
    check_integer(f"number of {field}", count, SEGMENTS)
    values = tuple(float(v) for v in check_vector(field, durations, count, SEGMENT_DURATION_S))
    DURATION_S.check(f"sum of {field}", sum(values))
    return values


def check_unit_quaternion(field: str, xyzw) -> np.ndarray:
    """A quaternion (x, y, z, w) of norm 1 within QUATERNION_NORM_TOL; never normalised
    from far away (a zero quaternion is refused, not turned into some rotation)."""
    quat = check_vector(field, xyzw, 4)
    norm = math.hypot(*quat)  # no overflow for huge entries
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise InvalidInput(
            f"{field} must be a unit quaternion: |q| = {norm:.4g}, allowed "
            f"1 ± {QUATERNION_NORM_TOL:g}"
        )
    return quat / norm


def check_payload(values, delta=None) -> tuple[np.ndarray, np.ndarray | None]:
    """Payload values (and half-widths delta) inside PAYLOAD_VALUES, layout of payload.py;
    whether the body is physical is payload.check_physical's job, after this one."""
    p = check_vector("payload values", values, N_PARAMS)
    d = None if delta is None else check_vector("payload delta", delta, N_PARAMS)
    for group, allowed, largest_delta in PAYLOAD_VALUES:
        for i in np.atleast_1d(np.arange(N_PARAMS)[group]):
            allowed.check(f"payload {PARAM_NAMES[i]}", p[i])
            if d is not None:
                Range(0.0, largest_delta, allowed.unit).check(
                    f"payload delta {PARAM_NAMES[i]}", d[i]
                )
    return p, d
