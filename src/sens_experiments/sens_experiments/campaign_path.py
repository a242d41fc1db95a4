"""The interface of a campaign path, where a campaign's cases are planned and its runs go
(`CampaignPath`), and what every path's runs take (`RunBatch`).

The paths: `pool_campaign.PoolPath` (in process, or on Ray), `ros_campaign.LockstepPath`
(through the nodes on the lockstep sim) and `fr3_campaign.FrankySimPath` (through them on
franky-sim); `campaign.PATHS` names them. This module imports none of them, nor the campaign,
so that each can import it (no import cycle).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from sens_core.trajectory import Trajectory, TrajectorySpec

from .cases import Case
from .config import CampaignConfig
from .errors import RunFailed
from .planning import PlanModel
from .runs import RunResult

Key = tuple[int, str]  # (target, case name)
Job = tuple[int, Case, int]  # (target, case, sample)


@dataclass(frozen=True)
class RunBatch:
    """What the runs of a campaign take, per job."""

    plans: dict[Key, tuple[Trajectory, dict]]  # the trajectory and its predicted tubes
    markers: dict[Key, object]  # the plan's markers for the bags
    samples: np.ndarray  # each sample's payload
    bags: dict[tuple[int, str, int], object]  # each run's bag, or None
    seed: int

    def arguments(self, job: Job) -> tuple:
        """(case, trajectory, sample, payload, bag, seed, markers) of a job's run; markers
        only for a bag (pickled to a worker for nothing otherwise)."""
        u, c, i = job
        bag = self.bags[u, c.name, i]
        markers = self.markers[u, c.name] if bag else None
        return c, self.plans[u, c.name][0], i, self.samples[i], bag, self.seed, markers


class CampaignPath(ABC):
    """Where a campaign's cases are planned and its runs go. A context manager: what it holds
    while the campaign runs (workers, nodes) is started on entry and stopped on exit."""

    name: ClassVar[str]  # the summary's `path`
    # the runs carry payloads drawn in the ellipsoid (False: the box in a robot's hand)
    draws_payloads: ClassVar[bool] = True

    def __init__(self, config: CampaignConfig, model: PlanModel, log=print):
        self.config, self.model, self.log = config, model, log
        self.resources = ExitStack()

    def __enter__(self) -> CampaignPath:
        with ExitStack() as resources:  # closed again if opening fails
            self.open(resources)
            self.resources = resources.pop_all()
        return self

    def __exit__(self, *exc) -> bool | None:
        return self.resources.__exit__(*exc)

    @abstractmethod
    def open(self, resources: ExitStack) -> None:
        """Start what the path holds, each put on `resources` to be stopped."""

    @property
    @abstractmethod
    def where(self) -> str:
        """Where the cases are planned, for the log."""

    @abstractmethod
    def plan(
        self, keys: list[tuple[int, Case]], specs: list[TrajectorySpec], q0
    ) -> Iterator[tuple[Key, tuple[Trajectory, dict, str]]]:
        """Each (target, case)'s trajectory, predicted tubes and summary line, in `keys`' order;
        `specs[target]` is its target's spec, `q0` the start joints."""

    @abstractmethod
    def running(self, n_jobs: int) -> str:
        """The log line that the runs start."""

    @abstractmethod
    def runs(self, jobs: list[Job], batch: RunBatch) -> Iterator[tuple[Job, RunResult | RunFailed]]:
        """The runs as they finish: (job, its RunResult or RunFailed)."""

    @abstractmethod
    def cancel(self) -> None:
        """On Ctrl-C: drop the runs not started yet."""

    @property
    def plant_friction(self) -> bool:
        """Whether the plant's joints have friction (the summary's)."""
        return self.config.plant_friction

    def plant_with(self) -> str:
        """' with ...' what the MuJoCo plant has of the arm's joint friction and sensors, for the
        log."""
        config = self.config
        plant = [("joint friction", config.plant_friction), ("sensor noise", config.sensor_noise)]
        what = " and ".join(name for name, on in plant if on)
        return f" with {what}" if what else ""


def outcome(run: Callable[[], RunResult]) -> RunResult | RunFailed:
    """`run()`'s result, or the RunFailed it raised."""
    try:
        return run()
    except RunFailed as err:
        return err
