//! `replay` end to end: a looming sequence with known time to contact written to a bag by our
//! writer, replayed through the node's Pipeline; τ errors printed and asserted. Plus replays
//! of the independent fixture bags, determinism, missing camera_info and a truncated bag.

mod bag_util;

use std::path::Path;

use flow_docking::app::replay::{GroundTruth, ReplayOptions, replay, tau_errors};
use flow_docking::bag::{Bag, Compression, QosProfile, RosbagWriter, WriteOptions, msgdefs};
use flow_docking::camera::Intrinsics;
use flow_docking::msgs::*;
use flow_docking::params::Params;

/// A smooth, non-periodic-looking wall texture (intensity 0..255) at wall coordinates (m):
/// a sum of oriented sinusoids with wavelengths 4–25 cm, so that the image has gradient
/// energy at every distance of the approach without aliasing.
fn texture(x: f64, y: f64) -> f64 {
    const W: [(f64, f64, f64, f64); 6] = [
        (0.25, 0.3, 0.0, 30.0),
        (0.17, 1.4, 1.0, 26.0),
        (0.11, 2.3, 2.0, 22.0),
        (0.07, 0.8, 0.5, 18.0),
        (0.053, 2.9, 4.0, 14.0),
        (0.041, 1.9, 3.0, 10.0),
    ];
    let mut v = 128.0;
    for (lambda, ang, phase, amp) in W {
        let u = x * f64::cos(ang) + y * f64::sin(ang);
        v += amp * (2.0 * std::f64::consts::PI * u / lambda + phase).sin();
    }
    v.clamp(0.0, 255.0)
}

/// Renders the wall at distance `z` (m) seen by a pinhole camera looking straight at it,
/// optical axis through the wall point (x0, y0), 2×2 supersampled, as rgb8 with a colour cast.
fn render(k: &Intrinsics, z: f64, x0: f64, y0: f64) -> Vec<u8> {
    let (w, h) = (k.width as usize, k.height as usize);
    let mut out = vec![0u8; w * h * 3];
    for py in 0..h {
        for px in 0..w {
            let mut acc = 0.0;
            for sy in 0..2 {
                for sx in 0..2 {
                    let u = px as f64 + (sx as f64 - 0.5) / 2.0;
                    let v = py as f64 + (sy as f64 - 0.5) / 2.0;
                    let wx = x0 + z * (u - k.cx) / k.fx;
                    let wy = y0 + z * (v - k.cy) / k.fy;
                    acc += texture(wx, wy);
                }
            }
            let g = acc / 4.0;
            let i = (py * w + px) * 3;
            out[i] = (g * 0.9 + 10.0).round().clamp(0.0, 255.0) as u8;
            out[i + 1] = g.round() as u8;
            out[i + 2] = (g * 0.8).round() as u8;
        }
    }
    out
}

struct Sequence {
    frames: usize,
}

/// The looming bags are rendered once per test process and shared (read-only) by the tests.
fn shared(with_info: bool) -> &'static Path {
    use std::sync::OnceLock;
    static WITH: OnceLock<tempfile::TempDir> = OnceLock::new();
    static WITHOUT: OnceLock<tempfile::TempDir> = OnceLock::new();
    let cell = if with_info { &WITH } else { &WITHOUT };
    cell.get_or_init(|| {
        let d = tempfile::tempdir().unwrap();
        looming_bag(d.path(), with_info);
        d
    })
    .path()
}

const FRAMES: usize = 90;

