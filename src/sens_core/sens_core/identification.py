"""The payload from recorded runs: its 10 inertial parameters by least squares, physically
consistent, with a covariance that allows for correlated residuals.

The plant applies the full torque u the controller sent (gravity included) to the arm and
its payload, so for every robot state

    u - τ_arm(q, q̇, q̈) = J_p(q)ᵀ Y_p(q, q̇, q̈) π

τ_arm: the bare arm's inverse dynamics (Pinocchio's RNEA of the robot description);
Y_p: the body regressor of the payload frame (`frameBodyRegressor`, LOCAL), J_p: its
Jacobian (LOCAL); π: the payload's dynamic parameters about the payload frame's origin in
Pinocchio's order [m, m·c, Ixx, Ixy, Iyy, Ixz, Iyz, Izz]. q̈ is the difference of the next
velocity and this one over the step: the simulator's semi-implicit Euler step makes that
the acceleration u produced. Each state that has its command and a next state 1 ms on gives
nq rows.

With `friction`, each joint j's row also has its own Coulomb, viscous and rotor-inertia
(armature) terms, estimated jointly so friction does not bias the payload:

    ... + F_c,j tanh(q̇_j / ε) + F_v,j q̇_j + I_a,j q̈_j      (friction.py's model and ε)

A joint slower than STICK_SPEED may stick, its static friction anywhere in ±F_c: those rows
are left out of a friction fit. A joint that moves faster too little has no friction to say:
its terms and rows are left out, and a warning names it (NaN in the estimate).

With sensor noise (a real arm, the sim's `sensor_noise`), q̈ from 1 ms differences is mostly
noise: `lowpass_hz` fits the run as `smoothed` gives it (positions and commands through one
zero-phase low-pass, the velocities and accelerations differences of the filtered positions,
the filter's start and end left out), and each state's rows are weighted by M(q)⁻¹ (the
nominal arm's inertia): the residual is then mostly the arm's inertia times the acceleration
noise, and M⁻¹ turns it back into each joint's own noise.

The estimate is weighted least squares (each joint's rows by the spread of its residual).
When that π is not a physical body, the fit is redone over the log-Cholesky parameters of
the pseudo-inertia (Rucker & Wensing 2022; `pinocchio.LogCholeskyParameters`), where every
value is one. The covariance is the least-squares sandwich with each joint's residual
variance scaled by the residual's correlation time (`correlation_factor`): the residual of a
plant with friction or delays the model lacks is correlated over many samples, and the
textbook σ²(YᵀY)⁻¹ would claim far more than the data says.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares
from scipy.signal import butter, sosfiltfilt

from .friction import SMOOTHING, TERMS
from .payload import (
    N_PARAMS,
    NOMINAL,
    PARAM_NAMES,
    from_inertia,
    physical_violation,
    to_inertia,
)
from .robot import CONTROL_PERIOD_NS, Robot

MIN_ROWS_PER_PARAM = 50  # fewer states than 50 per parameter: too short to say anything
CLIPPED_SHARE = 0.05  # more of the commands than this at a torque limit: the data is clipped
POOR_RELATIVE_STD = 0.5  # a direction known worse than half its own scale is "poorly excited"
BEYOND_LIMITS = 10  # torques or speeds above this many times the arm's limits: not a robot's
STICK_SPEED = 0.02  # rad/s: a joint slower than this may stick (static friction in ±F_c)
LOWPASS_ORDER = 4  # Butterworth, applied forward and backward (zero phase)
EDGE_CUTOFF_PERIODS = 4  # rows within 4 / f_c of a stretch's ends: the filter's transients


class IdentificationError(ValueError):
    """Data that cannot identify a payload (too little, unmatched, not finite)."""


def dynamic_parameters(p) -> np.ndarray:
    """π (Pinocchio's order, about the payload frame origin) of payload p (payload layout)."""
    return to_inertia(p).toDynamicParameters()


def payload_from_dynamic(pi) -> np.ndarray:
    """The payload layout [m, c, I about the CoM] of dynamic parameters π."""
    return from_inertia(pin.Inertia.FromDynamicParameters(np.asarray(pi, dtype=float)))


def _central_jacobian(f, x: np.ndarray, relative_step: float) -> np.ndarray:
    """∂f/∂x at x by central differences (for the smooth maps between p and π)."""
    jac = np.empty((N_PARAMS, N_PARAMS))
    for k in range(N_PARAMS):
        h = relative_step * max(1.0, abs(x[k]))
        up, down = x.copy(), x.copy()
        up[k] += h
        down[k] -= h
        jac[:, k] = (f(up) - f(down)) / (2 * h)
    return jac


def _payload_jacobian(pi: np.ndarray) -> np.ndarray:
    """∂p/∂π at π (smooth where the mass is > 0)."""
    return _central_jacobian(payload_from_dynamic, pi, 1e-7)


def dynamic_jacobian(p: np.ndarray) -> np.ndarray:
    """∂π/∂p at p (a polynomial map)."""
    return _central_jacobian(dynamic_parameters, np.asarray(p, dtype=float), 1e-6)


@dataclass(frozen=True)
class RunData:
    """One run's states and the commands that answered them (robot time, 1 ms apart)."""

    stamp_ns: np.ndarray  # (n,)
    q: np.ndarray  # (n, nq)
    v: np.ndarray  # (n, nq)
    u: np.ndarray  # (n, nq): the full torque sent for each state (NaN: none)


def _payload_frame(robot: Robot, model: pin.Model, placement: pin.SE3 | None) -> int:
    """The payload frame's id in `model` (a frame added at `placement` in the EE frame)."""
    if placement is None:
        return robot.ee_frame_id
    ee = model.frames[robot.ee_frame_id]
    name = "sensplan_payload"
    if model.existFrame(name):
        return model.getFrameId(name)
    return model.addFrame(
        pin.Frame(name, ee.parentJoint, ee.placement * placement, pin.FrameType.OP_FRAME)
    )


def rows(robot: Robot, run: RunData, placement: pin.SE3 | None = None):
    """The run's regression rows: Y (k·nq, 10), y = u - τ_arm (k·nq,), and the states used
    (each with its acceleration: `accelerations`)."""
    stamps = np.asarray(run.stamp_ns, dtype=np.int64)
    step = np.diff(stamps)
    use = np.flatnonzero((step == CONTROL_PERIOD_NS) & np.all(np.isfinite(run.u[:-1]), axis=1))
    model = robot.model.copy()
    data = model.createData()
    frame = _payload_frame(robot, model, placement)
    nq = robot.nq
    Y = np.empty((len(use) * nq, N_PARAMS))
    y = np.empty(len(use) * nq)
    for row, (k, a) in enumerate(zip(use, accelerations(run, use), strict=True)):
        q, v = run.q[k], run.v[k]
        tau_arm = pin.rnea(model, data, q, v, a)
        Yp = pin.frameBodyRegressor(model, data, frame)
        J = pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL)
        Y[row * nq : (row + 1) * nq] = J.T @ Yp
        y[row * nq : (row + 1) * nq] = run.u[k] - tau_arm
    return Y, y, use


