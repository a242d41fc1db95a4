# Parameters of controller_node (sens_controller): law (6)-(7) with the paper's gains.
#   ros2 run sens_controller controller_node --ros-args --params-file <share>/config/controller.yaml
sens_controller:
  ros__parameters:
    robot: panda          # the arm: panda | fr3 (src/sens_planner/sens_planner/description/)
    K_s: 480.0            # task stiffness, diagonal of K_s, 1/s^2
    D_s: 60.0             # task damping, diagonal of D_s, 1/s
    K_I: 60.0             # integral gain, diagonal of K_I, 1/s^3 (only with integral_action)
    integral_action: false
    k_d: 30.0             # null-space damping, 1/s (not given in the paper)
    # nominal payload p_c [m, rcx, rcy, rcz, Ixx, Ixy, Ixz, Iyy, Iyz, Izz] (kg, m, kg*m^2)
    payload_nominal: [2.0, 0.0, 0.0, 0.025, 0.0074, -1.0e-07, 0.0001, 0.0114, -5.0e-06, 0.0075]
    control_period: 0.001 # s, step of the law's integral state
    stale_timeout: 0.005  # s, largest gap between joint-state stamps before aborting
    hold_damping: 5.0     # N*m*s/rad, idle hold u = g(q, p_c) - hold_damping*v
    extra_time: 0.0       # s tracked after t_f before the goal reports
    start_tolerance: 0.02 # rad, largest |start joints - current joints| accepted
    hold_when_idle: true  # false: between runs a lockstep sim stands still (experiments)
    start_position_tolerance: 0.01     # m, largest |r_d(0) - r_e| of a goal's curve at the start
    start_orientation_tolerance: 0.05  # rad, largest |phi_d(0) - phi_e| at the start
    max_tracking_error: 0.05           # m, |r_d - r_e| that aborts a goal (and refuses a plan)
    thread_priority: 0   # > 0: SCHED_FIFO priority (real time; needs rtprio rights)
