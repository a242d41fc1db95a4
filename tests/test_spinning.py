"""The spin loop of the 1 kHz nodes: deadlines kept, events taken at least once per deadline."""

from __future__ import annotations

import itertools
import time

import pytest

from sens_ros import spinning


class FakeExecutor:
    def __init__(self):
        self.spins: list[tuple[float, float]] = []  # (time of the call, timeout)

    def spin_once(self, timeout_sec: float) -> None:
        self.spins.append((time.monotonic(), timeout_sec))
        time.sleep(timeout_sec)


class PacedNode:
    def __init__(self, period: float, n: int, work: float, stop: list):
        self.period, self.n, self.work, self.stop = period, n, work, stop
        self.origin = time.monotonic()
        self.ticks: list[float] = []

    def next_deadline(self) -> float:
        return self.origin + (len(self.ticks) + 1) * self.period

    def on_deadline(self) -> None:
        self.ticks.append(time.monotonic())
        busy_until = time.monotonic() + self.work
        while time.monotonic() < busy_until:  # the step's work
            pass
        if len(self.ticks) == self.n:
            self.stop.append(True)


def spins_between(executor: FakeExecutor, ticks: list[float]) -> list[int]:
    return [sum(a < s < b for s, _ in executor.spins) for a, b in itertools.pairwise(ticks)]


@pytest.fixture(autouse=True)
def ros_ok(monkeypatch):
    monkeypatch.setattr(spinning.rclpy, "ok", lambda: True)


def test_deadlines_are_kept_and_events_taken_between():
    stop: list = []
    node, executor = PacedNode(0.005, 40, 0.0005, stop), FakeExecutor()
    spinning._spin(executor, node, stop)
    for k, t in enumerate(node.ticks, start=1):
        assert t >= node.origin + k * node.period  # never early (how late: the loop bench)
    assert min(spins_between(executor, node.ticks)) >= 1
    # waits end POLL_BEFORE_DEADLINE_S before the deadline: the rest is polled
    assert max(timeout for _, timeout in executor.spins) <= node.period


def test_a_node_that_falls_behind_still_takes_its_events():
    stop: list = []
    node, executor = PacedNode(0.001, 20, 0.002, stop), FakeExecutor()  # work > period
    spinning._spin(executor, node, stop)
    assert min(spins_between(executor, node.ticks)) >= 1 and len(node.ticks) == 20


def test_a_node_without_deadlines_just_waits_for_events():
    stop: list = []

    class Executor(FakeExecutor):
        def spin_once(self, timeout_sec):
            self.spins.append((time.monotonic(), timeout_sec))
            if len(self.spins) == 5:
                stop.append(True)

    executor = Executor()
    spinning._spin(executor, object(), stop)
    assert [t for _, t in executor.spins] == [0.05] * 5
