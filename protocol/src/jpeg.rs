//! JPEG stereo codec for the camera stream.
//!
//! The robot encodes each eye of the ZED Mini (1280×720 RGB8, 30 Hz) as its own baseline JPEG
//! (4:2:0 chroma subsampling, quality 80 by default); the operator decodes them.
//!
//! Backends, chosen by measurement (numbers in `docs/benchmarks.md`, section "JPEG codec",
//! from `benches/jpeg.rs`, which compares all candidates in one run on a synthetic scene):
//!
//! - **Encoding: libjpeg-turbo** through the `turbojpeg` crate (system `libturbojpeg` ≥ 2.0,
//!   found with pkg-config). The pure-Rust `jpeg-encoder` 0.7 (AVX2) was 3.8–4.1× slower with
//!   the same box-filtered 4:2:0 chroma, 2.9–3.2× with its nearest-sample chroma (which costs
//!   0.5 dB PSNR): outside the 2× budget. It also has SIMD only for x86 AVX2, none for ARM.
//! - **Decoding: `zune-jpeg` 0.5** (pure Rust), 1.1–1.3× the time of libjpeg-turbo, within
//!   budget, so the untrusted bytes that arrive over the network are parsed by memory-safe
//!   code. (0.4.21 panicked on corrupted sampling factors and scan data; 0.5.15 did not.)
//!
//! Decoding treats its input as untrusted: [`peek_dimensions`] walks the marker segments up to
//! the frame header (SOF) without allocating, [`JpegCodec::decode_rgb`] rejects a header that
//! claims more than its [`DecodeLimits`] before any pixel buffer is allocated, runs `zune-jpeg`
//! in strict mode and requires the stream to end with an EOI marker, so a truncated frame is an
//! error rather than a partly grey picture.

use turbojpeg::{Compressor, Image, PixelFormat, Subsamp};
use zune_jpeg::JpegDecoder;
use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

/// Default JPEG quality of the camera stream.
pub const DEFAULT_QUALITY: u8 = 80;

/// Largest width or height a JPEG header can describe (the SOF fields are 16-bit).
pub const MAX_JPEG_DIMENSION: u32 = u16::MAX as u32;

/// Largest width or height the encoder accepts (libjpeg's `JPEG_MAX_DIMENSION`).
pub const MAX_ENCODE_DIMENSION: u32 = 65_500;

/// Errors of the JPEG codec. Every failure on bad input is one of these, never a panic.
///
/// Not `Clone`/`PartialEq`: the library errors it carries as sources are neither; tests match
/// on the variant.
#[derive(Debug, thiserror::Error)]
pub enum JpegError {
    /// Quality outside `1..=100`.
    #[error("JPEG quality must be in 1..=100, got {0}")]
    BadQuality(u8),
    /// Width or height is zero or too large (above 65500 to encode, 65535 in a header), or
    /// `width * height * 3` overflows `usize`.
    #[error("bad image dimensions {width}x{height}")]
    BadDimensions {
        /// Requested or claimed width.
        width: u32,
        /// Requested or claimed height.
        height: u32,
    },
    /// The RGB buffer is not exactly `width * height * 3` bytes.
    #[error("RGB buffer has {got} bytes, expected {expected} (width * height * 3)")]
    BufferSize {
        /// `width * height * 3`.
        expected: usize,
        /// Actual buffer length.
        got: usize,
    },
    /// The JPEG header claims a size above the caller's [`DecodeLimits`].
    #[error("JPEG claims {width}x{height}, over the decode limit {max_width}x{max_height}")]
    TooLarge {
        /// Width claimed by the frame header.
        width: u32,
        /// Height claimed by the frame header.
        height: u32,
        /// Limit in force.
        max_width: u32,
        /// Limit in force.
        max_height: u32,
    },
    /// Zero-length input.
    #[error("empty JPEG input")]
    Empty,
    /// The input does not start with the SOI marker `FF D8`.
    #[error("not a JPEG: missing start-of-image marker")]
    NotJpeg,
    /// The input ends before the frame header, or the stream does not end with EOI `FF D9`.
    #[error("truncated JPEG: {0}")]
    Truncated(&'static str),
    /// libjpeg-turbo failed to encode.
    #[error("JPEG encode failed: {0}")]
    Encode(#[source] turbojpeg::Error),
    /// The input is malformed (found by our own header checks, said in words).
    #[error("JPEG decode failed: {0}")]
    Decode(String),
    /// zune-jpeg refused the input (malformed, or a feature it does not support).
    #[error("JPEG decode failed: {0}")]
    Zune(#[source] zune_jpeg::errors::DecodeErrors),
    /// libjpeg-turbo refused the input ([`JpegCodec::decode_rgb_libjpeg`]).
    #[error("JPEG decode failed: {0}")]
    Turbo(#[source] turbojpeg::Error),
}

/// Limits applied to a JPEG's claimed size before decoding it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecodeLimits {
    /// Largest accepted width in pixels.
    pub max_width: u32,
    /// Largest accepted height in pixels.
    pub max_height: u32,
}

impl Default for DecodeLimits {
    /// 4096 × 4096 (48 MiB of RGB8 at most).
    fn default() -> Self {
        Self {
            max_width: 4096,
            max_height: 4096,
        }
    }
}

impl DecodeLimits {
    fn check(self, width: u32, height: u32) -> Result<(), JpegError> {
        if width > self.max_width || height > self.max_height {
            return Err(JpegError::TooLarge {
                width,
                height,
                max_width: self.max_width,
                max_height: self.max_height,
            });
        }
        Ok(())
    }
}

/// A decoded image: row-major RGB8, `data.len() == width * height * 3`.
#[derive(Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major RGB8 pixels, no row padding.
    pub data: Vec<u8>,
}

impl std::fmt::Debug for RgbImage {
    // Not derived: a derived Debug would print megabytes of pixels in a failed assertion.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RgbImage")
            .field("width", &self.width)
            .field("height", &self.height)
            .field("data", &format_args!("[{} bytes]", self.data.len()))
            .finish()
    }
}

/// Baseline JPEG encoder/decoder for RGB8 frames, 4:2:0 chroma subsampling.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JpegCodec {
    quality: u8,
}

