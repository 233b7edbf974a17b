//! `manifest.json`: the model contract written by `kubi_train.export` beside the ONNX graphs.
//!
//! Parsing is strict (`deny_unknown_fields`, except the free-form `info`), and
//! [`Manifest::validate`] checks everything the Rust pipeline relies on: the contract version,
//! the variant, image and crop sizes (the crop side is the model's, `crop_for_width(image.width)`),
//! chunk lengths, time step, the state layout (names and
//! order), and every graph's file name, input/output names, shapes and dtypes. The layout is
//! documented in `docs/models.md`.

use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::crop::{RESIZE, check_image_size, crop_for_width};
use crate::gaze::GRID;

/// The contract version this crate implements (`kubi_train.contract.CONTRACT_VERSION`). 4: the
/// neck graph may take a third input, `gaze` (`[B, 4]` px, the pipeline's predicted gaze of
/// both eyes: [`NeckInputs::ImagesAndGaze`]); 3: the crop side is [`crop_for_width`] of the
/// image width (the paper's 224 of 1280), not a fixed 224; 2: every graph's first axis is a
/// dynamic batch axis ([`BATCH_AXIS`] in the shapes); 1 had batch 1.
pub const CONTRACT_VERSION: u32 = 4;
/// The oldest contract version this crate still loads: 3 differs from 4 only in that its neck
/// graph takes the two images alone, which 4 allows too.
pub const OLDEST_CONTRACT_VERSION: u32 = 3;

/// What the neck graph takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NeckInputs {
    /// The two full images (the paper's neck net).
    Images,
    /// The two full images and the predicted gaze, `[B, 4]` px (`x_l, y_l, x_r, y_r`, as ACT's
    /// state has it; contract 4).
    ImagesAndGaze,
}

/// The batch axis as the manifest writes it: any size (ONNX's dynamic dimension).
pub const BATCH_AXIS: i64 = -1;
/// ACT's chunk: 50 arm poses (10-D each).
pub const ARM_CHUNK: usize = 50;
pub const ARM_DIM: usize = 10;
/// The neck chunk: 10 yaw/pitch deltas.
pub const NECK_CHUNK: usize = 10;
pub const NECK_DIM: usize = 2;
/// Time between chunk entries: one camera frame.
pub const DT_S: f64 = 1.0 / 30.0;

/// The state layout, `(name, unit)`; the no-neck variant stops after the gaze (14-D).
pub const STATE_LAYOUT: [(&str, &str); 16] = [
    ("x", "m"),
    ("y", "m"),
    ("z", "m"),
    ("r00", "1"),
    ("r10", "1"),
    ("r20", "1"),
    ("r01", "1"),
    ("r11", "1"),
    ("r21", "1"),
    ("gripper", "0 open .. 1 closed"),
    ("gaze_xl", "px"),
    ("gaze_yl", "px"),
    ("gaze_xr", "px"),
    ("gaze_yr", "px"),
    ("neck_yaw", "rad"),
    ("neck_pitch", "rad, positive down"),
];

