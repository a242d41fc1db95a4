"""sens-identify: the payload a robot carried, from recorded runs (sens_core.identification).

    sens-identify BAG... [--robot ARM] [--friction] [--lowpass HZ] [--tare FILE] [--json]
        [--out FILE]
    sens-identify --excite --robot ARM [--robot-ip HOST] [--runs N] [--record DIR] [...]

Each bag is one run of one payload, on any plant (whatever recorded /joint_states and the
/effort_commands that answered them: the MuJoCo sim, franky-sim, a real arm). Prints the
estimate and its standard deviations, the directions the data left poorly known, and what
makes the data weak (too short, clipped, joints too slow); `--json` prints one object instead
(`payload` and `std` in the payload layout, and `friction` when asked). `--friction`
estimates each joint's Coulomb and viscous friction and armature jointly with the payload
(a plant with friction: franky-sim, a real arm), so friction does not bias it. `--lowpass HZ`
fits the runs low-passed at that cutoff, for noisy sensors (a real arm, the sim with
`sensor_noise`; 20 Hz: docs/identification.md). `--tare FILE` subtracts a body the hand carries
beside the box (FILE: a payload file of it, e.g. what runs with a known calibration box found
beyond that box): a hand that differs from the arm's description (a real one, franky-sim's)
is read as payload otherwise. `--out` writes
a payload file (YAML): the nominal, its standard deviations and covariance, the friction
when estimated, the robot, and the bags it came from. Nothing is written when the data is
refused.

With `--excite` it records its own runs first, on the running stack's arm (sens-bringup
--robot ARM --robot-ip HOST ...; with `--robot-ip HOST`, a controller of its own owns the arm
at HOST instead: a real one, or a `sens-fr3-sim`): the payload's excitation (`sens-plan
--excite`) planned from the ready pose, run `--runs` times (default 2) by `sens-campaign
--robot-ip HOST --cases excite [--attach]` (a slow, checked joint move to the start before each
run), into
`--record DIR` (default a temporary folder, kept: its path is printed); then it
identifies from those bags. `sens-plan --payload-file FILE` plans with the result.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

from sens_core.environment import configure
from sens_core.friction import TERMS
from sens_core.identification import (
    IdentificationError,
    RunData,
    identify,
    in_dynamic,
    without_tare,
)
from sens_core.limits import Range, argument
from sens_core.payload import NOMINAL, PARAM_NAMES, default_delta
from sens_core.payload_file import covariance, read_payload_file
from sens_core.robot import DEFAULT_ROBOT, Robot
from sens_ros.bag_reader import read_run
from sens_ros.recording import BagError

from .errors import RunFailed

STATES, COMMANDS = "/joint_states", "/effort_commands"
# A bag's `payload` metadata is the truth of a simulated draw: bags of one identification
# must agree on it (to this, relative).
SAME_PAYLOAD_REL = 1e-9


def load_run(path: Path) -> tuple[RunData, dict]:
    """The states of a bag, each with the command that answered it (NaN where none did)."""
    run = read_run(path, topics=[STATES, COMMANDS])
    topics = run["topics"]
    if STATES not in topics:
        raise BagError(f"{path}: no {STATES}")
    if COMMANDS not in topics or not len(topics[COMMANDS]["stamp_ns"]):
        raise BagError(f"{path}: no {COMMANDS}: the torques the robot got are needed")
    states, commands = topics[STATES], topics[COMMANDS]
    q, v = (np.asarray(states[k], dtype=float) for k in ("position", "velocity"))
    if q.ndim != 2 or v.shape != q.shape:
        raise BagError(f"{path}: joint states of different sizes")
    u = np.full_like(q, np.nan)
    row = {int(s): i for i, s in enumerate(states["stamp_ns"])}
    data = commands["data"]
    if not isinstance(data, np.ndarray) or data.shape[1:] != q.shape[1:]:
        raise BagError(f"{path}: commands of another size than the joint states")
    for stamp, tau in zip(commands["stamp_ns"], data, strict=True):
        if int(stamp) in row:
            u[row[int(stamp)]] = tau
    if np.all(np.isnan(u)):
        raise BagError(
            f"{path}: no command carries the stamp of a recorded state (a recording from "
            "before commands were stamped cannot be matched to its states)"
        )
    for name, values in (("joint states", np.hstack([q, v])), ("commands", data)):
        if not np.all(np.isfinite(values)):
            raise BagError(f"{path}: non-finite values in its {name}")
    return RunData(np.asarray(states["stamp_ns"]), q, v, u), run["metadata"]


def _one_robot(paths, metadata: list[dict], robot: str | None) -> str:
    arms = {m.get("robot", DEFAULT_ROBOT) for m in metadata}
    if len(arms) > 1:
        raise ValueError(f"the bags are of different robots: {sorted(arms)}")
    recorded = arms.pop()
    if robot is not None and robot != recorded:
        raise ValueError(f"--robot {robot}, but the bags were recorded on {recorded}")
    payloads = [
        (path, np.array(m["payload"].split(), float))
        for path, m in zip(paths, metadata, strict=True)
        if "payload" in m
    ]
    for path, p in payloads:
        if not np.allclose(p, payloads[0][1], rtol=SAME_PAYLOAD_REL, atol=0):
            raise ValueError(f"{path} was recorded with another payload than {payloads[0][0]}")
    return recorded


def _report(estimate, robot: str, files) -> str:
    lines = [f"payload of {len(files)} run(s) on {robot}, {estimate.states} states:"]
    for name, value, std in zip(PARAM_NAMES, estimate.payload, estimate.std, strict=True):
        lines.append(f"  {name:4s} {value:+.6g} ± {std:.2g}")
    rms = " ".join(f"{r:.3g}" for r in estimate.residual_rms)
    lines.append(f"residual per joint (N·m, rms): {rms}")
    if estimate.consistent_by_constraint:
        lines.append("least squares gave a non-physical body: fitted among physical ones")
    if estimate.friction is not None:
        lines.append("friction per joint (value ± std):")
        for term in TERMS:
            values = zip(estimate.friction[term], estimate.friction[f"{term}_std"], strict=True)
            cells = ("—" if np.isnan(v) else f"{v:.3g}±{s:.1g}" for v, s in values)
            lines.append(f"  {term:8s} " + "  ".join(cells))
    for direction in estimate.poorly_excited:
        lines.append(f"poorly excited: {direction}")
    for warning in estimate.warnings:
        lines.append(f"warning: {warning}")
    return "\n".join(lines)


def payload_file(estimate, robot: str, files) -> dict:
    """What --out writes: the payload file (YAML)."""
    return {
        "robot": robot,
        "payload": {n: float(v) for n, v in zip(PARAM_NAMES, estimate.payload, strict=True)},
        "std": {n: float(v) for n, v in zip(PARAM_NAMES, estimate.std, strict=True)},
        "covariance": estimate.covariance.tolist(),
        **({"friction": estimate.as_dict()["friction"]} if estimate.friction is not None else {}),
        "identified_from": [str(f) for f in files],
    }


def record_excitation(robot: str, host: str | None, runs: int, folder: Path) -> Path:
    """The folder of `runs` recorded runs of the payload's excitation on the arm at `host`
    (None: the running stack's) by the robot path of sens-campaign (a joint move to the start
    before each)."""
    from .campaign import run_campaign  # the nodes' clients: only for --excite
    from .config import ROBOT_PATH, CampaignConfig
    from .ros_campaign import StackError

    config = CampaignConfig(
        robot=robot, cases=("excite",), runs=runs, path=ROBOT_PATH, robot_ip=host or "",
        attach=host is None, out=folder,
    )  # fmt: skip
    try:
        summary = run_campaign(config, log=lambda line: print(line, file=sys.stderr))
    except StackError as err:
        raise RunFailed(str(err)) from None
    if summary["failed"]:
        raise RunFailed(f"{len(summary['failed'])} of {runs} runs failed: {summary['failed'][0]}")
    return folder / "excite"


def main(argv=None) -> int:
    configure()
    parser = argparse.ArgumentParser(prog="sens-identify", description=__doc__.splitlines()[0])
    parser.add_argument("bags", nargs="*", type=Path, help="MCAP files, or folders of them")
    parser.add_argument(
        "--excite",
        action="store_true",
        help="record the runs first: the payload's excitation on the arm at --robot-ip",
    )
    parser.add_argument(
        "--robot-ip",
        metavar="HOST",
        help="with --excite: own the arm at HOST (default: the running stack's controller)",
    )
    parser.add_argument(
        "--runs",
        type=argument(Range(1, 20), integer=True),
        default=2,
        help="with --excite: runs of the excitation (default 2)",
    )
    parser.add_argument("--record", type=Path, metavar="DIR", help="with --excite: keep them here")
    parser.add_argument("--robot", help="the arm the bags must be of (default: theirs)")
    parser.add_argument(
        "--friction",
        action="store_true",
        help="estimate each joint's Coulomb, viscous friction and armature with the payload",
    )
    parser.add_argument(
        "--lowpass",
        type=argument(Range(0.0, 500.0, "Hz", low_open=True, high_open=True)),
        metavar="HZ",
        help="fit the runs low-passed at HZ (noisy sensors: a real arm, the sim's sensor_noise; "
        "default: as recorded)",
    )
    parser.add_argument(
        "--tare",
        type=Path,
        metavar="FILE",
        help="subtract this body (a payload file: what the hand adds beside the box)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--out", type=Path, help="write the payload file (YAML) here")
    args = parser.parse_args(argv)
    if args.excite == bool(args.bags):
        parser.error("give BAG..., or --excite (it records its own)")
    if not args.excite and (
        args.record or args.robot_ip or args.runs != parser.get_default("runs")
    ):
        parser.error("--robot-ip, --runs and --record are --excite's")
    if args.excite:
        folder = args.record or Path(tempfile.mkdtemp(prefix="sens_identify_"))
        try:
            args.bags = [
                record_excitation(args.robot or DEFAULT_ROBOT, args.robot_ip, args.runs, folder)
            ]
        except (RunFailed, ValueError) as err:  # PlanningError: no excitation in the limits
            print(f"sens-identify: error: recording the excitation: {err}", file=sys.stderr)
            return 2
        print(f"sens-identify: recorded {args.runs} run(s) in {folder}", file=sys.stderr)
    files = sorted(f for b in args.bags for f in (b.glob("*.mcap") if b.is_dir() else [b]))
    try:
        if not files:
            raise ValueError("no .mcap files given")
        loaded = [load_run(f) for f in files]
        robot = _one_robot(files, [m for _, m in loaded], args.robot)
        runs = [r for r, _ in loaded]
        estimate = identify(
            Robot(robot),
            runs,
            default_delta(NOMINAL),
            friction=args.friction,
            lowpass_hz=args.lowpass,
        )
        if args.tare is not None:
            tare = read_payload_file(args.tare, robot)
            estimate = without_tare(estimate, *in_dynamic(tare.nominal, covariance(tare)))
    except (BagError, IdentificationError, ValueError, KeyError, OSError) as err:
        print(f"sens-identify: error: {err}", file=sys.stderr)
        return 2
    sources = [*files, *([f"tare: {args.tare}"] if args.tare else [])]
    if args.out:
        args.out.write_text(yaml.safe_dump(payload_file(estimate, robot, sources), sort_keys=False))
    if args.json:
        print(json.dumps({"robot": robot, **estimate.as_dict()}))
    else:
        print(_report(estimate, robot, files))
    return 0


if __name__ == "__main__":
    sys.exit(main())
