"""The machine's process tree from /proc, for tests that check what a killed process leaves."""

from __future__ import annotations

import time
from pathlib import Path


def live_processes() -> dict[int, tuple[int, str, list[str]]]:
    """pid: (parent pid, state, argv) of every live process (zombies left out)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        state, ppid = stat[stat.rindex(")") + 2 :].split()[:2]
        if state != "Z":
            found[int(entry.name)] = (int(ppid), state, [a.decode() for a in argv if a])
    return found


def descendants(pid: int, table) -> set[int]:
    below = {p for p, (ppid, _, _) in table.items() if ppid == pid}
    return below.union(*(descendants(p, table) for p in below))


def compiling_tree(pid: int, timeout: float, output: str = "") -> tuple[set[int], dict]:
    """Once a `cc1` runs below `pid` (polled), building into a path that contains `output`
    (a cache folder: not gcc's own queries): (the pids below it, the process table)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        table = live_processes()
        tree = descendants(pid, table)
        argvs = [table[p][2] for p in tree if table[p][2]]
        if any(Path(a[0]).name == "cc1" and output in " ".join(a) for a in argvs):
            return tree, table
        time.sleep(0.05)
    raise AssertionError(f"no cc1 below {pid} within {timeout} s")


def still_running(pids: set[int], timeout: float = 10.0) -> list[list[str]]:
    """The argv of those of `pids` that still run after `timeout` s (polled)."""
    deadline = time.monotonic() + timeout
    while pids & set(live_processes()) and time.monotonic() < deadline:
        time.sleep(0.05)
    table = live_processes()
    return [table[p][2][:1] for p in pids & set(table)]
