//! pymarl's `RNNAgent`: `Q_i = fc2(GRUCell(ReLU(fc1(x_i)), h_i))`, parameters shared by all agents.
//!
//! Parameter names (what `export` reads): `fc1.{weight,bias}`, `rnn.ih.{weight,bias}`,
//! `rnn.hh.{weight,bias}`, `fc2.{weight,bias}`. Linear weights are `[d_in, d_out]` (the transpose
//! of PyTorch); the GRU's `3H` columns are ordered `r, z, n` as in PyTorch's `GRUCell`.

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::{relu, sigmoid, tanh};
use burn::tensor::module::linear;
use burn::tensor::{Device, Tensor};
use rand::Rng;

use crate::aps::IntentionEncoder;
use crate::init;

/// A GRU cell with PyTorch `GRUCell` semantics (reset gate applied after the hidden matmul):
/// `r = σ(x W_ir + h W_hr)`, `z = σ(x W_iz + h W_hz)`, `n = tanh(x W_in + r ⊙ (h W_hn))`,
/// `h' = (1 − z) ⊙ n + z ⊙ h` (biases included in the matmuls).
#[derive(Module, Debug)]
pub struct GruCell {
    /// Input projection `[d_in, 3H]`.
    pub ih: Linear,
    /// Hidden projection `[H, 3H]`.
    pub hh: Linear,
}

impl GruCell {
    /// PyTorch init: every parameter `U(±1/√H)`.
    pub fn new<R: Rng>(d_in: usize, hidden: usize, rng: &mut R, device: &Device) -> Self {
        let bound = 1.0 / (hidden as f32).sqrt();
        Self {
            ih: init::linear_uniform(d_in, 3 * hidden, bound, rng, device),
            hh: init::linear_uniform(hidden, 3 * hidden, bound, rng, device),
        }
    }

    /// One step.
    ///
    /// # Shapes
    /// - `x`: `[R, d_in]`, `h`: `[R, H]` → `[R, H]`
    pub fn forward(&self, x: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        self.forward_from_input_gates(self.ih.forward(x), h)
    }

    /// One step from precomputed input gates `gi = ih(x)` (the reference for
    /// [`gru_sequence`](super::gru_sequence), which runs the same step on plain buffers).
    ///
    /// # Shapes
    /// - `gi`: `[R, 3H]`, `h`: `[R, H]` → `[R, H]`
    pub fn forward_from_input_gates(&self, gi: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        let gi = gi.chunk(3, 1); // 3 × [R, H]
        let gh = self.hh.forward(h.clone()).chunk(3, 1); // 3 × [R, H]
        let [i_r, i_z, i_n]: [Tensor<2>; 3] = gi.try_into().expect("3 chunks");
        let [h_r, h_z, h_n]: [Tensor<2>; 3] = gh.try_into().expect("3 chunks");
        let r = sigmoid(i_r + h_r); // [R, H]
        let z = sigmoid(i_z + h_z); // [R, H]
        let n = tanh(i_n + r * h_n); // [R, H]
                                     // h' = n + z ⊙ (h − n)  ==  (1 − z) ⊙ n + z ⊙ h
        n.clone() + z * (h - n)
    }
}

/// The recurrent agent network, optionally with APS's intention encoder in front:
/// `x' = [x, l]` with `l = f_φ(ReLU(f_ξ(o)))` and `o` the first `obs_dim` entries of `x`.
#[derive(Module, Debug)]
pub struct RnnAgent {
    /// APS's intention encoder (`None` for QMIX / VDN); exported to robots with the rest.
    pub intention: Option<IntentionEncoder>,
    /// Input layer `[d_in (+ d_e), H]`.
    pub fc1: Linear,
    /// Recurrent cell.
    pub rnn: GruCell,
    /// Q head `[H, |A|]`.
    pub fc2: Linear,
    /// GRU hidden size H.
    pub hidden_dim: usize,
    /// Observation length (the prefix of the input that the intention encoder reads).
    pub obs_dim: usize,
}

/// The intention encoder's outputs for one step: `(ō, l)`, each `[R, d_e]`.
pub type Intention = (Tensor<2>, Tensor<2>);

impl RnnAgent {
    /// A freshly initialised agent (PyTorch default inits) on `device`.
    pub fn new<R: Rng>(
        input_dim: usize,
        hidden_dim: usize,
        n_actions: usize,
        rng: &mut R,
        device: &Device,
    ) -> Self {
        Self {
            intention: None,
            fc1: init::linear(input_dim, hidden_dim, rng, device),
            rnn: GruCell::new(hidden_dim, hidden_dim, rng, device),
            fc2: init::linear(hidden_dim, n_actions, rng, device),
            hidden_dim,
            obs_dim: 0,
        }
    }

