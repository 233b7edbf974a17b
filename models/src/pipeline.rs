//! The inference pipeline: one stereo observation and the robot's state in, the action chunks
//! and the predicted gaze out.
//!
//! Per eye: `gaze_coarse` on the full image → argmax patch (first maximum on ties) → `gaze_fine`
//! on the crop at that patch (the model's side, the manifest's `crop`) → Eq. 1–2 ([`crate::gaze::eq1_2`]). Then the ACT state
//! `ee_pose ++ gaze ++ neck` (the neck only for the neck variant), the foveal crops at the gaze
//! ([`crate::crop`]), `act` → 50×10 arm chunk, and `neck` on the full images → 10×2 deltas.
//! `kubi_train.pipeline.OrtPipeline` is the same sequence in Python; the tests check that both
//! agree on the committed test models.

use std::path::{Path, PathBuf};
use std::time::Instant;

use kubi_protocol::messages::{PolicyOutput, PolicyTimings};
use ort::session::builder::GraphOptimizationLevel;
use ort::session::{Session, SessionInputValue};
use ort::value::TensorRef;

use crate::crop::{copy_crop, foveal_crop};
use crate::error::ModelError;
use crate::gaze::{Patch, argmax, eq1_2};
use crate::manifest::{
    ARM_CHUNK, ARM_DIM, GraphSpec, Manifest, NECK_CHUNK, NECK_DIM, NeckInputs, STATE_LAYOUT,
    Variant,
};
use crate::preprocess::{RgbImage, check_size};
use crate::runtime;

/// How to open the graphs.
#[derive(Debug, Clone, Default)]
pub struct PipelineOptions {
    /// ONNX Runtime intra-op threads per session (`None`: ONNX Runtime's default, one per
    /// physical core).
    pub intra_threads: Option<usize>,
    /// The ONNX Runtime library (`None`: `$ORT_DYLIB_PATH`).
    pub ort_library: Option<PathBuf>,
}

/// The robot's state as the policy needs it (the gaze part of ACT's state is predicted here).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyState {
    /// The 10-D end-effector pose (`RobotState::ee_pose`: xyz m, 6-D rotation, gripper 0..1).
    pub ee_pose: [f32; ARM_DIM],
    /// Neck yaw, pitch (rad) at the frame's capture; required by the neck variant, ignored by
    /// the no-neck one.
    pub neck: Option<[f32; NECK_DIM]>,
}

/// One eye's two-stage gaze.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EyeGaze {
    /// The coarse patch (logit index `j * 16 + i`).
    pub patch: usize,
    /// Origin of the fine crop at that patch.
    pub crop_origin: (u32, u32),
    /// The fine network's answer, pixels in the crop.
    pub fine_xy: [f32; 2],
    /// Eq. 1–2: the gaze in full-image pixels.
    pub gaze: [f32; 2],
    /// Origin of the foveal crop ACT saw.
    pub fov_origin: (u32, u32),
}

/// Where the time went, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepTimings {
    /// Both eyes' coarse + fine gaze graphs.
    pub gaze_us: u32,
    pub act_us: u32,
    pub neck_us: u32,
    /// Crops and input checks.
    pub preprocess_us: u32,
    pub total_us: u32,
}

/// The pipeline's answer for one observation.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyStep {
    /// Entry `i`: the 10-D pose for step `obs_step + 1 + i`.
    pub arm_chunk: [[f32; ARM_DIM]; ARM_CHUNK],
    /// Yaw/pitch deltas (rad) for the next 10 steps; `None` for the no-neck variant.
    pub neck_chunk: Option<[[f32; NECK_DIM]; NECK_CHUNK]>,
    /// `[xl, yl, xr, yr]`, pixels.
    pub gaze: [f32; 4],
    pub eyes: [EyeGaze; 2],
    /// The state ACT was given (16-D or 14-D).
    pub state: Vec<f32>,
    pub timings: StepTimings,
}

