"""Sensitivity-aware trajectory planning for a Panda with an uncertain payload."""

import os

# OpenBLAS' worker threads fight with Pinocchio's: with both loaded, small numpy/scipy linear
# algebra runs ~100x slower on 2 cores. It reads this once, when numpy first loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
