"""Campaign results: INIT vs OPT final errors on Traj1 and on random targets, 30 runs each.

Run by `make bench` (or `.venv/bin/python bench/campaign_bench.py [--targets N] [--runs N]
[--ray ADDRESS]`): `sens-campaign --preset traj1` and `sens-campaign --random-targets N`
(cases init, opt, init_i, opt_i; the same payload draws everywhere), in process and without
bags. Both summaries go to bench/results/campaigns.json and a table is printed. Nothing is
asserted: these are the measurements the experiments issue asks for, next to the paper's
trend (OPT 30-40 % better).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from plan_bench import RESULTS

from sens_experiments.campaign import build_parser, run_campaign

CASES = "init,opt,init_i,opt_i"


def campaign(what: list[str], args, out: Path) -> dict:
    argv = [*what, "--cases", CASES, "--runs", str(args.runs), "--no-record", "--out", str(out)]
    if args.ray:
        argv += ["--ray", args.ray]
    return run_campaign(build_parser().parse_args(argv), log=lambda *a: None)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=10, help="random targets (default 10)")
    parser.add_argument("--runs", type=int, default=30, help="runs per case (default 30)")
    parser.add_argument("--target-seed", type=int, default=1, help="seed of the targets")
    parser.add_argument("--ray", metavar="ADDRESS", help="run the simulations on Ray")
    args = parser.parse_args()

    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        traj1 = campaign(["--preset", "traj1"], args, Path(tmp) / "traj1")
        random = campaign(
            ["--random-targets", str(args.targets), "--target-seed", str(args.target_seed)],
            args,
            Path(tmp) / "random",
        )
    t1 = {c["case"]: c for c in traj1["cases"]}
    result = {
        "runs_per_case": args.runs,
        "traj1": {name: {k: v for k, v in c.items() if k != "errors"} for name, c in t1.items()},
        "random_targets": random,
        "seconds": time.perf_counter() - start,
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "campaigns.json").write_text(json.dumps(result, indent=1) + "\n")

    def mm(value):
        return f"{1e3 * value:.3f}"

    print("| targets | INIT [mm] | OPT [mm] | OPT vs INIT | INIT_i [mm] | OPT_i [mm] | vs INIT_i |")
    print("|---|---|---|---|---|---|---|")
    e = {name: c["position_error_mean"] for name, c in t1.items()}
    print(
        f"| Traj1 | {mm(e['init'])} | {mm(e['opt'])} | {100 * (e['opt'] / e['init'] - 1):+.0f} % "
        f"| {mm(e['init_i'])} | {mm(e['opt_i'])} | {100 * (e['opt_i'] / e['init_i'] - 1):+.0f} % |"
    )
    r, ch = random["cases"], random["changes"]
    print(
        f"| {args.targets} random (mean; median change) | {mm(r['init']['position_error_mean'])} | "
        f"{mm(r['opt']['position_error_mean'])} | "
        f"{ch['opt_vs_init']['median_percent']:+.0f} % | "
        f"{mm(r['init_i']['position_error_mean'])} | {mm(r['opt_i']['position_error_mean'])} | "
        f"{ch['opt_i_vs_init_i']['median_percent']:+.0f} % |"
    )
    coverage = min(
        [min(c["tube_coverage_xyz"]) for c in t1.values()]
        + [c["tube_coverage_min"] for c in r.values()]
    )
    print(f"smallest tube coverage of any case, target and axis: {100 * coverage:.1f} %")
    print(f"wrote {RESULTS / 'campaigns.json'} ({result['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
