//! The GRU over a whole sequence with a hand-written backward pass (BPTT).
//!
//! The learner's hot loop is the recurrence: per step one `[R, H]·[H, 3H]` matmul and ~15
//! element-wise ops over `[R, H]`. Recorded op by op in burn's autodiff graph, that is ~1 000
//! graph nodes per update, a full-size zero tensor per `chunk` in backward and scalar `libm`
//! `tanhf`/`expf` for every gate. Here the recurrence runs on plain buffers instead: the matmuls
//! stay burn's (flex's gemm), the gates are one fused loop with vectorisable `exp`/`tanh`
//! ([`crate::agents::fast_math`]), and the backward is the textbook GRU BPTT, checked against
//! burn's autodiff in the tests below.
//!
//! PyTorch `GRUCell` semantics (as [`super::GruCell`]), with `gi = x W_ih + b_ih` given:
//! `r = σ(gi_r + gh_r)`, `z = σ(gi_z + gh_z)`, `n = tanh(gi_n + r ⊙ gh_n)`, `h' = n + z ⊙ (h − n)`,
//! where `gh = h W_hh + b_hh`.

use burn::module::Module;
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};

use super::RnnAgent;

use super::fast_math::{sigmoid, tanh};

/// Everything the backward pass needs from the forward pass.
#[derive(Debug, Clone)]
pub struct GruTape {
    /// Rows per step R (episodes × agents).
    pub rows: usize,
    /// Hidden size H.
    pub hidden: usize,
    /// Steps S.
    pub steps: usize,
    /// `[S + 1, R, H]`: `h_0` (the initial state) then the output of every step.
    pub h: Vec<f32>,
    /// Reset gate, update gate, candidate and `gh_n` per step, each `[S, R, H]` (empty when the
    /// forward ran without recording).
    r: Vec<f32>,
    z: Vec<f32>,
    n: Vec<f32>,
    gh_n: Vec<f32>,
}

impl GruTape {
    /// The outputs of every step, `[S, R, H]` flattened (`h_1 … h_S`).
    pub fn outputs(&self) -> &[f32] {
        &self.h[self.rows * self.hidden..]
    }
}

/// Gradients of a sequence loss with respect to the GRU's inputs and recurrent weights.
#[derive(Debug, Clone)]
pub struct GruGrads {
    /// `dL/dgi`, `[S, R, 3H]` flattened (feed it back into the input projection's graph).
    pub gi: Vec<f32>,
    /// `dL/dW_hh`, `[H, 3H]`.
    pub w_hh: Tensor<2>,
    /// `dL/db_hh`, `[3H]`.
    pub b_hh: Tensor<1>,
}

/// Runs the recurrence from `h_0 = 0`.
///
/// `record` keeps the gates for [`backward`]; without it only `h` is filled (target networks).
///
/// # Shapes
/// - `gi`: `[S, R, 3H]` flattened, `w_hh`: `[H, 3H]` (plain device), `b_hh`: `[3H]`
pub fn forward(
    gi: &[f32],
    w_hh: &Tensor<2>,
    b_hh: &[f32],
    rows: usize,
    steps: usize,
    record: bool,
) -> GruTape {
    let [hidden, three_h] = w_hh.dims();
    assert_eq!(three_h, 3 * hidden, "W_hh must be [H, 3H]");
    assert_eq!(gi.len(), steps * rows * three_h, "gi must be [S, R, 3H]");
    assert_eq!(b_hh.len(), three_h, "b_hh must be [3H]");
    let device = w_hh.device();
    let step_len = rows * hidden;
    let mut h = vec![0.0f32; (steps + 1) * step_len];
    let cap = if record { steps * step_len } else { 0 };
    let (mut r_all, mut z_all, mut n_all, mut ghn_all) = (
        Vec::with_capacity(cap),
        Vec::with_capacity(cap),
        Vec::with_capacity(cap),
        Vec::with_capacity(cap),
    );
    let (mut r, mut z, mut n, mut ghn) = (
        vec![0.0f32; hidden],
        vec![0.0f32; hidden],
        vec![0.0f32; hidden],
        vec![0.0f32; hidden],
    );
    for s in 0..steps {
        let (done, rest) = h.split_at_mut((s + 1) * step_len);
        let h_prev = &done[s * step_len..]; // [R, H]
        let h_next = &mut rest[..step_len]; // [R, H]
        let gh = matmul_plain(h_prev, rows, w_hh, &device); // [R, 3H]
        let gi_s = &gi[s * rows * three_h..(s + 1) * rows * three_h]; // [R, 3H]
        for k in 0..rows {
            let gi_k = &gi_s[k * three_h..(k + 1) * three_h];
            let gh_k = &gh[k * three_h..(k + 1) * three_h];
            let hp = &h_prev[k * hidden..(k + 1) * hidden];
            let hn = &mut h_next[k * hidden..(k + 1) * hidden];
            gru_gates(gi_k, gh_k, b_hh, hp, hn, (&mut r, &mut z, &mut n, &mut ghn));
            if record {
                r_all.extend_from_slice(&r);
                z_all.extend_from_slice(&z);
                n_all.extend_from_slice(&n);
                ghn_all.extend_from_slice(&ghn);
            }
        }
    }
    GruTape {
        rows,
        hidden,
        steps,
        h,
        r: r_all,
        z: z_all,
        n: n_all,
        gh_n: ghn_all,
    }
}

