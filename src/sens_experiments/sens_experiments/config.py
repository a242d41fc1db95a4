"""A campaign's configuration (`CampaignConfig`), and `sens-campaign`'s arguments that give it
(`build_parser`, `parse`): what every campaign path reads instead of the parsed arguments."""

from __future__ import annotations

import argparse
import importlib.util
from dataclasses import dataclass, fields
from pathlib import Path

from sens_core.limits import MAX_TILT_DEG, N_SAMPLES, SEED, Range, argument
from sens_core.parameters import add_flag
from sens_core.trajectory import PRESETS
from sens_planner.parameters import PLANNER

from .cases import CASES, DEFAULT_CASES, PLANNED_HERE

# Where a campaign plans and runs (the summary's `path`): in this process's workers (or on
# Ray), through the ROS 2 nodes on the lockstep sim, through them on franky-sim, or on a robot
# that is never reset (a real arm, or one franky-sim started once).
IN_PROCESS, ROS, FRANKY_SIM, ROBOT_PATH = "in-process", "ros", "franky-sim", "robot"
DESCRIPTION = (
    "`sens-campaign`: the paper's Monte Carlo experiments, in process or through the ROS 2 nodes."
)


@dataclass(frozen=True)
class CampaignConfig:
    """What a campaign plans, where, and how it runs; `sens-campaign`'s options of the same
    names (`path` from --ros, --franky-sim)."""

    robot: str = PLANNER["robot"].default
    # the target: a sens-plan file's spec, a point, N random ones, or a preset
    trajectory: Path | None = None
    target: tuple[float, float, float] | None = None
    random_targets: int | None = None
    target_seed: int = 1
    preset: str = "traj1"
    cases: tuple[str, ...] = DEFAULT_CASES
    objective: str = PLANNER["objective"].default  # of the opt* cases
    max_tilt: float | None = None  # degrees; None: free
    runs: int = 30  # per case
    seed: int = 0  # of the payload draws
    payload_file: Path | None = None  # None: the paper's box
    solver: str = PLANNER["solver"].default
    uncertain: str = PLANNER["uncertain"].default
    path: str = IN_PROCESS
    workers: int = 2  # local processes (or a local Ray instance's CPUs)
    ray: str | None = None  # a Ray cluster's address
    attach: bool = False  # ros: to nodes already running
    sim_priority: int = 0  # franky-sim: its SCHED_FIFO priority (0: normal scheduling)
    robot_ip: str | None = None  # robot: the arm's address
    operator: bool = False  # robot: wait for the operator's box change before each run
    plant_friction: bool = False  # MuJoCo's joints with the arm's friction
    friction_compensation: bool = False  # the controllers' law compensates the friction
    sensor_noise: bool = False  # MuJoCo's state through the arm's sensors
    out: Path = Path("bags/campaign")
    record: bool = True  # one bag per run

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> CampaignConfig:
        """The configuration of `build_parser`'s parsed arguments."""
        given = vars(args)
        path = (
            ROBOT_PATH if args.robot_ip
            else FRANKY_SIM if args.franky_sim
            else ROS if args.ros
            else IN_PROCESS
        )  # fmt: skip
        same = {f.name for f in fields(cls)} - {"path", "cases", "target"}
        target = None if args.target is None else tuple(args.target)
        return cls(path=path, cases=tuple(args.cases), target=target, **{k: given[k] for k in same})


