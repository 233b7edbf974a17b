//! The OpenXR session and its frame loop: instance, system, the session on the Vulkan device
//! the runtime chose, one swapchain per eye, the runtime's events, [`XrSession::begin_frame`]
//! (`xrWaitFrame`, `xrBeginFrame`, `xrSyncActions`, the views and the head at the predicted
//! display time) and [`XrSession::end_frame`] (acquire, wait, render both eyes, submit,
//! release, `xrEndFrame` with one projection layer). [`crate::app::HmdTarget::present`] is
//! `begin_frame` (unless the head tracker already began the frame) + `end_frame`.
//!
//! Must not: hold `unsafe` code (the Vulkan interop and the raw OpenXR calls are
//! [`super::interop`]'s), own a clock beyond the runtime's frame pacing, or decode images.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use kubi_protocol::messages::HeadPose;
use openxr as xr;

use super::frames::{
    display_from_fov, eye_from_openxr_view, head_pose_from_openxr, openxr_pose_from_eye,
};
use super::interop::{self, EyeImages, SwapchainFormat};
use super::trackers::{XrEyes, XrHead};
use super::{VIEW_TYPE, XrConfig, XrError, XrFrame, xr_err};
use crate::app::HmdTarget;
use crate::projection::Side;
use crate::render::{EyeView, Gpu, HmdFrame, HmdRenderer, RenderError};

/// `XR_EXT_eye_gaze_interaction`'s interaction profile and its one pose input.
const GAZE_PROFILE: &str = "/interaction_profiles/ext/eye_gaze_interaction";
const GAZE_POSE: &str = "/user/eyes_ext/input/gaze_ext/pose";

/// The eye-gaze action (when `XR_EXT_eye_gaze_interaction` is in use).
pub(super) struct GazeInput {
    // Field order is drop order: the space before its action, the action before its set.
    pub(super) space: xr::Space,
    pub(super) action: xr::Action<xr::Posef>,
    pub(super) set: xr::ActionSet,
}

/// A begun frame not yet ended.
#[derive(Clone, Copy)]
pub(super) struct PendingFrame {
    pub(super) state: xr::FrameState,
    pub(super) views: Option<[xr::View; 2]>,
    pub(super) head: Option<HeadPose>,
}

impl PendingFrame {
    pub(super) fn public(&self) -> XrFrame {
        let eyes = self.views.and_then(|v| {
            Some([
                eye_from_openxr_view(&v[0].pose).ok()?,
                eye_from_openxr_view(&v[1].pose).ok()?,
            ])
        });
        XrFrame {
            display_time_ns: self.state.predicted_display_time.as_nanos(),
            period_ns: self.state.predicted_display_period.as_nanos(),
            should_render: self.state.should_render,
            head: self.head,
            eyes,
        }
    }
}

/// The OpenXR objects shared by the target and the trackers. Field order is drop order: every
/// handle that belongs to the session goes before the session.
pub(super) struct XrCore {
    pub(super) swapchains: [xr::Swapchain<xr::Vulkan>; 2],
    pub(super) gaze: Option<GazeInput>,
    pub(super) view_space: xr::Space,
    pub(super) local: xr::Space,
    pub(super) stream: xr::FrameStream<xr::Vulkan>,
    pub(super) waiter: xr::FrameWaiter,
    pub(super) session: xr::Session<xr::Vulkan>,
    pub(super) instance: xr::Instance,
    pub(super) blend: xr::EnvironmentBlendMode,
    pub(super) running: bool,
    pub(super) exiting: bool,
    pub(super) pending: Option<PendingFrame>,
    /// The display time of the last ended frame (what the eye tracker locates the gaze at).
    pub(super) last_display_time: Option<xr::Time>,
}

impl std::fmt::Debug for XrCore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("XrCore")
            .field("running", &self.running)
            .field("exiting", &self.exiting)
            .field("eye_gaze", &self.gaze.is_some())
            .finish_non_exhaustive()
    }
}

enum SessionEvent {
    State(xr::SessionState),
    Lost,
    Other,
}

