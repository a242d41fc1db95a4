"""`planner_node`: serves `/sens_planner/plan` (sens_msgs/srv/PlanTrajectory).

Solves run in the service callback on a multi-threaded executor, one at a time (a second
request waits for the first); the node keeps serving its other callbacks meanwhile, and a
shutdown stops a running solve at its next iteration. Progress goes to
`/sens_planner/progress` (sens_msgs/msg/PlanProgress). A bad request gets success = false
and a message; the node stays up.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from sens_core.control_law import Gains
from sens_core.environment import configure
from sens_core.limits import TIME_BUDGET_S
from sens_core.payload import UncertainPayload
from sens_core.payload_file import friction_model, read_payload_file
from sens_core.robot import shared_robot
from sens_core.trajectory import TBAR_FINAL, TBAR_WAYPOINT, TrajectorySpec
from sens_msgs.msg import PlanProgress
from sens_msgs.srv import PlanTrajectory
from sens_ros.messages import payload_from_msg, plan_request_kind, trajectory_to_msg, tube_to_msg
from sens_ros.parameters import declare
from sens_ros.spinning import answer

from .config import PlannerConfig, Progress
from .evaluation import speed_warning
from .parameters import PLANNER
from .planner import Planner

EE_COMPONENTS = ("x", "y", "z", "vx", "vy", "vz")
MAX_PLANNERS = 8  # configurations kept built; the oldest goes first
SHUTDOWN_ANSWER_S = 8.0  # below sens-bringup's 10 s before SIGKILL


class PlannerNode(Node):
    def __init__(self):
        super().__init__(PLANNER.node)
        values = declare(self, PLANNER)  # InvalidInput for a value its parameter refuses
        robot, path = values["robot"], values["payload_file"]
        self.robot = shared_robot(robot)
        # InvalidPayload naming the file and why, before serving
        self.payload = read_payload_file(Path(path), robot) if path else UncertainPayload()
        self.payload_file = Path(path) if path else None
        self._planners: dict[tuple, Planner] = {}
        self._solve_lock = threading.Lock()
        self._stopping = threading.Event()
        self._count_lock, self._in_progress = threading.Lock(), 0
        self._progress = self.create_publisher(PlanProgress, "~/progress", 10)
        # The default configuration's code loaded and OPT's workers started before serving.
        default = (self.payload, self._param("objective"), self._param("uncertain"))
        self._planner(False, *default, self.payload_file).warm_up()
        self.create_service(
            PlanTrajectory, "~/plan", self._on_plan, callback_group=ReentrantCallbackGroup()
        )
        self.get_logger().info("ready: /sens_planner/plan")

    def stop_solves(self):
        self._stopping.set()

    def close(self):
        """Stop the planners' worker processes."""
        for planner in self._planners.values():
            planner.close()

    def solving(self) -> bool:
        """Whether a request is being worked on (its answer not yet returned)."""
        with self._count_lock:
            return self._in_progress > 0

    def _param(self, name):
        return self.get_parameter(name).value

    def _planner(
        self,
        integral: bool,
        payload: UncertainPayload,
        objective: str,
        uncertain: str,
        payload_file: Path | None = None,
    ) -> Planner:
        """One Planner per (integral, payload, objective, uncertain set, payload file: its
        friction is the friction model's nominal), built on first use."""
        key = (integral, payload.nominal.tobytes(), payload.W.tobytes(), objective, uncertain)
        key += (payload_file,)
        if key not in self._planners:
            compensate = self._param("friction_compensation")
            friction = friction_model(payload_file, uncertain, self.robot, compensate)
            config = PlannerConfig(
                robot=self.robot.name,
                gains=Gains.paper(integral, k_d=self._param("k_d")),
                payload=payload,
                plan_dt=self._param("plan_dt"),
                objective=objective,
                max_iterations=self._param("max_iterations"),
                workers=self._param("workers"),
                uncertain=uncertain,
                friction=friction.nominal,
                coulomb_delta=friction.coulomb_delta,
                friction_compensation=compensate,
            )
            planner = Planner(config)  # a refused configuration evicts nothing
            if len(self._planners) >= MAX_PLANNERS:  # requests can name any number of payloads
                self._planners.pop(next(iter(self._planners))).close()
            self._planners[key] = planner
        return self._planners[key]

    def _payload(self, request) -> tuple[UncertainPayload, Path | None]:
        """The request's payload and the file it comes from: its fields (no file), its
        file, or the node's."""
        fields = np.any(request.payload.values) or np.any(request.payload.delta)
        if fields and request.payload_file:
            raise ValueError("a request gives payload or payload_file, not both")
        if fields:
            nominal, delta = payload_from_msg(request.payload, self.robot.ee_frame)
            return UncertainPayload(nominal=nominal, delta=delta), None
        if request.payload_file:
            path = Path(request.payload_file)
            return read_payload_file(path, self.robot.name), path
        return self.payload, self.payload_file

    def _on_plan(self, request, response):
        with self._count_lock:
            self._in_progress += 1
        try:
            return answer(self, "plan", response, lambda: self._solve(request, response))
        finally:
            with self._count_lock:
                self._in_progress -= 1

    def _solve(self, request, response):
        kind = plan_request_kind(request)
        payload, path = self._payload(request)
        objective = request.objective or self._param("objective")  # Planner checks them
        uncertain = request.uncertain or self._param("uncertain")
        planner = self._planner(request.integral, payload, objective, uncertain, path)
        q0 = request.start_joints if len(request.start_joints) else self.robot.ready_joints
        q0 = np.asarray(q0)
        start, _ = planner.start_pose(q0)
        waypoint = kind == TBAR_WAYPOINT
        velocity = request.velocity
        spec = TrajectorySpec(
            start_position=start,
            target=[request.target.x, request.target.y, request.target.z],
            duration=request.duration or self._param("duration"),
            tbar_kind=TBAR_WAYPOINT if waypoint else TBAR_FINAL,
            t_w=request.t_w if waypoint else None,
            velocity=[velocity.x, velocity.y, velocity.z] if waypoint else None,
            segments=self._param("segments"),
            degree=self._param("degree"),
            max_tilt=request.max_tilt if request.limit_tilt else None,
        )
        method = request.method or "opt"
        solver = request.solver or self._param("solver")
        budget = TIME_BUDGET_S.check(
            "time_budget", request.time_budget or self._param("time_budget")
        )
        planner.check(spec, q0, method, solver)  # refuse bad requests now, not after a solve
        with self._solve_lock:
            if self._stopping.is_set():  # stopped while this request waited or was set up
                raise ValueError("planner_node is shutting down")
            self.get_logger().info(f"planning {method} to {spec.target.tolist()} ({solver})")
            result = planner.plan(
                spec, q0, method, solver, self._publish_progress, self._stopping.is_set, budget
            )
        ev = result.evaluation
        response.success = True
        response.message = "constraints met" if ev.constraints_ok else "constraints violated"
        if result.trajectory.info["speed_peak"] > 1.0:
            response.message += f"; {speed_warning(result.trajectory.info['speed_peak'])}"
        response.trajectory = trajectory_to_msg(result.trajectory, self.get_clock().now().to_msg())
        response.norm_init = result.init_evaluation.norm
        response.norm_opt = ev.norm
        response.expected_error_init = result.init_evaluation.mean_error
        response.expected_error_opt = ev.mean_error
        t = ev.rollout.t[: ev.ee_tube.shape[0]]
        response.ee_tube = tube_to_msg(EE_COMPONENTS, t, ev.rollout.X, ev.ee_tube)
        names = planner.robot.joint_names
        response.torque_tube = tube_to_msg(names, t, ev.rollout.u, ev.torque_tube)
        response.solve_seconds = result.solve_seconds

    def _publish_progress(self, p: Progress):
        msg = PlanProgress(
            iteration=p.iteration,
            cost=p.cost,
            worst_constraint=p.worst_constraint,
            elapsed=p.elapsed,
            stage=p.stage,
        )
        self._progress.publish(msg)


def main(args=None):
    """Spin until SIGINT/SIGTERM; then a running solve stops at its next iteration and is
    still answered (at most SHUTDOWN_ANSWER_S) before the node goes."""
    configure()  # the process's environment first (sens_core.environment)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        node = PlannerNode()
    except ValueError as err:  # an unknown arm, a bad payload file: said, not a traceback
        print(f"sens_planner: error: {err}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    try:
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
        node.stop_solves()
        deadline = time.monotonic() + SHUTDOWN_ANSWER_S
        while node.solving() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        executor.spin_once(timeout_sec=0.05)  # the last answer's own send
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.stop_solves()
        executor.shutdown(timeout_sec=5.0)
        node.close()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
