#!/usr/bin/env bash
# Dock a real robot: the node between the robot's camera and base driver.
#
#   launch_scripts/dock_real_robot.sh --image /front_camera/image_raw \
#       --camera-info /front_camera/camera_info --cmd-vel /diff_drive_controller/cmd_vel \
#       [--stamped] [--compressed] [--odom /odom] [--params my.yaml] [--namespace /robot1] \
#       [--autostart] [--domain N] [-- more --ros-args]
#
# Topics: subscribes IMAGE (sensor_msgs/Image; with --compressed IMAGE/compressed,
# sensor_msgs/CompressedImage) and CAMERA_INFO (sensor_msgs/CameraInfo), optionally ODOM
# (nav_msgs/Odometry); publishes CMD_VEL (geometry_msgs/Twist, or TwistStamped with --stamped,
# which Jazzy's diff_drive_controller expects). Start/stop with
#   ros2 service call /flow_docking/start std_srvs/srv/Trigger
#   ros2 service call /flow_docking/stop  std_srvs/srv/Trigger
set -euo pipefail
. "$(dirname "$0")/common.sh"
BIN="$(flow_docking_bin)"
args=(--ros-args)
while [ $# -gt 0 ]; do
  case "$1" in
    --image) args+=(-r "camera/image_raw:=$2"); shift 2 ;;
    --camera-info) args+=(-r "camera/camera_info:=$2"); shift 2 ;;
    --cmd-vel) args+=(-r "cmd_vel:=$2"); shift 2 ;;
    --odom) args+=(-r "odom:=$2" -p use_odometry:=true); shift 2 ;;
    --stamped) args+=(-p enable_stamped_cmd_vel:=true); shift ;;
    --compressed) args+=(-p use_compressed:=true); shift ;;
    --autostart) args+=(-p autostart:=true); shift ;;
    --params) args+=(--params-file "$2"); shift 2 ;;
    --namespace) args+=(-r "__ns:=$2"); shift 2 ;;
    --domain) export ROS_DOMAIN_ID="$2"; shift 2 ;;
    --) shift; args+=("$@"); break ;;
    -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
    *) echo "unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
exec "$BIN" run "${args[@]}"
