#!/usr/bin/env python3
"""Side-by-side flow benchmark: flow_docking's Lucas-Kanade vs OpenCV calcOpticalFlowPyrLK
(same frames, same grid, same window/levels/iterations/epsilon) and OpenCV DIS (ultrafast
preset, for reference), all on one core, interleaved round by round.

Usage:
  python3 benches/compare_opencv.py [--sizes 320x240,640x480,1280x720] [--rounds 5] [--runs 20]
                                    [--frames A.png B.png] [--bin target/release/flow_docking]
  python3 benches/compare_opencv.py --sequence RENDER_DIR [--rounds 5] [--kernel K] [--core N]
                                    (whole pipeline vs DIS ultrafast and OpenCV LK over a
                                    `flow_docking render` sequence, thread CPU medians)

--core N pins everything to core N (default 0); --kernel K (auto, portable, avx2, avx512, neon)
is passed to `flow_docking bench --kernel` (--sequence only).

Without --frames, each size's synthetic pair (textured wall, known homography) is rendered by
`flow_docking bench --synthetic --save-pair`, so end-point errors (EPE) against ground truth
are reported; both trackers then read the same 8-bit PNGs. EPE is the median over the interior
grid points (>= window px from the edges, true end point inside the image) with failures
(invalid vectors) counted as infinitely wrong, as `flow_docking bench` does.

Creates benches/.venv with opencv-python-headless and numpy on first use (re-executes itself
inside it).
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
VENV = os.path.join(HERE, ".venv")


def ensure_venv():
    py = os.path.join(VENV, "bin", "python")
    if os.path.abspath(sys.prefix) == os.path.abspath(VENV):
        return
    if not os.path.exists(py):
        subprocess.check_call([sys.executable, "-m", "venv", VENV])
    try:
        subprocess.check_call([py, "-c", "import cv2, numpy"], stderr=subprocess.DEVNULL)
    except subprocess.CalledProcessError:
        subprocess.check_call([py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                               "opencv-python-headless", "numpy"])
    os.execv(py, [py] + sys.argv)


ensure_venv()
import cv2  # noqa: E402
import numpy as np  # noqa: E402

cv2.setNumThreads(1)
os.environ.setdefault("OMP_NUM_THREADS", "1")


def pin(core):
    try:
        os.sched_setaffinity(0, {core})  # same core as our bench (taskset -c core)
    except (AttributeError, OSError):
        pass


def run_ours(binary, a, b, args, flow_out=None):
    cmd = ["taskset", "-c", str(args.core), binary, "bench", "--frames", a, b, "--step", str(args.step),
           "--window", str(args.window), "--levels", str(args.levels), "--runs", str(args.runs), "--json"]
    if flow_out:
        cmd += ["--flow-out", flow_out]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True,
                         env=dict(os.environ, RUST_LOG="warn")).stdout
    return json.loads(out)


def load_grid(csv_path):
    d = np.loadtxt(csv_path, delimiter=",", skiprows=1, dtype=np.float64)
    return d[:, 0:2].astype(np.float32), d[:, 2:4], d[:, 4] > 0.5


def truth_flow(H, pts):
    p = np.c_[pts.astype(np.float64), np.ones(len(pts))] @ np.asarray(H).T
    return p[:, :2] / p[:, 2:3] - pts


def epe_stats(pts, flow, valid, truth, w, h, margin):
    q = pts + truth

    def inside(z):
        return (z[:, 0] >= margin) & (z[:, 1] >= margin) & (z[:, 0] <= w - 1 - margin) & (z[:, 1] <= h - 1 - margin)

    m = inside(pts) & inside(q)
    e = np.linalg.norm(flow - truth, axis=1)
    e = np.where(valid & np.isfinite(e), e, np.inf)[m]
    good = e[np.isfinite(e)]
    return {"points": int(m.sum()), "failures": int((~np.isfinite(e)).sum()),
            "median_epe": float(np.median(e)) if len(e) else float("nan"),
            "median_epe_valid": float(np.median(good)) if len(good) else float("nan")}


def time_cv_lk(a, b, pts, args):
    win = (args.window, args.window)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, args.iterations, args.epsilon)
    p0 = pts.reshape(-1, 1, 2)
    times, cpu = [], []
    for _ in range(args.runs):
        t, c = time.perf_counter(), time.thread_time()
        # Builds both frames' pyramids per call (ours reuses the previous frame's).
        p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, winSize=win, maxLevel=args.levels - 1,
                                             criteria=crit)
        cpu.append((time.thread_time() - c) * 1e3)
        times.append((time.perf_counter() - t) * 1e3)
    return (float(np.median(times)), float(np.median(cpu))), (p1.reshape(-1, 2) - pts).astype(np.float64), \
        st.reshape(-1) == 1


def time_dis(a, b, pts, args):
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)
    times, cpu = [], []
    for _ in range(args.runs):
        t, c = time.perf_counter(), time.thread_time()
        f = dis.calc(a, b, None)
        cpu.append((time.thread_time() - c) * 1e3)
        times.append((time.perf_counter() - t) * 1e3)
    xi = np.clip(np.round(pts[:, 0]).astype(int), 0, a.shape[1] - 1)
    yi = np.clip(np.round(pts[:, 1]).astype(int), 0, a.shape[0] - 1)
    fl = f[yi, xi].astype(np.float64)
    return (float(np.median(times)), float(np.median(cpu))), fl, np.isfinite(fl).all(axis=1)


def sequence_grid(binary, a_path, b_path, args):
    """Our grid points (`bench --frames A B --flow-out`: step/window/levels as given)."""
    with tempfile.TemporaryDirectory() as tmp:
        csv = os.path.join(tmp, "grid.csv")
        subprocess.run([binary, "bench", "--frames", a_path, b_path, "--step", str(args.step),
                        "--window", str(args.window), "--levels", str(args.levels), "--runs", "1",
                        "--json", "--flow-out", csv],
                       check=True, capture_output=True, text=True, env=dict(os.environ, RUST_LOG="warn"))
        return load_grid(csv)[0]


def bench_sequence(binary, render_dir, args):
    """`--sequence DIR` (a `flow_docking render` output: frame_%05d.png + bag/): our whole
    pipeline frame after frame over the bag (`bench --sequence`, `--kernel` passed on), and,
    over the same consecutive frames, DIS ultrafast (dense flow only) and OpenCV
    calcOpticalFlowPyrLK on our grid points (flow only; same window/levels/criteria as
    time_cv_lk, both frames' pyramids built per call), interleaved round by round on one core.
    Per round: the median over the frames of each one's thread CPU time; reported: the median
    over the rounds."""
    frames = sorted(f for f in os.listdir(render_dir) if f.startswith("frame_") and f.endswith(".png"))
    imgs = [cv2.imread(os.path.join(render_dir, f), cv2.IMREAD_GRAYSCALE) for f in frames]
    if len(imgs) < 2:
        raise SystemExit(f"{render_dir}: fewer than two frame_*.png")
    pts = sequence_grid(binary, os.path.join(render_dir, frames[0]), os.path.join(render_dir, frames[1]), args)
    p0 = pts.reshape(-1, 1, 2)
    win = (args.window, args.window)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, args.iterations, args.epsilon)
    cmd = ["taskset", "-c", str(args.core), binary, "bench", "--sequence", os.path.join(render_dir, "bag"),
           "--runs", "1", "--json"]
    if args.kernel:
        cmd += ["--kernel", args.kernel]
    if args.param:
        cmd += ["--ros-args"] + [x for kv in args.param for x in ("-p", kv)]
    ours, dis_cpu, lk_cpu, lk_p90, lk_valid = [], [], [], [], []
    for _ in range(args.rounds):
        out = subprocess.run(cmd, check=True, capture_output=True, text=True,
                             env=dict(os.environ, RUST_LOG="warn")).stdout
        ours.append(json.loads(out))
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)
        per = []
        for a, b in zip(imgs, imgs[1:]):
            c = time.thread_time()
            dis.calc(a, b, None)
            per.append((time.thread_time() - c) * 1e3)
        dis_cpu.append(float(np.median(per)))
        per, valid = [], []
        for a, b in zip(imgs, imgs[1:]):
            c = time.thread_time()
            _, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, winSize=win, maxLevel=args.levels - 1,
                                                criteria=crit)
            per.append((time.thread_time() - c) * 1e3)
            valid.append(int(st.sum()))
        lk_cpu.append(float(np.median(per)))
        lk_p90.append(float(np.percentile(per, 90)))
        lk_valid.append(float(np.median(valid)))
    med = lambda k: float(np.median([r[k] for r in ours]))  # noqa: E731
    h, w = imgs[0].shape
    return {
        "sequence": render_dir, "size": f"{w}x{h}", "frames": len(imgs) - 1, "rounds": args.rounds,
        "ours_pipeline_cpu_ms_median": med("frame_cpu_ms_median"),
        "ours_pipeline_cpu_ms_p90": med("frame_cpu_ms_p90"),
        "ours_grid_ms": float(np.median([r["stages"]["grid_ms"] for r in ours])),
        "dis_ultrafast_cpu_ms_median": float(np.median(dis_cpu)),
        "kernel": ours[0]["kernel"], "cpu": ours[0]["cpu"],
        "kernel_requested": args.kernel or "auto", "kernel_source": ours[0].get("kernel_source"),
        "kernels_chosen": sorted({r["kernel"] for r in ours}),
        "processing": f"{ours[0]['processing_width']}x{ours[0]['processing_height']}",
        "params": args.param or [],
        "ours_pipeline_wall_ms_median": med("frame_ms_median"),
        "ours_stages_ms": {k: float(np.median([r["stages"][k] for r in ours])) for k in ours[0]["stages"]},
        "grid_points": len(pts),
        "opencv_lk_cpu_ms_median": float(np.median(lk_cpu)),
        "opencv_lk_cpu_ms_p90": float(np.median(lk_p90)),
        "opencv_lk_valid_median": float(np.median(lk_valid)),
        "core": args.core,
    }


def bench_pair(binary, a_path, b_path, H, args, tmp):
    a = cv2.imread(a_path, cv2.IMREAD_GRAYSCALE)
    b = cv2.imread(b_path, cv2.IMREAD_GRAYSCALE)
    h, w = a.shape
    csv = os.path.join(tmp, "grid.csv")
    ours_ms, cv_ms, dis_ms = [], [], []
    ours_cpu, cv_cpu, dis_cpu, pipe_cpu = [], [], [], []
    first = None
    for r in range(args.rounds):
        rep = run_ours(binary, a_path, b_path, args, flow_out=csv if r == 0 else None)
        ours_ms.append(rep["flow_ms"])
        ours_cpu.append(rep["flow_cpu_ms"])
        pipe_cpu.append(rep["pipeline_cpu_ms"])
        if first is None:
            first = rep
            pts, flow, valid = load_grid(csv)
        t, cvflow, cvvalid = time_cv_lk(a, b, pts, args)
        cv_ms.append(t[0])
        cv_cpu.append(t[1])
        t, disflow, disvalid = time_dis(a, b, pts, args)
        dis_ms.append(t[0])
        dis_cpu.append(t[1])
    row = {"size": f"{w}x{h}", "points": len(pts), "ours_ms": float(np.median(ours_ms)),
           "opencv_lk_ms": float(np.median(cv_ms)), "dis_ms": float(np.median(dis_ms)),
           "ours_cpu_ms": float(np.median(ours_cpu)), "opencv_lk_cpu_ms": float(np.median(cv_cpu)),
           "dis_cpu_ms": float(np.median(dis_cpu)), "pipeline_cpu_ms": float(np.median(pipe_cpu)),
           "ours_valid": int(valid.sum()), "opencv_valid": int(cvvalid.sum()),
           "pipeline_processing": f"{first['processing_width']}x{first['processing_height']}"}
    row["ratio_opencv_over_ours"] = row["opencv_lk_ms"] / row["ours_ms"]
    row["cpu_ratio_opencv_over_ours"] = row["opencv_lk_cpu_ms"] / row["ours_cpu_ms"]
    if H is not None:
        tr = truth_flow(H, pts)
        row["ours_epe"] = epe_stats(pts, flow, valid, tr, w, h, args.window)
        row["opencv_epe"] = epe_stats(pts, cvflow, cvvalid, tr, w, h, args.window)
        row["dis_epe"] = epe_stats(pts, disflow, disvalid, tr, w, h, args.window)
        # The pipeline's own grid flow (computed at `pipeline_processing`, in input pixels,
        # the same interior): `bench --synthetic` renders the same pair and scores it.
        if args.size_of_pair:
            out = subprocess.run([binary, "bench", "--synthetic", "--size", args.size_of_pair, "--runs", "1",
                                  "--step", str(args.step), "--window", str(args.window), "--levels",
                                  str(args.levels), "--json"], check=True, capture_output=True, text=True,
                                 env=dict(os.environ, RUST_LOG="warn")).stdout
            row["pipeline_epe"] = json.loads(out).get("pipeline_errors")
    return row


def fmt(row):
    s = (f"{row['size']:>9}  points {row['points']:6d}  CPU ms: ours {row['ours_cpu_ms']:7.3f} "
         f"(pipeline {row['pipeline_cpu_ms']:7.3f})  OpenCV LK {row['opencv_lk_cpu_ms']:8.3f}  "
         f"DIS-ultrafast {row['dis_cpu_ms']:7.3f}  OpenCV/ours {row['cpu_ratio_opencv_over_ours']:5.1f}x\n"
         f"{'':>9}  wall ms: ours {row['ours_ms']:7.3f}  OpenCV LK {row['opencv_lk_ms']:8.3f}  "
         f"DIS-ultrafast {row['dis_ms']:7.3f}  OpenCV/ours {row['ratio_opencv_over_ours']:5.1f}x")
    if "ours_epe" in row:
        s += (f"\n{'':>9}  median EPE (failures counted): ours {row['ours_epe']['median_epe']:.4f} px "
              f"({row['ours_epe']['failures']} failed of {row['ours_epe']['points']})  "
              f"OpenCV LK {row['opencv_epe']['median_epe']:.4f} px ({row['opencv_epe']['failures']} failed)  "
              f"DIS {row['dis_epe']['median_epe']:.4f} px")
        if row.get("pipeline_epe"):
            pe = row["pipeline_epe"]
            s += (f"\n{'':>9}  our pipeline's flow (computed at {row['pipeline_processing']}): median EPE "
                  f"{pe['median_epe']:.4f} px ({pe['failures']} failed of {pe['points']})")
    return s


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "flow_docking"))
    ap.add_argument("--sizes", default="320x240,640x480,1280x720")
    ap.add_argument("--frames", nargs=2, metavar=("A", "B"))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--step", type=int, default=5)
    ap.add_argument("--window", type=int, default=15)
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--epsilon", type=float, default=0.01)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--sequence", help="a `flow_docking render` directory: time our whole pipeline "
                    "over its bag, DIS ultrafast and OpenCV LK (our grid) over its frames")
    ap.add_argument("--kernel", choices=["auto", "portable", "avx2", "avx512", "neon"],
                    help="--sequence: passed to `flow_docking bench --kernel` (default: the binary's, auto)")
    ap.add_argument("--core", type=int, default=0, help="CPU core for everything (default 0)")
    ap.add_argument("--param", action="append", metavar="NAME:=VALUE",
                    help="--sequence: a parameter for our pipeline (`bench --ros-args -p`), repeatable")
    args = ap.parse_args()
    args.size_of_pair = None
    pin(args.core)
    if args.sequence:
        r = bench_sequence(args.bin, args.sequence, args)
        r["ratio_ours_to_dis"] = r["ours_pipeline_cpu_ms_median"] / r["dis_ultrafast_cpu_ms_median"]
        r["ratio_opencv_lk_over_ours"] = r["opencv_lk_cpu_ms_median"] / r["ours_pipeline_cpu_ms_median"]
        r["ratio_opencv_lk_over_ours_grid"] = r["opencv_lk_cpu_ms_median"] / r["ours_grid_ms"]
        print(json.dumps(r, indent=2) if args.json else
              f"{r['sequence']} ({r['size']}, flow at {r['processing']}, {r['frames']} pairs, {r['rounds']} rounds, {r['cpu']}, "
              f"kernel {r['kernel']} ({r['kernel_source']})): "
              f"our pipeline {r['ours_pipeline_cpu_ms_median']:.2f} ms/frame (p90 {r['ours_pipeline_cpu_ms_p90']:.2f}, "
              f"grid LK {r['ours_grid_ms']:.2f}), DIS ultrafast flow only {r['dis_ultrafast_cpu_ms_median']:.2f} ms, "
              f"OpenCV LK on our {r['grid_points']} grid points {r['opencv_lk_cpu_ms_median']:.2f} ms; "
              f"ours/DIS {r['ratio_ours_to_dis']:.2f}, OpenCV LK/ours {r['ratio_opencv_lk_over_ours']:.2f} "
              f"(/our grid LK {r['ratio_opencv_lk_over_ours_grid']:.2f})")
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.frames:
            rows.append(bench_pair(args.bin, args.frames[0], args.frames[1], None, args, tmp))
        else:
            for size in args.sizes.split(","):
                d = os.path.join(tmp, size)
                subprocess.run([args.bin, "bench", "--synthetic", "--size", size, "--runs", "1",
                                "--save-pair", d], check=True, capture_output=True)
                with open(os.path.join(d, "truth.json")) as f:
                    H = json.load(f)
                args.size_of_pair = size
                rows.append(bench_pair(args.bin, os.path.join(d, "a.png"), os.path.join(d, "b.png"), H, args, tmp))
                if not args.json:
                    print(fmt(rows[-1]), flush=True)
    if args.json:
        print(json.dumps(rows, indent=2))
    elif args.frames:
        print(fmt(rows[0]))


if __name__ == "__main__":
    main()
