"""`sens-execute FILE [--move-to-start] [--json]`: run a trajectory file on the controller, for
users without `ros2`.

Reads and checks the file (`Trajectory.load`), asks the controller which robot it drives (its
`robot` parameter) and refuses a trajectory planned for another one, sends the goal to
`/sens_controller/execute`, shows the progress on stderr and prints the result: `success`,
`message`, `position_error_norm` (m) and `velocity_error_norm` (m/s) at t̄, as a line or, with
`--json`, one JSON object. With `--move-to-start` the arm first goes to the trajectory's start
joints by the controller's slow, checked joint move (`/sens_controller/move_joints`): how a
robot that is never reset starts a plan again. Every process runs with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.

Exit codes: 0 the run succeeded; 1 it (or the move before it) failed, was aborted or the goal
was rejected (the controller's log says why); 2 bad input (unreadable or invalid file, a
trajectory for another robot, no controller within --timeout).
"""

from __future__ import annotations

import argparse
import json
import sys

from action_msgs.msg import GoalStatus
from rcl_interfaces.srv import GetParameters
from rclpy.parameter import parameter_value_to_python

from sens_core.environment import configure
from sens_core.limits import WAIT_S, InvalidInput, Range, argument
from sens_core.trajectory import Trajectory
from sens_msgs.action import ExecuteTrajectory, MoveJoints
from sens_ros.messages import trajectory_to_msg
from sens_ros.stack_client import NoAnswer, StackClient

from .joint_move import MOVE_SPEED

CONTROLLER = "/sens_controller"
MOVE_SPEED_S = Range(0.01, 1.0, "rad/s")  # the controller refuses more than v_max/4
RESULT_MARGIN_S = 30.0  # beyond the trajectory's duration, before giving up on the result
MOVE_RESULT_S = 120.0  # a joint move's result: 2 m of joint travel at 0.05 rad/s and a settle
STATUS = {
    GoalStatus.STATUS_SUCCEEDED: "succeeded",
    GoalStatus.STATUS_ABORTED: "aborted",
    GoalStatus.STATUS_CANCELED: "canceled",
}


class Refused(Exception):
    """Bad input: exit code 2."""


class ExecuteClient(StackClient):
    """The controller's robot parameter and its execute action."""

    def __init__(self):
        super().__init__("sens_execute")

    def controller_robot(self, timeout: float) -> str:
        client = self.node.create_client(GetParameters, f"{CONTROLLER}/get_parameters")
        self.spin_until(client.service_is_ready, timeout, f"controller ({CONTROLLER})")
        future = client.call_async(GetParameters.Request(names=["robot"]))
        (value,) = self.answer(future, timeout, "answer to the robot parameter").values
        return parameter_value_to_python(value)

    def run(self, traj: Trajectory, timeout: float, progress) -> tuple[str, object]:
        """(status name, ExecuteTrajectory.Result) of the trajectory's run."""
        handle = self.send_goal(trajectory_to_msg(traj), timeout, progress)
        if not handle.accepted:
            return "rejected", ExecuteTrajectory.Result(
                message="goal rejected by the controller (its log says why)"
            )
        status, result = self.goal_result(handle, traj.duration + RESULT_MARGIN_S)
        return STATUS.get(status, f"status {status}"), result

    def move_to(self, positions, timeout: float, speed: float) -> tuple[str, object]:
        """(status name, MoveJoints.Result) of a joint move to `positions`."""
        handle = self.send_move(positions, timeout, speed)
        if not handle.accepted:
            return "rejected", MoveJoints.Result(
                message="move rejected by the controller (its log says why)"
            )
        status, result = self.goal_result(handle, MOVE_RESULT_S)
        return STATUS.get(status, f"status {status}"), result


def main(argv=None) -> int:
    configure()  # the process's environment first (sens_core.environment)
    parser = argparse.ArgumentParser(prog="sens-execute", description=__doc__.splitlines()[0])
    parser.add_argument("file", help="trajectory file (sens-plan, sens-campaign)")
    parser.add_argument(
        "--move-to-start",
        action="store_true",
        help="first move the arm to the trajectory's start joints (slow, checked joint move)",
    )
    parser.add_argument(
        "--move-speed",
        type=argument(MOVE_SPEED_S),
        default=MOVE_SPEED,
        help=f"peak joint speed of that move, rad/s (default {MOVE_SPEED})",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--timeout", type=argument(WAIT_S), default=20.0, help="s to find the controller"
    )
    args = parser.parse_args(argv)
    client = None
    try:
        traj = Trajectory.load(args.file)
        client = ExecuteClient()
        robot = client.controller_robot(args.timeout)
        if traj.robot != robot:
            raise Refused(
                f"{args.file} was planned for robot {traj.robot!r}; the controller drives {robot!r}"
            )

        if args.move_to_start:
            status, moved = client.move_to(traj.start_joints, args.timeout, args.move_speed)
            if status != "succeeded":
                print(f"sens-execute: the move to the start {status}: {moved.message}")
                return 1
            sys.stderr.write(f"  moved to the start: {moved.message}\n")

        def progress(feedback):
            f = feedback.feedback
            sys.stderr.write(
                f"\r  {100 * f.progress:5.1f} %  t = {f.time_from_start:5.2f} s  "
                f"tracking error {1e3 * f.tracking_error:6.2f} mm"
            )

        status, result = client.run(traj, args.timeout, progress)
        sys.stderr.write("\n")
    except (InvalidInput, Refused, NoAnswer) as err:
        print(f"sens-execute: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 1
    finally:
        if client is not None:
            client.close()
    out = {
        "success": bool(result.success),
        "status": status,
        "message": result.message,
        "position_error_norm": result.position_error_norm,
        "velocity_error_norm": result.velocity_error_norm,
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"{status}: {out['message']}; position error {1e3 * out['position_error_norm']:.3f} "
            f"mm, velocity error {1e3 * out['velocity_error_norm']:.3f} mm/s at t̄"
        )
    return 0 if out["success"] else 1


if __name__ == "__main__":
    sys.exit(main())
