"""A campaign's cases planned: by this process's planner (on a worker), or by the planner
service, the predicted tubes evaluated here in either case (`plan_case`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

from sens_core.control_law import Gains
from sens_core.friction import PAYLOAD, JointFriction
from sens_core.payload import UncertainPayload
from sens_core.payload_file import FrictionModel
from sens_core.robot import DEFAULT_ROBOT, Robot
from sens_core.trajectory import Trajectory, TrajectorySpec
from sens_planner.config import PlannerConfig
from sens_planner.evaluation import Evaluation
from sens_planner.excitation import excite
from sens_planner.objectives import EXPECTED
from sens_planner.planner import Planner

from .cases import Case
from .tube_check import predicted_tubes


@dataclass(frozen=True)
class PlanModel:
    """What every case of a campaign is planned for: the arm, the payload's ellipsoid (the
    paper's box by default), the uncertain set, and what the friction model takes from a
    payload file."""

    robot: str = DEFAULT_ROBOT
    payload: UncertainPayload = field(default_factory=UncertainPayload)
    uncertain: str = PAYLOAD
    friction: FrictionModel = field(default_factory=FrictionModel)
    compensate: bool = False  # the controller's law compensates the friction model's nominal

    def compensated(self) -> JointFriction | None:
        """The friction the controllers compensate: the model's nominal (the payload file's,
        else the arm's description entry), None for the paper's law."""
        if not self.compensate:
            return None
        return self.friction.nominal or Robot(self.robot).friction

    def key(self) -> tuple:
        payload, friction = self.payload, self.friction
        nominal, delta = friction.nominal, friction.coulomb_delta
        return (
            self.robot,
            payload.nominal.tobytes(),
            payload.W.tobytes(),
            self.uncertain,
            None if nominal is None else nominal.vector.tobytes(),
            None if delta is None else delta.tobytes(),
            self.compensate,
        )


_PLANNERS: dict[tuple, Planner] = {}


def case_planner(
    integral: bool, objective: str = EXPECTED, model: PlanModel | None = None
) -> Planner:
    """One planner per configuration and process (for the paper's box by default)."""
    model = model or PlanModel()
    key = (integral, objective, *model.key())
    if key not in _PLANNERS:
        # workers=0: the campaign's own workers plan the cases side by side.
        config = PlannerConfig(
            model.robot,
            Gains.paper(integral),
            model.payload,
            objective=objective,
            workers=0,
            uncertain=model.uncertain,
            friction=model.friction.nominal,
            coulomb_delta=model.friction.coulomb_delta,
            friction_compensation=model.compensate,
        )
        _PLANNERS[key] = Planner(config)
    return _PLANNERS[key]


class Solved(NamedTuple):
    """A case's plan: the trajectory and its evaluation on the 1 kHz loop, the predicted mean
    errors of INIT and of the trajectory, the solve time, and who planned it (for the log)."""

    trajectory: Trajectory
    evaluation: Evaluation
    errors: tuple[float, float]
    seconds: float
    by: str = ""


# solve(case, spec, q0, solver, model) -> Solved
Solve = Callable[[Case, TrajectorySpec, object, str, PlanModel], Solved]


def solve_here(case: Case, spec: TrajectorySpec, q0, solver: str, model: PlanModel) -> Solved:
    """The case planned by this process's planner for `model`."""
    planner = case_planner(case.integral, case.planner_objective, model)
    if case.method == "excite":
        result = excite(planner, spec, q0)
    else:
        result = planner.plan(spec, q0, case.method, solver)
    errors = (result.init_evaluation.mean_error, result.evaluation.mean_error)
    return Solved(result.trajectory, result.evaluation, errors, result.solve_seconds)


def plan_case(
    case: Case,
    spec: TrajectorySpec,
    q0,
    solver: str,
    model: PlanModel | None = None,
    solve: Solve = solve_here,
) -> tuple[Trajectory, dict, str]:
    """The case's trajectory planned for its gains and `model` (the paper's box by default)
    by `solve` (here by default), its predicted tubes (1 kHz), a summary line."""
    solved = solve(case, spec, q0, solver, model or PlanModel())
    tubes = predicted_tubes(solved.evaluation, solved.trajectory.spec)
    return solved.trajectory, tubes, _plan_line(case, *solved.errors, solved.seconds) + solved.by


def _plan_line(case: Case, init_error: float, error: float, seconds: float) -> str:
    what = {"opt": f"OPT ({case.planner_objective})", "excite": "excitation"}.get(
        case.method, "INIT"
    )
    return (
        f"  {case.name}: {what}, predicted mean error {1e3 * error:.3f} mm "
        f"(INIT {1e3 * init_error:.3f}), {seconds:.1f} s"
    )
