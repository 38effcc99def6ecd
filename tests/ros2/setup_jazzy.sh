#!/usr/bin/env bash
# Installs ROS 2 Jazzy for Python (rclpy + Fast DDS + message packages, PyPI wheels; no apt ROS)
# into tests/.venv-ros2, builds our interface package msgs/ (flow_docking_msgs) with colcon into
# tests/.ros2_ws and writes tests/.venv-ros2/env.sh for tests to source:
#
#   bash tests/ros2/setup_jazzy.sh && . tests/.venv-ros2/env.sh
#   python -c 'import rclpy; from flow_docking_msgs.msg import DockingStatus'
#
# Idempotent and quiet on success; a warm re-run (nothing changed) only compares stamps. The venv
# is rebuilt when tests/ros2/requirements.txt changes, the workspace when msgs/ or this script
# changes. --force rebuilds both. On failure it prints the step, the log's tail and exits 1.
# Environment: PYTHON (default python3; 3.10-3.13, with its C headers), FLOW_DOCKING_ROS2_VENV,
# FLOW_DOCKING_ROS2_WS (default tests/.venv-ros2, tests/.ros2_ws).
# See tests/ros2/README.md. This script never starts DDS (imports only).
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
VENV="${FLOW_DOCKING_ROS2_VENV:-$ROOT/tests/.venv-ros2}"
WS="${FLOW_DOCKING_ROS2_WS:-$ROOT/tests/.ros2_ws}"
PYTHON="${PYTHON:-python3}"
REQ="$HERE/requirements.txt"
MSGS="$ROOT/msgs"
FORCE=0
case "${1:-}" in
  --force) FORCE=1 ;;
  "") ;;
  *) echo "usage: $0 [--force]" >&2; exit 2 ;;
esac

mkdir -p "$WS"
exec 9>"$WS/.setup.lock"
flock 9

hash_of() { cat "$@" | sha256sum | cut -d' ' -f1; }
VENV_HASH="$(hash_of "$REQ")"
WS_HASH="$( { echo "$VENV_HASH"; cat "$HERE/setup_jazzy.sh";
              cd "$MSGS" && find . -type f ! -name '*~' -print0 | LC_ALL=C sort -z | xargs -0 sha256sum; } | sha256sum | cut -d' ' -f1)"

if [ "$FORCE" = 0 ] && [ -f "$VENV/env.sh" ] && [ -x "$VENV/bin/python" ] \
   && [ "$(cat "$VENV/.stamp-venv" 2>/dev/null)" = "$VENV_HASH" ] \
   && [ "$(cat "$WS/.stamp-ws" 2>/dev/null)" = "$WS_HASH" ]; then
  exit 0
fi

LOG="$WS/setup.log"
: >"$LOG"
STEP="start"
fail() {
  echo "tests/ros2/setup_jazzy.sh: FAILED at step: $STEP (full log: $LOG)" >&2
  tail -n 60 "$LOG" >&2 || true
  exit 1
}
trap fail ERR
step() { STEP="$1"; echo "=== $(date +%T.%3N) $1" >>"$LOG"; }

# ---------------------------------------------------------------- 1. the venv (pinned wheels)
if [ "$FORCE" = 1 ] || [ ! -x "$VENV/bin/python" ] || [ "$(cat "$VENV/.stamp-venv" 2>/dev/null)" != "$VENV_HASH" ]; then
  step "check the build tools"
  for t in "$PYTHON" cc c++ make; do
    command -v "$t" >>"$LOG" 2>&1 || { echo "missing tool: $t" >>"$LOG"; false; }
  done
  "$PYTHON" - >>"$LOG" 2>&1 <<'PY'
import os, sys, sysconfig
v = sys.version_info
assert (3, 10) <= v[:2] <= (3, 13), f"Python {v.major}.{v.minor}: the Jazzy wheels exist for 3.10-3.13 only"
h = os.path.join(sysconfig.get_paths()["include"], "Python.h")
assert os.path.exists(h), f"{h} missing: install the Python headers (python3-dev) or set PYTHON"
print("python", sys.version.split()[0], sys.executable)
PY
  step "create the venv $VENV"
  rm -f "$WS/.stamp-ws"
  if [ -e "$VENV" ]; then
    [ -f "$VENV/pyvenv.cfg" ] || { echo "$VENV exists and is no venv: not removing it" >>"$LOG"; false; }
    rm -rf "$VENV"
  fi
  "$PYTHON" -m venv "$VENV" >>"$LOG" 2>&1
  step "pip install -r tests/ros2/requirements.txt"
  "$VENV/bin/pip" install --no-deps --no-input --disable-pip-version-check --progress-bar off \
    -r "$REQ" >>"$LOG" 2>&1
  step "pip check"
  "$VENV/bin/pip" check --disable-pip-version-check >>"$LOG" 2>&1
  echo "$VENV_HASH" >"$VENV/.stamp-venv"
fi

