"""Run a compiler so that it ends with the process that asked for it, leaving nothing behind.

    python -S compile_guard.py PARENT_PID PATH... -- gcc ARGS...

gcc starts cc1, as and ld as its own children. Killing the process that wanted the library
(a node stopped by its supervisor, a Ctrl-C, SIGKILL) reaches none of them: they run on for
minutes at a gigabyte each, and their half-written output stays in the cache. This guard
(stdlib only, started with `python -S`: no site, so no start-up cost) sits between: it asks
the kernel for SIGTERM when its parent dies (PR_SET_PDEATHSIG), runs the command in a
process group of its own, and on SIGTERM, SIGINT or SIGHUP kills that whole group with
SIGKILL, removes every PATH (the partial library, the generated source) and exits 128 +
the signal. The command's exit code is the guard's otherwise. Only a SIGKILL of the guard
itself escapes it (the next build of the same key removes the partial file then).
"""

import ctypes
import os
import shutil
import signal
import subprocess
import sys

PR_SET_PDEATHSIG = 1


def _remove(paths) -> None:
    for path in paths:
        if os.path.isdir(path):
            shutil.rmtree(path, ignore_errors=True)
        else:
            try:
                os.unlink(path)
            except FileNotFoundError:
                pass


def main(argv) -> int:
    parent, rest = int(argv[0]), argv[1:]
    split = rest.index("--")
    paths, command = rest[:split], rest[split + 1 :]
    running: list[subprocess.Popen] = []
    ended: list[int] = []  # the signal that ends the command

    def end(signum, _frame):  # only kills: the main thread's wait returns, then it cleans up
        ended.append(signum)
        for proc in running:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    ends = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
    for signum in ends:
        signal.signal(signum, end)
    ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != parent:  # the parent died before the request took effect
        ended.append(signal.SIGTERM)
    else:
        # Signals wait while the command starts, so `end` always knows its group (the
        # command inherits the mask: harmless, it is only ever sent SIGKILL).
        signal.pthread_sigmask(signal.SIG_BLOCK, ends)
        running.append(subprocess.Popen(command, process_group=0))
        signal.pthread_sigmask(signal.SIG_UNBLOCK, ends)
        code = running[0].wait()
    if ended:
        _remove(paths)
        return 128 + ended[0]
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
