<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sens_planner</name>
  <version>0.1.0</version>
  <description>Sensitivity-aware trajectory planning for a Panda with an uncertain payload.</description>
  <maintainer email="maintainers@sensplan.dev">sensplan maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>sens_core</exec_depend>
  <exec_depend>sens_ros</exec_depend>
  <exec_depend>sens_msgs</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- casadi, nlopt come from PyPI (not in rosdep): see requirements.in. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