/// One row of gates (written so that the loops vectorise).
///
/// # Shapes
/// - `gi`, `gh`, `b_hh`: `[3H]`; `h_prev`, `h_next` and the four gate buffers: `[H]`
fn gru_gates(
    gi: &[f32],
    gh: &[f32],
    b_hh: &[f32],
    h_prev: &[f32],
    h_next: &mut [f32],
    (r, z, n, ghn): (&mut [f32], &mut [f32], &mut [f32], &mut [f32]),
) {
    let hd = h_prev.len();
    let (gi_r, gi_z, gi_n) = (&gi[..hd], &gi[hd..2 * hd], &gi[2 * hd..]);
    let (gh_r, gh_z, gh_n) = (&gh[..hd], &gh[hd..2 * hd], &gh[2 * hd..]);
    let (b_r, b_z, b_n) = (&b_hh[..hd], &b_hh[hd..2 * hd], &b_hh[2 * hd..]);
    for j in 0..hd {
        r[j] = sigmoid(gi_r[j] + (gh_r[j] + b_r[j]));
        z[j] = sigmoid(gi_z[j] + (gh_z[j] + b_z[j]));
        ghn[j] = gh_n[j] + b_n[j];
    }
    for j in 0..hd {
        n[j] = tanh(gi_n[j] + r[j] * ghn[j]);
    }
    for j in 0..hd {
        h_next[j] = n[j] + z[j] * (h_prev[j] - n[j]);
    }
}

