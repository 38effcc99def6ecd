#!/usr/bin/env bash
# Regenerates config/flow_docking.yaml and the README's parameter table from src/params.rs
# (tests/params_docs.rs fails when either drifts).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${FLOW_DOCKING_BIN:-}" ]; then
  # The table comes from the binary: build it from the sources first (a stale binary once
  # regenerated a table without the parameters a merge had just added).
  cargo build --release --quiet --bin flow_docking
fi
bin=${FLOW_DOCKING_BIN:-target/release/flow_docking}
"$bin" params > config/flow_docking.yaml
table=$("$bin" params --markdown)
python3 - "$table" <<'PY'
import sys
t = sys.argv[1].strip()
s = open("README.md").read()
a = s.index("<!-- params:begin -->") + len("<!-- params:begin -->")
b = s.index("<!-- params:end -->")
open("README.md", "w").write(s[:a] + "\n" + t + "\n" + s[b:])
PY
