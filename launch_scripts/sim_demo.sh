#!/usr/bin/env bash
# The simulated demo: the node plus a simulated camera and base, separate DDS participants on
# loopback (private domain, localhost-only discovery). Same as `cargo run --release -- demo`.
#
#   launch_scripts/sim_demo.sh [--distance 2.0] [--stamped] [--domain N] [-- --ros-args -p divergence_ref:=0.5]
#
# Topics (inside the demo): /camera/image_raw + /camera/camera_info (sim → node),
# /cmd_vel (node → sim), /flow_docking/{tau,status}, /diagnostics.
set -euo pipefail
. "$(dirname "$0")/common.sh"
BIN="$(flow_docking_bin)"
exec "$BIN" demo "$@"
