<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sens_core</name>
  <version>0.1.0</version>
  <description>ROS-free core of sensplan: robot descriptions, payload, dynamics, the control law, Bezier trajectories, closed loop and sensitivities, tubes.</description>
  <maintainer email="maintainers@sensplan.dev">sensplan maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-jsonschema</exec_depend>
  <!-- pin, casadi, example-robot-data, threadpoolctl come from PyPI: see requirements.in.
       No ROS package: nothing here imports rclpy or a message package. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