def smoothed(run: RunData, cutoff_hz: float) -> RunData:
    """`run` as the low-passed fit sees it: per stretch of states 1 ms apart, the positions,
    and the commands over each stretch of them, through a zero-phase Butterworth low-pass at
    `cutoff_hz`; each velocity the backward difference of the filtered positions (so the next
    velocity less this one is their second difference: the acceleration of the semi-implicit
    Euler step); commands within EDGE_CUTOFF_PERIODS / f_c of a stretch's ends NaN (unused)."""
    nyquist = 0.5e9 / CONTROL_PERIOD_NS
    if not 0 < cutoff_hz < nyquist:  # NaN too
        raise ValueError(f"low-pass cutoff must be in (0, {nyquist:g}) Hz, got {cutoff_hz}")
    sos = butter(LOWPASS_ORDER, cutoff_hz, fs=2 * nyquist, output="sos")
    edge = int(np.ceil(EDGE_CUTOFF_PERIODS * 2 * nyquist / cutoff_hz))
    q = np.asarray(run.q, dtype=float).copy()
    v, u = np.full_like(q, np.nan), np.full_like(q, np.nan)
    commanded = np.all(np.isfinite(run.u), axis=1)
    gaps = np.flatnonzero(np.diff(np.asarray(run.stamp_ns, dtype=np.int64)) != CONTROL_PERIOD_NS)
    bounds = [0, *(gaps + 1).tolist(), len(q)]
    for start, end in zip(bounds[:-1], bounds[1:], strict=True):  # states 1 ms apart
        if end - start <= 2 * edge:
            continue  # nothing outside the transients
        q[start:end] = sosfiltfilt(sos, q[start:end], axis=0)
        v[start + 1 : end] = np.diff(q[start:end], axis=0) / (CONTROL_PERIOD_NS * 1e-9)
        for first, last in _runs_of_true(commanded[start:end]):
            first, last = start + first, start + last
            if last - first > 2 * edge:
                filtered = sosfiltfilt(sos, run.u[first:last], axis=0)
                u[first + edge : last - edge] = filtered[edge:-edge]
    return RunData(run.stamp_ns, q, v, u)


