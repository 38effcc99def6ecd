#!/usr/bin/env bash
# Coverage-guided libFuzzer runs of the targets built by fuzz/build.sh, one after the other
# (one job: the runs are meant to share a small machine), then corpus minimisation.
#
#   fuzz/build.sh && fuzz/run.sh [target ...]        # default: every target
#   RUNS=1000000   executions per target (libFuzzer -runs; 0 = until FUZZ_SECS)
#   FUZZ_SECS=0    wall-clock cap per target (libFuzzer -max_total_time; 0 = none)
#   MERGE=1        afterwards minimise the seeds (-merge=1) into fuzz/corpus/<target>
#
# New inputs go to fuzz/work/<target> (not committed), crashes to fuzz/artifacts/<target>/,
# logs to fuzz/logs/<target>.log, and a summary of the run to fuzz/summary/<target>.txt
# (committed: executions, exec/s, edges, crashes, corpus, duration, date, machine; the
# README's fuzzing table is checked against these files by tests/fuzz_regressions.rs). A crash input, once fixed, is kept in
# fuzz/regressions/<target>/ (replayed by tests/fuzz_regressions.rs on every cargo test).
# Memory: -rss_limit_mb=2048 and -malloc_limit_mb=2048 (effective with the ASan build: a
# single allocation of 2 GB or more is reported as a crash with its stack).
set -euo pipefail
cd "$(dirname "$0")"
bin=target/x86_64-unknown-linux-gnu/release
all=(image_decode cdr_messages bag_file ros_args params_yaml pipeline_frames)
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=("${all[@]}")
RUNS=${RUNS:-1000000}
FUZZ_SECS=${FUZZ_SECS:-0}
MERGE=${MERGE:-1}
max_len() {
    case $1 in
    bag_file) echo 40000 ;;        # the sqlite3 seed is 28 KiB (7 pages)
    image_decode | pipeline_frames) echo 8192 ;;
    cdr_messages) echo 4096 ;;
    *) echo 1024 ;;                # ros_args, params_yaml
    esac
}
# bag_file writes each input to a temporary file: keep that in memory.
[ -d /dev/shm ] && export TMPDIR=${TMPDIR:-/dev/shm}
# ASan: Rust's std is not instrumented; leak checking at exit is noise for a fuzz run.
export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=0:allocator_may_return_null=0}
mkdir -p logs summary
machine() {
    local model flags
    model=$(grep -m1 -E '^(model name|Model)' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')
    flags=$(grep -m1 -E '^(flags|Features)' /proc/cpuinfo | tr ' ' '\n' | grep -xE 'avx2|fma|avx512f|asimd' | tr '\n' ' ')
    echo "$(nproc)-vCPU ${model:-$(uname -m)}; ${flags% }"
}
lf_stat() { grep -m1 "stat::$1:" "logs/$2.log" | awk '{print $2}'; }
# Crash, OOM, timeout and leak inputs libFuzzer wrote for target $1 (this run's are the new ones).
artifacts() { find "artifacts/$1" -type f \( -name 'crash-*' -o -name 'oom-*' -o -name 'timeout-*' -o -name 'leak-*' \) | wc -l; }
write_summary() {
    local t=$1 edges crashes
    edges=$(grep -E '^#[0-9]+[[:space:]]+(DONE|INITED)' "logs/$t.log" | tail -1 | sed -E 's/.* cov: ([0-9]+).*/\1/')
    crashes=$(($(artifacts "$t") - artifacts_before))
    {
        echo "target: $t"
        echo "date: $(date -u +%Y-%m-%d)"
        echo "machine: $(machine)"
        echo "sanitizer: ${FUZZ_SANITIZER:-address}"
        echo "requested: runs=$RUNS max_total_time=${FUZZ_SECS}s"
        echo "executions: $(lf_stat number_of_executed_units "$t")"
        echo "exec_per_s: $(lf_stat average_exec_per_sec "$t")"
        echo "edges: ${edges:-?}"
        echo "peak_rss_mb: $(lf_stat peak_rss_mb "$t")"
        echo "crashes: $crashes"
        echo "corpus_files: $(find "corpus/$t" -type f | wc -l)"
        echo "corpus_bytes: $(du -sb --apparent-size "corpus/$t" | cut -f1)"
        echo "duration_s: $duration"
    } >"summary/$t.txt"
    cat "summary/$t.txt"
}
for t in "${targets[@]}"; do
    [ -x "$bin/$t" ] || { echo "$bin/$t missing: run fuzz/build.sh" >&2; exit 2; }
    mkdir -p "work/$t" "artifacts/$t"
    echo "== $t: $RUNS runs (cap ${FUZZ_SECS}s), seeds corpus/$t"
    status=0
    artifacts_before=$(artifacts "$t")
    started=$(date +%s)
    nice -n 10 "$bin/$t" -runs="$RUNS" -max_total_time="$FUZZ_SECS" -max_len="$(max_len "$t")" \
        -rss_limit_mb=2048 -malloc_limit_mb=2048 -timeout=20 -print_final_stats=1 \
        -artifact_prefix="artifacts/$t/" "work/$t" "corpus/$t" >"logs/$t.log" 2>&1 || status=$?
    grep -E "^#[0-9]+[[:space:]]+(INITED|DONE)|^Done|stat::(number_of_executed_units|average_exec_per_sec|peak_rss_mb)|ERROR|SUMMARY|Test unit written" "logs/$t.log" || true
    duration=$(($(date +%s) - started))
    if [ "$status" -ne 0 ]; then
        write_summary "$t"
        echo "$t: libFuzzer exit $status (see logs/$t.log, artifacts/$t/)" >&2
        exit "$status"
    fi
    if [ "$MERGE" = 1 ]; then
        # The named seeds (written by `write_seeds`) stay; libFuzzer adds, under SHA-1 names,
        # only the inputs that reach coverage they do not.
        rm -rf "corpus.min/$t" && mkdir -p "corpus.min/$t"
        find "corpus/$t" -type f ! -regex '.*/[0-9a-f]\{40\}' -exec cp {} "corpus.min/$t/" \;
        nice -n 10 "$bin/$t" -merge=1 -max_len="$(max_len "$t")" -rss_limit_mb=2048 -timeout=20 \
            "corpus.min/$t" "corpus/$t" "work/$t" >"logs/$t.merge.log" 2>&1
        rm -rf "corpus/$t" && mv "corpus.min/$t" "corpus/$t" && rmdir corpus.min 2>/dev/null || true
        echo "$t: minimised corpus: $(ls "corpus/$t" | wc -l) files, $(du -sh --apparent-size "corpus/$t" | cut -f1)"
    fi
    write_summary "$t"
done
