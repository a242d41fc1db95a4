"""`TopicRecorder`: live topics into a rosbag2 MCAP file (`recording.BagWriter`), off the loop.

A 1 kHz lockstep run is four messages a millisecond. Taken one per wait of an rclpy
executor, they cost the recording process most of a core in the executor's Python (the wait
set rebuilt per message), a core the sim and the controller then wait for. The recorder
therefore spins nothing: its subscriptions belong to no executor, and its own thread wakes
every `period_s` and takes everything waiting on all of them (`take_message` until empty),
in the order it was published, a few hundred messages per wake under load.
"""

from __future__ import annotations

import struct
import threading
import time

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.type_support import check_is_valid_msg_type

from sens_core.robot import NS_PER_S

from .qos import HISTORY_QOS
from .recording import LIVE_OFFER, BagError, BagWriter, type_name

OFFER_WAIT_S = 1.0  # for a message's publisher to show in the graph
PERIOD_S = 0.01  # between takes: 40 messages of a 1 kHz run, well inside the queue depth


def header_stamp_ns(data: bytes) -> int:
    """The stamp (ns) of a serialized message whose first field is a std_msgs/Header: after
    the 4-byte CDR encapsulation, int32 sec and uint32 nanosec, in the byte order it names."""
    order = "<" if data[1] & 1 else ">"
    sec, nanosec = struct.unpack_from(f"{order}iI", data, 4)
    return sec * NS_PER_S + nanosec


class TopicRecorder(Node):
    """A node that writes every message of `topics` [(name, message class)] to `bag`.

    `TopicRecorder(bag, RUN_TOPICS.items())` records what write_run writes for a live run.

    Reliable subscriptions with a deep queue, raw bytes (nothing is deserialised), taken by
    the recorder's own thread (module doc; no executor spins them). Log time = the node's
    clock (wall time) when a message is taken, publish time = the publisher's source
    timestamp; each channel carries the QoS its publishers offered. Close the bag after
    `destroy_node()` or `pause()`.
    `record(bag)` switches to another bag (None: no bag) and `pause()` drops what arrives,
    without re-subscribing, so a campaign loses nothing to discovery between runs; from
    `record` on, only messages published after it count (a backlog still being delivered is
    dropped), and the raw messages of the `keep` topics are in `kept[topic]`, their
    publishers' source timestamps (ns) in `kept_sent[topic]`; `counts[topic]` counts what
    was written. A write that fails (BagError) stops the recording into that bag and is
    kept in `error`.

    `clock_topic` (a recorded topic with a std_msgs/Header first, e.g. the sim's
    /joint_states): log time = the stamp of its latest message instead of the node's clock.
    A lockstep sim's states carry its time, so this is sim time without a /clock
    subscription; the messages of one take are handled in the order they were published,
    so a command is logged at the stamp of the state before it.
    """

    def __init__(
        self,
        bag: BagWriter | None,
        topics,
        node_name: str = "sens_recorder",
        keep=(),
        clock_topic: str | None = None,
        period_s: float = PERIOD_S,
        **node_kwargs,
    ):
        super().__init__(node_name, **node_kwargs)
        self.bag, self.active, self.since_ns = bag, True, 0
        self.clock_topic = None if clock_topic is None else self.resolve_topic_name(clock_topic)
        self.clock_ns = 0  # the latest stamp on clock_topic
        self.error: BagError | None = None  # the write that failed, if one did
        self.counts: dict[str, int] = {}
        self.kept = {self.resolve_topic_name(t): [] for t in keep}
        self.kept_sent = {topic: [] for topic in self.kept}
        self._subscriptions_taken = []  # (handle, message class, topic, type name)
        self._offers: dict[str, list] = {}  # topic -> QoS its publishers last offered
        with self.handle:
            for topic, msg_type in topics:
                name = self.resolve_topic_name(topic)
                check_is_valid_msg_type(msg_type)  # loads its type support
                handle = _rclpy.Subscription(
                    self.handle, msg_type, name, HISTORY_QOS.get_c_qos_profile()
                )
                self._subscriptions_taken.append((handle, msg_type, name, type_name(msg_type)))
                self.counts[name] = 0
        self._lock = threading.Lock()  # one take at a time, and record/pause between takes
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._pump, args=(period_s,), daemon=True)
        self._thread.start()

    def record(self, bag: BagWriter | None) -> None:
        """Record into `bag` what is published from now on; counts and kept messages anew."""
        with self._lock:
            self.bag, self.active, self.since_ns = bag, True, time.time_ns()
            self.error = None
            self.counts = dict.fromkeys(self.counts, 0)
            for kept in (*self.kept.values(), *self.kept_sent.values()):
                kept.clear()

    def pause(self) -> None:
        """Drop what arrives until the next `record` (the caller closes the bag)."""
        with self._lock:
            self.bag, self.active = None, False

    def kept_since(self, topic: str, start: int = 0) -> tuple[list[bytes], list[int]]:
        """The raw messages kept on `topic` from index `start`, and their source stamps."""
        with self._lock:
            return self.kept[topic][start:], self.kept_sent[topic][start:]

    def take(self) -> int:
        """Take and handle everything waiting now, in publication order; how many."""
        with self._lock:
            taken = []
            for handle, msg_type, topic, type_ in self._subscriptions_taken:
                with handle:
                    while (message := handle.take_message(msg_type, True)) is not None:
                        data, info = message
                        taken.append((info["source_timestamp"], topic, type_, data))
            taken.sort(key=lambda m: m[0])
            for sent_ns, topic, type_, data in taken:
                self._on_message(topic, type_, data, sent_ns)
            return len(taken)

    def destroy_node(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join()
        for handle, *_ in self._subscriptions_taken:
            handle.destroy_when_not_in_use()
        self._subscriptions_taken = []
        super().destroy_node()

    def _pump(self, period_s: float) -> None:
        while not self._stop.wait(period_s):
            try:
                self.take()
            except Exception as err:  # noqa: BLE001 - a dying context (shutdown): stop
                if not self._stop.is_set() and self.context.ok():
                    self.get_logger().error(f"recorder stopped: {err!r}")
                return

    def _offers_on(self, topic: str) -> list:
        return [e.qos_profile for e in self.get_publishers_info_by_topic(topic)]

    def _offers_for(self, topic: str) -> list:
        """The QoS the topic's publishers offer now, else when first seen. A message can
        come before its publisher shows in this node's graph (discovery runs apart from
        the data): wait for it, bounded."""
        deadline = time.monotonic() + OFFER_WAIT_S
        while not (offers := self._offers_on(topic) or self._offers.get(topic)):
            if time.monotonic() > deadline:
                return [LIVE_OFFER]
            time.sleep(0.005)
        self._offers[topic] = offers
        return offers

    def _on_message(self, topic: str, type_: str, data: bytes, sent_ns: int) -> None:
        if topic == self.clock_topic:
            self.clock_ns = header_stamp_ns(data)
        if not self.active or sent_ns < self.since_ns:
            return
        if topic in self.kept:
            self.kept[topic].append(data)
            self.kept_sent[topic].append(sent_ns)
        if self.bag is None:
            return
        try:
            if self.counts[topic] == 0:
                self.bag.add_topic(topic, type_, self._offers_for(topic))
            now_ns = (
                self.get_clock().now().nanoseconds if self.clock_topic is None else self.clock_ns
            )
            self.bag.write_serialized(topic, type_, data, now_ns, sent_ns)
        except BagError as err:  # a full disk: the owner reads `error`; the node lives on
            self.error, self.bag = err, None
            return
        self.counts[topic] += 1
