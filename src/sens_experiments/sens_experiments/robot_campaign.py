"""The paper's real-robot protocol (`sens-campaign --robot ARM --robot-ip HOST [--operator]`):
the cases run one after the other on an arm that is never reset.

One controller node owns the robot at HOST for the whole campaign (as sens-bringup starts it:
torque control, the 1 kHz loop in its own process) and holds the arm between runs; with
`--attach`, the controller of a stack already running (sens-bringup --robot-ip HOST). Before
each run the arm goes to the run's start joints by the controller's slow, checked joint move
(`~/move_joints`, sens_controller/joint_move.py), never by a jump; with `--operator` the
campaign first waits for the operator to change the box and press Enter (the paper's 15 real
runs with altered boxes). The box in the hand is what it is: the runs are recorded with the
plan's nominal payload as theirs, and no payload is drawn. Recorded from the live topics on
the robot's clock, as on franky-sim. A franky-sim started once (`sens-fr3-sim`) at HOST is
this path as a lab runs it.
"""

from __future__ import annotations

import sys
import time

from rcl_interfaces.srv import GetParameters

from sens_bringup import bringup
from sens_core.environment import child_env

from .config import ROBOT_PATH
from .errors import RunFailed
from .fr3_campaign import READY_COMMANDS, READY_TIMEOUT_S, Fr3Client, robot_controller
from .pool_campaign import PoolPath
from .ros_campaign import CONTROLLER, CampaignClient, StackError, runs_through

MOVE_RESULT_S = 120.0  # a move's result: up to 2 rad at 0.05 rad/s, and its settling


class RobotClient(Fr3Client):
    """CampaignClient of one controller owning a robot that is never reset: each run starts
    from a joint move to its start joints."""

    PATH = ROBOT_PATH

    def __init__(self, config, model, log=print, ready_timeout: float = READY_TIMEOUT_S):
        super().__init__(
            config.out,
            log,
            ready_timeout,
            payload=model.payload if config.payload_file else None,
            payload_file=config.payload_file,
            compensate=config.friction_compensation,
        )
        self.operator, self.moves = config.operator, []  # each move's outcome
        self.controller = None  # with `attach`, the running stack's (sens-bringup's)
        if not config.attach:
            child = robot_controller(
                config.robot_ip, False, 0.0, self.payload, self.payload_file, self.compensate,
                robot=config.robot,
            )  # fmt: skip
            child.log = self.log_dir / "controller.log"  # its loop's timing, its errors
            self.controller = bringup.Supervisor([child], child_env())
            self.controller.start()
        where = "the running stack's controller" if config.attach else f"{child.log}"
        deadline = time.monotonic() + ready_timeout
        ready = (
            self.action.server_is_ready,
            self.move_action.server_is_ready,
            self.controller_params.service_is_ready,
        )
        while self.commands < READY_COMMANDS or not all(r() for r in ready):
            if self._ended() or time.monotonic() > deadline:
                self.close()
                raise StackError(
                    f"the controller of {config.robot_ip or 'the running stack'} does not "
                    f"hold the arm after {ready_timeout:.0f} s (its log: {where})"
                )
            self.executor.spin_once(timeout_sec=0.01)
        params = self.node.create_client(GetParameters, f"{CONTROLLER}/get_parameters")
        self.spin_until(params.service_is_ready, ready_timeout, "the controller's parameters")
        (robot,) = self._get(params, ["robot"])
        if robot != config.robot:
            self.close()
            raise StackError(f"the controller drives {robot!r}, not {config.robot!r}")

    def _ended(self) -> bool:
        return self.controller is not None and self.controller.exited() is not None

    def close(self) -> None:
        if self.controller is not None:  # ours: zero torque, then it disconnects
            self.controller.stop()
            self.controller = None
        super().close()

    def configure(self, integral: bool, extra_time: float) -> None:
        """The case's controller parameters, set on the one controller (CampaignClient's)."""
        CampaignClient.configure(self, integral, extra_time)

    def _stop_plant(self) -> None:
        """The robot stays: nothing to stop between runs."""

    def _prepare(self, traj, sample: int, payload) -> None:
        """The operator's box change (--operator), then the joint move to the start."""
        if self._ended():
            raise StackError("the controller ended (its log says why)")
        if self.operator:
            print(f"run {sample}: change the box, then press Enter ", end="", flush=True)
            sys.stdin.readline()
        handle = self.send_move(traj.start_joints, READY_TIMEOUT_S)
        if not handle.accepted:
            raise RunFailed(f"sample {sample}: the move to the start was refused (controller log)")
        _, result = self.goal_result(handle, MOVE_RESULT_S)
        self.moves.append(result.message)
        if not result.success:
            raise RunFailed(f"sample {sample}: the move to the start failed: {result.message}")


class RobotPath(PoolPath):
    """Plans here like the in-process path, runs on the robot at `robot_ip` (`RobotClient`)."""

    name = ROBOT_PATH
    plant_friction = True  # a robot's joints have the friction they have
    draws_payloads = False  # the box in the hand is the payload

    def running(self, n_jobs: int) -> str:
        how = ", the operator changing the box before each" if self.config.operator else ""
        where = "the running stack's arm" if self.config.attach else self.config.robot_ip
        return f"running {n_jobs} runs on {where}{how} ..."

    def runs(self, jobs, batch):
        client = RobotClient(self.config, self.model, self.log)
        self.resources.callback(client.close)
        return runs_through(client, jobs, batch)
