"""The campaign on franky-sim (`sens-campaign --robot fr3 --franky-sim`): the FR3 over the
libfranka protocol, an independent simulator with friction and a model that is not ours.

Per run, `sens-fr3-sim --payload P` starts with the run's payload welded into the hand and the
arm at its ready pose (a restart is the reset: franky-sim cannot change the box), and a
controller node owning it (`hardware:=fr3`, torque control enabled, the case's integral
action and extra time, as sens-bringup starts it: the 1 kHz loop in its own process) holds
the arm. The run goes through the controller's action and is recorded from the live topics
(on the robot's clock, like `--ros`). Then controller and simulator stop. Each controller's
log (`controller_NNN_sample_SSS.log`, its loop's timing at the end) is written beside the
bags. The controller's
largest gap between states is that of a PC shared with other work (docs/real-robot.md):
0.02 s.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64MultiArray

from sens_bridge.fr3_sim import start_franky_sim
from sens_bringup import bringup
from sens_core.environment import child_env
from sens_core.parameters import value_text
from sens_core.payload import UncertainPayload

from .config import FRANKY_SIM
from .errors import RunFailed
from .pool_campaign import PoolPath
from .ros_campaign import COMMAND_TOPIC, CampaignClient, runs_through

ROBOT = "fr3"
SHARED_PC_STALE_TIMEOUT_S = 0.02  # the controller's stale_timeout on a PC shared with work
# Commands seen after a new controller started, before its run starts: it owns the robot
# and holds the arm (the old one is gone).
READY_COMMANDS = 200
READY_TIMEOUT_S = 60.0
SETTLE_S = 0.5  # after the result, what is still on its way


def robot_controller(
    host: str,
    integral: bool,
    extra_time: float,
    payload: UncertainPayload | None = None,
    payload_file: Path | None = None,
    compensate: bool = False,
    robot: str = ROBOT,
) -> bringup.Child:
    """The controller owning the arm `robot` at `host` (franky-sim's FR3, a real one), as
    sens-bringup starts it (with `payload`'s nominal as its p_c and setLoad, as
    `--payload-file` gives it, and compensating the friction with `compensate`, as
    `--friction-compensation`)."""
    search = bringup.prefixes()
    config = bringup.StackConfig(
        robot,
        plant="real",
        mode="realtime",
        robot_ip=host,
        enable_torque_control=True,
        priority=bringup.ROBOT_PRIORITY,
        stale_timeout=SHARED_PC_STALE_TIMEOUT_S,
        params=bringup.default_params(search),
        payload_file=None if payload_file is None else Path(payload_file).resolve(),
        payload=payload,
        friction_compensation=compensate,
    )
    (child,) = bringup.stack(config, search, roles=["controller"])
    case = [f"integral_action:={value_text(integral)}", f"extra_time:={value_text(extra_time)}"]
    child.argv += [a for v in case for a in ("-p", v)]
    return child


class Fr3Client(CampaignClient):
    """CampaignClient against franky-sim: the plant is restarted per run with its payload."""

    HOLD_WHEN_IDLE = True  # a real-time arm falls when nobody holds it
    PATH = "franky-sim"

    def __init__(
        self,
        log_dir: Path,
        log=print,
        ready_timeout: float = READY_TIMEOUT_S,
        payload: UncertainPayload | None = None,
        sim_priority: int = 0,
        payload_file: Path | None = None,
        compensate: bool = False,
    ):
        self.log_dir, self.log = log_dir, log
        self.sim_args = ["--priority", str(sim_priority)] if sim_priority else []
        self.payload = payload  # its nominal: the controllers' p_c (None: the paper's)
        # the controllers' friction compensation (its friction: the payload file's, if any)
        self.payload_file, self.compensate = payload_file, compensate
        self.plant: list = []  # this run's simulator process and controller supervisor
        self._case = (False, 0.0)  # (integral, extra_time) the next controller starts with
        self.ready_timeout = ready_timeout
        self.controllers = 0  # started so far
        super().__init__(ready_timeout)
        self.commands = 0
        self.node.create_subscription(
            Float64MultiArray, COMMAND_TOPIC, self._count, QoSProfile(depth=10)
        )

    def close(self) -> None:
        self._stop_plant()
        super().close()

    def _count(self, _msg) -> None:
        self.commands += 1

    def _wait_ready(self, timeout: float) -> None:
        """Nothing to wait for before a run: each run starts its own plant and controller."""

    def configure(self, integral: bool, extra_time: float) -> None:
        """The case's controller parameters, given to each run's controller at its start."""
        self._case = (integral, extra_time)

    def _prepare(self, traj, sample: int, payload) -> None:
        """franky-sim with `payload` in the hand, a controller owning it that holds the arm
        (READY_COMMANDS seen, its action server up)."""
        self._stop_plant()
        # Fixed point: argparse takes "-1e-07" for an option, "-0.0000001" for a number.
        values = [f"{v:.20f}" for v in np.asarray(payload, float)]
        sim, host = start_franky_sim(self.log_dir, ["--payload", *values, *self.sim_args])
        self.plant = [sim, None]  # stopped by close() whatever fails from here on
        child = robot_controller(
            host, *self._case, self.payload, self.payload_file, self.compensate
        )
        self.controllers += 1  # its log beside the bags: its loop's timing, its errors
        child.log = self.log_dir / f"controller_{self.controllers:03d}_sample_{sample:03d}.log"
        controller = bringup.Supervisor([child], child_env())
        self.plant[1] = controller
        controller.start()
        self.commands, deadline = 0, time.monotonic() + self.ready_timeout
        while self.commands < READY_COMMANDS or not self.action.server_is_ready():
            ended = controller.exited()
            if ended is not None or sim.poll() is not None or time.monotonic() > deadline:
                what = (
                    "the controller ended" if ended else "the simulator ended" if sim.poll() else ""
                )
                # This run's own plant: the run failed, the next starts a new one.
                raise RunFailed(
                    f"sample {sample}: {what or 'the arm is not held'} after "
                    f"{self.ready_timeout:.0f} s ({self.commands} commands; logs in "
                    f"{self.log_dir})"
                )
            self.executor.spin_once(timeout_sec=0.01)

    def _collect(self, seconds: float):
        """A real-time run has as many states as the plant gave: what came, after SETTLE_S
        for what is still on its way (`_run_rows` leaves out the hold around the run)."""
        end = time.monotonic() + SETTLE_S
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)
        return self._run_rows()

    def _stop_plant(self) -> None:
        """The controller first (zero torque, then it disconnects), then the simulator."""
        from sens_core.processes import stop

        if self.plant:
            sim, controller = self.plant
            if controller is not None:
                controller.stop()
            stop(sim, 10.0)
            self.plant = []


class FrankySimPath(PoolPath):
    """Plans here like the in-process path, and runs through the controller and bridge nodes
    on franky-sim (`Fr3Client`)."""

    name = FRANKY_SIM
    plant_friction = True  # franky-sim's joints have a friction of their own

    def running(self, n_jobs: int) -> str:
        return f"running {n_jobs} runs through the nodes on franky-sim (real time) ..."

    def runs(self, jobs, batch):
        config = self.config
        client = Fr3Client(
            config.out,
            self.log,
            payload=self.model.payload if config.payload_file else None,
            sim_priority=config.sim_priority,
            payload_file=config.payload_file,
            compensate=config.friction_compensation,
        )
        self.resources.callback(client.close)
        return runs_through(client, jobs, batch)
