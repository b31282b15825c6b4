//! The teacher (training only): attention over the agents of one environment at one step.
//!
//! ```text
//! h̄ = f_ζ(sg(h))            [B, n, d_e]   sg = detach (`teacher_detach_hidden`, default on)
//! Q = h̄ W_q, K = h̄ W_k      [B, n, d_e]
//! V = ō W_v                  [B, n, d_e]   ō = f_ξ(o), the student's input encoder output
//! e = softmax_row(mask_diag(Q Kᵀ / √d_e))   [B, n, n]   e_ii = 0, rows sum to 1
//! z = e V                    [B, n, d_e]
//! ```
//!
//! Masking uses large finite negatives, never `−∞`: the diagonal gets [`DIAG_FILL`] and, with
//! `teacher_mask_dead`, dead agents' keys get the (less negative) [`DEAD_FILL`]. A row whose
//! other agents are all dead therefore spreads uniformly over them and still has `e_ii = 0`,
//! never NaN. Needs n ≥ 2 (with one agent a row has no off-diagonal entry).
//!
//! Parameter names: `hidden_encoder.{weight,bias}` `[d_h, d_e]`, `w_q`, `w_k`, `w_v` `[d_e, d_e]`
//! (applied as `x W`, no bias).

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::activation::softmax;
use burn::tensor::{Bool, Device, Tensor, TensorData};
use rand::Rng;

use crate::init;

/// Score given to the diagonal before the softmax (`exp` of it is exactly 0 in f32).
pub const DIAG_FILL: f32 = -1.0e30;
/// Score given to dead agents' keys; above [`DIAG_FILL`] so an all-dead row stays finite.
pub const DEAD_FILL: f32 = -1.0e9;

/// Query/key/value attention over agents, queries and keys from the GRU hidden states.
#[derive(Module, Debug)]
pub struct Teacher {
    /// `f_ζ`: `[d_h, d_e]`.
    pub hidden_encoder: Linear,
    /// `[d_e, d_e]`.
    pub w_q: Param<Tensor<2>>,
    /// `[d_e, d_e]`.
    pub w_k: Param<Tensor<2>>,
    /// `[d_e, d_e]`.
    pub w_v: Param<Tensor<2>>,
    /// Detach the hidden state inside [`Teacher::forward`] (`teacher_detach_hidden`).
    pub detach_hidden: bool,
}

/// A `[rows, cols]` parameter with every entry from `U(±1/√rows)` (a bias-free `Linear`).
fn matrix<R: Rng>(rows: usize, cols: usize, rng: &mut R, device: &Device) -> Param<Tensor<2>> {
    let bound = 1.0 / (rows as f32).sqrt();
    let w: Vec<f32> = (0..rows * cols)
        .map(|_| rng.random_range(-bound..=bound))
        .collect();
    Param::from_tensor(Tensor::from_data(TensorData::new(w, [rows, cols]), device))
}

impl Teacher {
    /// A freshly initialised teacher: `f_ζ` with PyTorch's `Linear` init, `W_{q,k,v}` from
    /// `U(±1/√d_e)`, all drawn from `rng`.
    pub fn new<R: Rng>(
        hidden_dim: usize,
        embed_dim: usize,
        detach_hidden: bool,
        rng: &mut R,
        device: &Device,
    ) -> Self {
        Self {
            hidden_encoder: init::linear(hidden_dim, embed_dim, rng, device),
            w_q: matrix(embed_dim, embed_dim, rng, device),
            w_k: matrix(embed_dim, embed_dim, rng, device),
            w_v: matrix(embed_dim, embed_dim, rng, device),
            detach_hidden,
        }
    }

    /// Embedding size d_e.
    pub fn embed_dim(&self) -> usize {
        self.w_q.dims()[1]
    }

