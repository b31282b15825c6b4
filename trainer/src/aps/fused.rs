//! The teacher, the identity encoder and both auxiliary losses of a whole unroll on plain
//! buffers, with a hand-written backward (the learner's fast path; [`super::ApsModules::step`]
//! on autodiff tensors is the reference it is tested against).
//!
//! The hidden states are detached (`teacher_detach_hidden`), so nothing here needs the graph:
//! the head takes the values of `h`, `ō`, `l` and returns the loss values, the gradients of
//! every teacher / identity-encoder parameter, and `dL/dō`, `dL/dl`, which the learner adds to
//! the input side's backward. Being independent of the rest of the update, it runs on a helper
//! thread beside the head; its groups `(t, b)` are cut into two fixed pieces (on two threads
//! where allowed) whose sums are added in order, so the bits do not depend on the thread count.
//!
//! Scores, with s = 1/√d_e, h̄ = h W_ζ + b_ζ, A = W_ζ W_q, B = W_ζ W_k, q_b = b_ζ W_q:
//!
//! ```text
//! S_ij = s (h̄_i W_q)(h̄_j W_k)ᵀ = h_i G h_jᵀ + u·h_j + (terms constant in j)
//! G = s A Bᵀ  [d_h, d_h],   u = s B q_bᵀ  [d_h]
//! ```
//!
//! The row softmax ignores terms constant in j, so `e` is the teacher's exactly (up to
//! rounding) from one `[R, d_h]·[d_h, d_h]` product instead of three `[R, ·]·[·, d_e]` ones.
//! Their gradients are zero too (each row of the softmax Jacobian sums to zero), so `G` and `u`
//! carry the whole gradient of `W_ζ`, `b_ζ`, `W_q`, `W_k`.
//!
//! Padded steps (`filled = 0`) are left out before anything runs: their loss terms are
//! multiplied by 0 in the reference, so they contribute exactly nothing there either.

use burn::module::Param;
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};

use super::losses::InfoKl;
use super::{ApsConfig, ApsModules};
use crate::agents::fast_math;
use crate::host_gemm::{product, HostMatrix};
use crate::host_values::HostValues;
use crate::row_pieces::{add_into, on_pieces, row_pieces};

/// Plain copies of the training-only weights (burn layout `[d_in, d_out]`).
#[derive(Debug, Clone)]
pub struct AuxWeights {
    /// `W_ζ` `[d_h, d_e]`, `b_ζ` `[d_e]`.
    w_zeta: Vec<f32>,
    b_zeta: Vec<f32>,
    /// `[d_e, d_e]` each.
    w_q: Vec<f32>,
    w_k: Vec<f32>,
    w_v: Vec<f32>,
    /// Identity encoder: `W_1` `[m, d_e]`, `b_1`, `W_2` `[d_e, d_e]`, `b_2`.
    identity: Option<[Vec<f32>; 4]>,
    hidden_dim: usize,
    embed_dim: usize,
}

fn plain_vec<const D: usize>(p: &Param<Tensor<D>>) -> Vec<f32> {
    p.val().detach().without_autodiff().host_values()
}

fn linear_parts(l: &Linear) -> (Vec<f32>, Vec<f32>) {
    let w = plain_vec(&l.weight);
    let b = l
        .bias
        .as_ref()
        .map_or_else(|| vec![0.0; l.weight.dims()[1]], plain_vec);
    (w, b)
}

impl AuxWeights {
    /// The current values of `modules`' weights.
    pub fn of(modules: &ApsModules) -> Self {
        let t = &modules.teacher;
        let (w_zeta, b_zeta) = linear_parts(&t.hidden_encoder);
        let [hidden_dim, embed_dim] = t.hidden_encoder.weight.dims();
        let identity = modules.identity.as_ref().map(|id| {
            let (w1, b1) = linear_parts(&id.layer_1);
            let (w2, b2) = linear_parts(&id.layer_2);
            [w1, b1, w2, b2]
        });
        Self {
            w_zeta,
            b_zeta,
            w_q: plain_vec(&t.w_q),
            w_k: plain_vec(&t.w_k),
            w_v: plain_vec(&t.w_v),
            identity,
            hidden_dim,
            embed_dim,
        }
    }
}

/// One unroll's teacher inputs, values only. Rows are `(t, b, i)` time-major, groups `(t, b)`.
#[derive(Debug, Clone)]
pub struct AuxBatch {
    /// h `[R, d_h]`.
    pub hidden: Vec<f32>,
    /// ō `[R, d_e]`.
    pub obs_embedding: Vec<f32>,
    /// l `[R, d_e]`.
    pub intention: Vec<f32>,
    /// `[G]` 1.0 filled, 0.0 padding.
    pub filled: Vec<f32>,
    /// `[R]` agents whose keys are masked (`teacher_mask_dead`), or `None`.
    pub dead: Option<Vec<bool>>,
    /// Number of filled groups (the TD loss's `mask_sum`).
    pub filled_steps: f32,
    /// Agents per group.
    pub n_agents: usize,
}

