//! The UVC stereo camera's frame path (issue #14), the parts that need no device: a ZED Mini
//! shows up over UVC as one side-by-side image, 2560×720 YUYV 4:2:2 at 30 Hz (the left eye in
//! the left half); this module splits such a buffer into the two eyes' RGB images, reads the
//! ZED's factory calibration file (`SN<serial>.conf`) for the intrinsics and the baseline, and
//! maps a V4L2 buffer's timestamp (the monotonic clock) onto the robot's clock.
//!
//! - **Colour**: YUYV is converted with the BT.601 matrix in limited range (Y 16–235, chroma
//!   16–240), the default of the UVC 1.5 colour matching descriptor (matrix coefficients
//!   SMPTE 170M), in 8-bit fixed point; each pair of pixels shares its chroma, so each eye's
//!   width must be even.
//! - **Buffers**: a row may be padded (V4L2's `bytesperline` ≥ 2 × width); a buffer shorter than
//!   its rows, or an odd or zero size, is a [`FrameError`], never a panic: the capture counts
//!   it and drops the frame. `SideBySide::split` reuses the images it is given; `UvcCamera`
//!   hands its images out whole (a `StereoImage` owns them) and the next split makes new
//!   ones — one allocation per eye and frame, no copy. The two eyes are converted on two
//!   threads (a scoped thread per frame: measured in `cargo bench -p kubi-robot --bench uvc`).
//! - **Calibration**: the file's `[LEFT_CAM_<res>]`/`[RIGHT_CAM_<res>]` sections (`fx fy cx cy`,
//!   `k1 k2 p1 p2 k3`) and `[STEREO]` (`Baseline` in mm, `TY TZ` mm, `CV_<res> RX_<res> RZ_<res>`
//!   rad) for the resolution in use (`2K` 2208×1242, `FHD` 1920×1080, `HD` 1280×720, `VGA`
//!   672×376 per eye).
//!
//! [`UvcCamera`] puts it together as a [`StereoCamera`]: the V4L2 mmap capture
//! ([`super::v4l2`]), the split, the buffer's stamp on the robot's clock (the clock pair re-taken
//! every [`CLOCK_PAIR_EVERY`] frames), the neck pose at that stamp ([`NeckAt`]), the intrinsics;
//! dropped frames (sequence gaps) and corrupt or short buffers are counted ([`UvcStats`]).
//! `robot.toml`'s `[camera] backend = "uvc"` names it. **None of this has run against a real
//! ZED Mini or any V4L2 device** (none here, and no V4L2 virtual device).
//!
//! Must not: panic on any buffer or file content, copy a frame's pixels more than the
//! conversion does, or know what the frames are for.

use kubi_protocol::camera::Intrinsics;
use kubi_protocol::jpeg::RgbImage;
use kubi_protocol::messages::NeckPose;

use crate::hardware::{HwError, StereoCamera, StereoImage};

/// A frame the split cannot use.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("side-by-side frame {width}×{height}: the width must split into two even halves")]
    BadSize { width: u32, height: u32 },
    #[error("row stride {stride} bytes is less than the row's {row} bytes")]
    BadStride { stride: usize, row: usize },
    #[error("short buffer: {got} bytes, a {width}×{height} YUYV frame needs {want}")]
    Short {
        got: usize,
        want: usize,
        width: u32,
        height: u32,
    },
}

/// The two eyes of a side-by-side YUYV frame `width`×`height` (both eyes together).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SideBySide {
    pub width: u32,
    pub height: u32,
}

impl SideBySide {
    /// The ZED Mini at HD: 2560×720.
    pub const ZED_MINI_HD: SideBySide = SideBySide {
        width: 2560,
        height: 720,
    };

    /// One eye's width.
    pub fn eye_width(&self) -> u32 {
        self.width / 2
    }

    fn check(&self) -> Result<(), FrameError> {
        if self.width == 0 || self.height == 0 || !self.width.is_multiple_of(4) {
            return Err(FrameError::BadSize {
                width: self.width,
                height: self.height,
            });
        }
        Ok(())
    }

