//! The head of the Q-learning update — `fc2`, the chosen Qs, the QMIX (or VDN) mixer, the
//! targets and the masked TD loss — on plain buffers, with a hand-written backward (checked
//! against autodiff).
//!
//! ```text
//! h [(T+1)·B·n, H] ─ fc2 ─ Q [(T+1)·B·n, A] ─ Q_i(a_i) at t < T ─ q [T·B, n]
//! s [T·B, S] ─ s [W_w1⁰ | W_b1 | W_wf⁰ | W_v⁰] ─ ReLU z₁ │ b₁ │ ReLU z_f │ ReLU z_v
//! w₁ = |z₁ W_w1¹ + b| [n, E]    w_f = |z_f W_wf¹ + b| [E]    v = z_v · W_v¹ + b
//! Q_tot = ELU(q w₁ + b₁) · w_f + v          (VDN: Q_tot = Σ_i q_i)
//! L_TD = Σ_filled (Q_tot − y)² / Σ filled,  y: TD(λ) targets from the target mixer
//! ```
//!
//! Burn's autodiff ran this backward (and the mixer's forward) on one thread. Here the mixer's
//! rows are cut into two fixed pieces that run on their own threads where `threads`
//! allows; each piece's weight gradients are summed in piece order, so the result is the same
//! bits for any thread count. `dL/dh` of a row is `dL/dQ_i(a_i)` times `fc2`'s column of the
//! taken action, so `fc2`'s backward needs no product. QPLEX keeps the autodiff head.

use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::tensor::module::linear;
use burn::tensor::{Device, Tensor, TensorData};

use crate::components::EpisodeBatch;
use crate::mixers::{Mixing, QMixer};

use super::td_lambda::td_lambda_targets_time_major;
use crate::host_values::HostValues;
use crate::row_pieces::{add_into, on_pieces, row_pieces};

/// Pieces start on multiples of this many mixer rows.
const ROW_BLOCK: usize = 16;

/// What an unavailable action's Q becomes before a max (the autodiff head's `mask_fill`).
const UNAVAILABLE_Q: f32 = -1e7;

/// `(W, b)` of a linear layer, plain: `[d_in, d_out]`, `[d_out]` (zeros without a bias).
fn plain_linear(l: &Linear) -> (Tensor<2>, Tensor<1>) {
    let w = l.weight.val().detach().without_autodiff();
    let b = match &l.bias {
        Some(b) => b.val().detach().without_autodiff(),
        None => Tensor::zeros([w.dims()[1]], &w.device()),
    };
    (w, b)
}

/// A QMIX mixer's weights on plain buffers.
#[derive(Debug, Clone)]
pub(crate) struct PlainQmix {
    /// The four layers that read the state, side by side: `[S, C]`, `[C]`, with C = 2·Hy + 2·E
    /// (columns: `hyper_w1_0` | `hyper_b1` | `hyper_wf_0` | `v_0`).
    w_state: Tensor<2>,
    b_state: Tensor<1>,
    /// `hyper_w1_1`: `[Hy, n·E]`, `[n·E]`.
    w_w1: Tensor<2>,
    b_w1: Tensor<1>,
    /// `hyper_wf_1`: `[Hy, E]`, `[E]`.
    w_wf: Tensor<2>,
    b_wf: Tensor<1>,
    /// `v_1`: `[E]`, and its bias.
    w_v: Vec<f32>,
    b_v: f32,
    n: usize,
    e: usize,
    hy: usize,
}

/// The activations of the QMIX mixer's forward on some rows, kept for the backward.
struct QmixPass {
    /// `[r, C]`: z₁ (after ReLU) | b₁ | z_f (after ReLU) | z_v (after ReLU).
    first: Vec<f32>,
    /// Before the `abs`: `[r, n·E]` and `[r, E]`.
    u_w1: Vec<f32>,
    u_wf: Vec<f32>,
    /// `q w₁ + b₁` before the ELU, `[r, E]`.
    pre: Vec<f32>,
}

/// The QMIX mixer's gradients, sums over some rows, flattened like the weights.
#[derive(Debug, Clone)]
struct QmixGrads {
    w_state: Vec<f32>,
    b_state: Vec<f32>,
    w_w1: Vec<f32>,
    b_w1: Vec<f32>,
    w_wf: Vec<f32>,
    b_wf: Vec<f32>,
    w_v: Vec<f32>,
    b_v: f32,
}