/// Camera moving at `speed` toward the wall from `z0`, 30 Hz; bag + gt.csv into `dir`.
fn looming_bag(dir: &Path, with_info: bool) -> Sequence {
    let k = Intrinsics {
        width: 320,
        height: 240,
        fx: 277.0,
        fy: 277.0,
        cx: 159.5,
        cy: 119.5,
        distortion: flow_docking::camera::Distortion::None,
    };
    let (z0, speed, rate, n) = (1.6, 0.25, 30.0, FRAMES);
    let bag = dir.join("looming");
    let mut w = RosbagWriter::create(
        &bag,
        WriteOptions {
            compression: Compression::Zstd,
            chunk_size: 1 << 20,
        },
    )
    .unwrap();
    w.add_topic(
        "/camera/image_raw",
        msgdefs::IMAGE,
        &[QosProfile::sensor_data()],
    )
    .unwrap();
    if with_info {
        w.add_topic(
            "/camera/camera_info",
            msgdefs::CAMERA_INFO,
            &[QosProfile::sensor_data()],
        )
        .unwrap();
    }
    w.add_topic("/odom", msgdefs::ODOMETRY, &[]).unwrap();
    let mut gt = String::from("frame,stamp_s,distance_m,speed_mps,tau_s\n");
    let t0 = 1_750_000_000_000_000_000i64;
    for i in 0..n {
        let t = t0 + (i as f64 * 1e9 / rate).round() as i64;
        let z = z0 - speed * i as f64 / rate;
        let header = Header {
            stamp: Time::from_nanos(t),
            frame_id: "camera_optical".into(),
        };
        let img = Image {
            header: header.clone(),
            height: k.height,
            width: k.width,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: k.width * 3,
            data: render(&k, z, 0.013, -0.021),
        };
        w.write_msg("/camera/image_raw", t + 3_000_000, &img)
            .unwrap();
        if with_info {
            w.write_msg(
                "/camera/camera_info",
                t + 3_100_000,
                &CameraInfo::from_intrinsics(header.clone(), &k),
            )
            .unwrap();
        }
        let od = Odometry {
            header,
            child_frame_id: "base_link".into(),
            twist: TwistWithCovariance {
                twist: Twist::forward(speed),
                ..Default::default()
            },
            ..Default::default()
        };
        w.write_msg("/odom", t + 1_000_000, &od).unwrap();
        gt.push_str(&format!(
            "{i},{}.{:09},{z},{speed},{}\n",
            t / 1_000_000_000,
            t % 1_000_000_000,
            z / speed
        ));
    }
    w.finish().unwrap();
    std::fs::write(dir.join("gt.csv"), gt).unwrap();
    Sequence { frames: n }
}

#[test]
fn looming_sequence_tau_is_recovered() {
    let tmp = tempfile::tempdir().unwrap();
    let data = shared(true);
    let seq = Sequence { frames: FRAMES };
    let bag = Bag::open(data.join("looming")).unwrap();
    let csv = tmp.path().join("replay.csv");
    let opts = ReplayOptions {
        csv: Some(csv.clone()),
        plot: Some(tmp.path().join("replay.png")),
        gt: Some(data.join("gt.csv")),
        no_timing: true,
        ..Default::default()
    };
    let report = replay(&bag, Params::default(), &opts).unwrap();
    println!("{}", report.summary());
    assert_eq!(report.rows.len(), seq.frames);
    assert!(report.frames.read.clean());
    let errors = report.tau_errors.unwrap();
    let (foe, centre) = (errors.foe, errors.centre);
    println!(
        "tau_foe median {:.3} p90 {:.3}; tau_centre median {:.3} p90 {:.3}",
        foe.median, foe.p90, centre.median, centre.p90
    );
    // with a fronto-parallel wall and no rotation both estimators see τ = Z/v
    assert!(
        foe.n * 10 >= foe.of * 8,
        "FOE estimates on ≥ 80 % of evaluated frames: {} of {}",
        foe.n,
        foe.of
    );
    // measured when written: medians 0.009 / 0.008, p90 0.015 / 0.015
    assert!(
        foe.median < 0.05,
        "tau_foe median relative error {}",
        foe.median
    );
    assert!(foe.p90 < 0.10, "tau_foe p90 relative error {}", foe.p90);
    assert!(
        centre.median < 0.05,
        "tau_centre median relative error {}",
        centre.median
    );
    assert!(
        centre.p90 < 0.10,
        "tau_centre p90 relative error {}",
        centre.p90
    );
    assert!(
        std::fs::metadata(tmp.path().join("replay.png"))
            .unwrap()
            .len()
            > 10_000
    );
    // the CSV has one row per image and the header the tools expect
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert!(lines.next().unwrap().starts_with(
        "frame,stamp_s,tau_s,tau_foe_s,tau_centre_s,divergence_foe,divergence_centre,foe_x,foe_y,foe_valid,valid_vectors,cmd_speed"
            .split(",cmd_speed")
            .next()
            .unwrap()
    ));
    assert_eq!(lines.count(), seq.frames);
    // same bag twice → byte-identical CSV (timing column empty), SVG figure too
    let csv2 = tmp.path().join("replay2.csv");
    let opts2 = ReplayOptions {
        csv: Some(csv2.clone()),
        plot: Some(tmp.path().join("replay.svg")),
        ..opts.clone()
    };
    replay(&bag, Params::default(), &opts2).unwrap();
    assert_eq!(std::fs::read(&csv).unwrap(), std::fs::read(&csv2).unwrap());
    assert!(
        std::fs::read_to_string(tmp.path().join("replay.svg"))
            .unwrap()
            .contains("<svg")
    );
    // FLOW_DOCKING_TEST_OUT=dir keeps the figure, CSV and bag for a look
    if let Some(out) = std::env::var_os("FLOW_DOCKING_TEST_OUT") {
        let out = std::path::PathBuf::from(out);
        std::fs::create_dir_all(out.join("looming")).unwrap();
        for f in ["replay.png", "replay.svg", "replay.csv"] {
            std::fs::copy(tmp.path().join(f), out.join(f)).unwrap();
        }
        for f in ["looming/metadata.yaml", "looming/looming_0.mcap", "gt.csv"] {
            std::fs::copy(data.join(f), out.join(f)).unwrap();
        }
    }
    // the summary errors agree with recomputing them from the rows
    let gt = GroundTruth::load(&data.join("gt.csv")).unwrap();
    assert_eq!(tau_errors(&report.rows, &gt), errors);
}

