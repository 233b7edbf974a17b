//! The OpenXR HMD (cargo feature `openxr`): an [`XrSession`] that draws the decoupled-projection
//! view ([`crate::render::HmdRenderer`]) into the runtime's swapchain images, and the head and eye
//! trackers ([`XrHead`], [`XrEyes`]) that read the HMD's pose and `XR_EXT_eye_gaze_interaction`'s
//! gaze.
//!
//! One file per unit:
//! - [`frames`]: the pure conversions between OpenXR's axes and kubi's (unit-tested);
//! - `session`: the session and its frame loop — load the loader at run time (the `openxr`
//!   crate's `loaded` feature: nothing is built or downloaded), create the instance with
//!   `XR_KHR_vulkan_enable2` (and `XR_EXT_eye_gaze_interaction` when offered), one swapchain per
//!   eye, [`XrSession::begin_frame`] / [`XrSession::end_frame`], the runtime's events;
//! - `trackers`: [`XrHead`] and [`XrEyes`] on the session's shared state;
//! - `interop`: the only `unsafe` code — the Vulkan instance and device made *through the
//!   runtime* with what wgpu-hal asks for and wrapped into wgpu, the session bound to them, the
//!   swapchain images wrapped as wgpu textures, the raw OpenXR calls the `openxr` crate leaves
//!   unsafe. Every `unsafe` block there says why it is sound.
//!
//! **Never run against an OpenXR runtime**: without one, [`XrSession::new`] returns a typed
//! error ([`XrError::Loader`], [`XrError::NoRuntime`], ...), never a panic. `docs/operator.md`
//! ("OpenXR (feature `openxr`)") says what was tested and how a user with a headset would try it.
//!
//! Must not: own a clock or a network connection, decode images, or touch anything but the
//! OpenXR runtime and the GPU it names.

mod interop;
mod session;
mod trackers;

pub mod frames;

use std::time::Duration;

use ash::vk;
use kubi_protocol::messages::HeadPose;
use nalgebra::Isometry3;
use openxr as xr;

use crate::render::RenderError;

pub use frames::{
    display_from_fov, eye_from_openxr_view, gaze_ray_from_openxr, head_pose_from_openxr,
    openxr_pose_from_eye,
};
pub use session::XrSession;
pub use trackers::{XrEyes, XrHead};

/// The view configuration kubi uses: two eyes.
const VIEW_TYPE: xr::ViewConfigurationType = xr::ViewConfigurationType::PRIMARY_STEREO;

/// Why the OpenXR path failed.
#[derive(Debug, thiserror::Error)]
pub enum XrError {
    #[error(
        "OpenXR loader not loadable ({path}): {source} ({source:?}). Install an OpenXR runtime \
         (SteamVR, Monado) and its loader (Debian: libopenxr-loader1), or set XR_RUNTIME_JSON"
    )]
    Loader {
        path: String,
        #[source]
        source: xr::EntryError,
    },
    #[error(
        "the OpenXR loader found no runtime ({0}): start SteamVR (and set it as the OpenXR \
         runtime) or monado-service, or point XR_RUNTIME_JSON at a runtime's manifest"
    )]
    NoRuntime(#[source] xr::sys::Result),
    #[error("the OpenXR runtime lacks the extension {0}")]
    MissingExtension(&'static str),
    #[error(
        "no head-mounted display available (is the HMD connected and the runtime running?): {0}"
    )]
    NoHmd(#[source] xr::sys::Result),
    #[error("OpenXR call {call} failed: {result}")]
    Runtime {
        call: &'static str,
        #[source]
        result: xr::sys::Result,
    },
    #[error("Vulkan: {call}: {result}")]
    Vulkan {
        call: &'static str,
        #[source]
        result: vk::Result,
    },
    #[error("Vulkan: no Vulkan loader: {0}")]
    VulkanLoader(#[source] ash::LoadingError),
    /// wgpu-hal refused the instance made through the runtime, or could not list its extensions.
    #[error("Vulkan: {what}: {source}")]
    HalInstance {
        what: &'static str,
        #[source]
        source: wgpu::hal::InstanceError,
    },
    #[error("wgpu: device_from_raw: {0}")]
    HalDevice(#[source] wgpu::hal::DeviceError),
    #[error("wgpu: {0}")]
    Device(#[source] wgpu::RequestDeviceError),
    /// The renderer failed (waiting for the GPU).
    #[error("wgpu: {0}")]
    Render(#[source] RenderError),
    #[error("wgpu: read-back: {0}")]
    Readback(#[source] wgpu::BufferAsyncError),
    #[error("wgpu: read-back: {0}")]
    ReadbackView(#[source] wgpu::MapRangeError),
    /// Something wgpu should have given and did not (a message of ours, no error to keep).
    #[error("wgpu: {0}")]
    Wgpu(String),
    #[error("unsupported by this runtime or GPU: {0}")]
    Unsupported(String),
    #[error("the OpenXR session did not become ready within {0:?}")]
    NotReady(Duration),
    #[error("the OpenXR session is exiting or was lost")]
    SessionEnded,
    #[error("the OpenXR session's state lock was poisoned by a panic")]
    Poisoned,
    #[error("bad configuration: {0}")]
    Config(String),
}

/// `map_err` for an OpenXR call: the call's name and the runtime's result.
fn xr_err(call: &'static str) -> impl Fn(xr::sys::Result) -> XrError {
    move |result| XrError::Runtime { call, result }
}

impl From<XrError> for RenderError {
    fn from(e: XrError) -> Self {
        RenderError::Target {
            target: "OpenXR",
            source: Box::new(e),
        }
    }
}

/// How to open the HMD.
#[derive(Debug, Clone, PartialEq)]
pub struct XrConfig {
    /// Shown by the runtime (at most 127 bytes).
    pub app_name: String,
    /// Use `XR_EXT_eye_gaze_interaction` when the runtime and the HMD have it.
    pub eye_gaze: bool,
    /// How long [`XrSession::new`] waits for the runtime to make the session ready.
    pub ready_timeout: Duration,
    /// The loader library; `None`: the platform's (`libopenxr_loader.so.1` on Linux) from the
    /// dynamic linker's search path.
    pub loader: Option<std::path::PathBuf>,
}

impl Default for XrConfig {
    fn default() -> Self {
        XrConfig {
            app_name: "kubi operator".into(),
            eye_gaze: true,
            ready_timeout: Duration::from_secs(20),
            loader: None,
        }
    }
}

/// One frame begun with [`XrSession::begin_frame`], in kubi's frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct XrFrame {
    /// The runtime's predicted display time (OpenXR time, ns; its epoch is the runtime's).
    pub display_time_ns: i64,
    pub period_ns: i64,
    /// False: the runtime will not show this frame; [`XrSession::end_frame`] submits no layer.
    pub should_render: bool,
    /// The head (OpenXR `VIEW` space) in the operator world at the display time.
    pub head: Option<HeadPose>,
    /// Each eye's optical frame → operator world at the display time (left, right).
    pub eyes: Option<[Isometry3<f64>; 2]>,
}
