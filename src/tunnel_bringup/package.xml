<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tunnel_bringup</name>
  <version>0.1.0</version>
  <description>The TunnelNav CLI (tunnelnav), the orchestrator that starts and supervises the nodes, offline replay of rosbags and the benchmarks.</description>
  <maintainer email="dev@tunnelnav.org">TunnelNav developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>tunnel_navigation</exec_depend>
  <exec_depend>tunnel_sim</exec_depend>
  <exec_depend>tunnel_perception</exec_depend>
  <exec_depend>tunnel_control</exec_depend>
  <exec_depend>tunnel_mavlink_bridge</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-psutil</exec_depend>
  <exec_depend>python3-ray-pip</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-open3d-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-apsw-pip</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <exec_depend>tunnel_common</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>sensor_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
