"""Identification on franky-sim, where the truth is known: the box in its hand (each bag's
metadata) and its joints' friction (its fr3.xml).

    .venv/bin/python bench/identify_fr3.py [--bags DIR] [--runs N] [--cases C] [--tare-runs K]
        [--out FILE]

Per recorded run (one box each): `sens_core.identification.identify` with the payload only,
and with each joint's friction (`--friction`), against the truth: the mass, centre-of-mass and
inertia-about-the-CoM errors (Frobenius, relative), whether the estimate is physical and the
truth inside its 95 % ellipsoid, the estimate's own spread, and the friction found against
franky-sim's. Without --bags it records its own runs first (`sens-campaign --robot fr3
--franky-sim --cases C`, default init,opt; `excite`: the payload's excitation, sens-plan
--excite; N draws per case: franky-sim starts with each draw's box). With `--tare-runs K`,
first K excitation runs on a franky-sim with the nominal box (known: a calibration box), and
each friction fit also less what they found beyond that box (`with_friction_tare`:
franky-sim's hand differs from the description's). Writes
bench/results/identify_fr3.json (or --out) and prints a table; nothing is asserted.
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
from scipy.stats import chi2

from sens_core.friction import TERMS
from sens_core.identification import (
    IdentificationError,
    dynamic_parameters,
    identify,
    in_dynamic,
    without_tare,
)
from sens_core.payload import NOMINAL, default_delta, inertia_matrix, physical_violation
from sens_core.robot import Robot
from sens_experiments.identify import load_run

RESULTS = Path(__file__).resolve().parent / "results" / "identify_fr3.json"
BIN = Path(sys.executable).parent
# franky-sim's FR3 (its fr3.xml: frictionloss, damping, armature), the FR3's description entry.
FRANKY_SIM = Robot("fr3").friction.to_record()


def record(out: Path, runs: int, cases: str) -> None:
    cmd = [str(BIN / "sens-campaign"), "--robot", "fr3", "--franky-sim"]
    cmd += ["--cases", cases, "--runs", str(runs), "--out", str(out)]
    env = {**os.environ, "ROS_DOMAIN_ID": str(random.SystemRandom().randint(150, 199))}
    subprocess.run(cmd, env=env, check=True)


def record_tare(folder: Path, runs: int) -> tuple[np.ndarray, np.ndarray]:
    """What franky-sim's hand adds to a box, in dynamic parameters, and its covariance: `runs`
    excitation runs with the nominal box (known) on one franky-sim (`sens-identify --excite
    --friction --robot-ip HOST`), identified less that box. (An empty hand cannot be the tare:
    the controller's nominal must be a body, and a 2 kg nominal on an empty hand is 20 N of
    gravity wrong.)"""
    from sens_bridge.fr3_sim import start_franky_sim
    from sens_core.payload_file import covariance, read_payload_file
    from sens_core.processes import stop

    sim, host = start_franky_sim(folder, [])
    try:
        cmd = [str(BIN / "sens-identify"), "--excite", "--robot", "fr3", "--robot-ip", host]
        cmd += ["--runs", str(runs), "--friction", "--out", str(folder / "known.yaml")]
        cmd += ["--record", str(folder / "known")]
        env = {**os.environ, "ROS_DOMAIN_ID": str(random.SystemRandom().randint(150, 199))}
        subprocess.run(cmd, env=env, check=True)
    finally:
        stop(sim)
    known = read_payload_file(folder / "known.yaml", "fr3")
    pi, cov_pi = in_dynamic(known.nominal, covariance(known))
    return pi - dynamic_parameters(NOMINAL), cov_pi  # the box is known exactly


def one(bag: Path, robot: Robot, tare=None) -> dict:
    run, metadata = load_run(bag)
    truth = np.array(metadata["payload"].split(), float)
    row = {"bag": f"{bag.parent.name}/{bag.name}", "mass_kg": truth[0]}
    fits = [("payload_only", False, None), ("with_friction", True, None)]
    fits += [("with_friction_tare", True, tare)] if tare is not None else []
    for name, friction, less in fits:
        try:
            est = identify(robot, [run], default_delta(NOMINAL), friction=friction)
            est = est if less is None else without_tare(est, *less)
        except IdentificationError as err:
            row[name] = {"refused": str(err)}
            continue
        error = est.payload - truth
        inertia = np.linalg.norm(inertia_matrix(est.payload) - inertia_matrix(truth))
        row[name] = {
            "mass_error_kg": float(est.payload[0] - truth[0]),
            "mass_error_rel": float(abs(est.payload[0] / truth[0] - 1)),
            "mass_std_kg": float(est.std[0]),
            "com_error_mm": float(1e3 * np.linalg.norm(est.payload[1:4] - truth[1:4])),
            "inertia_error_rel": float(inertia / np.linalg.norm(inertia_matrix(truth))),
            "physical": physical_violation(est.payload) is None,
            "inside_95": bool(
                error @ np.linalg.solve(est.covariance, error) <= chi2.ppf(0.95, len(error))
            ),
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
    parser.add_argument("--cases", default="init,opt", help="sens-campaign's (init,opt)")
    parser.add_argument("--tare-runs", type=int, default=0, help="empty-hand runs (0: no tare)")
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"(default {RESULTS})")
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
            record(folder, args.runs, args.cases)
        tare = record_tare(Path(tmp), args.tare_runs) if args.tare_runs else None
        bags = sorted(b for b in folder.glob("*/run_*.mcap") if b.parent.name != "tare")
        rows = [one(bag, robot, tare) for bag in bags]
    args.out.parent.mkdir(exist_ok=True)
    summary = {"cases": args.cases, **_figures(rows)}
    text = json.dumps({"franky_sim": FRANKY_SIM, "summary": summary, "runs": rows}, indent=1)
    args.out.write_text(text + "\n")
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
    for name, figures in summary.items():
        if isinstance(figures, dict):
            print(f"{name}: {figures}")
    print(f"wrote {args.out}")
    return 0


def _figures(rows: list[dict]) -> dict:
    """The brief's figures over the boxes, for each fit: worst mass (relative), CoM (mm) and
    inertia (relative) errors, and how many were physical and had the truth inside their 95 %
    ellipsoid."""
    out = {}
    for name in ("payload_only", "with_friction", "with_friction_tare"):
        fits = [r[name] for r in rows if name in r and "refused" not in r[name]]
        if fits:
            out[name] = {
                "boxes": len(fits),
                "mass_error_rel_max": max(f["mass_error_rel"] for f in fits),
                "com_error_mm_max": max(f["com_error_mm"] for f in fits),
                "inertia_error_rel_max": max(f["inertia_error_rel"] for f in fits),
                "inertia_error_rel_median": float(
                    np.median([f["inertia_error_rel"] for f in fits])
                ),
                "physical": sum(f["physical"] for f in fits),
                "inside_95": sum(f["inside_95"] for f in fits),
            }
    return out


if __name__ == "__main__":
    sys.exit(main())
