"""Launch the flow_docking node from its ament package (launch_scripts/ament/flow_docking).

    ros2 launch flow_docking dock.launch.py namespace:=robot1 \
        image:=/front/image_raw camera_info:=/front/camera_info \
        cmd_vel:=/diff_drive_controller/cmd_vel params_file:=/path/to/my_params.yaml
    ros2 service call /robot1/flow_docking/start std_srvs/srv/Trigger

Every node parameter comes from `params_file` (default: the installed
share/flow_docking/config/flow_docking.yaml; copy it and edit it, e.g. enable_stamped_cmd_vel,
autostart, use_odometry); this file passes no `-p` overrides, so the file is what the node runs
with. Only `use_sim_time` (a launch argument, not in that file) is passed, as a second parameter
file after params_file, so it wins if the file sets it too.

launch_ros runs
    lib/flow_docking/flow_docking run --ros-args [--log-level L] --ros-args -r __node:=NAME
        [-r __ns:=/NS] --params-file PARAMS --params-file <use_sim_time> -r FROM:=TO ...
(measured with launch/launch_ros 0.26.x of Jazzy, see tests/ros2/README.md).
(`arguments` come first, so the binary's `run` subcommand precedes every --ros-args section).
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

# The node's own (unremapped) names of the topics it subscribes and publishes, and the launch
# argument each is remapped to; the defaults are the same names, relative, so that they follow
# the namespace. Each gets two rules, `name:=X` and `/name:=X`: the first matches the node's
# relative names (src/ros/node.rs `topics`), the second an older node that declared them
# absolute. rcl applies the first rule that matches; both have the same target.
REMAPS = [
    ("image", "camera/image_raw", "sensor_msgs/Image in (the node subscribes <image>/compressed with use_compressed)"),
    ("camera_info", "camera/camera_info", "sensor_msgs/CameraInfo in"),
    ("cmd_vel", "cmd_vel", "geometry_msgs/Twist (or TwistStamped) out, to the base"),
    ("odom", "odom", "nav_msgs/Odometry in (with use_odometry)"),
]


def generate_launch_description():
    default_params = PathJoinSubstitution([FindPackageShare("flow_docking"), "config", "flow_docking.yaml"])
    args = [
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the node ('' = root)"),
        DeclareLaunchArgument("node_name", default_value="flow_docking", description="name of the node"),
        DeclareLaunchArgument(
            "params_file", default_value=default_params, description="ROS 2 parameters file of the node"
        ),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="take time from /clock"),
        DeclareLaunchArgument(
            "log_level", default_value="info", description="debug, info, warn, error or fatal"
        ),
    ] + [DeclareLaunchArgument(arg, default_value=name, description=what) for arg, name, what in REMAPS]

    node = Node(
        package="flow_docking",
        executable="flow_docking",
        name=LaunchConfiguration("node_name"),
        namespace=LaunchConfiguration("namespace"),
        arguments=["run"],
        ros_arguments=["--log-level", LaunchConfiguration("log_level")],
        parameters=[LaunchConfiguration("params_file"), {"use_sim_time": LaunchConfiguration("use_sim_time")}],
        remappings=[(f, LaunchConfiguration(arg)) for arg, name, _ in REMAPS for f in (name, "/" + name)],
        output="screen",
        emulate_tty=True,
        # The node publishes zero velocity on SIGINT/SIGTERM before it exits; give it time.
        sigterm_timeout="5",
    )
    return LaunchDescription(args + [node])
