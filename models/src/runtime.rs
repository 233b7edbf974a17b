//! The process's one ONNX Runtime environment, from the shared library `cargo xtask setup`
//! extracts (`ORT_DYLIB_PATH`, set for every cargo command by `.cargo/config.toml`).
//!
//! ort is built with `load-dynamic`: nothing links at build time, and the library is opened
//! here with `ort::init_from`, which reports a missing or wrong library as an error (ort's
//! implicit loading would panic instead).

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use ort::environment::Environment;

use crate::error::ModelError;

/// The variable naming the library (`libonnxruntime.so.1.31.1`).
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";

/// Why the library could not be opened (the reason of [`ModelError::RuntimeLibrary`]).
#[derive(Debug, thiserror::Error)]
pub enum LibraryError {
    #[error("not set")]
    NotSet,
    #[error("no such file")]
    NoSuchFile,
    #[error("{0}")]
    Load(#[source] ort::LoadDynamicError),
    #[error("creating the environment: {0}")]
    Environment(#[source] ort::Error),
}

static ENV: OnceLock<Result<Environment, (PathBuf, Arc<LibraryError>)>> = OnceLock::new();

/// The library path: `explicit`, else `$ORT_DYLIB_PATH`.
pub fn library_path(explicit: Option<&Path>) -> Result<PathBuf, ModelError> {
    match explicit {
        Some(p) => Ok(p.to_path_buf()),
        None => std::env::var_os(ORT_DYLIB_ENV)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
            .ok_or_else(|| ModelError::RuntimeLibrary {
                path: PathBuf::from(format!("${ORT_DYLIB_ENV}")),
                reason: Arc::new(LibraryError::NotSet),
            }),
    }
}

/// The environment, created on first use. The library can be chosen only once per process:
/// later calls return the first result whatever they pass.
pub fn environment(explicit: Option<&Path>) -> Result<&'static Environment, ModelError> {
    let path = match ENV.get() {
        Some(_) => PathBuf::new(),
        None => library_path(explicit)?,
    };
    let result = ENV.get_or_init(|| {
        let failed = |e: LibraryError| (path.clone(), Arc::new(e));
        if !path.is_file() {
            return Err(failed(LibraryError::NoSuchFile));
        }
        let builder = ort::init_from(&path).map_err(|e| failed(LibraryError::Load(e)))?;
        builder
            .with_name("kubi-models")
            .build()
            .map_err(|e| failed(LibraryError::Environment(e)))
    });
    result
        .as_ref()
        .map_err(|(path, reason)| ModelError::RuntimeLibrary {
            path: path.clone(),
            reason: reason.clone(),
        })
}
