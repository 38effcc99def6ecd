//! The fuzz targets' CI smoke run: every committed seed (`fuzz/corpus/<target>/`) and every
//! crash input kept as a regression (`fuzz/regressions/<target>/`) through the same harness
//! functions the libFuzzer targets call (`flow_docking::fuzzing`), plus a few seconds of
//! proptest-generated inputs per harness.
//!
//! `cargo test --release --test fuzz_regressions -- --ignored write_seeds` regenerates the
//! seed corpora from valid messages, bags and files made by the crate itself.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};

use flow_docking::fuzzing;
use proptest::prelude::*;

/// The system allocator, recording the largest single request per thread: a kept crash input
/// that once made a reader reserve gigabytes (a corrupt length field) must not abort, and must
/// not *succeed* in reserving it either (on a machine with the memory it would pass unseen).
struct LargestAllocation;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|m| m.set(m.get().max(size)));
}

// SAFETY: every call is forwarded unchanged to `System`; `note` neither allocates nor panics.
unsafe impl GlobalAlloc for LargestAllocation {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: LargestAllocation = LargestAllocation;

/// Largest single allocation any committed input may cause (the inputs are ≤ 40 KB).
const MAX_ALLOCATION: usize = 256 << 20;

type Harness = fn(&[u8]);

const TARGETS: &[(&str, Harness)] = &[
    ("image_decode", fuzzing::image_decode),
    ("cdr_messages", fuzzing::cdr_messages),
    ("bag_file", fuzzing::bag_file),
    ("ros_args", fuzzing::ros_args),
    ("params_yaml", fuzzing::params_yaml),
    ("pipeline_frames", fuzzing::pipeline_frames),
];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|r| {
            r.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn committed_corpora_and_regressions_pass() {
    let mut total = 0;
    for (name, h) in TARGETS {
        let seeds = files(&root().join("corpus").join(name));
        assert!(!seeds.is_empty(), "no committed seeds for {name}");
        let regs = files(&root().join("regressions").join(name));
        for f in seeds.iter().chain(&regs) {
            let data = std::fs::read(f).unwrap();
            LARGEST.with(|m| m.set(0));
            let r = std::panic::catch_unwind(|| h(&data));
            assert!(r.is_ok(), "{name}: {} fails", f.display());
            let largest = LARGEST.with(Cell::get);
            assert!(
                largest <= MAX_ALLOCATION,
                "{name}: {} made a single allocation of {largest} bytes",
                f.display()
            );
            total += 1;
        }
    }
    assert!(total > 20);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, failure_persistence: None, .. ProptestConfig::default() })]
    #[test]
    fn image_decode_arbitrary(data in prop::collection::vec(any::<u8>(), 0..2048)) { fuzzing::image_decode(&data) }
    #[test]
    fn cdr_arbitrary(sel in any::<u8>(), body in prop::collection::vec(any::<u8>(), 0..512)) {
        let mut d = vec![sel, 0, 1, 0, 0];
        d.extend(body);
        fuzzing::cdr_messages(&d);
        fuzzing::cdr_messages(&d[..d.len().min(1)]);
    }
    #[test]
    fn ros_args_arbitrary(args in prop::collection::vec("(--ros-args|-p|-r|--params-file|-e|--remap|__ns:=|__node:=|[a-z_.]{0,12}:=[-a-z0-9.e\\[\\], ]{0,12}|--log-level|[ -~]{0,10})", 0..8)) {
        fuzzing::ros_args(args.join("\0").as_bytes())
    }
    #[test]
    fn params_yaml_arbitrary(key in "(/\\*\\*|flow_docking|/flow_docking|other)", name in "[a-z_.]{1,20}", value in "[-a-z0-9.e\\[\\], ]{0,12}") {
        let text = format!("{key}:\n  ros__parameters:\n    {name}: {value}\n");
        fuzzing::params_yaml(text.as_bytes())
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 60, failure_persistence: None, .. ProptestConfig::default() })]
    #[test]
    fn pipeline_arbitrary(data in prop::collection::vec(any::<u8>(), 0..1024)) { fuzzing::pipeline_frames(&data) }
    #[test]
    fn bag_corrupted(seed_ix in any::<prop::sample::Index>(), cut in any::<prop::sample::Index>(), flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..8)) {
        // Truncations and byte flips of the committed valid bags.
        let seeds = files(&root().join("corpus").join("bag_file"));
        let mut d = std::fs::read(seed_ix.get(&seeds)).unwrap();
        for (i, b) in flips {
            if d.len() > 1 { let k = 1 + i.index(d.len() - 1); d[k] ^= b; }
        }
        let n = 1 + cut.index(d.len().max(1));
        d.truncate(n);
        fuzzing::bag_file(&d)
    }
}

