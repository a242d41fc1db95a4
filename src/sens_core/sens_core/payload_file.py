"""Payload files (YAML, as `sens-identify --out` writes them): the uncertain payload a lab
identified, and the joints' friction with it. Every entry is checked at the door
(`InvalidPayload` naming the file, the entry and why)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .files import read_regular_file
from .friction import PAYLOAD, TERMS, JointFriction
from .limits import JOINT_FRICTION, check_vector
from .payload import N_PARAMS, PARAM_NAMES, InvalidPayload, UncertainPayload, shape_matrix

if TYPE_CHECKING:
    from .robot import Robot

# A payload file's covariance becomes the ellipsoid (11) that holds the payload with this
# probability, W = χ²₁₀(CONFIDENCE) Σ (the payload's estimate taken as Gaussian).
CONFIDENCE = 0.95
_FILE_KEYS = {"robot", "payload", "delta", "covariance", "std", "friction", "identified_from"}
MAX_FILE_BYTES = 1 << 20  # a payload file is a few hundred bytes (and its bags' names)
# An identified Coulomb friction's half-width in the uncertain set: this many of its standard
# deviations (each joint's 95 % interval, the estimate taken as Gaussian).
COULOMB_STD_SCALE = 1.96


def _read_file(path) -> object:
    """A payload file's YAML, or InvalidPayload naming the file and what is wrong."""
    import yaml  # a payload file is the only YAML of this package

    try:
        return yaml.safe_load(read_regular_file(Path(path), MAX_FILE_BYTES))
    except UnicodeDecodeError:
        raise InvalidPayload(f"{path}: not text (UTF-8)") from None
    except OSError as err:
        raise InvalidPayload(f"{path}: {err.strerror or str(err)}") from None
    except yaml.YAMLError as err:
        raise InvalidPayload(f"{path}: not YAML ({str(err).splitlines()[0]})") from None


def _friction_table(path) -> dict | None:
    """A payload file's `friction:` mapping, None when it has none; ValueError when it is not
    a mapping."""
    text = _read_file(path)
    table = text.get("friction") if isinstance(text, dict) else None
    if table is not None and not isinstance(table, dict):
        raise ValueError("`friction:` must map coulomb, viscous, armature to lists")
    return table


def _joint_values(table: dict, key: str, nq: int) -> tuple[np.ndarray, np.ndarray]:
    """`friction: key:` as (values, known): nq numbers or nulls (a joint not identified),
    each number checked against `limits.JOINT_FRICTION`; ValueError naming the entry."""
    values = table.get(key)
    if not isinstance(values, list) or len(values) != nq:
        raise ValueError(f"`friction: {key}:` must be {nq} numbers or nulls")
    known = np.array([v is not None for v in values])
    given = [v if v is not None else 0.0 for v in values]
    return check_vector(f"friction: {key}", given, nq, JOINT_FRICTION), known


def read_friction_file(path, nominal: JointFriction) -> JointFriction | None:
    """The joints' friction a payload file carries (`sens-identify --friction`'s `friction:`),
    None when it has none. A joint the identification left out (null: it did not move
    enough) keeps `nominal`'s values (the arm's description entry). InvalidPayload naming
    the file, the entry and what is wrong (NaN, a negative or an absurd value: above
    `limits.JOINT_FRICTION`)."""
    try:
        table = _friction_table(path)
        if table is None:
            return None
        filled = {}
        for term in TERMS:
            values, known = _joint_values(table, term, nominal.nq)
            filled[term] = np.where(known, values, getattr(nominal, term))
        return JointFriction.of(filled, nominal.nq)
    except ValueError as err:
        raise InvalidPayload(f"{path}: {err}") from None


def read_coulomb_delta(path, nominal: np.ndarray) -> np.ndarray | None:
    """Each joint's Coulomb half-width in the uncertain set from a payload file's
    identification (`friction: coulomb_std:`, COULOMB_STD_SCALE of them), None when the file
    has none. A null joint (not identified) keeps `nominal`'s half-width (the description's).
    InvalidPayload naming the file and the entry when one is not a standard deviation."""
    try:
        table = _friction_table(path)
        if table is None or table.get("coulomb_std") is None:
            return None
        std, known = _joint_values(table, "coulomb_std", len(nominal))
    except ValueError as err:
        raise InvalidPayload(f"{path}: {err}") from None
    return np.where(known, COULOMB_STD_SCALE * std, nominal)


@dataclass(frozen=True)
class FrictionModel:
    """What a plan's friction model takes from a payload file; None where it takes the arm's
    description entry."""

    nominal: JointFriction | None = None  # the joints' friction
    coulomb_delta: np.ndarray | None = None  # each joint's Coulomb half-width in θ's set


