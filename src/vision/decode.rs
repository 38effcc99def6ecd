//! sensor_msgs/Image → [`GreyImage`] (intensities on the 0..255 scale).
//!
//! Supported encodings (names exactly as ROS `sensor_msgs/image_encodings.hpp` spells them,
//! case-sensitive): `mono8`, `8UC1` (1 byte/px), `mono16`, `16UC1` (2 bytes/px, byte order
//! from `is_bigendian`, scaled to 0..255 by 1/257 so 65535 → 255), `rgb8`, `bgr8` (3 bytes/px),
//! `rgba8`, `bgra8` (4 bytes/px), `yuv422`/`uyvy` (U Y0 V Y1, 2 bytes/px, luma is taken
//! directly) and `yuv422_yuy2`/`yuyv` (Y0 U Y1 V). Colour is reduced to BT.601 luma
//! Y = 0.299 R + 0.587 G + 0.114 B.
//!
//! Rows may be padded: `step` (bytes per row) must be ≥ width·bytes_per_pixel and the data must
//! hold `step·(height−1) + width·bpp` bytes (the last row's padding may be missing, as some
//! drivers send). Every size computation is checked; hostile headers give a [`DecodeError`],
//! never a panic or a huge allocation (images above [`MAX_PIXELS`] are refused).

use super::image::GreyImage;
use super::simd::Kernel;

/// Largest accepted image (64 Mpixel).
pub const MAX_PIXELS: u64 = 64 * 1024 * 1024;

/// Why an image could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("unknown or unsupported image encoding '{0}'")]
    UnknownEncoding(String),
    #[error("empty image (zero width or height)")]
    EmptyImage,
    #[error("row step {step} bytes is smaller than one row of pixels ({min} bytes)")]
    StepTooSmall { step: u64, min: u64 },
    #[error("image data has {len} bytes, {needed} needed")]
    DataTooShort { len: usize, needed: u64 },
    #[error("YUV 4:2:2 image with odd width")]
    OddWidthForYuv,
    #[error("image size overflows")]
    SizeOverflow,
    #[error("image of {pixels} pixels exceeds the limit of {max}")]
    TooLarge { pixels: u64, max: u64 },
}

/// Pixel layout of a supported encoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    Mono8,
    Mono16,
    Rgb8,
    Bgr8,
    Rgba8,
    Bgra8,
    /// U Y0 V Y1
    Uyvy,
    /// Y0 U Y1 V
    Yuyv,
}

impl Layout {
    /// The layout of a ROS encoding name (with the documented aliases).
    pub fn from_encoding(encoding: &str) -> Option<Layout> {
        Some(match encoding {
            "mono8" | "8UC1" => Layout::Mono8,
            "mono16" | "16UC1" => Layout::Mono16,
            "rgb8" => Layout::Rgb8,
            "bgr8" => Layout::Bgr8,
            "rgba8" => Layout::Rgba8,
            "bgra8" => Layout::Bgra8,
            "yuv422" | "uyvy" => Layout::Uyvy,
            "yuv422_yuy2" | "yuyv" => Layout::Yuyv,
            _ => return None,
        })
    }

    /// Bytes per pixel.
    pub fn bytes_per_pixel(self) -> u64 {
        match self {
            Layout::Mono8 => 1,
            Layout::Mono16 | Layout::Uyvy | Layout::Yuyv => 2,
            Layout::Rgb8 | Layout::Bgr8 => 3,
            Layout::Rgba8 | Layout::Bgra8 => 4,
        }
    }

    /// For the colour layouts: bytes per pixel and whether blue comes first.
    fn colour(self) -> Option<(usize, bool)> {
        match self {
            Layout::Rgb8 => Some((3, false)),
            Layout::Bgr8 => Some((3, true)),
            Layout::Rgba8 => Some((4, false)),
            Layout::Bgra8 => Some((4, true)),
            _ => None,
        }
    }
}

#[inline]
fn luma(r: u8, g: u8, b: u8) -> f32 {
    0.299 * r as f32 + 0.587 * g as f32 + 0.114 * b as f32
}

