<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flycns_learning</name>
  <version>0.1.0</version>
  <description>Offline training of FlyCNS policies: modular actor, NeuroRoute gates, Lagrangian budget, connectome prior, PPO, distillation and per-node export.</description>
  <maintainer email="flycns@example.org">FlyCNS developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>flycns_bridge</exec_depend>
  <exec_depend>flycns_sim</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- a pip key (source builds only, as this workspace is); the teacher policy -->
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <!-- From PyPI, pinned in requirements/lock.txt, where no rosdep key installs it on Jazzy:
       torch: rosdep's python3-torch key is the distribution's own package, which Ubuntu 24.04
       (Jazzy's platform) does not have -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
