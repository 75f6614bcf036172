<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tunnel_perception</name>
  <version>0.1.0</version>
  <description>
    Perception for TunnelNav (Elmokadem and Savkin, Robotica 2022, Section 5.4): PointCloud2
    decoding, multi-camera merging in base_link, range crop and voxel downsampling, the simple
    (5.4.1) and the robust (5.4.2, steps 1-9) estimators of the gravity centres G1 and G2, and
    perception_node.
  </description>
  <maintainer email="dev@tunnelnav.org">TunnelNav developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-open3d-pip</exec_depend>
  <!-- numba (JIT kernels of step 1): the rosdep key resolves on Debian (and Ubuntu focal);
       TunnelNav installs it with pip from requirements.lock (make setup, docker/Dockerfile). -->
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-scipy</exec_depend>

  <exec_depend>tunnel_common</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>diagnostic_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
