//! From a trained checkpoint to a deployable policy.
//!
//! The exporter keeps only the execution path (f_ξ, f_φ, fc1, the GRU cell, fc2), drops the
//! training-only parts (teacher attention, identity encoder, mixer, target networks) and writes
//! the runtime's `weights.bin` (through the runtime crate's own writer) or ONNX.
//!
//! - [`checkpoint`]: a run directory's checkpoint → [`DeployModel`] (f_ξ, f_φ, fc1, GRU, fc2).
//! - [`onnx`]: the ONNX graph (GRU op with `linear_before_reset = 1`).
//! - [`record`]: `verify` (replay a decision recording through the runtime, f32 or int8).
//! - [`quantize_int8`]: the int8 weights file through the runtime's quantiser.
//! - [`error`]: the error type, [`ExportError`].

pub mod checkpoint;
pub mod error;
pub mod onnx;
pub mod record;

pub use error::ExportError;

/// The runtime's int8 file of `model` (`export --quantize int8`), through the runtime's own
/// quantiser.
///
/// # Errors
/// [`ExportError::Quantize`] when the runtime refuses the model (e.g. a layer too wide for the
/// integer path), [`ExportError::Deploy`] when the f32 file cannot be written.
pub fn quantize_int8(
    model: &DeployModel,
    options: &runtime::format::QuantizeOptions,
) -> Result<Vec<u8>, ExportError> {
    let f32_file = model.to_weights_bin()?;
    runtime::format::quantize_int8_file(&f32_file, options).map_err(ExportError::Quantize)
}
pub use trainer::deploy::DeployModel;
pub use trainer::recording::RecordLine;

#[cfg(test)]
pub(crate) mod tests {
    use runtime::format::{InputFeatures, ModelSpec, NumericKind};

    /// A small model spec for unit tests.
    pub(crate) fn spec(intention_encoder: bool) -> ModelSpec {
        ModelSpec {
            numeric_kind: NumericKind::F32,
            obs_dim: 7,
            n_actions: 5,
            n_agents: 3,
            d_h: 8,
            d_e: 6,
            features: InputFeatures {
                last_action: true,
                agent_id: true,
                intention_encoder,
            },
        }
    }
}