def friction_model(path, uncertain: str, arm: Robot, compensate: bool = False) -> FrictionModel:
    """The friction model a plan robust to `uncertain` (for a law that compensates the
    friction with `compensate`) takes from payload file `path` for `arm`: nothing without a
    file or for a payload-only plan of the paper's law, else the file's identified friction
    and, for a plan robust to it, its Coulomb half-widths, where it has them."""
    if path is None or (uncertain == PAYLOAD and not compensate):
        return FrictionModel()
    delta = None if uncertain == PAYLOAD else read_coulomb_delta(path, arm.coulomb_delta)
    return FrictionModel(read_friction_file(path, arm.friction), delta)


DESCRIPTION = "description"  # `compensated_friction`'s source: the arm's description entry


def compensation_source(path) -> str:
    """What a controller compensates (`compensated_friction`) for a stack whose payload file
    is `path`: that file when it has a friction (the planner's friction model then is its
    too), else the arm's description entry."""
    try:
        has_friction = path is not None and _friction_table(path) is not None
    except ValueError as err:
        raise InvalidPayload(f"{path}: {err}") from None
    return str(path) if has_friction else DESCRIPTION


def compensated_friction(source: str, arm: Robot) -> JointFriction | None:
    """The joints' friction a controller's law compensates (its `friction_compensation`): none
    for "" (the paper's law), the arm's description entry for "description", else the
    `friction:` of the payload file at `source` (a joint it leaves null: the description's).
    InvalidPayload naming the file when it has no friction or a wrong one."""
    if not source:
        return None
    if source == DESCRIPTION:
        return arm.friction
    friction = read_friction_file(source, arm.friction)
    if friction is None:
        raise InvalidPayload(f"{source}: no `friction:` to compensate (sens-identify --friction)")
    return friction


def covariance(payload: UncertainPayload) -> np.ndarray:
    """The covariance a payload file's ellipsoid was made from (`covariance:`, scaled to
    CONFIDENCE by read_payload_file); of a `delta:` box, the box's shape so scaled back."""
    from scipy.stats import chi2

    return payload.W / chi2.ppf(CONFIDENCE, len(payload.nominal))


def read_payload_file(path, robot: str | None = None) -> UncertainPayload:
    """The uncertain payload of a payload file (YAML, as `sens-identify --out` writes it):

        robot: fr3                   # optional; refused when it is not `robot`
        payload: {m: 2.0, rcx: 0.0, ..., Izz: 7.5e-3}   # the nominal p_c, all ten
        delta: {m: 0.4, ...}         # the paper's box half-widths, or
        covariance: [[...], ...]     # 10 x 10: the ellipsoid holding p with 95 %

    With neither, the paper's box around the nominal (`default_delta`). `friction` (each
    joint's, `sens-identify --friction`) is `read_friction_file`'s; `std` and
    `identified_from` are read by people. Raises InvalidPayload naming the file
    and what is wrong.
    """

    def fail(why: str):
        return InvalidPayload(f"{path}: {why}")

    text = _read_file(path)
    if not isinstance(text, dict) or "payload" not in text:
        raise fail("no `payload:` mapping of the ten parameters")
    unknown = sorted(set(map(str, text)) - _FILE_KEYS)
    if unknown:
        raise fail(f"unknown keys {unknown} (known: {sorted(_FILE_KEYS)})")
    if robot is not None and text.get("robot", robot) != robot:
        raise fail(f"a payload identified on {text['robot']}, not {robot}")

    def vector(key: str) -> np.ndarray:
        values = text[key]
        if not isinstance(values, dict) or set(values) != set(PARAM_NAMES):
            raise InvalidPayload(f"`{key}:` must map each of {list(PARAM_NAMES)} to a number")
        try:
            return np.array([float(values[n]) for n in PARAM_NAMES])
        except (TypeError, ValueError):
            raise InvalidPayload(f"`{key}:` values must be numbers") from None

    if "delta" in text and "covariance" in text:
        raise fail("give `delta:` or `covariance:`, not both")
    try:
        nominal = vector("payload")
        if "covariance" in text:
            from scipy.stats import chi2

            scale = chi2.ppf(CONFIDENCE, N_PARAMS)
            return UncertainPayload(nominal, ellipsoid=scale * shape_matrix(text["covariance"]))
        return UncertainPayload(nominal, vector("delta") if "delta" in text else None)
    except InvalidPayload as err:
        raise fail(str(err)) from None