/// The README's fuzzing table is what `fuzz/run.sh` measured: every target has a committed
/// `fuzz/summary/<target>.txt`, and its README row shows that summary's executions, exec/s,
/// edges, crashes and corpus size (a re-run that changes a figure fails here until the table
/// is regenerated with `python3 fuzz/table.py`), and the machine it names is the README's.
#[test]
fn readme_fuzzing_table_is_the_committed_summaries() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(repo.join("README.md")).unwrap();
    for (name, _) in TARGETS {
        let path = root().join("summary").join(format!("{name}.txt"));
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
            panic!("{}: {e} (run fuzz/build.sh && fuzz/run.sh)", path.display())
        });
        let field = |k: &str| {
            text.lines()
                .find_map(|l| l.strip_prefix(&format!("{k}: ")))
                .unwrap_or_else(|| panic!("{}: no {k}", path.display()))
                .trim()
                .to_string()
        };
        let row = readme
            .lines()
            .find(|l| l.starts_with(&format!("| `{name}`")))
            .unwrap_or_else(|| panic!("README has no fuzzing row for {name}"));
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        for k in [
            "executions",
            "exec_per_s",
            "edges",
            "crashes",
            "corpus_files",
        ] {
            let v = field(k);
            assert!(
                v.parse::<u64>().is_ok(),
                "{name}: {k} {v:?} in {} is not a count",
                path.display()
            );
            assert!(
                cells
                    .iter()
                    .any(|c| c.split([' ', ',']).next() == Some(v.as_str())),
                "{name}: README row {row:?} does not show {k} = {v}"
            );
        }
        let machine = field("machine");
        assert!(
            readme.contains(&machine),
            "README does not name the fuzzing machine {machine:?}"
        );
    }
}

/// Reads every message of the MCAP file `body` (a `bag_file` input without its selector byte).
fn mcap_messages(body: &[u8]) -> (Vec<(i64, Vec<u8>)>, flow_docking::bag::ReadStats) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f.mcap");
    std::fs::write(&p, body).unwrap();
    let bag = flow_docking::bag::Bag::open(&p).unwrap();
    let mut it = bag.messages(&[]).unwrap();
    let msgs = it.by_ref().map(|m| (m.log_time, m.data)).collect();
    (msgs, it.stats())
}

/// The open crash of session 1 (`mutate_seeds`), kept as
/// `regressions/bag_file/mcap_zstd_record_len_3.6e17`: one byte changed inside the zstd chunk
/// of the fixture makes a record in the decompressed chunk claim 360 848 695 181 307 378 bytes,
/// which the mcap crate's chunk reader reserved (abort). The file has a summary, so the
/// indexed path reads it: the records before the damaged one are delivered unchanged, the chunk
/// counts as bad, nothing panics or aborts.
#[test]
fn mcap_chunk_record_length_regression() {
    let bad =
        std::fs::read(root().join("regressions/bag_file/mcap_zstd_record_len_3.6e17")).unwrap();
    let good = std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/bags/mcap_zstd_mono8/mcap_zstd_mono8.mcap"),
    );
    let (msgs, stats) = mcap_messages(&bad[1..]);
    assert_eq!(stats.bad_chunks, 1, "{stats:?}");
    assert!(!msgs.is_empty(), "the records before the damage are kept");
    if let Ok(good) = good {
        let (orig, ostats) = mcap_messages(&good);
        assert!(ostats.clean(), "{ostats:?}");
        assert!(msgs.len() < orig.len());
        assert_eq!(
            msgs[..],
            orig[..msgs.len()],
            "kept messages are the fixture's"
        );
    }
}

/// The allocation bound above can fail: a reservation beyond it is seen.
#[test]
fn largest_allocation_is_recorded() {
    LARGEST.with(|m| m.set(0));
    let v: Vec<u8> = Vec::with_capacity(MAX_ALLOCATION + 1);
    assert!(LARGEST.with(Cell::get) > MAX_ALLOCATION);
    drop(v);
}

/// The summary-section finding of the coverage-guided run, kept as
/// `regressions/bag_file/mcap_summary_channel_topic_claims_4GiB` (rebuilt from the committed
/// `mcap_written` seed: the topic length of the summary's Channel record set to 0xFFFF0000).
/// The mcap crate's summary reader reserved the 4 GiB; now the summary is refused as corrupt
/// and the file is read linearly: every message of the intact seed is delivered, and no single
/// allocation comes near the claim.
#[test]
fn mcap_summary_string_length_regression() {
    let bad =
        std::fs::read(root().join("regressions/bag_file/mcap_summary_channel_topic_claims_4GiB"))
            .unwrap();
    let good = std::fs::read(root().join("corpus/bag_file/mcap_written")).unwrap();
    assert_eq!(bad.len(), good.len());
    LARGEST.with(|m| m.set(0));
    let (msgs, _) = mcap_messages(&bad[1..]);
    let largest = LARGEST.with(Cell::get);
    assert!(
        largest <= MAX_ALLOCATION,
        "largest allocation {largest} bytes"
    );
    let (orig, ostats) = mcap_messages(&good[1..]);
    assert!(ostats.clean(), "{ostats:?}");
    assert!(!orig.is_empty());
    assert_eq!(msgs, orig, "the linear read delivers the seed's messages");
}