    /// Two black images of one eye's size, for [`SideBySide::split`] to fill.
    pub fn images(&self) -> Result<[RgbImage; 2], FrameError> {
        self.check()?;
        let (w, h) = (self.eye_width(), self.height);
        let image = || RgbImage {
            width: w,
            height: h,
            data: vec![0; w as usize * h as usize * 3],
        };
        Ok([image(), image()])
    }

    /// Convert `buf` (rows of `stride` bytes; 0: unpadded, `2 × width`) into `eyes` (left,
    /// right), resized first if they are not one eye's size; the right eye on a second thread.
    pub fn split(
        &self,
        buf: &[u8],
        stride: usize,
        eyes: &mut [RgbImage; 2],
    ) -> Result<(), FrameError> {
        let stride = self.checked_stride(buf, stride)?;
        let [left, right] = eyes;
        std::thread::scope(|s| {
            s.spawn(|| self.convert(buf, stride, 1, right));
            self.convert(buf, stride, 0, left);
        });
        Ok(())
    }

    /// One eye (0 left, 1 right) of `buf` into `out`, on this thread.
    pub fn split_eye(
        &self,
        buf: &[u8],
        stride: usize,
        eye: usize,
        out: &mut RgbImage,
    ) -> Result<(), FrameError> {
        let stride = self.checked_stride(buf, stride)?;
        self.convert(buf, stride, eye.min(1), out);
        Ok(())
    }

    /// The row stride to use, once `buf` is known to hold every row.
    fn checked_stride(&self, buf: &[u8], stride: usize) -> Result<usize, FrameError> {
        self.check()?;
        let row = self.width as usize * 2;
        let stride = if stride == 0 { row } else { stride };
        if stride < row {
            return Err(FrameError::BadStride { stride, row });
        }
        let rows = self.height as usize;
        let want = stride * (rows - 1) + row;
        if buf.len() < want {
            return Err(FrameError::Short {
                got: buf.len(),
                want,
                width: self.width,
                height: self.height,
            });
        }
        Ok(stride)
    }

    /// Eye `eye` of a checked buffer into `out` (resized first if it is not one eye's size).
    fn convert(&self, buf: &[u8], stride: usize, eye: usize, out: &mut RgbImage) {
        let (w, h) = (self.eye_width(), self.height);
        let size = w as usize * h as usize * 3;
        if out.width != w || out.height != h || out.data.len() != size {
            *out = RgbImage {
                width: w,
                height: h,
                data: vec![0; size],
            };
        }
        let half = w as usize * 2;
        let rows_in = buf.chunks(stride).take(h as usize);
        for (line, dst) in rows_in.zip(out.data.chunks_exact_mut(w as usize * 3)) {
            yuyv_row(&line[eye * half..(eye + 1) * half], dst);
        }
    }
}

/// One row: `Y0 U Y1 V` per two pixels → `R G B R G B`.
fn yuyv_row(src: &[u8], dst: &mut [u8]) {
    for (quad, out) in src.chunks_exact(4).zip(dst.chunks_exact_mut(6)) {
        let (u, v) = (i32::from(quad[1]) - 128, i32::from(quad[3]) - 128);
        // BT.601 limited range ×256: R = 1.164 (Y−16) + 1.596 V, G = … − 0.391 U − 0.813 V,
        // B = … + 2.018 U.
        let (r, g, b) = (409 * v, -100 * u - 208 * v, 516 * u);
        for (k, y) in [quad[0], quad[2]].into_iter().enumerate() {
            let c = 298 * (i32::from(y) - 16) + 128;
            out[3 * k] = clamp8((c + r) >> 8);
            out[3 * k + 1] = clamp8((c + g) >> 8);
            out[3 * k + 2] = clamp8((c + b) >> 8);
        }
    }
}

fn clamp8(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

/// A ZED factory calibration's resolution (its section suffix), with each eye's size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Resolution {
    TwoK,
    Fhd,
    Hd,
    Vga,
}

impl Resolution {
    pub const ALL: [Resolution; 4] = [
        Resolution::TwoK,
        Resolution::Fhd,
        Resolution::Hd,
        Resolution::Vga,
    ];