impl XrCore {
    /// Handle the runtime's events: begin the session when it is ready, end it when stopping.
    fn pump_events(&mut self) -> Result<(), XrError> {
        // Not kept in `XrCore`: the buffer holds raw pointers and would make the core `!Send`.
        let mut events = xr::EventDataBuffer::new();
        loop {
            let event = match self
                .instance
                .poll_event(&mut events)
                .map_err(xr_err("xrPollEvent"))?
            {
                None => return Ok(()),
                Some(xr::Event::SessionStateChanged(e)) => SessionEvent::State(e.state()),
                Some(xr::Event::InstanceLossPending(_)) => SessionEvent::Lost,
                Some(_) => SessionEvent::Other,
            };
            match event {
                SessionEvent::State(xr::SessionState::READY) => {
                    self.session
                        .begin(VIEW_TYPE)
                        .map_err(xr_err("xrBeginSession"))?;
                    self.running = true;
                }
                SessionEvent::State(xr::SessionState::STOPPING) => {
                    self.running = false;
                    self.pending = None;
                    self.session.end().map_err(xr_err("xrEndSession"))?;
                }
                SessionEvent::State(xr::SessionState::EXITING | xr::SessionState::LOSS_PENDING)
                | SessionEvent::Lost => {
                    self.running = false;
                    self.exiting = true;
                }
                SessionEvent::State(_) | SessionEvent::Other => {}
            }
        }
    }

    /// `xrWaitFrame` + `xrBeginFrame` + `xrSyncActions` + locate the views and the head, unless a
    /// frame is already begun. `None` while the session is not running.
    pub(super) fn begin_frame(&mut self) -> Result<Option<PendingFrame>, XrError> {
        if let Some(p) = self.pending {
            return Ok(Some(p));
        }
        self.pump_events()?;
        if self.exiting {
            return Err(XrError::SessionEnded);
        }
        if !self.running {
            return Ok(None);
        }
        let state = self.waiter.wait().map_err(xr_err("xrWaitFrame"))?;
        self.stream.begin().map_err(xr_err("xrBeginFrame"))?;
        if let Some(g) = &self.gaze {
            self.session
                .sync_actions(&[xr::ActiveActionSet::new(&g.set)])
                .map_err(xr_err("xrSyncActions"))?;
        }
        let t = state.predicted_display_time;
        let (flags, views) = self
            .session
            .locate_views(VIEW_TYPE, t, &self.local)
            .map_err(xr_err("xrLocateViews"))?;
        let usable = flags.contains(xr::ViewStateFlags::ORIENTATION_VALID)
            && flags.contains(xr::ViewStateFlags::POSITION_VALID);
        let views = match (usable, views.as_slice()) {
            (true, [l, r]) => Some([*l, *r]),
            _ => None,
        };
        let head = self
            .view_space
            .locate(&self.local, t)
            .map_err(xr_err("xrLocateSpace"))?;
        let head = if head
            .location_flags
            .contains(xr::SpaceLocationFlags::ORIENTATION_VALID)
        {
            let mut pose = head.pose;
            if !head
                .location_flags
                .contains(xr::SpaceLocationFlags::POSITION_VALID)
            {
                // Orientation-only tracking: the head stays at the world origin.
                pose.position = xr::Vector3f::default();
            }
            head_pose_from_openxr(&pose).ok()
        } else {
            None
        };
        let p = PendingFrame { state, views, head };
        self.pending = Some(p);
        Ok(Some(p))
    }
}

pub(super) fn lock(core: &Mutex<XrCore>) -> Result<MutexGuard<'_, XrCore>, XrError> {
    core.lock().map_err(|_| XrError::Poisoned)
}

