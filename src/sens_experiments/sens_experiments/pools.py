"""Where a campaign's runs execute: local worker processes, or a Ray cluster.

`open_pool(workers, None)` is a pool of `workers` fresh ("spawn") local processes;
`open_pool(workers, ADDRESS)` connects to the Ray cluster at ADDRESS ("host:port" of its GCS
from a node of the cluster, or "auto"), or starts a throwaway one on this machine with
`workers` CPUs for "local". Both give `submit(fn, *args) -> concurrent.futures.Future` and
`cancel()`; `fn` must be importable by name (a module-level function of an installed package),
and runs with the same arguments give the same results on either.
"""

from __future__ import annotations

import importlib.util
import logging
import multiprocessing
import os
import socket
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import contextmanager
from typing import Protocol

from sens_core.processes import exit_with_parent

CONNECT_TIMEOUT = 5.0  # s, to reach a cluster's address before Ray gets to try (and retry)
# Environment of every Ray worker: BLAS on one thread (see sens_core/environment.py).
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1"}
_LOOPBACK = {"localhost", "127.0.0.1", "::1"}


class Pool(Protocol):
    def submit(self, fn: Callable, *args) -> Future:
        """Run `fn(*args)` on a worker; `fn` and the arguments are pickled."""

    def cancel(self) -> None:
        """Cancel the runs submitted so far that haven't finished: their futures' result()
        raises CancelledError. Locally the few a worker has taken already still run to the
        end; on Ray, running ones are interrupted. The pool takes new runs afterwards."""


class LocalPool:
    def __init__(self, workers: int):
        # Fresh worker interpreters ("spawn"): a fork of a process that has used rclpy or
        # CasADi threads can crash in the child.
        spawn = multiprocessing.get_context("spawn")
        self.executor = ProcessPoolExecutor(
            max_workers=workers, mp_context=spawn, initializer=exit_with_parent
        )
        self._futures: list[Future] = []

    def submit(self, fn: Callable, *args) -> Future:
        future = self.executor.submit(fn, *args)
        self._futures = [f for f in self._futures if not f.done()] + [future]
        return future

    def cancel(self) -> None:
        for future in self._futures:
            future.cancel()  # those a worker has taken already run to the end
        self._futures = []


class RayPool:
    def __init__(self, ray):
        self.ray = ray
        # One task function for every `fn` (which may be a builtin, that ray.remote refuses).
        self._call = ray.remote(num_cpus=1, max_retries=0)(_call)
        self._pending: list[tuple[object, Future]] = []

    def submit(self, fn: Callable, *args) -> Future:
        ref = self._call.remote(fn, *args)
        future = ref.future()
        self._pending = [(r, f) for r, f in self._pending if not f.done()] + [(ref, future)]
        return future

    def cancel(self) -> None:
        for ref, future in self._pending:
            if future.cancel():  # Ray never marks these running: cancel() takes them all
                try:
                    self.ray.cancel(ref)  # a queued one is dropped, a running one interrupted
                except Exception:  # finished meanwhile: nothing to cancel
                    pass
        self._pending = []


def _call(fn: Callable, *args):
    return fn(*args)


@contextmanager
def open_pool(workers: int, ray_address: str | None = None) -> Iterator[Pool]:
    """A pool of `workers` local processes, or the Ray cluster at `ray_address` ("local":
    a Ray instance started here on loopback with `workers` CPUs, shut down on exit).

    On a cluster every run takes one CPU and as many run at once as the cluster has CPUs;
    `workers` sizes only a "local" instance. Leaving the block by an exception (Ctrl-C)
    cancels the runs not finished yet. Raises ValueError when the cluster can't be reached.
    """
    if workers < 1:
        raise ValueError("a pool needs at least 1 worker")
    if ray_address is None:
        pool = LocalPool(workers)
        try:
            yield pool
        except BaseException:
            pool.cancel()
            raise
        finally:
            pool.executor.shutdown(wait=True)
        return
    with _ray_session(workers, ray_address) as ray:
        pool = RayPool(ray)
        try:
            yield pool
        except BaseException:
            pool.cancel()
            raise