    /// An APS agent: the intention encoder `obs_dim → embed_dim` feeds `l` into fc1 after the
    /// usual `input_dim` inputs (the runtime's column order `[o, a⁻, id, l]`).
    pub fn with_intention<R: Rng>(
        input_dim: usize,
        obs_dim: usize,
        embed_dim: usize,
        hidden_dim: usize,
        n_actions: usize,
        rng: &mut R,
        device: &Device,
    ) -> Self {
        let intention = IntentionEncoder::new(obs_dim, embed_dim, rng, device);
        Self {
            intention: Some(intention),
            fc1: init::linear(input_dim + embed_dim, hidden_dim, rng, device),
            rnn: GruCell::new(hidden_dim, hidden_dim, rng, device),
            fc2: init::linear(hidden_dim, n_actions, rng, device),
            hidden_dim,
            obs_dim,
        }
    }

    /// Zero hidden state for `rows` agents.
    pub fn init_hidden(&self, rows: usize, device: &Device) -> Tensor<2> {
        Tensor::zeros([rows, self.hidden_dim], device)
    }

    /// Appends the intention `l` to the input when the agent has an intention encoder.
    ///
    /// # Shapes
    /// - `x`: `[R, d_in]` → (`[R, d_in (+ d_e)]`, `Some((ō [R, d_e], l [R, d_e]))`)
    pub fn encode_input(&self, x: Tensor<2>) -> (Tensor<2>, Option<Intention>) {
        match &self.intention {
            None => (x, None),
            Some(encoder) => {
                let obs = x.clone().narrow(1, 0, self.obs_dim); // [R, d_o]
                let (obs_embedding, intention) = encoder.forward(obs); // [R, d_e] each
                let x = Tensor::cat(vec![x, intention.clone()], 1); // [R, d_in + d_e]
                (x, Some((obs_embedding, intention)))
            }
        }
    }

    /// `fc1` of [`encode_input`](Self::encode_input)'s output, without building the
    /// concatenation: `x W_x + l W_l + b` with `W_x`, `W_l` the rows of `fc1`'s weight for the
    /// input and for `l`. Equal to `fc1.forward(encode_input(x).0)` up to rounding; the learner's
    /// batched unrolls use it because autodiff then computes no gradient for the input's
    /// columns (only `l` needs one) and copies no `[R, d_in + d_e]` matrix.
    ///
    /// # Shapes
    /// - `x`: `[R, d_in]` → (`[R, H]` before the ReLU, `Some(([R, d_e], [R, d_e]))` with APS)
    pub fn fc1_of_input(&self, x: Tensor<2>) -> (Tensor<2>, Option<Intention>) {
        let Some(encoder) = &self.intention else {
            return (self.fc1.forward(x), None);
        };
        let d_in = x.dims()[1];
        let obs = x.clone().narrow(1, 0, self.obs_dim); // [R, d_o]
        let (obs_embedding, intention) = encoder.forward(obs); // [R, d_e] each
        let w = self.fc1.weight.val(); // [d_in + d_e, H]
        let d_e = w.dims()[0] - d_in;
        let w_x = w.clone().narrow(0, 0, d_in); // [d_in, H]
        let w_l = w.narrow(0, d_in, d_e); // [d_e, H]
        let bias = self.fc1.bias.as_ref().map(|b| b.val()); // [H]
        let y = linear(x, w_x, bias) + intention.clone().matmul(w_l); // [R, H]
        (y, Some((obs_embedding, intention)))
    }

    /// The recurrent part of one step: the new hidden state.
    ///
    /// # Shapes
    /// - `x`: `[R, d_in]`, `h`: `[R, H]` → `[R, H]`
    pub fn step_hidden(&self, x: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        self.step_hidden_with_intention(x, h).0
    }

    /// [`step_hidden`](Self::step_hidden), also returning the intention encoder's `(ō, l)`.
    ///
    /// # Shapes
    /// - `x`: `[R, d_in]`, `h`: `[R, H]` → (`[R, H]`, `Some(([R, d_e], [R, d_e]))`)
    pub fn step_hidden_with_intention(
        &self,
        x: Tensor<2>,
        h: Tensor<2>,
    ) -> (Tensor<2>, Option<Intention>) {
        let (x, intention) = self.encode_input(x); // [R, d_in (+ d_e)]
        let y = relu(self.fc1.forward(x)); // [R, H]
        (self.rnn.forward(y, h), intention) // [R, H]
    }