impl PolicyStep {
    /// The reply message for the observation of `step` (timings' queue and batch fields are
    /// the server's to fill).
    pub fn to_output(&self, step: u64) -> PolicyOutput {
        PolicyOutput {
            step,
            arm_chunk: self.arm_chunk.to_vec(),
            neck_chunk: self.neck_chunk.map(|c| c.to_vec()).unwrap_or_default(),
            gaze: self.gaze,
            timings: PolicyTimings {
                queue_us: 0,
                preprocess_us: self.timings.preprocess_us,
                inference_us: self
                    .timings
                    .gaze_us
                    .saturating_add(self.timings.act_us)
                    .saturating_add(self.timings.neck_us),
                total_us: self.timings.total_us,
                batch_size: 1,
            },
        }
    }
}

/// One graph's session and its contract.
struct Graph {
    name: &'static str,
    session: Session,
    /// Values of the first output per batch item.
    item_len: usize,
}

impl std::fmt::Debug for Graph {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Graph({})", self.name)
    }
}

impl Graph {
    fn open(
        dir: &Path,
        name: &'static str,
        spec: &GraphSpec,
        opts: &PipelineOptions,
    ) -> Result<Graph, ModelError> {
        let env = runtime::environment(opts.ort_library.as_deref())?;
        let path = dir.join(&spec.file);
        let what = format!("opening {}", path.display());
        let mut builder = Session::builder(env)
            .map_err(ModelError::runtime(&what))?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(|e| ModelError::runtime(&what)(e.into()))?;
        // Feature `cuda`: ONNX Runtime's CUDA execution provider (needs a CUDA build of the
        // library in ORT_DYLIB_PATH; fails loudly rather than falling back to the CPU).
        #[cfg(feature = "cuda")]
        {
            builder = builder
                .with_execution_providers([ort::ep::CUDA::default().build().error_on_failure()])
                .map_err(|e| ModelError::runtime(&what)(e.into()))?;
        }
        if let Some(n) = opts.intra_threads {
            builder = builder
                .with_intra_threads(n)
                .map_err(|e| ModelError::runtime(&what)(e.into()))?;
        }
        let session = builder
            .commit_from_file(&path)
            .map_err(ModelError::runtime(&what))?;
        let names_in: Vec<&str> = session.inputs().iter().map(|o| o.name()).collect();
        let want_in: Vec<&str> = spec.inputs.iter().map(|t| t.name.as_str()).collect();
        let names_out: Vec<&str> = session.outputs().iter().map(|o| o.name()).collect();
        let want_out: Vec<&str> = spec.outputs.iter().map(|t| t.name.as_str()).collect();
        if names_in != want_in || names_out != want_out {
            return Err(ModelError::Graph {
                graph: name,
                reason: format!(
                    "{} has inputs {names_in:?} and outputs {names_out:?}, the manifest says \
                     {want_in:?} and {want_out:?}",
                    spec.file
                ),
            });
        }
        // Values per batch item: the output's shape after the batch axis.
        let item_len = spec
            .outputs
            .first()
            .map(|t| t.shape.iter().skip(1).product::<i64>())
            .and_then(|n| usize::try_from(n).ok())
            .unwrap_or(0);
        Ok(Graph {
            name,
            session,
            item_len,
        })
    }

    /// Run `batch` items with `inputs` (in the manifest's order) and copy out the first output,
    /// checking its length. Finiteness is checked per item by the caller.
    fn run(
        &mut self,
        inputs: Vec<SessionInputValue<'_>>,
        batch: usize,
    ) -> Result<Vec<f32>, ModelError> {
        let name = self.name;
        let outputs = self
            .session
            .run(inputs.as_slice())
            .map_err(ModelError::runtime(format!("running {name}")))?;
        let (_, data) = outputs[0]
            .try_extract_tensor::<f32>()
            .map_err(ModelError::runtime(format!("reading {name}'s output")))?;
        if data.len() != self.item_len * batch {
            return Err(ModelError::Graph {
                graph: name,
                reason: format!(
                    "output has {} values for a batch of {batch}, expected {}",
                    data.len(),
                    self.item_len * batch
                ),
            });
        }
        Ok(data.to_vec())
    }

    /// [`Graph::run`] for one item, all of whose output must be finite.
    fn run_one(&mut self, inputs: Vec<SessionInputValue<'_>>) -> Result<Vec<f32>, ModelError> {
        let out = self.run(inputs, 1)?;
        finite_output(self.name, &out)?;
        Ok(out)
    }
}

fn finite_output(graph: &'static str, values: &[f32]) -> Result<(), ModelError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(ModelError::NonFiniteOutput { graph })
    }
}

