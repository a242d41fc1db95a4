"""The paper's real-robot protocol on one franky-sim that is never restarted, as a lab runs it.

    .venv/bin/python bench/robot_protocol.py [--runs N] [--cases C] [--friction-compensation]

Starts `sens-fr3-sim` once (the nominal box welded in, normal scheduling), then `sens-campaign
--robot fr3 --robot-ip HOST --cases C --runs N` (sens_experiments/robot_campaign.py: one
controller owning the arm for the whole campaign, a slow, checked joint move to the start
before each run), and stops the simulator. Writes the campaign's summary, with every joint
move's outcome from the controller's log (`moved in T s, E rad off`), to
bench/results/robot_protocol.json and prints them; nothing is asserted.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import random
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results" / "robot_protocol.json"
BIN = Path(sys.executable).parent
MOVED = re.compile(r"goal done: moved in ([0-9.]+) s, ([0-9.]+) rad off")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10, help="runs per case (10)")
    parser.add_argument("--cases", default="init,opt", help="sens-campaign's (init,opt)")
    parser.add_argument("--friction-compensation", action="store_true")
    args = parser.parse_args()
    missing = [m for m in ("pylibfranka", "franky_sim") if importlib.util.find_spec(m) is None]
    if missing:
        print(f"skipped: {', '.join(missing)} not installed (pip install pylibfranka franky-sim)")
        return 0
    from sens_bridge.fr3_sim import start_franky_sim
    from sens_core.processes import stop

    out = Path(tempfile.mkdtemp(prefix="robot_protocol_"))
    sim, host = start_franky_sim(out, [])
    try:
        cmd = [str(BIN / "sens-campaign"), "--robot", "fr3", "--robot-ip", host]
        cmd += ["--cases", args.cases, "--runs", str(args.runs), "--out", str(out)]
        cmd += ["--friction-compensation"] * args.friction_compensation
        env = {**os.environ, "ROS_DOMAIN_ID": str(random.SystemRandom().randint(150, 199))}
        start = time.monotonic()
        done = subprocess.run(cmd, env=env)
        seconds = time.monotonic() - start
        restarted = sim.poll() is not None
    finally:
        stop(sim)
    if done.returncode != 0:
        print(f"sens-campaign exited {done.returncode}; its output is in {out}")
        return done.returncode
    summary = json.loads((out / "summary.json").read_text())
    moves = [
        {"seconds": float(t), "rad_off": float(e)}
        for t, e in MOVED.findall((out / "controller.log").read_text(errors="replace"))
    ]
    summary.update(seconds=seconds, simulator_ended_early=restarted, moves=moves)
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(summary, indent=1) + "\n")
    for case in summary["cases"]:
        print(
            f"{case['case']:8s} {case['runs']} runs: {1e3 * case['position_error_mean']:.3f} ± "
            f"{1e3 * case['position_error_std']:.3f} mm (predicted "
            f"{1e3 * case['predicted_position_error_mean']:.3f})"
        )
    worst = max((m["rad_off"] for m in moves), default=float("nan"))
    print(
        f"{len(moves)} joint moves, the farthest landing {worst:.4f} rad off; "
        f"{len(summary['failed'])} runs failed; {seconds:.0f} s; wrote {RESULTS} (bags in {out})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