impl QmixGrads {
    fn add(mut self, o: &QmixGrads) -> QmixGrads {
        add_into(&mut self.w_state, &o.w_state);
        add_into(&mut self.b_state, &o.b_state);
        add_into(&mut self.w_w1, &o.w_w1);
        add_into(&mut self.b_w1, &o.b_w1);
        add_into(&mut self.w_wf, &o.w_wf);
        add_into(&mut self.b_wf, &o.b_wf);
        add_into(&mut self.w_v, &o.w_v);
        self.b_v += o.b_v;
        self
    }
}

/// ELU (α = 1) and its derivative at the same input.
fn elu(x: f32) -> (f32, f32) {
    if x > 0.0 {
        (x, 1.0)
    } else {
        let ex = x.exp();
        (ex - 1.0, ex)
    }
}

/// `d|u|/du` (0 at 0, as burn's and PyTorch's `abs`).
fn abs_slope(u: f32) -> f32 {
    ((u > 0.0) as i8 - (u < 0.0) as i8) as f32
}

impl PlainQmix {
    fn of(m: &QMixer) -> Self {
        let parts = [&m.hyper_w1_0, &m.hyper_b1, &m.hyper_wf_0, &m.v_0].map(plain_linear);
        let (w, b): (Vec<_>, Vec<_>) = parts.into_iter().unzip();
        let (w_w1, b_w1) = plain_linear(&m.hyper_w1_1);
        let (w_wf, b_wf) = plain_linear(&m.hyper_wf_1);
        let (w_v, b_v) = plain_linear(&m.v_1);
        Self {
            w_state: Tensor::cat(w, 1),
            b_state: Tensor::cat(b, 0),
            hy: w_w1.dims()[0],
            w_w1,
            b_w1,
            w_wf,
            b_wf,
            w_v: w_v.host_values(),
            b_v: b_v.host_values()[0],
            n: m.n_agents,
            e: m.embed_dim,
        }
    }

    /// Column ranges of the state layers' output: z₁, b₁, z_f, z_v.
    fn columns(&self) -> [std::ops::Range<usize>; 4] {
        let (hy, e) = (self.hy, self.e);
        [
            0..hy,
            hy..hy + e,
            hy + e..2 * hy + e,
            2 * hy + e..2 * hy + 2 * e,
        ]
    }

    /// The columns `c` of a row-major `[r, C]` buffer as a `[r, |c|]` tensor.
    fn block(first: &[f32], width: usize, c: std::ops::Range<usize>, device: &Device) -> Tensor<2> {
        let rows = first.len() / width;
        let mut out = Vec::with_capacity(rows * c.len());
        for row in first.chunks_exact(width) {
            out.extend_from_slice(&row[c.clone()]);
        }
        Tensor::from_data(TensorData::new(out, [rows, c.len()]), device)
    }

    /// Q_tot of `rows` rows and, with `keep`, the activations for [`backward`](Self::backward).
    ///
    /// # Shapes
    /// - `q`: `[r, n]`, `states`: `[r, S]` (flattened) → `[r]`
    fn forward(&self, q: &[f32], states: &[f32], keep: bool) -> (Vec<f32>, Option<QmixPass>) {
        let (n, e) = (self.n, self.e);
        let device = self.w_state.device();
        let s_dim = self.w_state.dims()[0];
        let rows = states.len() / s_dim;
        let width = self.w_state.dims()[1];
        let s = Tensor::<2>::from_data(TensorData::new(states.to_vec(), [rows, s_dim]), &device);
        let mut first = (linear(s, self.w_state.clone(), Some(self.b_state.clone()))).host_values(); // [r, C]
        let [c_z1, c_b1, c_zf, c_zv] = self.columns();
        for row in first.chunks_exact_mut(width) {
            for c in [c_z1.clone(), c_zf.clone(), c_zv.clone()] {
                row[c].iter_mut().for_each(|x| *x = x.max(0.0));
            }
        }
        let z1 = Self::block(&first, width, c_z1, &device); // [r, Hy]
        let zf = Self::block(&first, width, c_zf, &device); // [r, Hy]
        let u_w1 = (linear(z1, self.w_w1.clone(), Some(self.b_w1.clone()))).host_values(); // [r, n·E]
        let u_wf = (linear(zf, self.w_wf.clone(), Some(self.b_wf.clone()))).host_values(); // [r, E]
        let mut pre = vec![0.0f32; rows * e]; // [r, E]
        let mut y = vec![0.0f32; rows]; // [r]
        for r in 0..rows {
            let row = &first[r * width..(r + 1) * width];
            let pre_r = &mut pre[r * e..(r + 1) * e];
            pre_r.copy_from_slice(&row[c_b1.clone()]);
            for i in 0..n {
                let qi = q[r * n + i];
                let w = &u_w1[(r * n + i) * e..(r * n + i + 1) * e];
                for (p, w) in pre_r.iter_mut().zip(w) {
                    *p += qi * w.abs();
                }
            }
            let wf = &u_wf[r * e..(r + 1) * e];
            let zv = &row[c_zv.clone()];
            let mut out = self.b_v;
            for k in 0..e {
                out += elu(pre_r[k]).0 * wf[k].abs() + zv[k] * self.w_v[k];
            }
            y[r] = out;
        }
        let pass = keep.then_some(QmixPass {
            first,
            u_w1,
            u_wf,
            pre,
        });
        (y, pass)
    }