    /// The suffix of the file's section names (`LEFT_CAM_HD`, `CV_HD`).
    pub fn suffix(self) -> &'static str {
        match self {
            Resolution::TwoK => "2K",
            Resolution::Fhd => "FHD",
            Resolution::Hd => "HD",
            Resolution::Vga => "VGA",
        }
    }

    /// One eye's size.
    pub fn size(self) -> (u32, u32) {
        match self {
            Resolution::TwoK => (2208, 1242),
            Resolution::Fhd => (1920, 1080),
            Resolution::Hd => (1280, 720),
            Resolution::Vga => (672, 376),
        }
    }

    /// The resolution of one eye `width`×`height`, if the ZED has it.
    pub fn for_eye(width: u32, height: u32) -> Option<Resolution> {
        Self::ALL.into_iter().find(|r| r.size() == (width, height))
    }
}

/// One eye's factory calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EyeCalibration {
    pub intrinsics: Intrinsics,
    /// Brown–Conrady `k1 k2 p1 p2 k3` (OpenCV's order of the five).
    pub distortion: [f64; 5],
}

/// What the file says for one resolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ZedCalibration {
    pub resolution: Resolution,
    pub left: EyeCalibration,
    pub right: EyeCalibration,
    /// The right camera's offset from the left along the baseline, m (`Baseline`, mm in the file).
    pub baseline_m: f64,
    /// Its other offsets, m (`TY`, `TZ`).
    pub ty_m: f64,
    pub tz_m: f64,
    /// Its rotation against the left camera, rad: about x, y (`CV`, convergence) and z.
    pub rx: f64,
    pub cv: f64,
    pub rz: f64,
}

/// A calibration file kubi cannot use.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibError {
    #[error("line {line}: {text:?} is neither `[section]`, `key=value` nor blank")]
    Syntax { line: usize, text: String },
    #[error("no [{section}] {key} (the file has no calibration for this resolution?)")]
    Missing { section: String, key: String },
    #[error("[{section}] {key}={value:?} is not a finite number")]
    Number {
        section: String,
        key: String,
        value: String,
    },
}

impl ZedCalibration {
    /// The calibration for `resolution` from the text of a `SN<serial>.conf` file.
    pub fn parse(text: &str, resolution: Resolution) -> Result<ZedCalibration, CalibError> {
        let mut entries: Vec<(String, String, String)> = Vec::new();
        let mut section = String::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
                continue;
            }
            if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                section = name.trim().to_owned();
                continue;
            }
            match line.split_once('=') {
                Some((k, v)) => {
                    entries.push((section.clone(), k.trim().to_owned(), v.trim().to_owned()))
                }
                None => {
                    return Err(CalibError::Syntax {
                        line: i + 1,
                        text: raw.to_owned(),
                    });
                }
            }
        }
        let get = |section: &str, key: &str| -> Result<f64, CalibError> {
            let value = entries
                .iter()
                .rev()
                .find(|(s, k, _)| s == section && k == key)
                .map(|(_, _, v)| v)
                .ok_or_else(|| CalibError::Missing {
                    section: section.to_owned(),
                    key: key.to_owned(),
                })?;
            value
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| CalibError::Number {
                    section: section.to_owned(),
                    key: key.to_owned(),
                    value: value.clone(),
                })
        };
        let res = resolution.suffix();
        let eye = |side: &str| -> Result<EyeCalibration, CalibError> {
            let s = format!("{side}_CAM_{res}");
            Ok(EyeCalibration {
                intrinsics: Intrinsics {
                    fx: get(&s, "fx")?,
                    fy: get(&s, "fy")?,
                    cx: get(&s, "cx")?,
                    cy: get(&s, "cy")?,
                },
                distortion: [
                    get(&s, "k1")?,
                    get(&s, "k2")?,
                    get(&s, "p1")?,
                    get(&s, "p2")?,
                    get(&s, "k3")?,
                ],
            })
        };
        let optional = |key: &str| match get("STEREO", key) {
            Err(CalibError::Missing { .. }) => Ok(0.0),
            other => other,
        };
        Ok(ZedCalibration {
            resolution,
            left: eye("LEFT")?,
            right: eye("RIGHT")?,
            baseline_m: get("STEREO", "Baseline")? / 1000.0,
            ty_m: optional("TY")? / 1000.0,
            tz_m: optional("TZ")? / 1000.0,
            rx: optional(&format!("RX_{res}"))?,
            cv: optional(&format!("CV_{res}"))?,
            rz: optional(&format!("RZ_{res}"))?,
        })
    }
}

