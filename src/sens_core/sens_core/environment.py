"""The environment of the processes sensplan runs, in one place.

* `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`, always: DDS discovery and data stay on loopback
  (a real arm is reached through libfranka, never through DDS). rcl reads it when a context
  is initialised, so the clients call `dds_on_loopback()` right before `rclpy.init`.
* `OPENBLAS_NUM_THREADS=1`, a default: OpenBLAS' threads compete with Pinocchio's on small
  matrices. OpenBLAS reads it once, when numpy loads, so it is set for the processes the
  project starts (`child_env`, the Makefile) and by `sens_planner`'s import.

Processes started from here get both with `child_env()`; the Makefile exports the same.
"""

from __future__ import annotations

import os

LOOPBACK = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
DEFAULTS = {"OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def dds_on_loopback() -> None:
    """This process's DDS stays on loopback (call before rclpy.init)."""
    os.environ.update(LOOPBACK)


def child_env(environ=os.environ) -> dict:
    """The environment of a process started from here: `environ` with the rules above."""
    return {**DEFAULTS, **environ, **LOOPBACK}
