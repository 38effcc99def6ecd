//! sensor_msgs/Image → [`GreyImage`] (intensities on the 0..255 scale).
//!
//! Supported encodings (names exactly as ROS `sensor_msgs/image_encodings.hpp` spells them,
//! case-sensitive): `mono8`, `8UC1` (1 byte/px), `mono16`, `16UC1` (2 bytes/px, byte order
//! from `is_bigendian`, scaled to 0..255 by 1/257 so 65535 → 255), `rgb8`, `bgr8` (3 bytes/px),
//! `rgba8`, `bgra8` (4 bytes/px), `rgb16`, `bgr16` (6 bytes/px), `rgba16`, `bgra16` (8
//! bytes/px; 16-bit channels in the byte order of `is_bigendian`, scaled by 1/257),
//! `yuv422`/`uyvy` (U Y0 V Y1, 2 bytes/px, luma is taken directly) and `yuv422_yuy2`/`yuyv`
//! (Y0 U Y1 V), the YUV 4:2:0 semi-planar `nv12` and `nv21` (luma is the Y plane, see
//! [`Layout::Nv12`]) and the Bayer mosaics `bayer_rggb8`, `bayer_bggr8`, `bayer_gbrg8`,
//! `bayer_grbg8` (1 byte/px) and their 16-bit forms `bayer_*16` (2 bytes/px, byte order from
//! `is_bigendian`, scaled by 1/257), reduced to grey without demosaicing (see
//! [`bayer_into`]). Colour is reduced to BT.601 luma Y = 0.299 R + 0.587 G + 0.114 B.
//!
//! Rows may be padded: `step` (bytes per row) must be ≥ width·bytes_per_pixel and the data must
//! hold `step·(height−1) + width·bpp` bytes (the last row's padding may be missing, as some
//! drivers send); `nv12`/`nv21` hold ⌈height/2⌉ more rows (the interleaved chroma plane, same
//! `step`). Every size computation is checked; hostile headers give a [`DecodeError`], never a
//! panic or a huge allocation (images above [`MAX_PIXELS`] are refused).

#![allow(unsafe_code)] // SIMD kernels (see `vision::simd`)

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
    /// `nv12`/`nv21`: each chroma row interleaves U and V for ⌈width/2⌉ pixel pairs, so the
    /// row step must hold 2·⌈width/2⌉ bytes (one more than the width when it is odd).
    #[error(
        "row step {step} bytes cannot hold the interleaved chroma row of a 4:2:0 image ({min} bytes)"
    )]
    StepTooSmallForChroma { step: u64, min: u64 },
    /// Bayer mosaics need at least one whole 2×2 quad (every colour present).
    #[error("Bayer image of {width}x{height} pixels is smaller than one 2x2 colour quad")]
    BayerTooSmall { width: u32, height: u32 },
    #[error("image size overflows")]
    SizeOverflow,
    #[error("image of {pixels} pixels exceeds the limit of {max}")]
    TooLarge { pixels: u64, max: u64 },
    /// A sensor_msgs/CompressedImage that is not a readable PNG or JPEG.
    #[error("compressed image (format {format:?}): {msg}")]
    Compressed { format: String, msg: String },
}

/// A decompressed sensor_msgs/CompressedImage in the raw sensor_msgs/Image layout.
#[derive(Clone, Debug, PartialEq)]
pub struct Decompressed {
    pub width: u32,
    pub height: u32,
    /// `mono8` for grey sources (8- or 16-bit, with or without alpha), `rgb8` otherwise.
    pub encoding: &'static str,
    pub step: u32,
    pub data: Vec<u8>,
}

/// Decompresses a CompressedImage's bytes (PNG or JPEG, as image_transport writes them; the
/// format is sniffed from the data, `format` only names it in errors): grey sources to
/// `mono8`, colour to `rgb8`. The one rule for compressed frames, live and from bags.
pub fn decompress(format: &str, data: &[u8]) -> Result<Decompressed, DecodeError> {
    let img = image::load_from_memory(data).map_err(|e| DecodeError::Compressed {
        format: format.to_string(),
        msg: e.to_string(),
    })?;
    let grey = matches!(
        img.color(),
        image::ColorType::L8
            | image::ColorType::L16
            | image::ColorType::La8
            | image::ColorType::La16
    );
    let (w, h) = (img.width(), img.height());
    Ok(if grey {
        Decompressed {
            width: w,
            height: h,
            encoding: "mono8",
            step: w,
            data: img.into_luma8().into_raw(),
        }
    } else {
        Decompressed {
            width: w,
            height: h,
            encoding: "rgb8",
            step: 3 * w,
            data: img.into_rgb8().into_raw(),
        }
    })
}

/// [`decompress`], then [`decode_into_for`] to grey.
pub fn decode_compressed_into(
    k: Kernel,
    format: &str,
    data: &[u8],
    out: &mut GreyImage,
) -> Result<(), DecodeError> {
    let d = decompress(format, data)?;
    decode_into_for(
        k, d.width, d.height, d.encoding, false, d.step, &d.data, out,
    )
}

