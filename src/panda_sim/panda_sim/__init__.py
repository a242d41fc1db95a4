"""MuJoCo simulation of the Panda with an uncertain payload (ROS-free core)."""

import sens_planner  # noqa: F401  (sets OPENBLAS_NUM_THREADS before numpy loads)