/// An OpenXR HMD session rendering kubi's decoupled projection. Field order is drop order: the
/// wgpu textures over the swapchain images, then the OpenXR session and its swapchains, then the
/// renderer (the wgpu device, i.e. the Vulkan device the session used), then the OpenXR instance.
pub struct XrSession {
    eyes: [EyeImages; 2],
    readback: Option<[wgpu::Buffer; 2]>,
    core: Arc<Mutex<XrCore>>,
    renderer: HmdRenderer,
    /// The field of view each eye is rendered with (the runtime's at session start); submitted
    /// with every layer so the compositor reprojects if the runtime's changes.
    fov: [xr::Fovf; 2],
    /// The swapchain's format is BGRA (read-back bytes are swapped to RGBA).
    bgra: bool,
    runtime: String,
    system_name: String,
    eye_gaze: bool,
    _instance: xr::Instance,
}

impl std::fmt::Debug for XrSession {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("XrSession")
            .field("runtime", &self.runtime)
            .field("system", &self.system_name)
            .field("eye_gaze", &self.eye_gaze)
            .finish_non_exhaustive()
    }
}

impl XrSession {
    /// Load the runtime, open the HMD, make the GPU objects and wait until the session runs.
    pub fn new(cfg: &XrConfig) -> Result<XrSession, XrError> {
        if cfg.app_name.len() >= xr::sys::MAX_APPLICATION_NAME_SIZE || cfg.app_name.contains('\0') {
            return Err(XrError::Config(format!(
                "app_name must be under {} bytes without NUL",
                xr::sys::MAX_APPLICATION_NAME_SIZE
            )));
        }
        let entry =
            interop::load_entry(cfg.loader.as_deref()).map_err(|source| XrError::Loader {
                path: cfg.loader.as_ref().map_or_else(
                    || "the platform's default OpenXR loader".to_owned(),
                    |p| p.display().to_string(),
                ),
                source,
            })?;
        let available = entry.enumerate_extensions().map_err(|r| match r {
            xr::sys::Result::ERROR_RUNTIME_UNAVAILABLE | xr::sys::Result::ERROR_RUNTIME_FAILURE => {
                XrError::NoRuntime(r)
            }
            r => xr_err("xrEnumerateInstanceExtensionProperties")(r),
        })?;
        if !available.khr_vulkan_enable2 {
            return Err(XrError::MissingExtension("XR_KHR_vulkan_enable2"));
        }
        let mut wanted = xr::ExtensionSet::default();
        wanted.khr_vulkan_enable2 = true;
        wanted.ext_eye_gaze_interaction = cfg.eye_gaze && available.ext_eye_gaze_interaction;
        let instance = entry
            .create_instance(
                &xr::ApplicationInfo {
                    application_name: &cfg.app_name,
                    application_version: 0,
                    engine_name: "kubi",
                    engine_version: 0,
                    api_version: xr::Version::new(1, 0, 0),
                },
                &wanted,
                &[],
                &(),
            )
            .map_err(xr_err("xrCreateInstance"))?;
        let runtime = instance
            .properties()
            .map(|p| format!("{} {}", p.runtime_name, p.runtime_version))
            .map_err(xr_err("xrGetInstanceProperties"))?;
        let system = instance
            .system(xr::FormFactor::HEAD_MOUNTED_DISPLAY)
            .map_err(XrError::NoHmd)?;
        let system_name = instance
            .system_properties(system)
            .map(|p| p.system_name)
            .map_err(xr_err("xrGetSystemProperties"))?;
        let blend = instance
            .enumerate_environment_blend_modes(system, VIEW_TYPE)
            .map_err(xr_err("xrEnumerateEnvironmentBlendModes"))?
            .into_iter()
            .min_by_key(|m| *m != xr::EnvironmentBlendMode::OPAQUE)
            .ok_or_else(|| XrError::Unsupported("no environment blend mode".into()))?;
        let eye_gaze =
            wanted.ext_eye_gaze_interaction && interop::supports_eye_gaze(&instance, system)?;

        // The Vulkan device made through the runtime, and the session bound to it.
        let vks = interop::VulkanSession::new(&instance, system)?;
        let session = vks.session();

        let local = session
            .create_reference_space(xr::ReferenceSpaceType::LOCAL, xr::Posef::IDENTITY)
            .map_err(xr_err("xrCreateReferenceSpace(LOCAL)"))?;
        let view_space = session
            .create_reference_space(xr::ReferenceSpaceType::VIEW, xr::Posef::IDENTITY)
            .map_err(xr_err("xrCreateReferenceSpace(VIEW)"))?;
        let gaze = if eye_gaze {
            Some(gaze_input(&instance, session)?)
        } else {
            None
        };

        let config_views = instance
            .enumerate_view_configuration_views(system, VIEW_TYPE)
            .map_err(xr_err("xrEnumerateViewConfigurationViews"))?;
        let [vl, vr] = config_views.as_slice() else {
            return Err(XrError::Unsupported(format!(
                "{} views in the stereo configuration",
                config_views.len()
            )));
        };
        let sizes = [vl, vr].map(|v| {
            (
                v.recommended_image_rect_width,
                v.recommended_image_rect_height,
            )
        });
        let offered = session
            .enumerate_swapchain_formats()
            .map_err(xr_err("xrEnumerateSwapchainFormats"))?;
        let format = SwapchainFormat::choose(&offered).ok_or_else(|| {
            XrError::Unsupported(format!(
                "no 8-bit RGBA/BGRA swapchain format among {offered:?}"
            ))
        })?;
        let view_format = format.view();
        let mut swapchains = Vec::with_capacity(2);
        let mut eyes = Vec::with_capacity(2);
        for (i, &size) in sizes.iter().enumerate() {
            let (swapchain, images) =
                vks.eye_swapchain(size, format, if i == 0 { "xr-left" } else { "xr-right" })?;
            eyes.push(images);
            swapchains.push(swapchain);
        }
        let (Ok(swapchains), Ok(eyes)) = (
            <[xr::Swapchain<xr::Vulkan>; 2]>::try_from(swapchains),
            <[EyeImages; 2]>::try_from(eyes),
        ) else {
            return Err(XrError::Unsupported("expected two swapchains".into()));
        };
        let (gpu, session, waiter, stream) = vks.into_parts();

        let core = Arc::new(Mutex::new(XrCore {
            swapchains,
            gaze,
            view_space,
            local,
            stream,
            waiter,
            session,
            instance: instance.clone(),
            blend,
            running: false,
            exiting: false,
            pending: None,
            last_display_time: None,
        }));

        // Wait until the runtime runs the session, then take one frame's field of view.
        let start = Instant::now();
        let fov = loop {
            let mut c = lock(&core)?;
            if let Some(frame) = c.begin_frame()? {
                let blend = c.blend;
                c.pending = None;
                c.stream
                    .end(frame.state.predicted_display_time, blend, &[])
                    .map_err(xr_err("xrEndFrame"))?;
                if let Some(v) = frame.views {
                    break [v[0].fov, v[1].fov];
                }
            }
            drop(c);
            if start.elapsed() > cfg.ready_timeout {
                return Err(XrError::NotReady(cfg.ready_timeout));
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        let displays = [0, 1].map(|i| display_from_fov(sizes[i].0, sizes[i].1, &fov[i]));
        let readback = (sizes[0] == sizes[1]).then(|| {
            let (w, h) = sizes[0];
            [0, 1].map(|_| {
                gpu.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("xr-readback"),
                    size: u64::from(padded_row(w)) * u64::from(h),
                    usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                    mapped_at_creation: false,
                })
            })
        });
        Ok(XrSession {
            eyes,
            readback,
            core,
            renderer: HmdRenderer::new(gpu, displays, view_format),
            fov,
            bgra: matches!(view_format, wgpu::TextureFormat::Bgra8Unorm),
            runtime,
            system_name,
            eye_gaze,
            _instance: instance,
        })
    }

