//! placeholder: being written
pub mod jpeg;
