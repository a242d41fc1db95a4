"""`sens-compile`: build the compiled C code of every arm (or those named) before it is needed.

The planner, the controller and the campaigns compile their CasADi pieces to C the first
time they need them on a machine (up to a minute of gcc per arm) and then load them from
the cache (`sens_core.compiled`). Compiling here first, two pieces at a time, keeps that out
of the first plan, the first goal and every process that owns a 1 kHz loop. `make test` and
`make demo` run it; a second run finds everything cached and takes a few seconds.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor

from .building import compile_loops
from .closed_loop import ClosedLoop
from .compiled import cache_dir
from .dynamics import Dynamics
from .environment import batch, configure
from .friction import PAYLOAD, UNCERTAIN_SETS
from .robot import Robot, robot_names


def compile_arms(
    names: list[str], threads: int = 2, uncertain: tuple = (PAYLOAD,), compensate: bool = False
) -> None:
    """Every compiled piece of these arms' closed loops (planner, controller, campaigns),
    for each uncertain set (the friction model's pieces are others), and with `compensate`
    also for a law that compensates the friction (others again). One process per arm:
    building a piece's CasADi graph holds a process-wide lock (compiled.CASADI_LOCK), so the
    arms' graphs are built side by side only in processes of their own (the warm check of
    both arms: 7.5 s in one process, measured)."""
    if len(names) == 1:
        dynamics = Dynamics(Robot(names[0]))
        laws = (False, True) if compensate else (False,)
        loops = [
            ClosedLoop.for_uncertain(dynamics, u, compensate=c) for u in uncertain for c in laws
        ]
        compile_loops(loops, threads)
        return
    spawn = multiprocessing.get_context("spawn")  # no fork of a process with threads
    with ProcessPoolExecutor(len(names), mp_context=spawn) as pool:
        jobs = [pool.submit(compile_arms, [n], threads, uncertain, compensate) for n in names]
        for done in jobs:
            done.result()


def main(argv: list[str] | None = None) -> int:
    configure()
    batch()  # gcc yields to a 1 kHz loop on the same PC
    parser = argparse.ArgumentParser(prog="sens-compile", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--robot",
        action="append",
        choices=robot_names(),
        help="an arm to compile for (repeatable; default: every arm)",
    )
    parser.add_argument(
        "--uncertain",
        action="append",
        choices=UNCERTAIN_SETS,
        help=f"the uncertain sets to plan with (repeatable; default {PAYLOAD}; "
        "payload+friction: the friction model's pieces, another minute or two of gcc per arm)",
    )
    parser.add_argument(
        "--friction-compensation",
        action="store_true",
        help="also the pieces of a law that compensates the joints' friction (sens-plan "
        "--friction-compensation)",
    )
    parser.add_argument("--threads", type=int, default=2, help="gcc at a time (default 2)")
    args = parser.parse_args(argv)
    if args.threads < 1:
        parser.error("--threads must be at least 1")
    names = args.robot or robot_names()
    start = time.perf_counter()
    uncertain = tuple(args.uncertain or (PAYLOAD,))
    compile_arms(names, args.threads, uncertain, args.friction_compensation)
    took = time.perf_counter() - start
    print(
        f"sens-compile: {', '.join(names)} ({', '.join(uncertain)}) ready in {took:.1f} s "
        f"({cache_dir()})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
