//! The agent's acting step on host buffers: [`RnnAgent::forward`] for the runner's N
//! environments without a tensor per operation, and with the learner's GRU gates.
//!
//! The runner steps `E·n` rows (8 × 5 on 5m_vs_6m) once per environment step. Through burn,
//! each of the step's ≈ 15 operations allocated and copied a small tensor, and the gates called
//! libm's scalar `exp` / `tanh` 3·H times per row: together ≈ 105 µs a step at the bench shapes,
//! most of it in those calls. Here the products run through `host_gemm` (burn-flex's matmul
//! arguments, so its sums, then `+ b` as flex's `linear`) and the gates through
//! `gru_sequence::step_gates` — the vectorised [`fast_math`](super::fast_math) functions the
//! learner's unrolls use — so the policy that acts computes what the learner evaluates. Against
//! the tensor path the Q-values differ by rounding only (≤ 1e-5, tested).

use burn::nn::Linear;

use crate::host_gemm::HostMatrix;

use super::{gru_sequence, RnnAgent};
use crate::host_values::HostValues;

/// A linear layer's parameters on the host: `y = x · W + b`.
#[derive(Debug, Clone)]
struct HostLinear {
    /// `[d_in, d_out]`, row-major (burn's `Linear` layout).
    weight: Vec<f32>,
    /// `[d_out]` (zeros when the layer has no bias).
    bias: Vec<f32>,
    d_in: usize,
    d_out: usize,
}

impl HostLinear {
    fn of(layer: &Linear) -> Self {
        // `hidden_weights` reads any linear layer: `[d_in, d_out]` and its bias (zeros if none).
        let (weight, bias) = gru_sequence::hidden_weights(layer);
        let [d_in, d_out] = weight.dims();
        HostLinear {
            weight: weight.host_values(),
            bias,
            d_in,
            d_out,
        }
    }

    /// `out = x · W + b` (the product first, then the bias: flex's `linear`).
    ///
    /// # Shapes
    /// - `x`: `[m, d_in]`; `out`: `[m, d_out]`, overwritten
    fn forward_into(&self, x: &[f32], m: usize, out: &mut [f32]) {
        HostMatrix::row_major(&self.weight, self.d_in, self.d_out).left_multiply(x, m, out);
        for row in out.chunks_exact_mut(self.d_out) {
            row.iter_mut().zip(&self.bias).for_each(|(y, b)| *y += b);
        }
    }
}

/// `max(x, 0)`, flex's `relu` on every element.
fn relu_in_place(v: &mut [f32]) {
    v.iter_mut().for_each(|x| *x = x.max(0.0));
}

/// [`RnnAgent`]'s parameters on the host, for acting: taken once per collection
/// ([`ActingNet::of`]), then stepped with [`ActingNet::step`].
#[derive(Debug, Clone)]
pub struct ActingNet {
    /// APS's intention encoder `(f_ξ, f_φ)`.
    intention: Option<(HostLinear, HostLinear)>,
    fc1: HostLinear,
    ih: HostLinear,
    hh: HostLinear,
    fc2: HostLinear,
    obs_dim: usize,
    hidden: usize,
}

/// The hidden states of the rows being stepped and the step's scratch buffers.
#[derive(Debug, Clone)]
pub struct ActingState {
    rows: usize,
    /// `[R, H]`, the rows' GRU state (zeros at an episode's start).
    h: Vec<f32>,
    /// `[R, H]`, the next step's state (swapped with `h`).
    h_next: Vec<f32>,
    gate_scratch: [Vec<f32>; 4],
    /// `[R, d_in + d_e]`: the input with APS's intention appended.
    x_full: Vec<f32>,
    obs: Vec<f32>,
    embedding: Vec<f32>,
    intention: Vec<f32>,
    y: Vec<f32>,
    gi: Vec<f32>,
    gh: Vec<f32>,
}

impl ActingState {
    /// The hidden states of `rows` agents.
    ///
    /// # Shapes
    /// - `[rows, H]`
    pub fn hidden(&self) -> &[f32] {
        &self.h
    }
}