@contextmanager
def _ray_session(workers: int, address: str):
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
        from ray._private import ray_constants
    except ImportError as err:
        raise RuntimeError(f"running on Ray needs the ray package ({err})") from None
    if address.startswith("ray://") and importlib.util.find_spec("grpc") is None:
        raise ValueError(
            f"{address}: Ray Client needs ray[client] (not installed); run on a node of the "
            "cluster and give its GCS address (HOST:6379) instead"
        )
    local = address == "local"
    host = None if local else _check_reachable(address)
    if ray.is_initialized():  # the caller's own session: use it, leave it up
        yield ray
        return
    # Ray replaces a loopback address (and _node_ip_address) by this machine's outward IP and
    # then listens on every interface; treating the node as a single-machine one keeps every
    # server and connection on 127.0.0.1.
    cluster_mode = ray_constants.ENABLE_RAY_CLUSTER
    if local or host in _LOOPBACK:
        ray_constants.ENABLE_RAY_CLUSTER = False
    options = dict(
        address=address,
        include_dashboard=False,
        logging_level=logging.WARNING,
        log_to_driver=True,  # workers' warnings and errors show, as from local processes
        runtime_env={"env_vars": {k: os.environ.get(k, v) for k, v in WORKER_ENV.items()}},
    )
    if local:
        options.update(num_cpus=workers, _node_ip_address="127.0.0.1")
    try:
        # When a cluster's GCS doesn't answer: one connection attempt (~35 s) instead of 20.
        # (Not for "local": there it is also the time a starting GCS gets to come up.)
        wait = {} if local else {"RAY_gcs_server_port_wait_time_s": "1"}
        try:
            with _env(**wait):
                ray.init(**options)
        except Exception as err:
            reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            if local:
                raise RuntimeError(f"could not start a local Ray instance: {reason}") from err
            message = f"could not connect to the Ray cluster at {address}: {reason}"
            raise ValueError(message) from err
        try:
            yield ray
        finally:
            ray.shutdown()
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = cluster_mode


@contextmanager
def _env(**defaults):
    """os.environ with `defaults` where unset, for the block only."""
    added = [k for k in defaults if k not in os.environ]
    os.environ.update({k: defaults[k] for k in added})
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _check_reachable(address: str) -> str | None:
    """The host of `address` after checking that something listens there (None for "auto");
    ValueError at once (or after CONNECT_TIMEOUT) if nothing does."""
    if address == "auto":
        return None
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"bad Ray address {address!r}: expected HOST:PORT, 'auto' or 'local'")
    try:
        with socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT) as sock:
            tls = os.environ.get("RAY_USE_TLS", "0").lower() in ("1", "true")
            reply = b"" if tls else _h2(sock)  # a TLS server won't answer in plain text
    except OSError as err:
        reason = "timed out" if isinstance(err, TimeoutError) else (err.strerror or str(err))
        raise ValueError(f"could not connect to the Ray cluster at {address}: {reason}") from None
    if reply and not (len(reply) >= 4 and reply[3] == 0x04):
        what = "an HTTP server (a dashboard?)" if reply.startswith((b"HTTP/", b"<")) else "no gRPC"
        raise ValueError(
            f"{address} is not a Ray cluster: {what}; a cluster's GCS listens on port 6379 "
            "by default"
        )
    return host


def _h2(sock: socket.socket) -> bytes:
    """The first bytes a server sends back to an HTTP/2 client preface: a gRPC server (Ray's
    GCS, Ray Client) answers at once with a SETTINGS frame (type 4, the 4th byte)."""
    sock.sendall(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0]))
    data = b""
    try:
        while len(data) < 9:
            chunk = sock.recv(9 - len(data))
            if not chunk:
                break
            data += chunk
    except TimeoutError:
        pass
    return data or b"?"  # nothing at all: not a gRPC server either