/// V4L2 stamps a buffer with the monotonic clock (`V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`); the
/// robot's clock is ns since the UNIX epoch. A pair of readings of both clocks taken together
/// maps one onto the other (re-taken now and then: the two drift apart with NTP's slewing).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockMap {
    /// The monotonic reading, ns.
    pub monotonic_ns: u64,
    /// The robot clock's reading at the same moment, ns since the UNIX epoch.
    pub robot_ns: u64,
}

impl ClockMap {
    /// The robot-clock time of a buffer stamped `monotonic_ns` (before or after the pair).
    pub fn to_robot_ns(&self, monotonic_ns: u64) -> u64 {
        if monotonic_ns >= self.monotonic_ns {
            self.robot_ns
                .saturating_add(monotonic_ns - self.monotonic_ns)
        } else {
            self.robot_ns
                .saturating_sub(self.monotonic_ns - monotonic_ns)
        }
    }
}

/// Where the neck was at a robot-clock time (ns): the camera stamps each frame with the head's
/// pose at its exposure. The agent's neck reading, kept over the last frames, answers it.
pub type NeckAt = std::sync::Arc<dyn Fn(u64) -> NeckPose + Send + Sync>;

/// The ZED Mini (or any side-by-side UVC stereo camera) on a V4L2 device.
#[derive(Debug, Clone, PartialEq)]
pub struct UvcConfig {
    pub device: std::path::PathBuf,
    /// The side-by-side frame (both eyes): 2560×720 for the ZED Mini at HD.
    pub frame: SideBySide,
    pub fps: u32,
    /// Each eye's intrinsics and the baseline: from the ZED's factory file, or given.
    pub intrinsics: Intrinsics,
    pub baseline_m: f64,
    /// The longest wait for a frame.
    pub timeout: std::time::Duration,
}

/// What the camera has done.
#[derive(Debug, Default)]
pub struct UvcStats {
    pub frames: std::sync::atomic::AtomicU64,
    /// Frames the driver skipped (gaps in the buffers' sequence numbers).
    pub dropped: std::sync::atomic::AtomicU64,
    /// Buffers the driver flagged as corrupt, or too short for the frame: not used.
    pub bad: std::sync::atomic::AtomicU64,
}

/// Re-take the monotonic ↔ robot clock pair this often (frames): NTP slews the robot's clock.
pub const CLOCK_PAIR_EVERY: u64 = 300;

/// A V4L2 capture of side-by-side YUYV as a [`StereoCamera`]: each frame is split into the two
/// eyes, stamped with its V4L2 capture time on the robot's clock, and given the neck pose at
/// that time.
pub struct UvcCamera {
    cfg: UvcConfig,
    capture: super::v4l2::Capture,
    eyes: [RgbImage; 2],
    clock: ClockMap,
    neck_at: NeckAt,
    last_sequence: Option<u32>,
    stats: std::sync::Arc<UvcStats>,
}

impl std::fmt::Debug for UvcCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("UvcCamera")
            .field("cfg", &self.cfg)
            .field("capture", &self.capture)
            .finish_non_exhaustive()
    }
}

impl UvcCamera {
    /// Open the device and start streaming.
    pub fn open(cfg: UvcConfig, neck_at: NeckAt) -> Result<Self, HwError> {
        let eyes = cfg
            .frame
            .images()
            .map_err(|e| HwError::new("camera", e.to_string()))?;
        let capture =
            super::v4l2::Capture::open(&cfg.device, cfg.frame.width, cfg.frame.height, cfg.fps)
                .map_err(|e| HwError::new("camera", e.to_string()))?;
        Ok(UvcCamera {
            cfg,
            capture,
            eyes,
            clock: ClockMap {
                monotonic_ns: super::v4l2::monotonic_now_ns(),
                robot_ns: kubi_protocol::time::now_ns(),
            },
            neck_at,
            last_sequence: None,
            stats: std::sync::Arc::default(),
        })
    }

    pub fn stats(&self) -> &std::sync::Arc<UvcStats> {
        &self.stats
    }

    pub fn format(&self) -> &super::v4l2::StreamFormat {
        self.capture.format()
    }
}