/// Checks the header against the data; returns (layout, width, height, step, row bytes).
fn check(
    width: u32,
    height: u32,
    encoding: &str,
    step: u32,
    len: usize,
) -> Result<(Layout, usize, usize, usize, usize), DecodeError> {
    let layout = Layout::from_encoding(encoding)
        .ok_or_else(|| DecodeError::UnknownEncoding(encoding.to_string()))?;
    if width == 0 || height == 0 {
        return Err(DecodeError::EmptyImage);
    }
    let pixels = (width as u64)
        .checked_mul(height as u64)
        .ok_or(DecodeError::SizeOverflow)?;
    if pixels > MAX_PIXELS {
        return Err(DecodeError::TooLarge {
            pixels,
            max: MAX_PIXELS,
        });
    }
    if matches!(layout, Layout::Uyvy | Layout::Yuyv) && !width.is_multiple_of(2) {
        return Err(DecodeError::OddWidthForYuv);
    }
    let row = (width as u64)
        .checked_mul(layout.bytes_per_pixel())
        .ok_or(DecodeError::SizeOverflow)?;
    if (step as u64) < row {
        return Err(DecodeError::StepTooSmall {
            step: step as u64,
            min: row,
        });
    }
    let needed = (step as u64)
        .checked_mul(height as u64 - 1)
        .and_then(|v| v.checked_add(row))
        .ok_or(DecodeError::SizeOverflow)?;
    if (len as u64) < needed {
        return Err(DecodeError::DataTooShort { len, needed });
    }
    let to_usize = |v: u64| usize::try_from(v).map_err(|_| DecodeError::SizeOverflow);
    Ok((
        layout,
        to_usize(width as u64)?,
        to_usize(height as u64)?,
        to_usize(step as u64)?,
        to_usize(row)?,
    ))
}

/// Decodes a sensor_msgs/Image into `out`, reusing its allocation. On error `out` is left
/// unchanged. The code path is the process-wide tier's ([`crate::vision::simd::tier`]).
pub fn decode_into(
    width: u32,
    height: u32,
    encoding: &str,
    is_bigendian: bool,
    step: u32,
    data: &[u8],
    out: &mut GreyImage,
) -> Result<(), DecodeError> {
    decode_into_for(
        Kernel::Auto,
        width,
        height,
        encoding,
        is_bigendian,
        step,
        data,
        out,
    )
}

/// [`decode_into`] on the tier `k`: AVX2 for `Avx2` and `Avx512` where the CPU has it, else
/// portable (the same bits either way).
#[allow(clippy::too_many_arguments)]
pub fn decode_into_for(
    k: Kernel,
    width: u32,
    height: u32,
    encoding: &str,
    is_bigendian: bool,
    step: u32,
    data: &[u8],
    out: &mut GreyImage,
) -> Result<(), DecodeError> {
    let (layout, w, h, step, row_bytes) = check(width, height, encoding, step, data.len())?;
    out.resize(w, h);
    #[cfg(target_arch = "x86_64")]
    {
        if crate::vision::simd::use_avx2(k) {
            // SAFETY: `use_avx2` holds only when the CPU supports AVX2.
            unsafe { convert_rows_avx2(layout, w, h, step, row_bytes, is_bigendian, data, out) };
            return Ok(());
        }
    }
    convert_rows(layout, w, h, step, row_bytes, is_bigendian, data, out);
    Ok(())
}

/// [`convert_rows`] compiled for AVX2, with the colour layouts by [`luma_row_avx2`] (same
/// arithmetic, same results).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn convert_rows_avx2(
    layout: Layout,
    w: usize,
    h: usize,
    step: usize,
    row_bytes: usize,
    is_bigendian: bool,
    data: &[u8],
    out: &mut GreyImage,
) {
    let Some((bpp, bgr)) = layout.colour() else {
        return convert_rows(layout, w, h, step, row_bytes, is_bigendian, data, out);
    };
    for y in 0..h {
        let src = &data[y * step..y * step + row_bytes];
        let dst = &mut out.data[y * w..(y + 1) * w];
        // SAFETY: this function's own target feature.
        unsafe { luma_row_avx2(src, dst, bpp, bgr) };
    }
}

