//! The simulated head camera: two MuJoCo cameras rendered offscreen (EGL; Mesa llvmpipe on
//! machines without a GPU).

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

/// Renders the scene's stereo cameras. Create it on the thread that will use it.
#[derive(Debug)]
pub struct SimCamera {
    world: Arc<Mutex<SimWorld>>,
    data: MjData<Arc<MjModel>>,
    ids: Ids,
    renderer: MjRenderer,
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
        let renderer = MjRenderer::builder()
            .width(cfg.width)
            .height(cfg.height)
            .rgb(true)
            .depth(false)
            .camera(MjvCamera::new_fixed(ids.cam[0]))
            .build(&model)
            .map_err(|e| HwError::new("sim camera", format!("EGL renderer: {e:?}")))?;
        let data = MjData::new(model);
        Ok(SimCamera {
            world,
            data,
            ids,
            renderer,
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
