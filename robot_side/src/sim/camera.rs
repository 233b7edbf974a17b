//! The simulated head camera: two MuJoCo cameras rendered offscreen (EGL; Mesa llvmpipe on
//! machines without a GPU).

use std::mem::ManuallyDrop;
use std::ops::{Deref, DerefMut};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use kubi_protocol::camera::Intrinsics;
use kubi_protocol::geometry::STEREO_BASELINE_M;
use kubi_protocol::jpeg::RgbImage;
use kubi_protocol::messages::NeckPose;
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

use super::world::{Ids, Sim, SimWorld};
use crate::hardware::{HwError, StereoCamera, StereoImage};

/// Render size per eye.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimCameraConfig {
    pub width: u32,
    pub height: u32,
}

impl Default for SimCameraConfig {
    fn default() -> Self {
        SimCameraConfig {
            width: kubi_protocol::geometry::CAMERA_WIDTH,
            height: kubi_protocol::geometry::CAMERA_HEIGHT,
        }
    }
}

/// Held by every sim camera for each stretch of GL work: its renderer's creation, each stereo
/// capture (both eyes' render and read-back) and its renderer's destruction, so that no two
/// threads of this process are inside GL calls at once.
///
/// Why: Mesa 22.2–23.1.5's llvmpipe (Debian 12 ships 22.3.6) reads the scenes of *every*
/// context of its screen without their locks whenever one context maps or reads back a resource
/// (`llvmpipe_flush_resource` → `lp_setup_is_resource_referenced` →
/// `lp_scene_is_resource_referenced`), while the other contexts' own GL calls add to those
/// scenes' resource lists and free them. Two simulators' cameras in one process (`kubi eval
/// --jobs 2`, `kubi collect` beside it) then crash now and then with a general protection
/// fault in `swrast_dri.so` (twice in session 19's 2-job evaluation, docs/experiment.md). Mesa
/// fixed it in 87ec9456bed3 ("llvmpipe: fix UAF in lp_scene_is_resource_referenced", 23.1.6).
/// llvmpipe's rasterizer threads never touch those lists, so serialising the application
/// threads' GL calls is enough; each render still uses all cores.
static GL_WORK: Mutex<()> = Mutex::new(());

fn gl_work() -> MutexGuard<'static, ()> {
    GL_WORK.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Renders the scene's stereo cameras. Create it on the thread that will use it.
#[derive(Debug)]
pub struct SimCamera {
    world: Arc<Mutex<SimWorld>>,
    data: MjData<Arc<MjModel>>,
    ids: Ids,
    renderer: ReleasingRenderer,
    cfg: SimCameraConfig,
    start_ns: u64,
}

impl SimCamera {
    pub fn new(sim: &Sim, cfg: SimCameraConfig) -> Result<SimCamera, HwError> {
        let world = sim.shared();
        let (model, ids) = {
            let w = sim.world();
            (w.model.clone(), w.ids.clone())
        };
        let global = &model.vis().global;
        if cfg.width as i32 > global.offwidth || cfg.height as i32 > global.offheight {
            return Err(HwError::new(
                "sim camera",
                format!(
                    "{}×{} exceeds the scene's offscreen buffer {}×{}",
                    cfg.width, cfg.height, global.offwidth, global.offheight
                ),
            ));
        }
        let gl = gl_work();
        let renderer = MjRenderer::builder()
            .width(cfg.width)
            .height(cfg.height)
            .rgb(true)
            .depth(false)
            .camera(MjvCamera::new_fixed(ids.cam[0]))
            .build(&model)
            .map_err(|e| HwError::new("sim camera", format!("EGL renderer: {e:?}")))?;
        drop(gl);
        let data = MjData::new(model);
        Ok(SimCamera {
            world,
            data,
            ids,
            renderer: ReleasingRenderer(ManuallyDrop::new(renderer)),
            cfg,
            start_ns: sim.start_ns(),
        })
    }

