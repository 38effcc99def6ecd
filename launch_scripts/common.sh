# Shared by the launch scripts: find the flow_docking binary.
#   FLOW_DOCKING_BIN, else target/release/flow_docking of this repository, else PATH.
flow_docking_bin() {
  local here
  here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
  if [ -n "${FLOW_DOCKING_BIN:-}" ]; then
    echo "$FLOW_DOCKING_BIN"
  elif [ -x "$here/target/release/flow_docking" ]; then
    echo "$here/target/release/flow_docking"
  elif command -v flow_docking >/dev/null 2>&1; then
    command -v flow_docking
  else
    echo "flow_docking binary not found: run 'cargo build --release' or set FLOW_DOCKING_BIN" >&2
    return 1
  fi
}