#[test]
fn missing_camera_info_falls_back_to_parameters() {
    let data = shared(false);
    let seq = Sequence { frames: FRAMES };
    let bag = Bag::open(data.join("looming")).unwrap();
    let mut p = Params::default();
    // the true camera: 320 px wide, fx = 277 → hfov = 2·atan(160/277)
    p.set(
        "camera.hfov",
        &flow_docking::params::ParamValue::Double(2.0 * (160.0f64 / 277.0).atan().to_degrees()),
    )
    .unwrap();
    let opts = ReplayOptions {
        gt: Some(data.join("gt.csv")),
        ..Default::default()
    };
    let report = replay(&bag, p, &opts).unwrap();
    assert_eq!(report.rows.len(), seq.frames);
    assert!(report.topics.camera_info.is_none());
    println!("{}", report.summary());
    let foe = report.tau_errors.unwrap().foe;
    assert!(
        foe.median < 0.05,
        "with the right hfov the fallback camera is exact: {}",
        foe.median
    );
}

#[test]
fn fixture_bags_replay_every_image() {
    for (name, images) in [
        ("mcap_rgb8", 4),
        ("mcap_zstd_mono8", 5),
        ("sqlite_rgb8", 3),
        ("sqlite_png", 3),
    ] {
        let bag = Bag::open(bag_util::fixtures().join("bags").join(name)).unwrap();
        let r = replay(&bag, Params::default(), &ReplayOptions::default()).unwrap();
        assert_eq!(r.rows.len(), images, "{name}");
        assert_eq!(r.frames.decode_errors, 0, "{name}");
        assert!(r.topics.camera_info.is_some(), "{name}");
        for (i, row) in r.rows.iter().enumerate() {
            assert_eq!(row.frame, i);
        }
    }
}

#[test]
fn truncated_bag_replays_its_readable_part() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = Sequence { frames: FRAMES };
    let src = shared(true).join("looming");
    std::fs::create_dir(tmp.path().join("looming")).unwrap();
    for f in ["metadata.yaml", "looming_0.mcap"] {
        std::fs::copy(src.join(f), tmp.path().join("looming").join(f)).unwrap();
    }
    let p = tmp.path().join("looming/looming_0.mcap");
    let len = std::fs::metadata(&p).unwrap().len();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&p)
        .unwrap()
        .set_len(len / 2)
        .unwrap();
    let bag = Bag::open(tmp.path().join("looming")).unwrap();
    let r = replay(&bag, Params::default(), &ReplayOptions::default()).unwrap();
    assert!(r.frames.read.truncated);
    assert!(
        r.rows.len() > 10 && r.rows.len() < seq.frames,
        "{}",
        r.rows.len()
    );
    assert!(r.summary().contains("truncated"));
}