    /// "runtime version", e.g. "SteamVR/OpenXR 2.x".
    pub fn runtime(&self) -> &str {
        &self.runtime
    }

    /// The HMD's name as the runtime reports it.
    pub fn system_name(&self) -> &str {
        &self.system_name
    }

    /// Whether `XR_EXT_eye_gaze_interaction` is in use (else [`XrEyes`] reports unavailable).
    pub fn has_eye_gaze(&self) -> bool {
        self.eye_gaze
    }

    /// The GPU the runtime chose (also the renderer's).
    pub fn gpu(&self) -> &Arc<Gpu> {
        self.renderer.gpu()
    }

    /// The head tracker reading this session's HMD. Holds the session weakly: once the session
    /// is dropped it reports [`TrackingError::Unavailable`].
    pub fn head_tracker(&self) -> XrHead {
        XrHead {
            core: Arc::downgrade(&self.core),
        }
    }

    /// The eye tracker reading `XR_EXT_eye_gaze_interaction` (weakly held, as the head tracker).
    pub fn eye_tracker(&self) -> XrEyes {
        XrEyes {
            core: Arc::downgrade(&self.core),
        }
    }

    /// Ask the runtime to end the session (it then goes STOPPING → EXITING; the next frame call
    /// returns [`XrError::SessionEnded`]).
    pub fn request_exit(&self) -> Result<(), XrError> {
        lock(&self.core)?
            .session
            .request_exit()
            .map_err(xr_err("xrRequestExitSession"))
    }

