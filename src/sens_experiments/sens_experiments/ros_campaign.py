"""The campaign through the ROS 2 nodes: plans from the planner service, runs through the
controller's action against the lockstep sim, recorded from the live topics.

Per case the controller is reconfigured by its parameters (`integral_action`, `extra_time`,
and `hold_when_idle` off, so that between runs the lockstep sim stands still); per run the
sim gets the true payload and is reset to the trajectory's start by `~/set_payload`, then
the trajectory goes to `/sens_controller/execute`. The run therefore starts at rest exactly
at the start joints, at sim time 0, like the in-process path, and gives the same errors to
round-off. One `TopicRecorder` writes `RUN_TOPICS` into each run's bag, and the robot and
the plan for viewers (`write_scene`, /tf from the recorded joint states) at its end. Its log
time is the plant's clock, the stamp of the latest joint state (sim time here, robot time on
franky-sim), and the run's start on that clock (`_start_ns`) completes the bag's metadata.
`LockstepPath` is this campaign path; `runs_through` its runs, franky-sim's too.
"""

from __future__ import annotations

import time
from contextlib import ExitStack, contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from sens_bringup import bringup
from sens_core.environment import child_env
from sens_core.payload import UncertainPayload
from sens_core.robot import CONTROL_PERIOD_S, DEFAULT_ROBOT
from sens_core.trajectory import TBAR_WAYPOINT, Trajectory, TrajectorySpec
from sens_msgs.action import ExecuteTrajectory
from sens_msgs.srv import PlanTrajectory, SetPayload
from sens_ros.messages import effort_command_stamp, trajectory_from_msg, trajectory_to_msg
from sens_ros.recorder import TopicRecorder, header_stamp_ns
from sens_ros.recording import RUN_TOPICS, START_KEY, BagWriter, write_scene
from sens_ros.stack_client import EXECUTE_ACTION, PLAN_SERVICE, NoAnswer, StackClient

from .campaign_path import CampaignPath, RunBatch, outcome
from .cases import Case
from .config import ROS
from .errors import RunFailed
from .planning import PlanModel, Solved, case_planner, plan_case
from .runs import ros_run

CONTROLLER = "/sens_controller"
SIM = "/panda_sim"
EE_TOPIC = "/sens_controller/ee_state"
STATE_TOPIC = "/joint_states"
COMMAND_TOPIC = "/effort_commands"
CALL_TIMEOUT_S = 10.0
PLAN_TIMEOUT_S = 600.0


class _Positions:
    """q[k] of raw joint states, decoded when read: /tf takes one state in ten."""

    def __init__(self, states: list[bytes]):
        self.states = states

    def __getitem__(self, k: int) -> np.ndarray:
        return np.asarray(deserialize_message(self.states[k], JointState).position, float)


class StackError(RuntimeError):
    """The node stack is missing, misconfigured, or did not answer in time."""


@contextmanager
def node_stack(
    log,
    robot: str = DEFAULT_ROBOT,
    payload_file: Path | None = None,
    payload: UncertainPayload | None = None,
    ready_timeout: float = 60.0,
    plant_friction: bool = False,
    sensor_noise: bool = False,
    friction_compensation: bool = False,
):
    """sim (lockstep) + controller + planner of `robot` as processes, as `sens-bringup`
    starts them; with `payload_file` (read already: `payload`) as its --payload-file, and
    `plant_friction`, `sensor_noise`, `friction_compensation` as its --plant-friction,
    --sensor-noise, --friction-compensation."""
    search = bringup.prefixes()
    config = bringup.StackConfig(
        robot,
        params=bringup.default_params(search),
        payload_file=None if payload_file is None else Path(payload_file).resolve(),
        payload=None if payload_file is None else payload,
        plant_friction=plant_friction,
        sensor_noise=sensor_noise,
        friction_compensation=friction_compensation,
    )
    children = bringup.stack(config, search)
    for child in children:  # per-goal INFO lines would bury the progress
        child.argv += ["--log-level", "warn"]
    supervisor = bringup.Supervisor(children, child_env())
    log("starting the node stack (sim lockstep, controller, planner) ...")
    supervisor.start()
    try:
        missing, _ = bringup.wait_ready(ready_timeout, lambda: supervisor.exited() is not None)
        ended = supervisor.exited()
        if ended is not None:
            raise StackError(f"{ended.name} ended with exit code {ended.process.returncode}")
        if missing:
            raise StackError(f"not ready after {ready_timeout:.0f} s: {', '.join(missing)}")
        yield supervisor
    finally:
        supervisor.stop()


