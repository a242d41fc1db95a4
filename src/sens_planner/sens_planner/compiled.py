"""Compile CasADi Functions to C once and cache the shared objects on disk.

The cache key is a hash of the serialized Function, so any change of the model, law, gains
layout or code that builds it gives a new build, and an unchanged one is loaded in
milliseconds. The cache lives in $SENSPLAN_CACHE (default ~/.cache/sensplan).

`Accumulator` runs a compiled Function over N steps from C (as `mapaccum` does) reading and
writing numpy arrays in place: a long run's outputs then cost no conversion from CasADi
matrices (for the 1 kHz sensitivity rollout, ~0.7 M numbers, that conversion took longer
than the run).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as cs
import numpy as np

CACHE_DIR = Path(os.environ.get("SENSPLAN_CACHE", Path.home() / ".cache" / "sensplan"))
CFLAGS = ("-O1", "-march=native")


# Step k of `<name>_accumulate`: inputs i < n_accum are the outputs i of step k-1 (arg0 at
# k = 0), the others arg0[i] + k·stride_in[i]; outputs go to res0[i] + k·stride_out[i].
_ACCUMULATE_C = """
#include <stdlib.h>
CASADI_SYMBOL_EXPORT int NAME_accumulate(casadi_int n, casadi_int n_accum,
    const casadi_real** arg0, const casadi_int* stride_in,
    casadi_real** res0, const casadi_int* stride_out) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, k, i, n_in = NAME_n_in(), n_out = NAME_n_out();
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w; int flag = 0;
  NAME_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (sz_arg > n_in ? sz_arg : n_in));
  res = malloc(sizeof(*res) * (sz_res > n_out ? sz_res : n_out));
  iw = malloc(sizeof(*iw) * (sz_iw + 1));
  w = malloc(sizeof(*w) * (sz_w + 1));
  if (!arg || !res || !iw || !w) flag = 1;
  for (k = 0; k < n && !flag; ++k) {
    for (i = 0; i < n_in; ++i)
      arg[i] = (i < n_accum && k > 0) ? res0[i] + (k - 1) * stride_out[i]
                                      : arg0[i] + (i < n_accum ? 0 : k * stride_in[i]);
    for (i = 0; i < n_out; ++i) res[i] = res0[i] + k * stride_out[i];
    flag = NAME(arg, res, iw, w, 0);
  }
  free(arg); free(res); free(iw); free(w);
  return flag;
}
"""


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
    return cs.external(function.name(), str(_library(function, reverse, flags, quiet)))


class Accumulator:
    """`function` compiled with a C loop over steps that works on numpy arrays in place.

    `run(n, n_accum, inputs, outputs)`: inputs[i] one value (as CasADi takes it; for
    i < n_accum the initial value, later steps take the outputs i of the step before) or,
    for i >= n_accum, an (n, nnz) array with one row per step. outputs[i]: C-contiguous
    arrays of n·nnz values, step k's block (column-major, as CasADi's) at k·nnz.
    """

    def __init__(
        self,
        function: cs.Function,
        reverse: bool = False,
        flags: tuple[str, ...] = CFLAGS,
        quiet: bool = False,
    ):
        library = _library(function, reverse, flags, quiet, accumulate=True)
        self.function = cs.external(function.name(), str(library))
        self._nnz_in = [function.nnz_in(i) for i in range(function.n_in())]
        self._nnz_out = [function.nnz_out(i) for i in range(function.n_out())]
        self._c = getattr(ctypes.CDLL(str(library)), f"{function.name()}_accumulate")
        self._c.restype = ctypes.c_int

    def run(self, n: int, n_accum: int, inputs: list[np.ndarray], outputs: list[np.ndarray]):
        c_double_p = ctypes.POINTER(ctypes.c_double)
        n_in, n_out = len(self._nnz_in), len(self._nnz_out)
        if len(inputs) != n_in or len(outputs) != n_out:
            raise ValueError(f"expected {n_in} inputs and {n_out} outputs")
        stride_in, arrays = [], []
        for i, (a, nnz) in enumerate(zip(inputs, self._nnz_in, strict=True)):
            a = np.asarray(a, dtype=float)
            if a.size == nnz:  # one value for every step, in CasADi's (column-major) order
                arrays.append(np.ravel(a, order="F"))
                stride_in.append(0)
            elif i >= n_accum and a.shape == (n, nnz):  # one row per step
                arrays.append(np.ascontiguousarray(a))
                stride_in.append(nnz)
            else:
                raise ValueError(f"input {i} of shape {a.shape}: not {nnz} values or ({n}, {nnz})")
        for i, (a, nnz) in enumerate(zip(outputs, self._nnz_out, strict=True)):
            if a.dtype != np.float64 or not a.flags.c_contiguous or a.size != n * nnz:
                raise ValueError(f"output {i} must be a C-contiguous float64 array of {n} x {nnz}")
        if any(self._nnz_in[i] != self._nnz_out[i] for i in range(n_accum)):
            raise ValueError("accumulated inputs and outputs differ in size")
        args = (c_double_p * n_in)(*[a.ctypes.data_as(c_double_p) for a in arrays])
        ress = (c_double_p * n_out)(*[a.ctypes.data_as(c_double_p) for a in outputs])
        flag = self._c(
            ctypes.c_longlong(n),
            ctypes.c_longlong(n_accum),
            args,
            (ctypes.c_longlong * n_in)(*stride_in),
            ress,
            (ctypes.c_longlong * n_out)(*self._nnz_out),
        )
        if flag:
            raise RuntimeError(f"{self.function.name()} failed (flag {flag})")


def _library(
    function: cs.Function,
    reverse: bool,
    flags: tuple[str, ...],
    quiet: bool,
    accumulate: bool = False,
) -> Path:
    """The shared object of function (built once, then found by content hash)."""
    salt = f"{' '.join(flags)} reverse={reverse}"
    if accumulate:
        salt += _ACCUMULATE_C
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
            if accumulate:
                with open(source, "a") as out:
                    out.write(_ACCUMULATE_C.replace("NAME", name))
            partial = CACHE_DIR / f".{library.name}.{os.getpid()}.tmp"
            subprocess.run(
                ["gcc", *flags, "-shared", "-fPIC", "-o", str(partial), str(source), "-lm"],
                check=True,
                capture_output=True,
            )
            os.replace(partial, library)  # atomic: concurrent builders never see half a file
        if not quiet:
            print(f"compiled {name} in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    return library