fn image_input<'a>(
    shape: [usize; 4],
    data: &'a [u8],
    what: &str,
) -> Result<SessionInputValue<'a>, ModelError> {
    let t = TensorRef::from_array_view((shape, data)).map_err(ModelError::runtime(what))?;
    Ok(t.into())
}

/// One observation of a batch ([`Pipeline::infer_batch`]).
#[derive(Debug, Clone, Copy)]
pub struct PolicyInput<'a> {
    pub left: RgbImage<'a>,
    pub right: RgbImage<'a>,
    pub state: PolicyState,
}

/// The loaded policy: the manifest and one ONNX Runtime session per graph.
pub struct Pipeline {
    dir: PathBuf,
    manifest: Manifest,
    coarse: Graph,
    fine: Graph,
    act: Graph,
    neck: Option<Graph>,
    /// The neck graph takes the gaze too ([`NeckInputs::ImagesAndGaze`], from the manifest).
    neck_gaze: bool,
    /// The crop side (the manifest's, checked to be `crop_for_width(image.width)`).
    crop: u32,
    crops: [Vec<u8>; 2],
    /// Batch buffers, kept between calls: full images (every left, then every right), fine
    /// crops (same order), foveal crops (left, right).
    full_buf: Vec<u8>,
    fine_buf: Vec<u8>,
    fov_buf: [Vec<u8>; 2],
}

impl std::fmt::Debug for Pipeline {
    // Not derived: it would print the pixel buffers.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pipeline")
            .field("dir", &self.dir)
            .field("variant", &self.manifest.variant)
            .field("image", &self.image_size())
            .field("crop", &self.crop)
            .finish_non_exhaustive()
    }
}

const LOGITS: usize = crate::gaze::GRID * crate::gaze::GRID;

impl Pipeline {
    /// Open `dir/manifest.json` and its graphs with default options.
    pub fn load(dir: impl AsRef<Path>) -> Result<Pipeline, ModelError> {
        Self::load_with(dir, &PipelineOptions::default())
    }

