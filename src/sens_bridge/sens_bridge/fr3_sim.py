"""`sens-fr3-sim`: franky-sim's FR3 (the libfranka network protocol, MuJoCo behind it) with a
payload box welded into its hand, as the stand-in for a real FR3.

    sens-fr3-sim [--hostname 127.0.0.N] [--payload VALUES | --sample K --seed S]
                 [--slowdown S] [--priority N]

franky-sim (optional: pip install franky-sim) is an independent simulator: its model has joint
friction, damping and armature, and its own gravity compensation (of its URDF, its hand and
the load announced with setLoad), none of which sensplan's models have. This process runs it
(pylibfranka holds the GIL in network calls, so clients must be other processes). The box is
added the supported way: a body in `MujocoSimulator.worldbody` after `add_robot()`, before the
server starts, at sensplan's payload frame (`fr3_hand_tcp`) inside franky-sim's `robot0_hand`
(the flange rotated -45 degrees about z, as `fr3_hand`). Its inertial values are the payload
`--payload` (payload.py layout; default the nominal) or draw K of the campaign's ellipsoid.
The arm starts at the FR3's ready pose. Prints `sens-fr3-sim: FR3 at HOST` once the server
accepts connections; stops cleanly on Ctrl-C or SIGTERM (exit 0). Exit 2 on bad input or when
franky-sim is missing or the address is taken. `start_franky_sim` starts one for a client
(the FR3 campaign, the tests, the bench) on a free loopback address.
"""

from __future__ import annotations

import argparse
import gc
import os
import random
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin

from sens_core.environment import child_env, configure, set_realtime_priority
from sens_core.limits import N_SAMPLES, SEED, Range, argument
from sens_core.payload import NOMINAL
from sens_core.plant import DEFAULT_CAMPAIGN_SIZE, select_payload
from sens_core.processes import end_with_parent
from sens_core.robot import Robot
from sens_plant.mujoco_arm import principal_inertia

HAND_BODY = "robot0_hand"  # franky-sim's name for its first robot's hand (= fr3_hand)
HAND_FRAME = "fr3_hand"


def _vector(values) -> str:
    return " ".join(repr(float(x)) for x in np.asarray(values).ravel())


def payload_body(payload: np.ndarray, robot: Robot) -> ET.Element:
    """The MJCF body of `payload` at the robot's payload frame, in the hand's frame."""
    model = robot.model
    hand = model.frames[model.getFrameId(HAND_FRAME)].placement
    ee_in_hand = hand.inverse() * model.frames[robot.ee_frame_id].placement
    mass, com, moments, quat = principal_inertia(payload, pin.SE3.Identity())  # EE frame
    x, y, z, w = pin.Quaternion(ee_in_hand.rotation).coeffs()
    body = ET.Element(
        "body",
        name="sensplan_payload",
        pos=_vector(ee_in_hand.translation),
        quat=_vector([w, x, y, z]),
    )
    ET.SubElement(
        body,
        "inertial",
        pos=_vector(com),
        mass=repr(mass),
        diaginertia=_vector(moments),
        quat=_vector(quat),
    )
    return body


def start_franky_sim(log_dir: Path, extra=(), tries: int = 10) -> tuple[subprocess.Popen, str]:
    """`sens-fr3-sim [extra]` on a free 127.0.0.N (N >= 20; its ports are fixed, so a taken
    address ends it: another is tried); (process, address) once it serves."""
    parent = os.getpid()
    for n in random.SystemRandom().sample(range(20, 250), tries):
        host, log_path = f"127.0.0.{n}", log_dir / f"fr3_sim_{n}.log"
        cmd = [sys.executable, "-m", "sens_bridge.fr3_sim", "--hostname", host, *extra]
        with open(log_path, "w") as log:
            proc = subprocess.Popen(
                cmd,
                env=child_env(),
                stdout=log,
                stderr=subprocess.STDOUT,
                preexec_fn=lambda: end_with_parent(parent),  # it ends with a crashed campaign
            )
        deadline = time.monotonic() + 30.0
        while proc.poll() is None and time.monotonic() < deadline:
            if "FR3 at" in log_path.read_text():
                return proc, host
            time.sleep(0.1)
        proc.kill()
        proc.wait()
    raise RuntimeError(f"sens-fr3-sim did not start on any address:\n{log_path.read_text()}")


