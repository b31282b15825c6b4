//! The identity encoder `f_ψ` (training only): each agent's row of the intention matrix e →
//! an identity embedding `c_i`, used by the contrastive (tendency differentiation) loss.
//!
//! `c = Linear(d_e→d_e)(ReLU(Linear(n→d_e)(e_i·)))`. Parameter names: `layer_1`, `layer_2`.

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use rand::Rng;

use crate::init;

/// `f_ψ`: Linear(n → d_e), ReLU, Linear(d_e → d_e).
#[derive(Module, Debug)]
pub struct IdentityEncoder {
    /// `[n, d_e]`.
    pub layer_1: Linear,
    /// `[d_e, d_e]`.
    pub layer_2: Linear,
}

impl IdentityEncoder {
    /// A freshly initialised encoder (PyTorch default `Linear` init, drawn from `rng`).
    pub fn new<R: Rng>(n_agents: usize, embed_dim: usize, rng: &mut R, device: &Device) -> Self {
        Self {
            layer_1: init::linear(n_agents, embed_dim, rng, device),
            layer_2: init::linear(embed_dim, embed_dim, rng, device),
        }
    }

    /// Identity embeddings of the rows of `e`.
    ///
    /// # Shapes
    /// - `e`: `[B, n, m]` (rows of e, m = n or n − 1 with `contra_partners_only`) → `c`: `[B, n, d_e]`
    pub fn forward(&self, e: Tensor<3>) -> Tensor<3> {
        let [b, n, m] = e.dims();
        let y = relu(self.layer_1.forward(e.reshape([b * n, m]))); // [B·n, d_e]
        let c = self.layer_2.forward(y); // [B·n, d_e]
        let d_e = c.dims()[1];
        c.reshape([b, n, d_e]) // [B, n, d_e]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;

    #[test]
    fn shape() {
        let device = Device::flex();
        let enc = IdentityEncoder::new(4, 6, &mut rng_for(2, 0), &device);
        let e = Tensor::<3>::ones([3, 4, 4], &device) / 3.0;
        assert_eq!(enc.forward(e).dims(), [3, 4, 6]);
    }
}
