"""The sensplan stack on a full ROS 2 install; `sens-bringup` does the same without launch.

    ros2 launch sens_planner sensplan.launch.py [robot:=sim|real|fake] [mode:=lockstep|realtime]
        [robot_ip:=IP] [enable_torque_control:=true] [params_file:=FILE]

Starts sim_node (robot:=sim) or franka_bridge_node (robot:=real, backend panda_py; robot:=fake,
its simulated backend), controller_node and planner_node, all with the same parameter file
(default: this package's config/sensplan.yaml). As with sens-bringup, `robot_ip` and
`enable_torque_control` override the file only when given, and `mode` applies to the sim (the
bridge runs in real time). In realtime sim mode call /panda_sim/reset once the controller runs
(the arm falls until then); sens-bringup does that itself.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

BRIDGE_BACKEND = {"real": "panda_py", "fake": "fake"}


def robot_node(context):
    """sim_node or franka_bridge_node, with the overrides the launch arguments ask for."""
    robot = LaunchConfiguration("robot").perform(context)
    params = LaunchConfiguration("params_file").perform(context)
    if robot == "sim":
        mode = LaunchConfiguration("mode").perform(context)
        return [
            Node(
                package="panda_sim",
                executable="sim_node",
                name="panda_sim",
                parameters=[params, {"mode": mode}],
                output="screen",
            )
        ]
    overrides = {"backend": BRIDGE_BACKEND[robot]}
    robot_ip = LaunchConfiguration("robot_ip").perform(context)
    if robot_ip:
        overrides["robot_ip"] = robot_ip
    if LaunchConfiguration("enable_torque_control").perform(context).lower() == "true":
        overrides["enable_torque_control"] = True
    return [
        Node(
            package="panda_sim",
            executable="franka_bridge_node",
            name="franka_bridge",
            parameters=[params, overrides],
            output="screen",
        )
    ]


def generate_launch_description():
    params = LaunchConfiguration("params_file")
    shipped = PathJoinSubstitution([FindPackageShare("sens_planner"), "config", "sensplan.yaml"])
    return LaunchDescription(
        [
            DeclareLaunchArgument("robot", default_value="sim", choices=["sim", "real", "fake"]),
            DeclareLaunchArgument(
                "mode", default_value="lockstep", choices=["lockstep", "realtime"]
            ),
            DeclareLaunchArgument("robot_ip", default_value="", description="with robot:=real"),
            DeclareLaunchArgument("enable_torque_control", default_value="false"),
            DeclareLaunchArgument("params_file", default_value=shipped),
            OpaqueFunction(function=robot_node),
            Node(
                package="sens_controller",
                executable="controller_node",
                name="sens_controller",
                parameters=[params],
                output="screen",
            ),
            Node(
                package="sens_planner",
                executable="planner_node",
                name="sens_planner",
                parameters=[params],
                output="screen",
            ),
        ]
    )
