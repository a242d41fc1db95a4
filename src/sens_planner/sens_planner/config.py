"""What a plan is asked with: the planner's configuration, its solvers, and the progress it
reports."""

from __future__ import annotations

import reprlib
from dataclasses import dataclass, field

import nlopt
import numpy as np

from sens_core.control_law import Gains
from sens_core.friction import PAYLOAD, JointFriction
from sens_core.payload import UncertainPayload
from sens_core.robot import DEFAULT_ROBOT

from .errors import PlanningError
from .objectives import EXPECTED

SOLVERS = {
    "gradient": nlopt.LD_SLSQP,
    "mma": nlopt.LD_MMA,
    "ccsaq": nlopt.LD_CCSAQ,
    "cobyla": nlopt.LN_COBYLA,
}


def nlopt_algorithm(solver: str) -> int:
    """The nlopt algorithm of a solver name, or PlanningError."""
    if solver not in SOLVERS:
        raise PlanningError(
            f"unknown solver {reprlib.repr(solver)}; choose from {', '.join(SOLVERS)}"
        )
    return SOLVERS[solver]


@dataclass(frozen=True)
class Progress:
    iteration: int
    cost: float  # objective at t̄ relative to INIT's
    worst_constraint: float  # smooth max of the normalized constraints (<= 0: feasible)
    elapsed: float
    stage: str = "opt"  # "search": screening final postures; "opt": local OPT


@dataclass(frozen=True)
class PlannerConfig:
    robot: str = DEFAULT_ROBOT  # the arm (robot.py)
    gains: Gains = field(default_factory=Gains.paper)
    payload: UncertainPayload = field(default_factory=UncertainPayload)
    plan_dt: float = 5e-3
    objective: str = EXPECTED
    velocity_time_scale: float = 3.0  # s: τ of the expected objective at t_w (docs/planning.md)
    solver: str = "gradient"
    max_iterations: int = 20  # per local OPT; WAYPOINT_ITERATIONS times that at t_w
    time_budget: float = 60.0  # s
    ftol_rel: float = 1e-5  # stop when an iteration improves the norm by less than this
    ks_rho: float = 200.0
    joint_margin: float = 0.05  # rad kept from each joint limit
    # Fraction of each joint's speed limit OPT keeps free on the nominal run (its constraint;
    # with 10 % kept, 1 of 30 Traj1 runs aborted at 2.18 of 2.175 rad/s; with 20 %, none).
    # Not a guarantee: an OPT result is also run at the payloads its first-order speed tubes
    # say are worst (`perturbed_speed_peak`) and dropped when a joint leaves its limit there.
    speed_margin: float = 0.20
    # OPT's snap cost (17) may grow to this many times its start's: without a bound the
    # optimizer buys sensitivity with high-frequency references (snap x1000) that the 5 ms
    # planning loop does not resolve and a real arm would not follow.
    max_snap_ratio: float = 25.0
    # Global search: final orientations screened (quasi-random, up to max_rotation rad from
    # the start's), re-ranked on the sensitivity rollout, local OPT starts (INIT among them
    # when it ranks), and the worker processes that run them (0: in this process).
    search_orientations: int = 256
    search_rollouts: int = 12
    search_starts: int = 2
    max_rotation: float = 1.6
    workers: int = 2
    uncertain: str = PAYLOAD  # UNCERTAIN_SETS: the payload, or the payload and the friction
    # the friction model's nominal (an identification's); None: the arm's description entry
    friction: JointFriction | None = None
    # each joint's Coulomb half-width in θ's ellipsoid (an identification's, N·m); None: the
    # description's `coulomb_delta`
    coulomb_delta: np.ndarray | None = None
    # the controller's law compensates the friction model's nominal τ_f(q̇) (the plan's loop too)
    friction_compensation: bool = False