    /// The Q head, applied to hidden states of any leading shape.
    ///
    /// # Shapes
    /// - `h`: `[.., H]` → `[.., |A|]`
    pub fn q_values<const D: usize>(&self, h: Tensor<D>) -> Tensor<D> {
        self.fc2.forward(h)
    }

    /// One full step: `(Q, h')`.
    ///
    /// # Shapes
    /// - `x`: `[R, d_in]`, `h`: `[R, H]` → (`[R, |A|]`, `[R, H]`)
    pub fn forward(&self, x: Tensor<2>, h: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let h = self.step_hidden(x, h);
        (self.q_values(h.clone()), h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;
    use crate::host_values::HostValues;
    use burn::tensor::TensorData;

    #[test]
    fn gru_cell_matches_scalar_reference() {
        let device = Device::flex();
        let cell = GruCell::new(3, 2, &mut rng_for(0, 0), &device);
        let x = [0.3f32, -1.2, 0.7];
        let h = [0.5f32, -0.25];
        let out = (cell.forward(
            Tensor::from_data(TensorData::new(x.to_vec(), [1, 3]), &device),
            Tensor::from_data(TensorData::new(h.to_vec(), [1, 2]), &device),
        ))
        .host_values();
        let wi = cell.ih.weight.val().host_values(); // [3, 6]
        let bi = cell.ih.bias.as_ref().unwrap().val().host_values();
        let wh = cell.hh.weight.val().host_values(); // [2, 6]
        let bh = cell.hh.bias.as_ref().unwrap().val().host_values();
        let gi: Vec<f32> = (0..6)
            .map(|j| bi[j] + (0..3).map(|k| x[k] * wi[k * 6 + j]).sum::<f32>())
            .collect();
        let gh: Vec<f32> = (0..6)
            .map(|j| bh[j] + (0..2).map(|k| h[k] * wh[k * 6 + j]).sum::<f32>())
            .collect();
        let sig = |v: f32| 1.0 / (1.0 + (-v).exp());
        for j in 0..2 {
            let r = sig(gi[j] + gh[j]);
            let z = sig(gi[2 + j] + gh[2 + j]);
            let n = (gi[4 + j] + r * gh[4 + j]).tanh();
            let expect = (1.0 - z) * n + z * h[j];
            assert!((out[j] - expect).abs() < 1e-5, "{} vs {expect}", out[j]);
        }
    }

    #[test]
    fn fc1_of_input_equals_fc1_of_the_concatenated_input() {
        use burn::tensor::Distribution;
        let device = Device::flex();
        let (d_in, d_o, d_e, h) = (11, 7, 5, 6);
        let x = Tensor::<2>::random([9, d_in], Distribution::Uniform(-1.0, 1.0), &device);
        for agent in [
            RnnAgent::new(d_in, h, 4, &mut rng_for(3, 0), &device),
            RnnAgent::with_intention(d_in, d_o, d_e, h, 4, &mut rng_for(3, 0), &device),
        ] {
            let (split, split_int) = agent.fc1_of_input(x.clone());
            let (cat, cat_int) = agent.encode_input(x.clone());
            let reference = agent.fc1.forward(cat);
            assert_eq!(split.dims(), [9, h]);
            let worst = split
                .host_values()
                .iter()
                .zip(reference.host_values())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-6, "differs by {worst}");
            assert_eq!(split_int.is_some(), agent.intention.is_some());
            if let (Some((o1, l1)), Some((o2, l2))) = (split_int, cat_int) {
                assert_eq!(o1.host_values(), o2.host_values());
                assert_eq!(l1.host_values(), l2.host_values());
            }
        }
    }

    #[test]
    fn init_is_a_function_of_the_seed() {
        let device = Device::flex();
        let a = RnnAgent::new(5, 8, 4, &mut rng_for(3, 0), &device);
        let b = RnnAgent::new(5, 8, 4, &mut rng_for(3, 0), &device);
        assert_eq!(
            a.fc1.weight.val().host_values(),
            b.fc1.weight.val().host_values()
        );
        assert_eq!(
            a.rnn.hh.weight.val().host_values(),
            b.rnn.hh.weight.val().host_values()
        );
        let x = Tensor::<2>::ones([2, 5], &device);
        let (q, h) = a.forward(x, a.init_hidden(2, &device));
        assert_eq!(q.dims(), [2, 4]);
        assert_eq!(h.dims(), [2, 8]);
    }
}
