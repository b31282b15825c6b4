//! The intention encoder `f_φ ∘ ReLU ∘ f_ξ`: the APS part that runs on the robot.
//!
//! `ō_i = f_ξ(o_i)` (input encoder) and `l_i = f_φ(ReLU(ō_i))` (intention). `l_i` is appended to
//! the agent input; `ō` is also the teacher's value input (`V = ō W_v`), so `f_ξ` is shared by
//! student and teacher.
//!
//! Parameter names (what `export` reads): `input_encoder.{weight,bias}` `[d_o, d_e]`,
//! `intention.{weight,bias}` `[d_e, d_e]` (burn layout `[d_in, d_out]`, the transpose of PyTorch).

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use rand::Rng;

use crate::init;

/// Student-side encoder: observation → (observation embedding, intention).
#[derive(Module, Debug)]
pub struct IntentionEncoder {
    /// `f_ξ`: `[d_o, d_e]`.
    pub input_encoder: Linear,
    /// `f_φ`: `[d_e, d_e]`.
    pub intention: Linear,
}

impl IntentionEncoder {
    /// A freshly initialised encoder (PyTorch default `Linear` init, drawn from `rng`).
    pub fn new<R: Rng>(obs_dim: usize, embed_dim: usize, rng: &mut R, device: &Device) -> Self {
        Self {
            input_encoder: init::linear(obs_dim, embed_dim, rng, device),
            intention: init::linear(embed_dim, embed_dim, rng, device),
        }
    }

    /// Embedding size d_e.
    pub fn embed_dim(&self) -> usize {
        self.intention.weight.dims()[1]
    }

    /// `(ō, l)` for any leading shape (`[R, d_o]` per step, or `[B, n, d_o]`).
    ///
    /// # Shapes
    /// - `obs`: `[.., d_o]` → (`ō`: `[.., d_e]`, `l`: `[.., d_e]`)
    pub fn forward<const D: usize>(&self, obs: Tensor<D>) -> (Tensor<D>, Tensor<D>) {
        let obs_embedding = self.input_encoder.forward(obs); // [.., d_e]
        let intention = self.intention.forward(relu(obs_embedding.clone())); // [.., d_e]
        (obs_embedding, intention)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;
    use crate::host_values::HostValues;
    use burn::tensor::Distribution;

    #[test]
    fn shapes_and_seeded_init() {
        let device = Device::flex();
        let a = IntentionEncoder::new(7, 5, &mut rng_for(1, 0), &device);
        let b = IntentionEncoder::new(7, 5, &mut rng_for(1, 0), &device);
        let obs = Tensor::<2>::random([6, 7], Distribution::Uniform(-1.0, 1.0), &device);
        let (oa, la) = a.forward(obs.clone());
        let (ob, lb) = b.forward(obs.clone());
        assert_eq!(oa.dims(), [6, 5]);
        assert_eq!(la.dims(), [6, 5]);
        assert_eq!(a.embed_dim(), 5);
        let v = |t: Tensor<2>| t.host_values();
        assert_eq!(v(oa), v(ob));
        assert_eq!(v(la.clone()), v(lb));
        // Rank-3 input gives the same rows.
        let (_, l3) = a.forward(obs.reshape([2, 3, 7]));
        assert_eq!(v(l3.reshape([6, 5])), v(la));
    }
}
