#!/usr/bin/env bash
# Builds the fuzz targets with libFuzzer on a stable toolchain: the same sanitizer-coverage
# instrumentation `cargo fuzz build` passes (no -Z flags needed; no ASan: the crate has no
# unsafe code of its own). With cargo-fuzz + nightly, `cargo fuzz run <target>` works as usual.
set -euo pipefail
cd "$(dirname "$0")"
export RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
 -Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
 -Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Cdebug-assertions -Coverflow-checks"
# --target keeps RUSTFLAGS off build scripts and proc macros (as cargo-fuzz does).
exec cargo build --release --target x86_64-unknown-linux-gnu "$@"
