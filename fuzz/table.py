#!/usr/bin/env python3
"""Prints the README's fuzzing table from the committed fuzz/summary/<target>.txt files
(written by fuzz/run.sh); tests/fuzz_regressions.rs checks the README against them."""
import pathlib

here = pathlib.Path(__file__).resolve().parent
what = {
    "image_decode": "every encoding, any size/step/length",
    "cdr_messages": "Image, CompressedImage, CameraInfo, Odometry, parameter requests, Clock, Trigger",
    "bag_file": "MCAP and sqlite3, truncated, corrupted",
    "ros_args": "",
    "params_yaml": "",
    "pipeline_frames": "`Pipeline::on_frame` on arbitrary images, stamps, camera_info",
}
rows, machines, dates, requested = [], set(), set(), set()
for t in what:
    f = here / "summary" / f"{t}.txt"
    d = dict(l.split(": ", 1) for l in f.read_text().splitlines() if ": " in l)
    machines.add(d["machine"])
    dates.add(d["date"])
    requested.add(d["requested"])
    label = f"`{t}`" + (f" ({what[t]})" if what[t] else "")
    kb = int(d["corpus_bytes"]) / 1000
    rows.append(
        f"| {label} | {d['executions']} | {d['exec_per_s']} | {d['edges']} | {d['crashes']} | "
        f"{d['corpus_files']} files, {kb:.0f} kB | {d['duration_s']} s ({d['requested']}) |"
    )
print(f"Machine: {'; '.join(sorted(machines))}. Date: {', '.join(sorted(dates))}.")
print()
print("| target | executions | exec/s | coverage (edges) | crashes | minimised corpus (committed) | duration (libFuzzer limits) |")
print("|---|---|---|---|---|---|---|")
print("\n".join(rows))
