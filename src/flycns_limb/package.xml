<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flycns_limb</name>
  <version>0.1.0</version>
  <description>Limb node: runs the exported limb module and its ascending send gate.</description>
  <maintainer email="flycns@example.org">FlyCNS developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>flycns_msgs</exec_depend>
  <exec_depend>flycns_bridge</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- torch comes through flycns_bridge's policy loading (see its package.xml) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
