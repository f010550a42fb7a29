<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flycns_bringup</name>
  <version>0.1.0</version>
  <description>Bringing up the FlyCNS graph: the launcher behind scripts/start_graph, a ros2 launch file, and run plots.</description>
  <maintainer email="flycns@example.org">FlyCNS developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>flycns_bridge</exec_depend>
  <exec_depend>flycns_sim</exec_depend>
  <exec_depend>flycns_limb</exec_depend>
  <exec_depend>flycns_coordinator</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- ros2 launch only (not installable from PyPI here; present on a regular ROS 2 install) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