impl Default for JpegCodec {
    /// Quality [`DEFAULT_QUALITY`] (80).
    fn default() -> Self {
        Self {
            quality: DEFAULT_QUALITY,
        }
    }
}

/// `width * height * 3`, checking that both dimensions fit a JPEG and the product fits `usize`.
fn rgb_len(width: u32, height: u32) -> Result<usize, JpegError> {
    let bad = || JpegError::BadDimensions { width, height };
    if width == 0 || height == 0 || width > MAX_JPEG_DIMENSION || height > MAX_JPEG_DIMENSION {
        return Err(bad());
    }
    let w = usize::try_from(width).map_err(|_| bad())?;
    let h = usize::try_from(height).map_err(|_| bad())?;
    w.checked_mul(h)
        .and_then(|n| n.checked_mul(3))
        .ok_or_else(bad)
}

/// Checks an encoder input and returns its size as `usize`.
fn check_rgb(rgb: &[u8], width: u32, height: u32) -> Result<(usize, usize), JpegError> {
    if width > MAX_ENCODE_DIMENSION || height > MAX_ENCODE_DIMENSION {
        return Err(JpegError::BadDimensions { width, height });
    }
    let expected = rgb_len(width, height)?;
    if rgb.len() != expected {
        return Err(JpegError::BufferSize {
            expected,
            got: rgb.len(),
        });
    }
    let bad = || JpegError::BadDimensions { width, height };
    Ok((
        usize::try_from(width).map_err(|_| bad())?,
        usize::try_from(height).map_err(|_| bad())?,
    ))
}

impl JpegCodec {
    /// A codec encoding at `quality` (`1..=100`).
    pub fn new(quality: u8) -> Result<Self, JpegError> {
        if !(1..=100).contains(&quality) {
            return Err(JpegError::BadQuality(quality));
        }
        Ok(Self { quality })
    }

    /// The encoding quality.
    pub fn quality(&self) -> u8 {
        self.quality
    }

