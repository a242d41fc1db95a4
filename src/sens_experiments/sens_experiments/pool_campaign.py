"""The campaign in process: the cases planned side by side and every run simulated (MuJoCo and
the controller core, `runs.simulate_run`) on local worker processes, or on a Ray cluster."""

from __future__ import annotations

from concurrent.futures import as_completed
from contextlib import ExitStack

from .campaign_path import CampaignPath, RunBatch, outcome
from .config import IN_PROCESS
from .planning import plan_case
from .pools import open_pool
from .runs import simulate_run


class PoolPath(CampaignPath):
    """Plans and runs on a pool (`pools.open_pool`: local workers, or Ray with `config.ray`)."""

    name = IN_PROCESS

    def open(self, resources: ExitStack) -> None:
        self.pool = resources.enter_context(open_pool(self.config.workers, self.config.ray))

    @property
    def where(self) -> str:
        config = self.config
        return f"on Ray ({config.ray})" if config.ray else f"on {config.workers} workers"

    def plan(self, keys, specs, q0):
        job = (q0, self.config.solver, self.model)
        futures = {(u, c.name): self.pool.submit(plan_case, c, specs[u], *job) for u, c in keys}
        return ((key, future.result()) for key, future in futures.items())

    def running(self, n_jobs: int) -> str:
        return f"running {n_jobs} simulations{self.plant_with()} {self.where} ..."

    def runs(self, jobs, batch: RunBatch):
        compensated = self.model.compensated()  # what the controllers' law compensates
        compensated = None if compensated is None else tuple(compensated.vector)
        plant = (self.config.plant_friction, self.config.sensor_noise, compensated)
        futures = {}
        for job in jobs:
            u, c, _ = job
            nominal = batch.plans[u, c.name][1]["p_nominal"]  # the p_c it was planned for
            run = (*batch.arguments(job), nominal, *plant)
            futures[self.pool.submit(simulate_run, *run)] = job
        for future in as_completed(futures):
            yield futures[future], outcome(future.result)

    def cancel(self) -> None:
        self.pool.cancel()
