//! sensor_msgs/Image decoding: every encoding with known values, padding, byte order and
//! every malformed header; arbitrary headers never panic.

use flow_docking::vision::GreyImage;
use flow_docking::vision::decode::{DecodeError, MAX_PIXELS, decode, decode_into};
use proptest::prelude::*;

fn close(a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "{a:?} vs {b:?}");
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < 1e-3, "{a:?} vs {b:?}");
    }
}

fn luma(r: f32, g: f32, b: f32) -> f32 {
    0.299 * r + 0.587 * g + 0.114 * b
}

#[test]
fn mono8_and_8uc1() {
    for enc in ["mono8", "8UC1"] {
        let img = decode(3, 2, enc, false, 3, &[0, 128, 255, 1, 2, 3]).unwrap();
        assert_eq!((img.width, img.height), (3, 2));
        close(&img.data, &[0.0, 128.0, 255.0, 1.0, 2.0, 3.0]);
    }
}

#[test]
fn mono16_both_byte_orders() {
    // 65535 → 255, 257 → 1, 0x0102 = 258 → 258/257.
    let le = [0xFF, 0xFF, 0x01, 0x01, 0x02, 0x01, 0, 0];
    let be = [0xFF, 0xFF, 0x01, 0x01, 0x01, 0x02, 0, 0];
    for enc in ["mono16", "16UC1"] {
        let img = decode(2, 2, enc, false, 4, &le).unwrap();
        close(&img.data, &[255.0, 1.0, 258.0 / 257.0, 0.0]);
        let img = decode(2, 2, enc, true, 4, &be).unwrap();
        close(&img.data, &[255.0, 1.0, 258.0 / 257.0, 0.0]);
    }
    // The byte order matters: the same bytes read the other way differ.
    let img = decode(2, 2, "mono16", true, 4, &le).unwrap();
    close(&img.data, &[255.0, 1.0, 0x0201 as f32 / 257.0, 0.0]);
}

#[test]
fn colour_encodings_bt601() {
    let (r, g, b) = (200.0, 100.0, 50.0);
    let y = luma(r, g, b);
    let img = decode(2, 1, "rgb8", false, 6, &[200, 100, 50, 255, 255, 255]).unwrap();
    close(&img.data, &[y, 255.0]);
    let img = decode(2, 1, "bgr8", false, 6, &[50, 100, 200, 0, 0, 255]).unwrap();
    close(&img.data, &[y, luma(255.0, 0.0, 0.0)]);
    let img = decode(2, 1, "rgba8", false, 8, &[200, 100, 50, 7, 0, 255, 0, 9]).unwrap();
    close(&img.data, &[y, luma(0.0, 255.0, 0.0)]);
    let img = decode(2, 1, "bgra8", false, 8, &[50, 100, 200, 7, 255, 0, 0, 9]).unwrap();
    close(&img.data, &[y, luma(0.0, 0.0, 255.0)]);
}

#[test]
fn yuv422_both_orders_and_aliases() {
    // UYVY: U Y0 V Y1
    for enc in ["yuv422", "uyvy"] {
        let img = decode(4, 1, enc, false, 8, &[9, 10, 9, 20, 9, 30, 9, 40]).unwrap();
        close(&img.data, &[10.0, 20.0, 30.0, 40.0]);
    }
    // YUYV: Y0 U Y1 V
    for enc in ["yuv422_yuy2", "yuyv"] {
        let img = decode(4, 1, enc, false, 8, &[10, 9, 20, 9, 30, 9, 40, 9]).unwrap();
        close(&img.data, &[10.0, 20.0, 30.0, 40.0]);
    }
}

#[test]
fn padded_rows_every_layout() {
    // 2×2 image, each row padded by 3 junk bytes.
    let cases: &[(&str, usize, [u8; 4])] = &[
        ("mono8", 1, [10, 20, 30, 40]),
        ("mono16", 2, [10, 20, 30, 40]),
        ("rgb8", 3, [10, 20, 30, 40]),
        ("bgra8", 4, [10, 20, 30, 40]),
        ("uyvy", 2, [10, 20, 30, 40]),
        ("yuyv", 2, [10, 20, 30, 40]),
        ("rgb16", 6, [10, 20, 30, 40]),
        ("bgra16", 8, [10, 20, 30, 40]),
    ];
    for &(enc, bpp, vals) in cases {
        let step = 2 * bpp + 3;
        let mut data = vec![0xAAu8; step * 2];
        for (k, &v) in vals.iter().enumerate() {
            let (x, y) = (k % 2, k / 2);
            let o = y * step + x * bpp;
            match enc {
                "mono8" => data[o] = v,
                "mono16" => {
                    let w = v as u16 * 257;
                    data[o..o + 2].copy_from_slice(&w.to_le_bytes());
                }
                "rgb8" | "bgra8" => data[o..o + 3].fill(v),
                "rgb16" | "bgra16" => {
                    for c in 0..3 {
                        let w = v as u16 * 257;
                        data[o + 2 * c..o + 2 * c + 2].copy_from_slice(&w.to_le_bytes());
                    }
                }
                "uyvy" => data[o + 1] = v,
                "yuyv" => data[o] = v,
                _ => unreachable!(),
            }
        }
        let img = decode(2, 2, enc, false, step as u32, &data).unwrap();
        close(&img.data, &[10.0, 20.0, 30.0, 40.0]);
    }
}

#[test]
fn reuses_allocation() {
    let mut out = GreyImage::new(64, 64);
    let cap = out.data.capacity();
    let ptr = out.data.as_ptr();
    decode_into(32, 32, "mono8", false, 32, &[7u8; 1024], &mut out).unwrap();
    assert_eq!(out.data.capacity(), cap);
    assert_eq!(out.data.as_ptr(), ptr);
    assert_eq!((out.width, out.height), (32, 32));
}

