//! Fuzz harnesses: one function per untrusted input the node reads, shared by the libFuzzer
//! targets in `fuzz/` and by `tests/fuzz_regressions.rs` (which replays every committed corpus
//! and regression file through the same functions on every `cargo test`).
//!
//! Each harness takes arbitrary bytes, maps them onto the input (an image message, a CDR
//! message, a bag file, command-line arguments, a params file, a frame sequence) and checks
//! the properties that must hold for *any* input — beyond "does not panic":
//! - decoded images have the declared size and finite intensities in 0..=255;
//! - a params file or `--ros-args` that is accepted yields parameters that validate;
//! - every command the pipeline returns is finite, within `[0, max_speed]` (or `[−max_speed,
//!   max_speed]` with `allow_reverse`), and exactly zero outside `approaching`.
//!
//! A violated property panics (that is what the fuzzer reports). Not part of the public API.

use crate::camera::Intrinsics;
use crate::control::{Command, DockState};
use crate::params::Params;
use crate::pipeline::{Frame, FrameImage, Pipeline};
use crate::vision::GreyImage;

/// Encodings the image harness chooses from (all the decoder knows plus some it must refuse).
pub const ENCODINGS: &[&str] = &[
    "mono8",
    "mono16",
    "rgb8",
    "bgr8",
    "rgba8",
    "bgra8",
    "uyvy",
    "yuyv",
    "yuv422",
    "yuv422_yuy2",
    "8UC1",
    "16UC1",
    "8UC3",
    "bayer_rggb8",
    "32FC1",
    "",
    "MONO8",
    "jpeg",
    // Appended (the seeds' first bytes above keep their encodings).
    "bayer_bggr8",
    "bayer_gbrg8",
    "bayer_grbg8",
    "bayer_rggb16",
    "bayer_bggr16",
    "bayer_gbrg16",
    "bayer_grbg16",
    "rgb16",
    "bgr16",
    "rgba16",
    "bgra16",
    "nv12",
    "nv21",
    "nv24",
];

/// Little byte reader; past the end it yields zeros (so every input is a valid program).
struct Bytes<'a> {
    d: &'a [u8],
    i: usize,
}

impl<'a> Bytes<'a> {
    fn new(d: &'a [u8]) -> Self {
        Self { d, i: 0 }
    }
    fn u8(&mut self) -> u8 {
        let v = self.d.get(self.i).copied().unwrap_or(0);
        self.i += 1;
        v
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes([self.u8(), self.u8(), self.u8(), self.u8()])
    }
    fn f64(&mut self) -> f64 {
        let mut b = [0u8; 8];
        for x in &mut b {
            *x = self.u8();
        }
        f64::from_le_bytes(b)
    }
    fn take(&mut self, n: usize) -> &'a [u8] {
        let s = self.i.min(self.d.len());
        let e = (s + n).min(self.d.len());
        self.i = s + n;
        &self.d[s..e]
    }
    fn rest(&mut self) -> &'a [u8] {
        let s = self.i.min(self.d.len());
        self.i = self.d.len();
        &self.d[s..]
    }
}

fn check_grey(img: &GreyImage, w: u32, h: u32) {
    assert_eq!(
        (img.width, img.height),
        (w as usize, h as usize),
        "decoded size differs from the header"
    );
    assert_eq!(
        img.data.len(),
        img.width * img.height,
        "decoded buffer length"
    );
    assert!(
        img.data
            .iter()
            .all(|v| v.is_finite() && (0.0..=255.0).contains(v)),
        "intensity outside 0..=255"
    );
}

/// `vision::decode::decode_into` with arbitrary width, height, step, encoding, endianness and
/// data length. Layout: `[enc u8][flags u8][w u16][h u16][step u32 | derived] data…`.
pub fn image_decode(data: &[u8]) {
    let mut b = Bytes::new(data);
    let enc = ENCODINGS[b.u8() as usize % ENCODINGS.len()];
    let flags = b.u8();
    // Mostly small sizes (so the data can match), sometimes anything.
    let (w, h) = if flags & 0x80 != 0 {
        (b.u32(), b.u32())
    } else {
        ((b.u16() % 64) as u32, (b.u16() % 64) as u32)
    };
    let step = match flags & 0x3 {
        0 => b.u32(),
        1 => w.wrapping_mul(
            crate::vision::decode::Layout::from_encoding(enc)
                .map_or(1, |l| l.bytes_per_pixel() as u32),
        ),
        2 => w.wrapping_mul(4).wrapping_add(b.u8() as u32),
        _ => u32::MAX - b.u8() as u32,
    };
    let px = b.rest();
    let mut out = GreyImage::default();
    let before = out.clone();
    match crate::vision::decode::decode_into(w, h, enc, flags & 0x4 != 0, step, px, &mut out) {
        Ok(()) => check_grey(&out, w, h),
        Err(_) => assert_eq!(out, before, "decode_into changed its output on error"),
    }
}

