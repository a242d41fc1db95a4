"""How the 1 kHz nodes (sim_node, controller_node) run: rclpy's EventsExecutor, stopped by flag.

The experimental EventsExecutor (C++) halves rclpy's per-message overhead against the
SingleThreadedExecutor, which matters when every 1 ms step is a few messages. Its spin()
delivers nothing in rclpy 7.1, so it is driven with spin_once. Ctrl-C / SIGTERM only raise a
flag, checked between spin_once calls: an exception would land inside whichever callback
runs, and rclpy's own handler would invalidate the context under it.
"""

from __future__ import annotations

import gc
import signal
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions


def spin_node(make_node: Callable[[], Node], args=None) -> None:
    """rclpy.init, build the node, spin it until SIGINT/SIGTERM or shutdown, clean up."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):  # also when started with SIGINT ignored
        signal.signal(sig, lambda *_: stop.append(True))
    node = None
    try:
        node = make_node()
        # Everything built so far (models, compiled code, messages) lives as long as the node:
        # out of the collector's sight, a full collection no longer stalls the loop for ms.
        gc.freeze()
        executor = EventsExecutor()
        executor.add_node(node)
        while rclpy.ok() and not stop:
            executor.spin_once(timeout_sec=0.05)
    except ExternalShutdownException:
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
