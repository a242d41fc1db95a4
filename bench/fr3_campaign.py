"""An FR3 campaign on franky-sim: INIT vs OPT with the payload varied, recorded to MCAP.

Run by `make bench` (or `.venv/bin/python bench/fr3_campaign.py [--runs N] [--cases C]
[--uncertain payload|payload+friction] [--friction-compensation] [--sim-priority N]
[--out DIR]`);
skipped when pylibfranka or franky-sim is not installed. The project's version of the
paper's real-world rows: franky-sim is an independent FR3 simulator behind the libfranka
protocol, with friction and a model that is not ours.

It is `sens-campaign --robot fr3 --franky-sim --cases init,opt` (sens_experiments/
fr3_campaign.py: one simulator per run with the run's payload in its hand, a controller
node owning it, the live topics recorded), timed; the campaign's summary goes to
`bench/results/fr3_campaign.json` (`fr3_campaign_friction.json` with `--uncertain
payload+friction`: the arm's friction in the model; `_compensated` added with
`--friction-compensation`: the controllers' law compensates it; `_simfifo` with `--sim-priority`:
franky-sim under SCHED_FIFO, as a robot's controller on a computer of its own) and its report
is printed, with, from the bags, the robot states no command answered, and from the
controllers' logs, their loops' wall-clock periods (`torque control loop: {...}`, one line
per run).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
BIN = Path(sys.executable).parent


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10, help="payload draws per case (10)")
    parser.add_argument("--cases", default="init,opt", help="sens-campaign's (init,opt)")
    parser.add_argument("--uncertain", default="payload", help="sens-campaign's (payload)")
    parser.add_argument("--sim-priority", type=int, default=0, help="sens-campaign's (0)")
    parser.add_argument(
        "--friction-compensation", action="store_true", help="sens-campaign's (off)"
    )
    parser.add_argument("--out", type=Path, help="keep the bags here (default: a temporary dir)")
    args = parser.parse_args()
    missing = [m for m in ("pylibfranka", "franky_sim") if importlib.util.find_spec(m) is None]
    if missing:
        print(f"skipped: {', '.join(missing)} not installed (pip install pylibfranka franky-sim)")
        return 0
    # Without --out the bags go to a temporary folder, kept when a run failed: its
    # controller's and franky-sim's logs are what tells why.
    out, clean = args.out or Path(tempfile.mkdtemp(prefix="fr3_campaign_")), False
    try:
        cmd = [str(BIN / "sens-campaign"), "--robot", "fr3", "--franky-sim"]
        cmd += ["--cases", args.cases, "--runs", str(args.runs), "--out", str(out)]
        cmd += ["--uncertain", args.uncertain, "--sim-priority", str(args.sim_priority)]
        cmd += ["--friction-compensation"] if args.friction_compensation else []
        env = {"ROS_DOMAIN_ID": str(random.SystemRandom().randint(150, 199))}
        start = time.monotonic()
        done = subprocess.run(cmd, env={**os.environ, **env})
        if done.returncode != 0:
            return done.returncode
        summary = json.loads((out / "summary.json").read_text())
        summary["seconds"] = time.monotonic() - start
        summary["sim_priority"] = args.sim_priority
        summary["cycles"] = answered_cycles(sorted(out.glob("*/run_*.mcap")))
        summary["loop"] = loop_periods(sorted(out.glob("controller_*.log")))
        clean = not summary["failed"]
    finally:
        if args.out is None and clean:
            shutil.rmtree(out)
        elif args.out is None:
            print(f"kept {out}: the logs of what failed")
    name = "fr3_campaign" + ("" if args.uncertain == "payload" else "_friction")
    name += "_compensated" if args.friction_compensation else ""
    name += "_simfifo" if args.sim_priority else ""
    results = RESULTS / f"{name}.json"
    RESULTS.mkdir(exist_ok=True)
    results.write_text(json.dumps(summary, indent=1) + "\n")
    c, loop = summary["cycles"], summary["loop"]
    print(
        f"{summary['seconds']:.0f} s; {len(summary['failed'])} runs failed; robot states "
        f"without a command {c['unanswered_share']:.2%} ({c['unanswered']}/{c['states']}), "
        f"worst run {c['unanswered_share_max']:.2%}; loop period p99 median "
        f"{loop['period_p99_ms_median']:.2f} ms (max {loop['period_p99_ms_max']:.2f}), longest "
        f"{loop['period_max_ms_max']:.1f} ms, over {loop['runs']} controllers; wrote {results}"
    )
    return 0


def loop_periods(logs: list[Path]) -> dict:
    """The wall-clock periods of the controllers' loops under torque control, from each log's
    `torque control loop: {json}` line (sens_bridge.franka_bridge.stop_and_report)."""
    stats = []
    for log in logs:
        for line in log.read_text(errors="replace").splitlines():
            if "torque control loop: " in line:
                stats.append(json.loads(line.split("torque control loop: ", 1)[1]))
    p99 = [s["period_p99_ms"] for s in stats]
    longest = [s["period_max_ms"] for s in stats]
    return {
        "runs": len(stats),
        "period_p99_ms_median": float(np.median(p99)) if p99 else float("nan"),
        "period_p99_ms_max": max(p99, default=float("nan")),
        "period_max_ms_median": float(np.median(longest)) if longest else float("nan"),
        "period_max_ms_max": max(longest, default=float("nan")),
        "rate_hz_median": float(np.median([s["rate_hz"] for s in stats])) if stats else 0.0,
    }


def answered_cycles(bags: list[Path]) -> dict:
    """Of the robot's states recorded during the runs, how many no command answered (each
    command carries the stamp of its state): the cycles the robot ran on an old torque."""
    from sens_ros.bag_reader import read_run

    shares, states, unanswered = [], 0, 0
    for bag in bags:
        topics = read_run(bag)["topics"]
        stamps = topics["/joint_states"]["stamp_ns"]
        missing = int(np.sum(~np.isin(stamps, topics["/effort_commands"]["stamp_ns"])))
        states, unanswered = states + len(stamps), unanswered + missing
        shares.append(missing / max(len(stamps), 1))
    return {
        "runs": len(bags),
        "states": states,
        "unanswered": unanswered,
        "unanswered_share": unanswered / max(states, 1),
        "unanswered_share_max": max(shares, default=0.0),
    }


if __name__ == "__main__":
    sys.exit(main())