/// CDR decoding of every message type the node or the bag reader deserialises, followed by
/// what the node does with it (image decode, intrinsics, parameter conversion and set).
/// First byte selects the type; the rest is the serialized message (header + body).
pub fn cdr_messages(data: &[u8]) {
    use crate::bag::cdr::decode;
    use crate::msgs::*;
    use ros2_client::rcl_interfaces as rcl;
    let Some((&sel, msg)) = data.split_first() else {
        return;
    };
    match sel % 10 {
        0 => {
            if let Ok(m) = decode::<Image>(msg) {
                let mut out = GreyImage::default();
                if crate::vision::decode::decode_into(
                    m.width,
                    m.height,
                    &m.encoding,
                    m.is_bigendian != 0,
                    m.step,
                    &m.data,
                    &mut out,
                )
                .is_ok()
                {
                    check_grey(&out, m.width, m.height);
                }
                let again = crate::bag::cdr::encode(&m).expect("a decoded Image re-encodes");
                let back: Image = decode(&again).expect("a re-encoded Image decodes");
                assert_eq!(back.data, m.data);
            }
        }
        1 => {
            if let Ok(m) = decode::<CompressedImage>(msg) {
                // The node decodes PNG/JPEG; only tiny payloads to keep the fuzzer fast.
                if m.data.len() < 4096 {
                    if let Ok(r) = crate::bag::frames::RawImage::from_compressed(&m) {
                        if r.width as u64 * r.height as u64 <= 1 << 20 {
                            let mut out = GreyImage::default();
                            let _ = crate::vision::decode::decode_into(
                                r.width,
                                r.height,
                                &r.encoding,
                                r.is_bigendian,
                                r.step,
                                &r.data,
                                &mut out,
                            );
                        }
                    }
                }
            }
        }
        2 => {
            if let Ok(m) = decode::<CameraInfo>(msg) {
                if let Ok(k) = m.intrinsics() {
                    assert!(
                        k.validate().is_ok(),
                        "CameraInfo::intrinsics returned invalid intrinsics {k:?}"
                    );
                }
            }
        }
        3 => {
            let _ = decode::<Odometry>(msg);
        }
        4 => {
            if let Ok(req) = decode::<rcl::SetParametersRequest>(msg) {
                let mut p = Params::default();
                for rp in &req.parameter {
                    if let Ok(v) = crate::ros::params_service::from_ros(&rp.value) {
                        if p.set_at_runtime(&rp.name, &v).is_ok() {
                            assert!(
                                p.validate().is_ok(),
                                "set_at_runtime accepted {}={v:?} but validate fails",
                                rp.name
                            );
                        }
                    }
                }
            }
        }
        5 => {
            let _ = decode::<rcl::GetParametersRequest>(msg);
        }
        6 => {
            let _ = decode::<rcl::ListParametersRequest>(msg);
        }
        7 => {
            let _ = decode::<rcl::DescribeParametersRequest>(msg);
        }
        8 => {
            let _ = decode::<rcl::GetParameterTypesRequest>(msg);
        }
        _ => {
            let _ = decode::<Clock>(msg);
            let _ = decode::<TriggerRequest>(msg);
        }
    }
}

