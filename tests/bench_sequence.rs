//! `flow_docking bench --sequence BAG`: the whole pipeline timed frame after frame over a
//! recorded bag (here the small rgb8 MCAP fixture), every figure present and finite.

use std::path::Path;

use flow_docking::app::bench::run_sequence;
use flow_docking::params::Params;

#[test]
fn sequence_benchmark_times_every_frame_and_stage() {
    let bag = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bags/mcap_rgb8");
    let r = run_sequence(&bag, Params::default(), 2, 1000).expect("bench --sequence");
    println!("{}", serde_json::to_string_pretty(&r).unwrap());
    assert_eq!(r.passes, 2);
    assert!(r.frames >= 2 && r.frames % 2 == 0, "{} frames", r.frames);
    assert_eq!(r.encoding, "rgb8");
    for (name, v) in [
        ("frame median", r.frame_ms_median),
        ("frame p90", r.frame_ms_p90),
        ("cpu median", r.frame_cpu_ms_median),
        ("grid", r.stages.grid_ms),
        ("pyramid", r.stages.pyramid_ms),
        ("field", r.stages.field_ms),
    ] {
        assert!(v.is_finite() && v > 0.0, "{name}: {v}");
    }
    assert!(r.frame_ms_p90 >= r.frame_ms_median);
    assert!(!r.kernel.is_empty() && !r.cpu.is_empty());
    // A path that is no bag is an error, not a panic.
    assert!(run_sequence(Path::new("/nonexistent/bag"), Params::default(), 1, 10).is_err());
}

/// `bench --sequence BAG --compare-kernels`: every kernel the CPU has and `auto`, interleaved
/// frame by frame; the ones the CPU lacks are listed as skipped, never timed.
#[test]
fn kernel_comparison_times_every_available_kernel_and_auto() {
    use flow_docking::app::bench::compare_kernels;
    use flow_docking::vision::simd::KERNELS;
    let bag = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bags/mcap_rgb8");
    let r = compare_kernels(&bag, Params::default(), 1, 1000).expect("--compare-kernels");
    println!("{}", serde_json::to_string_pretty(&r).unwrap());
    let available: Vec<&str> = KERNELS
        .iter()
        .filter(|k| k.available())
        .map(|k| k.name())
        .collect();
    let timed: Vec<&str> = r.kernels.iter().map(|k| k.requested.as_str()).collect();
    assert_eq!(timed[0], "auto");
    assert_eq!(&timed[1..], &available[..]);
    for s in &r.skipped {
        println!("SKIPPED: {s} not available on this CPU");
        assert!(!available.contains(&s.as_str()));
    }
    assert_eq!(r.skipped.len() + available.len(), KERNELS.len());
    for k in &r.kernels {
        assert!(
            k.frame_cpu_ms_median.is_finite() && k.frame_cpu_ms_median > 0.0,
            "{k:?}"
        );
        assert!(k.paired_ratio_to_fastest.is_finite() && k.paired_ratio_to_fastest > 0.0);
        // A forced kernel runs as itself; auto runs one of the available ones.
        if k.requested != "auto" {
            assert_eq!(k.ran, k.requested);
        }
    }
    assert!(available.contains(&r.auto_ran.as_str()));
    let fastest = r.kernels.iter().find(|k| k.requested == r.fastest).unwrap();
    assert_eq!(fastest.paired_ratio_to_fastest, 1.0);
    assert!(r.frames >= 2);
}
