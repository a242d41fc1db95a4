"""`sens-campaign`: the paper's Monte Carlo experiments, in process (MuJoCo + the controller core).

Per case (INIT / OPT, with and without integral action, optionally with 5 s of extra time
after t_f), N payloads drawn uniformly inside the ellipsoid (11) with a seed, the same draws
for every case. Each run is MuJoCo with the true payload, driven by the controller node's
own core (`sens_controller.execution.TorqueController`, the one control law at p_c) on the
planned trajectory; the errors are measured at t̄ like the controller reports them. Runs are
spread over local worker processes; Ctrl-C keeps the runs done so far.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from functools import cache
from pathlib import Path

import numpy as np

from panda_sim.mujoco_model import PandaSim
from sens_controller.execution import RUNNING, ControllerConfig, TorqueController
from sens_planner.control_law import Gains
from sens_planner.payload import UncertainPayload
from sens_planner.planner import Planner, PlannerConfig, PlanningError
from sens_planner.recording import run_metadata, write_run
from sens_planner.robot import READY_JOINTS
from sens_planner.trajectory import PRESETS, Trajectory, TrajectorySpec

from .report import write_report
from .tubes import coverage, predicted_tubes

STEP_NS = 1_000_000
SAVE_EVERY = 5  # every 5th step (5 ms) of a run is kept for the figures and the tube check


@dataclass(frozen=True)
class Case:
    name: str
    method: str  # "init" | "opt"
    integral: bool
    extra_time: float = 0.0  # s tracked after t_f


CASES = {
    c.name: c
    for c in [
        Case("init", "init", False),
        Case("opt", "opt", False),
        Case("init_i", "init", True),
        Case("opt_i", "opt", True),
        Case("init_i_5s", "init", True, 5.0),
        Case("opt_i_5s", "opt", True, 5.0),
    ]
}
DEFAULT_CASES = ("init", "opt", "init_i", "opt_i")


@dataclass
class RunResult:
    case: str
    sample: int
    payload: list
    position_error: list  # r_e - r_d at t̄, m, base frame
    velocity_error: list  # v_e - v_d at t̄, m/s
    t: np.ndarray  # saved times, s
    ee: np.ndarray  # (n, 6) r_e, v_e
    tau: np.ndarray  # (n, 7)


def plan_case(case: Case, spec: TrajectorySpec, q0, solver: str, log) -> tuple[Trajectory, dict]:
    """The case's trajectory, planned for its gains, and its predicted tubes (1 kHz)."""
    planner = Planner(PlannerConfig(gains=Gains.paper(case.integral)))
    result = planner.plan(spec, q0, case.method, solver)
    ev = result.evaluation
    log(
        f"  {case.name}: norm {ev.norm:.3e} (INIT {result.init_evaluation.norm:.3e}), "
        f"{result.solve_seconds:.1f} s"
    )
    tubes = predicted_tubes(ev, spec)
    return result.trajectory, tubes


@cache
def _worker_sim() -> PandaSim:
    return PandaSim()


@cache
def _worker_controller(integral: bool, extra_time: float) -> TorqueController:
    """One controller per configuration and worker: building one costs ~75 ms, a run ~300."""
    config = ControllerConfig(gains=Gains.paper(integral), extra_time=extra_time)
    return TorqueController(config)


def simulate_run(
    case: Case,
    traj: Trajectory,
    sample: int,
    payload: np.ndarray,
    bag: Path | None = None,
    seed: int = 0,
) -> RunResult:
    """One run: MuJoCo with `payload`, the controller core with the nominal model.

    With `bag`, the whole 1 kHz run is recorded there as the live nodes publish it.
    """
    sim = _worker_sim()
    controller = _worker_controller(case.integral, case.extra_time)
    controller.reset()
    sim.set_payload(payload)
    sim.reset(traj.start_joints)
    controller.update(-STEP_NS, sim.q, sim.v)  # the state at rest before the start
    run = controller.start(traj)
    qs, vs, taus, refs, ees = [], [], [], [], []
    k = 0
    while run.status == RUNNING:
        q, v = sim.q, sim.v
        tau, ref, ee = controller.update(k * STEP_NS, q, v)
        for rows, row in ((qs, q), (vs, v), (taus, tau), (refs, ref), (ees, ee)):
            rows.append(row)
        sim.step(tau)
        k += 1
    outcome = run.outcome
    if not outcome.success:
        raise RuntimeError(f"{case.name} sample {sample}: {outcome.message}")
    ees, taus = np.array(ees), np.array(taus)
    if bag is not None:
        qs.append(sim.q)
        vs.append(sim.v)
        meta = run_metadata(
            case.name,
            traj.spec.target,
            traj.spec.tbar,
            payload,
            sample,
            seed,
            method=case.method,
            integral=case.integral,
            extra_time=case.extra_time,
        )
        t = np.arange(len(qs)) * STEP_NS * 1e-9
        write_run(bag, t, np.array(qs), np.array(vs), taus, np.array(refs), ees, meta)
    return RunResult(
        case.name,
        sample,
        payload.tolist(),
        outcome.position_error.tolist(),
        outcome.velocity_error.tolist(),
        ees[::SAVE_EVERY, 0],
        ees[::SAVE_EVERY, 1:],
        taus[::SAVE_EVERY],
    )


