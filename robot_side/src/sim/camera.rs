//! The simulated head camera: two MuJoCo cameras rendered offscreen (EGL; Mesa llvmpipe on
//! machines without a GPU).
//!
//! Every renderer's creation and destruction in the process takes one lock ([`RENDER_LOCK`]):
//! with two simulators in one process (`kubi eval --jobs 2`), Mesa's llvmpipe
//! (`swrast_dri.so`) crashed with a general protection fault in a camera thread about once in
//! 150–400 trials (sessions 11 and 13; both of session 13's on a trial boundary, when one
//! simulator's EGL context was made or torn down while the other rendered). Serializing the
//! contexts' making and unmaking is the mitigation; the crash was too rare to show that it is
//! gone. Rendering itself is not serialized (in real time two cameras would wait for each
//! other and skip frames), and no frame changes.

use std::sync::{Arc, Mutex};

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

/// Held while a simulated camera's GL context is made or torn down (module docs).
static RENDER_LOCK: Mutex<()> = Mutex::new(());

fn render_lock() -> std::sync::MutexGuard<'static, ()> {
    RENDER_LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

/// Renders the scene's stereo cameras. Create it on the thread that will use it.
#[derive(Debug)]
pub struct SimCamera {
    world: Arc<Mutex<SimWorld>>,
    data: MjData<Arc<MjModel>>,
    ids: Ids,
    /// `None` only while dropping (the context is torn down under [`RENDER_LOCK`]).
    renderer: Option<MjRenderer>,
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
        let renderer = {
            let _gl = render_lock();
            MjRenderer::builder()
                .width(cfg.width)
                .height(cfg.height)
                .rgb(true)
                .depth(false)
                .camera(MjvCamera::new_fixed(ids.cam[0]))
                .build(&model)
                .map_err(|e| HwError::new("sim camera", format!("EGL renderer: {e:?}")))?
        };
        let data = MjData::new(model);
        Ok(SimCamera {
            world,
            data,
            ids,
            renderer: Some(renderer),
            cfg,
            start_ns: sim.start_ns(),
        })
    }

    /// The intrinsics of the rendered images (the paper's 108°×57° at this size).
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics::zed_mini(self.cfg.width, self.cfg.height)
    }

    fn render_eye(&mut self, eye: usize) -> Result<RgbImage, HwError> {
        let err = |e| HwError::new("sim camera", format!("render: {e:?}"));
        let renderer = self
            .renderer
            .as_mut()
            .ok_or_else(|| HwError::new("sim camera", "the renderer is gone"))?;
        renderer.set_camera(MjvCamera::new_fixed(self.ids.cam[eye]));
        renderer.sync_data(&mut self.data).map_err(err)?;
        renderer.render().map_err(err)?;
        let rgb = renderer
            .rgb_flat()
            .ok_or_else(|| HwError::new("sim camera", "no RGB buffer"))?;
        Ok(RgbImage {
            width: self.cfg.width,
            height: self.cfg.height,
            data: rgb.to_vec(),
        })
    }
}

impl Drop for SimCamera {
    fn drop(&mut self) {
        let _gl = render_lock();
        drop(self.renderer.take());
    }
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
        let left = self.render_eye(0)?;
        let right = self.render_eye(1)?;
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