#[test]
fn cli_replay_with_ros_args() {
    let tmp = tempfile::tempdir().unwrap();
    let csv = tmp.path().join("o.csv");
    let params = tmp.path().join("p.yaml");
    std::fs::write(&params, "/**:\n  ros__parameters:\n    gain: 0.2\n").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_flow_docking"))
        .arg("replay")
        .arg(bag_util::fixtures().join("bags/mcap_zstd_mono8"))
        .arg("--csv")
        .arg(&csv)
        .args(["--quiet", "--no-timing", "--params-file"])
        .arg(&params)
        .args(["--ros-args", "-p", "max_speed:=0.3"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("frames 5"), "{stdout}");
    assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), 6);
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_flow_docking"))
        .arg("replay")
        .arg(bag_util::fixtures().join("bags/mcap_zstd_mono8"))
        .args(["--ros-args", "-p", "max_speed:=-5"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("max_speed"));
}

/// Throughput at 640×480 (printed, not asserted: timing belongs to benchmarks):
/// `cargo test --release --test bag_replay throughput -- --ignored --nocapture`
#[test]
#[ignore = "measurement, run by hand"]
fn throughput_640x480() {
    let tmp = tempfile::tempdir().unwrap();
    let k = Intrinsics {
        width: 640,
        height: 480,
        fx: 554.0,
        fy: 554.0,
        cx: 319.5,
        cy: 239.5,
        distortion: flow_docking::camera::Distortion::None,
    };
    let n = 90;
    let mut results = Vec::new();
    for (name, c) in [("none", Compression::None), ("zstd", Compression::Zstd)] {
        let dir = tmp.path().join(name);
        let mut w = RosbagWriter::create(
            &dir,
            WriteOptions {
                compression: c,
                chunk_size: 768 * 1024,
            },
        )
        .unwrap();
        w.add_topic("/camera/image_raw", msgdefs::IMAGE, &[])
            .unwrap();
        w.add_topic("/camera/camera_info", msgdefs::CAMERA_INFO, &[])
            .unwrap();
        let t_write = std::time::Instant::now();
        for i in 0..n {
            let t = 1_000_000_000i64 + i as i64 * 33_333_333;
            let header = Header {
                stamp: Time::from_nanos(t),
                frame_id: "c".into(),
            };
            let img = Image {
                header: header.clone(),
                height: 480,
                width: 640,
                encoding: "rgb8".into(),
                is_bigendian: 0,
                step: 1920,
                data: render(&k, 1.6 - 0.25 * i as f64 / 30.0, 0.0, 0.0),
            };
            w.write_msg("/camera/image_raw", t, &img).unwrap();
            w.write_msg(
                "/camera/camera_info",
                t + 1,
                &CameraInfo::from_intrinsics(header, &k),
            )
            .unwrap();
        }
        w.finish().unwrap();
        let _ = t_write;
        let bag = Bag::open(&dir).unwrap();
        let mut reads = Vec::new();
        for _ in 0..3 {
            reads.push(
                flow_docking::app::replay::read_only(&bag, &ReplayOptions::default())
                    .unwrap()
                    .frames_per_s(),
            );
        }
        reads.sort_by(f64::total_cmp);
        let t = std::time::Instant::now();
        let r = replay(&bag, Params::default(), &ReplayOptions::default()).unwrap();
        let replay_fps = r.rows.len() as f64 / t.elapsed().as_secs_f64();
        let size = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().metadata().unwrap().len())
            .sum::<u64>();
        results.push(format!(
            "640x480 rgb8, {n} frames, compression {name} ({:.1} MB): read+decode median {:.0} frames/s; replay {:.1} frames/s (pipeline mean {:.2} ms/frame)",
            size as f64 / 1e6,
            reads[1],
            replay_fps,
            r.mean_process_ms
        ));
    }
    for r in results {
        println!("{r}");
    }
}

