"""Worker and child processes that end with their parent.

A spawned pool worker blocks on its task queue; when the parent is killed (SIGKILL, OOM),
nothing wakes it and it lives on, holding ~250 MB of models. Each worker of the planner and
of a campaign watches its parent instead and exits as soon as the parent is gone.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import subprocess
import sys
import threading


def exit_with_parent() -> None:
    """In a worker process: a daemon thread that ends the process when its parent exits.

    It waits on the parent's sentinel (a pipe only the parent holds open), which also works
    when the parent died before this runs (a worker still importing its models); re-reading
    getppid() would take the new parent for the old one then.
    """
    parent = multiprocessing.parent_process()
    if parent is None:  # not a multiprocessing child
        return

    def watch() -> None:
        parent.join()  # returns once the sentinel closes: the parent has exited
        os._exit(1)

    threading.Thread(target=watch, name="exit_with_parent", daemon=True).start()


# Looked up here, not in the forked child: a dlopen/dlsym after fork() can deadlock on a lock
# another thread of the parent held.
_PRCTL = ctypes.CDLL(None, use_errno=True).prctl if sys.platform == "linux" else None


def end_with_parent(parent_pid: int | None = None) -> None:
    """In a child before exec (Popen's preexec_fn): SIGTERM to it when its parent dies
    (Linux PR_SET_PDEATHSIG), so a simulator or node outlives no crashed supervisor. With
    `parent_pid`, a parent already gone by then ends the child at once."""
    if _PRCTL is not None:
        _PRCTL(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)


def stop(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    """SIGINT (unless it ended), then SIGKILL after `timeout` s; reaped either way."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def alive(pid: int) -> bool:
    """Whether a process with this pid exists (a zombie counts until it is reaped)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True
