"""`sens-plan`: plan an INIT or OPT trajectory from the command line and write it to a file.

`--excite` plans an excitation trajectory for payload identification instead
(sens_planner.excitation): the most information about the payload within every limit of a
plan, ending at rest on the target (default: Traj1's). Bad input ends with one line on
stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sens_core import limits
from sens_core.control_law import PAPER_K_I, Gains
from sens_core.environment import batch, configure
from sens_core.parameters import add_flag
from sens_core.payload import PARAM_NAMES, InvalidPayload, UncertainPayload
from sens_core.payload_file import friction_model, read_payload_file
from sens_core.robot import Robot
from sens_core.trajectory import PRESETS, TBAR_FINAL, TBAR_WAYPOINT, TrajectorySpec

from .config import PlannerConfig, Progress
from .errors import PlanningError
from .evaluation import speed_warning
from .excitation import EXCITE, EXCITE_INFO, excite
from .parameters import PLANNER
from .planner import Planner


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's default prints the usage too)
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="sens-plan", description=__doc__.splitlines()[0])
    where = p.add_mutually_exclusive_group()  # one of them, but for --excite (Traj1's)
    where.add_argument(
        "--target", nargs=3, type=float, metavar=("X", "Y", "Z"), help="EE target, base frame (m)"
    )
    where.add_argument("--preset", choices=sorted(PRESETS), help="the paper's Traj1-3 cases")
    p.add_argument(
        "--start-joints",
        nargs=7,
        type=float,
        metavar="Q",
        help="start configuration (rad; default: the ready pose)",
    )
    p.add_argument("--tbar", choices=[TBAR_FINAL], help="minimise the sensitivity at t_f")
    p.add_argument("--tw", type=float, metavar="T", help="minimise it at t_w = T s instead")
    p.add_argument(
        "--velocity",
        nargs=3,
        type=float,
        metavar=("VX", "VY", "VZ"),
        help="EE velocity at t_w (m/s)",
    )
    add_flag(p, PLANNER["robot"], "--robot")
    for name in ("duration", "segments", "degree"):  # the planner node's parameters
        add_flag(p, PLANNER[name], f"--{name}")
    p.add_argument(
        "--integral", action="store_true", help=f"plan for K_I = {PAPER_K_I:g} (integral action)"
    )
    p.add_argument(
        "--payload-file",
        type=Path,
        metavar="FILE",
        help="the nominal payload and its uncertainty (YAML, as sens-identify --out writes "
        "it; default: the paper's box), and with --uncertain payload+friction or "
        "--friction-compensation its joints' friction, if it has any, as the friction "
        "model's nominal",
    )
    p.add_argument("--method", choices=["init", "opt"], help="INIT or OPT (default opt)")
    p.add_argument(
        "--excite",
        action="store_true",
        help="an excitation trajectory for payload identification: the most information "
        "about the payload over the run (log det of its Fisher information), within the "
        "limits of any plan, from the start joints to the target (default: Traj1's)",
    )
    for name in ("solver", "objective", "uncertain"):
        add_flag(p, PLANNER[name], f"--{name}")
    add_flag(p, PLANNER["friction_compensation"], "--friction-compensation")
    p.add_argument(
        "--max-tilt",
        type=float,
        metavar="DEG",
        help="keep the EE z-axis within DEG of its start direction all along (default: free)",
    )
    for name in ("workers", "time_budget", "max_iterations"):
        add_flag(p, PLANNER[name], f"--{name.replace('_', '-')}")
    p.add_argument(
        "--out",
        type=Path,
        default=Path("trajectory.json"),
        help="trajectory file to write (default trajectory.json)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object, no table")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def spec_from_args(args, start_position: np.ndarray) -> TrajectorySpec:
    preset = PRESETS.get(args.preset, {})
    target = args.target if args.target is not None else preset["target"]  # spec validates
    t_w = args.tw if args.tw is not None else preset.get("t_w")
    if args.tbar is not None and args.tw is not None:
        raise UsageError("give --tbar tf or --tw T, not both")
    kind = TBAR_WAYPOINT if (args.tw is not None or (args.tbar is None and t_w)) else TBAR_FINAL
    velocity = args.velocity if args.velocity is not None else preset.get("velocity")
    if kind == TBAR_FINAL and args.velocity is not None:
        raise UsageError("--velocity goes with --tw")
    return TrajectorySpec(
        start_position=start_position,
        target=target,
        duration=args.duration,
        tbar_kind=kind,
        t_w=t_w if kind == TBAR_WAYPOINT else None,
        velocity=velocity if kind == TBAR_WAYPOINT else None,
        segments=args.segments,
        degree=args.degree,
        max_tilt=None if args.max_tilt is None else np.radians(args.max_tilt),
    )


def check_excite(args) -> None:
    """--excite's own refusals, and the target or preset every other plan needs."""
    if not args.excite:
        if args.target is None and args.preset is None:
            raise UsageError("one of the arguments --target --preset is required")
        return
    if args.target is None and args.preset is None:
        args.preset = "traj1"
    if args.method is not None:
        raise UsageError("--excite is a method of its own: not with --method")
    own = {"solver": "runs SLSQP", "objective": "maximises the payload's information"}
    for name, what in own.items():  # OPT's options: the excitation has its own
        if getattr(args, name) != PLANNER[name].default:
            raise UsageError(f"--{name} is OPT's: --excite {what}")


