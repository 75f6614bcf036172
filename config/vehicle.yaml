# Vehicle profile (./tunnelnav fly --fcu URL): the four flight nodes and the recorder on the
# onboard computer, a real flight controller (PX4 on a Pixhawk over USB in the paper) and the
# depth cameras' own ROS drivers (e.g. realsense2_camera) publishing the rig's topics.
tunnelnav:
  include: [control.yaml]
  rig: rigs/rig1_d435.yaml         # the camera transforms; set the topics to your drivers' ones
  nodes: [mavlink_bridge_node, perception_node, navigation_node, control_node]
  record: true
  ready_timeout: 60.0
  mission_timeout: 600.0
  policy:
    mavlink_bridge_node: restart   # PX4's offboard-loss failsafe (COM_OF_LOSS_T) lands meanwhile
    perception_node: failsafe       # no axis estimates: control_node holds, then lands
    navigation_node: failsafe
    control_node: land             # through the bridge: PX4's own landing
    bag_recorder: restart

mavlink_bridge_node:
  ros__parameters:
    fcu_url: /dev/ttyACM0,921600   # ./tunnelnav fly --fcu overrides it
    autopilot: auto                # px4 or ardupilot from the heartbeat; set it to insist on one
    setpoint_rate: 100.0
    vision_topic: ""               # e.g. a T265's /camera/odom/sample, sent as ODOMETRY ...
    vision_type: odometry          # ... with its velocity (nav_msgs/Odometry); pose = a PoseStamped

perception_node:
  ros__parameters:
    algorithm: robust
    d1: 1.25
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
    v_avg: 0.4
    autostart: false               # on the vehicle: arm and take off on /control/start
