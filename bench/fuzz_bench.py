"""The property-based fuzzer of the node inputs (tests/test_fuzz.py) at length.

Run by `make bench` (or `.venv/bin/python bench/fuzz_bench.py [--scale N]`): the same
properties as in `make test`, with N times the examples (random, not the fixed inputs of
`make test`), against real planner, controller and sim processes on loopback. Writes the
counts (inputs per door, accepted, refused) and the wall time to `bench/results/fuzz.json`;
pytest's exit code is this script's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=int, default=5, help="times the examples of make test")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "fuzz.json"
        env = dict(
            os.environ,
            SENSPLAN_FUZZ_SCALE=str(args.scale),
            SENSPLAN_FUZZ_REPORT=str(report),
            ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        )
        start = time.monotonic()
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_fuzz.py"]
        code = subprocess.call(cmd, cwd=ROOT, env=env)
        counts = json.loads(report.read_text()) if report.exists() else {}
    counts.update(wall_s=round(time.monotonic() - start, 1), pytest_exit_code=code)
    out = ROOT / "bench/results/fuzz.json"
    out.write_text(json.dumps(counts, indent=1) + "\n")
    doors = ("file inputs", "plan requests", "execute goals", "joint states", "effort commands")
    print(f"fuzz: {sum(counts.get(d, 0) for d in doors)} inputs, exit code {code}: {out}")
    return code


if __name__ == "__main__":
    sys.exit(main())
