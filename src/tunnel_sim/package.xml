<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tunnel_sim</name>
  <version>0.1.0</version>
  <description>Simulated tunnels for TunnelNav: the paper's Table I worlds and worlds from files, the kinematic simulator of Section 4, ground-truth scoring and flight plots.</description>
  <maintainer email="dev@tunnelnav.org">TunnelNav developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>tunnel_navigation</exec_depend>
  <exec_depend>tunnel_mavlink_bridge</exec_depend>
  <exec_depend>tunnel_control</exec_depend>
  <exec_depend>tunnel_perception</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-open3d-pip</exec_depend>

  <exec_depend>tunnel_common</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pymavlink-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
