//! V4L2 memory-mapped streaming capture (issue #14's UVC camera), written directly on the
//! kernel's ioctl ABI (`linux/videodev2.h`): open the device, check it captures and streams,
//! set YUYV at the asked size and frame rate, map [`BUFFERS`] kernel buffers, queue them, and
//! then, per frame, wait (`poll`) for a filled buffer, hand its bytes, its timestamp and its
//! sequence number to the caller, and queue it again.
//!
//! **Why not a crate** (measured by reading them, session 13): `v4l` 0.14 (2023) generates its
//! bindings with bindgen at build time and needs libclang, which these machines do not have;
//! `v4l2r` also runs bindgen; `linuxvideo` 0.3.5 is pure Rust but does not expose a buffer's
//! timestamp or sequence number, which the camera needs (the capture time on the robot's
//! clock, and dropped frames counted). The ABI used here is five structs and nine ioctls; each
//! struct's size is checked at compile time against the kernel's (the ioctl numbers encode it),
//! so a layout mistake does not build.
//!
//! This is the crate's only `unsafe` (named in ARCHITECTURE.md): `ioctl`, `mmap`, `munmap`,
//! `poll` and a slice over a mapped buffer, each with a `// SAFETY:` note.
//!
//! **Never run against a real camera** (no video device, and no V4L2 virtual device, on these
//! machines): the tests open what they can — a missing path, a file that is not a video device
//! — and check the errors; the frame path after capture is tested in [`super::uvc`].
//!
//! Must not: convert or interpret pixels (the caller does), or block longer than the timeout.
#![allow(unsafe_code)]

use std::fs::File;
use std::os::fd::AsRawFd;
use std::path::Path;
use std::time::Duration;

/// Kernel buffers mapped: one being filled, one being read, two spare (the camera keeps
/// streaming while the caller converts a frame).
pub const BUFFERS: u32 = 4;

const VIDEO_CAPTURE: u32 = 1; // V4L2_BUF_TYPE_VIDEO_CAPTURE
const MEMORY_MMAP: u32 = 1; // V4L2_MEMORY_MMAP
const FIELD_NONE: u32 = 1; // V4L2_FIELD_NONE
const CAP_VIDEO_CAPTURE: u32 = 0x0000_0001;
const CAP_STREAMING: u32 = 0x0400_0000;
const CAP_DEVICE_CAPS: u32 = 0x8000_0000;
const BUF_FLAG_ERROR: u32 = 0x0000_0040;
const BUF_FLAG_TIMESTAMP_MASK: u32 = 0x0000_e000;
const BUF_FLAG_TIMESTAMP_MONOTONIC: u32 = 0x0000_2000;

/// `v4l2_fourcc('Y','U','Y','V')`.
pub const YUYV: u32 = fourcc(*b"YUYV");

const fn fourcc(c: [u8; 4]) -> u32 {
    (c[0] as u32) | ((c[1] as u32) << 8) | ((c[2] as u32) << 16) | ((c[3] as u32) << 24)
}

/// A fourcc as text (for errors).
pub fn fourcc_name(f: u32) -> String {
    f.to_le_bytes()
        .iter()
        .map(|&b| if b.is_ascii_graphic() { b as char } else { '?' })
        .collect()
}

#[repr(C)]
struct Capability {
    driver: [u8; 16],
    card: [u8; 32],
    bus_info: [u8; 32],
    version: u32,
    capabilities: u32,
    device_caps: u32,
    reserved: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy)]
struct PixFormat {
    width: u32,
    height: u32,
    pixelformat: u32,
    field: u32,
    bytesperline: u32,
    sizeimage: u32,
    colorspace: u32,
    private: u32,
    flags: u32,
    ycbcr_enc: u32,
    quantization: u32,
    xfer_func: u32,
}

/// `struct v4l2_format`: the union is 200 bytes, 8-aligned on 64-bit (its `v4l2_window` holds
/// pointers).
#[repr(C)]
struct Format {
    type_: u32,
    fmt: FormatUnion,
}

#[repr(C)]
union FormatUnion {
    pix: PixFormat,
    raw: [u8; 200],
    _align: [u64; 25],
}

#[repr(C)]
struct RequestBuffers {
    count: u32,
    type_: u32,
    memory: u32,
    capabilities: u32,
    flags: u8,
    reserved: [u8; 3],
}

