"""The outbox: what a 1 kHz loop publishes goes out in order from a thread of its own, and a
send that blocks (as Fast DDS's can, outbox.py) never blocks the loop."""

from __future__ import annotations

import ctypes
import threading
import time

import pytest
import rclpy
from ros_harness import claim_domains
from sensor_msgs.msg import JointState

from sens_ros import outbox
from sens_ros.messages import joint_state
from sens_ros.qos import HISTORY_QOS, REALTIME_HISTORY_QOS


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
    box, msg, n = outbox.Outbox(), JointState(name=names), 3000
    for k in range(n):  # one message object, refilled as the loop does
        box.publish(pub, joint_state(msg, 1_000_000 * k, [k] * 7, [-k] * 7, [0.5 * k] * 7))
    deadline = time.monotonic() + 30
    while len(got) < n and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)  # one message a call
    box.close()
    stamps = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in got]
    assert stamps == [1_000_000 * k for k in range(n)]
    assert all(list(m.position) == [k] * 7 and list(m.effort) == [0.5 * k] * 7 for k, m in
               enumerate(got))  # fmt: skip
    assert box.dropped == 0 and box.failed == 0


def test_a_blocked_send_never_blocks_the_caller(node, monkeypatch):
    """While the send thread is stuck in rcl (here: waiting, GIL released, as the ctypes call
    is), publish returns at once: up to max_queued messages wait, the rest are counted as
    dropped; once the send returns, the queued ones go out in order."""
    node, _ = node
    pub = node.create_publisher(JointState, "outbox_blocked", REALTIME_HISTORY_QOS)
    entered, release, sent = threading.Event(), threading.Event(), []

    def stuck_publish(pointer, message, allocation):
        entered.set()
        release.wait()
        sent.append(ctypes.string_at(message._obj.buffer, message._obj.buffer_length))
        return 0

    monkeypatch.setattr(outbox, "_publish", stuck_publish)
    box = outbox.Outbox(max_queued=100)
    msg = JointState(name=["j"])
    box.publish(pub, joint_state(msg, 0, [0.0], [0.0], [0.0]))
    assert entered.wait(10)
    for k in range(1, 251):
        box.publish(pub, joint_state(msg, k, [float(k)], [0.0], [0.0]))
    assert box.dropped == 150 and not release.is_set()
    release.set()
    box.close(timeout=10)
    serialized = [rclpy.serialization.deserialize_message(b, JointState) for b in sent]
    assert [m.header.stamp.nanosec for m in serialized] == list(range(101))


def test_the_send_is_a_foreign_call_without_the_gil():
    """ctypes releases the GIL around calls into a CDLL (not a PyDLL): rcl's publish, however
    long Fast DDS holds it, leaves the loop's thread running."""
    assert type(outbox._rcl) is ctypes.CDLL
    assert outbox._publish.restype is ctypes.c_int
