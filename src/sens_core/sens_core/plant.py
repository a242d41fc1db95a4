"""What every plant shares, whoever simulates or drives it (the MuJoCo sim, franky-sim, a
real arm behind libfranka): a robot state (`Reading`), a checked torque command, the wall-clock
1 ms step schedule of a simulated plant, the 1 kHz loop's timing (`LoopStats`) and the
campaign's payload draws. No ROS, no MuJoCo."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .limits import N_SAMPLES, check_integer, check_payload
from .payload import UncertainPayload, check_physical
from .robot import CONTROL_PERIOD_S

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
