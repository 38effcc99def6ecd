#!/usr/bin/env bash
# Speed as users get it: our whole pipeline (`flow_docking bench --sequence`) against OpenCV DIS
# ultrafast and OpenCV calcOpticalFlowPyrLK (our grid: step 5, window 15, 3 levels) over a
# rendered floor_wall sequence (90 frames) at 320x240, 640x480 and 1280x720, for `--kernel auto`
# and every SIMD tier this CPU has; one Markdown table on stdout (progress on stderr).
#
# Usage: benches/speed_table.sh
# Environment: BIN (default target/release/flow_docking), CORE (the one core everything runs on,
# default 1), ROUNDS (default 3), SIZES (default "320x240 640x480 1280x720"),
# SPEED_DIR (renders and per-run JSON; default $TMPDIR/flow_docking_speed_table, renders reused).
# Thread CPU medians per frame; each round runs compare_opencv.py --sequence once per
# configuration (every kernel the CPU has, auto, and auto at full resolution), so a row is the
# median over ROUNDS rounds interleaved with the other rows. "grid LK ms" is the pipeline's grid
# stage. Below the table: auto's choice against every forced kernel, paired round by round.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(dirname "$HERE")"
BIN="${BIN:-$ROOT/target/release/flow_docking}"
CORE="${CORE:-1}"
ROUNDS="${ROUNDS:-3}"
SIZES="${SIZES:-320x240 640x480 1280x720}"
SPEED_DIR="${SPEED_DIR:-${TMPDIR:-/tmp}/flow_docking_speed_table}"
FRAMES=90
PY="${PYTHON:-python3}"

[ -x "$BIN" ] || { echo "speed_table: $BIN not found (cargo build --release)" >&2; exit 1; }
mkdir -p "$SPEED_DIR/json"

has_flag() { grep -m1 -E '^flags' /proc/cpuinfo 2>/dev/null | grep -qw "$1"; }
KERNELS="auto portable"
SKIPPED=""
for k in avx2 avx512; do
    flag=$k; [ "$k" = avx512 ] && flag=avx512f
    if has_flag "$flag"; then KERNELS="$KERNELS $k"; else SKIPPED="$SKIPPED $k"; fi
done

log() { echo "speed_table: $*" >&2; }
log "binary $BIN ($(stat -c '%y' "$BIN" | cut -d. -f1), sha256 $(sha256sum "$BIN" | cut -c1-12)); core $CORE; rounds $ROUNDS"
log "load average at start: $(cut -d' ' -f1-3 /proc/loadavg)"
for k in $SKIPPED; do log "kernel $k: SKIPPED (CPU lacks ${k/avx512/avx512f})"; done

for size in $SIZES; do
    dir="$SPEED_DIR/floor_wall_$size"
    last=$(printf '%s/frame_%05d.png' "$dir" $((FRAMES - 1)))
    if [ -f "$last" ] && [ -d "$dir/bag" ]; then
        log "$size: reusing $dir"
    else
        rm -rf "$dir"
        log "$size: rendering floor_wall into $dir"
        taskset -c "$CORE" "$BIN" render floor_wall --out "$dir" --size "$size" --frames "$FRAMES" >&2
    fi
    # Interleaved: each round runs every configuration once, so the host's drift between
    # minutes falls on all of them alike; "full" and "fast" are the default kernel choice at
    # full resolution (lk.max_image_pixels 0) and with 640x480 halved (262144).
    for r in $(seq 1 "$ROUNDS"); do
        for k in $KERNELS full fast; do
            log "$size round $r: $k ..."
            case "$k" in
                full) extra=(--param lk.max_image_pixels:=0) ;;
                fast) extra=(--param lk.max_image_pixels:=262144) ;;
                *) extra=(--kernel "$k") ;;
            esac
            taskset -c "$CORE" "$PY" "$HERE/compare_opencv.py" --bin "$BIN" --sequence "$dir" \
                --rounds 1 "${extra[@]}" --core "$CORE" --json > "$SPEED_DIR/json/${size}_${k}_r$r.json"
        done
    done
    # The kernels against each other, interleaved frame by frame in one process (drift-free).
    log "$size: bench --compare-kernels ..."
    taskset -c "$CORE" "$BIN" bench --sequence "$dir/bag" --compare-kernels --runs 3 --json \
        > "$SPEED_DIR/json/${size}_kernels.json"
done
log "load average at end: $(cut -d' ' -f1-3 /proc/loadavg)"

