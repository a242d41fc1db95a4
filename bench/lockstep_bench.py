"""1 kHz loop of sim_node + controller_node: 60 s in lockstep and real-time mode.

Run by `make bench` (or `.venv/bin/python bench/lockstep_bench.py [--duration S]
[--modes lockstep realtime] [--short [--runs N] [--realtime]] [--logs]`).
Starts both nodes in a private ROS domain on loopback, resets the sim and executes ONE
Traj1-like INIT goal whose controller `extra_time` makes it last ~`--duration` s of sim time
(lockstep) / wall time (realtime). The bench's own node records the wall arrival time and
header stamp of every `/joint_states` message (reliable, deep queue) and counts
`/effort_commands`; that recorder is a third 1 kHz Python subscriber on a 2-core machine and
adds load to the loop it measures. Real-time mode runs the controller with
`stale_timeout:=0.05` (the default 5 ms aborts on Python stalls). Writes
`bench/results/loop.json` and prints a table; nothing is asserted.
`--short` keeps the old measurement: steps/s of `--runs` short goals from the action feedback
(no recorder), in one mode.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import random
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from sens_msgs.action import ExecuteTrajectory  # noqa: E402
from sens_planner.dynamics import Dynamics  # noqa: E402
from sens_planner.messages import trajectory_to_msg  # noqa: E402
from sens_planner.robot import READY_JOINTS  # noqa: E402
from sens_planner.trajectory import Trajectory, TrajectorySpec  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "loop.json"
REALTIME_STALE_TIMEOUT = 0.05  # s; the controller's default 0.005 aborts on Python stalls
REALTIME_PRIORITY = 50  # SCHED_FIFO priority of both nodes in real-time mode
RECORD_QOS = QoSProfile(
    depth=10000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
)
STEP_NS = 1_000_000
TARGETS = {"lockstep_rate_hz_min": 990.0, "lockstep_lost_commands": 0, "realtime_p99_ms_max": 1.2}
RECORDER_NOTE = (
    "measured by the bench's own 1 kHz Python recorder (joint_states + effort_commands "
    "subscriptions), which adds load to the loop on this machine"
)


def traj1(dynamics: Dynamics) -> Trajectory:
    pos, R = (np.asarray(o) for o in dynamics.ee_pose(READY_JOINTS))
    spec = TrajectorySpec(pos.ravel(), pos.ravel() + [0.1, 0.25, -0.15], 2.2)
    spline = spec.spline()
    return Trajectory(spline, spline.min_cost(*spec.constraints(spline)), READY_JOINTS, R, spec)


class Session:
    """Both nodes as processes in a private domain + the bench's client node."""

    def __init__(self, mode: str, controller_params: dict, logs: bool):
        self.domain = random.SystemRandom().randint(150, 199)
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain), OPENBLAS_NUM_THREADS="1")
        params = [a for k, v in controller_params.items() for a in ("-p", f"{k}:={v}")]
        # Real time: both nodes under SCHED_FIFO (where permitted), as a real-time setup runs.
        priority = ["-p", f"thread_priority:={REALTIME_PRIORITY}"] if mode == "realtime" else []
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
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain)
        self.node = rclpy.create_node("lockstep_bench", context=self.context)
        # EventsExecutor (as in sim_node): less per-message overhead for the 1 kHz recorder
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.action = ActionClient(self.node, ExecuteTrajectory, "/sens_controller/execute")
        self.reset = self.node.create_client(Trigger, "/panda_sim/reset")

    def wait(self, future, timeout=20.0):
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise TimeoutError("no answer from the nodes")
            self.executor.spin_once(timeout_sec=0.01)
        return future.result()

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def ready(self) -> None:
        deadline = time.monotonic() + 30.0
        while not (self.action.server_is_ready() and self.reset.service_is_ready()):
            if time.monotonic() > deadline:
                raise TimeoutError("nodes did not come up")
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        for p in self.procs:
            p.send_signal(signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()


@contextlib.contextmanager
def session(mode: str, controller_params: dict, logs: bool):
    s = Session(mode, controller_params, logs)
    try:
        s.ready()
        yield s
    finally:
        s.close()


def short_runs(args) -> int:
    """The old measurement: steps/s from the action feedback of short goals."""
    mode = "realtime" if args.realtime else "lockstep"
    with session(mode, {"stale_timeout": args.stale_timeout}, args.logs) as s:
        goal = ExecuteTrajectory.Goal(trajectory=trajectory_to_msg(traj1(Dynamics())))
        rates = []
        for run in range(args.runs):
            s.wait(s.reset.call_async(Trigger.Request()))
            s.spin_for(0.5)
            feedback = []

            def on_feedback(msg, feedback=feedback):
                feedback.append((time.monotonic(), msg.feedback.time_from_start))

            handle = s.wait(s.action.send_goal_async(goal, feedback_callback=on_feedback))
            if not handle.accepted:
                print(f"run {run}: goal rejected (see the controller log)")
                continue
            result = s.wait(handle.get_result_async(), 60.0).result
            (w0, t0), (w1, t1) = feedback[0], feedback[-1]
            rates.append((t1 - t0) / (w1 - w0) * 1e3)
            print(f"run {run}: {rates[-1]:6.0f} steps/s  {result.message}")
        if rates:
            print(f"{mode}: median {statistics.median(rates):.0f} steps/s over {len(rates)} runs")
    return 0


def loop_stats(mode: str, states: np.ndarray, commands: np.ndarray) -> dict:
    """states: (N, 2) [arrival ns, stamp ns]; commands: arrival ns, both within the run."""
    arrival, stamp = states[:, 0], states[:, 1]
    distinct = np.concatenate([[True], np.diff(stamp) != 0])
    repeated = int((~distinct).sum())  # lockstep re-offers: a state left without command
    arrival, stamp = arrival[distinct], stamp[distinct]
    wall_s = (arrival[-1] - arrival[0]) * 1e-9
    period_ms = np.diff(arrival) * 1e-6
    gaps = np.diff(stamp)
    steps = int(gaps.sum() // STEP_NS)
    in_run = commands[(commands > arrival[0]) & (commands <= arrival[-1])]
    out = {
        "wall_s": round(wall_s, 3),
        "sim_s": round(steps * 1e-3, 3),
        "states": int(distinct.sum()),
        "repeated_states": repeated,
        "commands": len(in_run),
        "period_ms": {
            "p50": round(float(np.percentile(period_ms, 50)), 4),
            "p99": round(float(np.percentile(period_ms, 99)), 4),
            "max": round(float(period_ms.max()), 3),
        },
    }
    if mode == "lockstep":
        out["rate_hz"] = round(steps * 1e-3 / wall_s * 1e3, 1)  # sim s per wall s x 1000
        out["missed_cycles"] = int((gaps != STEP_NS).sum())  # stamp not advancing by 1 ms
        # every step needs one command: states without a command (a re-offer, or a step the
        # recorder saw no command for)
        out["lost_commands"] = repeated + max(0, len(gaps) - len(in_run))
    else:
        out["rate_hz"] = round((len(arrival) - 1) / wall_s, 1)  # messages per wall s
        late = int((period_ms > 1.5).sum())
        out["late_periods"] = late  # arrival period > 1.5 ms
        out["stamp_gaps"] = int((gaps > STEP_NS).sum())  # steps published together
        out["unpublished_steps"] = int((gaps[gaps > STEP_NS] // STEP_NS - 1).sum())
        out["missed_cycles"] = late + out["stamp_gaps"]
        out["states_without_command"] = max(0, len(arrival) - len(in_run))
        out["lost_commands"] = out["states_without_command"]
        out["stale_timeout_s"] = REALTIME_STALE_TIMEOUT
    return out


def measure_loop(mode: str, duration: float, logs: bool) -> dict:
    traj = traj1(Dynamics())
    extra = max(0.0, duration - traj.duration)
    params = {"extra_time": extra}
    if mode == "realtime":
        params["stale_timeout"] = REALTIME_STALE_TIMEOUT
        params["thread_priority"] = REALTIME_PRIORITY
    with session(mode, params, logs) as s:
        states, commands = [], []
        clock = time.monotonic_ns
        s.node.create_subscription(
            JointState,
            "/joint_states",
            lambda m: states.append(
                (clock(), m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)
            ),
            RECORD_QOS,
        )
        s.node.create_subscription(
            Float64MultiArray, "/effort_commands", lambda m: commands.append(clock()), RECORD_QOS
        )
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
        start = clock()
        result = s.wait(handle.get_result_async(), 4 * duration + 30.0).result
        end = clock()
    st = np.array([x for x in states if start <= x[0] <= end], dtype=np.int64)
    cm = np.array(commands, dtype=np.int64)
    out = loop_stats(mode, st, cm)
    out.update(success=bool(result.success), message=result.message, extra_time_s=extra)
    return out


def print_table(results: dict) -> None:
    print(
        f"{'mode':9} {'rate Hz':>8} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} "
        f"{'missed':>7} {'lost':>6} {'states':>7}  goal"
    )
    for mode, r in results.items():
        p = r["period_ms"]
        print(
            f"{mode:9} {r['rate_hz']:8.1f} {p['p50']:7.3f} {p['p99']:7.3f} {p['max']:7.1f} "
            f"{r['missed_cycles']:7d} {r['lost_commands']:6d} {r['states']:7d}  {r['message']}"
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="length of the run, s")
    parser.add_argument("--modes", nargs="+", default=["lockstep", "realtime"])
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument("--short", action="store_true", help="old short-goal measurement")
    parser.add_argument("--runs", type=int, default=3, help="--short: goals")
    parser.add_argument("--realtime", action="store_true", help="--short: realtime mode")
    parser.add_argument(
        "--stale-timeout", type=float, default=0.005, help="--short: controller's, s"
    )
    parser.add_argument("--logs", action="store_true", help="show the nodes' logs")
    args = parser.parse_args()
    if args.short:
        return short_runs(args)
    results = {}
    for mode in args.modes:
        print(f"{mode}: {args.duration:.0f} s run ...", flush=True)
        results[mode] = measure_loop(mode, args.duration, args.logs)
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
        "note": RECORDER_NOTE,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "targets": targets,
        **results,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(doc, indent=2) + "\n")
    print_table(results)
    print(f"note: {RECORDER_NOTE}; realtime: controller stale_timeout:={REALTIME_STALE_TIMEOUT}")
    print(
        "targets: "
        + ", ".join(f"{k}={v}" for k, v in targets.items() if k.endswith("_met"))
        + f"  -> {args.output}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
