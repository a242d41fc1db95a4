"""An FR3 campaign on franky-sim: INIT vs OPT with the payload varied, recorded to MCAP.

Run by `make bench` (or `.venv/bin/python bench/fr3_campaign.py [--runs N] [--slowdown S]
[--out DIR]`); skipped when pylibfranka or franky-sim is not installed. The project's version
of the paper's real-world rows: franky-sim is an independent FR3 simulator behind the
libfranka protocol, with friction and a model that is not ours.

Traj1's INIT and OPT (expected) are planned once for the FR3 at the nominal payload. Each run
then starts `sens-fr3-sim --sample K` (draw K of the campaign's payloads welded into the hand,
the arm at the ready pose: a restart is the reset) and a `franka_bridge_node` on it, while one
`controller_node` (robot fr3) stays up; `sens-execute` runs the plan, and this process records
the run's topics (and the robot, for viewers) into DIR/<case>/run_KKK.mcap. Final errors are
the controller's (at t_f); tube coverage is `sens-tubes`' comparison of the bags with the
first-order tubes. Writes `bench/results/fr3_campaign.json` and prints a table.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from fr3_bench import BIN, start_sim

from sens_core.processes import stop

RESULTS = Path(__file__).resolve().parent / "results" / "fr3_campaign.json"
CASES = ("init", "opt")


def _node(module: str, args: list[str], env: dict, log: Path) -> subprocess.Popen:
    with open(log, "w") as out:
        cmd = [sys.executable, "-m", module, "--ros-args", *args]
        return subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)


def plans(out: Path) -> dict:
    """Traj1's INIT and OPT for the FR3 from its ready pose, saved as OUT/<case>.traj.json."""
    from sens_core.trajectory import TrajectorySpec
    from sens_planner.planner import Planner, PlannerConfig

    with Planner(PlannerConfig(robot="fr3")) as planner:
        ready = planner.robot.ready_joints
        spec = TrajectorySpec.preset("traj1", planner.start_pose(ready)[0])
        result = planner.plan(spec, ready, "opt")
    for case, traj in zip(CASES, (result.init, result.trajectory), strict=True):
        traj.save(out / f"{case}.traj.json")
    return {
        "expected_error_init": result.init_evaluation.mean_error,
        "expected_error_opt": result.evaluation.mean_error,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10, help="payload draws per case (10)")
    parser.add_argument("--slowdown", type=float, default=1.0, help="franky-sim's (default 1)")
    parser.add_argument("--out", type=Path, help="keep the bags here (default: a temporary dir)")
    args = parser.parse_args()
    missing = [m for m in ("pylibfranka", "franky_sim") if importlib.util.find_spec(m) is None]
    if missing:
        print(f"skipped: {', '.join(missing)} not installed (pip install pylibfranka franky-sim)")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        return campaign(out, args.runs, args.slowdown)


