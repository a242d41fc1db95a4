<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>panda_sim</name>
  <version>0.1.0</version>
  <description>MuJoCo simulation of the Panda with a payload box, and a real-Panda bridge.</description>
  <maintainer email="maintainers@sensplan.dev">sensplan maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sens_msgs</exec_depend>
  <exec_depend>sens_planner</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <!-- franka_bridge_node, backend panda_py: the PyPI package panda-python (libfranka 0.9
       for the Panda / FER) is optional and has no rosdep key: pip install panda-python. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