    /// `dL/dq` `[r, n]` and the mixer's gradients (sums over the rows) from `dL/dQ_tot` `[r]`.
    fn backward(
        &self,
        pass: &QmixPass,
        q: &[f32],
        states: &[f32],
        dy: &[f32],
    ) -> (Vec<f32>, QmixGrads) {
        let (n, e, hy) = (self.n, self.e, self.hy);
        let device = self.w_state.device();
        let width = self.w_state.dims()[1];
        let s_dim = self.w_state.dims()[0];
        let rows = dy.len();
        let [c_z1, c_b1, c_zf, c_zv] = self.columns();
        let mut d_q = vec![0.0f32; rows * n]; // [r, n]
        let mut d_u_w1 = vec![0.0f32; rows * n * e]; // [r, n·E]
        let mut d_u_wf = vec![0.0f32; rows * e]; // [r, E]
        let mut d_first = vec![0.0f32; rows * width]; // [r, C]
        let mut w_v = vec![0.0f32; e];
        let mut b_v = 0.0f32;
        for r in 0..rows {
            let g = dy[r];
            let row = &pass.first[r * width..(r + 1) * width];
            let d_row = &mut d_first[r * width..(r + 1) * width];
            let (pre, u_wf) = (
                &pass.pre[r * e..(r + 1) * e],
                &pass.u_wf[r * e..(r + 1) * e],
            );
            let zv = &row[c_zv.clone()];
            b_v += g;
            for k in 0..e {
                let (hid, slope) = elu(pre[k]);
                // Q_tot = Σ_k hid_k |u_f,k| + Σ_k z_v,k w_v,k + b_v
                d_u_wf[r * e + k] = g * hid * abs_slope(u_wf[k]);
                let d_pre = g * u_wf[k].abs() * slope;
                d_row[c_b1.start + k] = d_pre;
                w_v[k] += g * zv[k];
                d_row[c_zv.start + k] = if zv[k] > 0.0 { g * self.w_v[k] } else { 0.0 };
            }
            for i in 0..n {
                let qi = q[r * n + i];
                let at = (r * n + i) * e;
                let u = &pass.u_w1[at..at + e];
                let mut dq = 0.0f32;
                for k in 0..e {
                    let d_pre = d_row[c_b1.start + k];
                    dq += d_pre * u[k].abs();
                    d_u_w1[at + k] = qi * d_pre * abs_slope(u[k]);
                }
                d_q[r * n + i] = dq;
            }
        }
        let tensor = |v: Vec<f32>, cols: usize| {
            let r = v.len() / cols;
            Tensor::<2>::from_data(TensorData::new(v, [r, cols]), &device)
        };
        let z1 = Self::block(&pass.first, width, c_z1.clone(), &device); // [r, Hy]
        let zf = Self::block(&pass.first, width, c_zf.clone(), &device); // [r, Hy]
        let d_u_w1 = tensor(d_u_w1, n * e); // [r, n·E]
        let d_u_wf = tensor(d_u_wf, e); // [r, E]
        let w_w1 = z1.transpose().matmul(d_u_w1.clone()).host_values(); // [Hy, n·E]
        let w_wf = zf.transpose().matmul(d_u_wf.clone()).host_values(); // [Hy, E]
        let b_w1 = d_u_w1.clone().sum_dim(0).host_values(); // [n·E]
        let b_wf = d_u_wf.clone().sum_dim(0).host_values(); // [E]
        let d_z1 = d_u_w1.matmul(self.w_w1.clone().transpose()).host_values(); // [r, Hy]
        let d_zf = d_u_wf.matmul(self.w_wf.clone().transpose()).host_values(); // [r, Hy]
        for r in 0..rows {
            let row = &pass.first[r * width..(r + 1) * width];
            let d_row = &mut d_first[r * width..(r + 1) * width];
            for (c, d) in [(c_z1.clone(), &d_z1), (c_zf.clone(), &d_zf)] {
                for (k, col) in c.enumerate() {
                    d_row[col] = if row[col] > 0.0 { d[r * hy + k] } else { 0.0 };
                }
            }
        }
        let s = tensor(states.to_vec(), s_dim); // [r, S]
        let d_first = tensor(d_first, width); // [r, C]
        let grads = QmixGrads {
            w_state: s.transpose().matmul(d_first.clone()).host_values(), // [S, C]
            b_state: d_first.sum_dim(0).host_values(),                    // [C]
            w_w1,
            b_w1,
            w_wf,
            b_wf,
            w_v,
            b_v,
        };
        (d_q, grads)
    }
}

