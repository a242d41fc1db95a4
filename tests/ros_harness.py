"""Harness for tests that start real ROS 2 nodes: domains, processes, a client node.

Every process gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID in 100..200
held by a lock file for the session, and is always stopped: SIGINT, then SIGKILL after 5 s.
"""

from __future__ import annotations

import fcntl
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy starts any DDS

from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from sens_core.processes import stop  # noqa: E402
from sens_ros.stack_client import StackClient  # noqa: E402

DISCOVERY_S = 60.0  # bound on start-up + discovery (imports, CasADi builds; a loaded machine)
RELIABLE = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
SENS_CAMPAIGN = Path(sys.prefix) / "bin" / "sens-campaign"


def claim_domains(n: int) -> list[int]:
    """n ROS domain IDs in 100..200, random, each held by a lock file for this test session.

    Concurrent runs of this file (other checkouts, CI jobs) then never share a domain.
    """
    ids = random.SystemRandom().sample(range(100, 201), 101)
    claimed = []
    for domain in ids:
        handle = open(Path(tempfile.gettempdir()) / f"sensplan-ros-domain-{domain}.lock", "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _LOCKS.append(handle)  # released when the session's process exits
        claimed.append(domain)
        if len(claimed) == n:
            return claimed
    raise RuntimeError("no free ROS domain in 100..200")


_LOCKS: list = []


def node_env(domain: int) -> dict:
    env = dict(os.environ)
    env.update(
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        ROS_DOMAIN_ID=str(domain),
        OPENBLAS_NUM_THREADS="1",
        AMENT_PREFIX_PATH=sys.prefix,
        PYTHONUNBUFFERED="1",
    )
    return env


@contextmanager
def processes(domain: int, log_dir: Path, *modules: tuple[str, list[str]]):
    """Start `python -m module args` for each; always stop them (SIGINT, then SIGKILL)."""
    procs, logs = [], []
    try:
        for module, args in modules:
            log = open(log_dir / f"{module.rsplit('.', 1)[-1]}.log", "w")
            logs.append(log)
            cmd = [sys.executable, "-m", module, "--ros-args", *args]
            procs.append(
                subprocess.Popen(cmd, env=node_env(domain), stdout=log, stderr=subprocess.STDOUT)
            )
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            stop(p)
        for log in logs:
            log.close()


def campaign(domain: int, log_path: Path, *args: str, timeout: float = 240) -> None:
    """`sens-campaign ARGS` in `domain`, to completion; always stopped: SIGINT to its process
    group (it stops its own nodes and simulators), SIGKILL after 15 s."""
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            [str(SENS_CAMPAIGN), *args],
            env=node_env(domain),
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        try:
            code = proc.wait(timeout=timeout)
            assert code == 0, f"exit code {code}:\n{log_path.read_text()[-3000:]}"
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
                try:
                    proc.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()


class Client(StackClient):
    """This test's own node: action client, recorder, fake sim, service clients."""

    def __init__(self, domain: int, record_commands: bool = True):
        super().__init__("test_client", domain_id=domain)
        self.states: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        self.commands: list[np.ndarray] = []
        self.node.create_subscription(
            JointState,
            "joint_states",
            self._on_state,
            QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE),
        )
        if record_commands:
            self.node.create_subscription(
                Float64MultiArray,
                "effort_commands",
                lambda m: self.commands.append(np.array(m.data)),
                QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE),
            )
        self.state_pub = self.node.create_publisher(JointState, "joint_states", RELIABLE)
        self.cmd_pub = self.node.create_publisher(Float64MultiArray, "effort_commands", RELIABLE)

    def _on_state(self, m: JointState) -> None:
        stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        self.states.append((stamp, np.array(m.position), np.array(m.velocity), np.array(m.effort)))

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, srv_type, name: str, request, timeout: float = DISCOVERY_S, answer_s=30.0):
        client = self.node.create_client(srv_type, name)
        self.spin_until(client.service_is_ready, timeout, f"service {name}")
        return self.answer(client.call_async(request), answer_s, f"response of {name}")

    def wait_for_action(self) -> None:
        self.spin_until(self.action.server_is_ready, DISCOVERY_S, "the action server")

    def wait_for_controller(self) -> None:
        """The controller's action server, and its subscription to this client's states."""
        self.wait_for_action()
        self.spin_until(
            lambda: self.state_pub.get_subscription_count() > 0, DISCOVERY_S, "the controller"
        )

    def send(self, traj_msg, feedback=None):
        """Goal handle (accepted or not) of an ExecuteTrajectory goal."""
        return self.send_goal(traj_msg, 5.0, feedback)

    def result(self, handle, timeout: float, drive=None):
        """(status, result) of an accepted goal; `drive()` runs between spins (fake sim)."""
        return self.goal_result(handle, timeout, between=drive, period=0.005)

    # ---- fake sim (controller-only tests) -----------------------------------------------------
    def offer(self, stamp_ns: int, q, v=None, timeout: float = 2.0) -> np.ndarray | None:
        """Publish one joint state; the controller's command for it (None if none came)."""
        n = len(self.commands)
        msg = JointState(name=[f"panda_joint{i + 1}" for i in range(7)])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.position = [float(x) for x in q]
        msg.velocity = [float(x) for x in (np.zeros(7) if v is None else v)]
        self.state_pub.publish(msg)
        try:
            self.spin_until(lambda: len(self.commands) > n, timeout, "a command")
        except TimeoutError:
            return None
        return self.commands[n]