/// Unknown encodings, wrong steps and corrupt messages: counted and reported per message, the
/// replay goes on with the readable frames and never moves the robot on a bad one.
#[test]
fn bad_messages_are_reported_and_skipped() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bad");
    let k = Intrinsics {
        width: 64,
        height: 48,
        fx: 55.0,
        fy: 55.0,
        cx: 31.5,
        cy: 23.5,
        distortion: flow_docking::camera::Distortion::None,
    };
    let mut w = RosbagWriter::create(&dir, WriteOptions::default()).unwrap();
    w.add_topic("/cam/image_raw", msgdefs::IMAGE, &[]).unwrap();
    w.add_topic("/cam/camera_info", msgdefs::CAMERA_INFO, &[])
        .unwrap();
    for i in 0..10i64 {
        let t = 5_000_000_000 + i * 50_000_000;
        let header = Header {
            stamp: Time::from_nanos(t),
            frame_id: "c".into(),
        };
        if i == 3 {
            // not CDR at all
            w.write("/cam/image_raw", t, &[0x00, 0x03, 0x00, 0x00, 1, 2, 3])
                .unwrap();
            continue;
        }
        let (encoding, step) = match i {
            5 => ("weird16", 128),
            7 => ("mono8", 10), // step shorter than a row
            _ => ("mono8", 64),
        };
        let img = Image {
            header: header.clone(),
            height: 48,
            width: 64,
            encoding: encoding.into(),
            is_bigendian: 0,
            step,
            data: (0..48 * step as usize).map(|p| (p % 251) as u8).collect(),
        };
        w.write_msg("/cam/image_raw", t, &img).unwrap();
        w.write_msg(
            "/cam/camera_info",
            t + 1,
            &CameraInfo::from_intrinsics(header, &k),
        )
        .unwrap();
    }
    w.finish().unwrap();
    let bag = Bag::open(&dir).unwrap();
    let r = replay(&bag, Params::default(), &ReplayOptions::default()).unwrap();
    assert_eq!(r.frames.decode_errors, 1);
    assert_eq!(r.rows.len(), 9);
    for row in &r.rows {
        if row.stamp_ns == 5_250_000_000 || row.stamp_ns == 5_350_000_000 {
            assert!(
                row.warning.is_some(),
                "frame at {} ns must carry a warning",
                row.stamp_ns
            );
            assert_eq!(row.cmd_speed, 0.0);
        }
    }
    let s = r.summary();
    assert!(s.contains("1 undecodable images"), "{s}");
}

/// The project's renderer (`flow_docking render looming_wall`: textured wall, 3 cm/frame from
/// 3 m at 10 Hz, small yaw/pitch jitter, sensor noise) into a bag through the renderer's bag
/// sink, replayed against its gt.csv.
#[test]
fn rendered_looming_wall_replay() {
    use flow_docking::app::render::{FrameEncoding, RenderArgs, run_with_sink};
    let tmp = tempfile::tempdir().unwrap();
    let args = RenderArgs {
        scenario: "looming_wall".into(),
        out: tmp.path().to_path_buf(),
        frames: Some(60),
        size: Some((320, 240)),
        seed: 3,
        fps: None,
        encoding: FrameEncoding::Rgb8,
        ..Default::default()
    };
    let mut sink = flow_docking::app::render_bag::BagSink::create(&tmp.path().join("bag")).unwrap();
    run_with_sink(&args, Some(&mut sink)).unwrap();
    let bag = Bag::open(tmp.path().join("bag")).unwrap();
    let opts = ReplayOptions {
        gt: Some(tmp.path().join("gt.csv")),
        plot: Some(tmp.path().join("replay.png")),
        ..Default::default()
    };
    let r = replay(&bag, Params::default(), &opts).unwrap();
    println!("{}", r.summary());
    assert_eq!(r.rows.len(), 60);
    let errors = r.tau_errors.unwrap();
    let (foe, centre) = (errors.foe, errors.centre);
    // measured when written (60 frames, seed 3): see the printed summary in the report
    assert!(foe.n * 10 >= foe.of * 9, "{} of {}", foe.n, foe.of);
    assert!(
        foe.median < 0.06 && foe.p90 < 0.15,
        "tau_foe errors {foe:?}"
    );
    assert!(centre.median < 0.08, "tau_centre errors {centre:?}");
    if let Some(out) = std::env::var_os("FLOW_DOCKING_TEST_OUT") {
        std::fs::create_dir_all(&out).unwrap();
        std::fs::copy(
            tmp.path().join("replay.png"),
            std::path::Path::new(&out).join("rendered_replay.png"),
        )
        .unwrap();
    }
}

