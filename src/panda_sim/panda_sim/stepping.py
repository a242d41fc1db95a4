"""How the simulator node advances time, and which payload it carries (ROS-free, testable).

* `Lockstep`: the sim publishes a state, waits for ONE torque command stamped with that
  state's stamp (`messages.effort_command`), applies it for exactly one control period,
  publishes the next state. Commands for any other state (earlier ones, from before a reset,
  unstamped noise) are ignored. A state nobody answers is offered again every `republish_s` of wall
  time (a controller that starts late, or whose command was lost, answers it again).
  Deterministic: the n-th step is driven by the command for state n, whatever else arrives.
* `Realtime`: the sim steps at 1 kHz of wall time with the latest command, held until the
  next one (zero torque before the first: the arm falls under gravity).

Time is an integer count of steps (`stamp_ns = steps * 1 ms`), so stamps are exact.
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import numpy as np

from sens_core.limits import N_SAMPLES, check_integer, check_payload
from sens_core.payload import UncertainPayload, check_physical
from sens_core.robot import CONTROL_PERIOD_NS, CONTROL_PERIOD_S

from .mujoco_model import PandaSim

DEFAULT_CAMPAIGN_SIZE = 30  # runs per case in the paper; `sample` indexes draws of this many


def select_payload(
    values, sample: int = -1, seed: int = 0, n_samples: int = DEFAULT_CAMPAIGN_SIZE
) -> np.ndarray:
    """The payload to simulate: `values` when sample < 0, else draw `sample` of the campaign.

    The campaign's draws are `UncertainPayload().sample(n_samples, default_rng(seed))`; the
    index depends on n_samples (the generator fills directions for all n first). Raises
    ValueError (InvalidInput, InvalidPayload) naming what is wrong; n_samples is bounded
    (limits.N_SAMPLES) before anything is drawn.
    """
    if sample < 0:
        return check_physical(check_payload(values)[0])
    n = check_integer("n_samples", n_samples or DEFAULT_CAMPAIGN_SIZE, N_SAMPLES)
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


class Reading(NamedTuple):
    """One robot state: q (rad), dq (rad/s), joint torques (N·m: measured on a robot, the
    last applied in the sim), stamp (ns of the plant's time)."""

    q: np.ndarray
    dq: np.ndarray
    tau_measured: np.ndarray
    stamp_ns: int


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

    def state(self) -> Reading:
        return Reading(self.sim.q, self.sim.v, self.effort.copy(), self.steps * CONTROL_PERIOD_NS)


class Lockstep:
    """Publish -> one command -> one step -> publish; re-offer an unanswered state."""

    def __init__(self, run: SimRun, republish_s: float = 0.1):
        self.run = run
        self.republish_s = republish_s
        self._offered_at: float | None = None  # wall time the current state was last offered
        self.ignored = 0  # commands not for the current state

    def offered(self, now_s: float) -> Reading:
        """The current state, to publish now (call after every step, reset and re-offer)."""
        self._offered_at = now_s
        return self.run.state()

    def command(self, tau: np.ndarray, stamp_ns: int | None) -> bool:
        """Apply a command answering the current state (stamp_ns its stamp): exactly one
        step, True: offer now. Any other command (unstamped, for an earlier state, for a
        state before a reset, noise) is ignored: False."""
        if stamp_ns != self.run.steps * CONTROL_PERIOD_NS:
            self.ignored += 1
            return False
        self.run.step(tau)
        return True

    def restart(self) -> None:
        """Nothing to re-anchor: the state offered after a reset is simply the next one."""

    def reoffer_due(self, now_s: float) -> bool:
        """True when the current state has waited `republish_s` without a command."""
        return self._offered_at is None or now_s - self._offered_at >= self.republish_s


class LockstepPlant:
    """The lockstep sim as the hardware of the process that runs the law (controller_node
    `hardware:=sim`, as mujoco_ros2_control hosts MuJoCo in the controller manager): read
    the state, command it, one step; no wall clock and no middleware between the two.

    The interface is that of `sens_bridge.franka_bridge.TorqueBridge` for `HardwareLoop`.
    Services (payload, reset) change the sim from another thread under `lock`; a command
    steps only the state it was computed for, so one read before a reset never steps the
    reset sim (the Lockstep rule: a command answers one state).
    """

    realtime = False  # steps as fast as it is commanded
    controlling = True  # every step is under the law (its timing counts)

    def __init__(self, run: SimRun):
        self.run, self.lock = run, threading.Lock()
        self._generation = 0  # resets so far
        self._read: tuple[int, int] | None = None  # (generation, stamp) of the last read

    def read(self) -> Reading:
        with self.lock:
            state = self.run.state()
            self._read = (self._generation, state.stamp_ns)
        return state

    def command(self, data, now_s: float) -> str | None:
        """One step with the torque for the state read last; the reason when none is taken."""
        tau, reason = parse_command(data, self.run.sim.robot.nq)
        if tau is None:
            return reason
        with self.lock:
            if self._read != (self._generation, self.run.steps * CONTROL_PERIOD_NS):
                return "command ignored: not for the sim's current state (answered, or reset)"
            self.run.step(tau)
        return None

    def reset(self, joints=None) -> None:
        """SimRun.reset under the lock; a command for a state before it steps nothing."""
        with self.lock:
            self.run.reset(joints)
            self._generation += 1

    def check(self, now_s: float) -> None:
        """No watchdog: the sim waits for its command."""

    def stop(self) -> None:
        """Nothing to stop: without commands the sim stands still."""


class StepSchedule:
    """The 1 ms steps a simulated plant owes the wall clock: counted from an anchor (the
    first look at the clock after a restart); more than `max_catch_up` behind, it takes that
    many and re-anchors rather than fast-forward."""

    def __init__(self, max_catch_up: int = 10):
        self.max_catch_up = max_catch_up
        self._origin: tuple[float, int] | None = None  # (wall s, steps) counted from

    def restart(self) -> None:
        """Anchor at the next look at the clock."""
        self._origin = None

    def start(self, now_s: float, steps: int) -> None:
        """Anchor now: step `steps` + 1 is due a period after `now_s`."""
        self._origin = (now_s, steps)

    def _anchored(self, now_s: float, steps: int) -> tuple[float, int]:
        if self._origin is None:
            self._origin = (now_s, steps)
        return self._origin

    def next_due_s(self, now_s: float, steps: int) -> float:
        """Wall time step `steps` + 1 is due."""
        origin_s, origin_steps = self._anchored(now_s, steps)
        return origin_s + (steps + 1 - origin_steps) * CONTROL_PERIOD_S

    def due(self, now_s: float, steps: int) -> tuple[int, int]:
        """(steps to take now, steps dropped by an overrun), `steps` taken so far."""
        origin_s, origin_steps = self._anchored(now_s, steps)
        elapsed = (now_s - origin_s) / CONTROL_PERIOD_S + 1e-9  # exactly on a deadline: due
        due = int(elapsed) + origin_steps - steps
        if due <= self.max_catch_up:
            return max(due, 0), 0
        self._origin = (now_s, steps + self.max_catch_up)
        return self.max_catch_up, due - self.max_catch_up


class Realtime:
    """Steps due at wall time t: the sim follows the wall clock at 1 kHz, bounded catch-up."""

    def __init__(self, run: SimRun, max_catch_up: int = 10):
        self.run = run
        self.schedule = StepSchedule(max_catch_up)
        self.tau = np.zeros(run.sim.robot.nq)  # held until the next command
        self.fresh = False  # a command came since the last step

    def offered(self, now_s: float) -> Reading:
        return self.run.state()

    def command(self, tau: np.ndarray, stamp_ns: int | None = None) -> bool:
        """Hold `tau` from the next step on (whatever state it answers: the latest command
        is the one held); False: the state is published by `advance`."""
        self.tau, self.fresh = tau, True
        return False

    def restart(self) -> None:
        """Re-anchor the schedule (after a reset)."""
        self.schedule.restart()

    def next_due_s(self, now_s: float) -> float:
        """Wall time the next step is due."""
        return self.schedule.next_due_s(now_s, self.run.steps)

    def advance(self, now_s: float) -> tuple[int, int, bool]:
        """Step as many times as wall time asks; (steps taken, steps dropped by overrun,
        whether a command came since the previous steps)."""
        due, dropped = self.schedule.due(now_s, self.run.steps)
        fresh = self.fresh
        for _ in range(due):
            self.run.step(self.tau)
            self.fresh = False
        return due, dropped, fresh


class LoopStats:
    """Wall-clock timing of the sim's loop since the last reset, cheap enough for 1 kHz.

    `stepped(now_s, steps, fresh)` after each published step (`steps` > 1: a real-time
    catch-up; `fresh` False: the torque was the previous step's, no new command came).
    Periods between published steps go into a histogram of 10 µs bins (up to 50 ms; the
    maximum is kept exactly). Late: a period over LATE_PERIODS control periods, or a step
    taken in a catch-up. Re-offers: lockstep states offered again, within a run of steps, because no
    command answered them within the re-offer period.
    """

    BIN_S = 1e-5
    BINS = 5000
    LATE_PERIODS = 1.5

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.histogram = np.zeros(self.BINS + 1, dtype=np.int64)
        self.answers = np.zeros(self.BINS + 1, dtype=np.int64)  # state read to torque sent
        self.max_answer_s = 0.0
        self.steps = self.late = self.held = self.reoffers = self._pending_reoffers = 0
        self.max_period_s = 0.0
        self._first_s: float | None = None
        self._last_s: float | None = None

    def stepped(self, now_s: float, steps: int = 1, fresh: bool = True) -> None:
        if self._last_s is None:
            self._first_s = now_s
        else:
            period = now_s - self._last_s
            self.histogram[min(int(period / self.BIN_S), self.BINS)] += 1
            self.max_period_s = max(self.max_period_s, period)
            self.late += period > self.LATE_PERIODS * CONTROL_PERIOD_S
        self._last_s = now_s
        self.reoffers += self._pending_reoffers
        self._pending_reoffers = 0
        self.steps += steps
        self.late += steps - 1
        self.held += steps - (1 if fresh else 0)

    def reoffered(self) -> None:
        """A state offered again. It counts once the loop goes on after it: before the first
        step or after the last one the sim is waiting for a run, not missing a command."""
        self._pending_reoffers += self._last_s is not None

    def answered(self, seconds: float) -> None:
        """How long a state took from its read to its torque's write (a loop that owns both)."""
        self.answers[min(int(seconds / self.BIN_S), self.BINS)] += 1
        self.max_answer_s = max(self.max_answer_s, seconds)

    def percentile_ms(self, q: float, histogram=None) -> float:
        """Upper edge of the bin holding the q-th percentile of the periods (or of another
        histogram of these bins), ms."""
        histogram = self.histogram if histogram is None else histogram
        total = histogram.sum()
        if total == 0:
            return float("nan")
        k = int(np.searchsorted(np.cumsum(histogram), q / 100 * total))
        return (k + 1) * self.BIN_S * 1e3

    def summary(self) -> dict[str, float]:
        wall = (self._last_s - self._first_s) if self._first_s is not None else 0.0
        return {
            "steps": self.steps,
            "wall_s": wall,
            "rate_hz": (self.steps - 1) / wall if wall > 0 else 0.0,
            "period_p50_ms": self.percentile_ms(50),
            "period_p99_ms": self.percentile_ms(99),
            "period_max_ms": self.max_period_s * 1e3,
            "late_steps": self.late,
            "held_steps": self.held,
            "reoffers": self.reoffers,
            **(
                {
                    "answer_p99_ms": self.percentile_ms(99, self.answers),
                    "answer_max_ms": self.max_answer_s * 1e3,
                }
                if self.answers.any()
                else {}
            ),
        }