/// The mixer of a head on plain buffers; QPLEX has none (it keeps the autodiff head).
#[derive(Debug, Clone)]
pub(crate) enum PlainMixer {
    /// VDN's sum over `n` agents.
    Vdn { n: usize },
    /// QMIX.
    Qmix(Box<PlainQmix>),
}

impl PlainMixer {
    /// The plain copy of `mixing`; `None` for QPLEX.
    pub(crate) fn of(mixing: Mixing<'_>, n_agents: usize) -> Option<Self> {
        match mixing {
            Mixing::Vdn => Some(Self::Vdn { n: n_agents }),
            Mixing::Qmix(m) => Some(Self::Qmix(Box::new(PlainQmix::of(m)))),
            Mixing::Qplex(_) => None,
        }
    }

    /// Q_tot `[r]` of per-agent Qs `[r, n]` and states `[r, S]` (flattened).
    fn forward(&self, q: &[f32], states: &[f32], keep: bool) -> (Vec<f32>, Option<QmixPass>) {
        match self {
            Self::Vdn { n } => (q.chunks_exact(*n).map(|r| r.iter().sum()).collect(), None),
            Self::Qmix(m) => m.forward(q, states, keep),
        }
    }
}

/// The online head's weights: `fc2` and the mixer.
#[derive(Debug, Clone)]
pub(crate) struct HeadWeights {
    /// `fc2`: `[H, A]` (also flattened) and `[A]`.
    w_q: Tensor<2>,
    w_q_flat: Vec<f32>,
    b_q: Tensor<1>,
    mixer: PlainMixer,
}

impl HeadWeights {
    /// The plain copy of `fc2` and `mixer`; `None` for QPLEX.
    pub(crate) fn of(fc2: &Linear, mixing: Mixing<'_>, n_agents: usize) -> Option<Self> {
        let mixer = PlainMixer::of(mixing, n_agents)?;
        let (w_q, b_q) = plain_linear(fc2);
        Some(Self {
            w_q_flat: w_q.clone().host_values(),
            w_q,
            b_q,
            mixer,
        })
    }
}

/// One sampled batch as the head reads it (time-major, flattened).
#[derive(Debug, Clone, Copy)]
pub(crate) struct HeadBatch<'a> {
    /// The online hidden states `[(T+1)·B·n, H]`.
    pub hidden: &'a [f32],
    /// The target network's Qs `[(T+1)·B·n, A]`.
    pub target_q: &'a [f32],
    /// The taken actions `[T·B·n]`.
    pub actions: &'a [usize],
    /// `[(T+1)·B·n, A]`, true where unavailable.
    pub unavail: &'a [bool],
    /// `[(T+1)·B, S]`.
    pub states: &'a [f32],
    /// `[T·B]` filled mask, and its sum (≥ 1).
    pub mask: &'a [f32],
    pub mask_sum: f32,
    /// The sampled episodes (for the TD(λ) targets).
    pub episodes: &'a EpisodeBatch,
}