def _runs_of_true(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each maximal run of True in `mask`."""
    edges = np.diff(np.r_[0, np.asarray(mask, dtype=np.int8), 0])
    starts, ends = np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()
    return list(zip(starts, ends, strict=True))


def accelerations(run: RunData, use: np.ndarray) -> np.ndarray:
    """q̈ (k, nq) of the states `use` of `rows`: the next velocity less this one, over 1 ms."""
    return (run.v[use + 1] - run.v[use]) / (CONTROL_PERIOD_NS * 1e-9)


def friction_rows(v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The friction columns (k·nq, 3·nq) of states with velocities v and accelerations a
    (k, nq): joint j's row has tanh(q̇_j/ε), q̇_j and q̈_j in the columns of its
    F_c,j, F_v,j, I_a,j (TERMS order, joint by joint within each)."""
    k, nq = v.shape
    out = np.zeros((k, nq, len(TERMS) * nq))
    joints = np.arange(nq)
    for t, values in enumerate((np.tanh(v / SMOOTHING), v, a)):
        out[:, joints, t * nq + joints] = values
    return out.reshape(k * nq, -1)


@dataclass(frozen=True)
class Estimate:
    """An identified payload: the values, their spread, and what the data could not say."""

    payload: np.ndarray  # (10,), payload layout
    std: np.ndarray  # (10,)
    covariance: np.ndarray  # (10, 10), payload layout
    dynamic: np.ndarray  # π (10,), Pinocchio's order about the payload frame origin
    residual_rms: np.ndarray  # (nq,) N·m, per joint
    states: int  # robot states used
    consistent_by_constraint: bool  # least squares gave a non-physical body: the fit is on
    # the log-Cholesky parameters
    poorly_excited: list[str] = field(default_factory=list)  # directions, named
    warnings: list[str] = field(default_factory=list)
    # With friction: {term: (nq,) values, term + "_std": (nq,)}, TERMS
    friction: dict[str, np.ndarray] | None = None

    def as_dict(self) -> dict:
        extra = {}
        if self.friction is not None:  # a joint not identified: null
            extra["friction"] = {
                k: [None if np.isnan(x) else float(x) for x in v] for k, v in self.friction.items()
            }
        return {
            "payload": self.payload.tolist(),
            "std": self.std.tolist(),
            "names": list(PARAM_NAMES),
            "residual_rms": self.residual_rms.tolist(),
            "states": self.states,
            "consistent_by_constraint": self.consistent_by_constraint,
            "poorly_excited": list(self.poorly_excited),
            "warnings": list(self.warnings),
            **extra,
        }


def in_dynamic(payload: np.ndarray, covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A body and its covariance in dynamic parameters: (π, ∂π/∂p Σ ∂π/∂pᵀ)."""
    J = dynamic_jacobian(payload)
    return dynamic_parameters(payload), J @ covariance @ J.T


def without_tare(estimate: Estimate, tare: np.ndarray, tare_covariance: np.ndarray) -> Estimate:
    """The box alone: `estimate` (the box and whatever else the hand carries that the model
    has not: a hand, real or simulated, that differs from the description's) less `tare`, the
    dynamic parameters π of that difference and their covariance (`in_dynamic`; a difference
    need not be a body of its own). Bodies add in π; the two estimates are independent, so
    their covariances add. IdentificationError when the tare weighs as much as the whole."""
    pi = dynamic_parameters(estimate.payload) - np.asarray(tare, dtype=float)
    if not pi[0] > 0:
        raise IdentificationError(
            f"the tare ({tare[0]:.4g} kg) weighs as much as the whole "
            f"({estimate.payload[0]:.4g} kg)"
        )
    _, cov_whole = in_dynamic(estimate.payload, estimate.covariance)
    J_box = _payload_jacobian(pi)
    covariance = J_box @ (cov_whole + tare_covariance) @ J_box.T
    covariance = (covariance + covariance.T) / 2
    return replace(
        estimate,
        payload=payload_from_dynamic(pi),
        std=np.sqrt(np.maximum(np.diag(covariance), 0.0)),
        covariance=covariance,
        dynamic=pi,
    )


def correlation_factor(r: np.ndarray) -> float:
    """1 + 2 Σ ρ_l of a residual series over its initial positive lags (Geyer's initial
    positive sequence): how many samples count as one. 1 for white noise."""
    r = r - r.mean()
    n = len(r)
    spectrum = np.fft.rfft(r, 2 * n)
    acov = np.fft.irfft(spectrum * np.conj(spectrum))[: n // 2] / n
    if acov[0] <= 0:
        return 1.0
    rho = acov / acov[0]
    m = len(rho) // 2
    pairs = rho[0 : 2 * m : 2] + rho[1 : 2 * m : 2]  # Γ_k = ρ_2k + ρ_2k+1 > 0, then noise
    stop = np.flatnonzero(pairs <= 0)
    return float(max(1.0, -1 + 2 * pairs[: stop[0] if len(stop) else m].sum()))


def _per_joint_rms(residual: np.ndarray, joint: np.ndarray, nq: int) -> np.ndarray:
    """(nq,) rms of the residual rows of each joint (NaN: a joint without rows)."""
    counts = np.bincount(joint, minlength=nq)
    sums = np.bincount(joint, residual**2, nq)
    return np.sqrt(np.divide(sums, counts, out=np.full(nq, np.nan), where=counts > 0))


def _covariance(X: np.ndarray, residual: np.ndarray, joint: np.ndarray) -> np.ndarray:
    """Cov θ: the least-squares sandwich with each joint's residual variance scaled by its
    correlation factor (the regressor varies slowly against the residual's correlation);
    joint: each row's joint, rows in time order per joint."""
    bread = np.linalg.pinv(X.T @ X)
    meat = np.zeros((X.shape[1], X.shape[1]))
    for j in np.unique(joint):
        Xj, rj = X[joint == j], residual[joint == j]
        meat += correlation_factor(rj) * np.mean(rj**2) * (Xj.T @ Xj)
    dof = len(residual) / max(len(residual) - X.shape[1], 1)
    return dof * bread @ meat @ bread


def _directions(info: np.ndarray, scale: np.ndarray) -> list[str]:
    """Directions of the scaled parameters whose std exceeds POOR_RELATIVE_STD, named by their
    largest components ("0.71 rcx + 0.70 m")."""
    S = np.diag(scale)
    values, vectors = np.linalg.eigh(S @ info @ S)
    poor = []
    for value, vector in zip(values, vectors.T, strict=True):
        std = 1 / np.sqrt(value) if value > 0 else np.inf
        if std <= POOR_RELATIVE_STD:
            continue
        order = np.argsort(-np.abs(vector))[:3]
        terms = [f"{vector[i]:+.2f} {PARAM_NAMES[i]}" for i in order if abs(vector[i]) > 0.2]
        poor.append(" ".join(terms) + f" (std {std:.2g} of its scale)")
    return poor


def identify(
    robot: Robot,
    runs: list[RunData],
    scale: np.ndarray,
    placement: pin.SE3 | None = None,
    friction: bool = False,
    lowpass_hz: float | None = None,
) -> Estimate:
    """The payload the runs were made with (and, with `friction`, each joint's friction and
    armature, jointly). `scale` (10,): each parameter's natural size (the uncertainty's
    half-widths), to name what the data leaves poorly known. `lowpass_hz`: for noisy sensors,
    fit the runs low-passed at this cutoff (`smoothed`), rows weighted by M(q)⁻¹."""
    nq = robot.nq
    if lowpass_hz is not None:
        runs = [smoothed(run, lowpass_hz) for run in runs]
    parts = [rows(robot, run, placement) for run in runs]
    Y = np.vstack([p[0] for p in parts])
    y = np.concatenate([p[1] for p in parts])
    states = sum(len(p[2]) for p in parts)
    if states < MIN_ROWS_PER_PARAM * N_PARAMS:
        raise IdentificationError(
            f"{states} usable states (a command and the next state 1 ms on): too short to "
            f"identify 10 parameters; record at least {MIN_ROWS_PER_PARAM * N_PARAMS}"
        )
    if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(y))):
        raise IdentificationError("the runs hold non-finite joint states or commands")
    warnings = []
    u = np.vstack([run.u[p[2]] for run, p in zip(runs, parts, strict=True)])
    v = np.vstack([run.v[p[2]] for run, p in zip(runs, parts, strict=True)])
    for name, values, limit in (("commands", u, robot.tau_max), ("joint speeds", v, robot.v_max)):
        if np.any(np.abs(values) > BEYOND_LIMITS * limit):
            raise IdentificationError(
                f"{name} beyond {BEYOND_LIMITS} times the arm's limits: not what a robot did"
            )
    clipped = np.mean(np.any(np.abs(u) >= robot.tau_max * (1 - 1e-6), axis=1))
    if clipped > CLIPPED_SHARE:
        warnings.append(f"{100 * clipped:.0f} % of the commands are at a torque limit")
    joint = np.tile(np.arange(nq), states)  # each row's joint
    identified = np.ones(nq, dtype=bool)  # joints whose friction the fit has
    if friction:
        a = np.vstack([accelerations(run, p[2]) for run, p in zip(runs, parts, strict=True)])
        moving = np.abs(v).ravel() >= STICK_SPEED
        counts = np.bincount(joint[moving], minlength=nq)
        identified = counts >= MIN_ROWS_PER_PARAM * len(TERMS)
        slow = ", ".join(f"{j + 1} ({counts[j]})" for j in np.flatnonzero(~identified))
        too_few = (
            f"faster than {STICK_SPEED} rad/s in fewer than "
            f"{MIN_ROWS_PER_PARAM * len(TERMS)} states"
        )
        if not identified.any():
            raise IdentificationError(f"no joint moved {too_few}: no friction to identify")
        if slow:  # their friction is not known, and their rows (at rest: stuck) are left out
            warnings.append(f"friction not identified for joints {slow}: moved {too_few}")
        columns = np.tile(identified, len(TERMS))
        keep = moving & identified[joint]
        Y = np.hstack([Y, friction_rows(v, a)[:, columns]])[keep]
        y, joint = y[keep], joint[keep]

    if lowpass_hz is not None and not friction:  # with friction a joint's rows stay its own
        q = np.vstack([run.q[p[2]] for run, p in zip(runs, parts, strict=True)])
        Y, y = _in_joint_accelerations(robot, q, Y, y)
    # Weighted least squares: each joint's rows by the spread of its ordinary residual.
    theta_ols = np.linalg.lstsq(Y, y, rcond=None)[0]
    sigma = _per_joint_rms(y - Y @ theta_ols, joint, nq)
    sigma = np.maximum(sigma, 1e-12 + 1e-9 * np.sqrt(np.mean(y**2)))  # exact data: equal
    w = (np.nanmean(sigma) / sigma)[joint]  # relative: the scale is the covariance's
    X, z = Y * w[:, None], y * w
    theta = np.linalg.lstsq(X, z, rcond=None)[0]
    pi = theta[:N_PARAMS]
    constrained = pi[0] <= 0 or physical_violation(payload_from_dynamic(pi)) is not None
    if constrained:
        theta = _consistent_fit(X, z, theta)
        theta[:N_PARAMS] = _strictly_physical(theta[:N_PARAMS])
        pi = theta[:N_PARAMS]
    residual = z - X @ theta

    cov_theta = _covariance(X, residual, joint)
    payload = payload_from_dynamic(pi)
    J = _payload_jacobian(pi)
    cov = J @ cov_theta[:N_PARAMS, :N_PARAMS] @ J.T
    info_p = np.linalg.pinv(cov)
    rms = _per_joint_rms(y - Y @ theta, joint, nq)
    joint_friction = None
    if friction:  # NaN for the joints not identified
        shape = (len(TERMS), nq)
        values, stds = np.full(shape, np.nan), np.full(shape, np.nan)
        values[:, identified] = theta[N_PARAMS:].reshape(len(TERMS), -1)
        stds[:, identified] = np.sqrt(np.clip(np.diag(cov_theta)[N_PARAMS:], 0, None)).reshape(
            len(TERMS), -1
        )
        joint_friction = {}
        for name, value, std in zip(TERMS, values, stds, strict=True):
            joint_friction.update({name: value, f"{name}_std": std})
    return Estimate(
        payload=payload,
        std=np.sqrt(np.clip(np.diag(cov), 0, None)),
        covariance=cov,
        dynamic=pi,
        residual_rms=rms,
        states=states,
        consistent_by_constraint=constrained,
        poorly_excited=_directions(info_p, np.asarray(scale, dtype=float)),
        warnings=warnings,
        friction=joint_friction,
    )


def _in_joint_accelerations(robot: Robot, q: np.ndarray, Y: np.ndarray, y: np.ndarray):
    """Each state's nq rows of (Y, y) times M(q)⁻¹ of the arm with the nominal payload: what
    is left of a torque in the joints' accelerations, where sensor noise is each joint's own."""
    model = robot.model_with_payload(NOMINAL)
    data = model.createData()
    M = np.empty((len(q), robot.nq, robot.nq))
    for k, qk in enumerate(q):
        upper = pin.crba(model, data, qk)  # upper triangle
        M[k] = np.triu(upper) + np.triu(upper, 1).T
    k, nq = len(q), robot.nq
    Yw = np.linalg.solve(M, Y.reshape(k, nq, -1)).reshape(k * nq, -1)
    yw = np.linalg.solve(M, y.reshape(k, nq, 1)).reshape(-1)
    return Yw, yw


def _strictly_physical(pi: np.ndarray) -> np.ndarray:
    """π moved the least bit towards the nominal until it is a physical body: the fit over
    log-Cholesky parameters can end on the boundary of the physical set (a triangle inequality
    met exactly), which rounding then breaks. The set is convex and the nominal inside it."""
    nominal = dynamic_parameters(NOMINAL)
    for t in (0.0, *10.0 ** np.arange(-9, 1)):
        candidate = (1 - t) * pi + t * nominal
        if physical_violation(payload_from_dynamic(candidate)) is None:
            return candidate
    return nominal  # t = 1 above: not reached


def _log_cholesky_dynamic(eta) -> np.ndarray:
    return pin.LogCholeskyParameters(eta).toDynamicParameters()


def _log_cholesky_jacobian(eta) -> np.ndarray:
    return pin.LogCholeskyParameters(eta).calculateJacobian()


def _consistent_fit(X: np.ndarray, z: np.ndarray, theta_ols: np.ndarray) -> np.ndarray:
    """The least-squares θ = [π, f] with π among physical bodies, over log-Cholesky
    parameters η of π and f as it is (the friction terms, when X has their columns), by
    Levenberg-Marquardt, from two starts: the physical body nearest to the unconstrained
    estimate, and the nominal payload. The better end wins (not convex in η)."""
    pi_of, jac_of = _log_cholesky_dynamic, _log_cholesky_jacobian
    f_ols = theta_ols[N_PARAMS:]
    Xp, Xf = X[:, :N_PARAMS], X[:, N_PARAMS:]
    nominal = dynamic_parameters(NOMINAL)
    size = np.abs(nominal) + 1e-6  # π's entries differ by 1e4
    ends = []
    with np.errstate(over="ignore", invalid="ignore"):  # a trial step past exp's range: refused
        for start in (theta_ols[:N_PARAMS], nominal):
            near = least_squares(
                lambda e, s=start: (pi_of(e) - s) / size,
                np.zeros(N_PARAMS),
                jac=lambda e: jac_of(e) / size[:, None],
                method="lm",
            )
            ends.append(
                least_squares(
                    lambda t: Xp @ pi_of(t[:N_PARAMS]) + Xf @ t[N_PARAMS:] - z,
                    np.r_[near.x, f_ols],
                    jac=lambda t: np.hstack([Xp @ jac_of(t[:N_PARAMS]), Xf]),
                    method="lm",
                )
            )
    best = min(ends, key=lambda fit: fit.cost).x
    return np.r_[pi_of(best[:N_PARAMS]), best[N_PARAMS:]]
