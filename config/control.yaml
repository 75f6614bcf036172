# control_node parameters (tunnel_control): the sliding-mode controller (15)-(24), the trajectory
# generator (25)-(28) and the mission of the paper's experiments (Section 6). Every value is
# validated at start: a bad one prints one line and exits with status 2.
# Units: m, s, rad, m/s, m/s^2; thrust normalised to PX4's [0, 1].
control_node:
  ros__parameters:
    # --- sliding-mode controller (Section 5.2) ---
    k1: [1.0, 1.0, 1.2]          # K1 of sigma (16), 1/s
    k2: [2.5, 2.5, 3.0]          # K2 of (18), m/s^2 (bounds the corrective acceleration)
    k3: [2.0, 2.0, 2.5]          # K3 of velocity mode (28), m/s^2
    mu: 1.5                      # mu of tanh(mu .)
    hover_thrust: 0.5            # PX4 MPC_THR_HOVER: T_norm = hover_thrust * T / g
    max_thrust: 0.75             # the paper's safety cap on the normalised thrust
    min_thrust: 0.0
    max_tilt: 0.6                # rad, tilt limit of the commanded thrust axis
    min_vertical_accel: 2.0      # m/s^2, keeps z_B,des pointing up
    # --- trajectories (Section 5.3) ---
    trajectory: minjerk          # minjerk | trapezoid | velocity
    v_avg: 0.4                   # (27); the experiments' 0.4 m/s
    latency: 0.05                # s, a new segment starts this long after the estimate
    segment_min_duration: 1.0
    segment_max_duration: 8.0
    accel_max: 0.5               # trapezoid and braking, m/s^2
    yaw_rate: 0.6                # rad/s, yaw ramp toward G2
    replan_error: 0.6            # m, replan from the measured state beyond this tracking error
    goal_filter_tau: 0.7         # s, smoothing of successive goals (0 = off)
    velocity_filter_tau: 0.4     # s, low-pass of law (6) for mode (28)
    velocity_accel_max: 0.8      # m/s^2, bound on dV_cmd/dt in mode (28)
    takeoff_speed: 0.3
    land_speed: 0.3
    # --- mission (Fig. 15-16) ---
    takeoff_altitude: 1.0
    stop_policy: land            # land (yaw away from the nearest wall, land) | continue (hover, rotate, go on)
    land_mode: controller        # controller (our descent) | fcu (PX4 AUTO.LAND)
    autostart: true              # false: wait for the /control/start service
    cloud_hold_timeout: 0.5      # clouds silent -> FAILSAFE_HOLD
    cloud_land_timeout: 2.0      # clouds silent -> FAILSAFE_LAND
    pose_timeout: 0.3            # pose stale -> FAILSAFE_LAND through the FCU, no setpoints
    axis_timeout: 3.0            # no goal in autonomous flight -> FAILSAFE_HOLD
    axis_hold_timeout: 5.0
    offboard_lead: 1.0           # PX4: stream setpoints >= 1 s before requesting offboard
    preflight_settle: 1.0
    arming_retry: 1.0
    arming_timeout: 10.0
    takeoff_timeout: 20.0
    mission_timeout: 900.0
    search_rate: 0.4
    search_angle: 6.283185307179586
    max_resumes: 3
    resume_max_angle: 1.3        # rad: a resume never turns back down the tunnel
    goal_max_age: 0.5            # s, goals/velocity commands older than this (by stamp) are dropped
    rate: 100.0                  # Hz, the control loop
    # --- node ---
    cloud_heartbeat: perception  # clouds alive: perception's /perception/heartbeat, or 'clouds' (cloud_topics)
    cloud_topics: [/camera/front/points]
    frame_id: map