/// The update's settings the head reads.
#[derive(Debug, Clone, Copy)]
pub(crate) struct HeadSettings {
    pub gamma: f32,
    pub td_lambda: f32,
    pub double_q: bool,
}

/// The head's gradients: `fc2` and the mixer's.
#[derive(Debug, Clone)]
pub(crate) struct HeadGrads {
    w_q: Vec<f32>,
    b_q: Vec<f32>,
    mixer: Option<QmixGrads>,
}

/// What the head hands back: `dL/dh` for the recurrence, the parameters' gradients and the
/// update's statistics.
#[derive(Debug)]
pub(crate) struct HeadUpdate {
    /// `dL_TD/dh` `[(T+1)·B·n, H]` (zero at the last step).
    pub d_hidden: Vec<f32>,
    pub grads: HeadGrads,
    /// `Σ (mask · (Q_tot − y))² / Σ mask`.
    pub loss_td: f32,
    /// `Σ |mask · (Q_tot − y)|`, `Σ mask · Q_tot` and `Σ y` (over every row, as the autodiff
    /// head's statistics).
    pub td_error_abs_sum: f32,
    pub q_taken_sum: f32,
    pub target_sum: f32,
}

/// The sums one piece of mixer rows contributes.
struct PieceOut {
    d_hidden: Vec<f32>,
    w_q: Vec<f32>,
    b_q: Vec<f32>,
    mixer: Option<QmixGrads>,
    loss: f32,
    td_abs: f32,
    q_taken: f32,
}

/// The argmax over the available actions of `q` `[A]` (the first on ties, all unavailable ones
/// valued [`UNAVAILABLE_Q`]) and that masked value.
fn masked_argmax(q: &[f32], unavail: &[bool]) -> (usize, f32) {
    let mut best = (0, f32::NEG_INFINITY);
    for (a, (&v, &u)) in q.iter().zip(unavail).enumerate() {
        let v = if u { UNAVAILABLE_Q } else { v };
        if v > best.1 {
            best = (a, v);
        }
    }
    best
}

