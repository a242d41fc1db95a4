"""`sens-campaign`: the paper's Monte Carlo experiments, in process or through the ROS 2 nodes.

Per case (INIT / OPT, with and without integral action, optionally with 5 s of extra time
after t_f), N payloads drawn uniformly inside the ellipsoid (11) with a seed, the same draws
for every case. In process, the cases are planned in parallel and each run is MuJoCo with
the true payload, driven by the controller node's own core
(`sens_controller.torque_controller.TorqueController`, the one control law at p_c) on the planned
trajectory, all on local worker processes, or on a Ray cluster with `--ray` (the same
results). With `--ros`, the trajectories come from the planner service and every run goes
through the controller's action against the lockstep sim node, recorded from the live
topics (`ros_campaign.py`); the two paths give the same errors for the same sample. With
`--franky-sim`, the runs go through the nodes on franky-sim (`fr3_campaign.py`). Each path is
a `CampaignPath` (`campaign_path.py`), looked up in `PATHS` by the configuration's `path`. The
errors are measured at t̄ like the controller reports them. Ctrl-C keeps the runs done so far.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, replace
from importlib import import_module
from pathlib import Path

import numpy as np

from sens_core.environment import configure
from sens_core.payload import UncertainPayload
from sens_core.payload_file import friction_model, read_payload_file
from sens_core.robot import Robot
from sens_core.trajectory import Trajectory, TrajectorySpec
from sens_planner.errors import PlanningError

from .campaign_path import CampaignPath, RunBatch
from .cases import Case, resolve_cases
from .config import FRANKY_SIM, IN_PROCESS, ROBOT_PATH, ROS, CampaignConfig, parse
from .errors import RunFailed
from .planning import PlanModel, case_planner
from .progress import progress
from .report import write_report
from .runs import RunResult, tube_markers
from .summary import aggregate_report, aggregate_summaries, case_summary

# The paths by name: (module, class). Only the chosen path's module is imported: the ROS ones
# import rclpy.
PATHS = {
    IN_PROCESS: ("pool_campaign", "PoolPath"),
    ROS: ("ros_campaign", "LockstepPath"),
    FRANKY_SIM: ("fr3_campaign", "FrankySimPath"),
    ROBOT_PATH: ("robot_campaign", "RobotPath"),
}


def campaign_path(name: str) -> type[CampaignPath]:
    """The implementation of the path named `name` (a key of PATHS)."""
    module, cls = PATHS[name]
    return getattr(import_module(f".{module}", __package__), cls)


def _specs(config: CampaignConfig) -> tuple[list[tuple[Path, TrajectorySpec]], np.ndarray]:
    """(output folder, spec) of every target of the campaign, and the start joints."""
    planner = case_planner(False, model=PlanModel(config.robot))
    out, q0 = config.out, planner.robot.ready_joints
    tilt = {} if config.max_tilt is None else {"max_tilt": np.radians(config.max_tilt)}
    if config.trajectory:
        base = Trajectory.load(config.trajectory)
        if base.robot != config.robot:
            raise ValueError(
                f"{config.trajectory} is for robot {base.robot!r}, not {config.robot!r}"
            )
        return [(out, replace(base.spec, **tilt))], base.start_joints
    start, _ = planner.start_pose(q0)
    if config.random_targets:
        targets = planner.random_targets(config.random_targets, config.target_seed, q0)
        return [
            (out / f"target_{k:02d}", TrajectorySpec(start, t, **tilt))
            for k, t in enumerate(targets, 1)
        ], q0
    if config.target is not None:
        return [(out, TrajectorySpec(start, config.target, **tilt))], q0
    return [(out, TrajectorySpec.preset(config.preset, start, **tilt))], q0


def run_campaign(config: CampaignConfig, log=print) -> dict:
    """Plan every case of every target, run them all, write summaries, reports and bags.

    Returns the summary (of the one target, or the aggregate over several)."""
    cases = resolve_cases(config.cases, config.objective)
    payload = UncertainPayload()
    if config.payload_file is not None:
        if config.attach:  # that stack's planner and controller have a nominal of their own
            raise ValueError("--payload-file starts its own stack: drop --attach")
        payload = read_payload_file(config.payload_file, config.robot)
    # the friction model's nominal: an identification's, or (None) the description's
    compensate = config.friction_compensation
    friction = friction_model(
        config.payload_file, config.uncertain, Robot(config.robot), compensate
    )
    model = PlanModel(config.robot, payload, config.uncertain, friction, compensate)
    units, q0 = _specs(config)  # unit u: one target's campaign, in its own folder
    path = campaign_path(config.path)(config, model, log)
    if path.draws_payloads:
        samples = payload.sample(config.runs, np.random.default_rng(config.seed))
    else:  # the box in the robot's hand: recorded as the nominal
        samples = np.tile(payload.nominal, (config.runs, 1))
    keys = [(u, c) for u in range(len(units)) for c in cases]
    jobs = [(u, c, i) for u, c in keys for i in range(config.runs)]
    for u, c in keys:
        (units[u][0] / c.name).mkdir(parents=True, exist_ok=True)
    bags = {
        (u, c.name, i): units[u][0] / c.name / f"run_{i:03d}.mcap" if config.record else None
        for u, c, i in jobs
    }
    log(f"planning {len(keys)} trajectories {path.where} ...")
    with path:
        plans = {}
        for key, (traj, tubes, line) in path.plan(keys, [spec for _, spec in units], q0):
            plans[key] = (traj, tubes)
            log(line if len(units) == 1 else f"  target {key[0] + 1}{line[1:]}")
            traj.save(units[key[0]][0] / f"{key[1]}.traj.json")
        markers = {key: tube_markers(tubes, traj) for key, (traj, tubes) in plans.items()}
        runs = path.runs(jobs, RunBatch(plans, markers, samples, bags, config.seed))
        log(path.running(len(jobs)))
        results, failures, interrupted = _collect(runs, plans, len(jobs), path.cancel)
    if interrupted:
        log("\ninterrupted: keeping the runs done so far")
    summaries = []
    for u, (out, spec) in enumerate(units):
        mine = {c.name: sorted(results[u, c.name], key=lambda r: r.sample) for c in cases}
        summary = {
            "spec": {
                k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(spec).items()
            },
            "path": path.name,
            "uncertain": config.uncertain,
            # the plant's joint friction (franky-sim always has its own)
            "plant_friction": path.plant_friction,
            # the controllers' law compensated the joints' friction (the plans are for it)
            "friction_compensation": config.friction_compensation,
            # the MuJoCo plant's state as the arm's sensors report it
            "sensor_noise": config.sensor_noise,
            "runs_per_case": config.runs,
            "seed": config.seed,
            "interrupted": interrupted,
            # runs that did not complete, with the reason; not in the figures
            "failed": [f for f in failures if f["target"] == u],
            "cases": [
                case_summary(c, mine[c.name], plans[u, c.name][1]) for c in cases if mine[c.name]
            ],
        }
        (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
        write_report(out, summary, mine, {c.name: plans[u, c.name][1] for c in cases})
        summaries.append(summary)
    if len(units) == 1:
        return summaries[0]
    aggregate = aggregate_summaries(summaries, [c.name for c in cases])
    out = config.out
    (out / "summary.json").write_text(json.dumps(aggregate, indent=1) + "\n")
    (out / "report.md").write_text(aggregate_report(aggregate))
    return aggregate


def _collect(runs, plans, n_jobs: int, cancel):
    """(results per target and case, failures, interrupted) of the runs, with progress; on
    Ctrl-C, `cancel()` (the path's) and what finished so far."""
    results: dict[tuple, list[RunResult]] = {key: [] for key in plans}
    failures: list[dict] = []
    start = time.perf_counter()
    try:
        for done, ((u, c, i), outcome) in enumerate(runs, 1):
            if isinstance(outcome, RunFailed):
                _failed(failures, u, c, i, outcome)
            else:
                results[u, c.name].append(outcome)
            progress(done, n_jobs, start)
    except KeyboardInterrupt:
        cancel()
        return results, failures, True
    return results, failures, False


def _failed(failures: list, target: int, case: Case, sample: int, err: Exception) -> None:
    failures.append({"target": target, "case": case.name, "sample": sample, "reason": str(err)})
    sys.stderr.write(f"\n  {case.name} sample {sample} failed: {err}\n")


def main(argv=None) -> int:
    configure()  # the process's environment first (sens_core.environment)
    config = parse(argv)
    try:
        summary = run_campaign(config, log=lambda *a: print(*a, file=sys.stderr, flush=True))
    except (PlanningError, ValueError, RuntimeError) as err:
        print(f"sens-campaign: error: {err}", file=sys.stderr)
        return 2
    print((config.out / "report.md").read_text())
    return 1 if summary["interrupted"] else 0


if __name__ == "__main__":
    sys.exit(main())