/// Writes the seed corpora (run by hand; the output is committed).
#[test]
#[ignore]
fn write_seeds() {
    use flow_docking::bag::cdr::encode;
    use flow_docking::msgs::*;
    let put = |t: &str, n: &str, d: &[u8]| {
        let dir = root().join("corpus").join(t);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(n), d).unwrap();
    };
    // image_decode: [enc][flags][w u16][h u16] data (flags bit0 → step derived).
    for (i, enc) in fuzzing::ENCODINGS.iter().enumerate().take(10) {
        let mut d = vec![i as u8, 1, 8, 0, 4, 0];
        d.extend((0..8 * 4 * 4).map(|k| (k * 37 % 251) as u8));
        put("image_decode", &format!("{enc}"), &d);
    }
    // The encodings appended later (Bayer, 16-bit colour, NV12/NV21): 8 bytes/px is the most
    // any of them needs, NV12/NV21 take 1.5 rows per row.
    for (i, enc) in fuzzing::ENCODINGS.iter().enumerate().skip(18) {
        let mut d = vec![i as u8, 1, 8, 0, 4, 0];
        d.extend((0..8 * 4 * 8).map(|k| (k * 37 % 251) as u8));
        put("image_decode", &format!("{enc}"), &d);
    }
    // cdr_messages: selector + a valid message of each type.
    let hdr = Header {
        stamp: Time { sec: 1, nanosec: 5 },
        frame_id: "cam".into(),
    };
    let img = Image {
        header: hdr.clone(),
        height: 2,
        width: 3,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: 9,
        data: (0..18).collect(),
    };
    put(
        "cdr_messages",
        "image",
        &[&[0u8][..], &encode(&img).unwrap()].concat(),
    );
    let mut png = Vec::new();
    image::GrayImage::from_raw(4, 4, (0..16).map(|v| v * 16).collect())
        .unwrap()
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    let ci = CompressedImage {
        header: hdr.clone(),
        format: "mono8; png compressed".into(),
        data: png,
    };
    put(
        "cdr_messages",
        "compressed",
        &[&[1u8][..], &encode(&ci).unwrap()].concat(),
    );
    let k = flow_docking::camera::Intrinsics::from_hfov(320, 240, 1.0);
    let info = CameraInfo::from_intrinsics(hdr.clone(), &k);
    put(
        "cdr_messages",
        "camera_info",
        &[&[2u8][..], &encode(&info).unwrap()].concat(),
    );
    let odom = Odometry::default();
    put(
        "cdr_messages",
        "odometry",
        &[&[3u8][..], &encode(&odom).unwrap()].concat(),
    );
    use ros2_client::parameters::raw;
    use ros2_client::rcl_interfaces as rcl;
    let pv =
        flow_docking::ros::params_service::to_ros(&flow_docking::params::ParamValue::Double(0.3));
    let set = rcl::SetParametersRequest {
        parameter: vec![raw::Parameter {
            name: "max_speed".into(),
            value: pv,
        }],
    };
    put(
        "cdr_messages",
        "set_parameters",
        &[&[4u8][..], &encode(&set).unwrap()].concat(),
    );
    let get = rcl::GetParametersRequest {
        names: vec!["gain".into(), "max_speed".into()],
    };
    put(
        "cdr_messages",
        "get_parameters",
        &[&[5u8][..], &encode(&get).unwrap()].concat(),
    );
    // bag_file: a small valid MCAP bag written by the crate, and the smallest committed
    // fixtures (sqlite3 + zstd MCAP, made by rosbag2's own Python writer).
    {
        let dir = tempfile::tempdir().unwrap();
        let bagdir = dir.path().join("b");
        let mut w =
            flow_docking::bag::write::RosbagWriter::create(&bagdir, Default::default()).unwrap();
        w.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", &[])
            .unwrap();
        w.add_topic("/camera/camera_info", "sensor_msgs/msg/CameraInfo", &[])
            .unwrap();
        let k = flow_docking::camera::Intrinsics::from_hfov(16, 12, 1.0);
        for f in 0..3i64 {
            let h = Header {
                stamp: Time {
                    sec: 1,
                    nanosec: (f * 100_000_000) as u32,
                },
                frame_id: "cam".into(),
            };
            w.write_msg(
                "/camera/camera_info",
                1_000_000_000 + f * 100_000_000,
                &CameraInfo::from_intrinsics(h.clone(), &k),
            )
            .unwrap();
            let img = Image {
                header: h,
                height: 12,
                width: 16,
                encoding: "mono8".into(),
                is_bigendian: 0,
                step: 16,
                data: (0..192).map(|v| (v * 7 + f * 3) as u8).collect(),
            };
            w.write_msg("/camera/image_raw", 1_000_000_000 + f * 100_000_000, &img)
                .unwrap();
        }
        w.finish().unwrap();
        let file = files(&bagdir)
            .into_iter()
            .find(|p| p.extension().is_some_and(|e| e == "mcap"))
            .unwrap();
        put(
            "bag_file",
            "mcap_written",
            &[&[0u8][..], &std::fs::read(file).unwrap()].concat(),
        );
    }
    let fx = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bags");
    for (sel, name, f) in [
        (1u8, "sqlite_fixture", "sqlite_png/sqlite_png.db3"),
        (
            0u8,
            "mcap_zstd_fixture",
            "mcap_zstd_mono8/mcap_zstd_mono8.mcap",
        ),
    ] {
        if let Ok(d) = std::fs::read(fx.join(f))
            && d.len() < 64 * 1024
        {
            put("bag_file", name, &[&[sel][..], &d].concat());
        }
    }
    // ros_args
    for (n, a) in [
        (
            "params",
            "--ros-args\0-p\0max_speed:=0.3\0-p\0patch.angles:=[10.0, 20.0]",
        ),
        (
            "remap",
            "--ros-args\0-r\0__ns:=/robot\0-r\0cmd_vel:=/base/cmd_vel\0-r\0__node:=dock",
        ),
        (
            "env",
            "--ros-args\0--log-level\0debug\u{1}ROS_DOMAIN_ID=7\nROS_LOCALHOST_ONLY=1\n",
        ),
    ] {
        put("ros_args", n, a.as_bytes());
    }
    // params_yaml
    put("params_yaml", "small", b"flow_docking:\n  ros__parameters:\n    max_speed: 0.3\n    patch:\n      angles: [30.0, 150.0]\n    estimator: centre\n");
    put(
        "params_yaml",
        "wildcard",
        b"/**:\n  ros__parameters:\n    use_sim_time: true\n    gain: 1\n",
    );
    // pipeline_frames: autostart, then frames (op 0) of mono8 32x24 with a ramp, ticks, stop.
    let mut d = vec![1u8];
    for f in 0..6u8 {
        d.extend([0, 100, 0, 32, 24, 0, 0xff]);
        d.extend((0..64).map(|i: u8| i.wrapping_mul(37).wrapping_add(f)));
        d.extend([1, 0]);
        d.extend([3, 0, 5]);
    }
    d.extend([5]);
    put("pipeline_frames", "approach", &d);
}

