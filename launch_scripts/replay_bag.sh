#!/usr/bin/env bash
# Replay a recorded bag into the live node, as if the camera were live.
#
#   launch_scripts/replay_bag.sh BAG [--image TOPIC] [--camera-info TOPIC] [--stamped] \
#       [--compressed] [--domain N] [-- play options]
#
# `flow_docking play BAG` publishes the bag's image and camera_info topics with their recorded
# stamps (the bag helper's subcommand); the node (autostart) processes them and publishes
# /cmd_vel, ~/tau, ~/status — watch with `ros2 topic echo /flow_docking/status`. Nothing moves
# unless a base listens on /cmd_vel. Both run localhost-only on a private domain by default.
set -euo pipefail
. "$(dirname "$0")/common.sh"
BIN="$(flow_docking_bin)"
[ $# -ge 1 ] || { sed -n '2,12p' "$0"; exit 2; }
BAG="$1"; shift
node_args=(--ros-args -p autostart:=true)
play_args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --image) node_args+=(-r "camera/image_raw:=$2"); shift 2 ;;
    --camera-info) node_args+=(-r "camera/camera_info:=$2"); shift 2 ;;
    --stamped) node_args+=(-p enable_stamped_cmd_vel:=true); shift ;;
    --compressed) node_args+=(-p use_compressed:=true); shift ;;
    --domain) export ROS_DOMAIN_ID="$2"; shift 2 ;;
    --) shift; play_args+=("$@"); break ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
done
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-77}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
"$BIN" run "${node_args[@]}" &
NODE=$!
trap 'kill -TERM $NODE 2>/dev/null; wait $NODE 2>/dev/null' EXIT
sleep 1   # let discovery match before the first frames
"$BIN" play "$BAG" "${play_args[@]}"
sleep 1   # the last frames' outputs