#[repr(C)]
#[derive(Clone, Copy)]
struct Timecode {
    type_: u32,
    flags: u32,
    frames: u8,
    seconds: u8,
    minutes: u8,
    hours: u8,
    userbits: [u8; 4],
}

#[repr(C)]
struct Buffer {
    index: u32,
    type_: u32,
    bytesused: u32,
    flags: u32,
    field: u32,
    timestamp: libc::timeval,
    timecode: Timecode,
    sequence: u32,
    memory: u32,
    m: u64, // union { offset: u32, userptr: unsigned long, planes: *, fd: i32 }
    length: u32,
    reserved2: u32,
    request_fd: u32,
}

#[repr(C)]
#[derive(Clone, Copy)]
struct Fract {
    numerator: u32,
    denominator: u32,
}

#[repr(C)]
#[derive(Clone, Copy)]
struct CaptureParm {
    capability: u32,
    capturemode: u32,
    timeperframe: Fract,
    extendedmode: u32,
    readbuffers: u32,
    reserved: [u32; 4],
}

#[repr(C)]
struct StreamParm {
    type_: u32,
    parm: StreamParmUnion,
}

#[repr(C)]
union StreamParmUnion {
    capture: CaptureParm,
    raw: [u8; 200],
}

// `v4l2_buffer.m.offset` is read as the low half of the union's 8 bytes.
const _: () = assert!(cfg!(target_endian = "little"));

// The kernel's sizes on x86_64 and aarch64 (each is also encoded in its ioctl number).
#[cfg(target_pointer_width = "64")]
const _: () = {
    assert!(size_of::<Capability>() == 104);
    assert!(size_of::<Format>() == 208);
    assert!(size_of::<RequestBuffers>() == 20);
    assert!(size_of::<Buffer>() == 88);
    assert!(size_of::<StreamParm>() == 204);
};

const fn ioc(dir: u64, nr: u64, size: usize) -> u64 {
    (dir << 30) | ((size as u64) << 16) | ((b'V' as u64) << 8) | nr
}
const READ: u64 = 2;
const WRITE: u64 = 1;
const QUERYCAP: u64 = ioc(READ, 0, size_of::<Capability>());
const S_FMT: u64 = ioc(READ | WRITE, 5, size_of::<Format>());
const REQBUFS: u64 = ioc(READ | WRITE, 8, size_of::<RequestBuffers>());
const QUERYBUF: u64 = ioc(READ | WRITE, 9, size_of::<Buffer>());
const QBUF: u64 = ioc(READ | WRITE, 15, size_of::<Buffer>());
const DQBUF: u64 = ioc(READ | WRITE, 17, size_of::<Buffer>());
const STREAMON: u64 = ioc(WRITE, 18, size_of::<libc::c_int>());
const STREAMOFF: u64 = ioc(WRITE, 19, size_of::<libc::c_int>());
const S_PARM: u64 = ioc(READ | WRITE, 22, size_of::<StreamParm>());

// The well-known values, as `videodev2.h` expands them on 64-bit.
#[cfg(target_pointer_width = "64")]
const _: () = {
    assert!(QUERYCAP == 0x8068_5600);
    assert!(S_FMT == 0xc0d0_5605);
    assert!(REQBUFS == 0xc014_5608);
    assert!(QUERYBUF == 0xc058_5609);
    assert!(QBUF == 0xc058_560f);
    assert!(DQBUF == 0xc058_5611);
    assert!(STREAMON == 0x4004_5612);
    assert!(S_PARM == 0xc0cc_5616);
};

/// Why the capture failed.
#[derive(Debug, thiserror::Error)]
pub enum V4l2Error {
    #[error("opening {path}: {source}")]
    Open {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not a V4L2 device ({source})")]
    NotV4l2 {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} ({card}) cannot {what}")]
    Unsupported {
        path: String,
        card: String,
        what: &'static str,
    },
    #[error(
        "{path}: the driver gave {got_w}×{got_h} {got_fmt} for the {want_w}×{want_h} YUYV asked"
    )]
    Format {
        path: String,
        want_w: u32,
        want_h: u32,
        got_w: u32,
        got_h: u32,
        got_fmt: String,
    },
    #[error("{path}: {call}: {source}")]
    Ioctl {
        path: String,
        call: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: no frame within {ms} ms")]
    Timeout { path: String, ms: u128 },
}

