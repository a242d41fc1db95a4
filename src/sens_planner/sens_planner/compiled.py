"""Compile CasADi Functions to C once and cache the shared objects on disk.

The cache key is a hash of the serialized Function, so any change of the model, law, gains
layout or code that builds it gives a new build, and an unchanged one is loaded in
milliseconds. The cache lives in $SENSPLAN_CACHE (default ~/.cache/sensplan).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as cs

CACHE_DIR = Path(os.environ.get("SENSPLAN_CACHE", Path.home() / ".cache" / "sensplan"))
CFLAGS = ("-O1", "-march=native")


def compiled(
    function: cs.Function,
    reverse: bool = False,
    flags: tuple[str, ...] = CFLAGS,
    quiet: bool = False,
):
    """The same Function, code-generated and compiled (cached by content hash).

    With `reverse`, its reverse-mode derivative is compiled into the library too, and
    CasADi uses it whenever a gradient flows through the loaded function.
    """
    salt = f"{' '.join(flags)} reverse={reverse}"
    key = hashlib.sha256((function.serialize() + salt).encode()).hexdigest()[:16]
    name = function.name()
    library = CACHE_DIR / f"{name}-{key}.so"
    if not library.exists():
        CACHE_DIR.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        if not quiet:
            print(
                f"compiling {name} (once; cached in {CACHE_DIR}) ...", file=sys.stderr, flush=True
            )
        with tempfile.TemporaryDirectory() as tmp:
            source = Path(tmp) / f"{name}.c"
            generator = cs.CodeGenerator(source.name, {"with_header": False})
            generator.add(function)
            if reverse:
                generator.add(function.reverse(1))
            generator.generate(str(source.parent) + os.sep)
            partial = CACHE_DIR / f".{library.name}.{os.getpid()}.tmp"
            subprocess.run(
                ["gcc", *flags, "-shared", "-fPIC", "-o", str(partial), str(source), "-lm"],
                check=True,
                capture_output=True,
            )
            os.replace(partial, library)  # atomic: concurrent builders never see half a file
        if not quiet:
            print(f"compiled {name} in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    return cs.external(name, str(library))
