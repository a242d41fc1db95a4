"""A progress bar on stderr, for campaigns (runs) and renders (frames)."""

from __future__ import annotations

import sys
import time


def progress(done: int, total: int, start: float, unit: str = "runs") -> None:
    """A bar redrawn in place on a terminal; one line per 10 % into a log file."""
    rate = done / max(time.perf_counter() - start, 1e-9)
    eta = (total - done) / rate if rate > 0 else 0
    text = f"{done}/{total} {unit}, {rate:.1f}/s, {eta:.0f} s left"
    if sys.stderr.isatty():
        filled = int(30 * done / total)
        sys.stderr.write(f"\r  [{'#' * filled}{'.' * (30 - filled)}] {text} ")
        if done == total:
            sys.stderr.write("\n")
    elif done == total or done % max(total // 10, 1) == 0:
        sys.stderr.write(f"  {text}\n")
    sys.stderr.flush()
