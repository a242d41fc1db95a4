"""Publishing off a 1 kHz loop's thread, from a sender that never takes the GIL.

rclpy's `Publisher.publish` holds the GIL through `rcl_publish`. Fast DDS 2.14 can block a
send: 333 ms when a new participant's shared-memory port is opened under the participant's
send lock (eProsima/Fast-DDS#6535, any new ROS process on the host), 15-30 ms for a reader
that stopped acknowledging (`qos.REALTIME_HISTORY_QOS`). Blocked there with the GIL, it
stopped the loop's thread too, and the watchdog stopped the arm.

With an `Outbox` the loop only serializes its message (microseconds, no DDS) and queues the
bytes. A POSIX thread of `_sender` (C) hands them, in order, to
`rcl_publish_serialized_message`: a blocked send delays that thread, not the loop, and it
never competes with the loop for the GIL. (A Python thread doing the same, with the GIL
released in each send, slowed the loop to ~340 Hz: bench/results/bringup_outbox_python.json.)
What could not be sent in time (more than `max_queued` waiting) is dropped and counted,
never waited for.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path

from rclpy.serialization import serialize_message

from ._sender import Sender

MAX_QUEUED = 10_000  # messages: 2.5 s of four 1 kHz topics


def _publish_address() -> int:
    """rcl_publish_serialized_message of the librcl this process runs (rclpy's): its path from
    the process's maps, so dlopen returns the loaded library and no second copy."""
    for line in Path("/proc/self/maps").read_text().splitlines():
        path = line.split(maxsplit=5)[-1]
        if Path(path).name.startswith("librcl.so"):
            function = ctypes.CDLL(path).rcl_publish_serialized_message
            return ctypes.cast(function, ctypes.c_void_p).value
    raise RuntimeError("librcl is not loaded (import rclpy first)")


class Outbox:
    """Publish messages in order from a thread that holds no GIL."""

    def __init__(self, max_queued: int = MAX_QUEUED, publish_address: int | None = None):
        # publish_address: rcl's by default; a test's stand-in with rcl's signature
        self._sender = Sender(publish_address or _publish_address(), max_queued)

    def publish(self, publisher, msg) -> bool:
        """Queue `msg` (serialized now: the caller may refill it at once) for `publisher`;
        False when it was dropped (the queue full)."""
        return self._sender.push(publisher.handle.pointer, serialize_message(msg))

    def counts(self) -> dict:
        """Messages sent, dropped (the queue full), failed (rcl refused them), unsent (still
        queued when close gave up on them), still queued."""
        return self._sender.counts()

    def close(self, timeout: float = 1.0, warn=None) -> bool:
        """Send what is queued and end the thread; before the publishers are destroyed. What
        is not sent within `timeout` is dropped, and the send in flight is waited for up to
        `timeout` more: after a True, no publisher is touched again. False: that send never
        returned, and it still uses its publisher (the sender is then never freed). What was
        not sent is told to `warn` (a logger's warning)."""
        closed = self._sender.close(timeout)
        counts = self.counts()
        if warn is not None and (counts["unsent"] or counts["dropped"] or counts["failed"]):
            warn(
                f"outbox: {counts['dropped']} messages dropped (queue full), "
                f"{counts['failed']} refused by rcl, {counts['unsent']} unsent at close"
                + ("" if closed else ", a send that never returned")
            )
        return closed

    def close_before_destroying(self, logger) -> None:
        """`close`, with what was not sent told to logger; for a node about to destroy its
        publishers, its robot already stopped. If a send never returned, it still uses its
        publisher: destroying that, or the DDS participant among the exit handlers, would
        crash the process in that send. The process then leaves at once (exit code 1)."""
        if not self.close(warn=logger.warning):
            logger.error("a DDS send never returned: leaving without destroying the node")
            os._exit(1)
