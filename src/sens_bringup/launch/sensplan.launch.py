"""The sensplan stack on a full ROS 2 install; `sens-bringup` does the same without launch.

    ros2 launch sens_bringup sensplan.launch.py [robot:=panda|fr3] [plant:=sim|real|fake]
        [mode:=lockstep|realtime] [robot_ip:=IP] [enable_torque_control:=true]
        [params_file:=FILE]

Starts sim_node (plant:=sim) or franka_bridge_node (plant:=real, the arm's backend: panda_py
for a Panda, fr3 for an FR3; plant:=fake, its simulated backend), controller_node and
planner_node, all with the same parameter file (default: this package's
config/sensplan.yaml) and robot:= the arm. As with sens-bringup, `robot:=sim|real|fake` is the
older spelling of plant:= for the Panda, `robot_ip` and
`enable_torque_control` override the file only when given, and `mode` applies to the sim (the
bridge runs in real time). In realtime sim mode call /panda_sim/reset once the controller runs
(the arm falls until then); sens-bringup does that itself.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from sens_bringup.bringup import bridge_backend
from sens_core.robot import DEFAULT_ROBOT, robot_names

PLANTS = ["sim", "real", "fake"]


def arm_and_plant(context) -> tuple[str, str]:
    robot = LaunchConfiguration("robot").perform(context)
    plant = LaunchConfiguration("plant").perform(context)
    return (DEFAULT_ROBOT, robot) if robot in PLANTS else (robot, plant)


def nodes(context):
    """The robot node (sim_node or franka_bridge_node, with the overrides the launch arguments
    ask for), controller_node and planner_node, each with robot:= the arm."""
    robot, plant = arm_and_plant(context)
    params = LaunchConfiguration("params_file").perform(context)
    common = {"robot": robot}
    stack = [
        Node(
            package="sens_controller",
            executable="controller_node",
            name="sens_controller",
            parameters=[params, common],
            output="screen",
        ),
        Node(
            package="sens_planner",
            executable="planner_node",
            name="sens_planner",
            parameters=[params, common],
            output="screen",
        ),
    ]
    if plant == "sim":
        mode = LaunchConfiguration("mode").perform(context)
        return [
            Node(
                package="panda_sim",
                executable="sim_node",
                name="panda_sim",
                parameters=[params, {**common, "mode": mode}],
                output="screen",
            ),
            *stack,
        ]
    overrides = {**common, "backend": bridge_backend(plant, robot)}
    robot_ip = LaunchConfiguration("robot_ip").perform(context)
    if robot_ip:
        overrides["robot_ip"] = robot_ip
    if LaunchConfiguration("enable_torque_control").perform(context).lower() == "true":
        overrides["enable_torque_control"] = True
    return [
        Node(
            package="sens_bridge",
            executable="franka_bridge_node",
            name="franka_bridge",
            parameters=[params, overrides],
            output="screen",
        ),
        *stack,
    ]


def generate_launch_description():
    shipped = PathJoinSubstitution([FindPackageShare("sens_bringup"), "config", "sensplan.yaml"])
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "robot", default_value=DEFAULT_ROBOT, choices=[*robot_names(), *PLANTS]
            ),
            DeclareLaunchArgument("plant", default_value="sim", choices=PLANTS),
            DeclareLaunchArgument(
                "mode", default_value="lockstep", choices=["lockstep", "realtime"]
            ),
            DeclareLaunchArgument("robot_ip", default_value="", description="with plant:=real"),
            DeclareLaunchArgument("enable_torque_control", default_value="false"),
            DeclareLaunchArgument("params_file", default_value=shipped),
            OpaqueFunction(function=nodes),
        ]
    )