impl ActingNet {
    /// `agent`'s parameters, copied to the host.
    pub fn of(agent: &RnnAgent) -> Self {
        ActingNet {
            intention: agent.intention.as_ref().map(|e| {
                (
                    HostLinear::of(&e.input_encoder),
                    HostLinear::of(&e.intention),
                )
            }),
            fc1: HostLinear::of(&agent.fc1),
            ih: HostLinear::of(&agent.rnn.ih),
            hh: HostLinear::of(&agent.rnn.hh),
            fc2: HostLinear::of(&agent.fc2),
            obs_dim: agent.obs_dim,
            hidden: agent.hidden_dim,
        }
    }

    /// The agent input's length `d_in` (without APS's intention).
    pub fn input_dim(&self) -> usize {
        self.fc1.d_in - self.intention.as_ref().map_or(0, |(_, phi)| phi.d_out)
    }

    /// The number of actions (Q-values per row).
    pub fn n_actions(&self) -> usize {
        self.fc2.d_out
    }

    /// Zero hidden states for `rows` agents ([`RnnAgent::init_hidden`]).
    pub fn init_state(&self, rows: usize) -> ActingState {
        let (h, d_e) = (
            self.hidden,
            self.intention.as_ref().map_or(0, |(xi, _)| xi.d_out),
        );
        ActingState {
            rows,
            h: vec![0.0; rows * h],
            h_next: vec![0.0; rows * h],
            gate_scratch: [(); 4].map(|_| vec![0.0; h]),
            x_full: vec![0.0; rows * self.fc1.d_in],
            obs: vec![0.0; rows * self.obs_dim],
            embedding: vec![0.0; rows * d_e],
            intention: vec![0.0; rows * d_e],
            y: vec![0.0; rows * h],
            gi: vec![0.0; rows * 3 * h],
            gh: vec![0.0; rows * 3 * h],
        }
    }