/// A bag file with arbitrary content: written to a private temporary file (named `.mcap` or
/// `.db3` by the first byte), opened, its camera frames read and decoded. Truncated and
/// corrupted files must give errors or skipped messages, never a panic or a hang.
pub fn bag_file(data: &[u8]) {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let Some((&sel, body)) = data.split_first() else {
        return;
    };
    let dir = std::env::temp_dir().join(format!(
        "flow_docking_fuzz_bag_{}_{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    if std::fs::create_dir_all(&dir).is_err() {
        return;
    }
    let file = dir.join(if sel & 1 == 0 {
        "fuzz.mcap"
    } else {
        "fuzz.db3"
    });
    if std::fs::write(&file, body).is_ok() {
        read_bag_fully(&file);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Opens a bag, selects its camera topics and decodes every frame (used by [`bag_file`]).
pub fn read_bag_fully(path: &std::path::Path) {
    let Ok(bag) = crate::bag::Bag::open(path) else {
        return;
    };
    if let Ok(msgs) = bag.messages(&[]) {
        for m in msgs.take(10_000) {
            let _ = crate::bag::decode::decode(&m);
        }
    }
    let Ok(sel) = crate::bag::frames::select_topics(&bag, None, None, None) else {
        return;
    };
    let Ok(reader) = crate::bag::frames::FrameReader::new(&bag, sel) else {
        return;
    };
    let mut grey = GreyImage::default();
    for f in reader.take(1000) {
        let r = &f.image;
        if crate::vision::decode::decode_into(
            r.width,
            r.height,
            &r.encoding,
            r.is_bigendian,
            r.step,
            &r.data,
            &mut grey,
        )
        .is_ok()
        {
            check_grey(&grey, r.width, r.height);
        }
    }
}

/// `--ros-args` parsing with arbitrary arguments and environment. Arguments are the input
/// split at NUL bytes (up to the first `\x01`); after it, `NAME=VALUE` lines are the
/// environment. An accepted command line yields parameters that validate.
pub fn ros_args(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let (args, env) = text.split_once('\u{1}').unwrap_or((&text, ""));
    let args: Vec<String> = args.split('\0').map(str::to_string).collect();
    let env: Vec<(String, String)> = env
        .lines()
        .filter_map(|l| {
            l.split_once('=')
                .map(|(a, b)| (a.to_string(), b.to_string()))
        })
        .collect();
    let lookup = |k: &str| env.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone());
    if let Ok(r) = crate::ros::args::RosArgs::parse(&args, &lookup, Params::default()) {
        assert!(
            r.params.validate().is_ok(),
            "accepted --ros-args give invalid parameters"
        );
        let _ = r.fully_qualified_name();
        let _ = r.resolve("cmd_vel");
        let _ = r.resolve("~/start");
    }
}

/// `Params::apply_yaml` on arbitrary text; accepted files give valid parameters, and a
/// refused file leaves the parameters untouched.
pub fn params_yaml(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let mut p = Params::default();
    match p.apply_yaml(text, "flow_docking", "/") {
        Ok(_) => {
            assert!(
                p.validate().is_ok(),
                "accepted params file gives invalid parameters"
            );
            // What we accept we can write back and read again identically.
            let mut q = Params::default();
            q.apply_yaml(&p.to_yaml(), "flow_docking", "/")
                .expect("to_yaml output re-parses");
            assert_eq!(p, q, "to_yaml round trip");
        }
        Err(_) => assert_eq!(
            p,
            Params::default(),
            "a refused params file changed parameters"
        ),
    }
}

/// Checks one command against the safety properties (see the module docs).
pub fn check_command(c: &Command, p: &Params, state_after: DockState) {
    assert!(c.speed.is_finite(), "non-finite command {c:?}");
    assert!(
        c.stamp.is_finite() || c.speed == 0.0,
        "moving command with a non-finite stamp {c:?}"
    );
    let lo = if p.allow_reverse { -p.max_speed } else { 0.0 };
    assert!(
        c.speed >= lo - 1e-12 && c.speed <= p.max_speed + 1e-12,
        "command {} outside [{lo}, {}]",
        c.speed,
        p.max_speed
    );
    if c.state != DockState::Approaching || state_after != DockState::Approaching {
        assert_eq!(c.speed, 0.0, "non-zero command outside approaching: {c:?}");
    }
    if let Some(z) = c.standoff_estimate {
        assert!(!z.is_nan(), "NaN stand-off estimate");
    }
}

/// `Pipeline::on_frame` with arbitrary Raw frames, intrinsics, stamps, speeds, ticks, run-time
/// parameter changes and start/stop, every output checked with [`check_command`].
///
/// Layout: one op byte then its operands, repeated. Images are at most 48×48 (throughput).
pub fn pipeline_frames(data: &[u8]) {
    let mut b = Bytes::new(data);
    let mut params = Params::default();
    params.autostart = b.u8() & 1 == 1;
    let mut pipe = Pipeline::new(params.clone()).expect("default parameters are valid");
    let mut t = 0.0f64;
    let mut ops = 0;
    while b.i < b.d.len() && ops < 64 {
        ops += 1;
        let op = b.u8();
        match op % 8 {
            0 | 1 | 2 => {
                // A frame.
                let dt_sel = b.u8();
                t = match dt_sel % 8 {
                    0 => b.f64(),
                    1 => t - 0.1,
                    2 => t,
                    3 => t + 10.0,
                    _ => t + (dt_sel as f64) / 1000.0,
                };
                let enc = ENCODINGS[b.u8() as usize % 8];
                let w = (b.u8() % 49) as u32;
                let h = (b.u8() % 49) as u32;
                let bpp = crate::vision::decode::Layout::from_encoding(enc)
                    .map_or(1, |l| l.bytes_per_pixel() as u32);
                let step = if b.u8() & 1 == 0 {
                    w * bpp
                } else {
                    b.u16() as u32
                };
                let len = (step as usize * h as usize).min(48 * 48 * 4);
                let fill = b.u8();
                let src = b.take(len.min(256));
                // Pixels: the given bytes tiled (+ a ramp) to the full length.
                let px: Vec<u8> = (0..len)
                    .map(|i| {
                        if src.is_empty() {
                            fill
                        } else {
                            src[i % src.len()].wrapping_add((i / 7) as u8 & fill)
                        }
                    })
                    .collect();
                let k = match b.u8() % 4 {
                    0 => None,
                    1 => Some(Intrinsics::from_hfov(w, h, 1.0)),
                    2 => Some(Intrinsics {
                        width: b.u16() as u32,
                        height: b.u16() as u32,
                        fx: b.f64(),
                        fy: b.f64(),
                        cx: b.f64(),
                        cy: b.f64(),
                        distortion: crate::camera::Distortion::None,
                    }),
                    _ => Some(Intrinsics::from_hfov(w * 2, h * 2, 1.0)),
                };
                let speed = match b.u8() % 4 {
                    0 => None,
                    1 => Some(b.f64()),
                    _ => Some(pipe.last_command().speed),
                };
                let frame = Frame {
                    stamp: t,
                    image: FrameImage::Raw {
                        width: w,
                        height: h,
                        encoding: enc,
                        is_bigendian: false,
                        step,
                        data: &px,
                    },
                    intrinsics: k,
                    measured_speed: speed,
                };
                let out = pipe.on_frame(&frame);
                check_command(&out.command, pipe.params(), pipe.state());
            }
            3 => {
                let now = if b.u8() & 1 == 0 {
                    t + b.u8() as f64 / 50.0
                } else {
                    b.f64()
                };
                if let Some(c) = pipe.on_tick(now) {
                    check_command(&c, pipe.params(), pipe.state());
                    assert_eq!(c.speed, 0.0, "watchdog returned a moving command");
                }
            }
            4 => {
                let c = pipe.start(t);
                check_command(&c, pipe.params(), pipe.state());
            }
            5 => {
                let c = pipe.stop(t);
                assert_eq!(c.speed, 0.0);
                assert_eq!(pipe.state(), DockState::Idle);
            }
            _ => {
                // A run-time parameter change (value as text, as `ros2 param set` does).
                let specs = Params::specs();
                let s = &specs[b.u8() as usize % specs.len()];
                let text = match b.u8() % 6 {
                    0 => "nan".to_string(),
                    1 => ".inf".to_string(),
                    2 => "-1e308".to_string(),
                    3 => format!("{}", b.f64()),
                    4 => format!("{}", b.u16() as i16),
                    _ => String::from_utf8_lossy(b.take(8)).into_owned(),
                };
                let mut p = pipe.params().clone();
                if let Ok(v) = Params::parse_value(s.name, &text) {
                    if p.set_at_runtime(s.name, &v).is_ok() {
                        let _ = pipe.set_params(p);
                    }
                }
                assert!(pipe.params().validate().is_ok());
            }
        }
    }
}