/// A negotiated stream.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamFormat {
    pub width: u32,
    pub height: u32,
    pub bytes_per_line: u32,
    pub size_image: u32,
    /// The frame interval the driver chose (s = numerator / denominator); `None` if it cannot
    /// set one.
    pub interval: Option<(u32, u32)>,
    pub driver: String,
    pub card: String,
}

/// One filled buffer, borrowed until the next [`Capture::next_frame`].
#[derive(Debug)]
pub struct Frame<'a> {
    pub data: &'a [u8],
    /// The kernel's stamp, ns on the monotonic clock (`None`: the driver stamps another clock).
    pub monotonic_ns: Option<u64>,
    pub sequence: u32,
    /// The driver flagged the buffer as corrupt.
    pub error: bool,
}

struct Mapped {
    ptr: *mut libc::c_void,
    len: usize,
}

/// A streaming capture.
pub struct Capture {
    file: File,
    path: String,
    buffers: Vec<Mapped>,
    format: StreamFormat,
    /// The buffer handed out last, to be queued again before the next dequeue.
    pending: Option<u32>,
    streaming: bool,
}

impl std::fmt::Debug for Capture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Capture")
            .field("path", &self.path)
            .field("format", &self.format)
            .finish_non_exhaustive()
    }
}

fn ioctl<T>(file: &File, request: u64, arg: &mut T) -> std::io::Result<()> {
    loop {
        // SAFETY: `arg` is a live, exclusively borrowed `#[repr(C)]` value whose size is the
        // one `request` encodes (checked at compile time above), so the kernel reads and
        // writes only inside it; the fd is open for the whole call.
        let r = unsafe {
            libc::ioctl(
                file.as_raw_fd(),
                request as libc::Ioctl,
                arg as *mut T as *mut libc::c_void,
            )
        };
        if r != -1 {
            return Ok(());
        }
        let e = std::io::Error::last_os_error();
        if e.kind() != std::io::ErrorKind::Interrupted {
            return Err(e);
        }
    }
}

/// The error of a failed `call` on the device at `path` (the path is copied only on an error:
/// this runs every frame).
fn ioctl_error<'a>(
    path: &'a str,
    call: &'static str,
) -> impl FnOnce(std::io::Error) -> V4l2Error + 'a {
    move |source| V4l2Error::Ioctl {
        path: path.to_owned(),
        call,
        source,
    }
}

fn text(b: &[u8]) -> String {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

/// What [`probe`] found, without streaming.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceInfo {
    pub driver: String,
    pub card: String,
    pub bus: String,
    pub capture: bool,
    pub streaming: bool,
}

fn query(file: &File, path: &str) -> Result<DeviceInfo, V4l2Error> {
    // SAFETY: all-zero is a valid `v4l2_capability` (plain integers and byte arrays).
    let mut cap: Capability = unsafe { std::mem::zeroed() };
    ioctl(file, QUERYCAP, &mut cap).map_err(|source| V4l2Error::NotV4l2 {
        path: path.to_owned(),
        source,
    })?;
    let caps = if cap.capabilities & CAP_DEVICE_CAPS != 0 {
        cap.device_caps
    } else {
        cap.capabilities
    };
    Ok(DeviceInfo {
        driver: text(&cap.driver),
        card: text(&cap.card),
        bus: text(&cap.bus_info),
        capture: caps & CAP_VIDEO_CAPTURE != 0,
        streaming: caps & CAP_STREAMING != 0,
    })
}

fn open(path: &Path) -> Result<File, V4l2Error> {
    use std::os::unix::fs::OpenOptionsExt;
    std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .map_err(|source| V4l2Error::Open {
            path: path.display().to_string(),
            source,
        })
}

/// Open `path` and read what it is, changing nothing (`kubi robot check`).
pub fn probe(path: &Path) -> Result<DeviceInfo, V4l2Error> {
    let file = open(path)?;
    query(&file, &path.display().to_string())
}