"$PY" - "$SPEED_DIR/json" "$SIZES" "$KERNELS" "$SKIPPED" "$ROUNDS" <<'EOF'
import json, os, statistics, sys
jdir, sizes, kernels, skipped = sys.argv[1], sys.argv[2].split(), sys.argv[3].split(), sys.argv[4].split()
nrounds = int(sys.argv[5])
NUM = ["ours_pipeline_cpu_ms_median", "ours_pipeline_cpu_ms_p90", "ours_grid_ms", "dis_ultrafast_cpu_ms_median",
       "opencv_lk_cpu_ms_median", "ratio_ours_to_dis", "ratio_opencv_lk_over_ours"]


def load(size, k):
    """The rounds of one configuration, and their medians (each field its own median)."""
    per = []
    for r in range(1, nrounds + 1):
        with open(os.path.join(jdir, f"{size}_{k}_r{r}.json")) as f:
            per.append(json.load(f))
    med = dict(per[0])
    for key in NUM:
        med[key] = statistics.median(p[key] for p in per)
    med["kernels_chosen"] = sorted({c for p in per for c in p["kernels_chosen"]})
    med["rounds"] = len(per)
    med["per_round"] = per
    return med


rows, cpu, notes = {}, None, []
print("| size | kernel | flow at | our pipeline ms (median, p90) | grid LK ms | DIS ultrafast ms | OpenCV LK ms | ours÷DIS | OpenCV LK÷ours |")
print("|---|---|---|---|---|---|---|---|---|")
for size in sizes:
    for k in kernels + skipped + ["full", "fast"]:
        if k in skipped:
            print(f"| {size} | {k} | | SKIPPED (CPU lacks {'avx512f' if k == 'avx512' else k}) | | | | | |")
            continue
        r = load(size, k)
        rows[(size, k)] = r
        cpu = cpu or r["cpu"]
        name = k if k not in ("auto", "full", "fast") else f"auto → {'/'.join(r['kernels_chosen'])}"
        if k == "full":
            name += ", `lk.max_image_pixels: 0`"
        if k == "fast":
            name += ", `lk.max_image_pixels: 262144`"
        print(f"| {size} | {name} | {r['processing']} | {r['ours_pipeline_cpu_ms_median']:.2f} ({r['ours_pipeline_cpu_ms_p90']:.2f}) "
              f"| {r['ours_grid_ms']:.2f} | {r['dis_ultrafast_cpu_ms_median']:.2f} | {r['opencv_lk_cpu_ms_median']:.1f} "
              f"| {r['ratio_ours_to_dis']:.2f} | {r['ratio_opencv_lk_over_ours']:.1f} |")
print()
print(f"CPU: {cpu}. Thread CPU time per frame on one core, floor_wall, {rows and next(iter(rows.values()))['frames']} "
      f"frame pairs, median over {nrounds} rounds, each round running every configuration once; "
      "'flow at': the size our pipeline computed its flow at (lk.max_image_pixels). "
      "OpenCV LK = calcOpticalFlowPyrLK on the full-resolution grid's points (step 5; 9 at 1280x720, lk.max_grid_points; window 15, 3 levels, 10 iterations, eps 0.01, "
      "both pyramids built per call), DIS = dense flow only (its finest scale is a quarter of the resolution); OpenCV LK÷ours is over our whole pipeline.")
print()
print("Kernels against each other (`flow_docking bench --sequence DIR/bag --compare-kernels --runs 3`: every kernel "
      "and auto, each its own pipeline, run on the same frame one after the other in an order rotated frame by frame; "
      "thread CPU median per frame, and the median over the frames of the ratio to the fastest kernel on the same frame):")
print()
cols = [k for k in kernels if k != "auto"] + skipped
print("| size | flow at | auto ran | " + " | ".join(cols) + " | fastest | auto ÷ fastest |")
print("|---|---|---|" + "---|" * (len(cols) + 2))
for size in sizes:
    with open(os.path.join(jdir, f"{size}_kernels.json")) as f:
        c = json.load(f)
    by = {k["requested"]: k for k in c["kernels"]}
    cells = [f"{by[k]['frame_cpu_ms_median']:.2f} ms ({by[k]['paired_ratio_to_fastest']:.3f})" if k in by else "SKIPPED"
             for k in cols]
    print(f"| {size} | {c['processing_width']}x{c['processing_height']} | {c['auto_ran']} | " + " | ".join(cells)
          + f" | {c['fastest']} | {c['auto_paired_ratio_to_fastest']:.3f} |")
    notes.append(f"{size}: auto ran {c['auto_ran']}, {c['auto_paired_ratio_to_fastest']:.3f}x the fastest ({c['fastest']})"
                 + ("" if c["auto_paired_ratio_to_fastest"] <= 1.05 else "  <-- more than 5 % slower than the fastest"))
print()
for n in notes:
    print(n)
EOF
