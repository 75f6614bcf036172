<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tunnel_mavlink_bridge</name>
  <version>0.1.0</version>
  <description>
    MAVLink 2 link between TunnelNav and a PX4 flight controller (Elmokadem and Savkin, Robotica 2022,
    Section 6: attitude + thrust at 100 Hz over USB, visual odometry fused by PX4's EKF): ENU/FLU to
    NED/FRD conversions, the PX4 offboard protocol, command/ACK retries, time sync, and
    mavlink_bridge_node.
  </description>
  <maintainer email="dev@tunnelnav.org">TunnelNav developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-pymavlink-pip</exec_depend>
  <exec_depend>python3-serial</exec_depend>

  <exec_depend>tunnel_common</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-yaml</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
