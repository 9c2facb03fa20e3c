<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tse_sim</name>
  <version>0.1.0</version>
  <description>Plant simulator of the ZSK-25 twin screw extruder (thesis grey-box models) and its ROS 2 node.</description>
  <maintainer email="tse-apc@example.org">TSE APC team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- PyPI packages, pinned in requirements/constraints.txt -->
  <exec_depend>python3-control</exec_depend>
  <exec_depend>python3-asyncua</exec_depend>
  <exec_depend>python3-pymodbus</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>tse_bringup</exec_depend>
  <exec_depend>tse_drivers</exec_depend>
  <exec_depend>socat</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
