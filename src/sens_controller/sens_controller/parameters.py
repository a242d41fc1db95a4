"""controller_node's parameters (`sens_core.parameters`): the law's gains and p_c, the
settings of `torque_controller.ControllerConfig`, and the robot it may own (`hardware`)."""

from __future__ import annotations

from sens_bridge.parameters import COMMAND_TIMEOUT, ENABLE_TORQUE_CONTROL, ROBOT_IP
from sens_core.control_law import NULL_SPACE_DAMPING, PAPER_D_S, PAPER_K_I, PAPER_K_S
from sens_core.parameters import ROBOT, THREAD_PRIORITY, Parameter, Schema, above, at_least
from sens_core.payload import N_PARAMS, NOMINAL
from sens_core.payload_file import DESCRIPTION
from sens_plant.backends import BACKENDS

HOSTED_SIM = "sim"  # `hardware`: the lockstep MuJoCo sim hosted in this process (panda_sim)


def _controller() -> list[Parameter]:
    P, ge0, gt0 = Parameter, at_least(0.0), above(0.0)  # >= 0, > 0
    hold = "u = g(q, p_c) + K*(q_h - q) - D*v, q_h where the hold began"
    return [
        ROBOT,
        P("K_s", PAPER_K_S, "task stiffness, diagonal of K_s", "1/s^2", ge0),
        P("D_s", PAPER_D_S, "task damping, diagonal of D_s", "1/s", ge0),
        P("K_I", PAPER_K_I, "integral gain, diagonal of K_I (with integral_action)", "1/s^3", ge0),
        P("integral_action", False, "use the integral action (7)"),
        P("k_d", NULL_SPACE_DAMPING, "null-space damping (not given in the paper)", "1/s", ge0),
        P("payload_nominal", NOMINAL.tolist(), "nominal payload p_c the law uses", "kg, m, kg*m^2",
          size=N_PARAMS),
        P("friction_compensation", "", "joint friction the law adds, F_c tanh(v/eps) + F_v v: "
          f'none (""), the arm\'s description entry ({DESCRIPTION}), or a payload file\'s '
          "friction: (sens-identify --friction)", read_only=True),
        # ControllerConfig's settings
        P("stale_timeout", 0.005, "largest gap between joint-state stamps in a run", "s", gt0),
        P("hold_damping", 5.0, f"damping D of the hold {hold}", "N*m*s/rad", ge0),
        P("hold_stiffness", 50.0, f"joint stiffness K of the hold {hold}", "N*m/rad", ge0),
        P("extra_time", 0.0, "time tracked after t_f before the goal reports", "s", ge0),
        P("start_tolerance", 0.02, "largest |start joints - current joints| of a goal", "rad", ge0),
        P("hold_when_idle", True, "hold the arm while no goal runs (false: a lockstep sim waits)"),
        P("start_position_tolerance", 0.01, "largest |r_d(0) - r_e| at a goal's start", "m", ge0),
        P("start_orientation_tolerance", 0.05, "largest |phi_d(0) - phi_e| at start", "rad", ge0),
        P("max_tracking_error", 0.05, "|r_d - r_e| that aborts a run (and refuses a plan)", "m",
          gt0),
        # the robot in this process
        P("hardware", "", f"the plant this process owns: the lockstep sim ({HOSTED_SIM}), a "
          'robot over its backend, or none ("": joint_states in, effort_commands out)',
          choices=("", HOSTED_SIM, *BACKENDS), read_only=True),
        ROBOT_IP,
        ENABLE_TORQUE_CONTROL,
        COMMAND_TIMEOUT,
        THREAD_PRIORITY,
    ]  # fmt: skip


CONTROLLER = Schema("sens_controller", _controller)
