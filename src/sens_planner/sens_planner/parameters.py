"""planner_node's parameters (`sens_core.parameters`): the planner's configuration, and what
a request that leaves a field empty (duration, solver, ...) is planned with. sens-plan's
options of the same names are these."""

from __future__ import annotations

from sens_core.control_law import NULL_SPACE_DAMPING
from sens_core.friction import UNCERTAIN_SETS
from sens_core.limits import DEGREE, DURATION_S, MAX_ITERATIONS, SEGMENTS, TIME_BUDGET_S, WORKERS
from sens_core.parameters import ROBOT, Parameter, Schema, above, at_least
from sens_core.trajectory import TrajectorySpec

from .config import SOLVERS, PlannerConfig
from .objectives import OBJECTIVES


def _planner() -> list[Parameter]:
    spec, config = TrajectorySpec, PlannerConfig
    return [
        ROBOT,
        Parameter("duration", spec.duration, "t_f, the trajectory's duration", allowed=DURATION_S),
        Parameter(
            "segments", spec.segments, "Bezier segments per task coordinate", allowed=SEGMENTS
        ),
        Parameter("degree", spec.degree, "Bezier degree", allowed=DEGREE),
        Parameter(
            "solver",
            config.solver,
            "OPT's solver (gradient: SLSQP)",
            choices=tuple(SOLVERS),
        ),
        Parameter(
            "objective",
            config.objective,
            "OPT minimises the expected (mean) error at t_bar, or the paper's worst case (14)",
            choices=OBJECTIVES,
        ),
        Parameter(
            "uncertain",
            config.uncertain,
            "robust to the payload (the paper), or to the payload and each joint's Coulomb "
            "friction, with the arm's friction in the model (docs/planning.md)",
            choices=UNCERTAIN_SETS,
        ),
        Parameter(
            "friction_compensation",
            config.friction_compensation,
            "plan for a controller whose law compensates the friction model's nominal friction "
            "(the payload file's friction:, else the arm's description entry)",
            read_only=True,
        ),
        Parameter(
            "workers",
            config.workers,
            "processes for OPT's local searches (0: in the planner's own process)",
            allowed=WORKERS,
        ),
        Parameter(
            "time_budget",
            config.time_budget,
            "wall time of an OPT solve",
            allowed=TIME_BUDGET_S,
        ),
        Parameter(
            "max_iterations",
            config.max_iterations,
            "cost evaluations per local search of OPT (more for a t_w trajectory)",
            allowed=MAX_ITERATIONS,
        ),
        Parameter(
            "plan_dt",
            config.plan_dt,
            "step of OPT's rollouts (reports are evaluated at 1 kHz)",
            allowed=above(0.0, "s"),
        ),
        Parameter(
            "k_d",
            NULL_SPACE_DAMPING,
            "null-space damping of the planner's closed loop (the controller's k_d)",
            allowed=at_least(0.0, "1/s"),
        ),
        Parameter(
            "payload_file",
            "",
            "payload file (YAML, sens-identify --out) of the requests that name no payload; "
            '"": the paper\'s box',
            read_only=True,
        ),
    ]


PLANNER = Schema("sens_planner", _planner)
