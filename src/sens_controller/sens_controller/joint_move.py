"""A slow, checked joint move (ROS-free): how an arm that is never reset gets back to a start.

The task-space law (6) leaves the arm's self-motion to its null-space damping, so after a
run the joints are not where the next run starts, even with the hand back at its start
(the Panda's self-motion drifts up to 0.7 rad over Traj1). A real robot cannot be reset as a
simulator is: between runs it moves in joint space, slowly, along a minimum-jerk path from
where it is to the start joints, tracked by a computed-torque joint law at the nominal
payload,

    u = ID(q, q̇, q̈_r + K (q_r - q) + D (q̇_r - q̇) + K_I ∫(q_r - q) dt, p_c) + τ_f(q̇_r),

with τ_f the joints' friction (the controller's compensated one, else the arm's description
entry) fed forward at the path's velocity; then it settles on the goal until every joint is
within `tolerance` of it. Checked before it
moves (`check_move`: the goal inside the joint limits with a margin, the path's peak speed at
most `speed`), and while it moves (a joint farther than MAX_ERROR_RAD from the path, or
faster than its limit, aborts into the hold).
"""

from __future__ import annotations

import numpy as np

# The joint law's gains (1/s², 1/s, 1/s³): critically damped at 20 rad/s, with an integral
# that takes what the friction's feed-forward leaves (its dry part holds a joint at rest).
K, D, K_I = 400.0, 40.0, 500.0
MAX_ERROR_RAD = 0.1  # |q_r - q| that aborts a move
MOVE_SPEED = 0.2  # rad/s: a move's default peak speed on any joint
SETTLE_S = 2.0  # after the path ends: time for every joint to come within the tolerance
MIN_DURATION_S = 1.0  # even a move of nothing takes this long: never a jump
LIMIT_MARGIN_RAD = 0.05  # the goal's distance from each joint limit, at least


def min_jerk(tau: float) -> tuple[float, float, float]:
    """s, ṡ, s̈ of the minimum-jerk profile 10τ³ - 15τ⁴ + 6τ⁵ at τ in [0, 1] (per unit τ)."""
    tau = min(max(tau, 0.0), 1.0)
    return (
        tau**3 * (10 - 15 * tau + 6 * tau**2),
        30 * tau**2 * (1 - tau) ** 2,
        60 * tau * (1 - tau) * (1 - 2 * tau),
    )


class JointMove:
    """A move of the joints from `start` to `goal` at most `speed` rad/s on any joint; `status`
    and `outcome` as a run's (torque_controller.Run)."""

    PEAK = 1.875  # the minimum-jerk profile's peak ṡ

    def __init__(
        self, start: np.ndarray, goal: np.ndarray, speed: float, tolerance: float, friction
    ):
        """`friction`: the JointFriction fed forward along the path."""
        self.friction = friction
        self.start, self.goal = np.array(start, dtype=float), np.array(goal, dtype=float)
        self.speed, self.tolerance = float(speed), float(tolerance)
        distance = float(np.abs(self.goal - self.start).max())
        self.duration = max(MIN_DURATION_S, self.PEAK * distance / self.speed)
        self.end_time = self.duration + SETTLE_S
        self.status = "running"
        self.t0_ns: int | None = None
        self.t = 0.0
        self.integral = np.zeros_like(self.goal)
        self.outcome = None

    @property
    def progress(self) -> float:
        return min(self.t / self.end_time, 1.0)

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q_r, q̇_r, q̈_r at t s from the start."""
        s, ds, dds = min_jerk(t / self.duration)
        delta = self.goal - self.start
        return self.start + s * delta, ds / self.duration * delta, dds / self.duration**2 * delta

    def command(
        self, q: np.ndarray, v: np.ndarray, t: float, dt: float
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """(q̈ the joint law asks for at t, its integral advanced by dt; the path's q̇_r; the
        largest |q_r - q|)."""
        q_r, v_r, a_r = self.reference(t)
        error = q_r - q
        self.integral += dt * error
        qdd = a_r + K * error + D * (v_r - v) + K_I * self.integral
        return qdd, v_r, float(np.abs(error).max())

    def finish(self, status: str, outcome) -> None:
        if self.status == "running":
            self.status, self.outcome = status, outcome


def check_move(
    start: np.ndarray,
    goal: np.ndarray,
    speed: float,
    q_min: np.ndarray,
    q_max: np.ndarray,
    v_max: np.ndarray,
) -> str | None:
    """Why a move from `start` to `goal` at `speed` must not begin, or None: a goal that is not
    finite, of the wrong size, or within LIMIT_MARGIN_RAD of a joint limit (the straight path
    between two points inside the box stays inside it); a speed not in (0, the slowest
    joint's limit / 4]."""
    goal = np.asarray(goal, dtype=float).reshape(-1)
    if goal.shape != np.shape(start) or not np.all(np.isfinite(goal)):
        return f"the goal must be {np.size(start)} finite joint positions"
    low, high = q_min + LIMIT_MARGIN_RAD, q_max - LIMIT_MARGIN_RAD
    outside = np.maximum(low - goal, goal - high)
    if outside.max() > 0:
        j = int(outside.argmax())
        return (
            f"joint {j + 1}'s goal {goal[j]:.4f} rad is not {LIMIT_MARGIN_RAD} rad inside its "
            f"limits [{q_min[j]:.4f}, {q_max[j]:.4f}]"
        )
    slowest = float(np.min(v_max)) / 4
    if not 0.0 < speed <= slowest:
        return f"the move's speed must be in (0, {slowest:.3f}] rad/s (a quarter of the limit)"
    return None
