"""1 kHz loop of sim_node + controller_node: 60 s in lockstep and real-time mode.

Run by `make bench` (or `.venv/bin/python bench/lockstep_bench.py [--duration S]
[--modes lockstep realtime] [--logs]`). Starts both nodes in a private ROS domain on
loopback, resets the sim and executes ONE Traj1-like INIT goal whose controller `extra_time`
makes it last ~`--duration` s of sim time (lockstep) / wall time (realtime). The timing is
the sim's own (`/diagnostics`, `sens_core.plant.LoopStats`: wall-clock period between
published steps since the reset), so no third 1 kHz process loads the 2 cores. Real-time
mode runs the controller with `stale_timeout:=0.05` (the default 5 ms aborts on Python
stalls) and the sim under SCHED_FIFO 50 (`--sim-priority`, 0: normal scheduling). Writes
`bench/results/loop.json` and prints a table; nothing is asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.experimental import EventsExecutor
from std_srvs.srv import Trigger

from sens_core.dynamics import Dynamics
from sens_core.environment import configure
from sens_core.robot import READY_JOINTS
from sens_core.trajectory import Trajectory, TrajectorySpec
from sens_msgs.action import ExecuteTrajectory
from sens_ros.messages import trajectory_to_msg
from sens_ros.stack_client import StackClient

RESULTS = Path(__file__).resolve().parent / "results" / "loop.json"
REALTIME_STALE_TIMEOUT = 0.05  # s; the controller's default 0.005 aborts on Python stalls
TARGETS = {"lockstep_rate_hz_min": 990.0, "lockstep_lost_commands": 0, "realtime_p99_ms_max": 1.2}
NOTE = (
    "timing measured by the sim itself (/diagnostics); real time: controller "
    f"stale_timeout:={REALTIME_STALE_TIMEOUT}"
)


def traj1(dynamics: Dynamics) -> Trajectory:
    pos, R = (np.asarray(o) for o in dynamics.ee_pose(READY_JOINTS))
    spec = TrajectorySpec(pos.ravel(), pos.ravel() + [0.1, 0.25, -0.15], 2.2)
    spline = spec.spline()
    return Trajectory(spline, spline.min_cost(*spec.constraints(spline)), READY_JOINTS, R, spec)


class Session(StackClient):
    """Both nodes as processes in a private domain + the bench's client node."""

    def __init__(self, mode: str, controller_params: dict, logs: bool, sim_priority: int = 0):
        self.domain = random.SystemRandom().randint(150, 199)
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain), OPENBLAS_NUM_THREADS="1")
        params = [a for k, v in controller_params.items() for a in ("-p", f"{k}:={v}")]
        priority = ["-p", f"thread_priority:={sim_priority}"] if sim_priority else []
        nodes = [
            ("panda_sim.sim_node", ["-p", f"mode:={mode}", *priority]),
            ("sens_controller.controller_node", params),
        ]
        self.procs = [
            subprocess.Popen(
                [sys.executable, "-m", module, "--ros-args", *extra],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=None if logs else subprocess.DEVNULL,
            )
            for module, extra in nodes
        ]
        # EventsExecutor (as in sim_node): less per-message overhead for the 1 kHz recorder
        super().__init__("lockstep_bench", self.domain, EventsExecutor)
        self.reset = self.node.create_client(Trigger, "/panda_sim/reset")

    def wait(self, future, timeout=20.0):
        return self.answer(future, timeout, "answer from the nodes")

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def ready(self) -> None:
        ready = lambda: self.action.server_is_ready() and self.reset.service_is_ready()  # noqa: E731
        self.spin_until(ready, 30.0, "nodes up", period=0.05)

    def close(self) -> None:
        super().close()
        for p in self.procs:
            p.send_signal(signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()


@contextlib.contextmanager
def session(mode: str, controller_params: dict, logs: bool, sim_priority: int = 0):
    s = Session(mode, controller_params, logs, sim_priority)
    try:
        s.ready()
        yield s
    finally:
        s.close()


def measure_loop(mode: str, duration: float, logs: bool, sim_priority: int = 0) -> dict:
    traj = traj1(Dynamics())
    extra = max(0.0, duration - traj.duration)
    params = {"extra_time": extra}
    if mode == "lockstep":
        # As in a campaign: no command while idle, so no command is in flight at the reset
        # (one would be applied to the reset state) and the run starts at the reset state.
        params["hold_when_idle"] = "false"
    if mode == "realtime":
        params["stale_timeout"] = REALTIME_STALE_TIMEOUT
    with session(mode, params, logs, sim_priority if mode == "realtime" else 0) as s:
        reports: list[tuple[float, dict]] = []

        def on_diagnostics(msg):
            for status in msg.status:
                if status.name.endswith(": loop"):
                    values = {kv.key: kv.value for kv in status.values}
                    reports.append((time.monotonic(), values))

        s.node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
        goal = ExecuteTrajectory.Goal(trajectory=trajectory_to_msg(traj))
        for attempt in range(3):  # realtime: the arm can drift past start_tolerance
            s.wait(s.reset.call_async(Trigger.Request()))
            s.spin_for(0.5 + attempt)
            handle = s.wait(s.action.send_goal_async(goal))
            if handle.accepted:
                break
            print(f"{mode}: goal rejected, retrying (see the controller log, --logs)")
        else:
            raise RuntimeError(f"{mode}: goal rejected 3 times (see the controller log, --logs)")
        result = s.wait(handle.get_result_async(), 4 * duration + 30.0).result
        done = time.monotonic()
        deadline = done + 5.0
        while not (reports and reports[-1][0] > done) and time.monotonic() < deadline:
            s.executor.spin_once(timeout_sec=0.05)
    if not reports:
        raise RuntimeError(f"{mode}: no /diagnostics from the sim")
    v = {k: (x if k == "mode" else float(x)) for k, x in reports[-1][1].items()}
    held, late, reoffers = int(v["held_steps"]), int(v["late_steps"]), int(v["reoffers"])
    return {
        "wall_s": round(v["wall_s"], 3),
        "steps": int(v["steps"]),
        "rate_hz": round(v["rate_hz"], 1),
        "period_ms": {
            "p50": round(v["period_p50_ms"], 3),
            "p99": round(v["period_p99_ms"], 3),
            "max": round(v["period_max_ms"], 3),
        },
        "late_steps": late,  # period over 1.5 ms, or taken in a real-time catch-up
        "held_steps": held,  # real time: stepped on the previous command (none came in time)
        "reoffers": reoffers,  # lockstep: a state no command answered within 100 ms
        "missed_cycles": late + held if mode == "realtime" else reoffers,
        "lost_commands": held if mode == "realtime" else reoffers,
        "success": bool(result.success),
        "message": result.message,
        "extra_time_s": extra,
    }


def print_table(results: dict) -> None:
    print(
        f"{'mode':9} {'rate Hz':>8} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} "
        f"{'missed':>7} {'lost':>6} {'steps':>7}  goal"
    )
    for mode, r in results.items():
        p = r["period_ms"]
        print(
            f"{mode:9} {r['rate_hz']:8.1f} {p['p50']:7.3f} {p['p99']:7.3f} {p['max']:7.1f} "
            f"{r['missed_cycles']:7d} {r['lost_commands']:6d} {r['steps']:7d}  {r['message']}"
        )


def main() -> int:
    configure()  # DDS on loopback, BLAS threads: before any rclpy.init
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="length of the run, s")
    parser.add_argument("--modes", nargs="+", default=["lockstep", "realtime"])
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument("--logs", action="store_true", help="show the nodes' logs")
    parser.add_argument(
        "--sim-priority",
        type=int,
        default=50,
        help="real time: the sim's thread_priority (SCHED_FIFO, as ros2_control's loop; "
        "default 50, 0 = normal scheduling)",
    )
    args = parser.parse_args()
    results = {}
    for mode in args.modes:
        print(f"{mode}: {args.duration:.0f} s run ...", flush=True)
        results[mode] = measure_loop(mode, args.duration, args.logs, args.sim_priority)
    lock, rt = results.get("lockstep"), results.get("realtime")
    targets = dict(TARGETS)
    if lock:
        targets["lockstep_met"] = bool(
            lock["rate_hz"] >= TARGETS["lockstep_rate_hz_min"] and lock["lost_commands"] == 0
        )
    if rt:
        targets["realtime_met"] = bool(rt["period_ms"]["p99"] <= TARGETS["realtime_p99_ms_max"])
    doc = {
        "duration_s": args.duration,
        "note": NOTE,
        "sim_priority": args.sim_priority,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "targets": targets,
        **results,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(doc, indent=2) + "\n")
    print_table(results)
    print(f"note: {NOTE}")
    print(
        "targets: "
        + ", ".join(f"{k}={v}" for k, v in targets.items() if k.endswith("_met"))
        + f"  -> {args.output}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
