<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tunnel_control</name>
  <version>0.1.0</version>
  <description>
    Flight control for TunnelNav (Elmokadem and Savkin, Robotica 2022, Sections 5.1-5.3 and 6):
    the quadrotor model (11)-(14) with an inner attitude loop, the sliding-mode controller
    (15)-(24), minimum-jerk (25)-(27) and trapezoidal trajectories, the velocity mode (28),
    the mission state machine, and control_node (100 Hz attitude + thrust setpoints).
  </description>
  <maintainer email="dev@tunnelnav.org">TunnelNav developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <exec_depend>tunnel_common</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>tunnel_navigation</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