/// Every encoding the decoder knows, written to a bag as a real driver would send it (padded
/// rows, both byte orders, Bayer mosaics, NV12/NV21 with their chroma plane), replayed: no
/// frame is rejected, and each frame read back from the bag decodes to the scene's grey
/// (BT.601 luma of its colour).
#[test]
fn every_supported_encoding_replays_and_decodes() {
    use flow_docking::bag::frames::{FrameReader, select_topics};
    use flow_docking::vision::GreyImage;
    use flow_docking::vision::decode::decode_into;
    const W: usize = 64;
    const H: usize = 48;
    let k = Intrinsics {
        width: W as u32,
        height: H as u32,
        fx: 55.0,
        fy: 55.0,
        cx: 31.5,
        cy: 23.5,
        distortion: flow_docking::camera::Distortion::None,
    };
    // The scene: the wall texture with a colour cast.
    let rgb = |x: usize, y: usize| -> [u8; 3] {
        let g = texture(x as f64 * 0.004, y as f64 * 0.004);
        [
            (g * 0.9 + 10.0).round() as u8,
            g.round() as u8,
            (g * 0.8).round() as u8,
        ]
    };
    let luma = |c: [u8; 3]| 0.299 * c[0] as f32 + 0.587 * c[1] as f32 + 0.114 * c[2] as f32;
    let y8 = move |x: usize, y: usize| luma(rgb(x, y)).round() as u8;
    let put16 = |d: &mut Vec<u8>, v: u16, big: bool| {
        d.extend_from_slice(&if big {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        })
    };
    // (encoding, is_bigendian, step, data, max |error| against the scene's luma inside and on
    // the border)
    let mut frames: Vec<(&str, bool, usize, Vec<u8>, (f32, f32))> = Vec::new();
    let pad = 5;
    // Packed formats: one pixel → bytes; rows padded with junk.
    type Px = Box<dyn Fn(usize, usize, &mut Vec<u8>)>;
    let packed: Vec<(&str, bool, usize, Px, f32)> = vec![
        (
            "mono8",
            false,
            1,
            Box::new(move |x, y, d| d.push(y8(x, y))),
            0.5,
        ),
        (
            "mono16",
            true,
            2,
            Box::new(move |x, y, d| put16(d, y8(x, y) as u16 * 257, true)),
            0.5,
        ),
        (
            "rgb8",
            false,
            3,
            Box::new(move |x, y, d| d.extend(rgb(x, y))),
            1e-3,
        ),
        (
            "bgra8",
            false,
            4,
            Box::new(move |x, y, d| {
                let [r, g, b] = rgb(x, y);
                d.extend([b, g, r, 255]);
            }),
            1e-3,
        ),
        (
            "rgb16",
            false,
            6,
            Box::new(move |x, y, d| {
                for c in rgb(x, y) {
                    put16(d, c as u16 * 257, false);
                }
            }),
            1e-3,
        ),
        (
            "bgra16",
            true,
            8,
            Box::new(move |x, y, d| {
                let [r, g, b] = rgb(x, y);
                for c in [b, g, r, 255] {
                    put16(d, c as u16 * 257, true);
                }
            }),
            1e-3,
        ),
    ];
    for (enc, big, bpp, px, tol) in packed {
        let step = W * bpp + pad;
        let mut d = Vec::with_capacity(step * H);
        for y in 0..H {
            for x in 0..W {
                px(x, y, &mut d);
            }
            d.resize((y + 1) * step, 0xEE);
        }
        frames.push((enc, big, step, d, (tol, tol)));
    }
    // YUYV (Y0 U Y1 V), neutral chroma.
    let mut d = Vec::new();
    for y in 0..H {
        for x in 0..W {
            d.push(y8(x, y));
            d.push(128);
        }
    }
    frames.push(("yuyv", false, 2 * W, d, (0.5, 0.5)));
    // NV12 / NV21: the Y plane, then ⌈H/2⌉ interleaved chroma rows of the same step.
    for enc in ["nv12", "nv21"] {
        let step = W + pad;
        let mut d = vec![0xEEu8; step * (H + H.div_ceil(2))];
        for y in 0..H {
            for x in 0..W {
                d[y * step + x] = y8(x, y);
            }
        }
        d[step * H..].fill(128);
        frames.push((enc, false, step, d, (0.5, 0.5)));
    }
    // Bayer: each pixel samples its quad position's channel. The grey is a luma-weighted 3×3
    // average of the mosaic (see vision::decode::bayer_into), so inside it differs from the
    // pixel's own luma by the texture's local curvature (a few grey levels here), on the
    // border by up to one pixel's change of each channel.
    for (enc, big) in [
        ("bayer_rggb8", false),
        ("bayer_bggr8", false),
        ("bayer_gbrg8", false),
        ("bayer_grbg8", false),
        ("bayer_rggb16", true),
        ("bayer_gbrg16", false),
    ] {
        let pattern = &enc[6..10];
        let bits16 = enc.ends_with("16");
        let bps = if bits16 { 2 } else { 1 };
        let step = W * bps + pad;
        let mut d = Vec::with_capacity(step * H);
        for y in 0..H {
            for x in 0..W {
                let colour = pattern.as_bytes()[2 * (y & 1) + (x & 1)];
                let c = rgb(x, y);
                let v = match colour {
                    b'r' => c[0],
                    b'g' => c[1],
                    _ => c[2],
                };
                if bits16 {
                    put16(&mut d, v as u16 * 257, big);
                } else {
                    d.push(v);
                }
            }
            d.resize((y + 1) * step, 0xEE);
        }
        // Measured when written: inside 2.8–3.1, on the border 9.3–10.1 (the reflection takes
        // a colour from the inner neighbour, and the texture changes up to ~10 levels/px).
        frames.push((enc, big, step, d, (4.0, 12.0)));
    }

    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("encodings");
    let mut w = RosbagWriter::create(&dir, WriteOptions::default()).unwrap();
    w.add_topic("/cam/image_raw", msgdefs::IMAGE, &[]).unwrap();
    w.add_topic("/cam/camera_info", msgdefs::CAMERA_INFO, &[])
        .unwrap();
    for (i, (enc, big, step, data, _)) in frames.iter().enumerate() {
        let t = 5_000_000_000 + i as i64 * 50_000_000;
        let header = Header {
            stamp: Time::from_nanos(t),
            frame_id: "c".into(),
        };
        let img = Image {
            header: header.clone(),
            height: H as u32,
            width: W as u32,
            encoding: enc.to_string(),
            is_bigendian: *big as u8,
            step: *step as u32,
            data: data.clone(),
        };
        w.write_msg("/cam/image_raw", t, &img).unwrap();
        w.write_msg(
            "/cam/camera_info",
            t + 1,
            &CameraInfo::from_intrinsics(header, &k),
        )
        .unwrap();
    }
    w.finish().unwrap();

    let bag = Bag::open(&dir).unwrap();
    let r = replay(&bag, Params::default(), &ReplayOptions::default()).unwrap();
    assert_eq!(r.frames.decode_errors, 0);
    assert_eq!(r.rows.len(), frames.len());
    for (row, f) in r.rows.iter().zip(&frames) {
        let warning = row.warning.as_deref().unwrap_or("");
        assert!(!warning.contains("image rejected"), "{}: {warning}", f.0);
    }

    let sel = select_topics(&bag, None, None, None).unwrap();
    let reader = FrameReader::new(&bag, sel).unwrap();
    let mut grey = GreyImage::default();
    let mut n = 0;
    for (bf, (enc, big, step, data, tol)) in reader.zip(&frames) {
        n += 1;
        let im = &bf.image;
        assert_eq!(
            (&*im.encoding, im.is_bigendian, im.step as usize, &im.data),
            (*enc, *big, *step, data),
            "the bag carries the frame unchanged"
        );
        decode_into(
            im.width,
            im.height,
            &im.encoding,
            im.is_bigendian,
            im.step,
            &im.data,
            &mut grey,
        )
        .unwrap_or_else(|e| panic!("{enc}: {e}"));
        assert_eq!((grey.width, grey.height), (W, H));
        // Largest error inside and on the first/last row and column.
        let (mut inner, mut border) = (0.0f32, 0.0f32);
        for y in 0..H {
            for x in 0..W {
                let e = (grey.get(x, y) - luma(rgb(x, y))).abs();
                if x == 0 || y == 0 || x == W - 1 || y == H - 1 {
                    border = flow_docking::stats::max_or_nan([border as f64, e as f64]) as f32;
                } else {
                    inner = flow_docking::stats::max_or_nan([inner as f64, e as f64]) as f32;
                }
            }
        }
        println!("{enc:>13}: largest |grey − luma| inside {inner:.3}, on the border {border:.3}");
        assert!(
            inner <= tol.0 && border <= tol.1,
            "{enc}: {inner}, {border} > {tol:?}"
        );
    }
    assert_eq!(n, frames.len());
}