def _case_summary(case: Case, runs: list[RunResult], tubes: dict) -> dict:
    pos = np.linalg.norm([r.position_error for r in runs], axis=1)
    vel = np.linalg.norm([r.velocity_error for r in runs], axis=1)
    fraction, excess = coverage(runs, tubes, slice(0, 3))
    return {
        "case": case.name,
        "method": case.method,
        "integral": case.integral,
        "extra_time": case.extra_time,
        "runs": len(runs),
        "position_error_mean": float(pos.mean()),
        "position_error_std": float(pos.std()),
        "position_error_max": float(pos.max()),
        "velocity_error_mean": float(vel.mean()),
        "velocity_error_max": float(vel.max()),
        "norm": tubes["norm"],
        "tube_radius_tbar": tubes["tube_at_tbar"][:3].tolist(),
        "tube_coverage_xyz": fraction.tolist(),
        "tube_worst_violation_m": float(excess.max()),
    }


def run_campaign(args, log=print) -> dict:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    q0 = np.asarray(READY_JOINTS)
    cases = [CASES[name] for name in args.cases]
    if args.trajectory:
        base = Trajectory.load(args.trajectory)
        spec, q0 = base.spec, base.start_joints
    else:
        start, _ = Planner().start_pose(q0)
        if args.target is not None:
            spec = TrajectorySpec(start, args.target)
        else:
            spec = TrajectorySpec.preset(args.preset, start)
    samples = UncertainPayload().sample(args.runs, np.random.default_rng(args.seed))
    log(f"planning {len(cases)} cases ...")
    plans = {c.name: plan_case(c, spec, q0, args.solver, log) for c in cases}
    for c in cases:
        plans[c.name][0].save(out / f"{c.name}.traj.json")
        (out / c.name).mkdir(exist_ok=True)
    jobs = [(c, i) for c in cases for i in range(args.runs)]
    results: dict[str, list[RunResult]] = {c.name: [] for c in cases}
    log(f"running {len(jobs)} simulations on {args.workers} workers ...")
    start = time.perf_counter()
    done = 0
    interrupted = False
    # Fresh worker interpreters ("spawn"): a fork of a process that has used rclpy or
    # CasADi threads can crash in the child.
    spawn = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=spawn) as pool:
        futures = [
            pool.submit(
                simulate_run,
                c,
                plans[c.name][0],
                i,
                samples[i],
                out / c.name / f"run_{i:03d}.mcap" if args.record else None,
                args.seed,
            )
            for c, i in jobs
        ]
        try:
            for future in as_completed(futures):
                r = future.result()
                results[r.case].append(r)
                done += 1
                _progress(done, len(jobs), start)
        except KeyboardInterrupt:
            interrupted = True
            for f in futures:
                f.cancel()
            log("\ninterrupted: keeping the runs done so far")
    sys.stderr.write("\n")
    summary = {
        "spec": {
            k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(spec).items()
        },
        "runs_per_case": args.runs,
        "seed": args.seed,
        "interrupted": interrupted,
        "cases": [
            _case_summary(c, sorted(results[c.name], key=lambda r: r.sample), plans[c.name][1])
            for c in cases
            if results[c.name]
        ],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    write_report(out, summary, results, {name: p[1] for name, p in plans.items()})
    return summary


def _progress(done: int, total: int, start: float) -> None:
    """A bar redrawn in place on a terminal; one line per 10 % into a log file."""
    rate = done / max(time.perf_counter() - start, 1e-9)
    eta = (total - done) / rate if rate > 0 else 0
    text = f"{done}/{total} runs, {rate:.1f}/s, {eta:.0f} s left"
    if sys.stderr.isatty():
        filled = int(30 * done / total)
        sys.stderr.write(f"\r  [{'#' * filled}{'.' * (30 - filled)}] {text} ")
    elif done == total or done % max(total // 10, 1) == 0:
        sys.stderr.write(f"  {text}\n")
    sys.stderr.flush()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sens-campaign", description=__doc__.splitlines()[0])
    what = p.add_mutually_exclusive_group()
    what.add_argument(
        "--trajectory", type=Path, help="a sens-plan file: its spec is re-planned per case"
    )
    what.add_argument("--target", nargs=3, type=float, metavar=("X", "Y", "Z"))
    what.add_argument("--preset", choices=sorted(PRESETS), default="traj1")
    p.add_argument(
        "--cases",
        type=lambda s: s.split(","),
        default=list(DEFAULT_CASES),
        help=f"comma-separated, of {', '.join(CASES)} (default {','.join(DEFAULT_CASES)})",
    )
    p.add_argument("--runs", type=int, default=30, help="perturbed runs per case (default 30)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--solver", default="gradient")
    p.add_argument("--workers", type=int, default=2, help="local worker processes")
    p.add_argument("--out", type=Path, default=Path("bags/campaign"))
    p.add_argument(
        "--no-record",
        dest="record",
        action="store_false",
        help="do not write one MCAP bag per run under OUT/<case>/",
    )
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    unknown = [c for c in args.cases if c not in CASES]
    if unknown:
        parser.error(f"unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}")
    if args.runs < 1 or args.workers < 1:
        parser.error("--runs and --workers must be at least 1")
    try:
        summary = run_campaign(args, log=lambda *a: print(*a, file=sys.stderr, flush=True))
    except (PlanningError, ValueError) as err:
        print(f"sens-campaign: error: {err}", file=sys.stderr)
        return 2
    print((Path(args.out) / "report.md").read_text())
    return 1 if summary["interrupted"] else 0


if __name__ == "__main__":
    sys.exit(main())
