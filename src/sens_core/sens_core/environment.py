"""The environment of the processes sensplan runs, in one place. Nothing here runs at import:
every entry point's `main()` calls `configure()` first thing, the processes started from
here get `child_env()`, and the Makefile exports the same.

* `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`, always: DDS discovery and data stay on loopback
  (a real arm is reached through libfranka, never through DDS). rcl reads it when a context
  is initialised: `configure()` sets it, and so does `dds_on_loopback()` right before an
  `rclpy.init` of code that may run outside an entry point.
* BLAS on one thread, by default. OpenBLAS starts a thread per core, and on 2 cores those
  compete with the planner's worker processes, the campaign's and the other nodes. Measured
  here (2 cores, load 2.5-4.5 from other jobs; numpy's and SciPy's OpenBLAS; 4-5 runs
  each, 2 threads vs 1): Traj1 INIT+OPT took 13.6-37.6 s (median 22) vs 13.1-20.3 s
  (median 18.6), a 400x400 matmul 0.04-0.53 s vs 0.07-0.12 s; small linear algebra
  (10x10 eigh and solve) and the 1 kHz rollout (compiled C, no BLAS) did not change
  (0.04-0.11 s either way). Up to 2x on a busy machine, so the limit stays. numpy has
  loaded OpenBLAS by the time `main()` runs, so `configure()` limits the loaded BLAS
  libraries with threadpoolctl, and sets
  `OPENBLAS_NUM_THREADS=1` (unless set) for the processes this one spawns.
* Batch work yields to real-time loops: planning (`sens-plan`, and the planner node when
  sens-bringup starts it beside a robot) and compiling (`sens-compile`) run at nice
  BATCH_NICE (`batch()`), so on a PC that also holds an arm at 1 kHz they take the cores the
  loop leaves. Not the planner node otherwise: beside two CPU hogs at nice 0 a niced node
  took over 30 s to offer its service (its tests waited 20-30 s). Alone on the
  machine they run as fast as before. Measured against franky-sim on 2 cores, the arm held
  30 s while `sens-plan` planned an OPT beside it: the loop's p99 period 6.4 ms at nice 0,
  3.8 ms at nice 10 (docs/real-robot.md has the rest).
* `set_realtime_priority` puts a process's threads under SCHED_FIFO, where permitted.
"""

from __future__ import annotations

import os
import threading

LOOPBACK = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
DEFAULTS = {"OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
BATCH_NICE = 10


def configure() -> None:
    """This process's environment (DDS on loopback, BLAS threads), first thing in a `main()`."""
    from threadpoolctl import threadpool_limits

    dds_on_loopback()
    threads = os.environ.setdefault("OPENBLAS_NUM_THREADS", DEFAULTS["OPENBLAS_NUM_THREADS"])
    if threads.isdigit() and int(threads) > 0:
        threadpool_limits(int(threads), user_api="blas")  # the BLAS libraries loaded so far


def dds_on_loopback() -> None:
    """This process's DDS stays on loopback (call before rclpy.init)."""
    os.environ.update(LOOPBACK)


def child_env(environ=os.environ) -> dict:
    """The environment of a process started from here: `environ` with the rules above."""
    return {**DEFAULTS, **environ, **LOOPBACK}


def batch() -> None:
    """This process (and those it starts) at nice BATCH_NICE at least: batch work."""
    current = os.nice(0)
    if current < BATCH_NICE:
        os.nice(BATCH_NICE - current)


def set_realtime_priority(priority: int, what: str = "priority") -> str | None:
    """SCHED_FIFO at `priority` for every Python thread of this process (threads they start
    later inherit it), like ros2_control's real-time threads; why not, or None when done.

    Python's threads only: they share the GIL, so they must share the priority. The
    middleware's own threads (DDS discovery, transports) stay at normal priority: under
    SCHED_FIFO, a burst of discovery (processes joining the domain) took the cores from a
    simulator standing in for the robot, which then sent no state for 100 ms."""
    if not 1 <= priority <= 99:
        return f"{what} must be 1..99, got {priority}"
    try:
        for thread in threading.enumerate():
            os.sched_setscheduler(thread.native_id, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as err:
        return f"no real-time scheduling ({err}); running with normal priority"
    return None