def _interrupt(*_):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    configure()  # the process's environment first (sens_core.environment)
    parser = argparse.ArgumentParser(prog="sens-fr3-sim", description=__doc__.splitlines()[0])
    parser.add_argument("--hostname", help="loopback address to serve on (127.0.0.N)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--payload", nargs=10, type=float, metavar="P", help="payload.py layout")
    which.add_argument(
        "--sample",
        type=argument(Range(-1, N_SAMPLES.high), integer=True),
        default=-1,
        help="draw K of the campaign's payloads",
    )
    parser.add_argument(
        "--seed", type=argument(SEED, integer=True), default=0, help="seed of the draws"
    )
    parser.add_argument(
        "--n-samples", type=argument(N_SAMPLES, integer=True), default=DEFAULT_CAMPAIGN_SIZE
    )
    parser.add_argument(
        "--slowdown",
        type=argument(Range(1.0, 100.0)),
        default=1.0,
        help="wall-clock ms per 1 ms step (default 1: real time; >1 where the CPU is shared)",
    )
    parser.add_argument(
        "--priority",
        type=argument(Range(0, 99), integer=True),
        default=0,
        help="> 0: SCHED_FIFO at this priority, where permitted (the stand-in for a robot's "
        "own real-time hardware, on a PC shared with the stack; default 0: normal)",
    )
    args = parser.parse_args(argv)
    robot = Robot("fr3")
    try:
        payload = select_payload(
            NOMINAL if args.payload is None else args.payload,
            args.sample,
            args.seed,
            args.n_samples,
        )
        import franky_sim
        from franky_sim.mujoco_simulator import MujocoSimulator
    except ImportError as err:
        print(
            f"sens-fr3-sim: error: needs franky-sim (pip install franky-sim): {err}",
            file=sys.stderr,
        )
        return 2
    except ValueError as err:
        print(f"sens-fr3-sim: error: {err}", file=sys.stderr)
        return 2
    for sig in (signal.SIGINT, signal.SIGTERM):  # also when started with SIGINT ignored (&)
        signal.signal(sig, _interrupt)
    server_kwargs = {} if args.hostname is None else {"hostname_candidates": [args.hostname]}
    problem = set_realtime_priority(args.priority, "--priority") if args.priority else None
    if problem:  # threads started from here on inherit the policy
        print(f"sens-fr3-sim: {problem}", file=sys.stderr, flush=True)
    scheduling = f"SCHED_FIFO {args.priority}" if args.priority and not problem else "normal"
    try:
        with MujocoSimulator() as sim:
            arm = sim.add_robot(initial_q=tuple(robot.ready_joints))
            hand = next((b for b in sim.worldbody.iter("body") if b.get("name") == HAND_BODY), None)
            if hand is None:
                raise RuntimeError(f"franky-sim has no body {HAND_BODY!r}")
            hand.append(payload_body(payload, robot))
            with franky_sim.SimulationServer(sim, **server_kwargs) as server:
                print(
                    f"sens-fr3-sim: FR3 at {arm.hostname}, payload {_vector(payload)}, "
                    f"{scheduling} scheduling",
                    flush=True,
                )
                # Everything built so far lives as long as the server: out of the collector's
                # sight, as in our nodes (spinning.spin_node), so a full collection does not
                # hold franky-sim's 1 kHz loop (it sent no state for 6-133 ms in bring-ups;
                # with this, one slow read in 10 bring-ups: docs/real-robot.md).
                gc.freeze()
                server.run_forever(realtime=args.slowdown)
    except KeyboardInterrupt:
        print("sens-fr3-sim: stopped", flush=True)
    except (OSError, RuntimeError) as err:
        print(f"sens-fr3-sim: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