impl StereoCamera for UvcCamera {
    fn capture(&mut self) -> Result<StereoImage, HwError> {
        use std::sync::atomic::Ordering;
        let err = |e: String| HwError::new("camera", e);
        if self
            .stats
            .frames
            .load(Ordering::Relaxed)
            .is_multiple_of(CLOCK_PAIR_EVERY)
        {
            self.clock = ClockMap {
                monotonic_ns: super::v4l2::monotonic_now_ns(),
                robot_ns: kubi_protocol::time::now_ns(),
            };
        }
        let stride = self.capture.format().bytes_per_line as usize;
        let frame = self
            .capture
            .next_frame(self.cfg.timeout)
            .map_err(|e| err(e.to_string()))?;
        if let Some(last) = self.last_sequence {
            let gap = frame.sequence.wrapping_sub(last).saturating_sub(1);
            self.stats
                .dropped
                .fetch_add(u64::from(gap), Ordering::Relaxed);
        }
        self.last_sequence = Some(frame.sequence);
        if frame.error {
            self.stats.bad.fetch_add(1, Ordering::Relaxed);
            return Err(err(format!(
                "frame {} flagged corrupt by the driver",
                frame.sequence
            )));
        }
        let stamp_ns = frame
            .monotonic_ns
            .map_or_else(kubi_protocol::time::now_ns, |m| self.clock.to_robot_ns(m));
        if let Err(e) = self.cfg.frame.split(frame.data, stride, &mut self.eyes) {
            self.stats.bad.fetch_add(1, Ordering::Relaxed);
            return Err(err(e.to_string()));
        }
        self.stats.frames.fetch_add(1, Ordering::Relaxed);
        // The images go out whole (no copy); the next split makes new ones.
        let empty = || RgbImage {
            width: 0,
            height: 0,
            data: Vec::new(),
        };
        let [left, right] = [0, 1].map(|i| std::mem::replace(&mut self.eyes[i], empty()));
        Ok(StereoImage {
            left,
            right,
            intrinsics: self.cfg.intrinsics,
            baseline_m: self.cfg.baseline_m,
            neck: (self.neck_at)(stamp_ns),
            stamp_ns,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// BT.601 limited range, RGB → YUV in floating point (the reference the fixed-point
    /// conversion must invert).
    fn yuv(rgb: [u8; 3]) -> [f64; 3] {
        let [r, g, b] = rgb.map(|c| f64::from(c) / 255.0);
        let y = 0.299 * r + 0.587 * g + 0.114 * b;
        let u = (b - y) / 1.772;
        let v = (r - y) / 1.402;
        [16.0 + 219.0 * y, 128.0 + 224.0 * u, 128.0 + 224.0 * v]
    }

    /// A side-by-side YUYV frame of two known RGB eyes (each pixel pair's chroma averaged), as
    /// a camera would send it, with `pad` bytes after each row.
    fn frame(f: SideBySide, pad: usize, eye_rgb: impl Fn(usize, u32, u32) -> [u8; 3]) -> Vec<u8> {
        let w = f.eye_width();
        let mut out = Vec::new();
        for y in 0..f.height {
            for eye in 0..2 {
                for x in (0..w).step_by(2) {
                    let (a, b) = (yuv(eye_rgb(eye, x, y)), yuv(eye_rgb(eye, x + 1, y)));
                    let q = |v: f64| v.round().clamp(0.0, 255.0) as u8;
                    out.extend_from_slice(&[
                        q(a[0]),
                        q((a[1] + b[1]) / 2.0),
                        q(b[0]),
                        q((a[2] + b[2]) / 2.0),
                    ]);
                }
            }
            out.extend(std::iter::repeat_n(0xEE, pad));
        }
        out
    }

    /// Colour ramps with edges, different per eye, so a swapped eye or a shifted row shows;
    /// each pixel pair has one colour (YUYV's pairs share their chroma, so an edge inside a
    /// pair cannot come back exactly).
    fn pattern(eye: usize, x: u32, y: u32) -> [u8; 3] {
        let (e, x) = (eye as u32, x & !1);
        [
            (40 + (x / 8 + 60 * e) % 170) as u8,
            (30 + (y / 4) % 190) as u8,
            (50 + ((x + y) / 16 + 90 * e) % 150) as u8,
        ]
    }

    #[test]
    fn a_zed_mini_frame_splits_into_its_two_eyes_within_two_levels() {
        let f = SideBySide::ZED_MINI_HD;
        let buf = frame(f, 0, pattern);
        assert_eq!(buf.len(), 2560 * 720 * 2);
        let mut eyes = f.images().unwrap();
        f.split(&buf, 0, &mut eyes).unwrap();
        for (e, img) in eyes.iter().enumerate() {
            assert_eq!((img.width, img.height), (1280, 720));
            let mut worst = 0i32;
            for y in 0..720 {
                for x in 0..1280 {
                    let want = pattern(e, x, y);
                    let at = (y as usize * 1280 + x as usize) * 3;
                    for (got, want) in img.data[at..at + 3].iter().zip(want) {
                        worst = worst.max((i32::from(*got) - i32::from(want)).abs());
                    }
                }
            }
            // Rounding in the YUV quantisation and the fixed-point matrix.
            assert!(worst <= 2, "eye {e}: off by up to {worst} levels");
        }
    }

    #[test]
    fn padded_rows_are_skipped_and_the_images_are_reused() {
        let f = SideBySide {
            width: 64,
            height: 6,
        };
        let plain = frame(f, 0, pattern);
        let padded = frame(f, 24, pattern);
        let (mut a, mut b) = (f.images().unwrap(), f.images().unwrap());
        f.split(&plain, 0, &mut a).unwrap();
        let ptr = b[0].data.as_ptr();
        f.split(&padded, 64 * 2 + 24, &mut b).unwrap();
        assert_eq!(a, b);
        assert_eq!(b[0].data.as_ptr(), ptr, "the output was reallocated");
        // One eye at a time on this thread: the same images.
        let mut one = f.images().unwrap();
        for (eye, img) in one.iter_mut().enumerate() {
            f.split_eye(&padded, 64 * 2 + 24, eye, img).unwrap();
        }
        assert_eq!(one, a);
        // The last row needs no padding after it.
        f.split(&padded[..padded.len() - 24], 64 * 2 + 24, &mut b)
            .unwrap();
        assert_eq!(a, b);
        // Wrongly sized outputs are replaced by the right size.
        let mut small = SideBySide {
            width: 8,
            height: 2,
        }
        .images()
        .unwrap();
        f.split(&plain, 0, &mut small).unwrap();
        assert_eq!(small, a);
        // Black and white, the range's ends: limited range maps 16 → 0 and 235 → 255.
        let g = SideBySide {
            width: 4,
            height: 1,
        };
        let mut e = g.images().unwrap();
        g.split(&[16, 128, 16, 128, 235, 128, 235, 128], 0, &mut e)
            .unwrap();
        assert_eq!(e[0].data, vec![0; 6]);
        assert_eq!(e[1].data, vec![255; 6]);
    }

    #[test]
    fn short_odd_and_mis_strided_buffers_are_errors() {
        let f = SideBySide::ZED_MINI_HD;
        let mut eyes = f.images().unwrap();
        let buf = vec![128u8; 2560 * 720 * 2];
        assert_eq!(
            f.split(&buf[..buf.len() - 1], 0, &mut eyes),
            Err(FrameError::Short {
                got: buf.len() - 1,
                want: buf.len(),
                width: 2560,
                height: 720
            })
        );
        assert!(matches!(
            f.split(&buf, 5119, &mut eyes),
            Err(FrameError::BadStride { .. })
        ));
        assert!(matches!(
            f.split(&buf, 5124, &mut eyes),
            Err(FrameError::Short { .. })
        ));
        assert!(f.split(&[], 0, &mut eyes).is_err());
        for (w, h) in [(2562, 720), (2560, 0), (0, 720), (6, 2)] {
            let g = SideBySide {
                width: w,
                height: h,
            };
            assert!(matches!(g.images(), Err(FrameError::BadSize { .. })));
            assert!(matches!(
                g.split(&buf, 0, &mut eyes),
                Err(FrameError::BadSize { .. })
            ));
        }
    }

    /// The layout of a ZED factory file (values made up; the sections and keys as in the
    /// files Stereolabs' calibration server hands out).
    const CONF: &str = "[LEFT_CAM_2K]
fx=1400.5
fy=1400.25
cx=1110.1
cy=620.3
k1=-0.17
k2=0.027
p1=0.0001
p2=-0.0002
k3=0

[LEFT_CAM_HD]
fx=700.25
fy=700.125
cx=655.05
cy=358.15
k1=-0.1723
k2=0.0271
p1=0.00011
p2=-0.00021
k3=0.0001

[RIGHT_CAM_HD]
fx=699.5
fy=699.75
cx=641.3
cy=361.9
k1=-0.1702
k2=0.0263
p1=0.00009
p2=-0.00012
k3=-0.0002

[STEREO]
Baseline=63.05
TY=0.041
TZ=-0.17
CV_2K=0.0031
CV_HD=0.0032
RX_HD=-0.0011
RZ_HD=0.0004

[MISC]
Sensor_ID=1
";

    #[test]
    fn the_factory_file_gives_each_eye_and_the_baseline_for_the_resolution() {
        let c = ZedCalibration::parse(CONF, Resolution::Hd).unwrap();
        assert_eq!(
            c.left.intrinsics,
            Intrinsics {
                fx: 700.25,
                fy: 700.125,
                cx: 655.05,
                cy: 358.15
            }
        );
        assert_eq!(
            c.left.distortion,
            [-0.1723, 0.0271, 0.00011, -0.00021, 0.0001]
        );
        assert_eq!(c.right.intrinsics.cx, 641.3);
        assert!((c.baseline_m - 0.06305).abs() < 1e-12);
        assert!((c.ty_m - 0.000041).abs() < 1e-12 && (c.tz_m + 0.00017).abs() < 1e-12);
        assert_eq!((c.rx, c.cv, c.rz), (-0.0011, 0.0032, 0.0004));
        assert_eq!(Resolution::for_eye(1280, 720), Some(Resolution::Hd));
        assert_eq!(Resolution::for_eye(1280, 721), None);
        // 2K has no right eye in this file: a clear error naming what is missing.
        assert_eq!(
            ZedCalibration::parse(CONF, Resolution::TwoK),
            Err(CalibError::Missing {
                section: "RIGHT_CAM_2K".into(),
                key: "fx".into()
            })
        );
        let e = ZedCalibration::parse(CONF, Resolution::Vga).unwrap_err();
        assert!(e.to_string().contains("LEFT_CAM_VGA"), "{e}");
    }

    #[test]
    fn malformed_files_are_errors_not_panics() {
        let bad_number = CONF.replace("fx=700.25", "fx=seven");
        assert!(matches!(
            ZedCalibration::parse(&bad_number, Resolution::Hd),
            Err(CalibError::Number { .. })
        ));
        let nan = CONF.replace("Baseline=63.05", "Baseline=NaN");
        assert!(matches!(
            ZedCalibration::parse(&nan, Resolution::Hd),
            Err(CalibError::Number { .. })
        ));
        let junk = format!("{CONF}\nthis line is junk\n");
        assert!(matches!(
            ZedCalibration::parse(&junk, Resolution::Hd),
            Err(CalibError::Syntax { .. })
        ));
        assert!(ZedCalibration::parse("", Resolution::Hd).is_err());
        // Any bytes at all: an error or a calibration, never a panic.
        let mut rng = kubi_protocol::rand::SplitMix64::new(7);
        for _ in 0..200 {
            let n = (rng.next_u64() % 200) as usize;
            let bytes: Vec<u8> = (0..n).map(|_| (rng.next_u64() % 96 + 32) as u8).collect();
            let _ = ZedCalibration::parse(&String::from_utf8_lossy(&bytes), Resolution::Hd);
        }
    }

    #[test]
    fn buffer_stamps_map_onto_the_robot_clock_either_side_of_the_pair() {
        let m = ClockMap {
            monotonic_ns: 5_000_000_000,
            robot_ns: 1_800_000_000_000_000_000,
        };
        assert_eq!(m.to_robot_ns(5_033_000_000), 1_800_000_000_033_000_000);
        assert_eq!(m.to_robot_ns(4_990_000_000), 1_799_999_999_990_000_000);
        assert_eq!(m.to_robot_ns(0), 1_799_999_995_000_000_000);
    }
}
