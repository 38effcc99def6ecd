//! The one SIMD dispatch (`vision::simd`): a process-wide forced kernel (`flow_docking bench
//! --kernel`) reaches the decoder, the pyramid and the grid solver alike, and forcing skips the
//! calibration. One test function: the forced choice is process-wide state.

use flow_docking::vision::decode::decode_into;
use flow_docking::vision::lk::Kernel;
use flow_docking::vision::pyramid::Pyramid;
use flow_docking::vision::simd::{self, KERNELS};
use flow_docking::vision::{FlowField, GreyImage, LkParams, LucasKanade};

fn rgb(w: usize, h: usize) -> Vec<u8> {
    (0..w * h * 3).map(|k| (k * 37 % 251) as u8).collect()
}

#[test]
fn forced_kernel_reaches_decoder_pyramid_and_solver() {
    let (w, h) = (77, 53);
    let data = rgb(w, h);
    let decode = || {
        let mut g = GreyImage::default();
        decode_into(
            w as u32,
            h as u32,
            "rgb8",
            false,
            3 * w as u32,
            &data,
            &mut g,
        )
        .unwrap();
        g
    };
    let pyramid = |g: &GreyImage| {
        let mut p = Pyramid::new();
        p.build(g, 3, 9, 4);
        p.levels()
            .iter()
            .map(|l| (l.img.data.clone(), l.gx.data.clone(), l.gy.data.clone()))
            .collect::<Vec<_>>()
    };
    let flow = |g: &GreyImage| {
        let mut shifted = g.clone();
        shifted.data.rotate_right(1);
        let mut lk = LucasKanade::new(LkParams::default());
        lk.push(g);
        lk.push(&shifted);
        let mut f = FlowField::default();
        lk.grid_flow(&mut f);
        (lk.kernel(), f.u, f.v, f.valid)
    };

    simd::set_forced(Kernel::Portable);
    assert_eq!(simd::tier(), Kernel::Portable);
    assert!(
        !simd::use_avx2(Kernel::Auto) && !simd::use_neon(Kernel::Auto),
        "portable forced: no AVX2 or NEON in decoder/pyramid"
    );
    let g0 = decode();
    let p0 = pyramid(&g0);
    let f0 = flow(&g0);
    assert_eq!(f0.0, Kernel::Portable);
    // A forced choice never needs the measurement.
    assert!(simd::calibration_if_done().is_none());
    let r = simd::kernel_report(Kernel::Auto);
    assert_eq!((r.kernel, r.source), (Some(Kernel::Portable), "forced"));

    for k in [Kernel::Avx2, Kernel::Avx512, Kernel::Neon] {
        if !k.available() {
            eprintln!("SKIPPED: {} not available on this CPU", k.name());
            continue;
        }
        simd::set_forced(k);
        assert_eq!(simd::tier(), k);
        assert_eq!(simd::use_avx2(Kernel::Auto), k != Kernel::Neon);
        assert_eq!(simd::use_neon(Kernel::Auto), k == Kernel::Neon);
        let g = decode();
        assert_eq!(g.data, g0.data, "{k:?}: decoder bits");
        assert_eq!(pyramid(&g), p0, "{k:?}: pyramid bits");
        assert_eq!(flow(&g).0, k);
        eprintln!(
            "{}: forced; decoder and pyramid bit-identical to portable",
            k.name()
        );
    }

    // Back to the measured choice.
    simd::set_forced(Kernel::Auto);
    let chosen = simd::tier();
    assert!(KERNELS.contains(&chosen) && chosen.available());
    assert_eq!(simd::calibration().chosen, chosen);
    assert_eq!(simd::tier(), chosen, "stable");
    let r = simd::kernel_report(Kernel::Auto);
    assert_eq!((r.kernel, r.source), (Some(chosen), "calibrated"));
    eprintln!("calibrated: {r}");
}

/// Every SIMD intrinsic of the kernels is inlined into its target-feature function: an
/// intrinsic compiled out of line (as happened to a closure in the AVX-512 lane sums: LLVM
/// does not always inline a closure, and a closure does not get the caller's target features)
/// is a call per operation with the vector passed through memory, which made the AVX-512
/// kernel 2x slower than AVX2. Checked on the optimised binary's symbols (`nm`): no float
/// AVX/AVX-512/FMA intrinsic may appear as a function of its own, and on AArch64 no NEON
/// intrinsic. (Integer AVX2 loads are left out: a dependency, aho-corasick, has them out of
/// line.)
#[test]
fn no_simd_intrinsic_left_out_of_line() {
    if cfg!(debug_assertions) {
        eprintln!("SKIPPED: unoptimised build (intrinsics are never inlined there)");
        return;
    }
    let bin = env!("CARGO_BIN_EXE_flow_docking");
    // `NM`: a cross nm for a cross-built binary (tests/aarch64/run.sh).
    let nm = std::env::var("NM").unwrap_or_else(|_| "nm".into());
    let out = match std::process::Command::new(&nm).arg("-C").arg(bin).output() {
        Ok(o) if o.status.success() => o,
        _ => {
            eprintln!("SKIPPED: {nm} not available (or cannot read {bin})");
            return;
        }
    };
    let syms = String::from_utf8_lossy(&out.stdout);
    let bad: Vec<&str> = syms
        .lines()
        .filter(|l| {
            l.contains("core::core_arch::x86::avx512")
                || l.contains("core::core_arch::x86::fma::")
                || (l.contains("core::core_arch::x86::avx::_mm256_") && l.ends_with("_ps"))
                || (l.contains("core::core_arch::x86::avx2::_mm256_") && l.ends_with("_ps"))
                // NEON intrinsics (not the vector types' trait impls, e.g. their Debug).
                || ((l.contains("core::core_arch::aarch64::neon::")
                    || l.contains("core::core_arch::arm_shared::neon::"))
                    && !l.contains(" as core::"))
        })
        .collect();
    assert!(
        bad.is_empty(),
        "intrinsics compiled out of line:\n{}",
        bad.join("\n")
    );
}