class CampaignClient(StackClient):
    """The campaign's ROS side: service, action and parameter clients and the recorder."""

    HOLD_WHEN_IDLE = False  # the lockstep sim stands still between runs
    PATH = "ros"  # the bags' `path`

    def __init__(self, ready_timeout: float = 30.0):
        # No parameter services: nobody sets this process's parameters.
        super().__init__("sens_campaign", start_parameter_services=False)
        self.recorder = TopicRecorder(
            None,
            RUN_TOPICS.items(),
            "sens_campaign_recorder",
            keep=(EE_TOPIC, COMMAND_TOPIC, STATE_TOPIC),
            clock_topic=STATE_TOPIC,  # log time: the plant's, as the states' stamps
            context=self.context,
            start_parameter_services=False,
        )
        self.recorder.pause()  # not on the executor: the recorder takes its messages itself
        node = self.node
        self.plan_client = node.create_client(PlanTrajectory, PLAN_SERVICE)
        self.payload_client = node.create_client(SetPayload, f"{SIM}/set_payload")
        self.sim_params = node.create_client(GetParameters, f"{SIM}/get_parameters")
        self.controller_params = node.create_client(SetParameters, f"{CONTROLLER}/set_parameters")
        self._configured: tuple[bool, float] | None = None  # (integral, extra_time) last set
        self._decoded: dict[str, list] = {EE_TOPIC: [], COMMAND_TOPIC: []}  # of the run
        self._wait_ready(ready_timeout)

    def close(self) -> None:
        self.recorder.destroy_node()
        super().close()

    # ---- plumbing --------------------------------------------------------------------------
    def _required(self) -> list:
        """The service clients whose servers must be up before the first run."""
        return [self.plan_client, self.payload_client, self.sim_params, self.controller_params]

    def _wait_ready(self, timeout: float) -> None:
        clients = self._required()
        deadline = time.monotonic() + timeout
        while not (all(c.service_is_ready() for c in clients) and self.action.server_is_ready()):
            if time.monotonic() > deadline:
                missing = [c.srv_name for c in clients if not c.service_is_ready()]
                if not self.action.server_is_ready():
                    missing.append(EXECUTE_ACTION)
                raise StackError(f"no {', '.join(missing)} after {timeout:.0f} s (sens-bringup?)")
            self.executor.spin_once(timeout_sec=0.05)
        self._check_plant()

    def _check_plant(self) -> None:
        mode = self._get(self.sim_params, ["mode"])[0]
        if mode != "lockstep":
            raise StackError(f"the sim runs in {mode!r} mode; campaigns need lockstep")

    def _wait(self, future, timeout: float, what: str, between=None):
        """The future's result; `between()` runs while it is not done."""
        try:
            return self.answer(future, timeout, what, between)
        except NoAnswer as err:
            raise StackError(str(err)) from None

    def _get(self, client, names: list[str]) -> list:
        response = self._wait(
            client.call_async(GetParameters.Request(names=names)), CALL_TIMEOUT_S, client.srv_name
        )
        return [parameter_value_to_python(v) for v in response.values]

    def configure(self, integral: bool, extra_time: float) -> None:
        """Controller parameters of a case, and HOLD_WHEN_IDLE. Set only when they change."""
        if self._configured == (integral, extra_time):
            return
        values = {
            "integral_action": integral,
            "extra_time": extra_time,
            "hold_when_idle": self.HOLD_WHEN_IDLE,
        }
        request = SetParameters.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        )
        response = self._wait(
            self.controller_params.call_async(request), CALL_TIMEOUT_S, "controller parameters"
        )
        refused = [r.reason for r in response.results if not r.successful]
        if refused:
            raise StackError(f"the controller refused its parameters: {'; '.join(refused)}")
        self._configured = (integral, extra_time)

    # ---- planning --------------------------------------------------------------------------
    def plan(
        self,
        spec: TrajectorySpec,
        q0,
        method: str,
        integral: bool,
        solver: str,
        objective: str,
        uncertain: str = "",
    ):
        """(trajectory, response) from /sens_planner/plan."""
        request = PlanTrajectory.Request(
            start_joints=np.asarray(q0, float).tolist(),
            duration=spec.duration,
            integral=integral,
            method=method,
            solver=solver,
            objective=objective,
            uncertain=uncertain,
        )
        if spec.max_tilt is not None:
            request.limit_tilt, request.max_tilt = True, spec.max_tilt
        request.target.x, request.target.y, request.target.z = map(float, spec.target)
        if spec.tbar_kind == TBAR_WAYPOINT:
            request.tbar_kind = PlanTrajectory.Request.TBAR_WAYPOINT
            request.t_w = spec.t_w
            request.velocity.x, request.velocity.y, request.velocity.z = map(float, spec.velocity)
        future = self.plan_client.call_async(request)
        response = self._wait(future, PLAN_TIMEOUT_S, "planning")
        if not response.success:
            raise StackError(f"the planner refused: {response.message}")
        traj = trajectory_from_msg(response.trajectory)
        return traj, response

    def solve(self, case: Case, spec: TrajectorySpec, q0, solver: str, model: PlanModel) -> Solved:
        """The case planned by the service (whose stack plans for `model`'s payload: its
        payload file, and that file's friction), evaluated here."""
        objective, uncertain = case.planner_objective, model.uncertain
        traj, response = self.plan(
            spec, q0, case.method, case.integral, solver, objective, uncertain
        )
        traj.method = case.method
        # what the message does not carry: the payload and set asked for, the service's prediction
        traj.info.update(
            payload=model.payload.to_record(),
            uncertain=uncertain,
            expected_error=response.expected_error_opt,
        )
        planner = case_planner(case.integral, objective, replace(model, robot=traj.robot))
        errors = (response.expected_error_init, response.expected_error_opt)
        return Solved(traj, planner.evaluate(traj), errors, response.solve_seconds, " (service)")

    # ---- one run ---------------------------------------------------------------------------
    def run(
        self, case, traj: Trajectory, sample: int, payload, bag: Path | None, seed: int, markers
    ):
        """Execute `traj` on the plant carrying `payload`; (result, ee rows, torque rows).
        The bag also gets the robot and the plan's `markers` (MarkerArray or None)."""
        self._prepare(traj, sample, payload)
        writer = None
        if bag is not None:
            writer = BagWriter(bag, case.metadata(traj, payload, sample, seed, path=self.PATH))
        self.recorder.record(writer)
        self._decoded = {EE_TOPIC: [], COMMAND_TOPIC: []}
        try:
            result = self._execute(traj, timeout=60.0 + 20.0 * (traj.duration + case.extra_time))
            ee, tau = self._collect(traj.duration + case.extra_time)
            if writer is not None and not writer.closed:
                writer.update_metadata({START_KEY: str(self._start_ns())})
        finally:
            self.recorder.pause()
            if writer is not None and not writer.closed:
                self._write_scene(writer, markers)
                writer.close()
        if self.recorder.error is not None:  # the bag could not be written: stop the campaign
            raise self.recorder.error
        if not result.success:
            raise RunFailed(result.message)
        return result, ee, tau

    def _prepare(self, traj: Trajectory, sample: int, payload) -> None:
        """The sim carries `payload` and stands at the start joints, at sim time 0."""
        request = SetPayload.Request(
            values=np.asarray(payload, float).tolist(),
            reset=True,
            reset_joints=np.asarray(traj.start_joints, float).tolist(),
        )
        answer = self._wait(self.payload_client.call_async(request), CALL_TIMEOUT_S, "set_payload")
        if not answer.success:
            raise StackError(f"sample {sample}: the sim refused the payload: {answer.message}")

    def _collect(self, seconds: float):
        """A lockstep run of `seconds` has one state per period: wait for all of them."""
        return self._drain(round(seconds / CONTROL_PERIOD_S) + 1)

    def _write_scene(self, writer: BagWriter, markers) -> None:
        kept, _ = self.recorder.kept_since(STATE_TOPIC)
        write_scene(writer, [header_stamp_ns(m) for m in kept], _Positions(kept), markers)

    def _execute(self, traj: Trajectory, timeout: float):
        goal = ExecuteTrajectory.Goal(trajectory=trajectory_to_msg(traj))
        handle = self._wait(self.action.send_goal_async(goal), CALL_TIMEOUT_S, "goal")
        if not handle.accepted:
            raise StackError("the controller rejected the goal (see its log)")
        # Decoding what is recorded while the run goes on: not all of it at its end.
        return self._wait(handle.get_result_async(), timeout, "execution", self._decode).result

    def _decode(self) -> None:
        """The kept EE rows and commands decoded (each once) into `_decoded`: (sent ns, msg)."""
        for topic, decoded in self._decoded.items():
            kept, sent = self.recorder.kept_since(topic, len(decoded))
            decoded += zip(
                sent, (deserialize_message(m, Float64MultiArray) for m in kept), strict=True
            )

    def _start_ns(self) -> int:
        """The plant stamp of the run's t = 0, the state its first EE row answers. The
        controller sends a state's command, then its reference and EE row, from one
        callback: the stamp is that of the command sent last before the row."""
        first_ns, first = self._decoded[EE_TOPIC][0]
        before = [(sent, msg) for sent, msg in self._decoded[COMMAND_TOPIC] if sent <= first_ns]
        stamp = effort_command_stamp(max(before, key=lambda c: c[0])[1]) if before else None
        if first.data[0] != 0.0 or stamp is None:
            raise RunFailed(
                f"the run's start is not recorded (first EE row at t = {first.data[0]} s)"
            )
        return stamp

    def _run_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """The run's EE rows and, one per EE row, the torque commands that answered its states.

        A command carries the stamp of the state it answers (`effort_command_stamp`); one
        the controller sent again for a re-offered state counts once. The controller sends a
        state's command, then its EE row, from one callback, so the run's commands are the
        last len(ee) by stamp of those sent by the last EE row: hold commands from before or
        after the run (a real-time arm is held when idle) are not the run's."""
        self._decode()
        rows = self._decoded[EE_TOPIC]
        ee = np.array([msg.data for _, msg in rows], float)
        if len(ee) == 0:
            raise StackError("the run published no EE states")
        last_row_ns, torques = rows[-1][0], {}
        for sent_ns, msg in self._decoded[COMMAND_TOPIC]:
            if sent_ns <= last_row_ns:
                torques.setdefault(effort_command_stamp(msg), msg.data)
        if len(torques) < len(ee):
            raise StackError(f"{len(ee)} EE states but {len(torques)} commands by the last")
        stamps = sorted(torques)[-len(ee) :]
        return ee, np.array([torques[s] for s in stamps], float)

    def _drain(self, expected: int, timeout: float = 10.0):
        """`_run_rows` once all `expected` EE rows and commands (by stamp) have arrived; lost
        when none has come for `timeout` s. A busy recorder may lag seconds behind, and a
        sample its transport dropped comes again only after the writer's next heartbeat
        (Fast DDS: every 3 s), holding back all that follow."""
        deadline, seen, stamps, counted = time.monotonic() + timeout, -1, set(), 0
        while True:
            self.recorder.take()  # what waits now, not at the recorder's next take
            self._decode()
            new = self._decoded[COMMAND_TOPIC][counted:]
            counted += len(new)
            stamps.update(effort_command_stamp(msg) for _, msg in new)
            have = min(len(self._decoded[EE_TOPIC]), len(stamps))
            if have >= expected:
                return self._run_rows()
            if have > seen:
                deadline, seen = time.monotonic() + timeout, have
            elif time.monotonic() > deadline:
                counts = {t: len(m) for t, m in self.recorder.kept.items()}
                raise RunFailed(f"lost messages: {counts}, expected {expected} of each")
            self.executor.spin_once(timeout_sec=0.01)