#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    #[error("reading {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("parsing {path}: {source}")]
    Parse {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error(
        "manifest has contract version {found}, this build reads versions {oldest} to \
         {supported}: re-export the models with this version's kubi_train",
        oldest = OLDEST_CONTRACT_VERSION
    )]
    Version { found: u32, supported: u32 },
    #[error("manifest field {field}: {reason}")]
    Invalid { field: String, reason: String },
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> ManifestError {
    ManifestError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// Neck chunk predicted, 16-D state.
    Neck,
    /// No neck model, 14-D state (the paper's baseline without neck motion).
    NoNeck,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageSize {
    pub width: u32,
    pub height: u32,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateEntry {
    pub name: String,
    pub unit: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DType {
    Uint8,
    Float32,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<i64>,
    pub dtype: DType,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphSpec {
    /// File name beside the manifest (no folders).
    pub file: String,
    pub inputs: Vec<TensorSpec>,
    pub outputs: Vec<TensorSpec>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Graphs {
    pub gaze_coarse: GraphSpec,
    pub gaze_fine: GraphSpec,
    pub act: GraphSpec,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub neck: Option<GraphSpec>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub contract_version: u32,
    pub variant: Variant,
    /// Per-eye full image size the graphs take.
    pub image: ImageSize,
    /// Side of the square the full images are resized to inside the graphs (224).
    pub resize: u32,
    /// Side of every crop (fine gaze, ACT's foveal crops): `crop_for_width(image.width)`.
    pub crop: u32,
    pub grid: u32,
    pub arm_chunk: usize,
    /// 0 for the no-neck variant.
    pub neck_chunk: usize,
    pub dt_s: f64,
    pub normalisation_in_graphs: bool,
    pub state: Vec<StateEntry>,
    pub graphs: Graphs,
    /// Free-form: backbones, training run, export report.
    #[serde(default)]
    pub info: serde_json::Value,
}

fn tensor(name: &str, shape: &[i64], dtype: DType) -> TensorSpec {
    TensorSpec {
        name: name.into(),
        shape: shape.to_vec(),
        dtype,
    }
}

/// The graphs the contract expects for a variant and image size (`kubi_train.export.graph_specs`);
/// the crops are `crop_for_width(image.width)` square.
pub fn expected_graphs(variant: Variant, image: ImageSize) -> Graphs {
    expected_graphs_with(variant, image, NeckInputs::Images)
}

/// [`expected_graphs`] with the neck graph taking `neck` (ignored for the no-neck variant).
pub fn expected_graphs_with(variant: Variant, image: ImageSize, neck: NeckInputs) -> Graphs {
    let b = BATCH_AXIS;
    let full = [b, i64::from(image.height), i64::from(image.width), 3];
    let side = i64::from(crop_for_width(image.width));
    let crop = [b, side, side, 3];
    let s = state_dim(variant) as i64;
    let spec = |file: &str, inputs, outputs| GraphSpec {
        file: file.into(),
        inputs,
        outputs,
    };
    Graphs {
        gaze_coarse: spec(
            "gaze_coarse.onnx",
            vec![tensor("image", &full, DType::Uint8)],
            vec![tensor("logits", &[b, (GRID * GRID) as i64], DType::Float32)],
        ),
        gaze_fine: spec(
            "gaze_fine.onnx",
            vec![tensor("crop", &crop, DType::Uint8)],
            vec![tensor("xy", &[b, 2], DType::Float32)],
        ),
        act: spec(
            "act.onnx",
            vec![
                tensor("left", &crop, DType::Uint8),
                tensor("right", &crop, DType::Uint8),
                tensor("state", &[b, s], DType::Float32),
            ],
            vec![tensor(
                "arm_chunk",
                &[b, ARM_CHUNK as i64, ARM_DIM as i64],
                DType::Float32,
            )],
        ),
        neck: (variant == Variant::Neck).then(|| {
            spec(
                "neck.onnx",
                {
                    let mut inputs = vec![
                        tensor("left", &full, DType::Uint8),
                        tensor("right", &full, DType::Uint8),
                    ];
                    if neck == NeckInputs::ImagesAndGaze {
                        inputs.push(tensor("gaze", &[b, 4], DType::Float32));
                    }
                    inputs
                },
                vec![tensor(
                    "neck_chunk",
                    &[b, NECK_CHUNK as i64, NECK_DIM as i64],
                    DType::Float32,
                )],
            )
        }),
    }
}

/// Length of the ACT state for a variant.
pub fn state_dim(variant: Variant) -> usize {
    match variant {
        Variant::Neck => 16,
        Variant::NoNeck => 14,
    }
}

impl Manifest {
    /// Read and validate `dir/manifest.json`.
    pub fn load(dir: &Path) -> Result<Manifest, ManifestError> {
        let path = dir.join("manifest.json");
        let text = fs::read_to_string(&path).map_err(|source| ManifestError::Read {
            path: path.clone(),
            source,
        })?;
        Manifest::parse(&text).map_err(|e| match e {
            ManifestError::Parse { source, .. } => ManifestError::Parse { path, source },
            other => other,
        })
    }

    /// Parse and validate manifest text.
    pub fn parse(text: &str) -> Result<Manifest, ManifestError> {
        // Check the version before the shape of the rest, so an old or new manifest is reported
        // as such rather than as an unknown field.
        let raw: serde_json::Value =
            serde_json::from_str(text).map_err(|source| ManifestError::Parse {
                path: PathBuf::new(),
                source,
            })?;
        let found = raw
            .get("contract_version")
            .and_then(serde_json::Value::as_u64);
        let supported = u64::from(OLDEST_CONTRACT_VERSION)..=u64::from(CONTRACT_VERSION);
        if let Some(v) = found.filter(|v| !supported.contains(v)) {
            return Err(ManifestError::Version {
                found: u32::try_from(v).unwrap_or(u32::MAX),
                supported: CONTRACT_VERSION,
            });
        }
        let m: Manifest = serde_json::from_value(raw).map_err(|source| ManifestError::Parse {
            path: PathBuf::new(),
            source,
        })?;
        m.validate()?;
        Ok(m)
    }

    pub fn validate(&self) -> Result<(), ManifestError> {
        if !(OLDEST_CONTRACT_VERSION..=CONTRACT_VERSION).contains(&self.contract_version) {
            return Err(ManifestError::Version {
                found: self.contract_version,
                supported: CONTRACT_VERSION,
            });
        }
        let eq = |field: &str, got: u64, want: u64| {
            if got == want {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("is {got}, the contract says {want}"),
                ))
            }
        };
        eq("resize", self.resize.into(), RESIZE.into())?;
        eq("grid", self.grid.into(), GRID as u64)?;
        eq("arm_chunk", self.arm_chunk as u64, ARM_CHUNK as u64)?;
        let neck_chunk = match self.variant {
            Variant::Neck => NECK_CHUNK,
            Variant::NoNeck => 0,
        };
        eq("neck_chunk", self.neck_chunk as u64, neck_chunk as u64)?;
        if (self.dt_s - DT_S).abs() > 1e-9 {
            return Err(invalid("dt_s", format!("is {}, expected 1/30", self.dt_s)));
        }
        if !self.normalisation_in_graphs {
            return Err(invalid(
                "normalisation_in_graphs",
                "must be true: Rust feeds raw units",
            ));
        }
        let ImageSize { width, height } = self.image;
        let crop = check_image_size(width, height).map_err(|e| invalid("image", e.to_string()))?;
        if self.crop != crop {
            return Err(invalid(
                "crop",
                format!(
                    "is {}, but the crop for width {width} is {crop} (round(224 · {width} / \
                     1280), the paper's share): re-export with this version's kubi_train",
                    self.crop
                ),
            ));
        }
        let want_state = &STATE_LAYOUT[..state_dim(self.variant)];
        let got_state: Vec<(&str, &str)> = self
            .state
            .iter()
            .map(|e| (e.name.as_str(), e.unit.as_str()))
            .collect();
        if got_state != want_state {
            return Err(invalid(
                "state",
                format!("layout {got_state:?} differs from the contract's {want_state:?}"),
            ));
        }
        if self.graphs.neck.is_some() != (self.variant == Variant::Neck) {
            return Err(invalid(
                "graphs.neck",
                format!(
                    "must be present exactly for variant neck (variant {:?})",
                    self.variant
                ),
            ));
        }
        let want = expected_graphs_with(self.variant, self.image, self.neck_inputs());
        if self.contract_version < 4 && self.neck_inputs() == NeckInputs::ImagesAndGaze {
            return Err(invalid(
                "graphs.neck.inputs",
                format!(
                    "a gaze input needs contract 4 (this manifest says {})",
                    self.contract_version
                ),
            ));
        }
        for ((name, got), (_, want)) in self.graph_list().into_iter().zip(want.list()) {
            if got.file.contains(['/', '\\']) || got.file.starts_with('.') || got.file.is_empty() {
                return Err(invalid(
                    format!("graphs.{name}.file"),
                    format!("{:?} must be a plain file name", got.file),
                ));
            }
            if got.inputs != want.inputs {
                return Err(invalid(
                    format!("graphs.{name}.inputs"),
                    format!("{:?}, expected {:?}", got.inputs, want.inputs),
                ));
            }
            if got.outputs != want.outputs {
                return Err(invalid(
                    format!("graphs.{name}.outputs"),
                    format!("{:?}, expected {:?}", got.outputs, want.outputs),
                ));
            }
        }
        Ok(())
    }

    /// `(name, spec)` of every graph present.
    pub fn graph_list(&self) -> Vec<(&'static str, &GraphSpec)> {
        self.graphs.list()
    }

    pub fn state_dim(&self) -> usize {
        state_dim(self.variant)
    }

    /// What the neck graph takes: the gaze too when its third input is named `gaze` (whether
    /// that input is exactly the contract's is [`Manifest::validate`]'s check).
    pub fn neck_inputs(&self) -> NeckInputs {
        match &self.graphs.neck {
            Some(g) if g.inputs.get(2).is_some_and(|t| t.name == "gaze") => {
                NeckInputs::ImagesAndGaze
            }
            _ => NeckInputs::Images,
        }
    }
}

impl Graphs {
    fn list(&self) -> Vec<(&'static str, &GraphSpec)> {
        let mut v = vec![
            ("gaze_coarse", &self.gaze_coarse),
            ("gaze_fine", &self.gaze_fine),
            ("act", &self.act),
        ];
        if let Some(n) = &self.neck {
            v.push(("neck", n));
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good(variant: Variant) -> Manifest {
        let image = ImageSize {
            width: 320,
            height: 240,
        };
        Manifest {
            contract_version: CONTRACT_VERSION,
            variant,
            image,
            resize: 224,
            crop: 56,
            grid: 16,
            arm_chunk: 50,
            neck_chunk: if variant == Variant::Neck { 10 } else { 0 },
            dt_s: DT_S,
            normalisation_in_graphs: true,
            state: STATE_LAYOUT[..state_dim(variant)]
                .iter()
                .map(|(n, u)| StateEntry {
                    name: (*n).into(),
                    unit: (*u).into(),
                })
                .collect(),
            graphs: expected_graphs(variant, image),
            info: serde_json::Value::Null,
        }
    }

    fn reparse(m: &Manifest) -> Result<Manifest, ManifestError> {
        Manifest::parse(&serde_json::to_string(m).unwrap())
    }

    fn edit(f: impl FnOnce(&mut serde_json::Value)) -> Result<Manifest, ManifestError> {
        let mut v = serde_json::to_value(good(Variant::Neck)).unwrap();
        f(&mut v);
        Manifest::parse(&v.to_string())
    }

    #[test]
    fn both_variants_round_trip() {
        for v in [Variant::Neck, Variant::NoNeck] {
            assert_eq!(reparse(&good(v)).unwrap(), good(v));
        }
    }

    #[test]
    fn version_mismatch_is_reported_first() {
        let e = edit(|v| {
            v["contract_version"] = 5.into();
            v["future_field"] = 1.into();
        });
        assert!(
            matches!(
                e,
                Err(ManifestError::Version {
                    found: 5,
                    supported: 4
                })
            ),
            "{e:?}"
        );
        // A version-2 manifest (crop 224 at any width) is an old one: re-export.
        let e = edit(|v| {
            v["contract_version"] = 2.into();
            v["crop"] = 224.into();
        });
        assert!(
            matches!(
                e,
                Err(ManifestError::Version {
                    found: 2,
                    supported: 4
                })
            ),
            "{e:?}"
        );
        let msg = e.unwrap_err().to_string();
        assert!(
            msg.contains("version 2") && msg.contains("versions 3 to 4"),
            "{msg}"
        );
    }

    fn field(r: Result<Manifest, ManifestError>) -> String {
        match r {
            Err(ManifestError::Invalid { field, .. }) => field,
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    fn with_gaze_neck(version: u32) -> Manifest {
        let mut m = good(Variant::Neck);
        m.contract_version = version;
        m.graphs = expected_graphs_with(Variant::Neck, m.image, NeckInputs::ImagesAndGaze);
        m
    }

    #[test]
    fn a_neck_with_the_gaze_input_needs_contract_4_and_the_exact_tensor() {
        let m = reparse(&with_gaze_neck(4)).unwrap();
        assert_eq!(m.neck_inputs(), NeckInputs::ImagesAndGaze);
        assert_eq!(good(Variant::Neck).neck_inputs(), NeckInputs::Images);
        assert_eq!(good(Variant::NoNeck).neck_inputs(), NeckInputs::Images);
        // Contract 3, the images alone: still read.
        let mut old = good(Variant::Neck);
        old.contract_version = 3;
        assert_eq!(reparse(&old).unwrap().neck_inputs(), NeckInputs::Images);
        // Contract 3 with a gaze input: that is 4's.
        assert_eq!(field(reparse(&with_gaze_neck(3))), "graphs.neck.inputs");
        // The gaze input in another shape or type.
        let mut m = with_gaze_neck(4);
        if let Some(n) = m.graphs.neck.as_mut() {
            n.inputs[2].shape = vec![BATCH_AXIS, 2];
        }
        assert_eq!(field(reparse(&m)), "graphs.neck.inputs");
        let mut m = with_gaze_neck(4);
        if let Some(n) = m.graphs.neck.as_mut() {
            n.inputs[2].dtype = DType::Uint8;
        }
        assert_eq!(field(reparse(&m)), "graphs.neck.inputs");
    }

    #[test]
    fn unknown_fields_and_bad_json_are_parse_errors() {
        assert!(matches!(
            edit(|v| v["extra"] = 1.into()),
            Err(ManifestError::Parse { .. })
        ));
        assert!(matches!(
            edit(|v| v["graphs"]["act"]["extra"] = 1.into()),
            Err(ManifestError::Parse { .. })
        ));
        assert!(matches!(
            Manifest::parse("{"),
            Err(ManifestError::Parse { .. })
        ));
        assert!(matches!(
            edit(|v| v["variant"] = "both".into()),
            Err(ManifestError::Parse { .. })
        ));
    }

    #[test]
    fn contract_violations_name_the_field() {
        assert_eq!(field(edit(|v| v["arm_chunk"] = 100.into())), "arm_chunk");
        assert_eq!(field(edit(|v| v["dt_s"] = 0.01.into())), "dt_s");
        assert_eq!(field(edit(|v| v["image"]["height"] = 40.into())), "image");
        assert_eq!(field(edit(|v| v["resize"] = 56.into())), "resize");
        assert_eq!(
            field(edit(|v| v["normalisation_in_graphs"] = false.into())),
            "normalisation_in_graphs"
        );
        assert_eq!(
            field(edit(|v| v["state"][14]["name"] = "neck_roll".into())),
            "state"
        );
        assert_eq!(
            field(edit(|v| v["variant"] = "no_neck".into())),
            "neck_chunk"
        );
        assert_eq!(
            field(edit(
                |v| v["graphs"]["act"]["inputs"][2]["shape"][1] = 14.into()
            )),
            "graphs.act.inputs"
        );
        assert_eq!(
            field(edit(
                |v| v["graphs"]["gaze_fine"]["file"] = "../x.onnx".into()
            )),
            "graphs.gaze_fine.file"
        );
        // Image size and graph shapes must agree; the width also sets the crop.
        assert_eq!(
            field(edit(|v| v["image"]["height"] = 300.into())),
            "graphs.gaze_coarse.inputs"
        );
        assert_eq!(field(edit(|v| v["image"]["width"] = 640.into())), "crop");
        let mut m = good(Variant::NoNeck);
        m.graphs.neck = good(Variant::Neck).graphs.neck;
        assert_eq!(field(reparse(&m)), "graphs.neck");
    }

    #[test]
    fn the_crop_is_the_image_widths() {
        let msg = |r: Result<Manifest, ManifestError>| match r {
            Err(e @ ManifestError::Invalid { .. }) => e.to_string(),
            other => panic!("expected Invalid, got {other:?}"),
        };
        // The old fixed 224 at 320 wide, with graphs to match: the crop field is refused first.
        let m = msg(edit(|v| {
            v["crop"] = 224.into();
            for g in ["gaze_fine", "act"] {
                v["graphs"][g]["inputs"][0]["shape"] = serde_json::json!([-1, 224, 224, 3]);
            }
        }));
        assert!(
            m.contains("manifest field crop: is 224, but the crop for width 320 is 56"),
            "{m}"
        );
        // The right crop field with graphs of another crop: the graph is refused.
        let m = msg(edit(|v| {
            v["graphs"]["act"]["inputs"][1]["shape"] = serde_json::json!([-1, 78, 78, 3]);
        }));
        assert!(m.contains("graphs.act.inputs"), "{m}");
        // Each image size gets the crop of its width.
        for (w, h, crop) in [(448, 252, 78), (1280, 720, 224), (64, 64, 32)] {
            let mut m = good(Variant::Neck);
            m.image = ImageSize {
                width: w,
                height: h,
            };
            m.crop = crop;
            m.graphs = expected_graphs(Variant::Neck, m.image);
            assert_eq!(reparse(&m).unwrap().crop, crop);
            assert_eq!(
                m.graphs.act.inputs[0].shape,
                [-1, i64::from(crop), i64::from(crop), 3]
            );
        }
        // A crop that does not fit the image: 1280 wide needs 224 rows.
        let m = msg(edit(|v| {
            v["image"] = serde_json::json!({"width": 1280, "height": 200});
            v["crop"] = 224.into();
        }));
        assert!(m.contains("does not fit"), "{m}");
    }

    #[test]
    fn missing_file_is_a_read_error() {
        let e = Manifest::load(Path::new("/nonexistent/kubi-models"));
        assert!(matches!(e, Err(ManifestError::Read { .. })));
    }
}
