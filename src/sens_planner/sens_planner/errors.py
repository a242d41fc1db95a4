"""The planner's error type."""


class PlanningError(ValueError):
    """A request the planner cannot satisfy (unreachable, infeasible limits, ...)."""
