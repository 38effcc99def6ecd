"""ROS 2 launch file for the flow_docking node (a Rust binary, not an ament package).

    ros2 launch launch_scripts/flow_docking.launch.py image:=/front/image_raw \
        camera_info:=/front/camera_info cmd_vel:=/diff_drive_controller/cmd_vel stamped:=true

The binary is FLOW_DOCKING_BIN, else ../target/release/flow_docking, else flow_docking on PATH.
Topics: subscribes `image` (sensor_msgs/Image, or `image`/compressed with compressed:=true) and
`camera_info`; publishes `cmd_vel` (Twist, or TwistStamped with stamped:=true),
/<namespace>/flow_docking/{tau,status,debug_image}, /diagnostics; services
/<namespace>/flow_docking/{start,stop} (std_srvs/Trigger) and the parameter services.
"""
import os
import shutil

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.substitutions import LaunchConfiguration


def _binary():
    if os.environ.get("FLOW_DOCKING_BIN"):
        return os.environ["FLOW_DOCKING_BIN"]
    here = os.path.dirname(os.path.abspath(__file__))
    local = os.path.join(here, "..", "target", "release", "flow_docking")
    if os.path.exists(local):
        return os.path.normpath(local)
    found = shutil.which("flow_docking")
    if not found:
        raise RuntimeError("flow_docking binary not found: cargo build --release, or set FLOW_DOCKING_BIN")
    return found


def _node(context):
    c = lambda n: LaunchConfiguration(n).perform(context)  # noqa: E731
    ros_args = [
        "--ros-args",
        "-r", f"__ns:={c('namespace')}",
        "-r", f"camera/image_raw:={c('image')}",
        "-r", f"camera/camera_info:={c('camera_info')}",
        "-r", f"cmd_vel:={c('cmd_vel')}",
        "-p", f"enable_stamped_cmd_vel:={c('stamped')}",
        "-p", f"use_compressed:={c('compressed')}",
        "-p", f"autostart:={c('autostart')}",
        "-p", f"use_sim_time:={c('use_sim_time')}",
    ]
    if c("params_file"):
        ros_args += ["--params-file", c("params_file")]
    return [ExecuteProcess(cmd=[_binary(), "run"] + ros_args, output="screen", sigterm_timeout="5")]


def generate_launch_description():
    args = [
        ("namespace", "/", "namespace of the node"),
        ("image", "camera/image_raw", "sensor_msgs/Image topic (relative: under the namespace)"),
        ("camera_info", "camera/camera_info", "sensor_msgs/CameraInfo topic"),
        ("cmd_vel", "cmd_vel", "velocity command topic of the base"),
        ("stamped", "false", "publish TwistStamped (Jazzy diff_drive_controller)"),
        ("compressed", "false", "subscribe <image>/compressed"),
        ("autostart", "false", "dock at once instead of waiting for ~/start"),
        ("use_sim_time", "false", "use /clock"),
        ("params_file", "", "ROS 2 parameters file (e.g. config/flow_docking.yaml)"),
    ]
    return LaunchDescription(
        [DeclareLaunchArgument(n, default_value=d, description=h) for n, d, h in args] + [OpaqueFunction(function=_node)]
    )
