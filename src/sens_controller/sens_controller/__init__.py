"""1 kHz task-space torque controller node for a simulated or real Panda."""

import sens_planner  # noqa: F401  (sets OPENBLAS_NUM_THREADS before numpy loads)
