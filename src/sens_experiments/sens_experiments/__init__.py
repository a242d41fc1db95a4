"""Monte Carlo campaigns, reports and figures: what the user does with the system."""

import sens_planner  # noqa: F401  (sets OPENBLAS_NUM_THREADS before numpy loads)
