"""`controller_node`: the 1 kHz task-space torque controller (6)-(7) as a ROS 2 node.

One command on `effort_commands` (std_msgs/Float64MultiArray, 7 torques, N·m, labelled
with the stamp of the state it answers: `messages.effort_command`) for every `joint_states`
message, and the same command again when that state is re-offered; action server
`~/execute` (sens_msgs/action/ExecuteTrajectory).
While a trajectory is tracked it also publishes, per state, `~/reference`
(Float64MultiArray [t, s_d(6), ṡ_d(6), s̈_d(6)]) and `~/ee_state` (Float64MultiArray
[t, r_e(3), v_e(3)]), t = reference time (s since the first state of the run), base frame,
m, rad, m/s. The work is done by `torque_controller.TorqueController`.

With the parameter `hardware` (a backend: `fr3`, `panda_py`, `fake`; or `sim`, the lockstep
MuJoCo sim with its `panda_sim` node hosted in this process) the node owns the plant instead
(`hardware.HardwareLoop`, the ros2_control way): its own thread reads the robot, runs the
law and writes the torque, with no middleware in the loop; it then publishes `joint_states`
(robot time) and the command on `effort_commands` for everyone else. The load
announced to the robot (setLoad) is `payload_nominal` at start. A robot error or the
watchdog (`command_timeout`) stops the robot and ends the node with exit code 1; exit 2 when
torque control is not enabled or the backend cannot be used.

Executor: rclpy's EventsExecutor on one thread (`sens_ros.spinning`), with the goal
execution a coroutine that wakes at 100 Hz (cancel, outcome; feedback at 20 Hz), so the
action server never blocks the joint-state callback and no lock is needed. Measured on 2 cores, a
MultiThreadedExecutor with separate callback groups ran the lockstep loop at ~340 Hz, the
SingleThreadedExecutor at ~840 Hz (GIL and wait-set overhead).
"""

from __future__ import annotations

import array
import itertools
import sys
import threading
import time
import traceback
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from sens_core.control_law import Gains
from sens_core.dynamics import Dynamics
from sens_core.environment import configure
from sens_core.friction import JointFriction
from sens_core.payload_file import compensated_friction
from sens_core.robot import Robot
from sens_core.trajectory import Trajectory, file_validator
from sens_msgs.action import ExecuteTrajectory, MoveJoints
from sens_ros.messages import effort_command, joint_state, stamp_of, trajectory_from_msg
from sens_ros.outbox import Outbox
from sens_ros.parameters import declare
from sens_ros.qos import HISTORY_QOS, LATEST_QOS, REALTIME_HISTORY_QOS
from sens_ros.spinning import spin_node

from .joint_move import MOVE_SPEED, check_move
from .parameters import CONTROLLER, HOSTED_SIM
from .torque_controller import ControllerConfig, TorqueController

TICK_S = 0.01  # running goals wake at 100 Hz: a run's end is answered within 10 ms
FEEDBACK_EVERY = 5  # ticks between feedback messages: 20 Hz
NO_STATE_TIMEOUT_S = 1.0  # wall time without joint states that aborts a running goal
SPIN_PAUSE_S = 0.002  # hardware: between the executor's passes (goal ticks every 10 ms)


def config_from(values: dict, friction: JointFriction | None = None) -> ControllerConfig:
    """The core's configuration from the node's parameters, with the `friction` its law
    compensates (read once, from `friction_compensation`, when the node starts)."""
    gains = Gains(
        K_s=values["K_s"],
        D_s=values["D_s"],
        K_I=values["K_I"] if values["integral_action"] else 0.0,
        k_d=values["k_d"],
    )
    settings = {name: values[name] for name in ControllerConfig.settings()}
    return ControllerConfig(gains, np.asarray(values["payload_nominal"]), friction, **settings)


