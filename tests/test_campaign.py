"""The in-process campaign: runs equal the planner's closed loop, and the report is written."""

import json

import numpy as np
import pytest
import yaml
from outside_reader import final_error

from sens_core.control_law import Gains
from sens_core.payload import PARAM_NAMES, UncertainPayload
from sens_core.payload_file import read_payload_file
from sens_core.robot import Robot
from sens_core.trajectory import Trajectory
from sens_experiments.campaign import main as campaign_main
from sens_experiments.campaign import run_campaign
from sens_experiments.cases import CASES
from sens_experiments.config import parse
from sens_experiments.runs import simulate_run
from sens_experiments.summary import aggregate_report, aggregate_summaries
from sens_experiments.tube_check import compare
from sens_experiments.tube_check import main as tubes_main
from sens_ros.bag_reader import read_run


def test_a_campaign_run_is_the_planned_closed_loop_with_the_true_payload(
    closed_loop, tmp_path, capsys
):
    config = parse(["--cases", "init", "--runs", "3", "--workers", "1", "--out", str(tmp_path)])
    summary = run_campaign(config, log=lambda *a: None)
    (case,) = summary["cases"]
    traj = Trajectory.load(tmp_path / "init.traj.json")
    samples = UncertainPayload().sample(3, np.random.default_rng(0))
    loop = closed_loop
    refs = traj.references(loop.dt)
    x0 = np.r_[traj.start_joints, np.zeros(loop.nx - loop.nq)]
    errors = []
    for i, p in enumerate(samples):
        run = simulate_run(CASES["init"], traj, i, p)  # MuJoCo + the controller node's core
        ro = loop.simulate(
            x0,
            refs,
            traj.reference_orientation,
            UncertainPayload().nominal,
            Gains.paper().vector(),
            p=p,
        )
        k = round(traj.duration / loop.dt)
        expected = ro.X[k, :3] - traj.spec.target
        assert np.abs(np.array(run.position_error) - expected).max() <= 1e-9
        errors.append(np.linalg.norm(expected))
    assert np.isclose(case["position_error_mean"], np.mean(errors), rtol=1e-9)
    # Every run stays inside the predicted tube at t̄ for these small perturbations.
    assert all(e <= np.linalg.norm(case["tube_radius_tbar"]) for e in errors)
    assert json.loads((tmp_path / "summary.json").read_text())["runs_per_case"] == 3
    for name in [
        "report.md",
        "paths_3d.png",
        "errors_histogram.png",
        "tubes_ee.png",
        "tubes_torque.png",
    ]:
        assert (tmp_path / name).stat().st_size > 0
    # One bag per run, with the live topics and the run's metadata.
    bag = read_run(tmp_path / "init" / "run_001.mcap")
    meta = bag["metadata"]
    assert meta["case"] == "init" and meta["sample"] == "1" and meta["seed"] == "0"
    assert np.allclose([float(x) for x in meta["payload"].split()], samples[1])
    states = bag["topics"]["/joint_states"]
    assert len(states["stamp_ns"]) == len(bag["topics"]["/effort_commands"]["data"]) + 1
    assert np.allclose(states["position"][0], traj.start_joints)

    # sens-tubes, from the bags alone, agrees with the campaign's own tube check.
    table, _, runs = compare(sorted((tmp_path / "init").glob("*.mcap")), traj)
    assert len(runs) == 3
    for axis, fraction in zip("xyz", case["tube_coverage_xyz"], strict=True):
        assert abs(table[axis]["inside"] - fraction) < 0.01
    assert (
        tubes_main(
            [
                str(tmp_path / "init"),
                "--trajectory",
                str(tmp_path / "init.traj.json"),
                "--out",
                str(tmp_path / "tubes"),
            ]
        )
        == 0
    )
    assert (
        json.loads((tmp_path / "tubes" / "tubes.json").read_text())["panda_joint4"]["inside"] > 0.99
    )
    assert tubes_main([str(tmp_path / "nothing.mcap"), "--trajectory", "x.json"]) == 2
    # A bag its recorder did not finish (killed: no footer) is refused unless asked for.
    data = (tmp_path / "init" / "run_001.mcap").read_bytes()
    (tmp_path / "cut").mkdir()
    (tmp_path / "cut" / "run.mcap").write_bytes(data[: len(data) * 2 // 3])
    cut = [str(tmp_path / "cut"), "--trajectory", str(tmp_path / "init.traj.json")]
    capsys.readouterr()
    assert tubes_main(cut) == 2
    assert "cut short" in capsys.readouterr().err
    assert tubes_main([*cut, "--allow-incomplete"]) == 0


def test_a_campaign_with_a_payload_file_plans_and_controls_for_its_nominal(
    closed_loop, tmp_path, capsys
):
    # A heavier box than the paper's, known to ±2 % (its box half-widths): plan, controller
    # nominal, draws and sens-tubes all take the file's, not the paper's.
    box = UncertainPayload()
    nominal = box.nominal.copy()
    nominal[0] *= 1.5
    named = lambda v: {n: float(x) for n, x in zip(PARAM_NAMES, v, strict=True)}  # noqa: E731
    f = tmp_path / "box.yaml"
    f.write_text(yaml.safe_dump({"payload": named(nominal), "delta": named(0.02 * abs(nominal))}))
    out = tmp_path / "c"
    argv = ["--cases", "init", "--runs", "2", "--workers", "1", "--out", str(out)]
    summary = run_campaign(parse([*argv, "--payload-file", str(f)]), log=len)
    traj = Trajectory.load(out / "init.traj.json")
    file_payload = read_payload_file(f)
    assert UncertainPayload.from_record(traj.info["payload"]).nominal.tolist() == nominal.tolist()
    samples = file_payload.sample(2, np.random.default_rng(0))
    assert np.all(np.abs(samples - nominal) <= 0.02 * abs(nominal) + 1e-12)
    loop = closed_loop
    x0 = np.r_[traj.start_joints, np.zeros(loop.nx - loop.nq)]
    k = round(traj.duration / loop.dt)
    for i, p in enumerate(samples):
        meta = read_run(out / "init" / f"run_{i:03d}.mcap")["metadata"]
        assert np.allclose([float(x) for x in meta["payload"].split()], p)
        ro = loop.simulate(
            x0, traj.references(loop.dt), traj.reference_orientation, nominal,
            Gains.paper().vector(), p=p,
        )  # fmt: skip
        run = simulate_run(CASES["init"], traj, i, p, nominal=nominal)
        assert np.abs(np.array(run.position_error) - (ro.X[k, :3] - traj.spec.target)).max() <= 1e-9
    # sens-tubes takes the plan's recorded payload: its tube is the campaign's.
    table, _, _ = compare(sorted((out / "init").glob("*.mcap")), traj)
    (case,) = summary["cases"]
    for axis, fraction in zip("xyz", case["tube_coverage_xyz"], strict=True):
        assert abs(table[axis]["inside"] - fraction) < 0.01
    # An attached stack has a nominal of its own: refused, not ignored.
    capsys.readouterr()
    assert campaign_main([*argv, "--payload-file", str(f), "--ros", "--attach"]) == 2
    assert "--payload-file" in capsys.readouterr().err


def test_random_targets_give_one_campaign_each_and_an_aggregate(tmp_path):
    """One campaign per random target, and their aggregate: means over the targets, and
    each OPT case's change against its INIT per target (INIT cases only here: the pairs'
    arithmetic is the same whichever planner made the trajectories, and OPT is planned by
    test_recorded_bags_show_the_improvement_to_an_outside_reader)."""
    argv = ["--random-targets", "2", "--cases", "init,init_i", "--runs", "2", "--no-record"]
    aggregate = run_campaign(parse([*argv, "--out", str(tmp_path)]), lambda *a: None)
    per_target = [
        json.loads((tmp_path / f"target_{k:02d}" / "summary.json").read_text()) for k in (1, 2)
    ]
    assert [s["spec"]["target"] for s in per_target] == aggregate["targets"]
    assert aggregate["targets"][0] != aggregate["targets"][1]
    for name in ("init", "init_i"):
        means = [
            next(c for c in s["cases"] if c["case"] == name)["position_error_mean"]
            for s in per_target
        ]
        assert np.isclose(aggregate["cases"][name]["position_error_mean"], np.mean(means))
    assert "init_i" in (tmp_path / "report.md").read_text()
    # The same targets with init_i's runs standing for an OPT case of init's gains.
    as_opt = [
        {
            **s,
            "cases": [
                {**c, "case": "opt" if c["case"] == "init_i" else c["case"]} for c in s["cases"]
            ],
        }
        for s in per_target
    ]
    changes = aggregate_summaries(as_opt, ["init", "opt"])["changes"]
    init = [s["cases"][0]["position_error_mean"] for s in per_target]
    opt = [s["cases"][1]["position_error_mean"] for s in per_target]
    expected = [100 * (o / i - 1) for o, i in zip(opt, init, strict=True)]
    assert list(changes) == ["opt_vs_init"]
    assert np.allclose(changes["opt_vs_init"]["percent"], expected)
    assert "opt vs init" in aggregate_report(aggregate_summaries(as_opt, ["init", "opt"]))


def test_recorded_bags_show_the_improvement_to_an_outside_reader(tmp_path):
    """`sens-campaign --target ... --cases init,opt --objective expected` records bags whose
    final errors, recomputed from /joint_states and the metadata alone, show OPT's gain."""
    argv = ["--target", "0.45", "0.25", "0.35", "--cases", "init,opt", "--objective"]
    argv += ["expected", "--runs", "6", "--seed", "3", "--out", str(tmp_path)]
    summary = run_campaign(parse(argv), lambda *a: None)
    mean = {}
    for case in ("init", "opt"):
        errors = [np.linalg.norm(final_error(b)) for b in sorted((tmp_path / case).glob("*.mcap"))]
        assert len(errors) == 6
        mean[case] = np.mean(errors)
        reported = next(c for c in summary["cases"] if c["case"] == case)
        assert mean[case] == pytest.approx(reported["position_error_mean"], rel=1e-6)
        # The first-order map of the planner on the same draws predicts what was measured.
        assert reported["predicted_position_error_on_draws"] == pytest.approx(mean[case], rel=0.05)
        # Over the whole ellipsoid it predicts them within the spread of a mean of 6 draws.
        spread = reported["predicted_position_error_spread"]
        assert abs(mean[case] - reported["predicted_position_error_mean"]) <= 4 * spread
    assert mean["opt"] <= 0.8 * mean["init"]


def test_plant_friction_runs_the_same_plans_on_joints_with_the_arms_friction(tmp_path):
    """--plant-friction: the same INIT runs of the FR3 on MuJoCo with its joints' friction
    (franky-sim's) stop several times farther from the target (dry friction holds the arm
    short of it, as on franky-sim), and the summary says which plant ran."""
    summaries = {}
    for friction in (False, True):
        argv = ["--robot", "fr3", "--cases", "init", "--runs", "2", "--workers", "1"]
        argv += ["--no-record", "--out", str(tmp_path / str(friction))]
        argv += ["--plant-friction"] * friction
        summaries[friction] = run_campaign(parse(argv), log=lambda *a: None)
    assert summaries[True]["plant_friction"] and not summaries[False]["plant_friction"]
    (without,), (with_,) = summaries[False]["cases"], summaries[True]["cases"]
    assert with_["position_error_mean"] > 2.5 * without["position_error_mean"]
    with pytest.raises(SystemExit):
        campaign_main(["--robot", "fr3", "--franky-sim", "--plant-friction"])


def test_sensor_noise_reaches_the_controller_and_the_bags_and_is_the_same_each_time(tmp_path):
    """--sensor-noise: the runs read the Panda's sensors (the bags' positions on the encoder's
    counts), land within a few tenths of a millimetre of the noise-free runs, and repeat to
    the digit; the summary says so; refused where the campaign starts no MuJoCo plant."""
    from sens_experiments.identify import load_run

    summaries = {}
    for name, noise in (("quiet", False), ("noisy", True), ("again", True)):
        argv = ["--cases", "init", "--runs", "1", "--workers", "1", "--out", str(tmp_path / name)]
        argv += ["--sensor-noise"] * noise
        summaries[name] = run_campaign(parse(argv), log=lambda *a: None)
    assert summaries["noisy"]["sensor_noise"] and not summaries["quiet"]["sensor_noise"]
    (quiet,), (noisy,), (again,) = (summaries[n]["cases"] for n in ("quiet", "noisy", "again"))
    assert noisy["position_error_mean"] == again["position_error_mean"]
    assert noisy["position_error_mean"] != quiet["position_error_mean"]
    assert abs(noisy["position_error_mean"] - quiet["position_error_mean"]) < 3e-4  # m
    quantum = Robot().sensor_noise.position_quantum
    for name, counted in (("quiet", False), ("noisy", True)):
        run, _ = load_run(tmp_path / name / "init" / "run_000.mcap")
        counts = run.q / quantum
        assert np.allclose(counts, np.round(counts), rtol=0, atol=1e-6) == counted
    with pytest.raises(SystemExit):
        campaign_main(["--robot", "fr3", "--franky-sim", "--sensor-noise"])


def test_with_the_friction_compensated_the_fr3_lands_closer_and_the_prediction_holds(tmp_path):
    """The FR3 on MuJoCo with its joints' dry friction, INIT planned for a controller that
    compensates the nominal friction (--friction-compensation): the mean final error falls
    under the 1.2 mm asked of franky-sim (2.4 mm uncompensated; measured 0.67 mm over 10
    draws), the prediction is within 25 % and the tube at t̄ holds every run; the plan says
    what it compensates, and the controllers compensated that."""
    argv = ["--robot", "fr3", "--cases", "init", "--runs", "6", "--workers", "1", "--no-record"]
    argv += ["--plant-friction", "--friction-compensation", "--uncertain", "payload+friction"]
    summary = run_campaign(parse([*argv, "--out", str(tmp_path)]), len)
    assert summary["friction_compensation"] and summary["plant_friction"]
    (init,) = summary["cases"]
    measured, predicted = init["position_error_mean"], init["predicted_position_error_mean"]
    assert measured < 1.2e-3
    assert abs(predicted / measured - 1) <= 0.25, (predicted, measured)
    assert init["tube_coverage_tbar_xyz"] == [1.0, 1.0, 1.0]
    friction = Robot("fr3").friction
    traj = Trajectory.load(tmp_path / "init.traj.json")
    assert traj.planned_friction_compensation.tolist() == [*friction.coulomb, *friction.viscous]


def test_with_friction_in_the_uncertain_set_the_prediction_holds_on_a_plant_with_friction(
    tmp_path,
):
    """The FR3 on MuJoCo with its joints' dry friction (franky-sim's, exact, not the model's
    smooth one), INIT and OPT planned --uncertain payload+friction: each predicted mean final
    error is within 25 % of the measured one, the tube at t̄ holds every run (the frictionless
    prediction misses by 4x: test_plant_friction_...), and OPT, which now also minimises the
    nominal run's friction bias, lands at less than half of INIT's error."""
    argv = ["--robot", "fr3", "--cases", "init,opt", "--runs", "6", "--workers", "1"]
    argv += ["--plant-friction", "--uncertain", "payload+friction"]
    summary = run_campaign(parse([*argv, "--out", str(tmp_path)]), len)
    assert summary["uncertain"] == "payload+friction" and summary["plant_friction"]
    init, opt = summary["cases"]
    for case in (init, opt):
        measured, predicted = case["position_error_mean"], case["predicted_position_error_mean"]
        assert abs(predicted / measured - 1) <= 0.25, (case["case"], predicted, measured)
        assert case["tube_coverage_tbar_xyz"] == [1.0, 1.0, 1.0], case["case"]
        # Not vacuous: each radius at t̄ within 3x the largest error seen on its axis.
        largest = np.abs([r["position"] for r in case["errors"]]).max(axis=0)
        assert np.all(np.array(case["tube_radius_tbar"]) <= 3 * largest), case["case"]
    bias = np.linalg.norm(init["nominal_error_tbar"])
    assert bias > 0.5 * init["position_error_mean"]  # friction's, on INIT's nominal run
    assert opt["position_error_mean"] < 0.5 * init["position_error_mean"]
    # sens-tubes, from the bags and the plan's file (its uncertain set), finds the same tubes.
    traj = Trajectory.load(tmp_path / "opt.traj.json")
    table, _, _ = compare(sorted((tmp_path / "opt").glob("*.mcap")), traj)
    for axis, fraction in zip("xyz", opt["tube_coverage_xyz"], strict=True):
        assert abs(table[axis]["inside"] - fraction) < 0.01
