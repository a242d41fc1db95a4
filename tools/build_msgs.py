#!/usr/bin/env python3
"""Build and install the interface packages (sens_msgs, tf2_msgs) into the running venv.

Run with the venv's interpreter, from anywhere:

    python tools/build_msgs.py

The venv needs the ``ros-jazzy-*`` wheels from PyPI (rclpy, common interfaces and the
rosidl/ament_cmake build wheels) plus numpy.  After this script,
``from sens_msgs.msg import ...`` works in the venv without sourcing anything.
``tools/interfaces/tf2_msgs`` (TFMessage only, for the recordings' /tf: no wheel ships
tf2_msgs) is built first.

Steps:
1. The wheels' exported CMake files name the build farm's Python and numpy include
   directories; rewrite them to this venv's own (idempotent: once rewritten, nothing
   matches any more), each as a new file (the installed one may be a hard link into
   uv's cache).
2. Per package, drop ``build/<package>`` if it was configured for another venv or built
   with other wheels (``build/<package>/sensplan-wheels.txt``).
3. Configure the package with plain CMake into ``build/<package>`` (Release; the C and
   Python interfaces only, which is what rclpy loads), build with ``-j2`` and install into the
   venv (``sys.prefix``).
"""

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SOURCES = [REPO / "tools" / "interfaces" / "tf2_msgs", REPO / "src" / "sens_msgs"]

# Include directories of the manylinux build farm that produced the wheels.
FARM_PYTHON_INCLUDE = "/opt/python/cp311-cp311/include/python3.11"
FARM_NUMPY_INCLUDE = "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"
STAMP = "sensplan-wheels.txt"  # in build/<package>: what the build was made with


def replace_file(path: Path, text: str) -> None:
    """Write ``text`` to a new file put in place of ``path``, never into ``path`` itself.

    uv installs the wheels' files as hard links into its cache: written in place, the
    rewrite would reach the cache and every other venv installed from it.
    """
    tmp = path.with_name(path.name + ".build_msgs")
    tmp.write_text(text)
    shutil.copymode(path, tmp)
    os.replace(tmp, path)


def fix_exported_cmake(prefix: Path) -> int:
    """Point the wheels' CMake exports at this venv's include dirs; return files changed."""
    import numpy  # only needed here, and a clear ImportError if missing

    replacements = {
        FARM_PYTHON_INCLUDE: sysconfig.get_paths()["include"],
        FARM_NUMPY_INCLUDE: numpy.get_include(),
    }
    changed = 0
    for path in (prefix / "share").rglob("*.cmake"):
        text = path.read_text()
        new = text
        for old, repl in replacements.items():
            new = new.replace(old, repl)
        if new != text:
            replace_file(path, new)
            changed += 1
    return changed


def installed_wheels() -> str:
    """The interpreter and the venv's installed wheels (their dist-info names), one a line."""
    site = Path(sysconfig.get_paths()["purelib"])
    names = sorted(p.name for p in site.glob("*.dist-info"))
    return "".join(f"{line}\n" for line in [sys.version, *names])


def drop_stale_build(prefix: Path, build: Path, wheels: str) -> None:
    """Remove the build dir if it was configured for another venv or other wheels.

    CMake caches every ``<pkg>_DIR`` it found, so reusing a build dir from another
    venv would silently build against that venv's packages. Within one venv, make
    rebuilds an object when a header it includes is newer; but uv hard-links the files
    from its cache, with the cache's times, so wheels swapped for ones cached before
    the build (a lock taken back) look older than it: ``STAMP`` keeps the wheels that
    the build was made with.
    """
    cache = build / "CMakeCache.txt"
    if not cache.exists():
        return
    expected = f"ament_cmake_DIR:PATH={prefix / 'share' / 'ament_cmake' / 'cmake'}\n"
    stamp = build / STAMP
    if expected not in cache.read_text():
        print(f"build_msgs: {build} was configured for another prefix, removing it")
        shutil.rmtree(build)
    elif not stamp.exists() or stamp.read_text() != wheels:
        print(f"build_msgs: {build} was built with other wheels, removing it")
        shutil.rmtree(build)


class StepFailed(Exception):
    pass


def run(step: str, cmd: list, env: dict) -> None:
    """Run one cmake step; raise StepFailed with a one-line reason on failure."""
    print("+", " ".join(cmd), flush=True)
    try:
        subprocess.run(cmd, env=env, check=True)
    except FileNotFoundError:
        raise StepFailed(f"{cmd[0]} not found (install cmake)") from None
    except subprocess.CalledProcessError as exc:
        raise StepFailed(f"{step} failed (exit code {exc.returncode}), see output above") from None


def main() -> int:
    prefix = Path(sys.prefix)
    if prefix == Path(sys.base_prefix):
        print("build_msgs: run this with a venv's python, not the system one", file=sys.stderr)
        return 1
    python = prefix / "bin" / "python"

    try:
        changed = fix_exported_cmake(prefix)
    except ImportError as exc:
        print(f"build_msgs: {exc} (pip install numpy)", file=sys.stderr)
        return 1
    print(f"build_msgs: rewrote include paths in {changed} exported CMake file(s)")

    wheels = installed_wheels()
    env = dict(os.environ)
    env["AMENT_PREFIX_PATH"] = str(prefix)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    for source in SOURCES:
        package = source.name
        build = REPO / "build" / package
        drop_stale_build(prefix, build, wheels)
        try:
            run(
                "configure",
                [
                    "cmake",
                    "-S",
                    str(source),
                    "-B",
                    str(build),
                    "-DCMAKE_BUILD_TYPE=Release",
                    f"-DCMAKE_PREFIX_PATH={prefix}",
                    f"-DCMAKE_INSTALL_PREFIX={prefix}",
                    f"-DPython3_EXECUTABLE={python}",
                    "-DSENSPLAN_C_AND_PYTHON=ON",  # what rclpy loads, not the C++ interfaces
                ],
                env,
            )
            run("build", ["cmake", "--build", str(build), "-j2"], env)
            run("install", ["cmake", "--install", str(build)], env)
            (build / STAMP).write_text(wheels)
        except StepFailed as exc:
            print(f"build_msgs: {package} {exc}", file=sys.stderr)
            return 1
        print(f"build_msgs: {package} installed into {prefix}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
