# Simulation profile (make demo, ./tunnelnav demo): sim_node plays the world, the camera rig and
# PX4 (MAVLink over UDP on 127.0.0.1); the four flight nodes are exactly those of the vehicle.
# Read by the orchestrator: `ros2 run tunnel_bringup orchestrator --config config/sim.yaml`.
tunnelnav:
  include: [control.yaml]          # control_node's tuned defaults, overridden below
  rig: rigs/rig1_d435.yaml         # one D435 looking ahead (the paper's experiments 2-3 used it too)
  nodes: [sim_node, mavlink_bridge_node, perception_node, navigation_node, control_node]
  record: true                     # every topic into bags/<run>/
  ready_timeout: 60.0
  mission_timeout: 240.0
  policy:
    sim_node: stop
    mavlink_bridge_node: restart
    perception_node: failsafe       # no axis estimates: control_node holds, then lands
    navigation_node: failsafe
    control_node: land
    bag_recorder: restart

sim_node:
  ros__parameters:
    world: lab2                    # the paper's experiment-2 lab tunnel
    camera_rate: 10.0              # perception runs at 10 Hz (the paper: 2-10 Hz)
    camera_scale: 0.5              # D435 at 320 x 240
    fcu: builtin
    fcu.port: 14580                # the simulated PX4 binds this ...
    fcu.remote_port: 14540         # ... and sends to the bridge here, as PX4 SITL does
    fcu.hover_thrust: 0.5
    fcu.vision_required: true      # no GNSS in a tunnel: the EKF has a position only from vision ...
    vision_topic: /t265/odom       # ... a simulated T265 (nav_msgs/Odometry: true pose + drift + noise, true
                                   # velocity + noise), as on the paper's vehicle
    vision_rate: 30.0

mavlink_bridge_node:
  ros__parameters:
    fcu_url: udpin:127.0.0.1:14540
    autopilot: auto                # PX4 or ArduPilot, from the heartbeat
    setpoint_rate: 100.0
    vision_topic: /t265/odom       # sent to the FCU as ODOMETRY, pose and velocity (EKF2_EV_CTRL / VISO_TYPE)
    vision_type: odometry

perception_node:
  ros__parameters:
    algorithm: robust
    d1: 1.25                       # the paper's experiments: D = 1.25, 1.5, 1.75 m
    d2: 1.75
    n_sections: 3
    epsilon: 0.1
    d_safe: 0.45
    max_range: 5.0
    rate_hz: 10.0

navigation_node:
  ros__parameters:
    v: 0.4
    d1: 1.25
    d2: 1.75
    r: 0.5

control_node:
  ros__parameters:
    v_avg: 0.4                     # the experiments' 0.4 m/s