/// One update's head: the online Qs from `batch.hidden`, the targets from the target network's
/// Qs mixed by `target`, and the TD loss's gradients at the hidden states and at `online`'s
/// parameters, the mixer's rows in pieces on up to `threads` threads.
pub(crate) fn update(
    online: &HeadWeights,
    target: &PlainMixer,
    batch: HeadBatch<'_>,
    settings: HeadSettings,
    threads: usize,
) -> HeadUpdate {
    let ep = batch.episodes;
    let (b, t, n) = (ep.b, ep.t, ep.shape.n_agents);
    let (a, s_dim) = (ep.shape.n_actions, ep.shape.state_dim);
    let hd = online.w_q.dims()[0];
    let mix_rows = t * b; // decision steps
    let device = online.w_q.device();
    // Q [(T+1)·B·n, A]
    let all_rows = (t + 1) * b * n;
    let h = Tensor::<2>::from_data(
        TensorData::new(batch.hidden.to_vec(), [all_rows, hd]),
        &device,
    );
    let q_all = (linear(h, online.w_q.clone(), Some(online.b_q.clone()))).host_values();

    // Chosen Qs and the next step's bootstrap values, `[T·B, n]` each.
    let mut chosen = vec![0.0f32; mix_rows * n];
    let mut next_q = vec![0.0f32; mix_rows * n];
    for row in 0..mix_rows * n {
        chosen[row] = q_all[row * a + batch.actions[row]];
        let next = row + b * n; // the same episode and agent one step later
        let (qn, un) = (
            &q_all[next * a..(next + 1) * a],
            &batch.unavail[next * a..(next + 1) * a],
        );
        let tq = &batch.target_q[next * a..(next + 1) * a];
        next_q[row] = if settings.double_q {
            tq[masked_argmax(qn, un).0]
        } else {
            masked_argmax(tq, un).1
        };
    }
    // Both mixers run on the episodes' own steps only (t < len: the filled rows), F of the
    // T·B (time-major order): a padded row's Q_tot enters no loss, and its bootstrap value no
    // target (TD(λ) reads an episode's own later steps).
    let filled: Vec<usize> = (0..mix_rows).filter(|&r| r / b < ep.lens[r % b]).collect();
    let gather = |src: &[f32], width: usize, step_offset: usize| -> Vec<f32> {
        let mut out = Vec::with_capacity(filled.len() * width);
        for &r in &filled {
            let at = (r + step_offset) * width;
            out.extend_from_slice(&src[at..at + width]);
        }
        out
    };
    let (chosen, next_q) = (gather(&chosen, n, 0), gather(&next_q, n, 0)); // [F, n]
    let (states, next_states) = (
        gather(batch.states, s_dim, 0),
        gather(batch.states, s_dim, b),
    ); // [F, S]
    let mask = gather(batch.mask, 1, 0); // [F]
    let parts = row_pieces(filled.len(), ROW_BLOCK);
    // A piece's rows of a `[F, width]` buffer.
    let span = |r: &std::ops::Range<usize>, width: usize| r.start * width..r.end * width;
    let next_tot_filled: Vec<f32> = on_pieces(&parts, threads, |r| {
        target
            .forward(&next_q[span(&r, n)], &next_states[span(&r, s_dim)], false)
            .0
    })
    .concat(); // [F]
    let mut next_tot = vec![0.0f32; mix_rows]; // [T·B], 0 where not filled
    for (&r, &v) in filled.iter().zip(&next_tot_filled) {
        next_tot[r] = v;
    }
    let targets = td_lambda_targets_time_major(ep, &next_tot, settings.gamma, settings.td_lambda);
    let targets = gather(&targets, 1, 0); // [F]
    let target_sum = targets.iter().zip(&mask).map(|(y, m)| y * m).sum();

    let outs = on_pieces(&parts, threads, |r| {
        let q = &chosen[span(&r, n)];
        let states = &states[span(&r, s_dim)];
        let (y, pass) = online.mixer.forward(q, states, true);
        let (mut loss, mut td_abs, mut q_taken) = (0.0f32, 0.0f32, 0.0f32);
        let dy: Vec<f32> = y
            .iter()
            .enumerate()
            .map(|(k, &y)| {
                let m = mask[r.start + k];
                let td = (y - targets[r.start + k]) * m;
                loss += td * td;
                td_abs += td.abs();
                q_taken += y * m;
                2.0 * td * m / batch.mask_sum
            })
            .collect(); // [r]
        let (d_q, mixer) = match (&online.mixer, pass) {
            (PlainMixer::Qmix(m), Some(pass)) => {
                let (d_q, g) = m.backward(&pass, q, states, &dy);
                (d_q, Some(g))
            }
            _ => (
                dy.iter().flat_map(|&g| std::iter::repeat_n(g, n)).collect(),
                None,
            ),
        }; // [r, n]
           // fc2: dL/dh = dL/dQ(a) · W[:, a];  dW[:, a] += dL/dQ(a) · h;  db[a] += dL/dQ(a).
        let agent_rows = filled[r.clone()]
            .iter()
            .flat_map(|&row| row * n..(row + 1) * n);
        let mut d_hidden = vec![0.0f32; r.len() * n * hd]; // [r·n, H]
        let mut w_q = vec![0.0f32; hd * a];
        let mut b_q = vec![0.0f32; a];
        for (k, row) in agent_rows.enumerate() {
            let (g, act) = (d_q[k], batch.actions[row]);
            if g == 0.0 {
                continue;
            }
            let h = &batch.hidden[row * hd..(row + 1) * hd];
            let dh = &mut d_hidden[k * hd..(k + 1) * hd];
            for j in 0..hd {
                dh[j] = g * online.w_q_flat[j * a + act];
                w_q[j * a + act] += g * h[j];
            }
            b_q[act] += g;
        }
        PieceOut {
            d_hidden,
            w_q,
            b_q,
            mixer,
            loss,
            td_abs,
            q_taken,
        }
    });

    // dL/dh of the filled rows' agents, scattered back to [(T+1)·B·n, H]: zero elsewhere (the
    // padding and the last step's states feed no loss).
    let mut d_hidden = vec![0.0f32; all_rows * hd];
    let mut filled_rows = filled.iter();
    let (mut loss, mut td_abs, mut q_taken) = (0.0f32, 0.0f32, 0.0f32);
    let mut grads: Option<HeadGrads> = None;
    for out in outs {
        for d in out.d_hidden.chunks_exact(n * hd) {
            let row = *filled_rows.next().expect("a filled row per piece row");
            d_hidden[row * n * hd..(row + 1) * n * hd].copy_from_slice(d);
        }
        loss += out.loss;
        td_abs += out.td_abs;
        q_taken += out.q_taken;
        grads = Some(match grads {
            None => HeadGrads {
                w_q: out.w_q,
                b_q: out.b_q,
                mixer: out.mixer,
            },
            Some(mut g) => {
                add_into(&mut g.w_q, &out.w_q);
                add_into(&mut g.b_q, &out.b_q);
                g.mixer = g.mixer.zip(out.mixer.as_ref()).map(|(x, y)| x.add(y));
                g
            }
        });
    }
    HeadUpdate {
        d_hidden,
        grads: grads.expect("at least one row piece"),
        loss_td: loss / batch.mask_sum,
        td_error_abs_sum: td_abs,
        q_taken_sum: q_taken,
        target_sum,
    }
}