    /// The intention matrix `e` and the coordination embedding `z` of one step.
    ///
    /// `dead`: true for agents whose keys are masked (see [`dead_agents`]); `None` masks only
    /// the diagonal (the paper).
    ///
    /// # Shapes
    /// - `hidden`: `[B, n, d_h]` (the GRU output h^t of this step)
    /// - `obs_embedding`: `[B, n, d_e]` (ō = f_ξ(o^t) from [`super::IntentionEncoder`])
    /// - `dead`: `[B, n]`
    /// - → (`e`: `[B, n, n]`, `z`: `[B, n, d_e]`)
    pub fn forward(
        &self,
        hidden: Tensor<3>,
        obs_embedding: Tensor<3>,
        dead: Option<Tensor<2, Bool>>,
    ) -> (Tensor<3>, Tensor<3>) {
        let [b, n, _] = hidden.dims();
        let d_e = self.embed_dim();
        let device = hidden.device();
        let hidden = if self.detach_hidden {
            hidden.detach()
        } else {
            hidden
        };
        let d_h = hidden.dims()[2];
        // Projections as 2-D matmuls over all B·n rows (one big matmul, not B small ones).
        let h_bar = self.hidden_encoder.forward(hidden.reshape([b * n, d_h])); // [B·n, d_e]
        let q = h_bar.clone().matmul(self.w_q.val()).reshape([b, n, d_e]); // [B, n, d_e]
        let k = h_bar.matmul(self.w_k.val()).reshape([b, n, d_e]); // [B, n, d_e]
        let v = obs_embedding
            .reshape([b * n, d_e])
            .matmul(self.w_v.val())
            .reshape([b, n, d_e]); // [B, n, d_e]
        let mut scores = q.matmul(k.swap_dims(1, 2)) / (d_e as f32).sqrt(); // [B, n, n]
        if let Some(dead) = dead {
            let dead_keys = dead.unsqueeze_dim::<3>(1).expand([b, n, n]); // [B, n, n] by key j
            scores = scores.mask_fill(dead_keys, DEAD_FILL);
        }
        let diag = Tensor::<2, Bool>::diag_mask([n, n], 0, &device)
            .bool_not()
            .unsqueeze::<3>()
            .expand([b, n, n]); // [B, n, n], true on i == j
        let e = softmax(scores.mask_fill(diag, DIAG_FILL), 2); // [B, n, n]
        let z = e.clone().matmul(v); // [B, n, d_e]
        (e, z)
    }
}

/// Agents whose observation is all zeros (the SMAC/SMAX convention for dead units).
///
/// # Shapes
/// - `obs`: `[B, n, d_o]` → `[B, n]`
pub fn dead_agents(obs: Tensor<3>) -> Tensor<2, Bool> {
    obs.abs().sum_dim(2).equal_elem(0.0).squeeze_dim::<2>(2) // [B, n]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;
    use crate::host_values::HostValues;
    use burn::tensor::Distribution;

    fn vec3(t: Tensor<3>) -> Vec<f32> {
        t.host_values()
    }

    fn check_rows(e: &[f32], b: usize, n: usize) {
        for r in 0..b * n {
            let row = &e[r * n..(r + 1) * n];
            let i = r % n;
            assert!(row[i].abs() < 1e-12, "e_ii = {} in row {r}", row[i]);
            let sum: f32 = row.iter().sum();
            assert!((sum - 1.0).abs() < 1e-5, "row {r} sums to {sum}");
            assert!(row.iter().all(|x| x.is_finite() && *x >= 0.0));
        }
    }

    #[test]
    fn zero_diagonal_and_rows_sum_to_one() {
        let device = Device::flex();
        for (seed, n) in [(0u64, 2usize), (1, 3), (2, 5), (3, 8)] {
            let teacher = Teacher::new(6, 4, true, &mut rng_for(seed, 7), &device);
            let b = 3;
            // Large hidden values give sharp attention: the diagonal must still be exactly 0.
            let h = Tensor::<3>::random([b, n, 6], Distribution::Uniform(-30.0, 30.0), &device);
            let o = Tensor::<3>::random([b, n, 4], Distribution::Uniform(-1.0, 1.0), &device);
            let (e, z) = teacher.forward(h, o, None);
            assert_eq!(e.dims(), [b, n, n]);
            assert_eq!(z.dims(), [b, n, 4]);
            check_rows(&vec3(e), b, n);
        }
    }

    #[test]
    fn dead_keys_get_no_attention_and_all_dead_rows_stay_finite() {
        let device = Device::flex();
        let (b, n) = (2, 4);
        let teacher = Teacher::new(5, 4, true, &mut rng_for(9, 0), &device);
        let mut obs = vec![1.0f32; b * n * 3];
        // Episode 0: agent 2 dead. Episode 1: agents 1, 2, 3 dead (agent 0's others all dead).
        for (e, i) in [(0, 2), (1, 1), (1, 2), (1, 3)] {
            for k in 0..3 {
                obs[(e * n + i) * 3 + k] = 0.0;
            }
        }
        let obs = Tensor::<3>::from_data(TensorData::new(obs, [b, n, 3]), &device);
        let dead = dead_agents(obs);
        let dead_v: Vec<bool> = dead.clone().into_data().iter::<bool>().collect();
        assert_eq!(
            dead_v,
            vec![false, false, true, false, false, true, true, true]
        );
        let h = Tensor::<3>::random([b, n, 5], Distribution::Uniform(-2.0, 2.0), &device);
        let o = Tensor::<3>::random([b, n, 4], Distribution::Uniform(-1.0, 1.0), &device);
        let (e, _) = teacher.forward(h, o, Some(dead));
        let e = vec3(e);
        check_rows(&e, b, n);
        for i in 0..n {
            if i != 2 {
                assert_eq!(e[i * n + 2], 0.0, "alive row {i} attends to dead agent 2");
            }
        }
        // Episode 1, row 0: every other agent is dead → uniform over them, not NaN.
        let row = &e[n * n..n * n + n];
        for j in 1..n {
            assert!((row[j] - 1.0 / 3.0).abs() < 1e-6, "{row:?}");
        }
    }
}