    pub fn load_with(
        dir: impl AsRef<Path>,
        opts: &PipelineOptions,
    ) -> Result<Pipeline, ModelError> {
        let dir = dir.as_ref().to_path_buf();
        let manifest = Manifest::load(&dir)?;
        let g = &manifest.graphs;
        let coarse = Graph::open(&dir, "gaze_coarse", &g.gaze_coarse, opts)?;
        let fine = Graph::open(&dir, "gaze_fine", &g.gaze_fine, opts)?;
        let act = Graph::open(&dir, "act", &g.act, opts)?;
        let neck = match &g.neck {
            Some(spec) => Some(Graph::open(&dir, "neck", spec, opts)?),
            None => None,
        };
        let crop = manifest.crop;
        let crop_len = crop_len(crop);
        let neck_gaze = manifest.neck_inputs() == NeckInputs::ImagesAndGaze;
        Ok(Pipeline {
            dir,
            manifest,
            coarse,
            fine,
            act,
            neck,
            neck_gaze,
            crop,
            crops: [vec![0; crop_len], vec![0; crop_len]],
            full_buf: Vec::new(),
            fine_buf: Vec::new(),
            fov_buf: [Vec::new(), Vec::new()],
        })
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// `(width, height)` of the images the graphs take.
    pub fn image_size(&self) -> (u32, u32) {
        (self.manifest.image.width, self.manifest.image.height)
    }

    /// Side of the fine and foveal crops, pixels (`crate::crop::crop_for_width` of the width).
    pub fn crop(&self) -> u32 {
        self.crop
    }

    fn full_shape(&self, batch: usize) -> [usize; 4] {
        let (w, h) = self.image_size();
        [batch, h as usize, w as usize, 3]
    }

    fn check_image(&self, eye: &'static str, image: &RgbImage<'_>) -> Result<(), ModelError> {
        check_size(eye, image, self.image_size())?;
        // A hand-built RgbImage may carry a wrong buffer; RgbImage::new would have refused it.
        RgbImage::new(image.width, image.height, image.data).map(|_| ())
    }

    /// The coarse gaze logits (256, row-major patches) of one full image.
    pub fn gaze_coarse(&mut self, image: &RgbImage<'_>) -> Result<Vec<f32>, ModelError> {
        self.check_image("gaze_coarse", image)?;
        let input = image_input(self.full_shape(1), image.data, "gaze_coarse input")?;
        self.coarse.run_one(vec![input])
    }

    /// The fine gaze `(x, y)` in a [`Pipeline::crop`]-square crop (HWC RGB8).
    pub fn gaze_fine(&mut self, crop: &[u8]) -> Result<[f32; 2], ModelError> {
        let img = RgbImage::new(self.crop, self.crop, crop)?;
        let side = self.crop as usize;
        let input = image_input([1, side, side, 3], img.data, "gaze_fine input")?;
        let out = self.fine.run_one(vec![input])?;
        Ok([out[0], out[1]])
    }

    /// ACT on two foveal crops and the state (raw units, the manifest's layout).
    pub fn act(
        &mut self,
        left: &[u8],
        right: &[u8],
        state: &[f32],
    ) -> Result<[[f32; ARM_DIM]; ARM_CHUNK], ModelError> {
        check_state(state, self.manifest.state_dim())?;
        let (l, r) = (
            RgbImage::new(self.crop, self.crop, left)?,
            RgbImage::new(self.crop, self.crop, right)?,
        );
        let side = self.crop as usize;
        let inputs = vec![
            image_input([1, side, side, 3], l.data, "act left")?,
            image_input([1, side, side, 3], r.data, "act right")?,
            TensorRef::from_array_view(([1usize, state.len()], state))
                .map_err(ModelError::runtime("act state"))?
                .into(),
        ];
        let out = self.act.run_one(inputs)?;
        Ok(arm_chunk_of(&out))
    }

    /// The neck chunk from the two full images and, for a neck graph that takes it
    /// ([`NeckInputs::ImagesAndGaze`]), the gaze `[x_l, y_l, x_r, y_r]` px (`None` for the
    /// no-neck variant).
    pub fn neck(
        &mut self,
        left: &RgbImage<'_>,
        right: &RgbImage<'_>,
        gaze: [f32; 4],
    ) -> Result<Option<[[f32; NECK_DIM]; NECK_CHUNK]>, ModelError> {
        self.check_image("left", left)?;
        self.check_image("right", right)?;
        let inputs = neck_inputs(
            self.full_shape(1),
            left.data,
            right.data,
            self.neck_gaze.then_some(&gaze[..]),
        )?;
        let Some(graph) = self.neck.as_mut() else {
            return Ok(None);
        };
        let out = graph.run_one(inputs)?;
        Ok(Some(neck_chunk_of(&out)))
    }

    /// One eye's two-stage gaze (coarse → crop → fine → Eq. 1–2); `fov_origin` is left (0, 0).
    pub fn gaze_eye(&mut self, image: &RgbImage<'_>) -> Result<EyeGaze, ModelError> {
        let logits = self.gaze_coarse(image)?;
        let (k, patch) = patch_of(&logits)?;
        let (w, h) = self.image_size();
        let side = self.crop;
        let origin = patch.crop_origin(w, h, side);
        let mut crop = std::mem::take(&mut self.crops[0]);
        copy_crop(image, origin, side, &mut crop);
        let fine = self.gaze_fine(&crop);
        self.crops[0] = crop;
        let fine_xy = fine?;
        let (gx, gy) = eq1_2(patch, fine_xy[0], fine_xy[1], w, h, side);
        Ok(EyeGaze {
            patch: k,
            crop_origin: origin,
            fine_xy,
            gaze: [gx, gy],
            fov_origin: (0, 0),
        })
    }

    /// The whole pipeline for one observation ([`Pipeline::infer_batch`] with one).
    pub fn infer(
        &mut self,
        left: &RgbImage<'_>,
        right: &RgbImage<'_>,
        state: &PolicyState,
    ) -> Result<PolicyStep, ModelError> {
        let input = PolicyInput {
            left: *left,
            right: *right,
            state: *state,
        };
        self.infer_batch(&[input])?
            .pop()
            .unwrap_or(Err(ModelError::Graph {
                graph: "pipeline",
                reason: "a batch of one gave no answer".into(),
            }))
    }

    /// Checks one observation; the neck angles ACT gets (neck variant).
    fn check_input(&self, input: &PolicyInput<'_>) -> Result<Option<[f32; NECK_DIM]>, ModelError> {
        self.check_image("left", &input.left)?;
        self.check_image("right", &input.right)?;
        check_state(&input.state.ee_pose, ARM_DIM)?;
        match (self.manifest.variant, input.state.neck) {
            (Variant::Neck, Some(n)) => {
                check_finite(&n, 14)?;
                Ok(Some(n))
            }
            (Variant::Neck, None) => Err(ModelError::NeckMismatch(
                "predicts the neck and needs the neck angles in its state",
            )),
            (Variant::NoNeck, _) => Ok(None),
        }
    }

    /// The whole pipeline for several observations at once: every graph runs once on the
    /// batch (the coarse and fine gaze on both eyes of every observation together). Each
    /// answer is the same as [`Pipeline::infer`] on that observation alone, up to ONNX
    /// Runtime's batch-size-dependent kernels (float rounding; `tests/batch.rs`).
    ///
    /// Per observation: an input the models cannot take (wrong size, non-finite state) or a
    /// non-finite output gets its own error and does not disturb the others. The outer error is
    /// a failure of the batch as a whole (a graph that does not run). Every observation's
    /// `timings` are the batch's.
    pub fn infer_batch(
        &mut self,
        inputs: &[PolicyInput<'_>],
    ) -> Result<Vec<Result<PolicyStep, ModelError>>, ModelError> {
        let t0 = Instant::now();
        let mut results: Vec<Option<Result<PolicyStep, ModelError>>> =
            inputs.iter().map(|_| None).collect();
        let mut ok: Vec<(usize, Option<[f32; NECK_DIM]>)> = Vec::with_capacity(inputs.len());
        for (k, input) in inputs.iter().enumerate() {
            match self.check_input(input) {
                Ok(neck) => ok.push((k, neck)),
                Err(e) => results[k] = Some(Err(e)),
            }
        }
        if !ok.is_empty() {
            let mut full = std::mem::take(&mut self.full_buf);
            let mut fine = std::mem::take(&mut self.fine_buf);
            let mut fov = std::mem::take(&mut self.fov_buf);
            let steps = self.run_batch(inputs, &ok, t0, &mut full, &mut fine, &mut fov);
            self.full_buf = full;
            self.fine_buf = fine;
            self.fov_buf = fov;
            for ((k, _), step) in ok.iter().zip(steps?) {
                results[*k] = Some(step);
            }
        }
        Ok(results
            .into_iter()
            .map(|r| {
                r.unwrap_or_else(|| {
                    Err(ModelError::Graph {
                        graph: "pipeline",
                        reason: "no answer for this observation".into(),
                    })
                })
            })
            .collect())
    }

    fn run_batch(
        &mut self,
        inputs: &[PolicyInput<'_>],
        ok: &[(usize, Option<[f32; NECK_DIM]>)],
        t0: Instant,
        full: &mut Vec<u8>,
        fine: &mut Vec<u8>,
        fov: &mut [Vec<u8>; 2],
    ) -> Result<Vec<Result<PolicyStep, ModelError>>, ModelError> {
        let n = ok.len();
        let (w, h) = self.image_size();
        let c = self.crop;
        let crop_len = crop_len(c);
        let eye_image = |e: usize| {
            let input = &inputs[ok[e % n].0];
            if e < n { input.left } else { input.right }
        };

        // Full images of the batch: every left, then every right (the neck's two inputs are
        // the two halves).
        let t_copy = Instant::now();
        full.clear();
        for e in 0..2 * n {
            full.extend_from_slice(eye_image(e).data);
        }
        let mut pre_us = micros(t_copy);

        // Two-stage gaze on all 2n eye images.
        let t_gaze = Instant::now();
        let logits = self.coarse.run(
            vec![image_input(
                self.full_shape(2 * n),
                full,
                "gaze_coarse input",
            )?],
            2 * n,
        )?;
        let mut failed: Vec<Option<ModelError>> = (0..n).map(|_| None).collect();
        let mut patches = Vec::with_capacity(2 * n);
        fine.resize(2 * n * crop_len, 0);
        for e in 0..2 * n {
            let (k, patch) = match patch_of(&logits[e * LOGITS..(e + 1) * LOGITS]) {
                Ok(p) => p,
                Err(err) => {
                    failed[e % n].get_or_insert(err);
                    // Any patch keeps the batch's layout; this answer is discarded.
                    (0, Patch { i: 0, j: 0 })
                }
            };
            let origin = patch.crop_origin(w, h, c);
            copy_crop(
                &eye_image(e),
                origin,
                c,
                &mut fine[e * crop_len..(e + 1) * crop_len],
            );
            patches.push((k, patch, origin));
        }
        let side = c as usize;
        let xy = self.fine.run(
            vec![image_input(
                [2 * n, side, side, 3],
                fine,
                "gaze_fine input",
            )?],
            2 * n,
        )?;
        let gaze_us = micros(t_gaze);

        // ACT's inputs: states and foveal crops at the predicted gaze.
        let t_pre = Instant::now();
        let s_dim = self.manifest.state_dim();
        let mut states: Vec<f32> = Vec::with_capacity(n * s_dim);
        let mut eyes: Vec<[EyeGaze; 2]> = Vec::with_capacity(n);
        for f in fov.iter_mut() {
            f.resize(n * crop_len, 0);
        }
        for (b, &(k, neck)) in ok.iter().enumerate() {
            let mut pair = [EyeGaze {
                patch: 0,
                crop_origin: (0, 0),
                fine_xy: [0.0; 2],
                gaze: [w as f32 / 2.0, h as f32 / 2.0],
                fov_origin: (0, 0),
            }; 2];
            for (eye, g) in pair.iter_mut().enumerate() {
                let e = eye * n + b;
                let fxy = [xy[2 * e], xy[2 * e + 1]];
                let (patch_k, patch, origin) = patches[e];
                if finite_output("gaze_fine", &fxy).is_err() {
                    failed[b].get_or_insert(ModelError::NonFiniteOutput { graph: "gaze_fine" });
                } else if failed[b].is_none() {
                    let (gx, gy) = eq1_2(patch, fxy[0], fxy[1], w, h, c);
                    *g = EyeGaze {
                        patch: patch_k,
                        crop_origin: origin,
                        fine_xy: fxy,
                        gaze: [gx, gy],
                        fov_origin: (0, 0),
                    };
                }
                let image = if eye == 0 {
                    inputs[k].left
                } else {
                    inputs[k].right
                };
                g.fov_origin = foveal_crop(
                    &image,
                    g.gaze[0],
                    g.gaze[1],
                    c,
                    &mut fov[eye][b * crop_len..(b + 1) * crop_len],
                );
            }
            states.extend_from_slice(&inputs[k].state.ee_pose);
            states.extend_from_slice(&gaze4(&pair));
            if let Some(nk) = neck {
                states.extend_from_slice(&nk);
            }
            eyes.push(pair);
        }
        pre_us = pre_us.saturating_add(micros(t_pre));

        let t_act = Instant::now();
        let act_inputs = vec![
            image_input([n, side, side, 3], &fov[0], "act left")?,
            image_input([n, side, side, 3], &fov[1], "act right")?,
            TensorRef::from_array_view(([n, s_dim], states.as_slice()))
                .map_err(ModelError::runtime("act state"))?
                .into(),
        ];
        let arm = self.act.run(act_inputs, n)?;
        let act_us = micros(t_act);

        let t_neck = Instant::now();
        let half = full.len() / 2;
        let shape = self.full_shape(n);
        // The gaze each observation's ACT got, for a neck that takes it.
        let gazes: Vec<f32> = if self.neck_gaze {
            eyes.iter().flat_map(gaze4).collect()
        } else {
            Vec::new()
        };
        let neck_out = match self.neck.as_mut() {
            Some(graph) => {
                let inputs = neck_inputs(
                    shape,
                    &full[..half],
                    &full[half..],
                    self.neck_gaze.then_some(gazes.as_slice()),
                )?;
                Some(graph.run(inputs, n)?)
            }
            None => None,
        };
        let neck_us = if neck_out.is_some() {
            micros(t_neck)
        } else {
            0
        };

        let timings = StepTimings {
            gaze_us,
            act_us,
            neck_us,
            preprocess_us: pre_us,
            total_us: micros(t0),
        };
        let arm_len = ARM_CHUNK * ARM_DIM;
        let neck_len = NECK_CHUNK * NECK_DIM;
        let mut out = Vec::with_capacity(n);
        for (b, (eyes, fail)) in eyes.into_iter().zip(failed).enumerate() {
            let arm_b = &arm[b * arm_len..(b + 1) * arm_len];
            let neck_b = neck_out
                .as_ref()
                .map(|v| &v[b * neck_len..(b + 1) * neck_len]);
            let state = states[b * s_dim..(b + 1) * s_dim].to_vec();
            let step = match fail {
                Some(e) => Err(e),
                None => finite_output("act", arm_b)
                    .and_then(|()| neck_b.map_or(Ok(()), |v| finite_output("neck", v)))
                    .map(|()| PolicyStep {
                        arm_chunk: arm_chunk_of(arm_b),
                        neck_chunk: neck_b.map(neck_chunk_of),
                        gaze: gaze4(&eyes),
                        eyes,
                        state,
                        timings,
                    }),
            };
            out.push(step);
        }
        Ok(out)
    }
}

/// Both eyes' gaze as ACT's state and the neck take it: `[x_l, y_l, x_r, y_r]` px.
fn gaze4(eyes: &[EyeGaze; 2]) -> [f32; 4] {
    [
        eyes[0].gaze[0],
        eyes[0].gaze[1],
        eyes[1].gaze[0],
        eyes[1].gaze[1],
    ]
}

/// The neck graph's inputs for a batch (`shape`'s first axis): the left and the right full
/// images and, for a graph that takes it, the gaze (`[B, 4]`, [`gaze4`] per observation).
fn neck_inputs<'a>(
    shape: [usize; 4],
    left: &'a [u8],
    right: &'a [u8],
    gaze: Option<&'a [f32]>,
) -> Result<Vec<SessionInputValue<'a>>, ModelError> {
    let mut inputs = vec![
        image_input(shape, left, "neck left")?,
        image_input(shape, right, "neck right")?,
    ];
    if let Some(g) = gaze {
        inputs.push(
            TensorRef::from_array_view(([shape[0], 4], g))
                .map_err(ModelError::runtime("neck gaze"))?
                .into(),
        );
    }
    Ok(inputs)
}

/// The argmax patch of 256 logits (first maximum on ties; a NaN is an error).
fn patch_of(logits: &[f32]) -> Result<(usize, Patch), ModelError> {
    let k = argmax(logits).ok_or(ModelError::NonFiniteOutput {
        graph: "gaze_coarse",
    })?;
    let patch = Patch::from_index(k).ok_or_else(|| ModelError::Graph {
        graph: "gaze_coarse",
        reason: format!("argmax {k} outside the grid"),
    })?;
    Ok((k, patch))
}

/// Bytes of one `crop`×`crop` RGB8 crop.
fn crop_len(crop: u32) -> usize {
    (crop as usize) * (crop as usize) * 3
}

fn arm_chunk_of(values: &[f32]) -> [[f32; ARM_DIM]; ARM_CHUNK] {
    let mut chunk = [[0.0; ARM_DIM]; ARM_CHUNK];
    for (dst, src) in chunk.iter_mut().zip(values.chunks_exact(ARM_DIM)) {
        dst.copy_from_slice(src);
    }
    chunk
}

fn neck_chunk_of(values: &[f32]) -> [[f32; NECK_DIM]; NECK_CHUNK] {
    let mut chunk = [[0.0; NECK_DIM]; NECK_CHUNK];
    for (dst, src) in chunk.iter_mut().zip(values.chunks_exact(NECK_DIM)) {
        dst.copy_from_slice(src);
    }
    chunk
}

fn micros(t: Instant) -> u32 {
    u32::try_from(t.elapsed().as_micros()).unwrap_or(u32::MAX)
}

fn check_finite(values: &[f32], offset: usize) -> Result<(), ModelError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(k) => Err(ModelError::NonFiniteState {
            index: offset + k,
            name: STATE_LAYOUT
                .get(offset + k)
                .map_or("?", |(n, _)| *n)
                .to_string(),
            value: values[k],
        }),
        None => Ok(()),
    }
}

fn check_state(state: &[f32], want: usize) -> Result<(), ModelError> {
    if state.len() != want {
        return Err(ModelError::Graph {
            graph: "act",
            reason: format!("state has {} entries, expected {want}", state.len()),
        });
    }
    check_finite(state, 0)
}