    /// Encodes one row-major RGB8 image (`rgb.len() == width * height * 3`) as a baseline
    /// JFIF JPEG with 4:2:0 chroma subsampling (libjpeg-turbo, accurate integer DCT).
    pub fn encode_rgb(&self, rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, JpegError> {
        let (w, h) = check_rgb(rgb, width, height)?;
        self.encode_checked(rgb, w, h)
    }

    fn encode_checked(
        &self,
        rgb: &[u8],
        width: usize,
        height: usize,
    ) -> Result<Vec<u8>, JpegError> {
        // A fresh handle per call costs well under a microsecond (measured), against
        // milliseconds per frame, and keeps the codec `Copy` and free of shared state.
        let mut compressor = Compressor::new().map_err(JpegError::Encode)?;
        compressor.set_quality(i32::from(self.quality));
        compressor.set_subsamp(Subsamp::Sub2x2);
        let image = Image {
            pixels: rgb,
            width,
            pitch: width * 3,
            height,
            format: PixelFormat::RGB,
        };
        // turbojpeg asserts (panics) on an inconsistent image; check_rgb made it consistent.
        compressor.compress_to_vec(image).map_err(JpegError::Encode)
    }

    /// Encodes the two eyes of a stereo frame (same size) and returns `(left, right)`.
    ///
    /// The right eye is encoded on a second thread while the calling thread encodes the
    /// left one. Measured on the 2-core bench machine (`docs/benchmarks.md`): with the
    /// second core free this takes 0.56–0.64× the time of two sequential
    /// [`encode_rgb`](Self::encode_rgb) calls (lower frame latency); with both cores already
    /// busy it was 5–16 % slower. The output is identical either way.
    pub fn encode_stereo(
        &self,
        left: &[u8],
        right: &[u8],
        width: u32,
        height: u32,
    ) -> Result<(Vec<u8>, Vec<u8>), JpegError> {
        // Validate both eyes before starting any work, so errors do not depend on scheduling.
        let (w, h) = check_rgb(left, width, height)?;
        check_rgb(right, width, height)?;
        std::thread::scope(|s| {
            let right_job = s.spawn(|| self.encode_checked(right, w, h));
            let left_jpeg = self.encode_checked(left, w, h);
            let right_jpeg = match right_job.join() {
                Ok(result) => result,
                // A panic in the encoder is a bug, not bad input: propagate it unchanged,
                // exactly as a sequential call would.
                Err(payload) => std::panic::resume_unwind(payload),
            };
            Ok((left_jpeg?, right_jpeg?))
        })
    }

    /// Decodes a JPEG into RGB8.
    ///
    /// The frame header is checked against `limits` before anything is allocated. Grayscale
    /// JPEGs are expanded to RGB. Empty, garbage or truncated input and unsupported JPEG
    /// variants (12-bit, arithmetic coding, lossless) give a [`JpegError`].
    pub fn decode_rgb(jpeg: &[u8], limits: DecodeLimits) -> Result<RgbImage, JpegError> {
        let (width, height, len) = checked_frame(jpeg, limits)?;

        let to_usize = |v: u32| usize::try_from(v).unwrap_or(usize::MAX);
        let options = DecoderOptions::default()
            // Backstop in case zune-jpeg reads the header differently from `peek_dimensions`.
            .set_max_width(to_usize(limits.max_width))
            .set_max_height(to_usize(limits.max_height))
            .set_strict_mode(true)
            .jpeg_set_out_colorspace(ColorSpace::RGB);
        let mut decoder = JpegDecoder::new_with_options(ZCursor::new(jpeg), options);
        decoder.decode_headers().map_err(JpegError::Zune)?;

        let dims = decoder
            .dimensions()
            .ok_or_else(|| JpegError::Decode("no frame header".into()))?;
        if dims != (to_usize(width), to_usize(height)) {
            return Err(JpegError::Decode(format!(
                "frame header mismatch: {width}x{height} at the first SOF, decoder read {}x{}",
                dims.0, dims.1
            )));
        }

        let gray = decoder.output_colorspace() == Some(ColorSpace::Luma);
        let out_len = if gray { len / 3 } else { len };
        if decoder.output_buffer_size() != Some(out_len) {
            return Err(JpegError::Decode(format!(
                "unsupported output colour space {:?}",
                decoder.output_colorspace()
            )));
        }
        let mut data = vec![0u8; out_len];
        decoder.decode_into(&mut data).map_err(JpegError::Zune)?;
        if gray {
            data = data.iter().flat_map(|&l| [l, l, l]).collect();
        }
        Ok(RgbImage {
            width,
            height,
            data,
        })
    }

    /// Decodes a JPEG into RGB8 with libjpeg-turbo (ISLOW IDCT, fancy upsampling: the
    /// library's defaults, and what Pillow — so `kubi_train`'s training data — decodes with),
    /// after the same header, size-limit and EOI checks as [`JpegCodec::decode_rgb`].
    ///
    /// For the inference server, whose pixels must be the ones the models were trained on:
    /// zune-jpeg ([`JpegCodec::decode_rgb`]) differs from libjpeg-turbo by up to a few levels
    /// (`models/tests/decode_parity.rs`). Everything else (the operator's view) decodes with
    /// zune-jpeg, keeping the parsing of network bytes in memory-safe code; here libjpeg-turbo
    /// parses them, behind the Rust header checks.
    pub fn decode_rgb_libjpeg(jpeg: &[u8], limits: DecodeLimits) -> Result<RgbImage, JpegError> {
        let (width, height, len) = checked_frame(jpeg, limits)?;
        let mut d = turbojpeg::Decompressor::new().map_err(JpegError::Turbo)?;
        let header = d.read_header(jpeg).map_err(JpegError::Turbo)?;
        let (w, h) = (width as usize, height as usize);
        if (header.width, header.height) != (w, h) {
            return Err(JpegError::Decode(format!(
                "frame header mismatch: {width}x{height} at the first SOF, libjpeg-turbo read {}x{}",
                header.width, header.height
            )));
        }
        let mut data = vec![0u8; len];
        let image = Image {
            pixels: data.as_mut_slice(),
            width: w,
            pitch: w * 3,
            height: h,
            format: PixelFormat::RGB,
        };
        d.decompress(jpeg, image).map_err(JpegError::Turbo)?;
        Ok(RgbImage {
            width,
            height,
            data,
        })
    }
}

/// The checks both decoders make before allocating: the frame header's size (within `limits`),
/// the stream's end (EOI) and the RGB8 length.
fn checked_frame(jpeg: &[u8], limits: DecodeLimits) -> Result<(u32, u32, usize), JpegError> {
    let (width, height) = peek_dimensions(jpeg)?;
    limits.check(width, height)?;
    if !jpeg.ends_with(&[0xFF, 0xD9]) {
        return Err(JpegError::Truncated("stream does not end with EOI"));
    }
    Ok((width, height, rgb_len(width, height)?))
}

/// Width and height from a JPEG's frame header (SOF), without decoding or allocating.
///
/// Walks the marker segments from SOI to the first SOF marker. Errors: [`JpegError::Empty`],
/// [`JpegError::NotJpeg`], [`JpegError::Truncated`] if the input ends before the frame header,
/// [`JpegError::BadDimensions`] for a zero width or height (the DNL marker is not supported),
/// [`JpegError::Decode`] for malformed segments or a scan before the frame header.
pub fn peek_dimensions(jpeg: &[u8]) -> Result<(u32, u32), JpegError> {
    if jpeg.is_empty() {
        return Err(JpegError::Empty);
    }
    if !jpeg.starts_with(&[0xFF, 0xD8]) {
        return Err(JpegError::NotJpeg);
    }
    let truncated = || JpegError::Truncated("input ends before the frame header");
    let byte = |i: usize| jpeg.get(i).copied().ok_or_else(truncated);
    let be16 = |i: usize| Ok::<_, JpegError>(u16::from_be_bytes([byte(i)?, byte(i + 1)?]));

    let mut i = 2;
    loop {
        if byte(i)? != 0xFF {
            return Err(JpegError::Decode(format!(
                "expected a marker at offset {i}"
            )));
        }
        // Any number of 0xFF fill bytes may precede a marker code.
        while byte(i)? == 0xFF {
            i += 1;
        }
        let marker = byte(i)?;
        i += 1;
        match marker {
            // Start of frame, all coding processes (C4 = DHT, C8 = JPG, CC = DAC are not SOF).
            0xC0..=0xCF if !matches!(marker, 0xC4 | 0xC8 | 0xCC) => {
                let length = be16(i)?;
                if length < 8 {
                    return Err(JpegError::Decode(format!(
                        "frame header length {length} < 8"
                    )));
                }
                let height = u32::from(be16(i + 3)?);
                let width = u32::from(be16(i + 5)?);
                if width == 0 || height == 0 {
                    return Err(JpegError::BadDimensions { width, height });
                }
                return Ok((width, height));
            }
            // Stand-alone markers without a length field: TEM, RST0..RST7.
            0x01 | 0xD0..=0xD7 => {}
            0xD8 => return Err(JpegError::Decode("second start-of-image marker".into())),
            0xD9 => return Err(JpegError::Decode("end of image before frame header".into())),
            0xDA => return Err(JpegError::Decode("scan before frame header".into())),
            0x00 => return Err(JpegError::Decode(format!("invalid marker at offset {i}"))),
            // Every other marker carries a segment whose length includes its own two bytes.
            _ => {
                let length = usize::from(be16(i)?);
                if length < 2 {
                    return Err(JpegError::Decode(format!(
                        "segment length {length} < 2 at offset {i}"
                    )));
                }
                i += length;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_scene::{self, desk_scene, psnr, stereo_pair};
    use proptest::prelude::*;

    const W: u32 = 1280;
    const H: u32 = 720;

    fn small_jpeg() -> Vec<u8> {
        let rgb = desk_scene(48, 32);
        JpegCodec::default().encode_rgb(&rgb, 48, 32).unwrap()
    }

    /// Offset of the first SOF0 marker's segment (after `FF C0`).
    fn sof0_offset(jpeg: &[u8]) -> usize {
        jpeg.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap() + 2
    }

    #[test]
    fn quality_range() {
        assert!(matches!(JpegCodec::new(0), Err(JpegError::BadQuality(0))));
        assert!(matches!(
            JpegCodec::new(101),
            Err(JpegError::BadQuality(101))
        ));
        assert_eq!(JpegCodec::new(1).unwrap().quality(), 1);
        assert_eq!(JpegCodec::new(100).unwrap().quality(), 100);
        assert_eq!(JpegCodec::default().quality(), 80);
        assert_eq!(
            DecodeLimits::default(),
            DecodeLimits {
                max_width: 4096,
                max_height: 4096
            }
        );
    }

    #[test]
    fn round_trip_720p_scene() {
        let rgb = desk_scene(W, H);
        let jpeg = JpegCodec::default().encode_rgb(&rgb, W, H).unwrap();
        // A textured frame compresses but not absurdly: guards against a flat test image.
        assert!(
            jpeg.len() > 50_000 && jpeg.len() < 600_000,
            "size {}",
            jpeg.len()
        );
        let img = JpegCodec::decode_rgb(&jpeg, DecodeLimits::default()).unwrap();
        assert_eq!((img.width, img.height), (W, H));
        assert_eq!(img.data.len(), rgb.len());
        let db = psnr(&rgb, &img.data);
        assert!(db > 30.0, "PSNR {db:.2} dB at q80");
    }

    #[test]
    fn quality_orders_size_and_psnr() {
        let rgb = desk_scene(320, 240);
        let enc = |q| {
            JpegCodec::new(q)
                .unwrap()
                .encode_rgb(&rgb, 320, 240)
                .unwrap()
        };
        let (lo, hi) = (enc(30), enc(95));
        assert!(lo.len() < hi.len());
        let dec = |j: &[u8]| {
            JpegCodec::decode_rgb(j, DecodeLimits::default())
                .unwrap()
                .data
        };
        assert!(psnr(&rgb, &dec(&lo)) < psnr(&rgb, &dec(&hi)));
    }

    #[test]
    fn odd_and_tiny_sizes() {
        for (w, h) in [
            (641, 359),
            (1, 1),
            (3, 2),
            (17, 9),
            (9, 17),
            (1, 300),
            (300, 1),
        ] {
            let rgb = desk_scene(w, h);
            let jpeg = JpegCodec::default().encode_rgb(&rgb, w, h).unwrap();
            assert_eq!(peek_dimensions(&jpeg).unwrap(), (w, h));
            let img = JpegCodec::decode_rgb(&jpeg, DecodeLimits::default()).unwrap();
            assert_eq!((img.width, img.height), (w, h), "{w}x{h}");
            assert_eq!(img.data.len(), (w * h * 3) as usize);
            if w * h > 1000 {
                let db = psnr(&rgb, &img.data);
                assert!(db > 28.0, "{w}x{h}: PSNR {db:.2}");
            }
        }
    }

    #[test]
    fn peek_dimensions_agrees_with_encoder() {
        for (w, h) in [(1280, 720), (641, 359), (8, 8), (65500, 1), (1, 65500)] {
            let rgb = vec![128u8; (w * h * 3) as usize];
            let jpeg = JpegCodec::default().encode_rgb(&rgb, w, h).unwrap();
            assert_eq!(peek_dimensions(&jpeg).unwrap(), (w, h));
        }
    }

    #[test]
    fn wrong_buffer_length_and_bad_dimensions() {
        let codec = JpegCodec::default();
        let rgb = desk_scene(64, 48);
        match codec.encode_rgb(&rgb[..rgb.len() - 1], 64, 48) {
            Err(JpegError::BufferSize { expected, got }) => {
                assert_eq!((expected, got), (64 * 48 * 3, 64 * 48 * 3 - 1));
            }
            other => panic!("{other:?}"),
        }
        let mut long = rgb.clone();
        long.push(0);
        assert!(matches!(
            codec.encode_rgb(&long, 64, 48),
            Err(JpegError::BufferSize { .. })
        ));
        assert!(matches!(
            codec.encode_rgb(&[], 0, 48),
            Err(JpegError::BadDimensions { width: 0, .. })
        ));
        assert!(matches!(
            codec.encode_rgb(&[], 64, 0),
            Err(JpegError::BadDimensions { height: 0, .. })
        ));
        assert!(matches!(
            codec.encode_rgb(&[0; 3 * 70_000], 70_000, 1),
            Err(JpegError::BadDimensions { .. })
        ));
        // libjpeg's limit is 65500, below the 16-bit header field.
        assert!(matches!(
            codec.encode_rgb(&[0; 3 * 65_501], 65_501, 1),
            Err(JpegError::BadDimensions { width: 65_501, .. })
        ));
        assert!(matches!(
            codec.encode_rgb(&[0; 3 * 65_501], 1, 65_501),
            Err(JpegError::BadDimensions { height: 65_501, .. })
        ));
        // Stereo: either eye wrong is an error, before any encoding.
        assert!(matches!(
            codec.encode_stereo(&rgb, &rgb[..10], 64, 48),
            Err(JpegError::BufferSize { got: 10, .. })
        ));
        assert!(matches!(
            codec.encode_stereo(&rgb[..10], &rgb, 64, 48),
            Err(JpegError::BufferSize { got: 10, .. })
        ));
    }

    #[test]
    fn stereo_matches_mono() {
        let (l, r) = stereo_pair(320, 180);
        let codec = JpegCodec::default();
        let (jl, jr) = codec.encode_stereo(&l, &r, 320, 180).unwrap();
        assert_eq!(jl, codec.encode_rgb(&l, 320, 180).unwrap());
        assert_eq!(jr, codec.encode_rgb(&r, 320, 180).unwrap());
    }

    #[test]
    fn empty_and_garbage() {
        let lim = DecodeLimits::default();
        assert!(matches!(
            JpegCodec::decode_rgb(&[], lim),
            Err(JpegError::Empty)
        ));
        assert!(matches!(peek_dimensions(&[]), Err(JpegError::Empty)));
        assert!(matches!(
            JpegCodec::decode_rgb(b"GIF89a", lim),
            Err(JpegError::NotJpeg)
        ));
        assert!(matches!(
            JpegCodec::decode_rgb(&[0xFF], lim),
            Err(JpegError::NotJpeg)
        ));
        assert!(matches!(
            JpegCodec::decode_rgb(&[0xFF, 0xD8], lim),
            Err(JpegError::Truncated(_))
        ));
        assert!(matches!(
            JpegCodec::decode_rgb(&[0xFF, 0xD8, 0xFF, 0xD9], lim),
            Err(JpegError::Decode(_))
        ));
        assert!(matches!(
            JpegCodec::decode_rgb(&[0xFF, 0xD8, 0x12, 0x34], lim),
            Err(JpegError::Decode(_))
        ));
    }

    #[test]
    fn libjpeg_decode_round_trips_and_refuses_what_decode_rgb_refuses() {
        let lim = DecodeLimits::default();
        let (w, h) = (64, 48);
        let rgb = test_scene::desk_scene(w, h);
        let jpeg = JpegCodec::new(90).unwrap().encode_rgb(&rgb, w, h).unwrap();
        let a = JpegCodec::decode_rgb_libjpeg(&jpeg, lim).unwrap();
        assert_eq!((a.width, a.height), (w, h));
        assert!(test_scene::psnr(&rgb, &a.data) > 30.0);
        for bad in [&[][..], b"GIF89a", &[0xFF, 0xD8], &[0xFF, 0xD8, 0xFF, 0xD9]] {
            assert!(JpegCodec::decode_rgb_libjpeg(bad, lim).is_err(), "{bad:?}");
        }
        for n in 0..jpeg.len() {
            assert!(
                JpegCodec::decode_rgb_libjpeg(&jpeg[..n], lim).is_err(),
                "prefix {n}"
            );
        }
        let tight = DecodeLimits {
            max_width: 32,
            ..lim
        };
        assert!(matches!(
            JpegCodec::decode_rgb_libjpeg(&jpeg, tight),
            Err(JpegError::TooLarge { .. })
        ));
    }

    #[test]
    fn every_truncation_is_an_error() {
        let jpeg = small_jpeg();
        let sof_end = sof0_offset(&jpeg) + 7;
        for n in 0..jpeg.len() {
            let prefix = &jpeg[..n];
            let res = JpegCodec::decode_rgb(prefix, DecodeLimits::default());
            assert!(res.is_err(), "prefix of {n}/{} bytes decoded", jpeg.len());
            let peek = peek_dimensions(prefix);
            if n >= sof_end {
                assert!(matches!(peek, Ok((48, 32))), "prefix {n}");
            } else {
                assert!(peek.is_err(), "prefix {n}: {peek:?}");
            }
        }
        assert!(JpegCodec::decode_rgb(&jpeg, DecodeLimits::default()).is_ok());
    }

    #[test]
    fn decoder_errors_keep_the_library_error_as_source() {
        use std::error::Error as _;
        // A 12-bit frame header: our header walk accepts it, both decoders (8-bit) refuse it.
        let mut jpeg = small_jpeg();
        let sof = sof0_offset(&jpeg);
        jpeg[sof + 2] = 12;
        let lim = DecodeLimits::default();
        let zune = JpegCodec::decode_rgb(&jpeg, lim).unwrap_err();
        assert!(matches!(zune, JpegError::Zune(_)), "{zune:?}");
        assert!(zune.source().is_some());
        let turbo = JpegCodec::decode_rgb_libjpeg(&jpeg, lim).unwrap_err();
        assert!(matches!(turbo, JpegError::Turbo(_)), "{turbo:?}");
        let source = turbo.source().map(|s| s.to_string()).unwrap_or_default();
        assert!(
            turbo.to_string().ends_with(&source) && !source.is_empty(),
            "{turbo}"
        );
    }

    #[test]
    fn oversized_header_rejected_before_decoding() {
        let mut jpeg = small_jpeg();
        let sof = sof0_offset(&jpeg);
        // SOF0: length(2) precision(1) height(2) width(2).
        jpeg[sof + 3..sof + 5].copy_from_slice(&60000u16.to_be_bytes());
        jpeg[sof + 5..sof + 7].copy_from_slice(&60000u16.to_be_bytes());
        assert!(matches!(peek_dimensions(&jpeg), Ok((60000, 60000))));
        assert!(matches!(
            JpegCodec::decode_rgb(&jpeg, DecodeLimits::default()),
            Err(JpegError::TooLarge {
                width: 60000,
                height: 60000,
                max_width: 4096,
                max_height: 4096
            })
        ));
        // Limits apply per axis, and to honest headers too.
        let small = small_jpeg();
        let tight = DecodeLimits {
            max_width: 47,
            max_height: 4096,
        };
        assert!(matches!(
            JpegCodec::decode_rgb(&small, tight),
            Err(JpegError::TooLarge { width: 48, .. })
        ));
        let exact = DecodeLimits {
            max_width: 48,
            max_height: 32,
        };
        assert!(JpegCodec::decode_rgb(&small, exact).is_ok());
    }

    #[test]
    fn zero_dimension_header_rejected() {
        let mut jpeg = small_jpeg();
        let sof = sof0_offset(&jpeg);
        jpeg[sof + 3..sof + 5].copy_from_slice(&0u16.to_be_bytes());
        assert!(matches!(
            peek_dimensions(&jpeg),
            Err(JpegError::BadDimensions {
                width: 48,
                height: 0
            })
        ));
        assert!(JpegCodec::decode_rgb(&jpeg, DecodeLimits::default()).is_err());
    }

    /// JPEGs from another encoder decode too; this one is grayscale (jpeg-encoder, a
    /// dev-dependency kept for the bench comparison).
    #[test]
    fn grayscale_jpeg_expands_to_rgb() {
        use jpeg_encoder::{ColorType, Encoder};
        let gray: Vec<u8> = (0..32 * 16).map(|i| (i % 256) as u8).collect();
        let mut jpeg = Vec::new();
        Encoder::new(&mut jpeg, 90)
            .encode(&gray, 32, 16, ColorType::Luma)
            .unwrap();
        let img = JpegCodec::decode_rgb(&jpeg, DecodeLimits::default()).unwrap();
        assert_eq!(
            (img.width, img.height, img.data.len()),
            (32, 16, 32 * 16 * 3)
        );
        assert!(img.data.chunks(3).all(|p| p[0] == p[1] && p[1] == p[2]));
    }

    #[test]
    fn debug_does_not_dump_pixels() {
        let img = RgbImage {
            width: 2,
            height: 1,
            data: vec![1, 2, 3, 4, 5, 6],
        };
        assert_eq!(
            format!("{img:?}"),
            "RgbImage { width: 2, height: 1, data: [6 bytes] }"
        );
    }

    /// zune-jpeg 0.4.21 panicked (asserts in its upsampler and worker, out-of-bounds indexing
    /// in `mcu.rs`) on unusual chroma sampling factors, which is why the workspace uses 0.5:
    /// sweep every value of each component's sampling byte, alone and against a few others.
    #[test]
    fn any_sampling_factors_never_panic() {
        let base = small_jpeg();
        let sof = sof0_offset(&base);
        // SOF0: length(2) precision(1) height(2) width(2) count(1), then per component
        // id(1) sampling(1) table(1).
        let sampling = [sof + 9, sof + 12, sof + 15];
        for &a in &sampling {
            for &b in &sampling {
                for va in 0..=255u8 {
                    for vb in [0x11, 0x12, 0x21, 0x22, 0x14, 0x41, 0x44, 0x13, 0x31] {
                        let mut jpeg = base.clone();
                        jpeg[a] = va;
                        jpeg[b] = vb;
                        check_consistent(&jpeg);
                    }
                }
            }
        }
    }

    /// Small limits keep mutated headers from asking for big buffers, so cases stay fast.
    const FUZZ_LIMITS: DecodeLimits = DecodeLimits {
        max_width: 512,
        max_height: 512,
    };

    fn check_consistent(bytes: &[u8]) {
        if let Ok(img) = JpegCodec::decode_rgb(bytes, FUZZ_LIMITS) {
            assert_eq!(img.data.len(), img.width as usize * img.height as usize * 3);
            assert_eq!(peek_dimensions(bytes).ok(), Some((img.width, img.height)));
        }
        // The server's libjpeg-turbo path on the same bytes: an error or a consistent image.
        if let Ok(img) = JpegCodec::decode_rgb_libjpeg(bytes, FUZZ_LIMITS) {
            assert_eq!(img.data.len(), img.width as usize * img.height as usize * 3);
            assert_eq!(peek_dimensions(bytes).ok(), Some((img.width, img.height)));
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
            let _ = peek_dimensions(&bytes);
            check_consistent(&bytes);
        }

        #[test]
        fn arbitrary_bytes_after_soi_never_panic(
            tail in proptest::collection::vec(any::<u8>(), 0..2048)
        ) {
            let mut bytes = vec![0xFF, 0xD8, 0xFF];
            bytes.extend(tail);
            let _ = peek_dimensions(&bytes);
            check_consistent(&bytes);
        }

        /// Corrupting a valid JPEG reaches the decoder's deep paths (tables, scan data).
        #[test]
        fn corrupted_jpeg_never_panics(
            edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..12),
            cut in any::<prop::sample::Index>(),
            truncate in any::<bool>(),
        ) {
            let mut bytes = small_jpeg();
            for (at, value) in edits {
                let i = at.index(bytes.len());
                bytes[i] = value;
            }
            if truncate {
                bytes.truncate(cut.index(bytes.len()));
            }
            let _ = peek_dimensions(&bytes);
            check_consistent(&bytes);
        }
    }
}
