"""`make setup` in a fresh clone, cold and warm, with uv and with pip installing the lock.

Run by `make bench` (or `.venv/bin/python bench/setup_bench.py [--installers pip uv]`); on 2
cores it takes about 10 minutes and fetches the whole lock from the registries in each cold
run (pip again in its warm one where, as here, its cache keeps none of it). Per installer
(`make INSTALLER=...`): a `git clone` of this repository's HEAD into a temporary folder,
with an empty pip and uv cache of its own there (PIP_CACHE_DIR, UV_CACHE_DIR). Cold is `make
setup` in the new clone; warm is `rm -rf .venv` and `make setup` again, the caches and
build/ kept (a developer recreating the venv). Each Makefile step (.deps, .msgs, .packages)
is its own timed `make` of that target; each run has the time of day and the load average at
its start, as other processes may be using the 2 cores. INSTALLER=pip runs the commands of
the Makefile from before uv. Then each venv is checked (`sens-plan --help`,
lib/sens_planner/sens-plan, the ROS and model imports) and the two venvs' `pip freeze --all`
are compared, the clone's path taken out and uv left out. Prints a table and writes
bench/results/setup.json; nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "bench" / "results" / "setup.json"
STEPS = [(".deps", ".venv/.deps"), (".msgs", ".venv/.msgs"), (".packages", "setup")]
IMPORTS = "import rclpy, mujoco, pinocchio, casadi, sens_core, sens_planner; import sens_msgs.msg"
LEFT_OUT = ("uv",)  # bootstrapped by the venv's pip, not in the lock


def environment(tmp: Path, installer: str) -> dict:
    """This process's environment with the installer's own caches and no venv on PATH."""
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "MAKEFLAGS")}
    path = env.get("PATH", "").split(os.pathsep)
    env["PATH"] = os.pathsep.join(p for p in path if not Path(p).is_relative_to(sys.prefix))
    env["PIP_CACHE_DIR"] = str(tmp / f"{installer}-pip-cache")
    env["UV_CACHE_DIR"] = str(tmp / f"{installer}-uv-cache")
    return env


def size_mb(path: Path) -> float:
    if not path.exists():
        return 0.0
    out = subprocess.run(["du", "-sk", str(path)], capture_output=True, text=True, check=True)
    return round(int(out.stdout.split()[0]) / 1024, 1)


def make_setup(clone: Path, installer: str, env: dict, log: Path) -> dict:
    """`make setup`, one timed `make` per step; the run's times and circumstances."""
    run = {"start": time.strftime("%H:%M:%S"), "load_start": round(os.getloadavg()[0], 2)}
    steps = {}
    for name, target in STEPS:
        start = time.perf_counter()
        with log.open("a") as out:
            done = subprocess.run(
                ["make", "-C", str(clone), f"INSTALLER={installer}", target],
                env=env,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        steps[name] = round(time.perf_counter() - start, 1)
        if done.returncode:
            tail = log.read_text().splitlines()[-30:]
            sys.exit(f"make {target} ({installer}) failed:\n" + "\n".join(tail))
    run.update(steps=steps, total_s=round(sum(steps.values()), 1))
    run["load_end"] = round(os.getloadavg()[0], 2)
    return run


def checks(clone: Path, env: dict) -> dict:
    venv = clone / ".venv"

    def ok(cmd: list) -> bool:
        return subprocess.run(cmd, env=env, capture_output=True).returncode == 0

    return {
        "sens_plan_help": ok([str(venv / "bin" / "sens-plan"), "--help"]),
        "lib_sens_planner_sens_plan": (venv / "lib" / "sens_planner" / "sens-plan").is_file(),
        "imports": ok([str(venv / "bin" / "python"), "-c", IMPORTS]),
    }


def freeze(clone: Path, env: dict) -> list[str]:
    python = clone / ".venv" / "bin" / "python"
    out = subprocess.run(
        [str(python), "-m", "pip", "freeze", "--all"], env=env, capture_output=True, text=True
    )
    lines = out.stdout.replace(str(clone), "CLONE").splitlines()
    return sorted(line for line in lines if line.split("==")[0] not in LEFT_OUT)


def main() -> int:
    cli = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    cli.add_argument("--installers", nargs="+", choices=["pip", "uv"], default=["pip", "uv"])
    args = cli.parse_args()
    commit = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
    ).stdout.strip()
    runs, venv_checks, frozen = [], {}, {}
    with tempfile.TemporaryDirectory(prefix="setup_bench-") as name:
        tmp = Path(name)
        for installer in args.installers:
            clone, env = tmp / installer, environment(tmp, installer)
            subprocess.run(["git", "clone", "--quiet", str(REPO), str(clone)], check=True)
            subprocess.run(["git", "-C", str(clone), "checkout", "--quiet", commit], check=True)
            log = tmp / f"{installer}.log"
            for mode in ("cold", "warm"):
                if mode == "warm":
                    shutil.rmtree(clone / ".venv")
                print(f"  {installer} {mode} ...", file=sys.stderr, flush=True)
                run = make_setup(clone, installer, env, log)
                run = {"installer": installer, "mode": mode, **run}
                run["cache_mb"] = {
                    "pip": size_mb(Path(env["PIP_CACHE_DIR"])),
                    "uv": size_mb(Path(env["UV_CACHE_DIR"])),
                }
                runs.append(run)
            venv_checks[installer] = checks(clone, env)
            frozen[installer] = freeze(clone, env)
    result = {
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "commit": commit,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "note": (
            "wall times of `make setup` (one make per step) in a fresh clone, each installer "
            "with its own empty caches; warm: rm -rf .venv, caches and build/ kept; other "
            "processes may have shared the cores (load average at each run's start and end)"
        ),
        "runs": runs,
        "checks": venv_checks,
    }
    if len(frozen) == 2:
        pip_set, uv_set = (set(frozen[i]) for i in ("pip", "uv"))
        result["freeze"] = {
            "lines": len(pip_set),
            "identical": pip_set == uv_set,
            "only_pip": sorted(pip_set - uv_set),
            "only_uv": sorted(uv_set - pip_set),
            "left_out": list(LEFT_OUT),
        }
    RESULTS.write_text(json.dumps(result, indent=1) + "\n")

    header = f"{'installer':9} {'run':4} {'start':8} {'load':>5}"
    header += "".join(f" {name:>9}" for name, _ in STEPS) + f" {'total s':>8}"
    print(header)
    for run in runs:
        line = f"{run['installer']:9} {run['mode']:4} {run['start']:8} {run['load_start']:5.2f}"
        line += "".join(f" {run['steps'][name]:9.1f}" for name, _ in STEPS)
        print(line + f" {run['total_s']:8.1f}")
    for installer, found in venv_checks.items():
        states = ", ".join(f"{k} {'ok' if v else 'FAILED'}" for k, v in found.items())
        print(f"{installer} venv: {states}")
    if "freeze" in result:
        same = result["freeze"]
        verdict = "identical" if same["identical"] else "DIFFERENT"
        print(f"pip freeze --all, pip vs uv venv (uv left out): {same['lines']} lines, {verdict}")
    print(f"written: {RESULTS.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
