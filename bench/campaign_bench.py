"""Campaign results: INIT vs OPT final errors on Traj1 and on random targets, 30 runs each.

Run by `make bench` (or `.venv/bin/python bench/campaign_bench.py [--targets N] [--runs N]
[--ray ADDRESS]`). Each target is one in-process `sens-campaign` (cases init, opt, init_i,
opt_i; the same payload draws for all) without bags; the per-target summaries and the
aggregate go to bench/results/campaigns.json, and a table is printed. Nothing is asserted:
these are the measurements the experiments issue asks for, next to the paper's trend
(OPT 30-40 % better).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from plan_bench import RESULTS, random_targets

from sens_experiments.campaign import build_parser, run_campaign
from sens_planner.planner import Planner
from sens_planner.trajectory import PRESETS

CASES = ("init", "opt", "init_i", "opt_i")


def campaign(target, runs: int, seed: int, ray: str | None, out: Path) -> dict:
    argv = ["--target", *map(str, target), "--cases", ",".join(CASES), "--runs", str(runs)]
    argv += ["--seed", str(seed), "--no-record", "--out", str(out)]
    if ray:
        argv += ["--ray", ray]
    summary = run_campaign(build_parser().parse_args(argv), log=lambda *a: None)
    by_case = {c["case"]: c for c in summary["cases"]}
    row = {"target": list(map(float, target)), "failed": len(summary["failed"])}
    for name in CASES:
        c = by_case[name]
        row[name] = {
            "error_mean_mm": 1e3 * c["position_error_mean"],
            "error_max_mm": 1e3 * c["position_error_max"],
            "norm": c["norm"],
            "tube_coverage_xyz": c["tube_coverage_xyz"],
        }
    for opt, init in (("opt", "init"), ("opt_i", "init_i")):
        row[f"{opt}_vs_{init}_percent"] = 100 * (
            row[opt]["error_mean_mm"] / row[init]["error_mean_mm"] - 1
        )
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=10, help="random targets (default 10)")
    parser.add_argument("--runs", type=int, default=30, help="runs per case (default 30)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the targets")
    parser.add_argument("--ray", metavar="ADDRESS", help="run the simulations on Ray")
    args = parser.parse_args()

    targets = [("traj1", PRESETS["traj1"]["target"])]
    targets += [
        (f"random {i + 1}", t)
        for i, t in enumerate(random_targets(Planner(), args.targets, args.seed))
    ]
    rows = []
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, target) in enumerate(targets):
            row = campaign(target, args.runs, 0, args.ray, Path(tmp) / str(i))
            rows.append({"name": name, **row})
            print(
                f"  {name:10} {np.round(target, 3)}  INIT {row['init']['error_mean_mm']:.3f} "
                f"OPT {row['opt']['error_mean_mm']:.3f} mm ({row['opt_vs_init_percent']:+.0f} %)"
                f"  INIT_i {row['init_i']['error_mean_mm']:.3f} "
                f"OPT_i {row['opt_i']['error_mean_mm']:.3f} mm "
                f"({row['opt_i_vs_init_i_percent']:+.0f} %)",
                flush=True,
            )
    random_rows = rows[1:]
    aggregate = {
        name: {
            "error_mean_mm": statistics.mean(r[name]["error_mean_mm"] for r in random_rows),
            "coverage_min": min(min(r[name]["tube_coverage_xyz"]) for r in rows),
        }
        for name in CASES
    }
    for key in ("opt_vs_init_percent", "opt_i_vs_init_i_percent"):
        aggregate[key + "_median"] = statistics.median(r[key] for r in random_rows)
        aggregate[key + "_range"] = [
            min(r[key] for r in random_rows),
            max(r[key] for r in random_rows),
        ]
    result = {
        "runs_per_case": args.runs,
        "targets": rows,
        "random_targets": aggregate,
        "seconds": time.perf_counter() - start,
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "campaigns.json").write_text(json.dumps(result, indent=1) + "\n")

    print()
    print("| targets | INIT [mm] | OPT [mm] | OPT vs INIT | INIT_i [mm] | OPT_i [mm] | vs INIT_i |")
    print("|---|---|---|---|---|---|---|")
    t1 = rows[0]
    print(
        f"| Traj1 | {t1['init']['error_mean_mm']:.3f} | {t1['opt']['error_mean_mm']:.3f} | "
        f"{t1['opt_vs_init_percent']:+.0f} % | {t1['init_i']['error_mean_mm']:.3f} | "
        f"{t1['opt_i']['error_mean_mm']:.3f} | {t1['opt_i_vs_init_i_percent']:+.0f} % |"
    )
    a = aggregate
    print(
        f"| {len(random_rows)} random (mean; median change) | {a['init']['error_mean_mm']:.3f} | "
        f"{a['opt']['error_mean_mm']:.3f} | {a['opt_vs_init_percent_median']:+.0f} % | "
        f"{a['init_i']['error_mean_mm']:.3f} | {a['opt_i']['error_mean_mm']:.3f} | "
        f"{a['opt_i_vs_init_i_percent_median']:+.0f} % |"
    )
    coverage = min(v["coverage_min"] for k, v in a.items() if k in CASES)
    print(f"smallest tube coverage of any case and axis: {100 * coverage:.1f} %")
    print(f"wrote {RESULTS / 'campaigns.json'} ({result['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