/// The head's results.
#[derive(Debug)]
pub struct AuxOutput {
    /// `L_info` (mean over filled `(b, t, i)`), when λ_i > 0.
    pub info: Option<f32>,
    /// `L_contra`, when λ_c > 0.
    pub contra: Option<f32>,
    /// `λ_i L_info + λ_c L_contra`.
    pub weighted: f32,
    /// `dL/dō` `[R, d_e]` of the weighted loss.
    pub d_obs_embedding: Vec<f32>,
    /// `dL/dl` `[R, d_e]`.
    pub d_intention: Vec<f32>,
    grads: AuxGrads,
}

#[derive(Debug)]
struct AuxGrads {
    w_zeta: Vec<f32>,
    b_zeta: Vec<f32>,
    w_q: Vec<f32>,
    w_k: Vec<f32>,
    w_v: Option<Vec<f32>>,
    identity: Option<[Vec<f32>; 4]>,
}

/// Small dense product on slices: `out[r, c] = Σ_k a[r, k] b[k, c]`, with either operand read
/// transposed (`ta`: `a` stored `[k, r]`; `tb`: `b` stored `[c, k]`).
fn small_mm(a: &[f32], r: usize, k: usize, ta: bool, b: &[f32], c: usize, tb: bool) -> Vec<f32> {
    let a = if ta { transpose(a, k, r) } else { a.to_vec() }; // [r, k]
    let b = if tb { transpose(b, c, k) } else { b.to_vec() }; // [k, c]
    let mut out = vec![0.0f32; r * c];
    for (o, ar) in out.chunks_exact_mut(c).zip(a.chunks_exact(k)) {
        for (x, br) in ar.iter().zip(b.chunks_exact(c)) {
            o.iter_mut().zip(br).for_each(|(y, z)| *y += x * z);
        }
    }
    out
}

/// `a · b` with eight independent partial sums (so that it vectorises).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `(first row of the group, agent i, row r)` for every row of every filled group.
#[inline(always)]
fn filled_rows(filled: &[f32], n: usize) -> impl Iterator<Item = (usize, usize, usize)> + '_ {
    filled
        .iter()
        .enumerate()
        .filter(|(_, f)| **f != 0.0)
        .flat_map(move |(g, _)| (0..n).map(move |i| (g * n, i, g * n + i)))
}

/// Column sums of `[r, c]`.
#[inline(always)]
fn col_sums(x: &[f32], c: usize) -> Vec<f32> {
    let mut s = vec![0.0f32; c];
    for row in x.chunks_exact(c) {
        for (a, v) in s.iter_mut().zip(row) {
            *a += v;
        }
    }
    s
}

/// `max(x)` with eight independent partial maxima (so that it vectorises).
#[inline(always)]
fn max_of(x: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; 8];
    let chunks = x.chunks_exact(8);
    let tail = chunks
        .remainder()
        .iter()
        .copied()
        .fold(f32::NEG_INFINITY, f32::max);
    for c in chunks {
        for k in 0..8 {
            acc[k] = acc[k].max(c[k]);
        }
    }
    acc.iter().copied().fold(tail, f32::max)
}

