<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tse_hmi</name>
  <version>0.1.0</version>
  <description>Operator station: a web HMI for the twin screw extruder line.</description>
  <maintainer email="tse-apc@example.org">TSE APC team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- PyPI package, pinned in requirements/constraints.txt -->
  <exec_depend>python3-aiohttp</exec_depend>
  <exec_depend>tse_bringup</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <!-- browser tests: Debian chromium (installed by scripts/setup_env.sh as root) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