# ---------------------------------------------------------------- 2. fix the wheels' CMake exports
# Each message wheel's share/<pkg>/cmake/export_<pkg>__rosidl_generator_pyExport.cmake names the
# wheel builder's Python and numpy include dirs (/opt/python/cp3XX-cp3XX/...), which do not exist
# here: CMake refuses to generate ("includes non-existent path"). Point them at this venv's.
step "rewrite the rosidl_generator_py CMake exports"
"$VENV/bin/python" - "$VENV" >>"$LOG" 2>&1 <<'PY'
import glob, os, re, sys, sysconfig
import numpy
venv = sys.argv[1]
pyinc, npinc = sysconfig.get_paths()["include"], numpy.get_include()
changed, missing = 0, []
for f in sorted(glob.glob(os.path.join(venv, "share", "*", "cmake", "*__rosidl_generator_pyExport.cmake"))):
    with open(f) as fh:
        text = fh.read()
    def fix(m):
        items = []
        for it in m.group(2).split(";"):
            if re.search(r"/include/python3\.\d+$", it):
                it = pyinc
            elif re.search(r"/numpy/(_core|core)/include$", it):
                it = npinc
            elif it and "${" not in it and not os.path.exists(it):
                missing.append((f, it))
            items.append(it)
        return m.group(1) + ";".join(items) + m.group(3)
    new = re.sub(r'(INTERFACE_INCLUDE_DIRECTORIES ")([^"]*)(")', fix, text)
    if new != text:
        with open(f, "w") as fh:
            fh.write(new)
        changed += 1
print(f"rewrote {changed} exports to {pyinc} and {npinc}")
assert not missing, f"still non-existent include dirs: {missing}"
PY

# ---------------------------------------------------------------- 3. colcon build msgs/
PYV="$("$VENV/bin/python" -c 'import sys; print(f"python{sys.version_info.major}.{sys.version_info.minor}")')"
SITE="$VENV/lib/$PYV/site-packages"
ROS_LIBS="$(find "$SITE" -maxdepth 1 -type d -name 'ros_*.libs' | LC_ALL=C sort | tr '\n' ':')"
ROS_LIBS="${ROS_LIBS%:}"

step "colcon build msgs/ (flow_docking_msgs)"
rm -f "$WS/.stamp-ws"
rm -rf "$WS/build" "$WS/install" "$WS/log"
(
  # The ros-wheels-bootstrapper .pth re-executes every Python of the venv with LD_LIBRARY_PATH
  # set unless _ROS_WHEELS_BOOTSTRAP_COMPLETE is set; we set the path ourselves.
  export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
  export PATH="$VENV/bin:$PATH"
  export LD_LIBRARY_PATH="$VENV/lib:$ROS_LIBS${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
  export AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV"
  export COLCON_HOME="$WS/colcon_home"
  unset PYTHONPATH COLCON_PREFIX_PATH
  cd "$WS"
  colcon --log-base "$WS/log" build --merge-install --base-paths "$MSGS" \
    --build-base "$WS/build" --install-base "$WS/install" \
    --event-handlers console_direct+ \
    --cmake-args -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release \
      "-DPython3_EXECUTABLE=$VENV/bin/python3"
) >>"$LOG" 2>&1

# ---------------------------------------------------------------- 4. env.sh
step "write $VENV/env.sh"
cat >"$VENV/env.sh" <<EOF
# Generated by tests/ros2/setup_jazzy.sh; source it: . tests/.venv-ros2/env.sh
# ROS 2 Jazzy (rclpy, Fast DDS) from $VENV and our flow_docking_msgs from $WS/install.
# Run anything that starts DDS only inside a private network namespace (tests/ros2/README.md).
if [ "\${FLOW_DOCKING_ROS2_ENV:-}" != "$VENV/env.sh" ]; then
  export FLOW_DOCKING_ROS2_ENV="$VENV/env.sh"
  export FLOW_DOCKING_ROS2_PYTHON="$VENV/bin/python"
  export PATH="$VENV/bin:\$PATH"
  export PYTHONPATH="$WS/install/lib/$PYV/site-packages\${PYTHONPATH:+:\$PYTHONPATH}"
  export LD_LIBRARY_PATH="$WS/install/lib:$VENV/lib:$ROS_LIBS\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
  export AMENT_PREFIX_PATH="$WS/install:$VENV\${AMENT_PREFIX_PATH:+:\$AMENT_PREFIX_PATH}"
  export CMAKE_PREFIX_PATH="$WS/install:$VENV\${CMAKE_PREFIX_PATH:+:\$CMAKE_PREFIX_PATH}"
  export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
  export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
  export ROS_VERSION=2 ROS_PYTHON_VERSION=3 ROS_DISTRO=jazzy
  export ROS_LOG_DIR="\${ROS_LOG_DIR:-$WS/ros_log}"
fi
EOF

step "check the imports"
# shellcheck disable=SC1091
( . "$VENV/env.sh"
  python -c '
import rclpy, rclpy.action
from std_msgs.msg import String
from std_srvs.srv import Trigger
from flow_docking_msgs.msg import DockingStatus
from flow_docking_msgs.action import Dock
for t in (String, Trigger, DockingStatus, Dock):
    t.__class__.__import_type_support__()  # loads the C type support libraries, no DDS
assert Dock.Result.STALE_INPUT == 902
print("imports ok")'
) >>"$LOG" 2>&1

echo "$WS_HASH" >"$WS/.stamp-ws"
step "done"
trap - ERR
