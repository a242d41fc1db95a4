"""Worker processes that end with their parent.

A spawned pool worker blocks on its task queue; when the parent is killed (SIGKILL, OOM),
nothing wakes it and it lives on, holding ~250 MB of models. Each worker of the planner and
of a campaign watches its parent instead and exits as soon as the parent is gone.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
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