    /// Wait for the runtime's next frame and begin it (`xrWaitFrame`, `xrBeginFrame`), locating
    /// the eyes and the head at its predicted display time. Returns the frame already begun if
    /// there is one (e.g. by [`XrHead`]); `None` while the session is not running (idle, or not
    /// yet ready). Blocks for the runtime's frame pacing.
    pub fn begin_frame(&mut self) -> Result<Option<XrFrame>, XrError> {
        Ok(lock(&self.core)?.begin_frame()?.map(|p| p.public()))
    }

    /// Render `views` into the begun frame's swapchain images and end it (`xrEndFrame` with one
    /// projection layer in `LOCAL`). Each eye is drawn from the runtime's located eye pose (the
    /// planes come from `views`), falling back to `views[i].eye` when the runtime had none; the
    /// layer carries exactly the pose and field of view drawn with. Without a begun frame, does
    /// nothing and returns `None`.
    pub fn end_frame(
        &mut self,
        views: &[EyeView; 2],
        read_back: bool,
    ) -> Result<Option<HmdFrame>, XrError> {
        let core = Arc::clone(&self.core);
        let mut guard = lock(&core)?;
        let c = &mut *guard;
        let Some(frame) = c.pending.take() else {
            return Ok(None);
        };
        let time = frame.state.predicted_display_time;
        if !frame.state.should_render {
            c.stream
                .end(time, c.blend, &[])
                .map_err(xr_err("xrEndFrame"))?;
            c.last_display_time = Some(time);
            return Ok(None);
        }
        let located = frame.public().eyes;
        let render_views = Side::BOTH.map(|side| {
            let i = side.index();
            EyeView {
                plane: views[i].plane,
                eye: located.map_or(views[i].eye, |e| e[i]),
            }
        });
        let mut index = [0usize; 2];
        for (i, sc) in c.swapchains.iter_mut().enumerate() {
            index[i] = sc
                .acquire_image()
                .map_err(xr_err("xrAcquireSwapchainImage"))? as usize;
            sc.wait_image(xr::Duration::INFINITE)
                .map_err(xr_err("xrWaitSwapchainImage"))?;
        }
        let (Some(left), Some(right)) = (
            self.eyes[0].views.get(index[0]),
            self.eyes[1].views.get(index[1]),
        ) else {
            return Err(XrError::Unsupported(format!(
                "runtime returned swapchain image {index:?} beyond those enumerated"
            )));
        };
        let textures = [
            &self.eyes[0].textures[index[0]],
            &self.eyes[1].textures[index[1]],
        ];
        let read = match (&self.readback, read_back) {
            (Some(bufs), true) => Some((bufs, self.eyes[0].width, self.eyes[0].height)),
            _ => None,
        };
        draw_eyes(&self.renderer, textures, [left, right], &render_views, read);
        for sc in c.swapchains.iter_mut() {
            sc.release_image()
                .map_err(xr_err("xrReleaseSwapchainImage"))?;
        }
        let poses = render_views.map(|v| openxr_pose_from_eye(&v.eye));
        let rects = [0, 1].map(|i| xr::Rect2Di {
            offset: xr::Offset2Di { x: 0, y: 0 },
            extent: xr::Extent2Di {
                width: self.eyes[i].width as i32,
                height: self.eyes[i].height as i32,
            },
        });
        let [sc_left, sc_right] = &c.swapchains;
        let layer_views = [
            xr::CompositionLayerProjectionView::new()
                .pose(poses[0])
                .fov(self.fov[0])
                .sub_image(
                    xr::SwapchainSubImage::new()
                        .swapchain(sc_left)
                        .image_array_index(0)
                        .image_rect(rects[0]),
                ),
            xr::CompositionLayerProjectionView::new()
                .pose(poses[1])
                .fov(self.fov[1])
                .sub_image(
                    xr::SwapchainSubImage::new()
                        .swapchain(sc_right)
                        .image_array_index(0)
                        .image_rect(rects[1]),
                ),
        ];
        let layer = xr::CompositionLayerProjection::new()
            .space(&c.local)
            .views(&layer_views);
        c.stream
            .end(time, c.blend, &[&layer])
            .map_err(xr_err("xrEndFrame"))?;
        c.last_display_time = Some(time);
        drop(guard);
        match (read, read_back) {
            (Some((bufs, w, h)), _) => {
                read_pixels(self.renderer.gpu(), bufs, w, h, self.bgra).map(Some)
            }
            (None, true) => Err(XrError::Unsupported(
                "read-back needs both eyes' swapchains the same size".into(),
            )),
            (None, false) => Ok(None),
        }
    }
}

