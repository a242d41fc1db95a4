cmake_minimum_required(VERSION 3.8)
project(sens_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

# SENSPLAN_C_AND_PYTHON (tools/build_msgs.py, the venv's build): only what rclpy loads, the C
# typesupports and the Python bindings, not the C++ ones (half the build); colcon builds all.
option(SENSPLAN_C_AND_PYTHON "generate the C and Python interfaces only" OFF)
if(SENSPLAN_C_AND_PYTHON)
  list(FILTER AMENT_EXTENSIONS_rosidl_generate_idl_interfaces EXCLUDE REGEX "_cpp:")
endif()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PayloadParameters.msg"
  "msg/BezierTrajectory.msg"
  "msg/Tube.msg"
  "msg/PlanProgress.msg"
  "srv/PlanTrajectory.srv"
  "srv/SetPayload.srv"
  "action/ExecuteTrajectory.action"
  "action/MoveJoints.action"
  DEPENDENCIES std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)

ament_package()
