# mavlink_bridge_node on the vehicle: PX4 on a Pixhawk over USB, attitude + thrust at 100 Hz, the
# T265 visual odometry fused by PX4's EKF2 (Elmokadem & Savkin 2022, Section 6).
#   ros2 run tunnel_mavlink_bridge mavlink_bridge_node --ros-args --params-file config/bridge.yaml
# Every parameter is listed with its default; see README "MAVLink bridge" for what each one does.
mavlink_bridge_node:
  ros__parameters:
    fcu_url: /dev/ttyACM0,921600        # Pixhawk USB (CDC ignores the baud); or udpin:/udpout:/tcp:HOST:PORT
    autopilot: auto                     # px4 | ardupilot | auto (from the FCU HEARTBEAT)
    ekf_origin: auto                    # ArduPilot without an origin: SET_GPS_GLOBAL_ORIGIN + home at link-up
    system_id: 1                        # a companion computer shares the vehicle's system id ...
    component_id: 191                   # ... as MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: 0                    # 0: the first vehicle heartbeat decides
    target_component: 0
    link_timeout: 1.0                   # s without any FCU message -> link lost, setpoints stop
    heartbeat_timeout: 5.0              # s without an FCU HEARTBEAT (PX4 sends 1 Hz) -> link lost
    setpoint_rate: 100.0                # Hz, SET_ATTITUDE_TARGET
    setpoint_timeout: 0.25              # s: an older /control/setpoint is not streamed (PX4 then fails safe)
    max_thrust: 0.75                    # normalised thrust clamp
    command_timeout: 0.5                # s per COMMAND_ACK wait
    command_retries: 3
    telemetry_rate: 50.0                # Hz, LOCAL_POSITION_NED + ATTITUDE_QUATERNION (or ODOMETRY)
    status_rate: 2.0                    # Hz, SYS_STATUS, EXTENDED_SYS_STATE, ESTIMATOR_STATUS
    pose_source: local_position         # or odometry
    vision_topic: ""                    # the VIO of base_link in map, e.g. a T265's /camera/odom/sample
    vision_type: pose                   # pose (PoseStamped) or odometry (nav_msgs/Odometry: velocity sent too)
    vision_message: odometry            # or vision_position_estimate
    vision_rate: 30.0                   # Hz (PX4 wants 30-50)
    vision_position_std: [0.05, 0.05, 0.05]   # m, map x y z
    vision_angle_std: [0.05, 0.05, 0.05]      # rad, roll pitch yaw
    vision_velocity_std: 0.05           # m/s (vision_type odometry)
    takeoff_altitude: 1.0               # m above home for /vehicle/takeoff
    signing_key_file: ""                # MAVLink 2 signing key; set the same key on PX4 (MAV_n_... / QGC)
    signing_link_id: 1
    frame_id: map
