"""The FR3 over the libfranka protocol: the 1 kHz loop and final errors on franky-sim.

Run by `make bench` (or `.venv/bin/python bench/fr3_bench.py [--slowdown S]`); skipped when
pylibfranka or franky-sim is not installed. Starts `sens-fr3-sim` (the nominal 2 kg box
welded into the hand) on a free 127.0.0.N and `sens-bringup --robot fr3 --robot-ip ...
--enable-torque-control` (bridge, controller, planner) in a private ROS domain on loopback,
with the timeouts of a shared PC (the bridge's watchdog 0.5 s, the controller's
stale_timeout 0.02 s), then plans with the service and executes with `sens-execute`: Traj1's
INIT and OPT, each planned from the arm's joints at the time (a minimum-snap move brings the
EE back to its start between them). The loop figures are
the bridge's own (`sens_core.plant.LoopStats`, logged when it stops): rate, wall-clock period
p50/p99/max between robot states under torque control, and cycles that got no fresh command
(late). Writes `bench/results/fr3.json` and prints a table; nothing is asserted.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from sens_bridge.fr3_sim import start_franky_sim

RESULTS = Path(__file__).resolve().parent / "results" / "fr3.json"
BIN = Path(sys.prefix) / "bin"
TARGET = [0.45, 0.30, 0.30]  # Traj1's


def _wait_for(log: Path, text: str, proc: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while text not in log.read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"no {text!r} within {timeout:g} s:\n{log.read_text()[-3000:]}")
        time.sleep(0.1)


def shared_pc_parameters() -> dict:
    """The shipped parameters with the timeouts of a PC shared with other work (the 2 cores
    run franky-sim, the bridge, the controller and the planner): the bridge's watchdog 0.5 s,
    the controller's largest gap between states 0.02 s (docs/real-robot.md)."""
    from sens_bringup.bringup import default_params, prefixes

    sections = yaml.safe_load(Path(default_params(prefixes())).read_text())
    sections["franka_bridge"]["ros__parameters"]["command_timeout"] = 0.5
    sections["sens_controller"]["ros__parameters"]["stale_timeout"] = 0.02
    return sections


def current_joints(env: dict) -> np.ndarray:
    """The arm's joints, from one fresh /joint_states (a subprocess: rclpy stays out of here)."""
    code = (
        "import rclpy, sys; from sensor_msgs.msg import JointState; rclpy.init();"
        "n = rclpy.create_node('fr3_bench_joints'); got = [];"
        "n.create_subscription(JointState, 'joint_states', lambda m: got.append(m.position), 10)\n"
        "while len(got) < 5: rclpy.spin_once(n, timeout_sec=1.0)\n"
        "print(list(got[-1]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
    )
    return np.array(json.loads(out.stdout.strip().splitlines()[-1]))


