"""The campaign on franky-sim (`sens-campaign --robot fr3 --franky-sim`): the FR3 over the
libfranka protocol, an independent simulator with friction and a model that is not ours.

One controller node (robot fr3, holding the arm between runs) stays up for the campaign. Per
run, `sens-fr3-sim --payload P` starts with the run's payload welded into the hand and the
arm at its ready pose (a restart is the reset: franky-sim cannot change the box), and a
`franka_bridge_node` (backend fr3, torque control enabled) connects to it; the run goes
through the controller's action and is recorded from the live topics like `--ros`, on the
robot's clock (the stamps of /joint_states: franky-sim's robot time, which starts anew with
each simulator). Then bridge and simulator stop. The timeouts are those of a PC shared with other
work (docs/real-robot.md): the bridge's watchdog 0.5 s, the controller's largest gap
between states 0.02 s.
"""

from __future__ import annotations

import time
from argparse import Namespace
from pathlib import Path

import numpy as np
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64MultiArray

from sens_bridge.fr3_sim import start_franky_sim
from sens_bringup import bringup
from sens_core.environment import child_env

from .ros_campaign import COMMAND_TOPIC, CampaignClient, StackError

ROBOT = "fr3"
SHARED_PC = {"bridge": ["-p", "command_timeout:=0.5"], "controller": ["-p", "stale_timeout:=0.02"]}
# Commands seen after a new bridge started, before its run starts: the controller has
# discovered the bridge and holds the arm (it answers states only; the old bridge is gone).
READY_COMMANDS = 200
READY_TIMEOUT_S = 60.0
SETTLE_S = 0.5  # after the result, what is still on its way


def _child(role: str, host: str | None = None) -> bringup.Child:
    """The bridge (to franky-sim at `host`) or the controller, as sens-bringup starts it."""
    search = bringup.prefixes()
    args = Namespace(
        robot=ROBOT,
        plant="real",
        robot_ip=host,
        enable_torque_control=True,
        split=True,  # the plant restarts per run, the controller stays up
        params=bringup.default_params(search),
    )
    (child,) = bringup.stack(args, search, roles=[role])
    child.argv += [*SHARED_PC[role], "--log-level", "warn"]
    return child


class Fr3Client(CampaignClient):
    """CampaignClient against franky-sim: the plant is restarted per run with its payload."""

    HOLD_WHEN_IDLE = True  # a real-time arm falls when nobody holds it
    PATH = "franky-sim"

    def __init__(self, log_dir: Path, log=print, ready_timeout: float = READY_TIMEOUT_S):
        self.log_dir, self.log = log_dir, log
        self.plant: list = []  # this run's simulator process and bridge supervisor
        self.controller = bringup.Supervisor([_child("controller")], child_env())
        log("starting the FR3 controller node ...")
        self.controller.start()
        try:
            super().__init__(ready_timeout)
        except BaseException:
            self.controller.stop()
            raise
        self.commands = 0
        self.node.create_subscription(
            Float64MultiArray, COMMAND_TOPIC, self._count, QoSProfile(depth=10)
        )

    def close(self) -> None:
        self._stop_plant()
        super().close()
        self.controller.stop()

    def _count(self, _msg) -> None:
        self.commands += 1

    def _required(self) -> list:
        return [self.controller_params]

    def _check_plant(self) -> None:
        """Nothing to check before a run: each run starts its own plant."""

    def _prepare(self, traj, sample: int, payload) -> None:
        """franky-sim with `payload` in the hand, a bridge on it, the arm held by the
        controller (READY_COMMANDS seen)."""
        self._stop_plant()
        # Fixed point: argparse takes "-1e-07" for an option, "-0.0000001" for a number.
        values = [f"{v:.20f}" for v in np.asarray(payload, float)]
        sim, host = start_franky_sim(self.log_dir, ["--payload", *values])
        bridge = bringup.Supervisor([_child("bridge", host)], child_env())
        self.plant = [sim, bridge]
        bridge.start()
        self.commands, deadline = 0, time.monotonic() + READY_TIMEOUT_S
        while self.commands < READY_COMMANDS:
            ended = bridge.exited()
            if ended is not None or sim.poll() is not None or time.monotonic() > deadline:
                what = "the bridge ended" if ended else "the simulator ended" if sim.poll() else ""
                raise StackError(
                    f"sample {sample}: {what or 'the arm is not held'} after "
                    f"{READY_TIMEOUT_S:.0f} s ({self.commands} commands; logs in {self.log_dir})"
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
        """Bridge first (zero torque, then it disconnects), then the simulator."""
        from sens_core.processes import stop

        if self.plant:
            sim, bridge = self.plant
            bridge.stop()
            stop(sim, 10.0)
            self.plant = []
