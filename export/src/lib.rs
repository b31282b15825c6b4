//! From a trained checkpoint to a deployable policy.
//!
//! The exporter keeps only the execution path (f_ξ, f_φ, fc1, the GRU cell, fc2), drops the
//! training-only parts (teacher attention, identity encoder, mixer, target networks) and writes
//! the runtime's `weights.bin` (through the runtime crate's own writer) or ONNX.
//!
//! - [`checkpoint`]: a run directory's checkpoint → [`DeployModel`] (f_ξ, f_φ, fc1, GRU, fc2).
//! - [`onnx`]: the ONNX graph (GRU op with `linear_before_reset = 1`).
//! - [`record`]: decision recordings and `verify` (replay through the runtime).
//! - [`error`]: the error type, [`ExportError`].

pub mod checkpoint;
pub mod error;
pub mod onnx;
pub mod record;

pub use error::ExportError;
pub use trainer::deploy::{DeployModel, RecordLine};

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
