//! The QMIX mixer (Rashid et al. 2018; pymarl2 `qmix.py` with `hypernet_layers = 2`):
//!
//! ```text
//! w1 = |hyper_w1(s)|  [n, E]     b1 = hyper_b1(s)  [E]
//! hidden = ELU(q · w1 + b1)      [E]
//! wf = |hyper_wf(s)|  [E, 1]     v = V(s)          [1]
//! Q_tot = hidden · wf + v
//! ```
//! Non-negative mixing weights make `∂Q_tot/∂Q_i ≥ 0` (monotonicity) for every state.

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::{elu, relu};
use burn::tensor::{Device, Tensor};
use rand::Rng;

use crate::init;

/// The hypernetwork mixer.
#[derive(Module, Debug)]
pub struct QMixer {
    /// `[S, hypernet]`
    pub hyper_w1_0: Linear,
    /// `[hypernet, n·E]`
    pub hyper_w1_1: Linear,
    /// `[S, E]`
    pub hyper_b1: Linear,
    /// `[S, hypernet]`
    pub hyper_wf_0: Linear,
    /// `[hypernet, E]`
    pub hyper_wf_1: Linear,
    /// `[S, E]`
    pub v_0: Linear,
    /// `[E, 1]`
    pub v_1: Linear,
    /// Agents n.
    pub n_agents: usize,
    /// Mixing embedding size E.
    pub embed_dim: usize,
}

impl QMixer {
    /// A freshly initialised mixer.
    pub fn new<R: Rng>(
        n_agents: usize,
        state_dim: usize,
        embed_dim: usize,
        hypernet_embed: usize,
        rng: &mut R,
        device: &Device,
    ) -> Self {
        Self {
            hyper_w1_0: init::linear(state_dim, hypernet_embed, rng, device),
            hyper_w1_1: init::linear(hypernet_embed, n_agents * embed_dim, rng, device),
            hyper_b1: init::linear(state_dim, embed_dim, rng, device),
            hyper_wf_0: init::linear(state_dim, hypernet_embed, rng, device),
            hyper_wf_1: init::linear(hypernet_embed, embed_dim, rng, device),
            v_0: init::linear(state_dim, embed_dim, rng, device),
            v_1: init::linear(embed_dim, 1, rng, device),
            n_agents,
            embed_dim,
        }
    }

    /// # Shapes
    /// - `agent_qs`: `[R, n]`, `states`: `[R, S]` → `[R]`
    pub fn forward(&self, agent_qs: Tensor<2>, states: Tensor<2>) -> Tensor<1> {
        let [rows, n] = agent_qs.dims();
        let e = self.embed_dim;
        let w1 = self
            .hyper_w1_1
            .forward(relu(self.hyper_w1_0.forward(states.clone())))
            .abs()
            .reshape([rows, n, e]); // [R, n, E]
        let b1 = self.hyper_b1.forward(states.clone()).reshape([rows, 1, e]); // [R, 1, E]
        let q = agent_qs.reshape([rows, 1, n]); // [R, 1, n]
        let hidden = elu(q.matmul(w1) + b1, 1.0); // [R, 1, E]
        let wf = self
            .hyper_wf_1
            .forward(relu(self.hyper_wf_0.forward(states.clone())))
            .abs()
            .reshape([rows, e, 1]); // [R, E, 1]
        let v = self.v_1.forward(relu(self.v_0.forward(states))); // [R, 1]
        let y = hidden.matmul(wf).reshape([rows, 1]) + v; // [R, 1]
        y.reshape([rows])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;
    use crate::host_values::HostValues;
    use burn::tensor::{Distribution, TensorData};

    #[test]
    fn monotonic_in_every_agent_q() {
        let device = Device::flex().autodiff();
        let mut rng = rng_for(11, 0);
        let mixer = QMixer::new(4, 6, 8, 16, &mut rng, &device);
        let rows = 64;
        let qs: Vec<f32> = (0..rows * 4)
            .map(|_| rng.random_range(-20.0..20.0))
            .collect();
        let st: Vec<f32> = (0..rows * 6).map(|_| rng.random_range(-3.0..3.0)).collect();
        let qs = Tensor::<2>::from_data(TensorData::new(qs, [rows, 4]), &device).require_grad();
        let states = Tensor::<2>::from_data(TensorData::new(st, [rows, 6]), &device);
        let q_tot = mixer.forward(qs.clone(), states);
        assert_eq!(q_tot.dims(), [rows]);
        let grads = q_tot.sum().backward();
        let dq = qs.grad(&grads).unwrap().host_values();
        assert!(dq.iter().all(|&g| g >= 0.0), "negative ∂Q_tot/∂Q_i: {dq:?}");
        assert!(dq.iter().any(|&g| g > 0.0));
    }

    #[test]
    fn increasing_one_q_never_decreases_q_tot() {
        let device = Device::flex();
        let mixer = QMixer::new(3, 5, 8, 16, &mut rng_for(12, 0), &device);
        let states = Tensor::<2>::random([32, 5], Distribution::Uniform(-2.0, 2.0), &device);
        let base = Tensor::<2>::random([32, 3], Distribution::Uniform(-5.0, 5.0), &device);
        let bumped = base.clone() + Tensor::<2>::ones([32, 3], &device);
        let lo = mixer.forward(base, states.clone()).host_values();
        let hi = mixer.forward(bumped, states).host_values();
        assert!(lo.iter().zip(&hi).all(|(l, h)| h >= l));
    }

    #[test]
    fn vdn_is_the_sum() {
        let device = Device::flex();
        let qs = Tensor::<2>::from_data(
            TensorData::new(vec![1.0f32, 2.0, 3.0, -1.0], [2, 2]),
            &device,
        );
        let out = crate::mixers::vdn::forward(qs).host_values();
        assert_eq!(out, vec![3.0, 2.0]);
    }
}