impl Capture {
    /// Open `path`, set YUYV `width`×`height` at `fps`, map the buffers and start streaming.
    pub fn open(path: &Path, width: u32, height: u32, fps: u32) -> Result<Capture, V4l2Error> {
        let file = open(path)?;
        let p = path.display().to_string();
        let info = query(&file, &p)?;
        for (ok, what) in [
            (info.capture, "capture video"),
            (info.streaming, "stream (mmap I/O)"),
        ] {
            if !ok {
                return Err(V4l2Error::Unsupported {
                    path: p,
                    card: info.card,
                    what,
                });
            }
        }
        let call = |call: &'static str| ioctl_error(&p, call);
        // SAFETY: all-zero is a valid `v4l2_format` (integers and bytes).
        let mut fmt: Format = unsafe { std::mem::zeroed() };
        fmt.type_ = VIDEO_CAPTURE;
        fmt.fmt.pix = PixFormat {
            width,
            height,
            pixelformat: YUYV,
            field: FIELD_NONE,
            // SAFETY: as above, all-zero is valid; only the fields set here matter.
            ..unsafe { std::mem::zeroed() }
        };
        ioctl(&file, S_FMT, &mut fmt).map_err(call("VIDIOC_S_FMT"))?;
        // SAFETY: the driver filled `pix` (the union member of a VIDEO_CAPTURE format).
        let pix = unsafe { fmt.fmt.pix };
        if (pix.width, pix.height, pix.pixelformat) != (width, height, YUYV) {
            return Err(V4l2Error::Format {
                path: p,
                want_w: width,
                want_h: height,
                got_w: pix.width,
                got_h: pix.height,
                got_fmt: fourcc_name(pix.pixelformat),
            });
        }
        // SAFETY: all-zero is a valid `v4l2_streamparm`.
        let mut parm: StreamParm = unsafe { std::mem::zeroed() };
        parm.type_ = VIDEO_CAPTURE;
        parm.parm.capture = CaptureParm {
            capability: 0,
            capturemode: 0,
            timeperframe: Fract {
                numerator: 1,
                denominator: fps.max(1),
            },
            extendedmode: 0,
            readbuffers: 0,
            reserved: [0; 4],
        };
        let interval = ioctl(&file, S_PARM, &mut parm).ok().map(|()| {
            // SAFETY: the driver filled the capture member it was asked about.
            let t = unsafe { parm.parm.capture.timeperframe };
            (t.numerator, t.denominator)
        });
        let mut req = RequestBuffers {
            count: BUFFERS,
            type_: VIDEO_CAPTURE,
            memory: MEMORY_MMAP,
            capabilities: 0,
            flags: 0,
            reserved: [0; 3],
        };
        ioctl(&file, REQBUFS, &mut req).map_err(call("VIDIOC_REQBUFS"))?;
        let mut cap = Capture {
            file,
            path: p.clone(),
            buffers: Vec::new(),
            format: StreamFormat {
                width,
                height,
                bytes_per_line: pix.bytesperline,
                size_image: pix.sizeimage,
                interval,
                driver: info.driver,
                card: info.card,
            },
            pending: None,
            streaming: false,
        };
        for index in 0..req.count {
            let mut b = cap.buffer(index);
            ioctl(&cap.file, QUERYBUF, &mut b).map_err(call("VIDIOC_QUERYBUF"))?;
            let len = b.length as usize;
            // SAFETY: maps the driver's buffer `index` at the offset it gave (the low 32 bits
            // of the union are `m.offset` for MMAP buffers); checked for MAP_FAILED below, and
            // unmapped in `Drop`.
            let ptr = unsafe {
                libc::mmap(
                    std::ptr::null_mut(),
                    len,
                    libc::PROT_READ | libc::PROT_WRITE,
                    libc::MAP_SHARED,
                    cap.file.as_raw_fd(),
                    (b.m & 0xffff_ffff) as libc::off_t,
                )
            };
            if ptr == libc::MAP_FAILED {
                return Err(call("mmap")(std::io::Error::last_os_error()));
            }
            cap.buffers.push(Mapped { ptr, len });
            ioctl(&cap.file, QBUF, &mut b).map_err(call("VIDIOC_QBUF"))?;
        }
        let mut t = VIDEO_CAPTURE as libc::c_int;
        ioctl(&cap.file, STREAMON, &mut t).map_err(call("VIDIOC_STREAMON"))?;
        cap.streaming = true;
        Ok(cap)
    }

    pub fn format(&self) -> &StreamFormat {
        &self.format
    }

    fn buffer(&self, index: u32) -> Buffer {
        // SAFETY: all-zero is a valid `v4l2_buffer` (integers, a timeval, a u64 union).
        let mut b: Buffer = unsafe { std::mem::zeroed() };
        b.index = index;
        b.type_ = VIDEO_CAPTURE;
        b.memory = MEMORY_MMAP;
        b
    }