/// `Σ x` with eight independent partial sums.
#[inline(always)]
fn sum_of(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = x.chunks_exact(8);
    let tail: f32 = chunks.remainder().iter().sum();
    for c in chunks {
        for k in 0..8 {
            acc[k] += c[k];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `log_softmax(x)` into `log_p` and `softmax(x)` into `p` (one vectorised `exp` per entry).
#[inline(always)]
fn log_softmax_into(x: &[f32], log_p: &mut [f32], p: &mut [f32]) {
    let max = max_of(x);
    for (pk, v) in p.iter_mut().zip(x) {
        *pk = fast_math::exp(v - max);
    }
    let sum = sum_of(p);
    let (log_sum, inv) = (sum.ln(), 1.0 / sum);
    for ((lp, pk), v) in log_p.iter_mut().zip(p.iter_mut()).zip(x) {
        *lp = v - max - log_sum;
        *pk *= inv;
    }
}

/// The teacher's scores, shared by every piece: `G = s A Bᵀ`, `u = s B q_bᵀ` and the factors
/// the chain rule needs (`A`, `B`, `q_b`).
struct Scores {
    g: Vec<f32>,
    u: Vec<f32>,
    a: Vec<f32>,
    bk: Vec<f32>,
    qb: Vec<f32>,
}

/// The loss weights `λ / (filled steps · n)` (0 for a loss that is off).
#[derive(Clone, Copy)]
struct LossWeights {
    info: f32,
    contra: f32,
}

/// Some whole groups of an [`AuxBatch`].
#[derive(Clone, Copy)]
struct Rows<'a> {
    hidden: &'a [f32],
    obs_embedding: &'a [f32],
    intention: &'a [f32],
    filled: &'a [f32],
    dead: Option<&'a [bool]>,
    n_agents: usize,
}

impl AuxBatch {
    /// This batch's filled groups only, and their indices among its groups.
    fn filled_groups(self, dh: usize, de: usize) -> (AuxBatch, Vec<usize>) {
        let n = self.n_agents;
        let kept: Vec<usize> = (0..self.filled.len())
            .filter(|&g| self.filled[g] != 0.0)
            .collect();
        if kept.len() == self.filled.len() || kept.is_empty() {
            // Nothing to leave out, or nothing filled (then every group, contributing zero).
            let all = (0..self.filled.len()).collect();
            return (self, all);
        }
        fn gather<T: Copy>(v: &[T], kept: &[usize], group_len: usize) -> Vec<T> {
            kept.iter()
                .flat_map(|&g| v[g * group_len..(g + 1) * group_len].iter().copied())
                .collect()
        }
        let batch = AuxBatch {
            hidden: gather(&self.hidden, &kept, n * dh),
            obs_embedding: gather(&self.obs_embedding, &kept, n * de),
            intention: gather(&self.intention, &kept, n * de),
            filled: gather(&self.filled, &kept, 1),
            dead: self.dead.as_ref().map(|d| gather(d, &kept, n)),
            filled_steps: self.filled_steps,
            n_agents: n,
        };
        (batch, kept)
    }

    /// The groups `g` (rows `g.start·n .. g.end·n`).
    fn groups(&self, g: std::ops::Range<usize>, dh: usize, de: usize) -> Rows<'_> {
        let n = self.n_agents;
        let r = g.start * n..g.end * n;
        Rows {
            hidden: &self.hidden[r.start * dh..r.end * dh],
            obs_embedding: &self.obs_embedding[r.start * de..r.end * de],
            intention: &self.intention[r.start * de..r.end * de],
            filled: &self.filled[g],
            dead: self.dead.as_ref().map(|d| &d[r]),
            n_agents: n,
        }
    }
}

/// What one piece of groups contributes: its rows' `dL/dō`, `dL/dl`, and sums over its rows.
struct Partial {
    d_obs: Vec<f32>,
    d_int: Vec<f32>,
    info_sum: f64,
    contra_sum: f64,
    w_v: Option<Vec<f32>>,
    identity: Option<[Vec<f32>; 4]>,
    /// `dL/dG` `[d_h, d_h]` and `dL/du` `[d_h]`.
    dg: Vec<f32>,
    du: Vec<f32>,
}

impl Partial {
    fn add(mut self, o: Partial) -> Partial {
        self.d_obs.extend_from_slice(&o.d_obs);
        self.d_int.extend_from_slice(&o.d_int);
        self.info_sum += o.info_sum;
        self.contra_sum += o.contra_sum;
        if let (Some(a), Some(b)) = (self.w_v.as_mut(), o.w_v.as_ref()) {
            add_into(a, b);
        }
        if let (Some(a), Some(b)) = (self.identity.as_mut(), o.identity.as_ref()) {
            a.iter_mut().zip(b).for_each(|(x, y)| add_into(x, y));
        }
        add_into(&mut self.dg, &o.dg);
        add_into(&mut self.du, &o.du);
        self
    }
}

/// Runs the head forward and backward (see the module docs), the groups in two fixed
/// pieces on up to `threads` threads (the same bits for any count).
pub fn run(cfg: &ApsConfig, w: &AuxWeights, batch: AuxBatch, threads: usize) -> AuxOutput {
    let (dh, de, n) = (w.hidden_dim, w.embed_dim, batch.n_agents);
    let all_rows = batch.hidden.len() / dh;
    assert_eq!(
        (all_rows / n) * n,
        all_rows,
        "rows must be whole groups of n agents"
    );
    assert_eq!(
        batch.filled.len(),
        all_rows / n,
        "one filled flag per group"
    );
    // The filled groups only: a padded group adds nothing, and its rows' products are skipped.
    let (batch, kept) = batch.filled_groups(dh, de);
    let groups = kept.len();
    let s = 1.0 / (de as f32).sqrt();
    let denom = batch.filled_steps.max(1.0) * n as f32;
    let weights = LossWeights {
        info: if cfg.uses_info() {
            cfg.lambda_info / denom
        } else {
            0.0
        },
        contra: if cfg.uses_contra() && w.identity.is_some() {
            cfg.lambda_contra / denom
        } else {
            0.0
        },
    };

    // Scores: G = s A Bᵀ, u = s B q_bᵀ.
    let a = small_mm(&w.w_zeta, dh, de, false, &w.w_q, de, false); // [d_h, d_e]
    let bk = small_mm(&w.w_zeta, dh, de, false, &w.w_k, de, false); // [d_h, d_e]
    let qb = small_mm(&w.b_zeta, 1, de, false, &w.w_q, de, false); // [d_e]
    let mut g = small_mm(&a, dh, de, false, &bk, dh, true); // [d_h, d_h]
    g.iter_mut().for_each(|x| *x *= s);
    let mut u = small_mm(&bk, dh, de, false, &qb, 1, false); // [d_h]
    u.iter_mut().for_each(|x| *x *= s);
    let scores = Scores { g, u, a, bk, qb };

    let parts = row_pieces(groups, 1);
    let arch = pulp::Arch::new();
    let partials = on_pieces(&parts, threads, |gr| {
        arch.dispatch(Piece {
            cfg,
            w,
            scores: &scores,
            weights,
            batch: batch.groups(gr, dh, de),
        })
    });
    let Partial {
        d_obs,
        d_int,
        info_sum,
        contra_sum,
        w_v: w_v_grad,
        identity: identity_grads,
        dg,
        du,
    } = partials
        .into_iter()
        .reduce(Partial::add)
        .expect("at least one group piece");
    let Scores { a, bk, qb, .. } = scores;
    let (w_info, w_contra) = (weights.info, weights.contra);

    // Chain to W_ζ, b_ζ, W_q, W_k (all small).
    let mut da = small_mm(&dg, dh, dh, false, &bk, de, false); // [d_h, d_e]
    da.iter_mut().for_each(|x| *x *= s);
    let mut dbk = small_mm(&dg, dh, dh, true, &a, de, false); // dGᵀ A
    for p in 0..dh {
        for q in 0..de {
            dbk[p * de + q] = s * (dbk[p * de + q] + du[p] * qb[q]);
        }
    }
    let mut dqb = small_mm(&bk, de, dh, true, &du, 1, false); // Bᵀ du  [d_e]
    dqb.iter_mut().for_each(|x| *x *= s);
    let mut dwq = small_mm(&w.w_zeta, de, dh, true, &da, de, false); // W_ζᵀ dA
    for p in 0..de {
        for q in 0..de {
            dwq[p * de + q] += w.b_zeta[p] * dqb[q];
        }
    }
    let dwk = small_mm(&w.w_zeta, de, dh, true, &dbk, de, false); // W_ζᵀ dB
    let mut dwz = small_mm(&da, dh, de, false, &w.w_q, de, true); // dA W_qᵀ
    let dwz_k = small_mm(&dbk, dh, de, false, &w.w_k, de, true); // dB W_kᵀ
    dwz.iter_mut().zip(&dwz_k).for_each(|(x, y)| *x += y);
    let dbz = small_mm(&dqb, 1, de, false, &w.w_q, de, true); // dq_b W_qᵀ

    let info = (w_info > 0.0).then(|| (info_sum / denom as f64) as f32);
    let contra = (w_contra > 0.0).then(|| (contra_sum / denom as f64) as f32);
    let weighted =
        info.map_or(0.0, |v| v * cfg.lambda_info) + contra.map_or(0.0, |v| v * cfg.lambda_contra);
    // Back to every group's rows (zero in the padded ones).
    let scatter = |v: Vec<f32>| {
        if groups * n == all_rows {
            return v; // every group was filled
        }
        let mut all = vec![0.0f32; all_rows * de];
        for (&g, d) in kept.iter().zip(v.chunks_exact(n * de)) {
            all[g * n * de..(g + 1) * n * de].copy_from_slice(d);
        }
        all
    };
    AuxOutput {
        info,
        contra,
        weighted,
        d_obs_embedding: scatter(d_obs),
        d_intention: scatter(d_int),
        grads: AuxGrads {
            w_zeta: dwz,
            b_zeta: dbz,
            w_q: dwq,
            w_k: dwk,
            w_v: w_v_grad,
            identity: identity_grads,
        },
    }
}

/// [`piece`] as a [`pulp::WithSimd`] operation: `pulp::Arch::dispatch` compiles it (inlined)
/// for the widest vector unit the CPU has (AVX-512F / AVX2 / baseline), as the GRU's gates are;
/// its loops were SSE code before (`log_softmax_into` alone was 4–5 % of an APS update).
struct Piece<'a> {
    cfg: &'a ApsConfig,
    w: &'a AuxWeights,
    scores: &'a Scores,
    weights: LossWeights,
    batch: Rows<'a>,
}

