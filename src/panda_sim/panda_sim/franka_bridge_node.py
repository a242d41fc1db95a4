"""`franka_bridge_node`: a real Panda behind the sim's topics (`joint_states`, `effort_commands`).

Publishes `joint_states` (sensor_msgs/JointState: position, velocity, effort = measured joint
torque; stamp = robot time, so consecutive states are 1 ms apart) for every new robot state,
polled at 1 kHz, and takes FULL joint torques on `effort_commands`
(std_msgs/Float64MultiArray, N·m), as the sim does. The work (gravity subtraction, clamp,
watchdog, backends) is `franka_bridge.py`.

Exit codes: 0 on Ctrl-C (the robot is stopped first), 1 when the watchdog stopped the robot
or the backend failed, 2 when torque control is not enabled or the backend is unavailable.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from sens_planner.payload import NOMINAL
from sens_planner.recording import HISTORY_QOS

from .franka_bridge import (
    DEFAULT_COMMAND_TIMEOUT_S,
    BackendUnavailable,
    BridgeConfig,
    TorqueBridge,
    TorqueControlRefused,
    make_backend,
)
from .sim_node import QOS

POLL_PERIOD_S = 0.001

PARAMETERS = {  # name: (default, description)
    "backend": ("panda_py", '"panda_py" (a Panda over libfranka 0.9), "fake" (simulated), "fr3"'),
    "robot_ip": ("", "address of the robot's control unit (panda_py)"),
    "enable_torque_control": (False, "must be true for the bridge to command torques"),
    "payload": (NOMINAL.tolist(), "payload announced with setLoad and subtracted with g(q, p)"),
    "command_timeout": (DEFAULT_COMMAND_TIMEOUT_S, "s without a valid command: robot stopped"),
}


class FrankaBridgeNode(Node):
    def __init__(self):
        super().__init__("franka_bridge")
        values = {
            name: self.declare_parameter(name, default, ParameterDescriptor(description=d)).value
            for name, (default, d) in PARAMETERS.items()
        }
        config = BridgeConfig(
            np.asarray(values["payload"]),
            values["command_timeout"],
            values["enable_torque_control"],
        )
        self.bridge = TorqueBridge(make_backend(values["backend"], values["robot_ip"]), config)
        self.fault: str | None = None
        self.names = list(self.bridge.dynamics.robot.joint_names)
        load = self.bridge.start()  # TorqueControlRefused / BackendUnavailable
        self.get_logger().info(
            f"backend {values['backend']}: load {load.mass:.3f} kg at "
            f"{np.array2string(load.com_flange_m, precision=4)} m (flange) set; torque "
            f"control starts with the first command, watchdog {config.command_timeout} s"
        )
        self.last_stamp: int | None = None
        self.state_pub = self.create_publisher(JointState, "joint_states", HISTORY_QOS)
        self.create_subscription(Float64MultiArray, "effort_commands", self.on_command, QOS)
        self.create_timer(POLL_PERIOD_S, self.on_poll)

    def on_poll(self) -> None:
        try:
            reading = self.bridge.read()
        except Exception as err:  # the robot's errors (reflexes, connection) end the bridge
            self.fail(f"robot state: {err}")
            return
        if reading.stamp_ns != self.last_stamp:
            self.last_stamp = reading.stamp_ns
            msg = JointState(name=self.names)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(reading.stamp_ns, 10**9)
            msg.position, msg.velocity = reading.q.tolist(), reading.dq.tolist()
            msg.effort = reading.tau_measured.tolist()
            self.state_pub.publish(msg)
        reason = self.bridge.check(time.monotonic())
        if reason is not None:
            self.fail(reason)

    def on_command(self, msg: Float64MultiArray) -> None:
        try:
            reason = self.bridge.command(msg.data, time.monotonic())
        except Exception as err:
            self.fail(f"torque command: {err}")
            return
        if reason is not None:
            self.get_logger().warning(reason, throttle_duration_sec=1.0)

    def fail(self, reason: str) -> None:
        self.bridge.stop()
        if self.fault is None:
            self.fault = reason
            self.get_logger().error(reason)


def main(args=None) -> int:
    rclpy.init(args=args)
    node, code = None, 0
    executor = SingleThreadedExecutor()
    try:
        node = FrankaBridgeNode()
        executor.add_node(node)
        while rclpy.ok() and node.fault is None:
            executor.spin_once(timeout_sec=0.1)
        code = 0 if node.fault is None else 1
    except (TorqueControlRefused, BackendUnavailable, ValueError) as err:
        rclpy.logging.get_logger("franka_bridge").error(f"not started: {err}")
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.bridge.stop()  # zero torque, then stop, whatever ended the loop
            executor.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