def run(args) -> dict:
    check_excite(args)
    if args.max_tilt is not None:
        limits.MAX_TILT_DEG.check("--max-tilt", args.max_tilt)
    payload = UncertainPayload()
    if args.payload_file:
        payload = read_payload_file(args.payload_file, args.robot)
    friction = friction_model(
        args.payload_file, args.uncertain, Robot(args.robot), args.friction_compensation
    )
    config = PlannerConfig(
        robot=args.robot,
        gains=Gains.paper(integral=args.integral),
        payload=payload,
        solver=args.solver,
        objective=args.objective,
        time_budget=args.time_budget,
        max_iterations=args.max_iterations,
        workers=args.workers,
        uncertain=args.uncertain,
        # the payload file's identified friction and Coulomb half-widths, where it has them
        friction=friction.nominal,
        coulomb_delta=friction.coulomb_delta,
        friction_compensation=args.friction_compensation,
    )
    with Planner(config) as planner:
        return _plan(args, planner)


def _plan(args, planner: Planner) -> dict:
    q0 = args.start_joints if args.start_joints else planner.robot.ready_joints
    q0 = np.asarray(q0, dtype=float)
    start_position, _ = planner.start_pose(q0)
    spec = spec_from_args(args, start_position)
    log = (lambda *a: None) if (args.quiet or args.json) else _stderr
    if args.excite:
        return _excite(args, planner, spec, q0, log)
    args.method = args.method or "opt"
    log(
        f"planning OPT ({args.objective} objective, {args.solver}, at most "
        f"{args.max_iterations} iterations per local search, {args.time_budget:g} s) ..."
        if args.method == "opt"
        else "planning INIT ..."
    )

    def progress(p: Progress):
        if p.stage == "search":
            log(f"  searched final postures: best start {p.cost:.4f} of INIT  {p.elapsed:6.1f} s")
            return
        log(
            f"  iteration {p.iteration:3d}  {args.objective}/INIT {p.cost:.4f}  "
            f"worst constraint {p.worst_constraint:+.3f}  {p.elapsed:6.1f} s"
        )

    result = planner.plan(spec, q0, args.method, args.solver, progress)
    init_ev, ev = result.init_evaluation, result.evaluation
    path = result.trajectory.save(args.out)
    opt = args.method == "opt"
    return {
        "method": args.method,
        "objective": args.objective,
        "max_tilt_deg": args.max_tilt,
        "tbar": spec.tbar_kind,
        "t_bar": spec.tbar,
        "target": spec.target.tolist(),
        "norm_init": init_ev.norm,
        "norm_opt": ev.norm if opt else None,
        "expected_error_init": init_ev.mean_error,
        "expected_error_opt": ev.mean_error if opt else None,
        "expected_velocity_error_init": init_ev.mean_velocity_error,
        "expected_velocity_error_opt": ev.mean_velocity_error if opt else None,
        "tilt_deg": float(np.degrees(ev.tilt)),
        "tube_radius_init": init_ev.tube_at_tbar[:3].tolist(),
        "tube_radius_opt": ev.tube_at_tbar[:3].tolist() if opt else None,
        "torque_margin": ev.torque_margin,
        "joint_margin": ev.joint_margin,
        "constraints_ok": ev.constraints_ok,
        "speed_peak": result.trajectory.info["speed_peak"],
        "solve_seconds": result.solve_seconds,
        "iterations": result.trajectory.info.get("iterations", 0),
        "trajectory_file": str(path),
        "payload_nominal": planner.config.payload.nominal.tolist(),
        "uncertain": planner.config.uncertain,
        "payload_file": None if args.payload_file is None else str(args.payload_file),
    }