impl pulp::WithSimd for Piece<'_> {
    type Output = Partial;

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> Partial {
        piece(self.cfg, self.w, self.scores, self.weights, self.batch)
    }
}

/// The head's forward and backward on some whole groups, up to `dL/dG` and `dL/du`.
#[inline(always)]
fn piece(
    cfg: &ApsConfig,
    w: &AuxWeights,
    scores: &Scores,
    weights: LossWeights,
    batch: Rows<'_>,
) -> Partial {
    let (dh, de, n) = (w.hidden_dim, w.embed_dim, batch.n_agents);
    let rows = batch.hidden.len() / dh;
    let groups = rows / n;
    let (w_info, w_contra) = (weights.info, weights.contra);
    let h = batch.hidden;
    let h_t = HostMatrix::row_major(h, rows, dh); // [R, d_h]
    let obs_embedding = HostMatrix::row_major(batch.obs_embedding, rows, de); // [R, d_e]
    let small = |v, [r, c]: [usize; 2]| HostMatrix::row_major(v, r, c);

    // Pu = h G + u.
    let mut pu = product(h_t, small(&scores.g, [dh, dh])); // [R, d_h]
    for row in pu.chunks_exact_mut(dh) {
        row.iter_mut().zip(&scores.u).for_each(|(x, b)| *x += b);
    }
    // e [R, n] (row r = agent i of its group, column j = partner j): masked softmax.
    let mut e = vec![0.0f32; rows * n];
    let mut allowed = vec![false; rows * n];
    for (base, i, r) in filled_rows(batch.filled, n) {
        let row = &mut e[r * n..(r + 1) * n];
        let ok = &mut allowed[r * n..(r + 1) * n];
        for j in 0..n {
            ok[j] = j != i && !batch.dead.is_some_and(|d| d[base + j]);
        }
        if !ok.contains(&true) {
            // Every partner masked: the reference's equal fills give a uniform row.
            for (j, x) in row.iter_mut().enumerate() {
                *x = if j == i { 0.0 } else { 1.0 / (n - 1) as f32 };
            }
            continue;
        }
        let p = &pu[r * dh..(r + 1) * dh];
        let mut max = f32::NEG_INFINITY;
        for j in 0..n {
            if ok[j] {
                row[j] = dot(p, &h[(base + j) * dh..(base + j + 1) * dh]);
                max = max.max(row[j]);
            }
        }
        let mut sum = 0.0f32;
        for j in 0..n {
            row[j] = if ok[j] {
                fast_math::exp(row[j] - max)
            } else {
                0.0
            };
            sum += row[j];
        }
        row.iter_mut().for_each(|x| *x /= sum);
    }

    let mut de_all = vec![0.0f32; rows * n]; // dL/de
    let mut d_obs = vec![0.0f32; rows * de];
    let mut d_int = vec![0.0f32; rows * de];
    let mut info_sum = 0.0f64;
    let mut w_v_grad = None;

    // L_info: z = e V, V = ō W_v.
    if w_info > 0.0 {
        let v = product(obs_embedding, small(&w.w_v, [de, de])); // [R, d_e]
        let mut dv = vec![0.0f32; rows * de];
        let (mut z, mut dz) = (vec![0.0; de], vec![0.0; de]);
        let (mut ls, mut lq, mut p, mut q) =
            (vec![0.0; de], vec![0.0; de], vec![0.0; de], vec![0.0; de]);
        for (base, _, r) in filled_rows(batch.filled, n) {
            let er = &e[r * n..(r + 1) * n];
            z.iter_mut().for_each(|x| *x = 0.0);
            for (j, &eij) in er.iter().enumerate() {
                let vj = &v[(base + j) * de..(base + j + 1) * de];
                z.iter_mut().zip(vj).for_each(|(x, y)| *x += eij * y);
            }
            let l = &batch.intention[r * de..(r + 1) * de];
            log_softmax_into(l, &mut ls, &mut p);
            log_softmax_into(&z, &mut lq, &mut q);
            let dl = &mut d_int[r * de..(r + 1) * de];
            let kl: f32 = match cfg.info_kl {
                InfoKl::StudentTeacher => {
                    let kl = dot(&p, &ls) - dot(&p, &lq);
                    for k in 0..de {
                        dl[k] = w_info * p[k] * ((ls[k] - lq[k]) - kl);
                        dz[k] = w_info * (q[k] - p[k]);
                    }
                    kl
                }
                InfoKl::TeacherStudent => {
                    let kl = dot(&q, &lq) - dot(&q, &ls);
                    for k in 0..de {
                        dz[k] = w_info * q[k] * ((lq[k] - ls[k]) - kl);
                        dl[k] = w_info * (p[k] - q[k]);
                    }
                    kl
                }
            };
            info_sum += kl as f64;
            // z_i = Σ_j e_ij V_j.
            for j in 0..n {
                let vj = &v[(base + j) * de..(base + j + 1) * de];
                de_all[r * n + j] += dot(&dz, vj);
                let dvj = &mut dv[(base + j) * de..(base + j + 1) * de];
                dvj.iter_mut().zip(&dz).for_each(|(x, y)| *x += er[j] * y);
            }
        }
        let dv = HostMatrix::row_major(&dv, rows, de); // [R, d_e]
        w_v_grad = Some(product(obs_embedding.transposed(), dv)); // [d_e, d_e]
        d_obs = product(dv, small(&w.w_v, [de, de]).transposed()); // [R, d_e]
    }

    // L_contra: c = f_ψ(rows of e), S' = c cᵀ, −log_softmax(S')_ii.
    let mut contra_sum = 0.0f64;
    let mut identity_grads = None;
    if let (true, Some([w1, b1, w2, b2])) = (w_contra > 0.0, &w.identity) {
        let m = if cfg.contra_partners_only { n - 1 } else { n };
        let x: Vec<f32> = if cfg.contra_partners_only {
            e.chunks_exact(n)
                .enumerate()
                .flat_map(|(r, row)| {
                    let i = r % n;
                    row.iter()
                        .enumerate()
                        .filter(move |(j, _)| *j != i)
                        .map(|(_, v)| *v)
                })
                .collect()
        } else {
            e.clone()
        }; // [R, m]
        let x = HostMatrix::row_major(&x, rows, m); // [R, m]
        let mut y1 = product(x, small(w1, [m, de])); // [R, d_e]
        for row in y1.chunks_exact_mut(de) {
            row.iter_mut().zip(b1).for_each(|(x, b)| *x += b);
        }
        let a1: Vec<f32> = y1.iter().map(|v| v.max(0.0)).collect(); // [R, d_e]
        let a1 = HostMatrix::row_major(&a1, rows, de);
        let mut c = product(a1, small(w2, [de, de])); // [R, d_e]
        for row in c.chunks_exact_mut(de) {
            row.iter_mut().zip(b2).for_each(|(x, b)| *x += b);
        }
        let mut dc = vec![0.0f32; rows * de];
        let (mut sim, mut dsim) = (vec![0.0f32; n * n], vec![0.0f32; n * n]);
        let (mut ls, mut soft) = (vec![0.0f32; n], vec![0.0f32; n]);
        for gi in 0..groups {
            if batch.filled[gi] == 0.0 {
                continue;
            }
            let base = gi * n;
            let cg = &c[base * de..(base + n) * de];
            for i in 0..n {
                for j in 0..n {
                    sim[i * n + j] = dot(&cg[i * de..(i + 1) * de], &cg[j * de..(j + 1) * de]);
                }
            }
            for i in 0..n {
                log_softmax_into(&sim[i * n..(i + 1) * n], &mut ls, &mut soft);
                contra_sum -= ls[i] as f64;
                for j in 0..n {
                    dsim[i * n + j] = w_contra * (soft[j] - if i == j { 1.0 } else { 0.0 });
                }
            }
            // dc_i = Σ_j (dS'_ij + dS'_ji) c_j
            for i in 0..n {
                let dci = &mut dc[(base + i) * de..(base + i + 1) * de];
                for j in 0..n {
                    let coef = dsim[i * n + j] + dsim[j * n + i];
                    let cj = &cg[j * de..(j + 1) * de];
                    dci.iter_mut().zip(cj).for_each(|(x, y)| *x += coef * y);
                }
            }
        }
        let db2 = col_sums(&dc, de);
        let dc = HostMatrix::row_major(&dc, rows, de); // [R, d_e]
        let dw2 = product(a1.transposed(), dc); // [d_e, d_e]
        let mut dy1 = product(dc, small(w2, [de, de]).transposed()); // [R, d_e]
        dy1.iter_mut().zip(&y1).for_each(|(d, y)| {
            *d = if *y > 0.0 { *d } else { 0.0 };
        });
        let db1 = col_sums(&dy1, de);
        let dy1 = HostMatrix::row_major(&dy1, rows, de); // [R, d_e]
        let dw1 = product(x.transposed(), dy1); // [m, d_e]
        let dx = product(dy1, small(w1, [m, de]).transposed()); // [R, m]
        for r in 0..rows {
            let i = r % n;
            let dxr = &dx[r * m..(r + 1) * m];
            let der = &mut de_all[r * n..(r + 1) * n];
            if cfg.contra_partners_only {
                let mut k = 0;
                for (j, d) in der.iter_mut().enumerate() {
                    if j != i {
                        *d += dxr[k];
                        k += 1;
                    }
                }
            } else {
                der.iter_mut().zip(dxr).for_each(|(d, v)| *d += v);
            }
        }
        identity_grads = Some([dw1, db1, dw2, db2]);
    }

    // Softmax backward → dS, then dPu_i = Σ_j dS_ij h_j.
    let mut dpu = vec![0.0f32; rows * dh];
    for (base, _, r) in filled_rows(batch.filled, n) {
        let er = &e[r * n..(r + 1) * n];
        let der = &de_all[r * n..(r + 1) * n];
        let ok = &allowed[r * n..(r + 1) * n];
        let mean = dot(er, der);
        let dp = &mut dpu[r * dh..(r + 1) * dh];
        for j in 0..n {
            if ok[j] {
                let ds = er[j] * (der[j] - mean);
                let hj = &h[(base + j) * dh..(base + j + 1) * dh];
                dp.iter_mut().zip(hj).for_each(|(x, y)| *x += ds * y);
            }
        }
    }
    let du = col_sums(&dpu, dh); // [d_h]
    let dg = product(h_t.transposed(), HostMatrix::row_major(&dpu, rows, dh)); // [d_h, d_h]
    Partial {
        d_obs,
        d_int,
        info_sum,
        contra_sum,
        w_v: w_v_grad,
        identity: identity_grads,
        dg,
        du,
    }
}