    /// One step of every row: `q` from `x`, `state`'s hidden states advanced
    /// ([`RnnAgent::forward`] up to rounding).
    ///
    /// # Shapes
    /// - `x`: `[R, d_in]`; `q`: `[R, |A|]`, overwritten (`R` = `state`'s rows)
    pub fn step(&self, x: &[f32], state: &mut ActingState, q: &mut [f32]) {
        let (rows, hd, d_in) = (state.rows, self.hidden, self.input_dim());
        assert_eq!(x.len(), rows * d_in, "x must be [R, d_in]");
        assert_eq!(q.len(), rows * self.n_actions(), "q must be [R, |A|]");
        // fc1's input: x, or [x, l] with APS's intention l = f_φ(ReLU(f_ξ(o))).
        let fc1_in: &[f32] = match &self.intention {
            None => x,
            Some((xi, phi)) => {
                let d_e = phi.d_out;
                for (o, row) in state
                    .obs
                    .chunks_exact_mut(self.obs_dim)
                    .zip(x.chunks_exact(d_in))
                {
                    o.copy_from_slice(&row[..self.obs_dim]);
                }
                xi.forward_into(&state.obs, rows, &mut state.embedding); // [R, d_e]
                relu_in_place(&mut state.embedding);
                phi.forward_into(&state.embedding, rows, &mut state.intention); // [R, d_e]
                let full = state.x_full.chunks_exact_mut(d_in + d_e);
                for ((out, row), l) in full
                    .zip(x.chunks_exact(d_in))
                    .zip(state.intention.chunks_exact(d_e))
                {
                    out[..d_in].copy_from_slice(row);
                    out[d_in..].copy_from_slice(l);
                }
                &state.x_full
            }
        };
        self.fc1.forward_into(fc1_in, rows, &mut state.y); // [R, H]
        relu_in_place(&mut state.y);
        self.ih.forward_into(&state.y, rows, &mut state.gi); // [R, 3H]
                                                             // gh = h · W_hh; the gates add b_hh (as flex's `linear` does before them).
        HostMatrix::row_major(&self.hh.weight, hd, 3 * hd).left_multiply(
            &state.h,
            rows,
            &mut state.gh,
        ); // [R, 3H]
        gru_sequence::step_gates(
            &state.gi,
            &state.gh,
            &self.hh.bias,
            &state.h,
            &mut state.h_next,
            &mut state.gate_scratch,
        );
        std::mem::swap(&mut state.h, &mut state.h_next);
        self.fc2.forward_into(&state.h, rows, q); // [R, |A|]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;
    use crate::test_support::max_abs_diff;
    use burn::tensor::{Device, Distribution, Tensor};

    /// Several steps of the host path against `RnnAgent::forward` on the same inputs: equal up
    /// to the gates' rounding, and the products flex's (the same bits where the gates agree).
    fn steps_like_the_tensor_path(agent: RnnAgent, rows: usize, steps: usize) {
        let device = Device::flex();
        let d_in =
            agent.fc1.weight.dims()[0] - agent.intention.as_ref().map_or(0, |e| e.embed_dim());
        let net = ActingNet::of(&agent);
        assert_eq!(net.input_dim(), d_in);
        let mut state = net.init_state(rows);
        let mut h = agent.init_hidden(rows, &device);
        let mut q = vec![0.0; rows * net.n_actions()];
        for _ in 0..steps {
            let x = Tensor::<2>::random([rows, d_in], Distribution::Normal(0.0, 2.0), &device);
            let x_host = x.clone().host_values();
            let (q_ref, h_next) = agent.forward(x, h);
            h = h_next;
            net.step(&x_host, &mut state, &mut q);
            let q_ref = q_ref.host_values();
            assert!(
                max_abs_diff(&q, &q_ref) < 1e-5,
                "{}",
                max_abs_diff(&q, &q_ref)
            );
            let h_ref = h.clone().host_values();
            assert!(max_abs_diff(state.hidden(), &h_ref) < 1e-5);
            assert!(q
                .iter()
                .zip(&q_ref)
                .any(|(a, b)| a.to_bits() == b.to_bits()));
        }
    }

    #[test]
    fn the_gates_are_the_learners() {
        // One step from zero state through `step_gates` equals the learner's recurrence.
        let device = Device::flex();
        let agent = RnnAgent::new(6, 16, 4, &mut rng_for(5, 9), &device);
        let net = ActingNet::of(&agent);
        let rows = 20;
        let x = Tensor::<2>::random([rows, 6], Distribution::Normal(0.0, 1.0), &device);
        let mut state = net.init_state(rows);
        let mut q = vec![0.0; rows * 4];
        net.step(&x.clone().host_values(), &mut state, &mut q);
        let gi = agent
            .rnn
            .ih
            .forward(burn::tensor::activation::relu(agent.fc1.forward(x)));
        let live = crate::agents::StepRows::new(rows, vec![rows]);
        let h = gru_sequence::hidden_states(&agent, gi, &live, 1);
        let h = h.host_values();
        assert_eq!(state.hidden(), &h[..]);
    }

    #[test]
    fn qmix_agent_steps_like_the_tensor_path() {
        let device = Device::flex();
        let agent = RnnAgent::new(37, 64, 12, &mut rng_for(3, 9), &device);
        steps_like_the_tensor_path(agent, 40, 6);
    }

    #[test]
    fn aps_agent_steps_like_the_tensor_path() {
        let device = Device::flex();
        let agent = RnnAgent::with_intention(57, 30, 32, 64, 11, &mut rng_for(4, 9), &device);
        steps_like_the_tensor_path(agent, 24, 6);
    }

    #[test]
    #[should_panic(expected = "x must be [R, d_in]")]
    fn a_wrong_input_length_is_refused() {
        let device = Device::flex();
        let agent = RnnAgent::new(5, 8, 3, &mut rng_for(0, 9), &device);
        let net = ActingNet::of(&agent);
        let mut state = net.init_state(2);
        net.step(&[0.0; 9], &mut state, &mut [0.0; 6]);
    }
}
