"""How the simulator node advances time, and which payload it carries (ROS-free, testable).

* `Lockstep`: the sim publishes a state, waits for ONE torque command, applies it for exactly
  one `TIMESTEP`, publishes the next state. A state nobody answers is offered again every
  `republish_s` of wall time (a controller that starts late still gets it). Deterministic: the
  n-th accepted command drives step n, whatever the wall-clock timing.
* `Realtime`: the sim steps at 1 kHz of wall time with the latest command, held until the
  next one (zero torque before the first: the arm falls under gravity).

Time is an integer count of steps (`stamp_ns = steps * 1 ms`), so stamps are exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sens_planner.payload import UncertainPayload, check_physical

from .mujoco_model import TIMESTEP, PandaSim

STEP_NS = round(TIMESTEP * 1e9)
DEFAULT_CAMPAIGN_SIZE = 30  # runs per case in the paper; `sample` indexes draws of this many


def select_payload(
    values, sample: int = -1, seed: int = 0, n_samples: int = DEFAULT_CAMPAIGN_SIZE
) -> np.ndarray:
    """The payload to simulate: `values` when sample < 0, else draw `sample` of the campaign.

    The campaign's draws are `UncertainPayload().sample(n_samples, default_rng(seed))`; the
    index depends on n_samples (the generator fills directions for all n first). Raises
    ValueError (InvalidPayload) naming what is wrong.
    """
    if sample < 0:
        return check_physical(values)
    n = n_samples or DEFAULT_CAMPAIGN_SIZE
    if sample >= n:
        raise ValueError(f"sample index {sample} is outside the campaign's {n} draws")
    return UncertainPayload().sample(n, np.random.default_rng(seed))[sample]


def parse_command(data, n: int) -> tuple[np.ndarray | None, str | None]:
    """(tau, None) for a valid command of n finite torques (N·m), else (None, reason)."""
    tau = np.asarray(data, dtype=float).reshape(-1)
    if tau.size != n:
        return None, f"effort command with {tau.size} values ignored (expected {n})"
    if not np.all(np.isfinite(tau)):
        return None, "effort command with NaN/inf ignored"
    return tau, None


@dataclass(frozen=True)
class State:
    """What the sim publishes: stamp (ns of sim time), q (rad), v (rad/s), last torque (N·m)."""

    stamp_ns: int
    q: np.ndarray
    v: np.ndarray
    effort: np.ndarray


class SimRun:
    """The simulator with an exact step counter and the last applied torque."""

    def __init__(self, sim: PandaSim, initial_joints):
        self.sim = sim
        self.initial_joints = sim.robot.check_joints(initial_joints)
        self.reset()

    def reset(self, joints=None) -> None:
        """Back to `joints` (default the initial joints) at rest, time 0, zero torque."""
        self.sim.reset(self.initial_joints if joints is None else joints)
        self.steps = 0
        self.effort = np.zeros(self.sim.robot.nq)

    def step(self, tau: np.ndarray) -> None:
        tau = np.clip(tau, -self.sim.robot.tau_max, self.sim.robot.tau_max)
        self.sim.step(tau)
        self.effort = tau
        self.steps += 1

    def state(self) -> State:
        return State(self.steps * STEP_NS, self.sim.q, self.sim.v, self.effort.copy())


class Lockstep:
    """Publish -> one command -> one step -> publish; re-offer an unanswered state."""

    def __init__(self, run: SimRun, republish_s: float = 0.1):
        self.run = run
        self.republish_s = republish_s
        self._offered_at: float | None = None  # wall time the current state was last offered

    def offered(self, now_s: float) -> State:
        """The current state, to publish now (call after every step, reset and re-offer)."""
        self._offered_at = now_s
        return self.run.state()

    def command(self, tau: np.ndarray) -> bool:
        """Apply the command answering the current state: exactly one step; True: offer now."""
        self.run.step(tau)
        return True

    def restart(self) -> None:
        """Nothing to re-anchor: the state offered after a reset is simply the next one."""

    def reoffer_due(self, now_s: float) -> bool:
        """True when the current state has waited `republish_s` without a command."""
        return self._offered_at is None or now_s - self._offered_at >= self.republish_s


class Realtime:
    """Steps due at wall time t: the sim follows the wall clock at 1 kHz, bounded catch-up."""

    def __init__(self, run: SimRun, max_catch_up: int = 10):
        self.run = run
        self.max_catch_up = max_catch_up
        self.tau = np.zeros(run.sim.robot.nq)  # held until the next command
        self._origin_s: float | None = None
        self._origin_steps = 0

    def offered(self, now_s: float) -> State:
        return self.run.state()

    def command(self, tau: np.ndarray) -> bool:
        """Hold `tau` from the next step on; False: the state is published by `advance`."""
        self.tau = tau
        return False

    def restart(self) -> None:
        """Re-anchor the schedule (after a reset)."""
        self._origin_s = None

    def advance(self, now_s: float) -> tuple[int, int]:
        """Step as many times as wall time asks; (steps taken, steps dropped by overrun)."""
        if self._origin_s is None:
            self._origin_s, self._origin_steps = now_s, self.run.steps
        due = int((now_s - self._origin_s) / TIMESTEP) + self._origin_steps - self.run.steps
        dropped = 0
        if due > self.max_catch_up:  # far behind: do not fast-forward, re-anchor the clock
            dropped = due - self.max_catch_up
            due = self.max_catch_up
            self._origin_s, self._origin_steps = now_s, self.run.steps + due
        for _ in range(max(due, 0)):
            self.run.step(self.tau)
        return max(due, 0), dropped