def campaign(out: Path, runs: int, slowdown: float) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from panda_sim.stepping import select_payload
    from sens_core.environment import child_env, dds_on_loopback
    from sens_core.payload import NOMINAL
    from sens_experiments.tubes import compare
    from sens_ros.recording import (
        RUN_TOPICS,
        BagWriter,
        TopicRecorder,
        run_metadata,
        write_scene,
    )

    print("planning Traj1 INIT and OPT for the FR3 ...", flush=True)
    predicted = plans(out)
    domain = random.SystemRandom().randint(150, 199)
    env = {**child_env(), "ROS_DOMAIN_ID": str(domain)}
    dds_on_loopback()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    recorder = TopicRecorder(None, RUN_TOPICS.items(), "fr3_campaign", keep=["/joint_states"],
                             context=context)  # fmt: skip
    recorder.pause()
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(recorder)
    controller_args = ["-p", "robot:=fr3", "-p", "stale_timeout:=0.02"]  # a slowed sim's stamps
    controller = _node("sens_controller.controller_node", controller_args, env, out / "ctl.log")
    errors: dict[str, list] = {c: [] for c in CASES}
    failed: list[dict] = []
    start = time.monotonic()
    try:
        for k in range(runs):
            for case in CASES:
                sim, host = start_sim(out, slowdown, ["--sample", str(k), "--n-samples", str(runs)])
                bridge_args = [
                    *("-p", "robot:=fr3", "-p", "backend:=fr3", "-p", f"robot_ip:={host}"),
                    *("-p", "enable_torque_control:=true", "-p", "command_timeout:=0.5"),
                ]
                bridge = _node(
                    "sens_bridge.franka_bridge_node", bridge_args, env, out / "bridge.log"
                )
                bag = out / case / f"run_{k:03d}.mcap"
                bag.parent.mkdir(exist_ok=True)
                payload = select_payload(NOMINAL, k, 0, runs)  # what the sim welds in
                traj_file = out / f"{case}.traj.json"
                meta = run_metadata(case, [0.45, 0.30, 0.30], 2.2, payload, k, 0, robot="fr3",
                                    path="franky-sim")  # fmt: skip
                try:
                    writer = BagWriter(bag, meta)
                    time.sleep(2.0)  # the bridge connects, the controller holds the arm
                    recorder.record(writer)
                    cmd = [str(BIN / "sens-execute"), str(traj_file), "--json", "--timeout", "60"]
                    with open(out / "execute.log", "w") as log:
                        run = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=log)
                        while run.poll() is None:
                            executor.spin_once(timeout_sec=0.01)
                        result = json.loads(run.stdout.read())
                    for _ in range(50):  # what is still on its way
                        executor.spin_once(timeout_sec=0.01)
                    recorder.pause()
                    states = [deserialize_message(m, JointState)
                              for m in recorder.kept["/joint_states"]]  # fmt: skip
                    stamps = [s.header.stamp.sec * 10**9 + s.header.stamp.nanosec for s in states]
                    write_scene(writer, stamps, np.array([s.position for s in states]))
                    writer.close()
                    if result["success"]:
                        errors[case].append(result["position_error_norm"])
                    else:
                        failed.append({"case": case, "sample": k, "reason": result["message"]})
                    print(f"  {case} {k}: {result['message']}", flush=True)
                finally:
                    stop(bridge, 10.0)
                    stop(sim, 10.0)
    finally:
        stop(controller, 10.0)
        executor.shutdown()
        recorder.destroy_node()
        rclpy.try_shutdown(context=context)
    from sens_core.trajectory import Trajectory

    summary = {"runs_per_case": runs, "slowdown": slowdown, "failed": failed, "cases": {}}
    for case in CASES:
        bags = sorted((out / case).glob("*.mcap"))
        table, _, _ = compare(bags, Trajectory.load(out / f"{case}.traj.json"))
        summary["cases"][case] = {
            "runs": len(errors[case]),
            "position_error_mean": float(np.mean(errors[case])) if errors[case] else None,
            "position_error_std": float(np.std(errors[case])) if errors[case] else None,
            "predicted_position_error_mean": predicted[f"expected_error_{case}"],
            "tube_coverage_xyz": [table[a]["inside"] for a in "xyz"],
        }
    summary["seconds"] = time.monotonic() - start
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(summary, indent=1) + "\n")
    print("| case | runs | mean final error [mm] | predicted, payload only [mm] | coverage |")
    print("|---|---|---|---|---|")
    for case, c in summary["cases"].items():
        mean = "—" if c["position_error_mean"] is None else f"{1e3 * c['position_error_mean']:.3f}"
        cov = " ".join(f"{100 * f:.0f} %" for f in c["tube_coverage_xyz"])
        print(
            f"| {case} | {c['runs']} | {mean} | {1e3 * c['predicted_position_error_mean']:.3f} | "
            f"{cov} |"
        )
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