class LockstepPath(CampaignPath):
    """Plans from the planner service and runs through the controller's action against the
    lockstep sim, of a node stack started here (or attached to with `config.attach`)."""

    name = ROS
    where = "through the planner service"

    def open(self, resources: ExitStack) -> None:
        config = self.config
        if not config.attach:
            stack = node_stack(
                self.log,
                config.robot,
                config.payload_file,
                self.model.payload,
                plant_friction=config.plant_friction,
                sensor_noise=config.sensor_noise,
                friction_compensation=config.friction_compensation,
            )
            resources.enter_context(stack)
        self.client = CampaignClient()
        resources.callback(self.client.close)

    def plan(self, keys, specs, q0):
        first = keys[0][1]
        self.client.configure(first.integral, first.extra_time)  # the sim stops now
        solver, model = self.config.solver, self.model
        return (
            ((u, c.name), plan_case(c, specs[u], q0, solver, model, self.client.solve))
            for u, c in keys
        )

    def running(self, n_jobs: int) -> str:
        return f"running {n_jobs} runs through the nodes (lockstep{self.plant_with()}) ..."

    def runs(self, jobs, batch: RunBatch):
        return runs_through(self.client, jobs, batch)

    def cancel(self) -> None:
        """Nothing queued: the runs go one at a time, and Ctrl-C ends the one under way."""


def runs_through(client: CampaignClient, jobs, batch: RunBatch):
    """The runs one after the other through a node stack's action: (job, its RunResult or
    RunFailed)."""
    for job in jobs:
        case = job[1]
        client.configure(case.integral, case.extra_time)
        run = batch.arguments(job)
        yield job, outcome(lambda run=run: ros_run(client, *run))
