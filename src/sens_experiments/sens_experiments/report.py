"""Campaign report: Markdown table beside the paper's figures, and PNG figures like the paper's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure  # figures for files: no pyplot, no backend to choose

# The paper's simulation figures (brief), mean final position error in m, by case; its OPT
# minimised the worst case (14), our opt_wc cases.
PAPER = {
    ("tf", "init"): "0.012 (Traj1), 0.010 (Traj2)",
    ("tf", "opt_wc"): "0.008 (Traj1), 0.006 (Traj2)",
    ("tf", "init_i"): "0.013 (10 random targets)",
    ("tf", "opt_wc_i"): "0.008 (10 random targets)",
    ("tw", "init_i"): "0.014 m / 0.031 m/s",
    ("tw", "opt_wc_i"): "0.012 m / 0.023 m/s",
}
# OPT cases against the INIT of the same gains
PAIRS = [
    ("init", "opt_wc"),
    ("init", "opt"),
    ("init_i", "opt_wc_i"),
    ("init_i", "opt_i"),
    ("init_i_5s", "opt_wc_i_5s"),
    ("init_i_5s", "opt_i_5s"),
]
COLORS = {
    "init": "tab:blue",
    "opt_wc": "tab:orange",
    "opt": "tab:red",
    "init_i": "tab:green",
    "opt_wc_i": "tab:brown",
    "opt_i": "tab:purple",
    "init_i_5s": "tab:olive",
    "opt_wc_i_5s": "tab:gray",
    "opt_i_5s": "tab:pink",
}


def markdown(summary: dict) -> str:
    kind = summary["spec"]["tbar_kind"]
    rows = [
        f"Target {np.round(summary['spec']['target'], 3).tolist()} m, t̄ = {kind}, "
        f"{summary['runs_per_case']} runs per case, seed {summary['seed']}"
        + (" (interrupted)" if summary["interrupted"] else ""),
        "",
        "| case | objective | runs | final position error mean ± std [mm] | predicted "
        "± spread of a mean of this many draws (on these draws) [mm] | closest point [mm] | "
        "max [mm] | velocity error mean "
        "(predicted) [mm/s] | "
        "tube radius at t̄ x, y, z [mm] | runs inside tube x, y, z | paper (sim) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    by_name = {c["case"]: c for c in summary["cases"]}
    for c in summary["cases"]:
        tube = ", ".join(f"{1e3 * r:.2f}" for r in c["tube_radius_tbar"])
        cover = ", ".join(f"{100 * f:.0f} %" for f in c["tube_coverage_xyz"])
        paper = PAPER.get((kind, c["case"]), "")
        rows.append(
            f"| {c['case']} | {c.get('objective') or '—'} | {c['runs']} | "
            f"{1e3 * c['position_error_mean']:.3f} ± {1e3 * c['position_error_std']:.3f} | "
            f"{1e3 * c['predicted_position_error_mean']:.3f} ± "
            f"{1e3 * c.get('predicted_position_error_spread', np.nan):.3f} "
            f"({1e3 * c['predicted_position_error_on_draws']:.3f}) | "
            f"{1e3 * c['closest_error_mean']:.3f} | {1e3 * c['position_error_max']:.3f} | "
            f"{1e3 * c['velocity_error_mean']:.3f} "
            f"({1e3 * c['predicted_velocity_error_mean']:.3f}) | {tube} | {cover} | {paper} |"
        )
    rows.append("")
    for a, b in PAIRS:
        if a in by_name and b in by_name:
            pa, pb = by_name[a]["position_error_mean"], by_name[b]["position_error_mean"]
            va, vb = by_name[a]["velocity_error_mean"], by_name[b]["velocity_error_mean"]
            ta, tb = (
                np.array(by_name[a]["tube_radius_tbar"]),
                np.array(by_name[b]["tube_radius_tbar"]),
            )
            tube = ", ".join(f"{100 * (1 - y / x):+.0f} %" for x, y in zip(ta, tb, strict=True))
            rows.append(
                f"- {b} vs {a}: mean final position error {1e3 * pa:.3f} -> {1e3 * pb:.3f} mm "
                f"({_change(pa, pb)}), velocity error {1e3 * va:.3f} -> {1e3 * vb:.3f} mm/s "
                f"({_change(va, vb)}), tube radius at t̄ x, y, z "
                + ", ".join(_change(x, y) for x, y in zip(ta, tb, strict=True))
            )
    return "\n".join(rows) + "\n"


def _change(before: float, after: float) -> str:
    return f"{100 * (after / before - 1):+.0f} %"


def write_report(out: Path, summary: dict, results: dict, tubes: dict) -> None:
    (out / "report.md").write_text(markdown(summary))
    cases = [c["case"] for c in summary["cases"]]
    if not cases:
        return
    _paths_3d(out / "paths_3d.png", cases, results, summary)
    _histograms(out / "errors_histogram.png", cases, results)
    plot_ee_tubes(out / "tubes_ee.png", cases, results, tubes)
    plot_torque_tubes(out / "tubes_torque.png", cases, results, tubes, joint=3)


def _paths_3d(path, cases, results, summary):  # Fig. 3
    fig = Figure(figsize=(4 * len(cases), 4))
    target = np.array(summary["spec"]["target"])
    for i, name in enumerate(cases):
        ax = fig.add_subplot(1, len(cases), i + 1, projection="3d")
        for r in results[name]:
            ax.plot(*r.ee[:, :3].T, color="tab:green", lw=0.5, alpha=0.6)
            end = target + np.array(r.position_error)
            ax.scatter(*end, color="tab:red", s=4)
        ax.scatter(*target, color="tab:blue", s=20, label="target")
        ax.set_title(name)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _histograms(path, cases, results):  # Fig. 4 / 7 / 8 / 9
    fig = Figure(figsize=(10, 3.5))
    axes = fig.subplots(1, 2)
    for name in cases:
        pos = 1e3 * np.linalg.norm([r.position_error for r in results[name]], axis=1)
        vel = 1e3 * np.linalg.norm([r.velocity_error for r in results[name]], axis=1)
        for ax, values in zip(axes, (pos, vel), strict=True):
            ax.hist(values, bins=15, alpha=0.5, color=COLORS.get(name), label=name)
            ax.axvline(values.mean(), color=COLORS.get(name), ls="--", lw=2)
    axes[0].set_xlabel("‖r_d(t̄) − r_e(t̄)‖ [mm]")
    axes[1].set_xlabel("‖v_d(t̄) − v_e(t̄)‖ [mm/s]")
    for ax in axes:
        ax.set_ylabel("runs")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_ee_tubes(path, cases, results, tubes):  # Fig. 5
    fig = Figure(figsize=(4 * len(cases), 7))
    axes = fig.subplots(3, len(cases), sharex=True, squeeze=False)
    for j, name in enumerate(cases):
        tb = tubes[name]
        for i, axis in enumerate("xyz"):
            ax = axes[i, j]
            nominal, radius = tb["ee_nominal"][:, i], tb["ee_radius"][:, i]
            for r in results[name]:
                ax.plot(
                    r.t,
                    1e3 * (r.ee[:, i] - np.interp(r.t, tb["t"], nominal)),
                    color="tab:green",
                    lw=0.5,
                    ls="--",
                )
            ax.plot(tb["t"], 1e3 * radius, color="k")
            ax.plot(tb["t"], -1e3 * radius, color="k")
            ax.axhline(0, color="tab:red")
            ax.set_ylabel(f"{axis} − nominal [mm]")
            if i == 0:
                ax.set_title(name)
        axes[-1, j].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_torque_tubes(path, cases, results, tubes, joint):  # Fig. 10
    fig = Figure(figsize=(4 * len(cases), 3))
    axes = fig.subplots(1, len(cases), squeeze=False)
    for j, name in enumerate(cases):
        tb, ax = tubes[name], axes[0, j]
        t = tb["t"][: len(tb["tau_nominal"])]
        nominal, radius = tb["tau_nominal"][:, joint], tb["tau_radius"][:, joint]
        for r in results[name]:
            ax.plot(r.t, r.tau[:, joint], color="tab:green", lw=0.5, ls="--")
        ax.plot(t, nominal, color="tab:red")
        ax.plot(t, nominal + radius, color="k")
        ax.plot(t, nominal - radius, color="k")
        ax.set_title(f"{name}: τ{joint + 1}")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("N·m")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
