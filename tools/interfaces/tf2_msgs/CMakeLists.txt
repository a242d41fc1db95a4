# tf2_msgs/msg/TFMessage only, as geometry2 defines it (no ros-jazzy-tf2-msgs wheel exists):
# what the recordings' /tf and /tf_static carry. A full ROS 2 install has the real package,
# so colcon never sees this one (COLCON_IGNORE in the folder above).
cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

# SENSPLAN_C_AND_PYTHON (tools/build_msgs.py, the venv's build): only what rclpy loads, the C
# typesupports and the Python bindings, not the C++ ones (half the build); colcon builds all.
option(SENSPLAN_C_AND_PYTHON "generate the C and Python interfaces only" OFF)
if(SENSPLAN_C_AND_PYTHON)
  list(FILTER AMENT_EXTENSIONS_rosidl_generate_idl_interfaces EXCLUDE REGEX "_cpp:")
endif()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)

ament_package()
