"""The lockstep campaign through the nodes: runs per second, this code against an older one.

Run by `make bench` (or `.venv/bin/python bench/lockstep_campaign_bench.py [--runs N]
[--old REV...]`). For each REV (default: the code before the recorder took its messages on
its own thread) and the working tree, `sens-campaign --ros --preset traj1 --cases init`
records N runs (every message, as `make demo` does) and the time from its "running ... runs"
line to its last progress line gives the runs per second. The older code runs from a
`git worktree` of REV put first on PYTHONPATH, so its nodes, recorder and campaign are all
REV's, with this venv's packages. Idle machine: nothing else should run. Writes
bench/results/lockstep_campaign.json and prints a table; nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
OLD = "2c5d316"  # the recorder on the campaign's executor, one message per wait
PACKAGES = [p.parent for p in sorted((REPO / "src").glob("*/setup.py"))]


def campaign_rate(runs: int, src: Path, out: Path) -> dict:
    """Runs per second of one recorded lockstep campaign of the code under `src`."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join(str(src / p.name) for p in PACKAGES)
    cmd = [sys.executable, "-m", "sens_experiments.campaign", "--ros", "--preset", "traj1"]
    cmd += ["--cases", "init", "--runs", str(runs), "--out", str(out)]
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True, cwd=out.parent)
    started = ended = None
    for line in proc.stderr:
        if "runs through the nodes" in line:
            started = time.perf_counter()
        elif f"{runs}/{runs} runs" in line:
            ended = time.perf_counter()
    if proc.wait() != 0 or started is None or ended is None:
        raise RuntimeError(f"the campaign under {src} failed (exit {proc.returncode})")
    summary = json.loads((out / "summary.json").read_text())
    (case,) = summary["cases"]
    return {
        "runs_per_s": runs / (ended - started),
        "seconds": ended - started,
        "failed": len(summary["failed"]),
        "position_error_mean_mm": 1e3 * case["position_error_mean"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument(
        "--old", nargs="+", default=[OLD], metavar="REV", help=f"older revisions (default {OLD})"
    )
    args = parser.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        trees = {rev: Path(tmp) / rev for rev in args.old}
        for rev, tree in trees.items():
            subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(tree),
                            rev], check=True, capture_output=True)  # fmt: skip
        try:
            for name, src in [*((r, t / "src") for r, t in trees.items()), ("new", REPO / "src")]:
                print(f"{name}: {args.runs} runs ...", flush=True)
                results[name] = campaign_rate(args.runs, src, Path(tmp) / f"out-{name}")
        finally:
            for tree in trees.values():
                subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force",
                                str(tree)], check=False)  # fmt: skip
    print("| code | runs/s | s for the runs | failed | mean final error [mm] |")
    print("|---|---|---|---|---|")
    for name, r in results.items():
        print(
            f"| {name} | {r['runs_per_s']:.3f} | {r['seconds']:.1f} | {r['failed']} | "
            f"{r['position_error_mean_mm']:.3f} |"
        )
    for rev in args.old:
        print(f"new / {rev}: {results['new']['runs_per_s'] / results[rev]['runs_per_s']:.2f}x")
    record = {
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "runs": args.runs,
        "target_runs_per_s": 0.75,
        "codes": results,  # revision (or "new": the working tree): its campaign
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "lockstep_campaign.json").write_text(json.dumps(record, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
