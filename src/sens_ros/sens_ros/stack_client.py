"""A process's own client of the node stack: one node in a ROS context of its own, that waits
for answers by spinning it, with the project's one client of the controller's
ExecuteTrajectory action (sens-execute, the ROS campaign, bringup's readiness, the tests and
benches all use it) and of its MoveJoints action."""

from __future__ import annotations

import time

import rclpy
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from sens_core.environment import dds_on_loopback
from sens_msgs.action import ExecuteTrajectory, MoveJoints

PLAN_SERVICE = "/sens_planner/plan"
EXECUTE_ACTION = "/sens_controller/execute"
MOVE_ACTION = "/sens_controller/move_joints"


class NoAnswer(TimeoutError):
    """Nothing came in time; the message says what, and how long was waited."""


class StackClient:
    """`name`'s node, its executor (a SingleThreadedExecutor unless `executor_type`) and the
    execute action's client; `node_options` go to rclpy.create_node."""

    def __init__(
        self,
        name: str,
        domain_id: int | None = None,
        executor_type=SingleThreadedExecutor,
        **node_options,
    ):
        self.context = rclpy.Context()
        dds_on_loopback()  # before this context starts DDS
        rclpy.init(
            context=self.context,
            domain_id=domain_id,
            signal_handler_options=SignalHandlerOptions.NO,
        )
        self.node = rclpy.create_node(name, context=self.context, **node_options)
        self.executor = executor_type(context=self.context)
        self.executor.add_node(self.node)
        self.action = ActionClient(self.node, ExecuteTrajectory, EXECUTE_ACTION)
        self.move_action = ActionClient(self.node, MoveJoints, MOVE_ACTION)

    def close(self) -> None:
        self.action.destroy()
        self.move_action.destroy()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def spin_until(self, done, timeout: float, what: str, between=None, period: float = 0.01):
        """Spin until `done()`; `between()` runs between spins. NoAnswer after `timeout` s."""
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                raise NoAnswer(f"no {what} within {timeout:g} s")
            if between is not None:
                between()
            self.executor.spin_once(timeout_sec=period)

    def answer(self, future, timeout: float, what: str, between=None, period: float = 0.01):
        """The future's result (cancelled on NoAnswer)."""
        try:
            self.spin_until(future.done, timeout, what, between, period)
        except NoAnswer:
            future.cancel()
            raise
        return future.result()

    def send_goal(self, trajectory_msg, timeout: float, feedback=None):
        """The goal handle of an ExecuteTrajectory goal, accepted or not."""
        self.spin_until(self.action.server_is_ready, timeout, f"{EXECUTE_ACTION} action server")
        goal = ExecuteTrajectory.Goal(trajectory=trajectory_msg)
        sent = self.action.send_goal_async(goal, feedback_callback=feedback)
        return self.answer(sent, timeout, "goal response")

    def send_move(self, positions, timeout: float, max_speed: float = 0.0, joint_names=()):
        """The goal handle of a MoveJoints goal to `positions` (rad), accepted or not."""
        self.spin_until(self.move_action.server_is_ready, timeout, f"{MOVE_ACTION} action server")
        goal = MoveJoints.Goal(
            joint_names=list(joint_names), positions=[float(x) for x in positions],
            max_speed=float(max_speed),
        )  # fmt: skip
        return self.answer(self.move_action.send_goal_async(goal), timeout, "move response")

    def goal_result(
        self, handle, timeout: float, between=None, period: float = 0.01
    ) -> tuple[int, object]:
        """(status, ExecuteTrajectory.Result) of an accepted goal."""
        result = handle.get_result_async()
        response = self.answer(result, timeout, "goal result", between, period)
        return response.status, response.result