impl Drop for XrSession {
    fn drop(&mut self) {
        // The GPU must be done with the swapchain images before the runtime frees them.
        let _ = self.renderer.gpu().wait();
    }
}

impl HmdTarget for XrSession {
    fn renderer(&mut self) -> &mut HmdRenderer {
        &mut self.renderer
    }

    /// Begin the frame (unless [`XrHead`] did), render, submit and end it. While the session is
    /// not running, sleeps 10 ms and shows nothing.
    fn present(
        &mut self,
        views: &[EyeView; 2],
        read_back: bool,
    ) -> Result<Option<HmdFrame>, RenderError> {
        if self.begin_frame()?.is_none() {
            std::thread::sleep(Duration::from_millis(10));
            return Ok(None);
        }
        Ok(self.end_frame(views, read_back)?)
    }
}

/// Record both eyes into the swapchain images `textures` (through the render views `targets`),
/// optionally copy them to `read`'s buffers, hand the images back in COLOR_TARGET state, submit.
pub(super) fn draw_eyes(
    renderer: &HmdRenderer,
    textures: [&wgpu::Texture; 2],
    targets: [&wgpu::TextureView; 2],
    views: &[EyeView; 2],
    read: Option<(&[wgpu::Buffer; 2], u32, u32)>,
) {
    let gpu = renderer.gpu();
    let mut encoder = gpu
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("xr") });
    renderer.encode(&mut encoder, targets, views);
    if let Some((bufs, w, h)) = read {
        for (tex, buf) in textures.iter().zip(bufs) {
            encoder.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture: tex,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: buf,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(padded_row(w)),
                        rows_per_image: Some(h),
                    },
                },
                wgpu::Extent3d {
                    width: w,
                    height: h,
                    depth_or_array_layers: 1,
                },
            );
        }
    }
    // The runtime takes the images back in COLOR_ATTACHMENT_OPTIMAL (the state wgpu was told
    // they start in): undo the copy's transition.
    encoder.transition_resources(
        std::iter::empty(),
        textures.iter().map(|t| wgpu::TextureTransition {
            texture: *t,
            selector: None,
            state: wgpu::TextureUses::COLOR_TARGET,
        }),
    );
    gpu.queue.submit(Some(encoder.finish()));
}