#[test]
fn malformed_inputs() {
    assert_eq!(
        decode(2, 2, "Mono8", false, 2, &[0; 4]),
        Err(DecodeError::UnknownEncoding("Mono8".into()))
    );
    assert_eq!(
        decode(2, 2, "32FC1", false, 8, &[0; 16]),
        Err(DecodeError::UnknownEncoding("32FC1".into()))
    );
    assert_eq!(
        decode(0, 2, "mono8", false, 0, &[]),
        Err(DecodeError::EmptyImage)
    );
    assert_eq!(
        decode(2, 0, "mono8", false, 2, &[]),
        Err(DecodeError::EmptyImage)
    );
    assert_eq!(
        decode(4, 2, "rgb8", false, 11, &[0; 24]),
        Err(DecodeError::StepTooSmall { step: 11, min: 12 })
    );
    assert_eq!(
        decode(4, 2, "mono8", false, 4, &[0; 7]),
        Err(DecodeError::DataTooShort { len: 7, needed: 8 })
    );
    assert_eq!(
        decode(3, 1, "yuyv", false, 6, &[0; 6]),
        Err(DecodeError::OddWidthForYuv)
    );
    assert_eq!(
        decode(3, 1, "yuv422", false, 6, &[0; 6]),
        Err(DecodeError::OddWidthForYuv)
    );
    // The encodings real drivers add: Bayer needs a whole 2×2 quad, 16-bit rows twice the
    // bytes, NV12/NV21 their chroma plane (⌈height/2⌉ rows of 2·⌈width/2⌉ bytes).
    assert_eq!(
        decode(1, 8, "bayer_grbg8", false, 1, &[0; 8]),
        Err(DecodeError::BayerTooSmall {
            width: 1,
            height: 8
        })
    );
    assert_eq!(
        decode(4, 2, "bayer_rggb16", false, 7, &[0; 16]),
        Err(DecodeError::StepTooSmall { step: 7, min: 8 })
    );
    assert_eq!(
        decode(4, 2, "rgba16", true, 32, &[0; 63]),
        Err(DecodeError::DataTooShort {
            len: 63,
            needed: 64
        })
    );
    assert_eq!(
        decode(4, 4, "nv12", false, 4, &[0; 16]),
        Err(DecodeError::DataTooShort {
            len: 16,
            needed: 24
        })
    );
    assert_eq!(
        decode(5, 3, "nv21", false, 5, &[0; 100]),
        Err(DecodeError::StepTooSmallForChroma { step: 5, min: 6 })
    );
    assert_eq!(
        decode(2, 2, "nv24", false, 2, &[0; 12]),
        Err(DecodeError::UnknownEncoding("nv24".into()))
    );
    // A wide row (width·bpp beyond u16, computed in u64) with a short step.
    assert_eq!(
        decode(16_000_000, 4, "rgba8", false, 1000, &[]),
        Err(DecodeError::StepTooSmall {
            step: 1000,
            min: 64_000_000
        })
    );
    // Too many pixels, refused before touching data.
    assert_eq!(
        decode(u32::MAX, u32::MAX, "mono8", false, u32::MAX, &[]),
        Err(DecodeError::TooLarge {
            pixels: u32::MAX as u64 * u32::MAX as u64,
            max: MAX_PIXELS
        })
    );
    assert!(matches!(
        decode(16384, 8192, "mono8", false, 16384, &[]),
        Err(DecodeError::TooLarge { .. })
    ));
    // Huge step × height needs more data than given.
    assert!(matches!(
        decode(2, 1000, "mono8", false, u32::MAX, &[0; 100]),
        Err(DecodeError::DataTooShort { .. })
    ));
    assert!(matches!(
        decode(2, 1000, "nv12", false, u32::MAX, &[0; 100]),
        Err(DecodeError::DataTooShort { .. })
    ));
    assert!(matches!(
        decode(3, 1, "bayer_bggr16", false, u32::MAX, &[]),
        Err(DecodeError::BayerTooSmall { .. })
    ));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]
    #[test]
    fn never_panics(
        width in prop_oneof![0u32..40, Just(u32::MAX), any::<u32>()],
        height in prop_oneof![0u32..40, Just(u32::MAX), any::<u32>()],
        step in prop_oneof![0u32..200, Just(u32::MAX), any::<u32>()],
        len in 0usize..4000,
        enc in prop_oneof![
            Just("mono8"), Just("mono16"), Just("rgb8"), Just("bgr8"), Just("rgba8"), Just("bgra8"),
            Just("yuv422"), Just("uyvy"), Just("yuv422_yuy2"), Just("yuyv"), Just("8UC1"),
            Just("16UC1"), Just("bayer_rggb8"), Just(""),
            Just("bayer_bggr8"), Just("bayer_gbrg8"), Just("bayer_grbg8"), Just("bayer_rggb16"),
            Just("bayer_bggr16"), Just("bayer_gbrg16"), Just("bayer_grbg16"), Just("rgb16"),
            Just("bgr16"), Just("rgba16"), Just("bgra16"), Just("nv12"), Just("nv21"),
            Just("nv24"),
        ],
        big in any::<bool>(),
    ) {
        let data = vec![0x5Au8; len];
        let mut out = GreyImage::default();
        match decode_into(width, height, enc, big, step, &data, &mut out) {
            Ok(()) => {
                prop_assert_eq!(out.width, width as usize);
                prop_assert_eq!(out.height, height as usize);
                prop_assert_eq!(out.data.len(), out.width * out.height);
                prop_assert!(out.data.iter().all(|v| v.is_finite() && *v >= 0.0 && *v <= 255.0));
            }
            Err(_) => prop_assert!(out.data.is_empty()),
        }
    }
}