/// One row of 3- or 4-byte colour pixels (`bgr`: blue first) into luma, eight pixels at a time:
/// two 16-byte loads (pixels 0–3 and 4–7, one per 128-bit lane), three in-lane byte shuffles
/// that widen each channel to 32 bits, conversion to f32 and [`luma`]'s products and sums in
/// its order (unfused, so the same bits); the last pixels (a whole 16-byte load would pass the
/// row's end) one by one. The scalar loop's stride-3 reads did not vectorise well (about 5
/// instructions per pixel; this is under 2).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn luma_row_avx2(src: &[u8], dst: &mut [f32], bpp: usize, bgr: bool) {
    use std::arch::x86_64::*;
    let w = dst.len();
    assert!(src.len() >= w * bpp);
    // Byte q·bpp + c of each lane to 32-bit lane q (0x80: zero).
    let mask = |c: i8| {
        let b = bpp as i8;
        let z = -128i8;
        _mm256_setr_epi8(
            c,
            z,
            z,
            z,
            b + c,
            z,
            z,
            z,
            2 * b + c,
            z,
            z,
            z,
            3 * b + c,
            z,
            z,
            z, //
            c,
            z,
            z,
            z,
            b + c,
            z,
            z,
            z,
            2 * b + c,
            z,
            z,
            z,
            3 * b + c,
            z,
            z,
            z,
        )
    };
    let (rc, bc) = if bgr { (2, 0) } else { (0, 2) };
    let (mr, mg, mb) = (mask(rc), mask(1), mask(bc));
    let (kr, kg, kb) = (
        _mm256_set1_ps(0.299),
        _mm256_set1_ps(0.587),
        _mm256_set1_ps(0.114),
    );
    let mut x = 0;
    // The second load reads bytes 4·bpp·… + 16 of the eight pixels' span.
    while x + 8 <= w && (x + 4) * bpp + 16 <= src.len() {
        // SAFETY: reads src[x·bpp .. (x + 4)·bpp + 16] (loop condition), writes dst[x .. x + 8].
        unsafe {
            let p = src.as_ptr().add(x * bpp);
            let lo = _mm_loadu_si128(p as *const __m128i);
            let hi = _mm_loadu_si128(p.add(4 * bpp) as *const __m128i);
            let v = _mm256_set_m128i(hi, lo);
            let r = _mm256_cvtepi32_ps(_mm256_shuffle_epi8(v, mr));
            let g = _mm256_cvtepi32_ps(_mm256_shuffle_epi8(v, mg));
            let b = _mm256_cvtepi32_ps(_mm256_shuffle_epi8(v, mb));
            let y = _mm256_add_ps(
                _mm256_add_ps(_mm256_mul_ps(kr, r), _mm256_mul_ps(kg, g)),
                _mm256_mul_ps(kb, b),
            );
            _mm256_storeu_ps(dst.as_mut_ptr().add(x), y);
        }
        x += 8;
    }
    luma_row(&src[x * bpp..], &mut dst[x..], bpp, bgr);
}

/// One row of `bpp`-byte colour pixels (`bgr`: blue first) into luma, pixel by pixel.
#[inline(always)]
fn luma_row(src: &[u8], dst: &mut [f32], bpp: usize, bgr: bool) {
    for (d, s) in dst.iter_mut().zip(src.chunks_exact(bpp)) {
        *d = if bgr {
            luma(s[2], s[1], s[0])
        } else {
            luma(s[0], s[1], s[2])
        };
    }
}

