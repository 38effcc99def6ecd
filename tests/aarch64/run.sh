#!/usr/bin/env bash
# The aarch64 (Jetson, Raspberry Pi) correctness run: cross-builds the library and the tests
# below for aarch64-unknown-linux-gnu with Debian's cross gcc and runs them under Debian's
# qemu-user, emulating a Cortex-A72 (Raspberry Pi 4) by default (QEMU_CPU=max etc. to change).
#
# Correctness only: timings under emulation mean nothing, and none are reported (a test that
# asserts a time would be meaningless here; none below does). Not part of tests/run.sh: a cold
# cross build plus the emulated run takes far longer than the CI budget leaves.
#
# Runs: the library unit tests of vision::, estimator::, control::, pipeline::, camera::,
# bench:: (the NEON kernel's own tests among them) and the integration tests that check flow
# and τ (see BINS). Left out: the DDS, ROS 2, bag and Python-peer tests and the ros::/bag::
# unit tests (network peers, a venv of x86 wheels, no SIMD code), and the long simulations
# (closed_loop, sweep, render, field_rendered: minutes natively, far longer emulated).
#
# Prints, and writes to tests/aarch64/summary.txt, per binary the passed/failed/ignored counts
# and the kernel tests that were skipped ("SKIPPED: <kernel> not available on this CPU": the
# x86 kernels, on aarch64). Exits non-zero if anything failed or did not run.
#
# Usage: bash tests/aarch64/run.sh [--no-summary]   (CARGO_TARGET_DIR is honoured)
set -euo pipefail
cd "$(dirname "$0")/../.."
ROOT="$(pwd)"
TARGET=aarch64-unknown-linux-gnu
SYSROOT=/usr/aarch64-linux-gnu
QEMU_CPU="${QEMU_CPU:-cortex-a72}"
WRITE_SUMMARY=1
[ "${1:-}" = "--no-summary" ] && WRITE_SUMMARY=0