/// Non-guided mutation run (not libFuzzer: no coverage feedback) of every harness from its
/// seeds — for machines without the fuzz build. `FUZZ_EXECS` (default 10⁶) per target,
/// bounded by `FUZZ_SECS` (default 60) per target; prints the counts.
#[test]
#[ignore]
fn mutate_seeds() {
    use rand::{Rng, SeedableRng};
    let execs: u64 = std::env::var("FUZZ_EXECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    let secs: f64 = std::env::var("FUZZ_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
    for (name, h) in TARGETS {
        let seeds: Vec<Vec<u8>> = files(&root().join("corpus").join(name))
            .iter()
            .map(|f| std::fs::read(f).unwrap())
            .collect();
        let t0 = std::time::Instant::now();
        let mut n = 0u64;
        while n < execs && t0.elapsed().as_secs_f64() < secs {
            let mut d = seeds[rng.random_range(0..seeds.len())].clone();
            for _ in 0..rng.random_range(1..8) {
                match rng.random_range(0..4) {
                    0 if !d.is_empty() => {
                        let i = rng.random_range(0..d.len());
                        d[i] ^= 1 << rng.random_range(0..8);
                    }
                    1 if !d.is_empty() => {
                        let i = rng.random_range(0..d.len());
                        d[i] = rng.random();
                    }
                    2 => {
                        let i = rng.random_range(0..=d.len());
                        d.insert(i, rng.random());
                    }
                    _ => {
                        let n = rng.random_range(0..=d.len());
                        d.truncate(n);
                    }
                }
            }
            h(&d);
            n += 1;
        }
        eprintln!(
            "{name}: {n} executions in {:.1} s",
            t0.elapsed().as_secs_f64()
        );
    }
}
