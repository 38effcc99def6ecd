#!/usr/bin/env bash
# Regenerates benches/debug_image/debug_640x480.png, the README's picture of ~/debug_image:
# tests/debug_image.rs renders floor_wall at 640x480 (frame 150, colour), runs the pipeline on
# it, draws the overlay exactly as the node does, checks it (overlay < 15 % of the pixels, FOE,
# heading, text box) and, with FLOW_DOCKING_DEBUG_IMAGE_DIR, writes what it checked as PNG.
set -euo pipefail
cd "$(dirname "$0")/.."
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
FLOW_DOCKING_DEBUG_IMAGE_DIR="$out" cargo test --release --test debug_image -- \
    --nocapture debug_image_at_640x480
cp "$out/debug_640x480.png" benches/debug_image/debug_640x480.png
echo "wrote benches/debug_image/debug_640x480.png"