/// BPTT through a recorded sequence.
///
/// # Shapes
/// - `dh_out`: `[S, R, H]` flattened, `dL/dh_t` for the output of every step (the loss's
///   direct dependence; the recurrence's part is added here)
/// - `w_hh`: `[H, 3H]` (the weights the forward ran with, plain device)
pub fn backward(tape: &GruTape, dh_out: &[f32], w_hh: &Tensor<2>) -> GruGrads {
    let (rows, hd, steps) = (tape.rows, tape.hidden, tape.steps);
    let three_h = 3 * hd;
    let step_len = rows * hd;
    assert!(
        !tape.r.is_empty() || steps == 0,
        "forward ran without record"
    );
    assert_eq!(dh_out.len(), steps * step_len, "dh_out must be [S, R, H]");
    let device = w_hh.device();
    let w_t = w_hh.clone().transpose(); // [3H, H]
    let mut dgi = vec![0.0f32; steps * rows * three_h]; // [S, R, 3H]
    let mut dgh = vec![0.0f32; steps * rows * three_h]; // [S, R, 3H]
    let mut carry = vec![0.0f32; step_len]; // dL/dh_{s+1} through the recurrence, [R, H]
    for s in (0..steps).rev() {
        let at = s * step_len;
        let h_prev = &tape.h[at..at + step_len]; // [R, H]
        for k in 0..rows {
            let o = k * hd;
            let g = (s * rows + k) * three_h;
            let (dgi_r, rest) = dgi[g..g + three_h].split_at_mut(hd);
            let (dgi_z, dgi_n) = rest.split_at_mut(hd);
            let (dgh_r, rest) = dgh[g..g + three_h].split_at_mut(hd);
            let (dgh_z, dgh_n) = rest.split_at_mut(hd);
            let r = &tape.r[at + o..at + o + hd];
            let z = &tape.z[at + o..at + o + hd];
            let n = &tape.n[at + o..at + o + hd];
            let ghn = &tape.gh_n[at + o..at + o + hd];
            let hp = &h_prev[o..o + hd];
            let dh_ext = &dh_out[at + o..at + o + hd];
            let c = &mut carry[o..o + hd];
            for j in 0..hd {
                let dh = dh_ext[j] + c[j];
                // h' = n + z (h − n)
                let dn = dh * (1.0 - z[j]);
                let dz = dh * (hp[j] - n[j]);
                c[j] = dh * z[j]; // direct path to h_prev; the W_hh path is added below
                                  // n = tanh(a_n), a_n = gi_n + r gh_n
                let da_n = dn * (1.0 - n[j] * n[j]);
                let da_r = da_n * ghn[j] * r[j] * (1.0 - r[j]);
                let da_z = dz * z[j] * (1.0 - z[j]);
                dgi_r[j] = da_r;
                dgi_z[j] = da_z;
                dgi_n[j] = da_n;
                dgh_r[j] = da_r;
                dgh_z[j] = da_z;
                dgh_n[j] = da_n * r[j];
            }
        }
        if s > 0 {
            let g = s * rows * three_h;
            let via_w = matmul_plain(&dgh[g..g + rows * three_h], rows, &w_t, &device); // [R, H]
            for (c, v) in carry.iter_mut().zip(&via_w) {
                *c += v;
            }
        }
    }
    // dW_hh = Σ_s h_{s}ᵀ dgh_s: one [H, S·R]·[S·R, 3H] matmul; db_hh = Σ rows of dgh.
    let h_prev_all = Tensor::<2>::from_data(
        TensorData::new(tape.h[..steps * step_len].to_vec(), [steps * rows, hd]),
        &device,
    ); // [S·R, H]
    let dgh_t = Tensor::<2>::from_data(TensorData::new(dgh, [steps * rows, three_h]), &device); // [S·R, 3H]
    let w_grad = h_prev_all.transpose().matmul(dgh_t.clone()); // [H, 3H]
    let b_grad = dgh_t.sum_dim(0).reshape([three_h]); // [3H]
    GruGrads {
        gi: dgi,
        w_hh: w_grad,
        b_hh: b_grad,
    }
}

/// `x · w` on `device` for a row-major `x` of `rows` rows.
///
/// # Shapes
/// - `x`: `[R, K]` flattened, `w`: `[K, M]` → `[R, M]` flattened
fn matmul_plain(x: &[f32], rows: usize, w: &Tensor<2>, device: &Device) -> Vec<f32> {
    let k = w.dims()[0];
    let x = Tensor::<2>::from_data(TensorData::new(x.to_vec(), [rows, k]), device);
    x.matmul(w.clone())
        .into_data()
        .try_into_vec::<f32>()
        .expect("f32 tensor")
}

/// The plain-device recurrent weights of a GRU's hidden linear: `W_hh` `[H, 3H]` and `b_hh`
/// `[3H]` (zeros without a bias).
pub fn hidden_weights(hh: &Linear) -> (Tensor<2>, Vec<f32>) {
    let w = hh.weight.val().detach().without_autodiff(); // [H, 3H]
    let b = match &hh.bias {
        Some(b) => b
            .val()
            .detach()
            .without_autodiff()
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 tensor"),
        None => vec![0.0; w.dims()[1]],
    };
    (w, b)
}

/// The hidden states of `agent`'s GRU over `steps` steps of `rows` rows, without gradient:
/// `gi_all` `[steps·rows, 3H]` (plain device) → `[steps·rows, H]`.
pub fn hidden_states(agent: &RnnAgent, gi_all: Tensor<2>, rows: usize, steps: usize) -> Tensor<2> {
    let device = gi_all.device();
    let gi = gi_all
        .into_data()
        .try_into_vec::<f32>()
        .expect("f32 tensor");
    let (w_hh, b_hh) = hidden_weights(&agent.rnn.hh);
    let tape = forward(&gi, &w_hh, &b_hh, rows, steps, false);
    Tensor::<2>::from_data(
        TensorData::new(tape.outputs().to_vec(), [steps * rows, agent.hidden_dim]),
        &device,
    )
}

