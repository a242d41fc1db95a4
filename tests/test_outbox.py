"""The outbox: what a 1 kHz loop publishes goes out in order from a sender thread of its own,
and a send that blocks (as Fast DDS's can, outbox.py) never blocks the loop."""

from __future__ import annotations

import ctypes
import subprocess
import sys
import threading
import time

import pytest
import rclpy
from ros_harness import claim_domains
from sensor_msgs.msg import JointState

from sens_ros.messages import joint_state
from sens_ros.outbox import Outbox
from sens_ros.qos import HISTORY_QOS


@pytest.fixture
def node():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=claim_domains(1)[0])
    node = rclpy.create_node("outbox_test", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    yield node, executor
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=context)


def test_every_message_arrives_in_order_though_the_loop_refills_it(node):
    node, executor = node
    pub = node.create_publisher(JointState, "outbox_states", HISTORY_QOS)  # keeps all 3000
    got = []
    node.create_subscription(JointState, "outbox_states", got.append, HISTORY_QOS)
    names = [f"j{i}" for i in range(7)]
    while pub.get_subscription_count() == 0:
        executor.spin_once(timeout_sec=0.05)
    box, msg, n = Outbox(), JointState(name=names), 3000
    for k in range(n):  # one message object, refilled as the loop does
        assert box.publish(pub, joint_state(msg, 1_000_000 * k, [k] * 7, [-k] * 7, [0.5 * k] * 7))
    deadline = time.monotonic() + 30
    while len(got) < n and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)  # one message a call
    assert box.close()
    stamps = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in got]
    assert stamps == [1_000_000 * k for k in range(n)]
    assert all(list(m.position) == [k] * 7 and list(m.effort) == [0.5 * k] * 7 for k, m in
               enumerate(got))  # fmt: skip
    assert box.counts() == {"sent": n, "dropped": 0, "failed": 0, "unsent": 0, "queued": 0}


# rcl_publish_serialized_message(publisher, message, allocation) -> rcl_ret_t
PUBLISH = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p)


class _Serialized(ctypes.Structure):
    _fields_ = [("buffer", ctypes.c_void_p), ("length", ctypes.c_size_t)]


def test_a_blocked_send_never_blocks_the_caller(node):
    """While the sender is stuck in a send (a stand-in for rcl's, waiting), publish returns at
    once: up to max_queued messages wait (the one being sent among them), the rest are
    dropped and counted; once the send
    returns, the queued ones go out in order, each to its publisher; refusals are counted."""
    node, _ = node
    pubs = [node.create_publisher(JointState, f"outbox_{i}", HISTORY_QOS) for i in range(2)]
    entered, release, sent = threading.Event(), threading.Event(), []

    def stuck_publish(publisher, message, allocation):
        entered.set()
        release.wait()
        m = _Serialized.from_address(message)
        sent.append((publisher, ctypes.string_at(m.buffer, m.length)))
        return 1 if len(sent) == 1 else 0  # rcl refused the first

    publish = PUBLISH(stuck_publish)  # kept alive until closed
    box = Outbox(max_queued=100, publish_address=ctypes.cast(publish, ctypes.c_void_p).value)
    msg = JointState(name=["j"])
    assert box.publish(pubs[0], joint_state(msg, 0, [0.0], [0.0], [0.0]))
    assert entered.wait(10)
    queued = [box.publish(pubs[k % 2], joint_state(msg, k, [k], [0], [0])) for k in range(1, 251)]
    assert queued == [True] * 99 + [False] * 151 and not release.is_set()
    release.set()
    assert box.close(timeout=10)
    got = [(p, rclpy.serialization.deserialize_message(b, JointState)) for p, b in sent]
    assert [m.header.stamp.nanosec for _, m in got] == list(range(100))
    assert [p for p, _ in got] == [pubs[k % 2].handle.pointer for k in range(100)]
    assert box.counts() == {"sent": 99, "dropped": 151, "failed": 1, "unsent": 0, "queued": 0}
    assert not box.publish(pubs[0], msg)  # closed: dropped, never queued


def test_close_gives_up_on_a_send_that_never_returns_and_sends_nothing_after():
    """What waits behind a send that does not return in time is dropped: once close has
    returned, the sender touches no publisher again (the node destroys them next)."""
    forever, calls = threading.Event(), []
    publish = PUBLISH(lambda *_: calls.append(1) or forever.wait() and 0)
    box = Outbox(publish_address=ctypes.cast(publish, ctypes.c_void_p).value)
    for _ in range(5):
        box._sender.push(1, b"x")
    assert not box.close(timeout=0.2)
    forever.set()  # the send in flight returns; the four behind it are never sent
    assert box.close(timeout=10)
    assert calls == [1]
    assert box.counts() == {"sent": 1, "dropped": 0, "failed": 0, "unsent": 4, "queued": 0}


LEAVER = """
import ctypes, threading
from sens_ros.outbox import Outbox

PUBLISH = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p)
entered, forever = threading.Event(), threading.Event()
publish = PUBLISH(lambda *_: entered.set() or forever.wait() and 0)
box = Outbox(publish_address=ctypes.cast(publish, ctypes.c_void_p).value)
box._sender.push(1, b"x")
entered.wait(10)

class Logger:
    def warning(self, text): print("warning:", text, flush=True)
    def error(self, text): print("error:", text, flush=True)

box.close_before_destroying(Logger())
print("destroyed the node", flush=True)
"""


def test_a_send_that_never_returns_makes_the_node_leave_before_destroying_anything():
    """close_before_destroying with a send stuck for good: the process says why and exits 1
    at once, never reaching the node's destruction (which would crash in that send)."""
    done = subprocess.run(
        [sys.executable, "-c", LEAVER], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 1, done.stdout + done.stderr
    assert "a DDS send never returned" in done.stdout
    assert "destroyed the node" not in done.stdout