/// Converts the checked rows of `data` into `out` (already sized `w × h`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn convert_rows(
    layout: Layout,
    w: usize,
    h: usize,
    step: usize,
    row_bytes: usize,
    is_bigendian: bool,
    data: &[u8],
    out: &mut GreyImage,
) {
    for y in 0..h {
        let src = &data[y * step..y * step + row_bytes];
        let dst = &mut out.data[y * w..(y + 1) * w];
        match layout {
            Layout::Mono8 => {
                for (d, &s) in dst.iter_mut().zip(src) {
                    *d = s as f32;
                }
            }
            Layout::Mono16 => {
                for (d, s) in dst.iter_mut().zip(src.chunks_exact(2)) {
                    let v = if is_bigendian {
                        u16::from_be_bytes([s[0], s[1]])
                    } else {
                        u16::from_le_bytes([s[0], s[1]])
                    };
                    *d = v as f32 / 257.0;
                }
            }
            Layout::Rgb8 => luma_row(src, dst, 3, false),
            Layout::Bgr8 => luma_row(src, dst, 3, true),
            Layout::Rgba8 => luma_row(src, dst, 4, false),
            Layout::Bgra8 => luma_row(src, dst, 4, true),
            Layout::Uyvy => {
                for (d, s) in dst.chunks_exact_mut(2).zip(src.chunks_exact(4)) {
                    d[0] = s[1] as f32;
                    d[1] = s[3] as f32;
                }
            }
            Layout::Yuyv => {
                for (d, s) in dst.chunks_exact_mut(2).zip(src.chunks_exact(4)) {
                    d[0] = s[0] as f32;
                    d[1] = s[2] as f32;
                }
            }
        }
    }
}

/// Convenience: decodes into a new image.
pub fn decode(
    width: u32,
    height: u32,
    encoding: &str,
    is_bigendian: bool,
    step: u32,
    data: &[u8],
) -> Result<GreyImage, DecodeError> {
    let mut out = GreyImage::default();
    decode_into(width, height, encoding, is_bigendian, step, data, &mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mono8_and_padding() {
        let data = [1u8, 2, 0xEE, 3, 4, 0xEE];
        let img = decode(2, 2, "mono8", false, 3, &data).unwrap();
        assert_eq!(img.data, vec![1.0, 2.0, 3.0, 4.0]);
        // The last row's padding may be missing.
        let img = decode(2, 2, "mono8", false, 3, &data[..5]).unwrap();
        assert_eq!(img.data, vec![1.0, 2.0, 3.0, 4.0]);
    }

    #[test]
    fn vector_colour_rows_match_the_scalar_loop() {
        if !Kernel::Avx2.available() {
            eprintln!("SKIPPED: avx2 not available on this CPU");
        }
        // Widths around the 8-pixel blocks and the end-of-row guard, padded and unpadded rows.
        for (enc, bpp) in [("rgb8", 3), ("bgr8", 3), ("rgba8", 4), ("bgra8", 4)] {
            for w in [1usize, 7, 8, 9, 15, 16, 17, 33] {
                for pad in [0usize, 5] {
                    let (h, step) = (3, w * bpp + pad);
                    let data: Vec<u8> = (0..h * step).map(|k| (k * 37 % 256) as u8).collect();
                    let layout = Layout::from_encoding(enc).unwrap();
                    let mut slow = GreyImage::new(w, h);
                    convert_rows(layout, w, h, step, w * bpp, false, &data, &mut slow);
                    // Every tier (portable: the scalar loop itself; avx2 and avx512: the AVX2
                    // rows where the CPU has them) gives the scalar loop's bits.
                    for k in [Kernel::Portable, Kernel::Avx2, Kernel::Avx512] {
                        let mut out = GreyImage::default();
                        let (w32, h32, s32) = (w as u32, h as u32, step as u32);
                        decode_into_for(k, w32, h32, enc, false, s32, &data, &mut out).unwrap();
                        assert_eq!(out.data, slow.data, "{enc} {w} {pad} {k:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn errors_leave_output_untouched() {
        let mut out = GreyImage::new(1, 1);
        assert!(decode_into(2, 2, "mono8", false, 2, &[0; 3], &mut out).is_err());
        assert_eq!(out, GreyImage::new(1, 1));
    }
}
