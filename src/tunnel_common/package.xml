<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tunnel_common</name>
  <version>0.1.0</version>
  <description>
    What every TunnelNav package shares: the error family, parameter sets and their validation,
    rotation and frame geometry, throttled warnings, and the node support (QoS profiles, parameter
    declaration, the status topic, main) that keeps the nodes thin.
  </description>
  <maintainer email="dev@tunnelnav.org">TunnelNav developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