    /// The intrinsics of the rendered images (the paper's 108°×57° at this size).
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics::zed_mini(self.cfg.width, self.cfg.height)
    }

    /// Render one eye and read it back; the caller holds [`gl_work`].
    fn render_eye(&mut self, eye: usize) -> Result<RgbImage, HwError> {
        let err = |e| HwError::new("sim camera", format!("render: {e:?}"));
        self.renderer
            .set_camera(MjvCamera::new_fixed(self.ids.cam[eye]));
        self.renderer.sync_data(&mut self.data).map_err(err)?;
        self.renderer.render().map_err(err)?;
        let rgb = self
            .renderer
            .rgb_flat()
            .ok_or_else(|| HwError::new("sim camera", "no RGB buffer"))?;
        Ok(RgbImage {
            width: self.cfg.width,
            height: self.cfg.height,
            data: rgb.to_vec(),
        })
    }
}

/// An [`MjRenderer`] that, once dropped, releases its thread's EGL context.
///
/// mujoco-rs' renderer makes its context current before it frees its GL objects (right: MuJoCo's
/// `mjr_freeContext` needs it) and then destroys the context and its pbuffer while they are still
/// current. EGL defers destroying a current context until no thread has it current, and the
/// camera thread then ends without releasing it, so every camera's context stayed: 28.9 MB per
/// camera on Mesa llvmpipe (`robot_side/tests/sim_camera_memory.rs`, 0.76 MB with this), which
/// `kubi collect` and `kubi eval` make once per episode or trial. `eglReleaseThread` after the
/// drop lets EGL finish the deferred destruction.
#[derive(Debug)]
struct ReleasingRenderer(ManuallyDrop<MjRenderer>);

impl Deref for ReleasingRenderer {
    type Target = MjRenderer;
    fn deref(&self) -> &MjRenderer {
        &self.0
    }
}

impl DerefMut for ReleasingRenderer {
    fn deref_mut(&mut self) -> &mut MjRenderer {
        &mut self.0
    }
}

impl Drop for ReleasingRenderer {
    #[allow(unsafe_code)]
    fn drop(&mut self) {
        let _gl = gl_work();
        // SAFETY: the renderer is dropped exactly once, here, and never used after.
        unsafe { ManuallyDrop::drop(&mut self.0) };
        if !release_egl_thread() {
            tracing::debug!("sim camera: no eglReleaseThread found; the context may stay");
        }
    }
}

/// `eglReleaseThread()` from the libEGL that glutin loaded (looked up, never loaded anew: with
/// `RTLD_NOLOAD` a process that never opened libEGL does nothing here). Returns whether it ran.
#[allow(unsafe_code)]
fn release_egl_thread() -> bool {
    // SAFETY: dlopen with RTLD_NOLOAD only returns a handle to a library already loaded (or
    // null); the symbol, when found, is EGL 1.4's `EGLBoolean eglReleaseThread(void)`, called
    // with no arguments on the thread whose state it releases. dlclose drops the reference
    // dlopen took; the library stays loaded for glutin's own handle.
    unsafe {
        for name in [c"libEGL.so.1", c"libEGL.so"] {
            let lib = libc::dlopen(name.as_ptr(), libc::RTLD_NOW | libc::RTLD_NOLOAD);
            if lib.is_null() {
                continue;
            }
            let sym = libc::dlsym(lib, c"eglReleaseThread".as_ptr());
            let ran = !sym.is_null();
            if ran {
                let release: extern "C" fn() -> u32 = std::mem::transmute(sym);
                release();
            }
            libc::dlclose(lib);
            return ran;
        }
    }
    false
}

impl StereoCamera for SimCamera {
    fn capture(&mut self) -> Result<StereoImage, HwError> {
        // Copy the world's state under the lock; render outside it.
        let time = {
            let w = self.world.lock().unwrap_or_else(|p| p.into_inner());
            self.data.qpos_mut().copy_from_slice(w.data.qpos());
            self.data.qvel_mut().copy_from_slice(w.data.qvel());
            w.data.time()
        };
        self.data.set_time(time);
        self.data.forward();
        let q = self.data.qpos();
        let neck = NeckPose::new(q[self.ids.neck_qpos[0]], q[self.ids.neck_qpos[1]]);
        let (left, right) = {
            let _gl = gl_work();
            (self.render_eye(0)?, self.render_eye(1)?)
        };
        Ok(StereoImage {
            left,
            right,
            intrinsics: self.intrinsics(),
            baseline_m: STEREO_BASELINE_M,
            neck,
            stamp_ns: self.start_ns + (time * 1e9).round() as u64,
        })
    }
}
