"""Identification on franky-sim, where the truth is known: the box in its hand (each bag's
metadata) and its joints' friction (its fr3.xml).

    .venv/bin/python bench/identify_fr3.py [--bags DIR] [--runs N]

Per recorded run: `sens_core.identification.identify` with the payload only, and with each
joint's friction (`--friction`), against the truth: the mass and centre-of-mass errors, the
estimate's own spread, and the friction found against franky-sim's. Without --bags it
records its own runs first (`sens-campaign --robot fr3 --franky-sim --cases init,opt`, N draws
per case: franky-sim starts with each draw's box). Writes bench/results/identify_fr3.json and
prints a table; nothing is asserted.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import random
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from sens_core.friction import TERMS
from sens_core.identification import IdentificationError, identify
from sens_core.payload import NOMINAL, default_delta
from sens_core.robot import Robot
from sens_experiments.identify import load_run

RESULTS = Path(__file__).resolve().parent / "results" / "identify_fr3.json"
BIN = Path(sys.executable).parent
# franky-sim's FR3 (its fr3.xml: frictionloss, damping, armature), the FR3's description entry.
FRANKY_SIM = Robot("fr3").friction.to_record()


def record(out: Path, runs: int) -> None:
    cmd = [str(BIN / "sens-campaign"), "--robot", "fr3", "--franky-sim"]
    cmd += ["--cases", "init,opt", "--runs", str(runs), "--out", str(out)]
    env = {**os.environ, "ROS_DOMAIN_ID": str(random.SystemRandom().randint(150, 199))}
    subprocess.run(cmd, env=env, check=True)


def one(bag: Path, robot: Robot) -> dict:
    run, metadata = load_run(bag)
    truth = np.array(metadata["payload"].split(), float)
    row = {"bag": f"{bag.parent.name}/{bag.name}", "mass_kg": truth[0]}
    for name, friction in (("payload_only", False), ("with_friction", True)):
        try:
            est = identify(robot, [run], default_delta(NOMINAL), friction=friction)
        except IdentificationError as err:
            row[name] = {"refused": str(err)}
            continue
        row[name] = {
            "mass_error_kg": float(est.payload[0] - truth[0]),
            "mass_std_kg": float(est.std[0]),
            "com_error_mm": float(1e3 * np.linalg.norm(est.payload[1:4] - truth[1:4])),
            "residual_rms_nm": est.residual_rms.tolist(),
            "states": est.states,
        }
        if friction:
            row[name]["friction"] = {t: est.friction[t].tolist() for t in TERMS}
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bags", type=Path, help="a franky-sim campaign's folder (its bags)")
    parser.add_argument("--runs", type=int, default=3, help="draws per case to record (3)")
    args = parser.parse_args()
    missing = [m for m in ("pylibfranka", "franky_sim") if importlib.util.find_spec(m) is None]
    if args.bags is None and missing:
        print(f"skipped: {', '.join(missing)} not installed (pip install pylibfranka franky-sim)")
        return 0
    robot = Robot("fr3")
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.bags
        if folder is None:
            folder = Path(tmp)
            record(folder, args.runs)
        rows = [one(bag, robot) for bag in sorted(folder.glob("*/run_*.mcap"))]
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps({"franky_sim": FRANKY_SIM, "runs": rows}, indent=1) + "\n")
    print(f"{'run':22s} {'mass':>6s}  payload only: dm, σm, dc     with friction: dm, σm, dc")
    for row in rows:
        cells = []
        for name in ("payload_only", "with_friction"):
            r = row[name]
            cells.append(
                "refused" if "refused" in r else
                f"{1e3 * r['mass_error_kg']:+7.1f} g {1e3 * r['mass_std_kg']:5.1f} g "
                f"{r['com_error_mm']:5.1f} mm"
            )  # fmt: skip
        print(f"{row['bag']:22s} {row['mass_kg']:6.3f}  {cells[0]:28s}  {cells[1]}")
    fits = [r["with_friction"]["friction"] for r in rows if "friction" in r["with_friction"]]
    for term in TERMS:
        if fits:
            found = np.median([f[term] for f in fits], axis=0)
            print(f"{term:9s} median found {np.round(found, 3).tolist()}")
            print(f"{'':9s} franky-sim   {FRANKY_SIM[term]}")
    refused = [r["with_friction"]["refused"] for r in rows if "refused" in r["with_friction"]]
    if refused:
        print(f"friction fit refused for {len(refused)} of {len(rows)} runs: {refused[0]}")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