def build_parser() -> argparse.ArgumentParser:
    d = CampaignConfig  # the defaults
    p = argparse.ArgumentParser(prog="sens-campaign", description=DESCRIPTION)
    what = p.add_mutually_exclusive_group()
    what.add_argument(
        "--trajectory", type=Path, help="a sens-plan file: its spec is re-planned per case"
    )
    what.add_argument("--target", nargs=3, type=float, metavar=("X", "Y", "Z"))
    add_flag(p, PLANNER["robot"], "--robot")
    what.add_argument("--preset", choices=sorted(PRESETS), default=d.preset)
    what.add_argument(
        "--random-targets",
        type=argument(Range(1, 1000), integer=True),
        metavar="N",
        help="N reachable targets drawn at random (seed --target-seed), one campaign each in "
        "OUT/target_NN/, all planned and run on the same workers; OUT/summary.json and "
        "OUT/report.md aggregate them",
    )
    p.add_argument(
        "--cases",
        type=lambda s: s.split(","),
        default=list(d.cases),
        help=f"comma-separated, of {', '.join(CASES)} (default {','.join(d.cases)})",
    )
    p.add_argument(
        "--max-tilt",
        type=argument(MAX_TILT_DEG),
        metavar="DEG",
        help="keep the EE z-axis within DEG of its start direction (default: free)",
    )
    count, seed = argument(N_SAMPLES, integer=True), argument(SEED, integer=True)
    p.add_argument(
        "--runs", type=count, default=d.runs, help=f"perturbed runs per case (default {d.runs})"
    )
    p.add_argument("--seed", type=seed, default=d.seed, help="seed of the payload draws")
    p.add_argument(
        "--payload-file",
        type=Path,
        metavar="FILE",
        help="plan for this file's nominal payload and draw the runs' payloads in its "
        "ellipsoid (YAML, as sens-identify --out writes it; default: the paper's box); with "
        "--uncertain payload+friction or --friction-compensation its joints' friction (if "
        "any) is the model's nominal",
    )
    p.add_argument(
        "--target-seed", type=seed, default=d.target_seed, help="seed of --random-targets"
    )
    add_flag(p, PLANNER["solver"], "--solver")  # the planner's parameters of these names
    add_flag(
        p,
        PLANNER["objective"],
        "--objective",
        help="OPT objective of the opt* cases (opt_wc* always use the paper's worst case)",
    )
    p.add_argument(
        "--workers",
        type=argument(Range(1, 64), integer=True),
        default=d.workers,
        help=f"local worker processes (default {d.workers})",
    )
    p.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="run on the Ray cluster at ADDRESS (HOST:PORT of its GCS, or auto), or on a Ray "
        "instance started here with --workers CPUs (local)",
    )
    p.add_argument(
        "--ros",
        action="store_true",
        help="plan and run through the ROS 2 nodes (started here, lockstep sim), recording the "
        "live topics",
    )
    p.add_argument(
        "--attach",
        action="store_true",
        help="with --ros: use the nodes already running (sens-bringup, lockstep) on this "
        "ROS_DOMAIN_ID instead of starting them; with --robot-ip: the controller of the "
        "stack already running there (sens-bringup --robot-ip HOST)",
    )
    p.add_argument(
        "--franky-sim",
        action="store_true",
        help="with --robot fr3: plan here, run through the controller and bridge nodes on "
        "franky-sim (the FR3 over the libfranka protocol), one simulator per run with the "
        "run's payload in its hand, recording the live topics",
    )
    p.add_argument(
        "--sim-priority",
        type=int,
        default=d.sim_priority,
        metavar="N",
        help="with --franky-sim: run the simulator under SCHED_FIFO N where permitted (it "
        "stands in for the robot's own controller, which has a computer of its own; "
        "default 0: normal scheduling)",
    )
    p.add_argument(
        "--robot-ip",
        metavar="HOST",
        help="run the cases on the arm at HOST, never reset (the paper's real-robot protocol): "
        "one controller owns it, a slow, checked joint move brings it to each run's start; "
        "the box in its hand is the payload (a franky-sim at HOST started once: the same)",
    )
    p.add_argument(
        "--operator",
        action="store_true",
        help="with --robot-ip: before each run, wait for the operator to change the box and "
        "press Enter",
    )
    add_flag(
        p,
        PLANNER["uncertain"],
        "--uncertain",
        help="what the plans are robust to and the tubes bound: the payload (the paper: a "
        "frictionless model), or the payload and each joint's Coulomb friction (the arm's "
        "friction in the model)",
    )
    p.add_argument(
        "--plant-friction",
        action="store_true",
        help="MuJoCo's joints with the arm's friction (Coulomb, viscous, armature of its "
        "description entry), in process or with --ros; franky-sim has its own",
    )
    add_flag(
        p,
        PLANNER["friction_compensation"],
        "--friction-compensation",
        help="the controllers' law compensates the joints' friction (the --payload-file's "
        "friction: when it has one, else the arm's description entry), and the plans are "
        "made for that law",
    )
    p.add_argument(
        "--sensor-noise",
        action="store_true",
        help="MuJoCo's state as the arm's sensors report it (encoder counts and noise, velocity "
        "and joint torque noise of its description entry), in process or with --ros",
    )
    p.add_argument("--out", type=Path, default=d.out)
    p.add_argument(
        "--no-record",
        dest="record",
        action="store_false",
        help="do not write one MCAP bag per run under OUT/<case>/",
    )
    return p


def parse(argv=None) -> CampaignConfig:
    """`sens-campaign ARGV`'s configuration; options that do not go together are a usage
    error (exit 2)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    unknown = [c for c in args.cases if c not in CASES]
    if unknown:
        parser.error(f"unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}")
    if args.attach and not (args.ros or args.robot_ip):
        parser.error("--attach needs --ros or --robot-ip")
    here = [c for c in args.cases if c in PLANNED_HERE]
    if here and args.ros:
        parser.error(f"--cases {','.join(here)} is planned here: not with --ros (the service)")
    if args.operator and not args.robot_ip:
        parser.error("--operator needs --robot-ip")
    if args.robot_ip and (args.ros or args.franky_sim or args.ray):
        parser.error("--robot-ip runs on that robot: not with --ros, --franky-sim or --ray")
    if args.attach and args.friction_compensation:
        parser.error("--friction-compensation starts its own stack: drop --attach")
    for on, option in (
        (args.plant_friction, "--plant-friction"),
        (args.sensor_noise, "--sensor-noise"),
    ):
        if on and (args.franky_sim or args.attach or args.robot_ip):
            parser.error(f"{option} is for the MuJoCo plant this campaign starts")
    if args.ray and args.ros:
        parser.error("--ray is for the in-process runs; --ros runs through the one node stack")
    if args.sim_priority and not args.franky_sim:
        parser.error("--sim-priority is for --franky-sim's simulator")
    if not 0 <= args.sim_priority <= 99:
        parser.error(f"--sim-priority must be 0..99, got {args.sim_priority}")
    if args.franky_sim:
        if args.robot != "fr3" or args.ros or args.ray:
            parser.error("--franky-sim needs --robot fr3, and neither --ros nor --ray")
        missing = [m for m in ("pylibfranka", "franky_sim") if importlib.util.find_spec(m) is None]
        if missing:
            parser.error(
                f"--franky-sim needs {', '.join(missing)} (pip install pylibfranka franky-sim)"
            )
    return CampaignConfig.from_args(args)