# 1. Debian's cross toolchain and qemu-user, if missing.
need=()
command -v aarch64-linux-gnu-gcc >/dev/null || need+=(gcc-aarch64-linux-gnu)
[ -e "$SYSROOT/lib/libc.so" ] || need+=(libc6-dev-arm64-cross)
command -v qemu-aarch64 >/dev/null || need+=(qemu-user)
if [ ${#need[@]} -gt 0 ]; then
  echo "aarch64: installing ${need[*]}" >&2
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}"
fi
if ! rustup target list --installed 2>/dev/null | grep -qx "$TARGET"; then
  echo "aarch64: adding the Rust target $TARGET" >&2
  rustup target add "$TARGET"
fi

# 2. Cross build (the bundled C code, sqlite and zstd, with the cross gcc) and the runner. Set
#    here, not in a .cargo/config, so that x86 builds are untouched.
export CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc
export AR_aarch64_unknown_linux_gnu=aarch64-linux-gnu-ar
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -cpu $QEMU_CPU -L $SYSROOT"
# kernel_choice's symbol check reads the aarch64 binary with the cross nm; invariants runs the
# aarch64 binary through qemu too (an emulated process cannot exec an aarch64 binary itself
# without binfmt_misc, which this script does not register).
export NM=aarch64-linux-gnu-nm
export FLOW_DOCKING_EXE_RUNNER="$CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER"

# Integration tests that check the flow, the pyramid/decoder bits and τ.
BINS=(flow_lk kernel_choice decode estimator_exact field_exact invariants)
LIB_FILTERS=(vision:: estimator:: control:: pipeline:: camera:: bench::)

test_args=(--release --target "$TARGET" --lib)
for b in "${BINS[@]}"; do test_args+=(--test "$b"); done
cargo test "${test_args[@]}" --no-run

LOG_DIR="$(mktemp -d)"
trap 'rm -rf "$LOG_DIR"' EXIT
total_pass=0 total_fail=0 total_ign=0 total_skip=0 broken=0
rows=()
run_one() { # name, cargo selector args..., -- test args...
  local name="$1"
  shift
  local log="$LOG_DIR/$name.log" rc=0
  echo "== aarch64 (qemu $QEMU_CPU): $name" >&2
  cargo test --release --offline --target "$TARGET" "$@" >"$log" 2>&1 || rc=$?
  # libtest's closing line: "test result: ok. 12 passed; 0 failed; 1 ignored; ..."
  local res pass fail ign skip
  res="$(grep -E '^test result:' "$log" | tail -1 || true)"
  pass="$(sed -nE 's/.* ([0-9]+) passed;.*/\1/p' <<<"$res")"
  fail="$(sed -nE 's/.* ([0-9]+) failed;.*/\1/p' <<<"$res")"
  ign="$(sed -nE 's/.* ([0-9]+) ignored;.*/\1/p' <<<"$res")"
  skip="$(grep -c 'SKIPPED' "$log" || true)"
  if [ -z "$res" ] || [ "$rc" -ne 0 ]; then
    broken=1
    echo "---- $name: exit $rc; last lines:" >&2
    tail -40 "$log" >&2
  fi
  pass=${pass:-0} fail=${fail:-0} ign=${ign:-0}
  total_pass=$((total_pass + pass)) total_fail=$((total_fail + fail))
  total_ign=$((total_ign + ign)) total_skip=$((total_skip + skip))
  local what
  # "avx2 5x, avx512 3x" (kernels not on this CPU), then any other skip as printed.
  what="$( { grep -oE 'SKIPPED: [^ ]+ not available on this CPU' "$log" | awk '{print $2}' |
    sort | uniq -c | awk '{print $2 " " $1 "x"}'
    grep 'SKIPPED' "$log" | grep -v 'not available on this CPU' | sed -E 's/^.*SKIPPED:? *//'; } |
    paste -sd ',' - | sed 's/,/, /g' || true)"
  rows+=("$(printf '%-16s %4s passed %3s failed %3s ignored, %2s kernel checks skipped%s' "$name" "$pass" "$fail" "$ign" "$skip" "${what:+: $what}")")
  # What the kernel tests printed (the calibration's emulated times cut out).
  grep -E '^(neon|avx2|avx512|calibrated|every_kernel)[^:]*:' "$log" | sort -u |
    sed -E "s/ \((calibrated|requested|forced)[:)].*$/ (emulated calibration times omitted)/; s/^/  $name: /" >>"$LOG_DIR/notes" || true
}

run_one lib --lib -- --nocapture "${LIB_FILTERS[@]}"
for b in "${BINS[@]}"; do
  run_one "$b" --test "$b" -- --nocapture
done

summary="$(
  echo "flow_docking on aarch64-unknown-linux-gnu under qemu-user: correctness only (emulated timings are not reported)"
  echo "date:    $(date -u +%Y-%m-%dT%H:%MZ)"
  echo "commit:  $(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null || echo unknown)$(git -C "$ROOT" diff --quiet HEAD 2>/dev/null || echo ' (with uncommitted changes)')"
  echo "rustc:   $(rustc --version)"
  echo "cc:      $(aarch64-linux-gnu-gcc --version | head -1)"
  echo "qemu:    $(qemu-aarch64 --version | head -1), -cpu $QEMU_CPU"
  echo "host:    $(uname -m), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')"
  echo "lib filters: ${LIB_FILTERS[*]}"
  echo
  printf '%s\n' "${rows[@]}"
  echo
  if [ -s "$LOG_DIR/notes" ]; then
    echo "kernel notes (printed by the tests):"
    cat "$LOG_DIR/notes"
    echo
  fi
  echo "(passed/failed/ignored: test functions; skipped: the kernel checks inside them that did not"
  echo " run because the CPU lacks the kernel, each printed as SKIPPED by the test)"
  echo "aarch64: $total_pass passed, $total_fail failed, $total_skip skipped"
)"
echo "$summary"
if [ "$broken" -ne 0 ] || [ "$total_fail" -ne 0 ]; then
  echo "aarch64: FAILED (see above)" >&2
  exit 1
fi
if [ "$WRITE_SUMMARY" = 1 ]; then
  echo "$summary" >"$ROOT/tests/aarch64/summary.txt"
  echo "wrote tests/aarch64/summary.txt" >&2
fi
