#!/usr/bin/env python3
"""The README's tables for the processing resolution (`lk.max_image_pixels`) and the grid's
size (`lk.max_grid_points`): τ errors at 640×480 at full resolution (the default) against
halved (`lk.max_image_pixels: 262144`, 320×240), and at 1280×720 halved (the default, 640×360)
against full resolution, with and without the grid bound.

Renders each scene with `flow_docking render` (reused from RESOLUTION_DIR when there), replays
its bag with `flow_docking replay --no-timing` once per configuration below, and prints per
estimator the coverage, median and p90 relative τ error over the last two thirds of the frames
(as benches/tau_table.py).

    python3 benches/resolution.py [--bin target/release/flow_docking] [--json]
"""

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import tau_table as T  # noqa: E402

# (scenario, size, texture or None, seed, jitter in degrees or None): the 640x480 rows of
# benches/tau_table.py plus a floor_wall, and five scenes at 1280x720.
CASES = [
    ("floor_wall", "640x480", None, 3, None),
    ("jitter_strong", "640x480", "bricks", 2, 0.8),
    ("floor_close", "640x480", None, 4, None),
    ("slanted_wall", "640x480", "bush", 6, None),
    ("hedge", "640x480", None, 8, None),
    ("floor_wall", "1280x720", None, 11, None),
    ("looming_bricks", "1280x720", None, 12, None),
    ("slanted_wall", "1280x720", "bush", 13, None),
    ("hedge", "1280x720", None, 14, None),
    ("jitter_strong", "1280x720", "bricks", 15, 0.8),
]
# (label, extra replay arguments, sizes it runs at)
CONFIGS = [
    ("full resolution (default)", [], ("640x480",)),
    ("halved (`lk.max_image_pixels: 262144`)", ["-p", "lk.max_image_pixels:=262144"], ("640x480",)),
    ("halved (default)", [], ("1280x720",)),
    ("full resolution (`lk.max_image_pixels: 0`)", ["-p", "lk.max_image_pixels:=0"], ("1280x720",)),
    ("full resolution, full grid (`lk.max_image_pixels: 0`, `lk.max_grid_points: 0`)",
     ["-p", "lk.max_image_pixels:=0", "-p", "lk.max_grid_points:=0"], ("1280x720",)),
]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default=os.path.join(os.path.dirname(__file__), "..", "target", "release", "flow_docking"))
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    root = os.environ.get("RESOLUTION_DIR") or os.path.join(tempfile.gettempdir(), "flow_docking_resolution")
    os.makedirs(root, exist_ok=True)
    rows = []
    if not a.json:
        print("| scenario | size | texture, seed, jitter | processed at | field (coverage / median / p90) | foe | centre |")
        print("|---|---|---|---|---|---|---|")
    for scen, size, tex, seed, jit in CASES:
        d = os.path.join(root, f"{scen}_{size}_{seed}")
        if not os.path.exists(os.path.join(d, "gt.csv")):
            cmd = [a.bin, "render", scen, "--out", d, "--size", size, "--seed", str(seed)]
            if tex:
                cmd += ["--texture", tex]
            if jit is not None:
                cmd += ["--jitter", str(jit)]
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        gt = T.load_gt(os.path.join(d, "gt.csv"))
        w, h = (int(x) for x in size.split("x"))
        for label, extra, sizes in CONFIGS:
            if size not in sizes:
                continue
            out = os.path.join(d, "replay.csv")
            args = ["--ros-args"] + extra if extra else []
            subprocess.run([a.bin, "replay", os.path.join(d, "bag"), "--csv", out, "--no-timing", "-q"] + args,
                           check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            e = T.evaluate(list(csv.DictReader(open(out))), gt, w, h)
            desc = f"{tex or 'default'}, {seed}, {jit if jit is not None else 'default'}"
            rows.append({"scenario": scen, "size": size, "case": desc, "config": label, **e})
            if not a.json:
                print(f"| {scen} | {size} | {desc} | {label} | {T.fmt(e['field'])} | {T.fmt(e['foe'])} | "
                      f"{T.fmt(e['centre'])} |", flush=True)
    if a.json:
        print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