/// The online recurrence of the learner's fast path, between its forward and backward pass:
/// the GRU input gates stay in the input graph, the hidden states are the head graph's leaf.
#[derive(Debug)]
pub struct Recurrence {
    /// GRU input gates of every row, in the input graph, `[steps·rows, 3H]`.
    gi_all: Tensor<2>,
    /// Hidden states as the head graph's leaf, `[steps·rows, H]`.
    h_leaf: Tensor<2>,
    tape: GruTape,
    /// `[H, 3H]`, plain.
    w_hh: Tensor<2>,
}

/// The gradients [`Recurrence::backward`] produces, over one module's parameters.
#[derive(Debug)]
pub struct RecurrenceGrads {
    /// Through the head graph, plus `W_hh` and `b_hh` from the BPTT.
    pub head: GradientsParams,
    /// Through the input graph (fc1, `W_ih`, the intention encoder) and the input-side loss.
    pub inputs: GradientsParams,
}

impl Recurrence {
    /// Runs `agent`'s GRU over `gi_all` `[steps·rows, 3H]` (autodiff device) on plain buffers;
    /// the hidden states become a new leaf on `ad` ([`hidden`](Self::hidden)).
    pub fn forward(
        agent: &RnnAgent,
        gi_all: Tensor<2>,
        rows: usize,
        steps: usize,
        ad: &Device,
    ) -> Self {
        let (w_hh, b_hh) = hidden_weights(&agent.rnn.hh); // [H, 3H], [3H]
        let gi = gi_all
            .clone()
            .detach()
            .without_autodiff()
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 tensor");
        let tape = forward(&gi, &w_hh, &b_hh, rows, steps, true);
        let h_leaf = Tensor::<2>::from_data(
            TensorData::new(tape.outputs().to_vec(), [steps * rows, agent.hidden_dim]),
            ad,
        )
        .require_grad(); // [steps·rows, H]
        Self {
            gi_all,
            h_leaf,
            tape,
            w_hh,
        }
    }

    /// The hidden states `[steps·rows, H]`, the head graph's leaf.
    pub fn hidden(&self) -> Tensor<2> {
        self.h_leaf.clone()
    }

    /// The gradient of `head_loss + input_loss` over `module`'s parameters, through the head
    /// graph, the hand-written BPTT and the input graph (`Σ gi ⊙ dL/dgi` back-propagates the
    /// chain rule into the input side, together with `input_loss`); `hh` is the GRU's hidden
    /// linear inside `module`. The caller merges the two halves.
    pub fn backward<M: Module>(
        self,
        head_loss: &Tensor<1>,
        input_loss: Option<Tensor<1>>,
        module: &M,
        hh: &Linear,
        plain: &Device,
    ) -> RecurrenceGrads {
        let mut head = head_loss.backward();
        let dh = self
            .h_leaf
            .grad_remove(&mut head)
            .map(|g| g.into_data().try_into_vec::<f32>().expect("f32 tensor"))
            .unwrap_or_else(|| vec![0.0; self.tape.outputs().len()]); // [steps·rows, H]
        let mut head = GradientsParams::from_grads(head, module);
        let g = backward(&self.tape, &dh, &self.w_hh);
        let [rows, three_h] = self.gi_all.dims();
        let dgi = Tensor::<2>::from_data(TensorData::new(g.gi, [rows, three_h]), plain);
        let surrogate = (self.gi_all * dgi).sum(); // [1]
        let surrogate = match input_loss {
            Some(aux) => surrogate + aux,
            None => surrogate,
        };
        let inputs = GradientsParams::from_grads(surrogate.backward(), module);
        head.register(hh.weight.id, g.w_hh);
        if let Some(bias) = &hh.bias {
            head.register(bias.id, g.b_hh);
        }
        RecurrenceGrads { head, inputs }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agents::GruCell;
    use crate::components::rng_state::rng_for;
    use rand::Rng;

    fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_into_vec::<f32>().unwrap()
    }

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// A cell, random inputs gi `[S, R, 3H]` and a random linear read-out of every h.
    struct Case {
        cell: GruCell,
        gi: Vec<f32>,
        readout: Vec<f32>,
        rows: usize,
        steps: usize,
        hidden: usize,
    }

    fn case(seed: u64) -> Case {
        let (rows, steps, hidden) = (3, 5, 4);
        let mut rng = rng_for(seed, 0);
        let cell = GruCell::new(2, hidden, &mut rng, &Device::flex().autodiff());
        let gi = (0..steps * rows * 3 * hidden)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let readout = (0..steps * rows * hidden)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        Case {
            cell,
            gi,
            readout,
            rows,
            steps,
            hidden,
        }
    }