/// Map the read-back buffers (after the GPU finished) and unpad their rows into an RGBA frame.
pub(super) fn read_pixels(
    gpu: &Gpu,
    bufs: &[wgpu::Buffer; 2],
    w: u32,
    h: u32,
    bgra: bool,
) -> Result<HmdFrame, XrError> {
    let (tx, rx) = std::sync::mpsc::channel();
    for buf in bufs {
        let tx = tx.clone();
        buf.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
    }
    drop(tx);
    gpu.wait().map_err(XrError::Render)?;
    for _ in 0..2 {
        match rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(XrError::Readback(e)),
            Err(_) => return Err(XrError::Wgpu("read-back map never completed".into())),
        }
    }
    let row = w as usize * 4;
    let stride = padded_row(w) as usize;
    let mut eyes = [Vec::new(), Vec::new()];
    for (eye, buf) in eyes.iter_mut().zip(bufs) {
        let data = buf
            .slice(..)
            .get_mapped_range()
            .map_err(XrError::ReadbackView)?;
        eye.reserve_exact(row * h as usize);
        for y in 0..h as usize {
            eye.extend_from_slice(&data[y * stride..y * stride + row]);
        }
        drop(data);
        buf.unmap();
        if bgra {
            for px in eye.chunks_exact_mut(4) {
                px.swap(0, 2);
            }
        }
    }
    Ok(HmdFrame {
        width: w,
        height: h,
        eyes,
    })
}

pub(super) fn padded_row(width: u32) -> u32 {
    let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
    (width * 4).div_ceil(align) * align
}

/// The gaze action set, bound to the eye-gaze interaction profile and attached to `session`.
fn gaze_input(
    instance: &xr::Instance,
    session: &xr::Session<xr::Vulkan>,
) -> Result<GazeInput, XrError> {
    let set = instance
        .create_action_set("kubi_gaze", "kubi eye gaze", 0)
        .map_err(xr_err("xrCreateActionSet"))?;
    let action = set
        .create_action::<xr::Posef>("gaze", "Eye gaze", &[])
        .map_err(xr_err("xrCreateAction"))?;
    let profile = instance
        .string_to_path(GAZE_PROFILE)
        .map_err(xr_err("xrStringToPath"))?;
    let pose = instance
        .string_to_path(GAZE_POSE)
        .map_err(xr_err("xrStringToPath"))?;
    instance
        .suggest_interaction_profile_bindings(profile, &[xr::Binding::new(&action, pose)])
        .map_err(xr_err("xrSuggestInteractionProfileBindings"))?;
    session
        .attach_action_sets(&[&set])
        .map_err(xr_err("xrAttachSessionActionSets"))?;
    let space = action
        .create_space(session, xr::Path::NULL, xr::Posef::IDENTITY)
        .map_err(xr_err("xrCreateActionSpace"))?;
    Ok(GazeInput { space, action, set })
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_missing_loader_is_a_typed_error() {
        let cfg = super::XrConfig {
            loader: Some("/nonexistent/libopenxr_loader.so.1".into()),
            ..Default::default()
        };
        match super::XrSession::new(&cfg) {
            Err(super::XrError::Loader { path, .. }) => assert!(path.contains("nonexistent")),
            other => panic!("expected a loader error, got {other:?}"),
        }
        let long = super::XrConfig {
            app_name: "x".repeat(200),
            ..Default::default()
        };
        assert!(matches!(
            super::XrSession::new(&long),
            Err(super::XrError::Config(_))
        ));
    }

    /// On a machine with the loader but no runtime (e.g. `apt-get install libopenxr-loader1`
    /// and nothing else): a typed error, no panic. Ignored by default: where a runtime and an
    /// HMD exist it would open a session.
    #[test]
    #[ignore = "opens the HMD where an OpenXR runtime is installed"]
    fn no_runtime_is_a_typed_error() {
        let err = super::XrSession::new(&super::XrConfig::default()).unwrap_err();
        eprintln!("{err}");
        assert!(matches!(
            err,
            super::XrError::Loader { .. } | super::XrError::NoRuntime(_)
        ));
    }
}
