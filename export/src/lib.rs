//! From a trained checkpoint to a deployable policy.
//!
//! The exporter keeps only the execution path (f_ξ, f_φ, fc1, the GRU cell, fc2), drops the
//! training-only parts (teacher attention, identity encoder, mixer, target networks) and writes
//! the runtime's `weights.bin` (through the runtime crate's own writer) or ONNX.
//!
//! - [`model`]: [`DeployModel`], the kept tensors in the runtime's layout.
//! - [`onnx`]: the ONNX graph (GRU op with `linear_before_reset = 1`).
//! - [`record`]: decision recordings and `verify` (replay through the runtime).
//! - [`error`]: the error type, [`ExportError`].

pub mod error;
pub mod model;
pub mod onnx;
pub mod record;

pub use error::ExportError;
pub use model::DeployModel;
