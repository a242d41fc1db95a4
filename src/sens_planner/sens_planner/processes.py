"""Worker processes that end with their parent.

A spawned pool worker blocks on its task queue; when the parent is killed (SIGKILL, OOM),
nothing wakes it and it lives on, holding ~250 MB of models. Each worker of the planner and
of a campaign watches its parent instead and exits within PARENT_POLL_S of its death.
"""

from __future__ import annotations

import os
import threading

PARENT_POLL_S = 0.5


def exit_with_parent() -> None:
    """In a worker process: a daemon thread that ends the process once its parent is gone
    (it is re-parented, so getppid() changes)."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            threading.Event().wait(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit_with_parent", daemon=True).start()
