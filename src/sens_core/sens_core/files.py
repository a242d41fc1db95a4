"""Files named by users and requests, read without trusting them: regular files only, of a
bounded size, never blocking on a FIFO."""

from __future__ import annotations

import os
import stat
from pathlib import Path


def read_regular_file(path: Path, max_bytes: int) -> str:
    """The text of a regular file of at most max_bytes; OSError otherwise. Opened without
    blocking, so a FIFO nobody writes to cannot stall the caller."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise OSError(f"not a regular file (mode {stat.filemode(info.st_mode)})")
        if info.st_size > max_bytes:
            raise OSError(f"{info.st_size} bytes, larger than the {max_bytes} allowed")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(max_bytes + 1)
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise OSError(f"larger than the {max_bytes} bytes allowed")
    return data.decode("utf-8")
