# Parameters of the sensplan stack, one section per node (ROS 2 parameter file format):
#   sens-bringup [--robot panda|fr3] [--plant sim|real|fake] [--mode MODE] --params <this file>
#   ros2 launch sens_bringup sensplan.launch.py params_file:=<this file>
# Payloads are [m, rcx, rcy, rcz, Ixx, Ixy, Ixz, Iyy, Iyz, Izz] (kg, m, kg*m^2 about the CoM)
# in the robot's EE frame (panda_hand_tcp, fr3_hand_tcp); the nominal one is the paper's with
# Izz raised (docs/model.md). Each value here is its parameter's default; each comment says
# its unit and what it takes. Generated from the nodes' schemas (<package>/parameters.py) by
# tools/parameters.py: change a default there, or a copy of this file.

panda_sim:  # sim_node: the MuJoCo arm (--plant sim; hosted by controller_node: hardware sim)
  ros__parameters:
    robot: panda           # fr3 | panda: the arm, fixed at start
    # lockstep | realtime: one 1 ms step per command (lockstep), or a step every 1 ms of wall time
    # (realtime)
    mode: lockstep
    # kg, m, kg*m^2, 10 values: payload simulated [m, rc(3), I(6)], unless `sample` draws one
    payload: [2.0, 0.0, 0.0, 0.025, 0.0074, -1.0e-07, 0.0001, 0.0114, -5.0e-06, 0.0075]
    # >= -1: the draw of the campaign simulated instead of `payload` (-1: none)
    sample: -1
    seed: 0                # 0..4294967295: seed of the campaign's draws
    n_samples: 30          # 1..10000: campaign size the draws are of (the draw index depends on it)
    # rad, 7 values: start and reset joints (the ready pose)
    initial_joints: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
    publish_clock: true    # publish sim time on /clock
    plant_friction: false  # the arm's joint friction (its description entry's) in the sim
    # report the state through the arm's sensors (its description entry's noise)
    sensor_noise: false
    sensor_seed: 0         # 0..4294967295: seed of the sensor noise (with each run's payload)
    # 0..99: SCHED_FIFO priority of every thread of the node, for real-time loops (needs the rtprio
    # limit or CAP_SYS_NICE); 0: normal scheduling
    thread_priority: 0

franka_bridge:  # franka_bridge_node: a robot behind topics (--plant real / fake --split)
  ros__parameters:
    robot: panda                  # fr3 | panda: the arm, fixed at start
    # panda_py | fr3 | fake: the robot: a Panda over libfranka 0.9 (panda_py), an FR3 over
    # pylibfranka (fr3), simulated (fake)
    backend: panda_py
    robot_ip: ""                  # address of the robot's control unit
    enable_torque_control: false  # must be true before the robot is commanded torques
    # kg, m, kg*m^2, 10 values: payload [m, rc(3), I(6)] announced with setLoad and subtracted as
    # g(q, p) from the full torques
    payload: [2.0, 0.0, 0.0, 0.025, 0.0074, -1.0e-07, 0.0001, 0.0114, -5.0e-06, 0.0075]
    # s, > 0: wall time without a valid command before zero torque and stop (the watchdog)
    command_timeout: 0.05

sens_controller:  # controller_node: the law (6)-(7) with the paper's gains
  ros__parameters:
    robot: panda                       # fr3 | panda: the arm, fixed at start
    K_s: 480.0                         # 1/s^2, >= 0: task stiffness, diagonal of K_s
    D_s: 60.0                          # 1/s, >= 0: task damping, diagonal of D_s
    # 1/s^3, >= 0: integral gain, diagonal of K_I (with integral_action)
    K_I: 60.0
    integral_action: false             # use the integral action (7)
    k_d: 30.0                          # 1/s, >= 0: null-space damping (not given in the paper)
    # kg, m, kg*m^2, 10 values: nominal payload p_c the law uses
    payload_nominal: [2.0, 0.0, 0.0, 0.025, 0.0074, -1.0e-07, 0.0001, 0.0114, -5.0e-06, 0.0075]
    # joint friction the law adds, F_c tanh(v/eps) + F_v v: none (""), the arm's description entry
    # (description), or a payload file's friction: (sens-identify --friction)
    friction_compensation: ""
    stale_timeout: 0.005               # s, > 0: largest gap between joint-state stamps in a run
    # N*m*s/rad, >= 0: damping D of the hold u = g(q, p_c) + K*(q_h - q) - D*v, q_h where the hold
    # began
    hold_damping: 5.0
    # N*m/rad, >= 0: joint stiffness K of the hold u = g(q, p_c) + K*(q_h - q) - D*v, q_h where the
    # hold began
    hold_stiffness: 50.0
    extra_time: 0.0                    # s, >= 0: time tracked after t_f before the goal reports
    # rad, >= 0: largest |start joints - current joints| of a goal
    start_tolerance: 0.02
    # hold the arm while no goal runs (false: a lockstep sim waits)
    hold_when_idle: true
    start_position_tolerance: 0.01     # m, >= 0: largest |r_d(0) - r_e| at a goal's start
    start_orientation_tolerance: 0.05  # rad, >= 0: largest |phi_d(0) - phi_e| at start
    max_tracking_error: 0.05           # m, > 0: |r_d - r_e| that aborts a run (and refuses a plan)
    # "" | sim | panda_py | fr3 | fake: the plant this process owns: the lockstep sim (sim), a robot
    # over its backend, or none ("": joint_states in, effort_commands out)
    hardware: ""
    robot_ip: ""                       # address of the robot's control unit
    enable_torque_control: false       # must be true before the robot is commanded torques
    # s, > 0: wall time without a valid command before zero torque and stop (the watchdog)
    command_timeout: 0.05
    # 0..99: SCHED_FIFO priority of every thread of the node, for real-time loops (needs the rtprio
    # limit or CAP_SYS_NICE); 0: normal scheduling
    thread_priority: 0

sens_planner:  # planner_node: /sens_planner/plan
  ros__parameters:
    robot: panda       # fr3 | panda: the arm, fixed at start
    duration: 2.2      # s, (0.1, 60]: t_f, the trajectory's duration
    segments: 4        # 1..16: Bezier segments per task coordinate
    degree: 7          # 5..15: Bezier degree
    solver: gradient   # gradient | mma | ccsaq | cobyla: OPT's solver (gradient: SLSQP)
    # expected | worst-case: OPT minimises the expected (mean) error at t_bar, or the paper's worst
    # case (14)
    objective: expected
    # payload | payload+friction: robust to the payload (the paper), or to the payload and each
    # joint's Coulomb friction, with the arm's friction in the model (docs/planning.md)
    uncertain: payload
    # plan for a controller whose law compensates the friction model's nominal friction (the payload
    # file's friction:, else the arm's description entry)
    friction_compensation: false
    workers: 2         # 0..64: processes for OPT's local searches (0: in the planner's own process)
    time_budget: 60.0  # s, (0, 600]: wall time of an OPT solve
    # 1..100000: cost evaluations per local search of OPT (more for a t_w trajectory)
    max_iterations: 20
    plan_dt: 0.005     # s, > 0: step of OPT's rollouts (reports are evaluated at 1 kHz)
    # 1/s, >= 0: null-space damping of the planner's closed loop (the controller's k_d)
    k_d: 30.0
    # payload file (YAML, sens-identify --out) of the requests that name no payload; "": the paper's
    # box
    payload_file: ""
