#!/usr/bin/env python3
"""The README's table of the three τ estimators on rendered approach sequences.

Renders each (scenario, size, texture, seed, jitter) case with `flow_docking render`, replays
its bag with `flow_docking replay --gt`, and reports, over the last two thirds of the frames,
per estimator: coverage (frames with an estimate / frames with a true τ), median and 90th
percentile relative τ error; plus the fraction of frames whose true flow zero (FOE) lies outside
the image. Prints a Markdown table (and `--json` rows).

    python3 benches/tau_table.py [--bin target/release/flow_docking] [--jobs 2] [--quick]
                                 [--param NAME:=VALUE ...] [--dir DIR]

`--param` passes parameters to the replays (`--ros-args -p`); `--dir` keeps the renders there
and reuses them on the next run (default: a temporary directory).
"""

import argparse
import concurrent.futures as cf
import csv
import json
import os
import subprocess
import sys
import tempfile

# (scenario, size, texture or None, seed, jitter in degrees or None)
CASES = [
    ("looming_wall", "320x240", None, 0, None),
    ("fig5", "320x240", None, 0, None),
    ("floor_wall", "320x240", None, 0, None),
    ("pallet", "320x240", None, 0, None),
    ("jitter_strong", "320x240", None, 0, None),
    ("jitter_strong", "320x240", "grass", 1, 1.0),
    ("jitter_strong", "640x480", "bricks", 2, 0.8),
    ("floor_close", "320x240", None, 0, None),
    ("floor_close", "320x240", "mottled", 3, 0.3),
    ("floor_close", "640x480", None, 4, None),
    ("slanted_wall", "320x240", None, 0, None),
    ("slanted_wall", "320x240", "gravel", 5, 0.5),
    ("slanted_wall", "640x480", "bush", 6, None),
    ("hedge", "320x240", None, 0, None),
    ("hedge", "320x240", "grass", 7, 1.5),
    ("hedge", "640x480", None, 8, None),
]
QUICK = [c for c in CASES if c[1] == "320x240"]


def percentile(v, p):
    if not v:
        return float("nan")
    v = sorted(v)
    pos = (len(v) - 1) * p
    lo, hi = int(pos), min(int(pos) + 1, len(v) - 1)
    return v[lo] + (v[hi] - v[lo]) * (pos - lo)


def evaluate(rows, gt, w, h):
    start = len(rows) // 3
    out = {}
    for name, col in [("field", "tau_field_s"), ("foe", "tau_foe_s"), ("centre", "tau_centre_s"), ("acted", "tau_s")]:
        errs, of = [], 0
        for r in rows[start:]:
            g = gt.get(int(r["frame"]))
            if g is None or not g["tau_s"] > 0:
                continue
            of += 1
            if r[col]:
                errs.append(abs(float(r[col]) - g["tau_s"]) / g["tau_s"])
        out[name] = {
            "coverage": len(errs) / of if of else float("nan"),
            "median": percentile(errs, 0.5),
            "p90": percentile(errs, 0.9),
            "n": len(errs),
            "of": of,
        }
    off = 0
    for r in rows[start:]:
        g = gt.get(int(r["frame"]))
        if g is None:
            continue
        fx, fy = g["foe_x"], g["foe_y"]
        if fx is None or not (0 <= fx <= w - 1 and 0 <= fy <= h - 1):
            off += 1
    out["foe_off_image"] = off / max(1, len(rows) - start)
    return out


def load_gt(path):
    """The renderer's gt.csv: per frame the true τ (NaN where undefined) and FOE (None)."""
    gt = {}
    for r in csv.DictReader(open(path)):
        gt[int(r["frame"])] = {
            "tau_s": float(r["tau_s"]) if r["tau_s"] not in ("", "NaN", "nan") else float("nan"),
            "foe_x": float(r["foe_x"]) if r["foe_x"] else None,
            "foe_y": float(r["foe_y"]) if r["foe_y"] else None,
        }
    return gt


def run_case(binary, case, tmp, params=()):
    scen, size, texture, seed, jitter = case
    tag = f"{scen}_{size}_{texture or 'default'}_{seed}_{jitter if jitter is not None else 'd'}"
    d = os.path.join(tmp, tag)
    if not os.path.exists(os.path.join(d, "gt.csv")):
        cmd = [binary, "render", scen, "--out", d, "--size", size, "--seed", str(seed)]
        if texture:
            cmd += ["--texture", texture]
        if jitter is not None:
            cmd += ["--jitter", str(jitter)]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    csv_path = os.path.join(d, "replay.csv")
    extra = ["--ros-args"] + [x for kv in params for x in ("-p", kv)] if params else []
    subprocess.run(
        [binary, "replay", os.path.join(d, "bag"), "--csv", csv_path, "--no-timing"] + extra,
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    gt = load_gt(os.path.join(d, "gt.csv"))
    rows = list(csv.DictReader(open(csv_path)))
    w, h = (int(x) for x in size.split("x"))
    res = evaluate(rows, gt, w, h)
    res.update({"scenario": scen, "size": size, "texture": texture or "default", "seed": seed,
                "jitter_deg": jitter})
    return res


def fmt(e):
    if e["n"] == 0:
        return f"{100 * e['coverage']:.0f} % / — / —"
    return f"{100 * e['coverage']:.0f} % / {100 * e['median']:.1f} % / {100 * e['p90']:.1f} %"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default=os.path.join(os.path.dirname(__file__), "..", "target", "release", "flow_docking"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="320x240 cases only")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                    help="a parameter for the replays (`--ros-args -p`), repeatable")
    ap.add_argument("--dir", help="keep the renders here and reuse them (default: a temporary directory)")
    a = ap.parse_args()
    cases = QUICK if a.quick else CASES
    with tempfile.TemporaryDirectory() as tmp, cf.ThreadPoolExecutor(a.jobs) as ex:
        root = a.dir or tmp
        os.makedirs(root, exist_ok=True)
        results = list(ex.map(lambda c: run_case(a.bin, c, root, a.param), cases))
    if a.json:
        print(json.dumps(results, indent=1))
        return
    print("| scenario | size | texture, seed, jitter | FOE off-image | field (coverage / median / p90) | foe | centre |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        j = "default" if r["jitter_deg"] is None else f"{r['jitter_deg']}°"
        print(f"| {r['scenario']} | {r['size']} | {r['texture']}, {r['seed']}, {j} | {100 * r['foe_off_image']:.0f} % | "
              f"{fmt(r['field'])} | {fmt(r['foe'])} | {fmt(r['centre'])} |")


if __name__ == "__main__":
    sys.exit(main())
