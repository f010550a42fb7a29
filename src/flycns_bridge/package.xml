<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flycns_bridge</name>
  <version>0.1.0</version>
  <description>The FlyCNS bus layer: packet codec, send gates, message caches, bit metering and QoS profiles.</description>
  <maintainer email="flycns@example.org">FlyCNS developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>flycns_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- the topic table's viewer type: node_common.message_class imports it for a recorder of every topic -->
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- From PyPI, pinned in requirements/lock.txt, where no rosdep key installs them on Jazzy:
       torch (agents, policy loading): rosdep's python3-torch key is the distribution's own package,
       which Ubuntu 24.04 (Jazzy's platform) does not have;
       mcap (bags): no rosdep key for the mcap library was found in rosdistro -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