def _excite(args, planner: Planner, spec: TrajectorySpec, q0: np.ndarray, log) -> dict:
    log(f"planning an excitation ({args.time_budget:g} s at most) ...")

    def progress(p: Progress):
        log(
            f"  iteration {p.iteration:3d}  std/INIT {p.cost:.4f} (geometric mean, predicted)  "
            f"worst constraint {p.worst_constraint:+.3f}  {p.elapsed:6.1f} s"
        )

    result = excite(planner, spec, q0, progress)
    traj, ev = result.trajectory, result.evaluation
    path = traj.save(args.out)
    return {
        "method": EXCITE,
        "target": spec.target.tolist(),
        "duration": spec.duration,
        **{k: traj.info[k] for k in EXCITE_INFO},
        "torque_margin": ev.torque_margin,
        "joint_margin": ev.joint_margin,
        "speed_margin": ev.speed_margin,
        "tilt_deg": float(np.degrees(ev.tilt)),
        "trajectory_file": str(path),
        "payload_nominal": planner.config.payload.nominal.tolist(),
        "uncertain": planner.config.uncertain,
        "payload_file": None if args.payload_file is None else str(args.payload_file),
    }


def print_excitation(r: dict) -> None:
    print(f"excitation of {r['duration']:g} s to {r['target']} m")
    print(
        f"log det F (payload information, scaled by the box): {r['information_log_det']:.2f}, "
        f"INIT's {r['information_log_det_init']:.2f}"
    )
    print("predicted std / INIT's per parameter (the same noise):")
    print("  " + "  ".join(f"{n:>7}" for n in PARAM_NAMES))
    print("  " + "  ".join(f"{x:7.4f}" for x in r["predicted_std_ratio"]))
    print(
        f"solve time {r['solve_seconds']:.1f} s ({r['iterations']} iterations, {r['rounds']} "
        f"round(s), {r['scenarios']} payload scenarios); worst margins: torque "
        f"{r['torque_margin']:.1%} of the limit, joints {r['joint_margin']:.3f} rad, speeds "
        f"{r['speed_margin']:.1%} (the worst payloads' peak {r['speed_peak']:.2f} of the "
        f"limits); constraints {'met' if r['constraints_ok'] else 'VIOLATED'}"
    )
    print(f"wrote {r['trajectory_file']}")


def print_table(r: dict) -> None:
    if r["method"] == EXCITE:
        print_excitation(r)
        return
    mm = lambda v: "  ".join(f"{1e3 * x:7.3f}" for x in v)  # noqa: E731
    print(f"t̄ = {r['tbar']} ({r['t_bar']:.3f} s), target {r['target']} m")
    print(f"{'':10} {'mean error':>10} {'norm (14)':>12}   tube radius at t̄ x, y, z [mm]")
    print(
        f"{'INIT':10} {1e3 * r['expected_error_init']:7.3f} mm {r['norm_init']:12.4e}   "
        f"{mm(r['tube_radius_init'])}"
    )
    if r["norm_opt"] is not None:
        print(
            f"{'OPT':10} {1e3 * r['expected_error_opt']:7.3f} mm {r['norm_opt']:12.4e}   "
            f"{mm(r['tube_radius_opt'])}"
        )
        print(
            f"{'OPT/INIT':10} {r['expected_error_opt'] / r['expected_error_init']:10.3f} "
            f"{r['norm_opt'] / r['norm_init']:12.3f}   "
            + "  ".join(
                f"{o / i:7.3f}"
                for o, i in zip(r["tube_radius_opt"], r["tube_radius_init"], strict=True)
            )
        )
    print("mean error: first-order prediction over the payload ellipsoid (uniform draws)")
    print(
        f"solve time {r['solve_seconds']:.1f} s; worst margins: torque {r['torque_margin']:.1%} "
        f"of the limit, joints {r['joint_margin']:.3f} rad; constraints "
        f"{'met' if r['constraints_ok'] else 'VIOLATED'}"
    )
    if r["speed_peak"] > 1.0:
        print(f"WARNING: {speed_warning(r['speed_peak'])}")
    print(f"wrote {r['trajectory_file']}")
    if r["payload_file"]:
        # The law runs at p_c: a controller with another nominal refuses the plan.
        print(
            f"planned for the payload of {r['payload_file']}: run it on a stack started with "
            f"sens-bringup --payload-file {r['payload_file']} (the controller's p_c)"
        )


def _stderr(*parts):
    print(*parts, file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    configure()  # the process's environment first (sens_core.environment)
    batch()  # planning yields to a 1 kHz loop on the same PC (its workers inherit it)
    try:
        args = build_parser().parse_args(argv)
        result = run(args)
    except (UsageError, PlanningError, InvalidPayload, ValueError) as err:
        print(f"sens-plan: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sens-plan: interrupted", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(result))
    else:
        print_table(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
