//! [`DeployModel`]: the execution-path tensors of one trained policy in the runtime's layout,
//! the common currency between checkpoints, `weights.bin` and ONNX.

use runtime::format::{self, F32Weights, LinearF32, ModelSpec, TensorId};

use crate::error::ExportError;

/// The kept part of a trained policy: f_ξ and f_φ (if present), fc1, the GRU cell and fc2, as
/// row-major `[out][in]` f32 tensors (PyTorch's layout, the runtime's layout).
#[derive(Debug, Clone, PartialEq)]
pub struct DeployModel {
    /// Dimensions and input features.
    pub spec: ModelSpec,
    /// Every tensor of `spec.tensor_table()`, by id.
    pub tensors: Vec<(TensorId, Vec<f32>)>,
}

impl DeployModel {
    /// The tensor with this id (empty if the model does not have it).
    pub fn tensor(&self, id: TensorId) -> &[f32] {
        self.tensors
            .iter()
            .find(|(t, _)| *t == id)
            .map(|(_, v)| v.as_slice())
            .unwrap_or(&[])
    }

    /// Number of parameters kept.
    pub fn parameter_count(&self) -> usize {
        self.tensors.iter().map(|(_, v)| v.len()).sum()
    }

    fn linear(&self, weight: TensorId, bias: TensorId) -> LinearF32<'_> {
        LinearF32 {
            weight: self.tensor(weight),
            bias: self.tensor(bias),
        }
    }

    /// Encodes the model in the runtime's `weights.bin` format (through the runtime's own
    /// writer, which checks every length and that all weights are finite).
    pub fn to_weights_bin(&self) -> Result<Vec<u8>, ExportError> {
        let encoder = self.spec.features.intention_encoder;
        let weights = F32Weights {
            input_encoder: encoder
                .then(|| self.linear(TensorId::InputEncoderWeight, TensorId::InputEncoderBias)),
            intention: encoder
                .then(|| self.linear(TensorId::IntentionWeight, TensorId::IntentionBias)),
            fc1: self.linear(TensorId::Fc1Weight, TensorId::Fc1Bias),
            gru_ih: self.linear(TensorId::GruWeightIh, TensorId::GruBiasIh),
            gru_hh: self.linear(TensorId::GruWeightHh, TensorId::GruBiasHh),
            fc2: self.linear(TensorId::Fc2Weight, TensorId::Fc2Bias),
        };
        Ok(format::write_f32(&self.spec, &weights)?)
    }

    /// Decodes a `weights.bin` (validated by the runtime's parser).
    pub fn from_weights_bin(bytes: &[u8]) -> Result<Self, ExportError> {
        let parsed = format::parse(bytes)?;
        let tensors = parsed
            .spec
            .tensor_table()
            .iter()
            .map(|&(id, _)| {
                let raw = parsed.tensors[id as usize];
                let values = raw
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect();
                (id, values)
            })
            .collect();
        Ok(Self {
            spec: parsed.spec,
            tensors,
        })
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use runtime::format::{InputFeatures, NumericKind};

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

    #[test]
    fn weights_bin_round_trips() {
        for encoder in [false, true] {
            let s = spec(encoder);
            let model = DeployModel {
                spec: s,
                tensors: runtime::testing::random_tensors(&s, 3),
            };
            let bytes = model.to_weights_bin().unwrap();
            let back = DeployModel::from_weights_bin(&bytes).unwrap();
            assert_eq!(back, model);
        }
    }

    #[test]
    fn a_wrong_length_is_an_error() {
        let s = spec(true);
        let mut tensors = runtime::testing::random_tensors(&s, 3);
        tensors[0].1.pop();
        let err = DeployModel { spec: s, tensors }
            .to_weights_bin()
            .unwrap_err();
        assert!(err.to_string().contains("elements"), "{err}");
    }
}
