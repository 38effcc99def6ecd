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