class ControllerNode(Node):
    def __init__(self):
        super().__init__(CONTROLLER.node)
        values = declare(self, CONTROLLER)
        self.hardware = values["hardware"]
        file_validator()  # built now, not by a goal's file beside the 1 kHz loop
        robot = Robot(values["robot"])
        self.compensated = compensated_friction(values["friction_compensation"], robot)
        config = self._allowed(config_from(values, self.compensated))
        self.core = TorqueController(config, Dynamics(robot))
        self.lock = threading.Lock()  # the core's state: the loop's thread and the executor's
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.names = list(self.core.dynamics.robot.joint_names)
        self._command = effort_command([], 0)  # reused: the answer to core.answered_ns
        self._answered = False
        self.last_state_wall = time.monotonic()
        self.exit_code = 0
        self.fault: str | None = None  # why the robot stopped (hardware): nothing runs again
        # A robot's loop runs on wall time: a shorter history bounds what a dead reader costs it,
        # and its messages go out from an outbox's thread (a send Fast DDS blocks holds no GIL).
        wall_clock = self.hardware not in ("", HOSTED_SIM)
        qos = REALTIME_HISTORY_QOS if wall_clock else HISTORY_QOS
        self.outbox = Outbox() if wall_clock else None
        self._send = self.outbox.publish if wall_clock else lambda pub, msg: pub.publish(msg)
        self.cmd_pub = self.create_publisher(Float64MultiArray, "effort_commands", qos)
        self.ref_pub = self.create_publisher(Float64MultiArray, "~/reference", qos)
        self.ee_pub = self.create_publisher(Float64MultiArray, "~/ee_state", qos)
        self._ref_msg, self._ee_msg = Float64MultiArray(), Float64MultiArray()
        self.robot_loop, self.hosted_nodes = None, []
        if self.hardware:
            self.robot_loop = self._host_robot(values)
            self.spin_pause_s = SPIN_PAUSE_S  # the executor serves goals only (spinning.py)
        else:
            self.create_subscription(JointState, "joint_states", self.on_joint_state, LATEST_QOS)
        # a trajectory's run, and a joint move (to a run's start): each cancelable
        self.action, self.move_action = (
            ActionServer(
                self,
                kind,
                name,
                run,
                goal_callback=check,
                cancel_callback=lambda _: CancelResponse.ACCEPT,
            )  # fmt: skip
            for kind, name, run, check in (
                (ExecuteTrajectory, "~/execute", self.execute, self.on_goal),
                (MoveJoints, "~/move_joints", self.move, self.on_move_goal),
            )
        )
        self.tick = Future()  # completed (and renewed) every TICK_S: wakes running goals
        self._checker = ThreadPoolExecutor(1, thread_name_prefix="goal_check")
        self._checked: dict[int, Trajectory] = {}  # id(goal request) -> its checked trajectory
        self._executing = 0  # goals whose execute coroutine runs
        self.create_timer(TICK_S, self.on_tick)

    def _allowed(self, config: ControllerConfig) -> ControllerConfig:
        if self.hardware not in ("", HOSTED_SIM) and not config.hold_when_idle:
            raise ValueError("hold_when_idle must stay true with hardware: the arm would fall")
        return config

    def _host_robot(self, values: dict):
        """The robot's loop in this process: the lockstep sim (its node beside this one), or
        a robot's backend, connected and its load set (not yet torque controlled: that
        starts with the loop's first command)."""
        from .hardware import HardwareLoop

        plant = self._host_sim() if self.hardware == HOSTED_SIM else self._connect(values)
        self.state_pub = self.create_publisher(JointState, "joint_states", self.cmd_pub.qos_profile)
        self._state_msg = JointState(name=self.names)
        self._out = None  # the law's answer to the latest state, for `_report`
        return HardwareLoop(
            plant, self._control, self._report, self._on_fault, self.get_logger().info
        )

    def _host_sim(self):
        from panda_sim.sim_node import SimNode

        sim = SimNode(hosted=True)
        self.hosted_nodes = [sim]
        if sim.sim.robot.name != self.core.dynamics.robot.name:
            raise ValueError(f"the sim's arm {sim.sim.robot.name} is not the controller's")
        return sim.plant

    def _connect(self, values: dict):
        from sens_bridge.franka_bridge import BridgeConfig, TorqueBridge
        from sens_plant.backends import make_backend

        robot = self.core.dynamics.robot
        backend = make_backend(self.hardware, values["robot_ip"], robot)
        bridge_config = BridgeConfig(
            self.core.config.payload_nominal,
            values["command_timeout"],
            values["enable_torque_control"],
        )
        bridge = TorqueBridge(backend, bridge_config, self.core.dynamics)
        load = bridge.start()  # TorqueControlRefused / BackendUnavailable
        self.get_logger().info(
            f"robot {robot.name} on backend {self.hardware}: load {load.mass:.3f} kg at "
            f"{np.array2string(load.com_flange_m, precision=4)} m (flange) set; torque "
            f"control starts with the first command, watchdog {bridge_config.command_timeout} s"
        )
        return bridge

    def activate(self) -> None:
        """Start the robot's loop (spinning.spin_node: once the node is built and frozen)."""
        if self.robot_loop is not None:
            self.robot_loop.start()

    def destroy_node(self):
        if self.robot_loop is not None:
            self.robot_loop.stop()  # zero torque, then stop, whatever ended the node
        if self.outbox is not None:
            self.outbox.close_before_destroying(self.get_logger())
        # Node.destroy_node leaves waitables alone, and the action server held the node,
        # so the process's DDS participant outlived it; Fast DDS then tore it down among the
        # exit handlers and corrupted the heap (docs/real-robot.md, the exit crash).
        self.action.destroy()
        self.move_action.destroy()
        return super().destroy_node()

    def on_set_parameters(self, parameters) -> SetParametersResult:
        """Parameters set at run time (`ros2 param set`) apply from the next joint state;
        refused while a trajectory runs, or when the new configuration is invalid."""
        values = {name: self.get_parameter(name).value for name in CONTROLLER}
        values.update({p.name: p.value for p in parameters if p.name in CONTROLLER})
        try:
            with self.lock:
                self.core.configure(self._allowed(config_from(values, self.compensated)))
        except Exception as err:  # noqa: BLE001 - a refused value, never a dead node
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    # ---- 1 kHz path ------------------------------------------------------------------------
    def _update(self, stamp_ns: int, q, v):
        """The core's answer to one state (`TorqueController.update`), or None."""
        try:
            with self.lock:
                out = self.core.update(stamp_ns, q, v)
        except Exception:  # noqa: BLE001 - a bug stops the run, not the node
            self.get_logger().error(f"joint state failed:\n{traceback.format_exc()}")
            with self.lock:
                self.core.abort("controller error (see the log)")
            return None
        self.last_state_wall = time.monotonic()
        return out

    def _publish(self, tau, stamp_ns: int, ref, ee) -> None:
        """The command (and the run's reference and EE state, while one runs)."""
        self._send(self.cmd_pub, effort_command(tau, stamp_ns, self._command))
        if ref is not None:  # refilled messages, arrays as array('d'): see effort_command
            self._ref_msg.data = array.array("d", ref)
            self._send(self.ref_pub, self._ref_msg)
            self._ee_msg.data = array.array("d", ee)
            self._send(self.ee_pub, self._ee_msg)

    def on_joint_state(self, msg: JointState) -> None:
        stamp_ns = stamp_of(msg.header)
        q, v = self._ordered(msg)
        out = self._update(stamp_ns, q, v)
        if out is None:
            if self._answered and stamp_ns == self.core.answered_ns:
                # A re-offer: our command was lost or is late; the same one again (the sim
                # ignores it if it has stepped already, so this never steps twice).
                self.cmd_pub.publish(self._command)
            return
        self._publish(out[0], stamp_ns, *out[1:])
        self._answered = True

    # ---- the robot in this process (hardware) ----------------------------------------------
    def _control(self, reading):
        """The loop's torque for one robot state (the same law and checks as a topic's)."""
        self._out = self._update(reading.stamp_ns, reading.q, reading.dq)
        return None if self._out is None else self._out[0]

    def _report(self, reading, tau) -> None:
        """After the torque went to the robot: the state, and the command it was sent."""
        state = (reading.stamp_ns, reading.q, reading.dq, reading.tau_measured)
        self._send(self.state_pub, joint_state(self._state_msg, *state))
        if tau is not None:
            self._publish(tau, reading.stamp_ns, *self._out[1:])

    def _on_fault(self, reason: str) -> None:
        """The robot stopped (its error, or the watchdog): the run aborts, goals from now on
        are refused with the reason, and the node ends."""
        self.get_logger().error(reason)
        with self.lock:
            self.fault = f"the robot stopped: {reason}"
            self.core.abort(self.fault)
        self.exit_code = 1

    def _ordered(self, msg: JointState) -> tuple[np.ndarray, np.ndarray]:
        """q, v in the robot's joint order (NaN when a joint is missing: the core refuses it)."""
        if list(msg.name) == self.names or not msg.name:
            return np.asarray(msg.position, float), np.asarray(msg.velocity, float)
        index = {n: i for i, n in enumerate(msg.name)}
        nan = float("nan")

        def pick(values):
            return np.array(
                [
                    values[index[n]] if n in index and index[n] < len(values) else nan
                    for n in self.names
                ]
            )

        return pick(msg.position), pick(msg.velocity)

    # ---- action ----------------------------------------------------------------------------
    def _trajectory(self, goal) -> Trajectory:
        if len(goal.trajectory.segment_durations) == 0 and goal.trajectory_file:
            return Trajectory.load(goal.trajectory_file)
        return trajectory_from_msg(goal.trajectory)  # its robot's joint order

    async def on_goal(self, goal) -> GoalResponse:
        """Accept a goal whose trajectory is well formed, starts at the arm and whose nominal
        run keeps the arm's limits (`TorqueController.check_motion`, on a worker thread while
        this one keeps answering joint states); the checked trajectory is what `execute` runs."""
        try:
            traj = self._trajectory(goal)
            with self.lock:
                reason = self.fault or self.core.check(traj)
            if reason is None:
                work = self._checker.submit(
                    self.core.check_motion, traj, self.core.last_q, self.core.last_v
                )
                while not work.done():
                    await self.tick
                reason = work.result()
        except ValueError as err:
            reason = f"invalid trajectory: {err}"
        except Exception as err:  # noqa: BLE001 - a refused goal, never a dead node
            self.get_logger().error(f"goal check failed:\n{traceback.format_exc()}")
            reason = f"goal check failed: {err!r}"
        if reason is not None:
            self.get_logger().warning(f"goal rejected: {reason}")
            return GoalResponse.REJECT
        self._checked[id(goal)] = traj
        return GoalResponse.ACCEPT

    def on_tick(self) -> None:
        tick, self.tick = self.tick, Future()
        tick.set_result(None)

    def finish(self):
        """At shutdown (`spinning.spin_node`): abort the running goal, so its client gets
        the result instead of waiting for ever; the predicate says when every goal ended."""
        with self.lock:
            self.core.abort(self.fault or "controller_node is shutting down")
        return lambda: self._executing == 0

    async def execute(self, goal_handle):
        return await self._guarded(goal_handle, self._execute, ExecuteTrajectory.Result)

    async def _guarded(self, goal_handle, body, result_type):
        """`body(goal_handle)`'s result; anything unexpected in it ends the goal and aborts
        the run or move with the error, never the node."""
        self._executing += 1
        try:
            return await body(goal_handle)
        except Exception as err:  # noqa: BLE001 - the goal ends, the node goes on
            self.get_logger().error(f"goal failed:\n{traceback.format_exc()}")
            with self.lock:
                self.core.abort(f"controller error: {err!r}")
            goal_handle.abort()
            return result_type(message=f"controller error: {err!r}")
        finally:
            self._executing -= 1

    async def _execute(self, goal_handle):
        result = ExecuteTrajectory.Result()
        try:
            run = self.core.prepare(self._checked.pop(id(goal_handle.request)))
            with self.lock:  # the run's references were sampled before: microseconds here
                if self.fault:
                    raise ValueError(self.fault)
                self.core.start(run)
            traj = run.traj
        except ValueError as err:
            goal_handle.abort()
            result.message = str(err)
            return result
        if traj.integral != self.core.config.gains.integral:
            self.get_logger().warning(
                "trajectory was planned for the other integral_action setting"
            )

        def feedback():
            return ExecuteTrajectory.Feedback(
                progress=run.progress, time_from_start=run.t, tracking_error=run.tracking_error
            )

        outcome = await self._until_done(goal_handle, run, feedback)
        result.success, result.message = outcome.success, outcome.message
        dr, dv = outcome.position_error, outcome.velocity_error
        (
            result.final_position_error.x,
            result.final_position_error.y,
            result.final_position_error.z,
        ) = dr.tolist()
        result.velocity_error.x, result.velocity_error.y, result.velocity_error.z = dv.tolist()
        result.position_error_norm = float(np.linalg.norm(dr))
        result.velocity_error_norm = float(np.linalg.norm(dv))
        self._end(goal_handle, outcome)
        return result

    async def _until_done(self, goal_handle, run, feedback):
        """The outcome of a started run or move: it ends, its client cancels it, or the joint
        states stop (it is aborted); `feedback()` is published at 20 Hz meanwhile."""
        for ticks in itertools.count(1):
            await self.tick
            if run.outcome is not None:
                break
            if goal_handle.is_cancel_requested:
                with self.lock:
                    self.core.cancel(run)
                break
            if time.monotonic() - self.last_state_wall > NO_STATE_TIMEOUT_S:
                with self.lock:
                    self.core.abort(f"no joint state for {NO_STATE_TIMEOUT_S} s")
                break
            if ticks % FEEDBACK_EVERY == 0:
                goal_handle.publish_feedback(feedback())
        return run.outcome

    def _end(self, goal_handle, outcome) -> None:
        if outcome.success:
            goal_handle.succeed()
        elif goal_handle.is_cancel_requested:
            goal_handle.canceled()
        else:
            goal_handle.abort()
        self.get_logger().info(f"goal {'done' if outcome.success else 'ended'}: {outcome.message}")

    # ---- joint moves -----------------------------------------------------------------------
    def _move_goal(self, goal) -> tuple[np.ndarray, float]:
        """The goal's joints in the controller's order and its speed; ValueError if wrong."""
        names, positions = list(goal.joint_names), np.asarray(goal.positions, dtype=float)
        if names:
            if sorted(names) != sorted(self.names) or len(positions) != len(names):
                raise ValueError(f"joint_names must be {self.names}, with one position each")
            positions = positions[[names.index(n) for n in self.names]]
        speed = float(goal.max_speed) or MOVE_SPEED
        with self.lock:
            q = self.core.last_q
        if q is None:
            raise ValueError("no joint state received yet")
        core = self.core
        reason = check_move(q, positions, speed, core.q_min, core.q_max, core.v_max)
        if reason is not None:
            raise ValueError(reason)
        return positions, speed

    def on_move_goal(self, goal) -> GoalResponse:
        """Accept a move whose goal and speed pass `check_move` (cheap: no rollout)."""
        try:
            self._move_goal(goal)
            reason = self.fault
        except ValueError as err:
            reason = str(err)
        if reason is not None:
            self.get_logger().warning(f"move rejected: {reason}")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    async def move(self, goal_handle):
        return await self._guarded(goal_handle, self._move, MoveJoints.Result)

    async def _move(self, goal_handle):
        result = MoveJoints.Result()
        try:
            goal, speed = self._move_goal(goal_handle.request)
            with self.lock:
                if self.fault:
                    raise ValueError(self.fault)
                move = self.core.move_to(goal, speed)
        except ValueError as err:
            goal_handle.abort()
            result.message = str(err)
            return result
        outcome = await self._until_done(
            goal_handle, move, lambda: MoveJoints.Feedback(progress=move.progress)
        )
        result.success, result.message = outcome.success, outcome.message
        with self.lock:
            result.final_positions = self.core.last_q.tolist()
        self._end(goal_handle, outcome)
        return result


def main(args=None) -> int:
    configure()  # the process's environment first (sens_core.environment)
    from sens_plant.backends import BackendUnavailable, TorqueControlRefused

    try:
        return spin_node(ControllerNode, args)
    except (TorqueControlRefused, BackendUnavailable, ValueError) as err:  # bad parameters
        rclpy.logging.get_logger("sens_controller").error(f"not started: {err}")
        return 2


if __name__ == "__main__":
    sys.exit(main())
