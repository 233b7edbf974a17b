//! Structural checks shared by the message types.

/// Why a message is not acceptable as data (independent of hardware limits). (Not `Clone` or
/// `PartialEq`: a JPEG error it carries as a source is neither.)
#[derive(Debug, thiserror::Error)]
pub enum ValidationError {
    #[error("{field} is not finite ({value})")]
    NonFinite { field: &'static str, value: f64 },
    #[error("{field} = {value} is outside [{min}, {max}]")]
    OutOfRange {
        field: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("{field} has length {len}, allowed {min}..={max}")]
    BadLength {
        field: &'static str,
        len: usize,
        min: usize,
        max: usize,
    },
    #[error("{0}")]
    Inconsistent(String),
    #[error("{field} is not a readable JPEG: {source}")]
    Jpeg {
        field: &'static str,
        #[source]
        source: crate::jpeg::JpegError,
    },
}

/// Check that every value is finite.
pub fn finite(field: &'static str, values: &[f64]) -> Result<(), ValidationError> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(&value) => Err(ValidationError::NonFinite { field, value }),
        None => Ok(()),
    }
}

/// Check that every value is finite (f32 flavour).
pub fn finite32(field: &'static str, values: &[f32]) -> Result<(), ValidationError> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(&value) => Err(ValidationError::NonFinite {
            field,
            value: f64::from(value),
        }),
        None => Ok(()),
    }
}

/// Check a finite value lies in `[min, max]`.
pub fn in_range(
    field: &'static str,
    value: f64,
    min: f64,
    max: f64,
) -> Result<(), ValidationError> {
    finite(field, &[value])?;
    if value < min || value > max {
        return Err(ValidationError::OutOfRange {
            field,
            value,
            min,
            max,
        });
    }
    Ok(())
}

/// Check a length lies in `min..=max`.
pub fn length(
    field: &'static str,
    len: usize,
    min: usize,
    max: usize,
) -> Result<(), ValidationError> {
    if len < min || len > max {
        return Err(ValidationError::BadLength {
            field,
            len,
            min,
            max,
        });
    }
    Ok(())
}