    /// Wait at most `timeout` for the next filled buffer.
    pub fn next_frame(&mut self, timeout: Duration) -> Result<Frame<'_>, V4l2Error> {
        let call = |call: &'static str| ioctl_error(&self.path, call);
        if let Some(i) = self.pending.take() {
            let mut b = self.buffer(i);
            ioctl(&self.file, QBUF, &mut b).map_err(call("VIDIOC_QBUF"))?;
        }
        let mut fd = libc::pollfd {
            fd: self.file.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ms = timeout.as_millis().min(i32::MAX as u128) as libc::c_int;
        // SAFETY: one valid pollfd, for the duration of the call.
        let r = unsafe { libc::poll(&mut fd, 1, ms) };
        if r < 0 {
            return Err(call("poll")(std::io::Error::last_os_error()));
        }
        if r == 0 {
            return Err(V4l2Error::Timeout {
                path: self.path.clone(),
                ms: timeout.as_millis(),
            });
        }
        let mut b = self.buffer(0);
        ioctl(&self.file, DQBUF, &mut b).map_err(call("VIDIOC_DQBUF"))?;
        let Some(m) = self.buffers.get(b.index as usize) else {
            return Err(call("VIDIOC_DQBUF")(std::io::Error::other(format!(
                "buffer index {} out of {}",
                b.index,
                self.buffers.len()
            ))));
        };
        self.pending = Some(b.index);
        let used = (b.bytesused as usize).min(m.len);
        // SAFETY: the buffer is mapped for `m.len` bytes until `Drop`, and the kernel does not
        // write it while it is dequeued (it is queued again only at the next call, after the
        // returned borrow of `self` has ended).
        let data = unsafe { std::slice::from_raw_parts(m.ptr as *const u8, used) };
        let monotonic = b.flags & BUF_FLAG_TIMESTAMP_MASK == BUF_FLAG_TIMESTAMP_MONOTONIC;
        let ns = (b.timestamp.tv_sec as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(b.timestamp.tv_usec as u64 * 1000);
        Ok(Frame {
            data,
            monotonic_ns: monotonic.then_some(ns),
            sequence: b.sequence,
            error: b.flags & BUF_FLAG_ERROR != 0,
        })
    }
}

impl Drop for Capture {
    fn drop(&mut self) {
        if self.streaming {
            let mut t = VIDEO_CAPTURE as libc::c_int;
            let _ = ioctl(&self.file, STREAMOFF, &mut t);
        }
        for m in &self.buffers {
            // SAFETY: each was mapped by `open` with this length and is unmapped once; no
            // `Frame` borrow outlives `self`.
            unsafe {
                libc::munmap(m.ptr, m.len);
            }
        }
    }
}

// SAFETY: the mapped pointers are owned by this `Capture` alone (never shared or aliased
// outside a `Frame` borrow of it), so moving it to another thread is sound.
unsafe impl Send for Capture {}

/// The monotonic clock now, ns (what V4L2 stamps buffers with).
pub fn monotonic_now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec to write into.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_is_not_a_capture_device_is_a_clear_error() {
        let e = Capture::open(Path::new("/dev/video-kubi-none"), 2560, 720, 30).unwrap_err();
        assert!(matches!(e, V4l2Error::Open { .. }), "{e}");
        assert!(e.to_string().contains("/dev/video-kubi-none"), "{e}");
        // A character device that is not V4L2: the kernel refuses VIDIOC_QUERYCAP (ENOTTY).
        let e = Capture::open(Path::new("/dev/null"), 2560, 720, 30).unwrap_err();
        assert!(matches!(e, V4l2Error::NotV4l2 { .. }), "{e}");
        let e = probe(Path::new("/dev/null")).unwrap_err();
        assert!(e.to_string().contains("not a V4L2 device"), "{e}");
    }

    #[test]
    fn fourccs_and_the_monotonic_clock() {
        assert_eq!(fourcc_name(YUYV), "YUYV");
        assert_eq!(YUYV, 0x5659_5559);
        let a = monotonic_now_ns();
        std::thread::sleep(Duration::from_millis(2));
        assert!(monotonic_now_ns() >= a + 2_000_000);
    }
}