fn transpose(x: &[f32], r: usize, c: usize) -> Vec<f32> {
    let mut t = vec![0.0f32; r * c];
    for i in 0..r {
        for j in 0..c {
            t[j * r + i] = x[i * c + j];
        }
    }
    t
}

impl AuxOutput {
    /// Registers the teacher's and identity encoder's gradients in `grads` (plain device), as
    /// autodiff would have: `W_v` only with `L_info`, the identity encoder only with `L_contra`.
    pub fn register_grads(&self, modules: &ApsModules, grads: &mut GradientsParams, dev: &Device) {
        let g = &self.grads;
        let t = &modules.teacher;
        let t2 = |v: &[f32], dims: [usize; 2]| {
            Tensor::<2>::from_data(TensorData::new(v.to_vec(), dims), dev)
        };
        let t1 = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [v.len()]), dev);
        let linear = |grads: &mut GradientsParams, l: &Linear, w: &[f32], b: &[f32]| {
            grads.register(l.weight.id, t2(w, l.weight.dims()));
            if let Some(bias) = &l.bias {
                grads.register(bias.id, t1(b));
            }
        };
        linear(grads, &t.hidden_encoder, &g.w_zeta, &g.b_zeta);
        grads.register(t.w_q.id, t2(&g.w_q, t.w_q.dims()));
        grads.register(t.w_k.id, t2(&g.w_k, t.w_k.dims()));
        if let Some(wv) = &g.w_v {
            grads.register(t.w_v.id, t2(wv, t.w_v.dims()));
        }
        if let (Some(id), Some([w1, b1, w2, b2])) = (&modules.identity, &g.identity) {
            linear(grads, &id.layer_1, w1, b1);
            linear(grads, &id.layer_2, w2, b2);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aps::{ApsLossAccumulator, ApsVariant, IntentionEncoder};
    use crate::components::rng_state::rng_for;
    use burn::module::Module;
    use burn::tensor::Distribution;

    fn assert_close(name: &str, got: &[f32], want: &[f32]) {
        assert_eq!(got.len(), want.len(), "{name}: length");
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
        let worst = got
            .iter()
            .zip(want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst <= 1e-5 * scale + 1e-7,
            "{name}: max |Δ| {worst} (scale {scale})"
        );
    }

    /// The fused head against the autodiff reference (`ApsModules::step` + accumulator +
    /// `backward`): loss values, dL/dō, dL/dl and every parameter gradient.
    fn check(cfg: ApsConfig, dead: bool, seed: u64) {
        let device = Device::flex().autodiff();
        let plain = Device::flex();
        let (groups, n, d_o, dh) = (7, 4, 5, 6);
        let de = cfg.embed_dim;
        let rows = groups * n;
        let mut rng = rng_for(seed, 3);
        let enc = IntentionEncoder::new(d_o, de, &mut rng, &device);
        let modules = ApsModules::new(&cfg, n, dh, &mut rng, &device);
        let mut obs = (Tensor::<2>::random([rows, d_o], Distribution::Uniform(-1.0, 1.0), &plain))
            .host_values();
        if dead {
            // Group 1: agent 2 dead; group 4: every agent but 0 dead.
            for r in [n + 2, 4 * n + 1, 4 * n + 2, 4 * n + 3] {
                obs[r * d_o..(r + 1) * d_o]
                    .iter_mut()
                    .for_each(|v| *v = 0.0);
            }
        }
        let obs_t = Tensor::<2>::from_data(TensorData::new(obs.clone(), [rows, d_o]), &device);
        let (o_emb, l) = enc.forward(obs_t.clone());
        let (o_emb, l) = (o_emb.detach().require_grad(), l.detach().require_grad());
        let hidden = (Tensor::<2>::random([rows, dh], Distribution::Uniform(-1.0, 1.0), &plain))
            .host_values();
        let h = Tensor::<2>::from_data(TensorData::new(hidden.clone(), [rows, dh]), &device);
        let filled: Vec<f32> = (0..groups)
            .map(|g| if g == 5 { 0.0 } else { 1.0 })
            .collect();
        let filled_steps = filled.iter().sum::<f32>();
        let mask = Tensor::<1>::from_data(TensorData::new(filled.clone(), [groups]), &device);
        let dead_t = dead.then(|| crate::aps::dead_agents(obs_t.reshape([groups, n, d_o])));
        let step = modules.step(
            &cfg,
            h.reshape([groups, n, dh]),
            o_emb.clone().reshape([groups, n, de]),
            l.clone().reshape([groups, n, de]),
            mask,
            dead_t,
        );
        let mut acc = ApsLossAccumulator::new();
        acc.push(&step);
        let losses = acc.finish(&cfg, filled_steps, n);
        let weighted = losses.weighted.clone().unwrap();
        let mut grads = weighted.backward();
        let d_o_ref = o_emb.grad_remove(&mut grads).map(HostValues::host_values);
        let d_l_ref = l.grad_remove(&mut grads).map(HostValues::host_values);
        let ref_grads = GradientsParams::from_grads(grads, &modules);

        let batch = AuxBatch {
            hidden,
            obs_embedding: o_emb.detach().without_autodiff().host_values(),
            intention: l.detach().without_autodiff().host_values(),
            filled,
            dead: cfg.teacher_mask_dead.then(|| {
                obs.chunks_exact(d_o)
                    .map(|x| x.iter().all(|v| *v == 0.0))
                    .collect()
            }),
            filled_steps,
            n_agents: n,
        };
        let weights = AuxWeights::of(&modules);
        assert_eq!(
            row_pieces(groups, 1).len(),
            2,
            "the test covers both pieces"
        );
        let out = run(&cfg, &weights, batch.clone(), 2);
        // The pieces' sums do not depend on how many threads ran them.
        let one = run(&cfg, &weights, batch, 1);
        assert_eq!(
            (out.info, out.contra, &out.d_intention, &out.d_obs_embedding),
            (one.info, one.contra, &one.d_intention, &one.d_obs_embedding)
        );
        assert_eq!(format!("{:?}", out.grads), format!("{:?}", one.grads));
        let scalar = |t: &Option<Tensor<1>>| t.clone().map(|t| t.into_scalar::<f32>());
        for (name, got, want) in [
            ("info", out.info, scalar(&losses.info)),
            ("contra", out.contra, scalar(&losses.contra)),
            ("weighted", Some(out.weighted), scalar(&losses.weighted)),
        ] {
            assert_eq!(got.is_some(), want.is_some(), "{name}");
            if let (Some(g), Some(w)) = (got, want) {
                assert!((g - w).abs() <= 1e-5 * w.abs(), "{name}: {g} vs {w}");
            }
        }
        let zeros = vec![0.0; rows * de];
        assert_close(
            "dL/dl",
            &out.d_intention,
            d_l_ref.as_deref().unwrap_or(&zeros),
        );
        assert_close(
            "dL/dō",
            &out.d_obs_embedding,
            d_o_ref.as_deref().unwrap_or(&zeros),
        );
        let mut fused_grads = GradientsParams::new();
        out.register_grads(&modules, &mut fused_grads, &plain);
        struct Compare<'a> {
            got: &'a GradientsParams,
            want: &'a GradientsParams,
            count: usize,
        }
        impl burn::module::ModuleVisitor for Compare<'_> {
            fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                let got = self.got.get::<D>(p.id).map(HostValues::host_values);
                let want = self.want.get::<D>(p.id).map(HostValues::host_values);
                assert_eq!(
                    got.is_some(),
                    want.is_some(),
                    "gradient presence of {:?}",
                    p.id
                );
                if let (Some(g), Some(w)) = (got, want) {
                    assert_close(&format!("grad {:?}", p.id), &g, &w);
                    self.count += 1;
                }
            }
        }
        let mut cmp = Compare {
            got: &fused_grads,
            want: &ref_grads,
            count: 0,
        };
        modules.visit(&mut cmp);
        assert!(cmp.count >= 4, "only {} gradients compared", cmp.count);
    }

    #[test]
    fn fused_head_equals_autodiff_for_every_variant_and_option() {
        let base = ApsConfig {
            embed_dim: 8,
            ..ApsConfig::default()
        };
        for (k, variant) in ApsVariant::ALL.into_iter().enumerate() {
            check(base.with_variant(variant), false, k as u64);
        }
        let dead = ApsConfig {
            teacher_mask_dead: true,
            ..base
        };
        check(dead, true, 10);
        check(
            ApsConfig {
                info_kl: InfoKl::TeacherStudent,
                contra_partners_only: true,
                ..dead
            },
            true,
            11,
        );
        // Dead observations without dead masking: only the diagonal is masked.
        check(base, true, 12);
    }
}
