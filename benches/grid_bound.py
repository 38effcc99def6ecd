#!/usr/bin/env python3
"""The README's table for `lk.max_grid_points`: τ errors at 1280×720 with the bounded grid
(the default: step 9, 11,440 points) and with the full step-5 grid (36,864 points).

Renders five scenes at 1280×720 with `flow_docking render` (reused from GRID_BOUND_DIR when
there), replays each bag with `flow_docking replay --no-timing`, once with the default
parameters and once with `-p lk.max_grid_points:=0`, and prints per estimator the coverage,
median and p90 relative τ error over the last two thirds of the frames (as benches/tau_table.py).

    python3 benches/grid_bound.py [--bin target/release/flow_docking]
"""

import argparse
import csv
import os
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import tau_table as T  # noqa: E402

# (scenario, texture or None, seed, jitter in degrees or None), all at 1280x720
CASES = [
    ("floor_wall", None, 11, None),
    ("looming_bricks", None, 12, None),
    ("slanted_wall", "bush", 13, None),
    ("hedge", None, 14, None),
    ("jitter_strong", "bricks", 15, 0.8),
]
SIZE = "1280x720"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default=os.path.join(os.path.dirname(__file__), "..", "target", "release", "flow_docking"))
    a = ap.parse_args()
    root = os.environ.get("GRID_BOUND_DIR") or os.path.join(tempfile.gettempdir(), "flow_docking_grid_bound")
    os.makedirs(root, exist_ok=True)
    print("| scenario | texture, seed, jitter | grid | field (coverage / median / p90) | foe | centre |")
    print("|---|---|---|---|---|---|")
    for scen, tex, seed, jit in CASES:
        d = os.path.join(root, f"{scen}_{SIZE}_{seed}")
        if not os.path.exists(os.path.join(d, "gt.csv")):
            cmd = [a.bin, "render", scen, "--out", d, "--size", SIZE, "--seed", str(seed)]
            if tex:
                cmd += ["--texture", tex]
            if jit is not None:
                cmd += ["--jitter", str(jit)]
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        gt = T.load_gt(os.path.join(d, "gt.csv"))
        for label, extra in [("step 9, 11,440 points (default)", []),
                             ("step 5, 36,864 points (`lk.max_grid_points: 0`)", ["--ros-args", "-p", "lk.max_grid_points:=0"])]:
            out = os.path.join(d, "replay.csv")
            subprocess.run([a.bin, "replay", os.path.join(d, "bag"), "--csv", out, "--no-timing", "-q"] + extra,
                           check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            e = T.evaluate(list(csv.DictReader(open(out))), gt, 1280, 720)
            desc = f"{tex or 'default'}, {seed}, {jit if jit is not None else 'default'}"
            print(f"| {scen} | {desc} | {label} | {T.fmt(e['field'])} | {T.fmt(e['foe'])} | {T.fmt(e['centre'])} |", flush=True)


if __name__ == "__main__":
    main()
