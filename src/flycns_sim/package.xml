<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flycns_sim</name>
  <version>0.1.0</version>
  <description>MuJoCo Go1 joystick environment (Playground Go1JoystickFlatTerrain on the CPU), evaluation protocol and the sim node.</description>
  <maintainer email="flycns@example.org">FlyCNS developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>flycns_msgs</exec_depend>
  <exec_depend>flycns_bridge</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-imageio</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <!-- pip keys (source builds only, as this workspace is): MuJoCo, and onnxruntime for the oracle -->
  <exec_depend>python3-mujoco-pip</exec_depend>
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <!-- From PyPI, pinned in requirements/lock.txt, where no rosdep key installs them on Jazzy:
       torch: rosdep's python3-torch key is the distribution's own package, which Ubuntu 24.04
       (Jazzy's platform) does not have; imageio-ffmpeg (imageio's video backend): no key found;
       playground (the Go1 XMLs, installed with no dependencies, read as files, never imported) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