    fn plain_weights(cell: &GruCell) -> (Tensor<2>, Vec<f32>) {
        let w = cell.hh.weight.val().without_autodiff();
        let b = to_vec(cell.hh.bias.as_ref().unwrap().val().without_autodiff());
        (w, b)
    }

    #[test]
    fn forward_matches_the_burn_cell() {
        let c = case(1);
        let device = Device::flex().autodiff();
        let (w, b) = plain_weights(&c.cell);
        let tape = forward(&c.gi, &w, &b, c.rows, c.steps, false);
        let three_h = 3 * c.hidden;
        let mut h = Tensor::<2>::zeros([c.rows, c.hidden], &device);
        let mut expected = vec![];
        for s in 0..c.steps {
            let gi = c.gi[s * c.rows * three_h..(s + 1) * c.rows * three_h].to_vec();
            let gi = Tensor::from_data(TensorData::new(gi, [c.rows, three_h]), &device);
            h = c.cell.forward_from_input_gates(gi, h);
            expected.extend(to_vec(h.clone()));
        }
        let err = max_abs_diff(tape.outputs(), &expected);
        assert!(expected.iter().any(|&x| x.abs() > 0.1), "degenerate case");
        assert!(err < 2e-6, "max |Δh| {err}");
    }

    /// The hand-written BPTT equals burn's autodiff through [`GruCell`] for the loss
    /// `Σ_s Σ readout ⊙ h_s`: gradients of gi, W_hh and b_hh.
    #[test]
    fn backward_matches_autodiff() {
        for seed in [2, 3] {
            let c = case(seed);
            let ad = Device::flex().autodiff();
            let three_h = 3 * c.hidden;
            let cell = c.cell.clone();
            let gi_leaf = Tensor::<2>::from_data(
                TensorData::new(c.gi.clone(), [c.steps * c.rows, three_h]),
                &ad,
            )
            .require_grad();
            let mut h = Tensor::<2>::zeros([c.rows, c.hidden], &ad);
            let mut loss = Tensor::<1>::zeros([1], &ad);
            for s in 0..c.steps {
                let gi = gi_leaf.clone().narrow(0, s * c.rows, c.rows);
                h = cell.forward_from_input_gates(gi, h);
                let w = c.readout[s * c.rows * c.hidden..(s + 1) * c.rows * c.hidden].to_vec();
                let w = Tensor::<2>::from_data(TensorData::new(w, [c.rows, c.hidden]), &ad);
                loss = loss + (h.clone() * w).sum();
            }
            let grads = loss.backward();
            let want_gi = to_vec(gi_leaf.grad(&grads).unwrap());
            let want_w = to_vec(cell.hh.weight.val().grad(&grads).unwrap());
            let want_b = to_vec(cell.hh.bias.as_ref().unwrap().val().grad(&grads).unwrap());

            let (w, b) = plain_weights(&c.cell);
            let tape = forward(&c.gi, &w, &b, c.rows, c.steps, true);
            let got = backward(&tape, &c.readout, &w);
            for (name, got, want) in [
                ("gi", got.gi.clone(), want_gi),
                ("W_hh", to_vec(got.w_hh.clone()), want_w),
                ("b_hh", to_vec(got.b_hh.clone()), want_b),
            ] {
                let scale = want.iter().fold(0.0f32, |m, x| m.max(x.abs()));
                let err = max_abs_diff(&got, &want);
                assert!(scale > 1e-3, "{name}: degenerate case");
                assert!(
                    err <= 1e-5 * scale.max(1.0),
                    "seed {seed} {name}: max |Δ| {err}"
                );
            }
        }
    }

    #[test]
    fn forward_without_record_keeps_only_h() {
        let c = case(4);
        let (w, b) = plain_weights(&c.cell);
        let full = forward(&c.gi, &w, &b, c.rows, c.steps, true);
        let lean = forward(&c.gi, &w, &b, c.rows, c.steps, false);
        assert_eq!(full.h, lean.h);
        assert!(lean.r.is_empty() && !full.r.is_empty());
        assert!(full.h[..c.rows * c.hidden].iter().all(|&x| x == 0.0));
    }
}
