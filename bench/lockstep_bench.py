"""Lockstep rate of sim_node + controller_node executing Traj1-like INIT trajectories.

Run by `make bench` (or `.venv/bin/python bench/lockstep_bench.py [--runs N] [--realtime]
[--stale-timeout S] [--logs]`).
Starts both nodes in a private ROS domain on loopback, resets the sim before each run and
measures the simulated seconds per wall second from the action feedback (no 1 kHz recorder
is added to the loop). Prints one line per run; nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import statistics
import subprocess
import sys
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from sens_msgs.action import ExecuteTrajectory  # noqa: E402
from sens_planner.dynamics import Dynamics  # noqa: E402
from sens_planner.messages import trajectory_to_msg  # noqa: E402
from sens_planner.robot import READY_JOINTS  # noqa: E402
from sens_planner.trajectory import Trajectory, TrajectorySpec  # noqa: E402


def traj1(dynamics: Dynamics) -> Trajectory:
    pos, R = (np.asarray(o) for o in dynamics.ee_pose(READY_JOINTS))
    spec = TrajectorySpec(pos.ravel(), pos.ravel() + [0.1, 0.25, -0.15], 2.2)
    spline = spec.spline()
    return Trajectory(spline, spline.min_cost(*spec.constraints(spline)), READY_JOINTS, R, spec)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--realtime", action="store_true", help="sim in realtime mode")
    parser.add_argument("--stale-timeout", type=float, default=0.005, help="controller's, s")
    parser.add_argument("--logs", action="store_true", help="show the nodes' logs")
    args = parser.parse_args()
    domain = random.SystemRandom().randint(100, 200)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), OPENBLAS_NUM_THREADS="1")
    mode = "realtime" if args.realtime else "lockstep"
    nodes = [
        ("panda_sim.sim_node", ["-p", f"mode:={mode}"]),
        ("sens_controller.controller_node", ["-p", f"stale_timeout:={args.stale_timeout}"]),
    ]
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", module, "--ros-args", *extra],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=None if args.logs else subprocess.DEVNULL,
        )
        for module, extra in nodes
    ]
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("lockstep_bench", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def wait(future, timeout=20.0):
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise TimeoutError("no answer from the nodes")
            executor.spin_once(timeout_sec=0.01)
        return future.result()

    try:
        action = ActionClient(node, ExecuteTrajectory, "/sens_controller/execute")
        reset = node.create_client(Trigger, "/panda_sim/reset")
        deadline = time.monotonic() + 30.0
        while not (action.server_is_ready() and reset.service_is_ready()):
            if time.monotonic() > deadline:
                raise TimeoutError("nodes did not come up")
            executor.spin_once(timeout_sec=0.05)
        goal = ExecuteTrajectory.Goal(trajectory=trajectory_to_msg(traj1(Dynamics())))
        rates = []
        for run in range(args.runs):
            wait(reset.call_async(Trigger.Request()))
            settle = time.monotonic() + 0.5
            while time.monotonic() < settle:
                executor.spin_once(timeout_sec=0.01)
            feedback = []

            def on_feedback(msg, feedback=feedback):
                feedback.append((time.monotonic(), msg.feedback.time_from_start))

            handle = wait(action.send_goal_async(goal, feedback_callback=on_feedback))
            if not handle.accepted:
                print(f"run {run}: goal rejected (see the controller log)")
                continue
            result = wait(handle.get_result_async(), 60.0).result
            (w0, t0), (w1, t1) = feedback[0], feedback[-1]
            rates.append((t1 - t0) / (w1 - w0) * 1e3)
            print(f"run {run}: {rates[-1]:6.0f} steps/s  {result.message}")
        if rates:
            print(f"{mode}: median {statistics.median(rates):.0f} steps/s over {len(rates)} runs")
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        for p in procs:
            p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
    return 0


if __name__ == "__main__":
    sys.exit(main())
