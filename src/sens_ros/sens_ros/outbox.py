"""Publishing off a 1 kHz loop's thread, with the GIL released while DDS sends.

rclpy's `Publisher.publish` holds the GIL through `rcl_publish`. Fast DDS 2.14 can block a
send: 333 ms when a new participant's shared-memory port is opened under the participant's
send lock (eProsima/Fast-DDS#6535, any new ROS process on the host), 15-30 ms for a reader
that stopped acknowledging (`qos.REALTIME_HISTORY_QOS`). Blocked there with the GIL, it
stopped the loop's thread too, and the watchdog stopped the arm.

With an `Outbox` the loop only serializes its message (microseconds, no DDS) and queues the
bytes. One thread of the outbox's own hands them, in order, to
`rcl_publish_serialized_message` through ctypes, which releases the GIL for the call: a
blocked send delays that thread, not the loop. What the outbox could not send in time (more
than `max_queued` waiting) is dropped and counted, never waited for.
"""

from __future__ import annotations

import ctypes
import queue
import sys
import threading
from pathlib import Path

from rclpy.serialization import serialize_message

MAX_QUEUED = 10_000  # messages: 2.5 s of four 1 kHz topics


class _SerializedMessage(ctypes.Structure):
    """rcl_serialized_message_t (rcutils_uint8_array_t): the buffer, its length and capacity,
    and an allocator (five pointers) that publishing never calls."""

    _fields_ = [
        ("buffer", ctypes.c_void_p),
        ("buffer_length", ctypes.c_size_t),
        ("buffer_capacity", ctypes.c_size_t),
        ("allocator", ctypes.c_void_p * 5),
    ]


def _loaded_rcl() -> ctypes.CDLL:
    """The librcl this process already runs (rclpy's): its path from the process's maps, so
    dlopen returns the loaded library and no second copy."""
    for line in Path("/proc/self/maps").read_text().splitlines():
        path = line.split(maxsplit=5)[-1]
        if Path(path).name.startswith("librcl.so"):
            return ctypes.CDLL(path)
    raise RuntimeError("librcl is not loaded (import rclpy first)")


_rcl = _loaded_rcl() if sys.platform == "linux" else None
_publish = _rcl.rcl_publish_serialized_message
_publish.argtypes = [ctypes.c_void_p, ctypes.POINTER(_SerializedMessage), ctypes.c_void_p]
_publish.restype = ctypes.c_int  # rcl_ret_t, RCL_RET_OK = 0


class Outbox:
    """Publish messages in order from a thread of its own that holds no GIL while it sends."""

    def __init__(self, name: str = "outbox", max_queued: int = MAX_QUEUED):
        self.max_queued = max_queued
        self.dropped = 0  # messages not sent: the queue was full
        self.failed = 0  # messages rcl refused (their publisher gone)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._send, name=name, daemon=True)
        self._thread.start()

    def publish(self, publisher, msg) -> None:
        """Queue `msg` (serialized now: the caller may refill it at once) for `publisher`."""
        if self._queue.qsize() >= self.max_queued:
            self.dropped += 1
            return
        self._queue.put((publisher.handle.pointer, serialize_message(msg)))

    def close(self, timeout: float = 1.0) -> None:
        """Send what is queued (within `timeout`), then end the thread; before the
        publishers are destroyed."""
        self._queue.put(None)
        self._thread.join(timeout)

    def _send(self) -> None:
        message = _SerializedMessage()
        while (item := self._queue.get()) is not None:
            pointer, data = item
            message.buffer = ctypes.cast(ctypes.c_char_p(data), ctypes.c_void_p)
            message.buffer_length = message.buffer_capacity = len(data)
            if _publish(pointer, ctypes.byref(message), None) != 0:
                self.failed += 1