/// The colour of the top-left pixel and of its row and column neighbours in a Bayer mosaic:
/// the 2×2 quad that tiles the image, as the encoding names spell it (row-major).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BayerPattern {
    /// R G / G B
    Rggb,
    /// B G / G R
    Bggr,
    /// G B / R G
    Gbrg,
    /// G R / B G
    Grbg,
}

impl BayerPattern {
    /// The luma weight of each position of the quad, `[y & 1][x & 1]`: 0.299 on red, 0.114
    /// on blue and 0.587/2 on each of the two greens (so a quad's weights sum to 1).
    fn weights(self) -> [[f32; 2]; 2] {
        const R: f32 = 0.299;
        const G: f32 = 0.587 / 2.0;
        const B: f32 = 0.114;
        match self {
            BayerPattern::Rggb => [[R, G], [G, B]],
            BayerPattern::Bggr => [[B, G], [G, R]],
            BayerPattern::Gbrg => [[G, B], [R, G]],
            BayerPattern::Grbg => [[G, R], [B, G]],
        }
    }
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
    /// 16-bit channels R G B.
    Rgb16,
    /// 16-bit channels B G R.
    Bgr16,
    /// 16-bit channels R G B A.
    Rgba16,
    /// 16-bit channels B G R A.
    Bgra16,
    /// U Y0 V Y1
    Uyvy,
    /// Y0 U Y1 V
    Yuyv,
    /// YUV 4:2:0 semi-planar: `height` rows of Y (1 byte/px, `step` bytes each) followed by
    /// ⌈height/2⌉ rows of interleaved U V (one pair per 2×2 pixels, same `step`), as Jetson and
    /// libcamera drivers send and `sensor_msgs::image_encodings::getHeightScaling` (1.5)
    /// describes. Grey is the Y plane; the chroma plane is checked for presence, never read.
    Nv12,
    /// As [`Layout::Nv12`] with V U chroma order.
    Nv21,
    /// 8-bit Bayer mosaic.
    Bayer8(BayerPattern),
    /// 16-bit Bayer mosaic (byte order from `is_bigendian`).
    Bayer16(BayerPattern),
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
            "rgb16" => Layout::Rgb16,
            "bgr16" => Layout::Bgr16,
            "rgba16" => Layout::Rgba16,
            "bgra16" => Layout::Bgra16,
            "yuv422" | "uyvy" => Layout::Uyvy,
            "yuv422_yuy2" | "yuyv" => Layout::Yuyv,
            "nv12" => Layout::Nv12,
            "nv21" => Layout::Nv21,
            "bayer_rggb8" => Layout::Bayer8(BayerPattern::Rggb),
            "bayer_bggr8" => Layout::Bayer8(BayerPattern::Bggr),
            "bayer_gbrg8" => Layout::Bayer8(BayerPattern::Gbrg),
            "bayer_grbg8" => Layout::Bayer8(BayerPattern::Grbg),
            "bayer_rggb16" => Layout::Bayer16(BayerPattern::Rggb),
            "bayer_bggr16" => Layout::Bayer16(BayerPattern::Bggr),
            "bayer_gbrg16" => Layout::Bayer16(BayerPattern::Gbrg),
            "bayer_grbg16" => Layout::Bayer16(BayerPattern::Grbg),
            _ => return None,
        })
    }

    /// Bytes per pixel (of the Y plane for `nv12`/`nv21`).
    pub fn bytes_per_pixel(self) -> u64 {
        match self {
            Layout::Mono8 | Layout::Nv12 | Layout::Nv21 | Layout::Bayer8(_) => 1,
            Layout::Mono16 | Layout::Uyvy | Layout::Yuyv | Layout::Bayer16(_) => 2,
            Layout::Rgb8 | Layout::Bgr8 => 3,
            Layout::Rgba8 | Layout::Bgra8 => 4,
            Layout::Rgb16 | Layout::Bgr16 => 6,
            Layout::Rgba16 | Layout::Bgra16 => 8,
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
    if matches!(layout, Layout::Bayer8(_) | Layout::Bayer16(_)) && (width < 2 || height < 2) {
        return Err(DecodeError::BayerTooSmall { width, height });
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
    // Rows in the data and the bytes the last one needs (its padding may be missing).
    let (rows, last_row) = match layout {
        Layout::Nv12 | Layout::Nv21 => {
            let chroma = (width as u64).div_ceil(2) * 2;
            if (step as u64) < chroma {
                return Err(DecodeError::StepTooSmallForChroma {
                    step: step as u64,
                    min: chroma,
                });
            }
            (height as u64 + (height as u64).div_ceil(2), chroma)
        }
        _ => (height as u64, row),
    };
    let needed = (step as u64)
        .checked_mul(rows - 1)
        .and_then(|v| v.checked_add(last_row))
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

/// [`decode_into`] on the tier `k`: AVX2 for `Avx2` and `Avx512` where the CPU has it, NEON
/// for `Neon`, else portable (the same bits either way).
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
    // The Bayer mosaics mix neighbouring rows (portable code on every tier).
    match layout {
        Layout::Bayer8(p) => {
            bayer_into(p, w, h, step, data, out, |r, x| r[x] as f32);
            return Ok(());
        }
        Layout::Bayer16(p) => {
            if is_bigendian {
                bayer_into(p, w, h, step, data, out, s16::<true>);
            } else {
                bayer_into(p, w, h, step, data, out, s16::<false>);
            }
            return Ok(());
        }
        _ => {}
    }
    #[cfg(target_arch = "x86_64")]
    {
        if crate::vision::simd::use_avx2(k) {
            // SAFETY: `use_avx2` holds only when the CPU supports AVX2.
            unsafe { convert_rows_avx2(layout, w, h, step, row_bytes, is_bigendian, data, out) };
            return Ok(());
        }
    }
    #[cfg(target_arch = "aarch64")]
    {
        if crate::vision::simd::use_neon(k) {
            // SAFETY: `use_neon` holds only when the CPU has NEON.
            unsafe { convert_rows_neon(layout, w, h, step, row_bytes, is_bigendian, data, out) };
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

/// [`convert_rows`] with the colour layouts by [`luma_row_neon`] (same arithmetic, same
/// results).
///
/// # Safety
/// The CPU must have NEON.
#[cfg(target_arch = "aarch64")]
#[target_feature(enable = "neon")]
#[allow(clippy::too_many_arguments)]
unsafe fn convert_rows_neon(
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
        unsafe { luma_row_neon(src, dst, bpp, bgr) };
    }
}

/// One row of 3- or 4-byte colour pixels (`bgr`: blue first) into luma, sixteen pixels at a
/// time: one de-interleaving load (LD3 or LD4) puts each channel of the sixteen pixels in a
/// register, widened to 32 bits and converted to f32 four pixels at a time, then [`luma`]'s
/// products and sums in its order (unfused, so the same bits); the last pixels one by one.
///
/// # Safety
/// The CPU must have NEON.
#[cfg(target_arch = "aarch64")]
#[target_feature(enable = "neon")]
unsafe fn luma_row_neon(src: &[u8], dst: &mut [f32], bpp: usize, bgr: bool) {
    use std::arch::aarch64::*;
    /// The sixteen bytes of `c` as four vectors of four f32.
    #[inline(always)]
    unsafe fn quarters(c: uint8x16_t) -> [float32x4_t; 4] {
        unsafe {
            let (lo, hi) = (vmovl_u8(vget_low_u8(c)), vmovl_high_u8(c));
            [
                vcvtq_f32_u32(vmovl_u16(vget_low_u16(lo))),
                vcvtq_f32_u32(vmovl_high_u16(lo)),
                vcvtq_f32_u32(vmovl_u16(vget_low_u16(hi))),
                vcvtq_f32_u32(vmovl_high_u16(hi)),
            ]
        }
    }
    let w = dst.len();
    assert!((bpp == 3 || bpp == 4) && src.len() >= w * bpp);
    let mut x = 0;
    while x + 16 <= w {
        // SAFETY: reads src[x·bpp .. (x + 16)·bpp] (inside w·bpp), writes dst[x .. x + 16].
        unsafe {
            let p = src.as_ptr().add(x * bpp);
            let (c0, c1, c2) = if bpp == 3 {
                let v = vld3q_u8(p);
                (v.0, v.1, v.2)
            } else {
                let v = vld4q_u8(p);
                (v.0, v.1, v.2)
            };
            let (r, g, b) = if bgr { (c2, c1, c0) } else { (c0, c1, c2) };
            let (r, g, b) = (quarters(r), quarters(g), quarters(b));
            let (kr, kg, kb) = (vdupq_n_f32(0.299), vdupq_n_f32(0.587), vdupq_n_f32(0.114));
            for q in 0..4 {
                let y = vaddq_f32(
                    vaddq_f32(vmulq_f32(kr, r[q]), vmulq_f32(kg, g[q])),
                    vmulq_f32(kb, b[q]),
                );
                vst1q_f32(dst.as_mut_ptr().add(x + 4 * q), y);
            }
        }
        x += 16;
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

/// Sample `x` of a row of 16-bit values (big-endian if `BIG`) on the 0..255 scale (÷257, as
/// `mono16`).
#[inline(always)]
fn s16<const BIG: bool>(row: &[u8], x: usize) -> f32 {
    let b = [row[2 * x], row[2 * x + 1]];
    let v = if BIG {
        u16::from_be_bytes(b)
    } else {
        u16::from_le_bytes(b)
    };
    v as f32 / 257.0
}

/// One row of `ch`-channel 16-bit colour pixels (`bgr`: blue first, `BIG`: big-endian) into
/// luma, each channel scaled by 1/257 first and then weighted as [`luma`] does (so a 16-bit
/// image holding 257·v gives the 8-bit image v's bits).
#[inline(always)]
fn luma16_row<const BIG: bool>(src: &[u8], dst: &mut [f32], ch: usize, bgr: bool) {
    let (rc, bc) = if bgr { (2, 0) } else { (0, 2) };
    for (d, s) in dst.iter_mut().zip(src.chunks_exact(2 * ch)) {
        let (r, g, b) = (s16::<BIG>(s, rc), s16::<BIG>(s, 1), s16::<BIG>(s, bc));
        *d = 0.299 * r + 0.587 * g + 0.114 * b;
    }
}

/// A Bayer mosaic (`w`, `h` ≥ 2, checked) to grey without demosaicing: each pixel is the mean
/// of the BT.601 luma of the four 2×2 quads that contain it.
///
/// Every 2×2 window of a Bayer mosaic, wherever it starts, holds one red, two green and one
/// blue sample, so its luma is well defined:
///
/// ```text
/// L(i, j) = 0.299·R + 0.587·(G₁ + G₂)/2 + 0.114·B   over the samples (i..=i+1, j..=j+1)
/// grey(x, y) = ¼ · Σ L(i, j),   i ∈ {x−1, x}, j ∈ {y−1, y}
/// ```
///
/// with a window index clamped to `0..=w−2` (`0..=h−2`) at the borders, which is the same
/// as reflecting the mosaic about its first and last row and column (x = −1 ↦ 1, w ↦ w−2:
/// the reflection keeps every sample's colour). Written out, it is one 3×3 kernel
/// (¼·[1 2 1]ᵀ[1 2 1]) whose taps are scaled by the luma weight of the colour under them; at
/// a red or blue pixel it equals bilinear demosaicing followed by the rgb→grey rule exactly,
/// at a green pixel it differs only in also averaging the four diagonal greens into G.
///
/// Why this rather than the grey of the one quad a pixel belongs to: that would be constant
/// over each 2×2 block (half the resolution in steps, which is what the Lucas–Kanade
/// gradients would see) and centred half a pixel off the pixel (against camera_info's
/// cx, cy). This one keeps the full grid, is centred on the pixel, gives exactly
/// `0.299 R + 0.587 G + 0.114 B` on a uniform colour (every pixel, borders included; up to
/// float rounding) and
/// the ramp's own values on a linear ramp away from the borders (the colour of each tap
/// pair ±(dx, dy) is the same, so the symmetric kernel keeps linear functions; on the first
/// and last row and column the reflection takes each colour from the pixel or its inner
/// neighbour, so there a ramp is off by at most one pixel's step of each channel), and costs
/// two passes of about four multiply–adds per pixel, allocation-free: the windows' luma is
/// written into `out` and then averaged in place, last row first (row y reads only the
/// window rows y−1 and y, not yet overwritten; within a row the overwritten windows are
/// carried). Measured at 640×480 (release, portable, this machine): about 0.85 ms for 8-bit
/// and 1.2 ms for 16-bit mosaics, against 0.06–0.07 ms for rgb8.
fn bayer_into(
    pattern: BayerPattern,
    w: usize,
    h: usize,
    step: usize,
    data: &[u8],
    out: &mut GreyImage,
    sample: impl Fn(&[u8], usize) -> f32,
) {
    let k = pattern.weights();
    // Pass 1: L(i, j) at out[j·w + i], i < w−1, j < h−1; windows in pairs (even i, odd i)
    // so that the weights need no per-pixel parity.
    for j in 0..h - 1 {
        let r0 = &data[j * step..];
        let r1 = &data[(j + 1) * step..];
        let (ka, kb) = (k[j & 1], k[(j + 1) & 1]);
        let dst = &mut out.data[j * w..j * w + w - 1];
        for (n, d) in dst.chunks_mut(2).enumerate() {
            let i = 2 * n;
            let (a0, a1, b0, b1) = (
                sample(r0, i),
                sample(r0, i + 1),
                sample(r1, i),
                sample(r1, i + 1),
            );
            d[0] = ka[0] * a0 + ka[1] * a1 + (kb[0] * b0 + kb[1] * b1);
            if let Some(d1) = d.get_mut(1) {
                let (a2, b2) = (sample(r0, i + 2), sample(r1, i + 2));
                *d1 = ka[1] * a1 + ka[0] * a2 + (kb[1] * b1 + kb[0] * b2);
            }
        }
    }
    // Pass 2, in place, last row first: row y averages the window rows y−1 and y (clamped to
    // 0..=h−2), each row left to right carrying the windows' values it overwrites.
    let (windows, last) = out.data.split_at_mut((h - 1) * w);
    let row = Some(&windows[(h - 2) * w..]);
    box_row(row, row, &mut last[..w]);
    for y in (1..h - 1).rev() {
        let (above, cur) = out.data.split_at_mut(y * w);
        box_row(Some(&above[(y - 1) * w..y * w]), None, &mut cur[..w]);
    }
    box_row(None, None, &mut out.data[..w]);
}

/// One row of [`bayer_into`]'s second pass: `dst[x]` = ¼·((a[i0] + a[i1]) + (b[i0] + b[i1]))
/// with i0 = max(x−1, 0), i1 = min(x, w−2), clamped to 0..=255. `None` for `a` or `b`: the
/// window row is `dst` itself (its values before this row is overwritten).
#[inline(always)]
fn box_row(a: Option<&[f32]>, b: Option<&[f32]>, dst: &mut [f32]) {
    let w = dst.len();
    let at = |r: Option<&[f32]>, d: &[f32], x: usize| r.map_or(d[x], |r| r[x]);
    let f = |a0: f32, a1: f32, b0: f32, b1: f32| (0.25 * ((a0 + a1) + (b0 + b1))).clamp(0.0, 255.0);
    let (mut pa, mut pb) = (at(a, dst, 0), at(b, dst, 0));
    dst[0] = f(pa, pa, pb, pb);
    for x in 1..w - 1 {
        let (ca, cb) = (at(a, dst, x), at(b, dst, x));
        dst[x] = f(pa, ca, pb, cb);
        (pa, pb) = (ca, cb);
    }
    dst[w - 1] = f(pa, pa, pb, pb);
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
            Layout::Mono8 | Layout::Nv12 | Layout::Nv21 => {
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
            Layout::Rgb16 | Layout::Bgr16 | Layout::Rgba16 | Layout::Bgra16 => {
                let ch = if matches!(layout, Layout::Rgb16 | Layout::Bgr16) {
                    3
                } else {
                    4
                };
                let bgr = matches!(layout, Layout::Bgr16 | Layout::Bgra16);
                if is_bigendian {
                    luma16_row::<true>(src, dst, ch, bgr);
                } else {
                    luma16_row::<false>(src, dst, ch, bgr);
                }
            }
            // Decoded by `bayer_into` before the row loop.
            Layout::Bayer8(_) | Layout::Bayer16(_) => {}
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
        for k in [Kernel::Avx2, Kernel::Neon] {
            if !k.available() {
                eprintln!("SKIPPED: {} not available on this CPU", k.name());
            }
        }
        // Widths around the 8-pixel blocks and the end-of-row guard, padded and unpadded rows.
        for (enc, bpp) in [("rgb8", 3), ("bgr8", 3), ("rgba8", 4), ("bgra8", 4)] {
            for w in [1usize, 7, 8, 9, 15, 16, 17, 32, 33, 47] {
                for pad in [0usize, 5] {
                    let (h, step) = (3, w * bpp + pad);
                    let data: Vec<u8> = (0..h * step).map(|k| (k * 37 % 256) as u8).collect();
                    let layout = Layout::from_encoding(enc).unwrap();
                    let mut slow = GreyImage::new(w, h);
                    convert_rows(layout, w, h, step, w * bpp, false, &data, &mut slow);
                    // Every tier (portable: the scalar loop itself; avx2 and avx512: the AVX2
                    // rows where the CPU has them; neon: the NEON rows) gives the scalar loop's
                    // bits.
                    for k in [Kernel::Portable, Kernel::Avx2, Kernel::Avx512, Kernel::Neon] {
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
        // The new layouts' own refusals too.
        for (w, h, enc, step, len) in [
            (1, 4, "bayer_rggb8", 1, 4),
            (7, 5, "nv12", 7, 100),
            (4, 4, "nv21", 4, 16),
            (4, 4, "bayer_gbrg16", 7, 100),
            (2, 2, "rgba16", 16, 31),
        ] {
            assert!(decode_into(w, h, enc, false, step, &vec![0; len], &mut out).is_err());
            assert_eq!(out, GreyImage::new(1, 1), "{enc}");
        }
    }

    fn luma_f(r: f32, g: f32, b: f32) -> f32 {
        0.299 * r + 0.587 * g + 0.114 * b
    }

    const BAYERS: [(&str, BayerPattern); 4] = [
        ("rggb", BayerPattern::Rggb),
        ("bggr", BayerPattern::Bggr),
        ("gbrg", BayerPattern::Gbrg),
        ("grbg", BayerPattern::Grbg),
    ];

    /// A Bayer mosaic of the true colour `rgb(x, y)` (channel values ≤ 255): 8-bit, or 16-bit
    /// holding 257·v in the given byte order; rows padded to `step` samples with junk.
    fn mosaic(
        p: BayerPattern,
        w: usize,
        h: usize,
        pad: usize,
        bits16: bool,
        big: bool,
        rgb: impl Fn(usize, usize) -> [u8; 3],
    ) -> (Vec<u8>, usize) {
        let bps = if bits16 { 2 } else { 1 };
        let step = (w + pad) * bps;
        let mut d = vec![0xA5u8; step * h];
        for y in 0..h {
            for x in 0..w {
                let c = rgb(x, y);
                // Which channel the quad position samples.
                let ch = match (p, y & 1, x & 1) {
                    (BayerPattern::Rggb, 0, 0) | (BayerPattern::Bggr, 1, 1) => 0,
                    (BayerPattern::Gbrg, 1, 0) | (BayerPattern::Grbg, 0, 1) => 0,
                    (BayerPattern::Bggr, 0, 0) | (BayerPattern::Rggb, 1, 1) => 2,
                    (BayerPattern::Gbrg, 0, 1) | (BayerPattern::Grbg, 1, 0) => 2,
                    _ => 1,
                };
                let v = c[ch];
                let o = y * step + x * bps;
                if bits16 {
                    let v = v as u16 * 257;
                    let b = if big {
                        v.to_be_bytes()
                    } else {
                        v.to_le_bytes()
                    };
                    d[o..o + 2].copy_from_slice(&b);
                } else {
                    d[o] = v;
                }
            }
        }
        (d, step)
    }

    fn bayer_cases() -> Vec<(String, BayerPattern, bool, bool)> {
        let mut v = Vec::new();
        for (name, p) in BAYERS {
            v.push((format!("bayer_{name}8"), p, false, false));
            v.push((format!("bayer_{name}16"), p, true, false));
            v.push((format!("bayer_{name}16"), p, true, true));
        }
        v
    }

    #[test]
    fn bayer_uniform_colour_is_its_luma_everywhere() {
        for (enc, p, bits16, big) in bayer_cases() {
            for (w, h) in [(2, 2), (3, 2), (2, 3), (7, 5), (8, 6), (9, 4)] {
                for pad in [0, 3] {
                    for c in [[200u8, 100, 50], [0, 255, 0], [255, 255, 255], [13, 0, 240]] {
                        let (d, step) = mosaic(p, w, h, pad, bits16, big, |_, _| c);
                        let img = decode(w as u32, h as u32, &enc, big, step as u32, &d).unwrap();
                        assert_eq!((img.width, img.height), (w, h));
                        let y = luma_f(c[0] as f32, c[1] as f32, c[2] as f32);
                        for (k, &v) in img.data.iter().enumerate() {
                            assert!(
                                (v - y).abs() < 1e-3 && (0.0..=255.0).contains(&v),
                                "{enc} big={big} {w}x{h} pad {pad} {c:?}: pixel {k} = {v}, want {y}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn bayer_ramps_are_kept_inside_and_within_one_pixel_per_channel_at_the_borders() {
        // Each channel a different linear function of x (or of y): the true grey is linear too.
        let colour = |t: usize| {
            [
                (10 + 20 * t) as u8,
                (5 + 15 * t) as u8,
                (240 - 10 * t) as u8,
            ]
        };
        let grey = |t: f32| luma_f(10.0 + 20.0 * t, 5.0 + 15.0 * t, 240.0 - 10.0 * t);
        // At the first and last row or column the reflection takes each colour from the
        // pixel or its inner neighbour: off by at most one pixel's step of every channel.
        let border = 0.299 * 20.0 + 0.587 * 15.0 + 0.114 * 10.0;
        for (enc, p, bits16, big) in bayer_cases() {
            for (w, h) in [(7, 5), (12, 6), (8, 7)] {
                for vertical in [false, true] {
                    let (d, step) = mosaic(p, w, h, 1, bits16, big, |x, y| {
                        colour(if vertical { y } else { x })
                    });
                    let img = decode(w as u32, h as u32, &enc, big, step as u32, &d).unwrap();
                    for y in 0..h {
                        for x in 0..w {
                            let (t, n) = if vertical { (y, h) } else { (x, w) };
                            let v = img.get(x, y);
                            let want = grey(t as f32);
                            let tol = if t == 0 || t == n - 1 {
                                border + 1e-3
                            } else {
                                1e-3
                            };
                            assert!(
                                (v - want).abs() <= tol,
                                "{enc} big={big} {w}x{h} vertical={vertical} ({x},{y}): {v} vs {want}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn bayer16_matches_bayer8_and_honours_byte_order() {
        for (name, p) in BAYERS {
            let c = |x: usize, y: usize| {
                [
                    (x * 31 + y * 7) as u8,
                    (x * 3 + y * 41) as u8,
                    (x * y) as u8,
                ]
            };
            let (d8, s8) = mosaic(p, 7, 5, 2, false, false, c);
            let e8 = format!("bayer_{name}8");
            let e16 = format!("bayer_{name}16");
            let want = decode(7, 5, &e8, false, s8 as u32, &d8).unwrap();
            for big in [false, true] {
                let (d16, s16) = mosaic(p, 7, 5, 2, true, big, c);
                let got = decode(7, 5, &e16, big, s16 as u32, &d16).unwrap();
                assert_eq!(got, want, "{e16} big={big}");
            }
        }
        // Unequal bytes: 0x0102 little-endian is 258, big-endian 513 (÷257).
        let le = [2u8, 1, 2, 1, 2, 1, 2, 1];
        let img = decode(2, 2, "bayer_rggb16", false, 4, &le).unwrap();
        assert!(
            img.data.iter().all(|&v| (v - 258.0 / 257.0).abs() < 1e-5),
            "{img:?}"
        );
        let img = decode(2, 2, "bayer_rggb16", true, 4, &le).unwrap();
        assert!(
            img.data.iter().all(|&v| (v - 513.0 / 257.0).abs() < 1e-5),
            "{img:?}"
        );
    }

    #[test]
    fn bayer_malformed() {
        assert_eq!(
            decode(1, 4, "bayer_rggb8", false, 1, &[0; 4]),
            Err(DecodeError::BayerTooSmall {
                width: 1,
                height: 4
            })
        );
        assert_eq!(
            decode(5, 1, "bayer_grbg16", false, 10, &[0; 10]),
            Err(DecodeError::BayerTooSmall {
                width: 5,
                height: 1
            })
        );
        assert_eq!(
            decode(7, 5, "bayer_bggr16", false, 13, &[0; 100]),
            Err(DecodeError::StepTooSmall { step: 13, min: 14 })
        );
        // 7×5, step 9: 9·4 + 7 = 43 bytes needed (the last row's padding may be missing).
        assert!(decode(7, 5, "bayer_gbrg8", false, 9, &[0; 43]).is_ok());
        assert_eq!(
            decode(7, 5, "bayer_gbrg8", false, 9, &[0; 42]),
            Err(DecodeError::DataTooShort {
                len: 42,
                needed: 43
            })
        );
        assert_eq!(
            decode(7, 5, "bayer_gbrg16", true, 16, &[0; 77]),
            Err(DecodeError::DataTooShort {
                len: 77,
                needed: 78
            })
        );
    }

    #[test]
    fn nv12_nv21_are_exactly_the_y_plane() {
        for enc in ["nv12", "nv21"] {
            // 7×5 (odd both ways), step 10: 5 Y rows + ⌈5/2⌉ = 3 chroma rows of 2·⌈7/2⌉ = 8.
            let (w, h, step) = (7usize, 5usize, 10usize);
            let mut d: Vec<u8> = (0..step * (h + 3)).map(|k| (k * 53 % 256) as u8).collect();
            for y in 0..h {
                for x in w..step {
                    d[y * step + x] = 0xEE; // padding never read
                }
            }
            let want: Vec<f32> = (0..h)
                .flat_map(|y| (0..w).map(move |x| y * step + x))
                .map(|k| d[k] as f32)
                .collect();
            for len in [step * (h + 3), step * (h + 2) + 8] {
                let img = decode(7, 5, enc, false, step as u32, &d[..len]).unwrap();
                assert_eq!(img.data, want, "{enc} len {len}");
                // Endianness does not apply to 8-bit samples.
                let img = decode(7, 5, enc, true, step as u32, &d[..len]).unwrap();
                assert_eq!(img.data, want, "{enc} len {len}");
            }
            // The chroma bytes do not change the grey.
            let mut d2 = d.clone();
            d2[step * h..].fill(0);
            assert_eq!(
                decode(7, 5, enc, false, step as u32, &d2).unwrap().data,
                want
            );
            // Truncated chroma, a Y plane alone, short and odd steps.
            assert_eq!(
                decode(7, 5, enc, false, 10, &d[..77]),
                Err(DecodeError::DataTooShort {
                    len: 77,
                    needed: 78
                })
            );
            assert_eq!(
                decode(7, 5, enc, false, 10, &d[..50]),
                Err(DecodeError::DataTooShort {
                    len: 50,
                    needed: 78
                })
            );
            assert_eq!(
                decode(7, 5, enc, false, 6, &d),
                Err(DecodeError::StepTooSmall { step: 6, min: 7 })
            );
            assert_eq!(
                decode(7, 5, enc, false, 7, &d),
                Err(DecodeError::StepTooSmallForChroma { step: 7, min: 8 })
            );
            // Even sizes: exactly step·height·1.5 bytes (cv_bridge's getHeightScaling).
            let d = vec![9u8; 8 * 6];
            assert_eq!(decode(8, 4, enc, false, 8, &d).unwrap().data, vec![9.0; 32]);
            assert!(decode(8, 4, enc, false, 8, &d[..47]).is_err());
        }
    }

    #[test]
    fn rgb16_family_matches_the_8bit_rule_in_both_byte_orders() {
        for (e16, e8, ch) in [
            ("rgb16", "rgb8", 3),
            ("bgr16", "bgr8", 3),
            ("rgba16", "rgba8", 4),
            ("bgra16", "bgra8", 4),
        ] {
            let (w, h, pad) = (7usize, 5usize, 3usize);
            let s8 = w * ch + pad;
            let d8: Vec<u8> = (0..s8 * h).map(|k| (k * 37 % 256) as u8).collect();
            let want = decode(7, 5, e8, false, s8 as u32, &d8).unwrap();
            let s16 = 2 * s8;
            for big in [false, true] {
                let d16: Vec<u8> = d8
                    .iter()
                    .flat_map(|&v| {
                        let v = v as u16 * 257;
                        if big {
                            v.to_be_bytes()
                        } else {
                            v.to_le_bytes()
                        }
                    })
                    .collect();
                // 257·v ÷ 257 is v exactly: the same bits as the 8-bit image.
                let got = decode(7, 5, e16, big, s16 as u32, &d16).unwrap();
                assert_eq!(got, want, "{e16} big={big}");
            }
            // Byte order with unequal bytes: one pixel, R = 0x0100, G = 0x0200, B = 0x0300
            // (channel order per encoding; alpha junk).
            let px = |big: bool| -> Vec<u8> {
                let (r, g, b) = (0x0100u16, 0x0200u16, 0x0300u16);
                let order = if e16.starts_with("bgr") {
                    [b, g, r]
                } else {
                    [r, g, b]
                };
                let mut v: Vec<u16> = order.to_vec();
                if ch == 4 {
                    v.push(0xFFFF);
                }
                v.iter()
                    .flat_map(|x| {
                        if big {
                            x.to_be_bytes()
                        } else {
                            x.to_le_bytes()
                        }
                    })
                    .collect()
            };
            let y = luma_f(256.0 / 257.0, 512.0 / 257.0, 768.0 / 257.0);
            for big in [false, true] {
                let img = decode(1, 1, e16, big, 2 * ch as u32, &px(big)).unwrap();
                assert!((img.data[0] - y).abs() < 1e-5, "{e16} big={big}: {img:?}");
                let img = decode(1, 1, e16, !big, 2 * ch as u32, &px(big)).unwrap();
                assert!(
                    (img.data[0] - y / 256.0).abs() < 1e-5,
                    "{e16} swapped: {img:?}"
                );
            }
            assert_eq!(
                decode(7, 5, e16, false, (w * ch * 2 - 1) as u32, &[0; 1000]),
                Err(DecodeError::StepTooSmall {
                    step: (w * ch * 2 - 1) as u64,
                    min: (w * ch * 2) as u64
                })
            );
            assert_eq!(
                decode(
                    7,
                    5,
                    e16,
                    false,
                    s16 as u32,
                    &vec![0; s16 * 4 + w * ch * 2 - 1]
                ),
                Err(DecodeError::DataTooShort {
                    len: s16 * 4 + w * ch * 2 - 1,
                    needed: (s16 * 4 + w * ch * 2) as u64
                })
            );
            // White stays on the scale.
            let white = vec![0xFFu8; 2 * ch];
            let v = decode(1, 1, e16, false, 2 * ch as u32, &white)
                .unwrap()
                .data[0];
            assert!(
                (0.0..=255.0).contains(&v) && (v - 255.0).abs() < 1e-3,
                "{e16}: {v}"
            );
        }
    }

    #[test]
    fn new_encodings_same_bits_on_every_tier() {
        let (w, h, step) = (13u32, 7u32, 13 * 8 + 5);
        let d: Vec<u8> = (0..step as usize * 12)
            .map(|k| (k * 29 % 256) as u8)
            .collect();
        for enc in [
            "rgb16",
            "bgr16",
            "rgba16",
            "bgra16",
            "nv12",
            "nv21",
            "bayer_rggb8",
            "bayer_grbg16",
        ] {
            for big in [false, true] {
                let mut first = None;
                for k in [Kernel::Portable, Kernel::Avx2, Kernel::Avx512, Kernel::Neon] {
                    let mut out = GreyImage::default();
                    decode_into_for(k, w, h, enc, big, step, &d, &mut out).unwrap();
                    match &first {
                        None => first = Some(out),
                        Some(f) => assert_eq!(&out, f, "{enc} {k:?}"),
                    }
                }
            }
        }
    }

    /// Decode time per 640×480 frame of every encoding (median of 50); run with
    /// `cargo test --release --lib decode_timing -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn decode_timing_640x480() {
        let (w, h) = (640u32, 480u32);
        let mut out = GreyImage::default();
        for enc in [
            "mono8",
            "rgb8",
            "bgra8",
            "mono16",
            "rgb16",
            "rgba16",
            "nv12",
            "bayer_rggb8",
            "bayer_bggr16",
        ] {
            let l = Layout::from_encoding(enc).unwrap();
            let step = w * l.bytes_per_pixel() as u32;
            let rows = if matches!(l, Layout::Nv12 | Layout::Nv21) {
                h * 3 / 2
            } else {
                h
            };
            let d: Vec<u8> = (0..(step * rows) as usize)
                .map(|k| (k * 29 % 256) as u8)
                .collect();
            let mut t = Vec::new();
            for _ in 0..50 {
                let s = std::time::Instant::now();
                decode_into(w, h, enc, false, step, &d, &mut out).unwrap();
                t.push(s.elapsed().as_secs_f64() * 1e3);
            }
            t.sort_by(f64::total_cmp);
            println!(
                "decode 640x480 {enc:>13}: median {:.3} ms (min {:.3})",
                t[25], t[0]
            );
        }
    }

    #[test]
    fn compressed_png_grey16_colour_and_garbage() {
        let png = |img: image::DynamicImage| {
            let mut buf = Vec::new();
            img.write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png)
                .unwrap();
            buf
        };
        let g = image::GrayImage::from_fn(8, 4, |x, y| image::Luma([(x * 10 + y) as u8]));
        let d = decompress("png", &png(g.into())).unwrap();
        assert_eq!((d.width, d.height, d.encoding, d.step), (8, 4, "mono8", 8));
        assert_eq!(d.data[9], 11);
        // 16-bit grey is a grey source too (mono8, not an rgb8 detour).
        let g16 = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(8, 4, |x, _| {
            image::Luma([(x * 8000) as u16])
        });
        let d = decompress("png", &png(image::DynamicImage::ImageLuma16(g16))).unwrap();
        assert_eq!(d.encoding, "mono8");
        let rgb = image::RgbImage::from_fn(8, 4, |x, _| image::Rgb([x as u8 * 20, 0, 255]));
        let d = decompress("png", &png(rgb.into())).unwrap();
        assert_eq!((d.encoding, d.step), ("rgb8", 24));
        let mut out = GreyImage::default();
        assert!(
            decode_compressed_into(
                Kernel::Portable,
                "png",
                &png(image::GrayImage::new(8, 8).into()),
                &mut out
            )
            .is_ok()
        );
        assert_eq!((out.width, out.height), (8, 8));
        let e = decompress("jpeg", &[1, 2, 3]).unwrap_err();
        assert!(e.to_string().contains("jpeg"), "{e}");
    }
}
