"""One run of a case in process: MuJoCo with the run's true payload (its state read as the sim
node reads it: `SimRun`, through the arm's sensors with `sensor_noise`), driven by the
controller node's own core (`TorqueController`, the one control law at p_c), recorded as the
live nodes would publish it; and the same run's result through the nodes (`ros_run`)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path

import numpy as np

from sens_controller.torque_controller import RUNNING, ControllerConfig, TorqueController
from sens_core.control_law import Gains
from sens_core.dynamics import Dynamics
from sens_core.friction import JointFriction
from sens_core.robot import CONTROL_PERIOD_NS, CONTROL_PERIOD_S, DEFAULT_ROBOT, Robot, shared_robot
from sens_core.sensors import Sensors
from sens_core.trajectory import Trajectory
from sens_plant.mujoco_arm import MujocoArm
from sens_plant.stepping import SimRun
from sens_ros.recording import write_run
from sens_ros.scene import plan_markers

from .cases import Case
from .errors import RunFailed

SAVE_EVERY = 5  # every 5th step (5 ms) of a run is kept for the figures and the tube check


@dataclass
class RunResult:
    case: str
    sample: int
    payload: list
    position_error: list  # r_e - r_d at t̄, m, base frame
    velocity_error: list  # v_e - v_d at t̄, m/s
    closest_error: float  # min over the run of ‖r_e - r_d(t̄)‖, m (the paper's Fig. 3)
    t: np.ndarray  # saved times, s
    ee: np.ndarray  # (n, 6) r_e, v_e
    tau: np.ndarray  # (n, 7)

    @classmethod
    def of(cls, case: Case, sample: int, payload, dr, dv, ees, taus, target) -> RunResult:
        """From a run's errors at t̄ and its rows [t, r_e, v_e] and torques, one per state."""
        ees, taus = np.asarray(ees), np.asarray(taus)
        return cls(
            case.name,
            sample,
            np.asarray(payload).tolist(),
            np.asarray(dr).tolist(),
            np.asarray(dv).tolist(),
            float(np.linalg.norm(ees[:, 1:4] - target, axis=1).min()),
            ees[::SAVE_EVERY, 0],
            ees[::SAVE_EVERY, 1:],
            taus[::SAVE_EVERY],
        )


@cache
def _worker_sim(robot: str = DEFAULT_ROBOT, friction: bool = False) -> MujocoArm:
    """The worker's MuJoCo plant of `robot`, with its joints' friction when `friction`."""
    arm = Robot(robot)
    return MujocoArm(arm, arm.friction if friction else None)


@cache
def _worker_controller(
    integral: bool,
    extra_time: float,
    robot: str = DEFAULT_ROBOT,
    nominal: tuple | None = None,
    compensated: tuple | None = None,
) -> TorqueController:
    """One controller per configuration and worker: building one costs ~75 ms, a run ~300."""
    config = ControllerConfig(gains=Gains.paper(integral), extra_time=extra_time)
    if nominal is not None:
        config = replace(config, payload_nominal=np.array(nominal))
    if compensated is not None:
        friction = JointFriction(*np.reshape(compensated, (3, -1)))
        config = replace(config, friction_compensation=friction)
    return TorqueController(config, Dynamics(Robot(robot)))


def tube_markers(tubes: dict, traj: Trajectory):
    """The plan's markers for the bags: nominal path, target, predicted position tube, in
    the base frame of the arm it was planned for."""
    base_frame = shared_robot(traj.robot).base_frame
    t, path, radius = tubes["t"], tubes["ee_nominal"], tubes["ee_radius"]
    return plan_markers(t, path, radius, traj.spec.target, tubes["tbar"], base_frame)


def simulate_run(
    case: Case,
    traj: Trajectory,
    sample: int,
    payload: np.ndarray,
    bag: Path | None = None,
    seed: int = 0,
    markers=None,
    nominal: np.ndarray | None = None,
    plant_friction: bool = False,
    sensor_noise: bool = False,
    compensated: tuple | None = None,
) -> RunResult:
    """One run: MuJoCo with `payload` (and the arm's joint friction with `plant_friction`),
    the controller core with the nominal model (`nominal`, the paper's by default: the p_c
    the trajectory was planned for) and compensating the friction `compensated` ([F_c, F_v,
    I_a], JointFriction.vector; None: the paper's law); with `sensor_noise` the controller
    and the bag get the state as the arm's sensors report it (the sim node's `sensor_noise`,
    its default seed).

    With `bag`, the whole 1 kHz run is recorded there as the live nodes publish it, with the
    robot and the plan's `markers` for viewers.
    """
    sim = _worker_sim(traj.robot, plant_friction)
    nominal = None if nominal is None else tuple(map(float, nominal))
    controller = _worker_controller(
        case.integral, case.extra_time, traj.robot, nominal, compensated
    )
    controller.reset()
    sim.set_payload(payload)
    sensors = Sensors(sim.robot.sensor_noise if sensor_noise else None)
    plant = SimRun(sim, traj.start_joints, sensors)
    state = plant.state()
    controller.update(-CONTROL_PERIOD_NS, state.q, state.dq)  # at rest before the start
    run = controller.start(traj)
    qs, vs, taus, refs, ees = [], [], [], [], []
    k = 0
    while run.status == RUNNING:
        q, v, _, _ = plant.state()
        tau, ref, ee = controller.update(k * CONTROL_PERIOD_NS, q, v)
        for rows, row in ((qs, q), (vs, v), (taus, tau), (refs, ref), (ees, ee)):
            rows.append(row)
        plant.step(tau)
        k += 1
    outcome = run.outcome
    if not outcome.success:
        raise RunFailed(outcome.message)
    if bag is not None:
        state = plant.state()
        qs.append(state.q)
        vs.append(state.dq)
        meta = case.metadata(traj, payload, sample, seed)
        t = np.arange(len(qs)) * CONTROL_PERIOD_S
        qs = np.array(qs)
        write_run(bag, t, qs, np.array(vs), taus, np.array(refs), ees, meta, markers=markers)
    return RunResult.of(
        case,
        sample,
        payload,
        outcome.position_error,
        outcome.velocity_error,
        ees,
        taus,
        traj.spec.target,
    )


def ros_run(
    client, case: Case, traj: Trajectory, sample: int, payload, bag, seed, markers=None
) -> RunResult:
    """simulate_run through the nodes: the sim node carries `payload`, the controller runs."""
    result, ees, taus = client.run(case, traj, sample, payload, bag, seed, markers)
    dr, dv = result.final_position_error, result.velocity_error
    dr, dv = [dr.x, dr.y, dr.z], [dv.x, dv.y, dv.z]
    return RunResult.of(case, sample, payload, dr, dv, ees, taus, traj.spec.target)
