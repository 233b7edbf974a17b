//! The crate's error type: every failure of loading or inference, typed (no panics on data).

use std::path::PathBuf;
use std::sync::Arc;

use crate::manifest::ManifestError;
use crate::runtime::LibraryError;

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    /// The ONNX Runtime library could not be opened. The reason is shared (`Arc`): the
    /// process opens the library once and reports the same failure to every later caller.
    #[error(
        "ONNX Runtime library {path}: {reason} (run `cargo xtask setup`; ORT_DYLIB_PATH names it)"
    )]
    RuntimeLibrary {
        path: PathBuf,
        #[source]
        reason: Arc<LibraryError>,
    },
    #[error("ONNX Runtime: {what}: {source}")]
    Runtime {
        what: String,
        #[source]
        source: ort::Error,
    },
    #[error("graph {graph}: {reason}")]
    Graph { graph: &'static str, reason: String },
    #[error("{eye} image is {got:?} (w, h), the models take {expected:?}")]
    ImageSize {
        eye: &'static str,
        expected: (u32, u32),
        got: (u32, u32),
    },
    #[error("image buffer of {width}×{height} RGB8 must be {expected} bytes, got {got}")]
    ImageBuffer {
        width: u32,
        height: u32,
        expected: usize,
        got: usize,
    },
    #[error("state entry {index} ({name}) is not finite: {value}")]
    NonFiniteState {
        index: usize,
        name: String,
        value: f32,
    },
    #[error("this policy {0}")]
    NeckMismatch(&'static str),
    #[error("graph {graph} produced a non-finite output")]
    NonFiniteOutput { graph: &'static str },
}

impl ModelError {
    pub(crate) fn runtime(what: impl Into<String>) -> impl FnOnce(ort::Error) -> ModelError {
        let what = what.into();
        move |source| ModelError::Runtime { what, source }
    }
}
