#!/usr/bin/env bash
# Builds the libFuzzer targets (fuzz_targets/*.rs) on the stable toolchain: the same
# sanitizer-coverage instrumentation `cargo fuzz build` passes (inline 8-bit counters, PC
# table, compare tracing → real coverage-guided fuzzing), plus AddressSanitizer by default.
# ASan matters here less for our own code (no `unsafe`) than for libFuzzer's malloc hooks:
# without a sanitizer runtime `-malloc_limit_mb` does nothing, and a corrupt length field
# turning into a multi-GB allocation would go unnoticed. `-Z` flags need RUSTC_BOOTSTRAP=1 on
# stable (what cargo-fuzz does on nightly, without the nightly).
#   FUZZ_SANITIZER=none fuzz/build.sh     # coverage only (≈2× faster executions)
# With cargo-fuzz + nightly, `cargo fuzz build` / `cargo fuzz run <target>` work as usual.
# Binaries: fuzz/target/x86_64-unknown-linux-gnu/release/<target>; see fuzz/run.sh.
set -euo pipefail
cd "$(dirname "$0")"
flags="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
 -Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
 -Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Cdebug-assertions -Coverflow-checks"
case "${FUZZ_SANITIZER:-address}" in
address)
    export RUSTC_BOOTSTRAP=1
    flags="$flags -Zsanitizer=address"
    ;;
none) ;;
*)
    echo "FUZZ_SANITIZER must be address or none" >&2
    exit 2
    ;;
esac
export RUSTFLAGS="$flags"
# --target keeps RUSTFLAGS off build scripts and proc macros (as cargo-fuzz does).
exec cargo build --release --target x86_64-unknown-linux-gnu "$@"