impl HeadGrads {
    /// Adds these gradients to `grads` under the parameter ids of `fc2` and `mixing` (the
    /// modules whose values [`HeadWeights::of`] read).
    pub(crate) fn register(self, fc2: &Linear, mixing: Mixing<'_>, grads: &mut GradientsParams) {
        fn put(l: &Linear, w: Tensor<2>, b: Tensor<1>, grads: &mut GradientsParams) {
            grads.register(l.weight.id, w);
            if let Some(bias) = &l.bias {
                grads.register(bias.id, b);
            }
        }
        let dev = fc2.weight.val().detach().without_autodiff().device();
        let mat = |v: Vec<f32>, rows: usize| {
            let cols = v.len() / rows;
            Tensor::<2>::from_data(TensorData::new(v, [rows, cols]), &dev)
        };
        let vec = |v: Vec<f32>| {
            let len = v.len();
            Tensor::<1>::from_data(TensorData::new(v, [len]), &dev)
        };
        let hd = fc2.weight.dims()[0];
        put(fc2, mat(self.w_q, hd), vec(self.b_q), grads);
        if let (Mixing::Qmix(m), Some(g)) = (mixing, self.mixer) {
            let s_dim = m.hyper_w1_0.weight.dims()[0];
            let c = g.b_state.len();
            let mut start = 0;
            for l in [&m.hyper_w1_0, &m.hyper_b1, &m.hyper_wf_0, &m.v_0] {
                // This layer's columns of the side-by-side `[S, C]` gradient.
                let cols = start..start + l.weight.dims()[1];
                let w: Vec<f32> = g
                    .w_state
                    .chunks_exact(c)
                    .flat_map(|row| row[cols.clone()].iter().copied())
                    .collect();
                put(
                    l,
                    mat(w, s_dim),
                    vec(g.b_state[cols.clone()].to_vec()),
                    grads,
                );
                start = cols.end;
            }
            let hy = m.hyper_w1_1.weight.dims()[0];
            put(&m.hyper_w1_1, mat(g.w_w1, hy), vec(g.b_w1), grads);
            put(&m.hyper_wf_1, mat(g.w_wf, hy), vec(g.b_wf), grads);
            let e = g.w_v.len();
            put(&m.v_1, mat(g.w_v, e), vec(vec![g.b_v]), grads);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masked_argmax_skips_unavailable_actions_and_takes_the_first_of_ties() {
        let q = [1.0, 5.0, 5.0, 9.0];
        assert_eq!(masked_argmax(&q, &[false, false, false, true]), (1, 5.0));
        assert_eq!(masked_argmax(&q, &[false; 4]), (3, 9.0));
        // Nothing available (a padded step): every action is worth UNAVAILABLE_Q, the first wins.
        assert_eq!(masked_argmax(&q, &[true; 4]), (0, UNAVAILABLE_Q));
    }

    #[test]
    fn elu_and_abs_slopes_are_the_derivatives() {
        let h = 1e-3f32;
        for x in [-3.0f32, -0.5, -0.01, 0.01, 0.7, 4.0] {
            let numeric = (elu(x + h).0 - elu(x - h).0) / (2.0 * h);
            assert!((elu(x).1 - numeric).abs() < 1e-3, "elu'({x})");
            let numeric = ((x + h).abs() - (x - h).abs()) / (2.0 * h);
            assert!((abs_slope(x) - numeric).abs() < 1e-3, "|x|' at {x}");
        }
        assert_eq!(abs_slope(0.0), 0.0);
        assert_eq!(elu(-1.0).0, (-1.0f32).exp() - 1.0);
    }
}
