<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sens_bringup</name>
  <version>0.1.0</version>
  <description>The sensplan stack in one command: the sens-bringup supervisor, the launch file and the one parameter file.</description>
  <maintainer email="maintainers@sensplan.dev">sensplan maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>sens_core</exec_depend>
  <exec_depend>sens_msgs</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>panda_sim</exec_depend>
  <exec_depend>sens_bridge</exec_depend>
  <exec_depend>sens_controller</exec_depend>
  <exec_depend>sens_planner</exec_depend>
  <!-- panda_sim, sens_bridge, sens_controller, sens_planner: the executables it starts. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
