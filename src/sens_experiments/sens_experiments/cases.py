"""The campaign's cases: INIT or OPT, with or without integral action, extra time after t_f,
OPT's objective; each run's `sensplan` metadata record."""

from __future__ import annotations

from dataclasses import dataclass, replace

from sens_core.trajectory import Trajectory
from sens_planner.objectives import EXPECTED, WORST_CASE
from sens_ros.recording import run_metadata


@dataclass(frozen=True)
class Case:
    name: str
    method: str  # "init" | "opt" | "excite" (an excitation for identification)
    integral: bool
    extra_time: float = 0.0  # s tracked after t_f
    # OPT's objective; None: the campaign's --objective (default expected)
    objective: str | None = None

    @property
    def planner_objective(self) -> str:
        """The objective its planner is configured with (INIT's, which optimises nothing:
        the default)."""
        return self.objective or EXPECTED

    def metadata(self, traj: Trajectory, payload, sample: int, seed: int, **extra) -> dict:
        """The `sensplan` record of one run of this case."""
        return run_metadata(
            self.name,
            traj.spec.target,
            traj.spec.tbar,
            payload,
            sample,
            seed,
            traj.robot,
            method=self.method,
            integral=self.integral,
            extra_time=self.extra_time,
            **({"objective": self.objective} if self.method == "opt" else {}),
            **extra,
        )


# `opt*`: OPT with the campaign's objective (--objective, default expected); `opt_wc*`: OPT
# with the paper's worst case (14), as the paper planned.
CASES = {
    c.name: c
    for c in [
        Case("init", "init", False),
        Case("opt_wc", "opt", False, objective=WORST_CASE),
        Case("opt", "opt", False),
        Case("init_i", "init", True),
        Case("opt_wc_i", "opt", True, objective=WORST_CASE),
        Case("opt_i", "opt", True),
        Case("init_i_5s", "init", True, 5.0),
        Case("opt_wc_i_5s", "opt", True, 5.0, objective=WORST_CASE),
        Case("opt_i_5s", "opt", True, 5.0),
        # the payload's excitation (sens-plan --excite): runs to identify the box from
        Case("excite", "excite", False),
    ]
}
PLANNED_HERE = ("excite",)  # methods the planner service does not offer


DEFAULT_CASES = ("init", "opt_wc", "opt", "init_i", "opt_wc_i", "opt_i")


def resolve_cases(names: list[str], objective: str = EXPECTED) -> list[Case]:
    """The named cases, OPT's objective filled in where the case leaves it to the campaign."""
    cases = [CASES[name] for name in names]
    return [
        replace(c, objective=objective) if c.method == "opt" and c.objective is None else c
        for c in cases
    ]
