<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tunnel_navigation</name>
  <version>0.1.0</version>
  <description>
    The tunnel axis-following navigation law of Elmokadem and Savkin (Robotica 2022):
    the M1/M2 law (6), mode M3 and the kinematic model (1)-(2) with its sections (7)-(10),
    placing perception's axis estimates in map and turning them into goals and velocity commands.
  </description>
  <maintainer email="dev@tunnelnav.org">TunnelNav developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <exec_depend>tunnel_common</exec_depend>
  <exec_depend>tunnel_perception</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>diagnostic_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
