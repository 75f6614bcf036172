<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tunnel_navigation</name>
  <version>0.1.0</version>
  <description>
    The tunnel axis-following navigation law of Elmokadem and Savkin (Robotica 2022):
    section extraction (7)-(10), the M1/M2 law (6) and the kinematic model (1)-(2), plus
    the geometry, parameter validation and node helpers every TunnelNav package shares.
  </description>
  <maintainer email="dev@tunnelnav.org">TunnelNav developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