def plan(env: dict, method: str, out: Path, start: np.ndarray) -> dict:
    """A plan from `start` to Traj1's target, by the planner node (sens-plan's twin here)."""
    code = f"""
import json, sys, rclpy
from geometry_msgs.msg import Point
from sens_msgs.srv import PlanTrajectory
from sens_ros.messages import trajectory_from_msg
rclpy.init()
node = rclpy.create_node("fr3_bench_plan")
client = node.create_client(PlanTrajectory, "/sens_planner/plan")
client.wait_for_service(timeout_sec=60)
request = PlanTrajectory.Request(target=Point(x={TARGET[0]}, y={TARGET[1]}, z={TARGET[2]}),
                                 method="{method}", start_joints={start.tolist()})
future = client.call_async(request)
rclpy.spin_until_future_complete(node, future, timeout_sec=300)
r = future.result()
if not r.success:
    sys.exit(f"plan refused: {{r.message}}")
trajectory_from_msg(r.trajectory).save("{out}")
print(json.dumps({{"expected_error_init": r.expected_error_init,
                  "expected_error_opt": r.expected_error_opt, "message": r.message,
                  "solve_seconds": r.solve_seconds}}))
"""
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=400
    )
    if done.returncode != 0:
        raise RuntimeError(f"planning {method}: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def back_to(start: np.ndarray, here: np.ndarray, out: Path) -> None:
    """A 3 s minimum-snap move of the EE from `here` to where it is at `start`."""
    from sens_core.dynamics import Dynamics
    from sens_core.robot import Robot
    from sens_core.trajectory import Trajectory, TrajectorySpec

    dynamics = Dynamics(Robot("fr3"))
    pos, R = (np.asarray(o) for o in dynamics.ee_pose(here))
    goal, _ = (np.asarray(o) for o in dynamics.ee_pose(start))
    spec = TrajectorySpec(pos.ravel(), goal.ravel(), 3.0)
    spline = spec.spline()
    coeffs = spline.min_cost(*spec.constraints(spline))
    Trajectory(spline, coeffs, here, R, spec, robot="fr3").save(out)


def execute(env: dict, path: Path) -> dict:
    done = subprocess.run(
        [str(BIN / "sens-execute"), str(path), "--json", "--timeout", "60"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    if done.returncode == 2:
        raise RuntimeError(f"sens-execute {path}: {done.stderr[-2000:]}")
    return json.loads(done.stdout)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--slowdown", type=float, default=1.0, help="franky-sim wall ms per 1 ms (default 1)"
    )
    args = parser.parse_args()
    missing = [m for m in ("pylibfranka", "franky_sim") if importlib.util.find_spec(m) is None]
    if missing:
        print(f"skipped: {', '.join(missing)} not installed (pip install pylibfranka franky-sim)")
        return 0
    domain = random.SystemRandom().randint(150, 199)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env["OPENBLAS_NUM_THREADS"] = "1"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sim, host = start_franky_sim(tmp, ["--slowdown", str(args.slowdown)])
        log, params = tmp / "bringup.log", tmp / "shared-pc.yaml"
        params.write_text(yaml.safe_dump(shared_pc_parameters()))
        cmd = [str(BIN / "sens-bringup"), "--robot", "fr3", "--robot-ip", host]
        cmd += ["--enable-torque-control", "--params", str(params)]
        with open(log, "w") as out:
            stack = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)
        runs = {}
        try:
            _wait_for(log, "nodes:", stack, 120.0)
            ready = current_joints(env)
            for method in ("init", "opt"):
                path = tmp / f"{method}.traj.json"
                planned = plan(env, method, path, current_joints(env))
                runs[method] = {**planned, **execute(env, path)}
                print(f"  {method}: {runs[method]['message']}", flush=True)
                back_to(ready, current_joints(env), tmp / "back.traj.json")
                execute(env, tmp / "back.traj.json")
        except Exception:
            print(log.read_text()[-4000:], file=sys.stderr)
            raise
        finally:
            stack.send_signal(signal.SIGINT)
            stack.wait(timeout=60)
            sim.send_signal(signal.SIGINT)
            sim.wait(timeout=30)
        text = log.read_text()
        refusals = [line for line in text.splitlines() if "reject" in line or "refus" in line]
        loop = json.loads(text.split("torque control loop: ")[-1].splitlines()[0])
    for line in refusals:
        print(line)
    result = {
        "slowdown": args.slowdown,
        "loop": loop,
        "runs": {
            m: {
                k: r[k]
                for k in (
                    "success",
                    "position_error_norm",
                    "expected_error_init",
                    "expected_error_opt",
                    "solve_seconds",
                )
            }  # fmt: skip
            for m, r in runs.items()
        },
    }
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=1) + "\n")
    print(
        f"FR3 on franky-sim (slowdown {args.slowdown:g}): {loop['rate_hz']:.0f} Hz, period "
        f"p50 {loop['period_p50_ms']:.2f} ms, p99 {loop['period_p99_ms']:.2f} ms, max "
        f"{loop['period_max_ms']:.1f} ms, {loop['late_steps']} late of {loop['steps']}, "
        f"{loop['held_steps']} without a fresh command"
    )
    for m, r in result["runs"].items():  # nominal box: the error is friction and mismatch
        error = f"{1e3 * r['position_error_norm']:.3f} mm" if r["success"] else "the run failed"
        print(f"  {m}: final position error {error}")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
