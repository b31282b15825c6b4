//! The GRU over a whole sequence with a hand-written backward pass (BPTT).
//!
//! The learner's hot loop is the recurrence: per step one `[R, H]·[H, 3H]` matmul and ~15
//! element-wise ops over `[R, H]`. Recorded op by op in burn's autodiff graph, that is ~1 000
//! graph nodes per update, a full-size zero tensor per `chunk` in backward and scalar `libm`
//! `tanhf`/`expf` for every gate. Here the recurrence runs on plain buffers instead: the per-step
//! matmuls call flex's gemm directly with flex's arguments (burn's bits without a tensor round
//! trip per step: `HostMatrix`), the gates are one fused loop with vectorisable `exp`/`tanh`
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
use super::step_rows::StepRows;
use crate::host_gemm::HostMatrix;
use crate::host_values::HostValues;

/// Everything the backward pass needs from the forward pass.
#[derive(Debug, Clone)]
pub struct GruTape {
    /// Rows per step R (episodes × agents).
    pub rows: usize,
    /// Hidden size H.
    pub hidden: usize,
    /// Steps S.
    pub steps: usize,
    /// The rows that ran at each step.
    pub live: StepRows,
    /// `[R, H]`: the initial state.
    pub h0: Vec<f32>,
    /// `[S, R, H]`: the output of every step (`h_1 … h_S`).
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
        &self.h
    }

    /// [`outputs`](Self::outputs), moved out.
    pub fn into_outputs(self) -> Vec<f32> {
        self.h
    }

    /// The state step `s` starts from, `[R, H]`: `h_0` at 0, else the output of step `s − 1`.
    fn h_prev(&self, s: usize) -> &[f32] {
        let step_len = self.rows * self.hidden;
        match s {
            0 => &self.h0,
            _ => &self.h[(s - 1) * step_len..s * step_len],
        }
    }
}

/// Gradients of a sequence loss with respect to the GRU's inputs and recurrent weights.
#[derive(Debug, Clone)]
pub struct GruGrads {
    /// `dL/dgi` of the live rows, `[L, 3H]` flattened in the packed layout of the forward's
    /// `gi` (feed it back into the input projection's graph).
    pub gi: Vec<f32>,
    /// `dL/dW_hh`, `[H, 3H]`.
    pub w_hh: Tensor<2>,
    /// `dL/db_hh`, `[3H]`.
    pub b_hh: Tensor<1>,
}

/// Runs the recurrence from `h_0 = 0`, the rows split over `threads` threads (rows are
/// independent in a GRU, so every split gives bit-identical results; tested).
///
/// `record` keeps the gates for [`backward`]; without it only `h` is filled (target networks).
///
/// Only the live rows of every step run ([`StepRows`]; the matmul rounded up to whole 16-row
/// blocks): the others keep `h = 0` and are never read by a live row, since a row that stops
/// being live does not become live again. `gi` holds the live rows only, in the packed layout
/// ([`StepRows::pack`]; with [`StepRows::full`] that is the plain `[S, R, 3H]`); `h` and the
/// recorded gates are padded, `[S, R, H]`.
///
/// # Shapes
/// - `gi`: `[L, 3H]` flattened (L = `step_rows.total_live()`), `w_hh`: `[H, 3H]` (plain
///   device), `b_hh`: `[3H]`
pub fn forward(
    gi: &[f32],
    w_hh: &Tensor<2>,
    b_hh: &[f32],
    step_rows: &StepRows,
    record: bool,
    threads: usize,
) -> GruTape {
    forward_from(gi, w_hh, b_hh, step_rows, record, threads, None)
}

/// [`forward`] from the initial state `h0` (`[R, H]`; `None`: zeros), e.g. a sequence chunk
/// that starts inside an episode. [`backward`] then treats `h0` as a constant.
#[allow(clippy::too_many_arguments)]
pub fn forward_from(
    gi: &[f32],
    w_hh: &Tensor<2>,
    b_hh: &[f32],
    step_rows: &StepRows,
    record: bool,
    threads: usize,
    h0: Option<&[f32]>,
) -> GruTape {
    let (rows, steps) = (step_rows.rows(), step_rows.steps());
    let [hidden, three_h] = w_hh.dims();
    assert_eq!(three_h, 3 * hidden, "W_hh must be [H, 3H]");
    assert_eq!(
        gi.len(),
        step_rows.total_live() * three_h,
        "gi must be the live rows, [L, 3H]"
    );
    assert_eq!(b_hh.len(), three_h, "b_hh must be [3H]");
    let step_len = rows * hidden;
    let mut h0 = match h0 {
        Some(h0) => {
            assert_eq!(h0.len(), step_len, "h0 must be [R, H]");
            h0.to_vec()
        }
        None => vec![0.0f32; step_len],
    };
    let mut h = vec![0.0f32; steps * step_len];
    let cap = if record { steps * step_len } else { 0 };
    let (mut r, mut z, mut n, mut gh_n) = (
        vec![0.0f32; cap],
        vec![0.0f32; cap],
        vec![0.0f32; cap],
        vec![0.0f32; cap],
    );
    let parts = row_parts(rows, threads);
    let mut jobs: Vec<ForwardRows<'_>> = parts
        .iter()
        .map(|range| ForwardRows {
            range: range.clone(),
            h: Vec::new(),
            gates: Vec::new(),
        })
        .collect();
    let h0_parts = split_steps(&mut h0, &parts, hidden);
    let h_parts = split_steps(&mut h, &parts, hidden);
    for ((job, first), outputs) in jobs.iter_mut().zip(h0_parts).zip(h_parts) {
        job.h = first.into_iter().chain(outputs).collect();
    }
    if record {
        let mut gate_parts: Vec<Vec<[&mut [f32]; 4]>> = parts.iter().map(|_| Vec::new()).collect();
        let split = [&mut r, &mut z, &mut n, &mut gh_n].map(|buf| split_steps(buf, &parts, hidden));
        let [sr, sz, sn, sg] = split;
        for (p, (((r, z), n), g)) in sr.into_iter().zip(sz).zip(sn).zip(sg).enumerate() {
            gate_parts[p] = r
                .into_iter()
                .zip(z)
                .zip(n)
                .zip(g)
                .map(|(((r, z), n), g)| [r, z, n, g])
                .collect();
        }
        for (job, gates) in jobs.iter_mut().zip(gate_parts) {
            job.gates = gates;
        }
    }
    let w_host = w_hh.clone().host_values(); // [H, 3H]
    let w = HostMatrix::row_major(&w_host, hidden, three_h);
    let offsets = step_rows.offsets();
    run_parts(jobs, |job| job.run(gi, &offsets, w, b_hh, step_rows));
    GruTape {
        rows,
        hidden,
        steps,
        live: step_rows.clone(),
        h0,
        h,
        r,
        z,
        n,
        gh_n,
    }
}

/// Rows per block of a split: parts start on multiples of this, so each part's rows meet the
/// per-step matmul in the same 16-row tiles as in the unsplit matrix (gemm's f32 microkernel
/// is 16 rows tall on AVX2/AVX-512) and every split gives the same bits.
const ROW_BLOCK: usize = 16;

/// How many rows of the part `range` run at a step whose first `live` rows (of all) are live,
/// counted from the part's start: none when none of its rows is live, else its live rows
/// rounded up to whole [`ROW_BLOCK`]s and at least two of them (as [`row_parts`] cuts parts),
/// at most the part. So a live row meets its matmul in the same tiles, and gets the same bits,
/// for any split and any number of live rows.
fn rows_to_run(range: &std::ops::Range<usize>, live: usize) -> usize {
    if live <= range.start {
        return 0;
    }
    (live - range.start)
        .next_multiple_of(ROW_BLOCK)
        .max(2 * ROW_BLOCK)
        .min(range.len())
}

/// How many of the part `range`'s rows are live at a step whose first `live` rows are: the
/// rows whose gates run (the matmul runs [`rows_to_run`]).
fn live_in_part(range: &std::ops::Range<usize>, live: usize) -> usize {
    live.clamp(range.start, range.end) - range.start
}

/// Runs `run` on every job: the first on this thread, the others on the kept helper threads
/// ([`crate::helper_threads::on_pieces`]), all finished before returning.
fn run_parts<J: Send>(jobs: Vec<J>, run: impl Fn(J) + Sync) {
    crate::helper_threads::on_pieces(jobs, run);
}

/// Contiguous row ranges, at most one per thread, each at least two [`ROW_BLOCK`]s and a whole
/// number of them except the last (none empty; fewer than `threads` when rows are few). gemm
/// picks other blockings for a single 16-row tile, so parts never get that small.
fn row_parts(rows: usize, threads: usize) -> Vec<std::ops::Range<usize>> {
    let blocks = rows.div_ceil(ROW_BLOCK);
    let parts = threads.clamp(1, (blocks / 2).max(1));
    (0..parts)
        .map(|p| {
            let start = (blocks * p / parts * ROW_BLOCK).min(rows);
            let end = (blocks * (p + 1) / parts * ROW_BLOCK).min(rows);
            start..end
        })
        .filter(|r| !r.is_empty())
        .collect()
}

/// For each row range, the per-step slices of a `[steps, R, width]` buffer that hold its rows
/// (disjoint, so each range can be written by its own thread).
fn split_steps<'a>(
    buf: &'a mut [f32],
    parts: &[std::ops::Range<usize>],
    width: usize,
) -> Vec<Vec<&'a mut [f32]>> {
    let rows = parts.last().map_or(0, |r| r.end);
    let mut out: Vec<Vec<&'a mut [f32]>> = parts.iter().map(|_| Vec::new()).collect();
    if rows == 0 {
        return out;
    }
    for step in buf.chunks_mut(rows * width) {
        let mut rest = step;
        for (p, range) in parts.iter().enumerate() {
            let (mine, tail) = rest.split_at_mut(range.len() * width);
            out[p].push(mine);
            rest = tail;
        }
    }
    out
}

/// One thread's rows of the forward recurrence.
struct ForwardRows<'a> {
    range: std::ops::Range<usize>,
    /// `[S + 1]` slices of `[rows, H]`.
    h: Vec<&'a mut [f32]>,
    /// `[S]` × (r, z, n, gh_n) slices of `[rows, H]`; empty without recording.
    gates: Vec<[&'a mut [f32]; 4]>,
}

impl ForwardRows<'_> {
    /// `gi` packed (`[L, 3H]`), `offsets` its steps' first rows ([`StepRows::offsets`]).
    fn run(
        mut self,
        gi: &[f32],
        offsets: &[usize],
        w_hh: HostMatrix<'_>,
        b_hh: &[f32],
        step_rows: &StepRows,
    ) {
        let (hidden, three_h) = (w_hh.rows, w_hh.cols);
        let mut scratch = [(); 4].map(|_| vec![0.0f32; hidden]);
        let mut gh = vec![0.0f32; self.range.len() * three_h]; // [m, 3H], rewritten every step
        let arch = pulp::Arch::new();
        for s in 0..step_rows.steps() {
            let m = rows_to_run(&self.range, step_rows.live(s));
            if m == 0 {
                continue;
            }
            // The matmul over whole blocks (the same tiles, so the same bits, for any split),
            // the gates over the live rows only: the others keep h = 0.
            let k = live_in_part(&self.range, step_rows.live(s));
            let (done, rest) = self.h.split_at_mut(s + 1);
            let h_prev: &[f32] = &done[s][..m * hidden]; // [m, H]
            let h_next = &mut rest[0][..k * hidden]; // [k, H]
            let gh = &mut gh[..m * three_h]; // [m, 3H]
            w_hh.left_multiply(h_prev, m, gh);
            let first = offsets[s] + self.range.start;
            let gi_s = &gi[first * three_h..(first + k) * three_h]; // [k, 3H]
            let (gh, h_prev) = (&gh[..k * three_h], &h_prev[..k * hidden]);
            arch.dispatch(ForwardGates {
                gi: gi_s,
                gh,
                b_hh,
                h_prev,
                h_next,
                gates: self.gates.get_mut(s),
                scratch: &mut scratch,
            });
        }
    }
}

/// One step's gates of a block of rows, as a [`pulp::WithSimd`] operation: `pulp::Arch::dispatch`
/// compiles [`gru_gates`] (inlined) for the widest vector unit the CPU has (AVX-512F / AVX2 /
/// the baseline). The bits are the same on every one: Rust never contracts `a * b + c` into an
/// FMA, so each lane does the scalar code's operations.
///
/// # Shapes (`m` rows)
/// - `gi`, `gh`: `[m, 3H]`; `b_hh`: `[3H]`; `h_prev`, `h_next`: `[m, H]`
/// - `gates`: this step's recorded (r, z, n, gh_n), each `[rows, H]` of the block; without
///   recording the gates go to `scratch` (four `[H]` buffers)
struct ForwardGates<'a, 'g> {
    gi: &'a [f32],
    gh: &'a [f32],
    b_hh: &'a [f32],
    h_prev: &'a [f32],
    h_next: &'a mut [f32],
    gates: Option<&'a mut [&'g mut [f32]; 4]>,
    scratch: &'a mut [Vec<f32>; 4],
}

impl pulp::WithSimd for ForwardGates<'_, '_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        let hidden = self.b_hh.len() / 3;
        let three_h = 3 * hidden;
        let m = self.h_prev.len() / hidden;
        let mut gates = self.gates;
        for k in 0..m {
            let (g3, h1) = (k * three_h..(k + 1) * three_h, k * hidden..(k + 1) * hidden);
            let (gi, gh) = (&self.gi[g3.clone()], &self.gh[g3]);
            let hp = &self.h_prev[h1.clone()];
            let hn = &mut self.h_next[h1.clone()];
            match gates.as_deref_mut() {
                Some([r, z, n, ghn]) => gru_gates(
                    gi,
                    gh,
                    self.b_hh,
                    hp,
                    hn,
                    (
                        &mut r[h1.clone()],
                        &mut z[h1.clone()],
                        &mut n[h1.clone()],
                        &mut ghn[h1],
                    ),
                ),
                None => {
                    let [r, z, n, ghn] = &mut *self.scratch;
                    gru_gates(gi, gh, self.b_hh, hp, hn, (r, z, n, ghn));
                }
            }
        }
    }
}

/// One GRU step for `m` rows from their input gates and products, with the learner's gates
/// (the vector unit's [`fast_math`](super::fast_math), as every step of [`forward`]): the
/// runner's acting step ([`super::acting_net`]) runs the learner's arithmetic through it.
///
/// # Shapes
/// - `gi` (with `b_ih`), `gh` (`h_prev · W_hh`, without `b_hh`): `[m, 3H]`; `b_hh`: `[3H]`;
///   `h_prev`, `h_next`: `[m, H]`
pub(crate) fn step_gates(
    gi: &[f32],
    gh: &[f32],
    b_hh: &[f32],
    h_prev: &[f32],
    h_next: &mut [f32],
    scratch: &mut [Vec<f32>; 4],
) {
    let hidden = b_hh.len() / 3;
    assert_eq!(gi.len(), gh.len(), "gi and gh must both be [m, 3H]");
    assert_eq!(gi.len() / 3, h_prev.len(), "h_prev must be [m, H]");
    assert_eq!(h_prev.len(), h_next.len(), "h_next must be [m, H]");
    for buf in scratch.iter_mut() {
        buf.resize(hidden, 0.0);
    }
    pulp::Arch::new().dispatch(ForwardGates {
        gi,
        gh,
        b_hh,
        h_prev,
        h_next,
        gates: None,
        scratch,
    });
}

/// One row of gates (written so that the loops vectorise).
///
/// # Shapes
/// - `gi`, `gh`, `b_hh`: `[3H]`; `h_prev`, `h_next` and the four gate buffers: `[H]`
#[inline(always)]
fn gru_gates(
    gi: &[f32],
    gh: &[f32],
    b_hh: &[f32],
    h_prev: &[f32],
    h_next: &mut [f32],
    (r, z, n, ghn): (&mut [f32], &mut [f32], &mut [f32], &mut [f32]),
) {
    let hd = h_prev.len();
    // Every slice cut to exactly `hd`, so that the loops have no bounds checks and vectorise.
    let (gi_r, gi_z, gi_n) = (&gi[..hd], &gi[hd..2 * hd], &gi[2 * hd..3 * hd]);
    let (gh_r, gh_z, gh_n) = (&gh[..hd], &gh[hd..2 * hd], &gh[2 * hd..3 * hd]);
    let (b_r, b_z, b_n) = (&b_hh[..hd], &b_hh[hd..2 * hd], &b_hh[2 * hd..3 * hd]);
    let (h_next, r, z, n, ghn) = (
        &mut h_next[..hd],
        &mut r[..hd],
        &mut z[..hd],
        &mut n[..hd],
        &mut ghn[..hd],
    );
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

/// BPTT through a recorded sequence, the rows split over `threads` threads (bit-identical for
/// every split: the per-row recurrence is independent and `dW_hh` is one matmul at the end).
///
/// # Shapes
/// - `dh_out`: `[S, R, H]` flattened, `dL/dh_t` for the output of every step (the loss's
///   direct dependence; the recurrence's part is added here)
/// - `w_hh`: `[H, 3H]` (the weights the forward ran with, plain device)
pub fn backward(tape: &GruTape, dh_out: &[f32], w_hh: &Tensor<2>, threads: usize) -> GruGrads {
    let (rows, hd, steps) = (tape.rows, tape.hidden, tape.steps);
    let three_h = 3 * hd;
    let step_len = rows * hd;
    assert!(
        !tape.r.is_empty() || steps == 0,
        "forward ran without record"
    );
    assert_eq!(dh_out.len(), steps * step_len, "dh_out must be [S, R, H]");
    let device = w_hh.device();
    let w_host = w_hh.clone().host_values(); // [H, 3H]
    let w_t = HostMatrix::row_major(&w_host, hd, three_h).transposed(); // [3H, H]
    let live = tape.live.total_live();
    let mut dgi = vec![0.0f32; live * three_h]; // [L, 3H], packed
    let mut dgh = vec![0.0f32; live * three_h]; // [L, 3H], packed
    let parts = row_parts(rows, threads);
    let jobs: Vec<BackwardRows<'_>> = parts
        .iter()
        .cloned()
        .zip(split_packed(&mut dgi, &parts, &tape.live, three_h))
        .zip(split_packed(&mut dgh, &parts, &tape.live, three_h))
        .map(|((range, dgi), dgh)| BackwardRows { range, dgi, dgh })
        .collect();
    run_parts(jobs, |job| job.run(tape, dh_out, w_t));
    // dW_hh = Σ_s h_{s}ᵀ dgh_s over the live rows: one [H, L]·[L, 3H] matmul (the other
    // rows' dgh is zero); db_hh = Σ rows of dgh.
    let mut h_prev_live = Vec::with_capacity(live * hd); // [L, H]: h_0 … h_{S−1}, packed
    for s in 0..steps {
        h_prev_live.extend_from_slice(&tape.h_prev(s)[..tape.live.live(s) * hd]);
    }
    let h_prev_all = Tensor::<2>::from_data(TensorData::new(h_prev_live, [live, hd]), &device);
    let dgh_t = Tensor::<2>::from_data(TensorData::new(dgh, [live, three_h]), &device); // [L, 3H]
    let w_grad = h_prev_all.transpose().matmul(dgh_t.clone()); // [H, 3H]
    let b_grad = dgh_t.sum_dim(0).reshape([three_h]); // [3H]
    GruGrads {
        gi: dgi,
        w_hh: w_grad,
        b_hh: b_grad,
    }
}

/// For each row range, the per-step slices of a packed `[L, width]` buffer ([`StepRows::pack`])
/// that hold its live rows (disjoint, so each range can be written by its own thread; empty
/// where none of its rows is live).
fn split_packed<'a>(
    buf: &'a mut [f32],
    parts: &[std::ops::Range<usize>],
    step_rows: &StepRows,
    width: usize,
) -> Vec<Vec<&'a mut [f32]>> {
    let mut out: Vec<Vec<&'a mut [f32]>> = parts.iter().map(|_| Vec::new()).collect();
    let mut rest = buf;
    for s in 0..step_rows.steps() {
        for (p, range) in parts.iter().enumerate() {
            let k = live_in_part(range, step_rows.live(s));
            let (mine, tail) = std::mem::take(&mut rest).split_at_mut(k * width);
            out[p].push(mine);
            rest = tail;
        }
    }
    debug_assert!(rest.is_empty(), "the parts cover every live row");
    out
}

/// One thread's rows of the backward recurrence.
struct BackwardRows<'a> {
    range: std::ops::Range<usize>,
    /// `[S]` slices of this part's live rows of the packed `dgi`, `[k_s, 3H]`.
    dgi: Vec<&'a mut [f32]>,
    /// `[S]` slices of this part's live rows of the packed `dgh`, `[k_s, 3H]`.
    dgh: Vec<&'a mut [f32]>,
}

impl BackwardRows<'_> {
    fn run(mut self, tape: &GruTape, dh_out: &[f32], w_t: HostMatrix<'_>) {
        let (rows, hd, steps) = (tape.rows, tape.hidden, tape.steps);
        let step_len = rows * hd;
        let three_h = 3 * hd;
        let mut carry = vec![0.0f32; self.range.len() * hd]; // dL/dh_{s+1} via the recurrence, [m, H]
        let mut via_w = vec![0.0f32; self.range.len() * hd]; // dgh_s · W_hhᵀ, [m, H]
                                                             // This step's dgh, [m, 3H]: rows past the live ones are never written (they stay zero,
                                                             // as a row not live at s is not live at any later step).
        let mut dgh = vec![0.0f32; self.range.len() * three_h];
        let arch = pulp::Arch::new();
        for s in (0..steps).rev() {
            // The rows the forward's matmul ran (a row not live at s is not live later either,
            // so its carry is still zero when it first runs here), the gates of the live ones.
            let m = rows_to_run(&self.range, tape.live.live(s));
            if m == 0 {
                continue;
            }
            let k = live_in_part(&self.range, tape.live.live(s));
            let at = s * step_len;
            let h_prev = tape.h_prev(s); // [R, H]
            arch.dispatch(BackwardGates {
                hidden: hd,
                first_row: self.range.start,
                r: &tape.r[at..at + step_len],
                z: &tape.z[at..at + step_len],
                n: &tape.n[at..at + step_len],
                gh_n: &tape.gh_n[at..at + step_len],
                h_prev,
                dh_out: &dh_out[at..at + step_len],
                carry: &mut carry[..k * hd],
                dgi: &mut self.dgi[s][..],
                dgh: &mut dgh[..k * three_h],
            });
            self.dgh[s].copy_from_slice(&dgh[..k * three_h]);
            if s > 0 {
                let via_w = &mut via_w[..m * hd];
                w_t.left_multiply(&dgh[..m * three_h], m, via_w); // [m, H]
                for (c, v) in carry.iter_mut().zip(via_w.iter()) {
                    *c += v;
                }
            }
        }
    }
}

/// One step of the gates' backward for a block of rows, dispatched like [`ForwardGates`] (the
/// same bits on every vector unit).
///
/// # Shapes (`m` rows from `first_row`, `R` rows in all)
/// - `r`, `z`, `n`, `gh_n`, `h_prev`, `dh_out`: `[R, H]` of this step
/// - `carry`: `[m, H]`, dL/dh of the block's next step in, its direct path to h_prev out
///   (`m`: the block's live rows)
/// - `dgi`, `dgh`: `[m, 3H]`, written
struct BackwardGates<'a> {
    hidden: usize,
    first_row: usize,
    r: &'a [f32],
    z: &'a [f32],
    n: &'a [f32],
    gh_n: &'a [f32],
    h_prev: &'a [f32],
    dh_out: &'a [f32],
    carry: &'a mut [f32],
    dgi: &'a mut [f32],
    dgh: &'a mut [f32],
}

impl pulp::WithSimd for BackwardGates<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        let hd = self.hidden;
        let three_h = 3 * hd;
        let m = self.carry.len() / hd;
        for k in 0..m {
            let o = (self.first_row + k) * hd;
            let g = k * three_h;
            let (dgi_r, rest) = self.dgi[g..g + three_h].split_at_mut(hd);
            let (dgi_z, dgi_n) = rest.split_at_mut(hd);
            let (dgh_r, rest) = self.dgh[g..g + three_h].split_at_mut(hd);
            let (dgh_z, dgh_n) = rest.split_at_mut(hd);
            let r = &self.r[o..o + hd];
            let z = &self.z[o..o + hd];
            let n = &self.n[o..o + hd];
            let ghn = &self.gh_n[o..o + hd];
            let hp = &self.h_prev[o..o + hd];
            let dh_ext = &self.dh_out[o..o + hd];
            let c = &mut self.carry[k * hd..(k + 1) * hd];
            // Every slice re-cut to exactly `hd`, so that the loop has no bounds checks and
            // vectorises.
            let (dgi_r, dgi_z, dgi_n) = (&mut dgi_r[..hd], &mut dgi_z[..hd], &mut dgi_n[..hd]);
            let (dgh_r, dgh_z, dgh_n) = (&mut dgh_r[..hd], &mut dgh_z[..hd], &mut dgh_n[..hd]);
            let (r, z, n, ghn, hp, dh_ext) = (
                &r[..hd],
                &z[..hd],
                &n[..hd],
                &ghn[..hd],
                &hp[..hd],
                &dh_ext[..hd],
            );
            for j in 0..hd {
                let dh = dh_ext[j] + c[j];
                // h' = n + z (h − n)
                let dn = dh * (1.0 - z[j]);
                let dz = dh * (hp[j] - n[j]);
                c[j] = dh * z[j]; // direct path to h_prev; the W_hh path is added by the caller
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
    }
}

/// The plain-device recurrent weights of a GRU's hidden linear: `W_hh` `[H, 3H]` and `b_hh`
/// `[3H]` (zeros without a bias).
pub fn hidden_weights(hh: &Linear) -> (Tensor<2>, Vec<f32>) {
    let w = hh.weight.val().detach().without_autodiff(); // [H, 3H]
    let b = match &hh.bias {
        Some(b) => b.val().detach().without_autodiff().host_values(),
        None => vec![0.0; w.dims()[1]],
    };
    (w, b)
}

/// The hidden states of `agent`'s GRU over the steps of `step_rows` (their live rows; the
/// others are 0), without gradient, the rows split over `threads` threads: `gi_all`
/// `[L, 3H]` (the live rows, packed as [`forward`] reads them; plain device) → `[S·R, H]`.
pub fn hidden_states(
    agent: &RnnAgent,
    gi_all: Tensor<2>,
    step_rows: &StepRows,
    threads: usize,
) -> Tensor<2> {
    let device = gi_all.device();
    let gi = gi_all.host_values();
    hidden_states_of(agent, &gi, step_rows, threads, &device)
}

/// [`hidden_states`] of input gates already on the host (`gi` `[L, 3H]` flattened), onto
/// `device`.
pub fn hidden_states_of(
    agent: &RnnAgent,
    gi: &[f32],
    step_rows: &StepRows,
    threads: usize,
    device: &Device,
) -> Tensor<2> {
    let (w_hh, b_hh) = hidden_weights(&agent.rnn.hh);
    let tape = forward(gi, &w_hh, &b_hh, step_rows, false, threads);
    let rows = step_rows.steps() * step_rows.rows();
    Tensor::<2>::from_data(
        TensorData::new(tape.into_outputs(), [rows, agent.hidden_dim]),
        device,
    )
}

/// The online recurrence of the learner's fast path, between its forward and backward pass:
/// the GRU input gates stay in the input graph, the hidden states are the head graph's leaf.
#[derive(Debug)]
pub struct Recurrence {
    /// GRU input gates of the live rows, in the input graph, `[L, 3H]` (`None` when the
    /// caller back-propagates the input side itself: [`forward_plain`](Self::forward_plain)).
    gi_all: Option<Tensor<2>>,
    /// Hidden states as the head graph's leaf, `[steps·rows, H]` on `ad`, made on the first
    /// [`hidden`](Self::hidden) (a head on plain buffers never asks for it).
    h_leaf: std::sync::OnceLock<Tensor<2>>,
    ad: Device,
    hidden_dim: usize,
    tape: GruTape,
    /// `[H, 3H]`, plain.
    w_hh: Tensor<2>,
    /// Threads of the BPTT.
    threads: usize,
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
    /// Runs `agent`'s GRU over `gi_all` `[L, 3H]` (the live rows of `step_rows`, packed as
    /// [`forward`] reads them; autodiff device) on plain buffers,
    /// forward and (later) backward on `threads` threads; the hidden states become a new leaf
    /// on `ad` ([`hidden`](Self::hidden)).
    pub fn forward(
        agent: &RnnAgent,
        gi_all: Tensor<2>,
        step_rows: &StepRows,
        threads: usize,
        ad: &Device,
    ) -> Self {
        Self::forward_from(agent, gi_all, step_rows, threads, ad, None)
    }

    /// [`forward`](Self::forward) from the initial hidden state `h0` (`[rows, H]`, a constant:
    /// no gradient flows into it; `None`: zeros).
    pub fn forward_from(
        agent: &RnnAgent,
        gi_all: Tensor<2>,
        step_rows: &StepRows,
        threads: usize,
        ad: &Device,
        h0: Option<&[f32]>,
    ) -> Self {
        let gi = gi_all.clone().detach().without_autodiff();
        let gi = gi.host_values();
        let mut recurrence = Self::forward_plain(agent, &gi, step_rows, threads, ad, h0);
        recurrence.gi_all = Some(gi_all);
        recurrence
    }

    /// [`forward_from`](Self::forward_from) for input gates `gi` `[L, 3H]` (flattened,
    /// plain): [`backward_to_gates`](Self::backward_to_gates) or
    /// [`backward_from_hidden`](Self::backward_from_hidden) then hands back `dL/dgi` for the
    /// caller's own input-side backward.
    pub fn forward_plain(
        agent: &RnnAgent,
        gi: &[f32],
        step_rows: &StepRows,
        threads: usize,
        ad: &Device,
        h0: Option<&[f32]>,
    ) -> Self {
        let (w_hh, b_hh) = hidden_weights(&agent.rnn.hh); // [H, 3H], [3H]
        let tape = forward_from(gi, &w_hh, &b_hh, step_rows, true, threads, h0);
        Self {
            gi_all: None,
            h_leaf: std::sync::OnceLock::new(),
            ad: ad.clone(),
            hidden_dim: agent.hidden_dim,
            tape,
            w_hh,
            threads,
        }
    }

    /// The hidden states `[steps·rows, H]`, the head graph's leaf.
    pub fn hidden(&self) -> Tensor<2> {
        self.h_leaf
            .get_or_init(|| {
                let values = self.tape.outputs().to_vec();
                let rows = values.len() / self.hidden_dim;
                Tensor::<2>::from_data(TensorData::new(values, [rows, self.hidden_dim]), &self.ad)
                    .require_grad() // [steps·rows, H]
            })
            .clone()
    }

    /// The hidden states' values, `[steps·rows, H]` flattened (`h_1 … h_S`).
    pub fn tape_hidden(&self) -> &[f32] {
        self.tape.outputs()
    }

    /// The gradient of `head_loss + input_loss` over `module`'s parameters, through the head
    /// graph, the hand-written BPTT and the input graph (`Σ gi ⊙ dL/dgi` back-propagates the
    /// chain rule into the input side, together with `input_loss`, which is asked for only after
    /// the BPTT so that a helper thread can compute it meanwhile); `hh` is the GRU's hidden
    /// linear inside `module`. The caller merges the two halves.
    ///
    /// # Panics
    /// If the recurrence was built by [`forward_plain`](Self::forward_plain) (it has no input
    /// graph: use [`backward_to_gates`](Self::backward_to_gates)).
    pub fn backward<M: Module>(
        mut self,
        head_loss: &Tensor<1>,
        input_loss: impl FnOnce() -> Option<Tensor<1>>,
        module: &M,
        hh: &Linear,
        plain: &Device,
    ) -> RecurrenceGrads {
        let gi_all = self
            .gi_all
            .take()
            .expect("Recurrence::backward needs the input graph (built by forward_from)");
        let (head, d_gates) = self.backward_to_gates(head_loss, module, hh);
        let [rows, three_h] = gi_all.dims();
        let dgi = Tensor::<2>::from_data(TensorData::new(d_gates, [rows, three_h]), plain);
        let surrogate = (gi_all * dgi).sum(); // [1]
        let surrogate = match input_loss() {
            Some(aux) => surrogate + aux,
            None => surrogate,
        };
        let inputs = GradientsParams::from_grads(surrogate.backward(), module);
        RecurrenceGrads { head, inputs }
    }

    /// The gradient of `head_loss` over `module`'s parameters through the head graph and the
    /// hand-written BPTT (`W_hh`, `b_hh` included; `hh` is the GRU's hidden linear inside
    /// `module`), and `dL/dgi` `[L, 3H]` flattened (packed as `gi`) for the input side.
    pub fn backward_to_gates<M: Module>(
        self,
        head_loss: &Tensor<1>,
        module: &M,
        hh: &Linear,
    ) -> (GradientsParams, Vec<f32>) {
        let mut head = head_loss.backward();
        let dh = self
            .h_leaf
            .get()
            .and_then(|leaf| leaf.grad_remove(&mut head))
            .map(|g| g.host_values())
            .unwrap_or_else(|| vec![0.0; self.tape.outputs().len()]); // [steps·rows, H]
        let mut head = GradientsParams::from_grads(head, module);
        let d_gates = self.backward_from_hidden(&dh, hh, &mut head);
        (head, d_gates)
    }

    /// The BPTT from `dL/dh` `[steps·rows, H]` (flattened, the layout of
    /// [`tape_hidden`](Self::tape_hidden)) given by the caller's own head backward: `W_hh`'s and
    /// `b_hh`'s gradients are added to `grads` under `hh`'s ids, and `dL/dgi` `[L, 3H]` (packed)
    /// comes back.
    pub fn backward_from_hidden(
        self,
        dh: &[f32],
        hh: &Linear,
        grads: &mut GradientsParams,
    ) -> Vec<f32> {
        let g = backward(&self.tape, dh, &self.w_hh, self.threads);
        grads.register(hh.weight.id, g.w_hh);
        if let Some(bias) = &hh.bias {
            grads.register(bias.id, g.b_hh);
        }
        g.gi
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agents::GruCell;
    use crate::components::rng_state::rng_for;
    use rand::Rng;

    use crate::test_support::max_abs_diff;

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
        case_sized(seed, 3, 5, 4)
    }

    fn case_sized(seed: u64, rows: usize, steps: usize, hidden: usize) -> Case {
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
        let b = cell
            .hh
            .bias
            .as_ref()
            .unwrap()
            .val()
            .without_autodiff()
            .host_values();
        (w, b)
    }

    #[test]
    fn forward_matches_the_burn_cell() {
        let c = case(1);
        let device = Device::flex().autodiff();
        let (w, b) = plain_weights(&c.cell);
        let tape = forward(&c.gi, &w, &b, &StepRows::full(c.rows, c.steps), false, 1);
        let three_h = 3 * c.hidden;
        let mut h = Tensor::<2>::zeros([c.rows, c.hidden], &device);
        let mut expected = vec![];
        for s in 0..c.steps {
            let gi = c.gi[s * c.rows * three_h..(s + 1) * c.rows * three_h].to_vec();
            let gi = Tensor::from_data(TensorData::new(gi, [c.rows, three_h]), &device);
            h = c.cell.forward_from_input_gates(gi, h);
            expected.extend(h.clone().host_values());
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
            let want_gi = gi_leaf.grad(&grads).unwrap().host_values();
            let want_w = cell.hh.weight.val().grad(&grads).unwrap().host_values();
            let want_b = cell
                .hh
                .bias
                .as_ref()
                .unwrap()
                .val()
                .grad(&grads)
                .unwrap()
                .host_values();

            let (w, b) = plain_weights(&c.cell);
            let tape = forward(&c.gi, &w, &b, &StepRows::full(c.rows, c.steps), true, 1);
            let got = backward(&tape, &c.readout, &w, 1);
            for (name, got, want) in [
                ("gi", got.gi.clone(), want_gi),
                ("W_hh", got.w_hh.clone().host_values(), want_w),
                ("b_hh", got.b_hh.clone().host_values(), want_b),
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
        let full = forward(&c.gi, &w, &b, &StepRows::full(c.rows, c.steps), true, 1);
        let lean = forward(&c.gi, &w, &b, &StepRows::full(c.rows, c.steps), false, 1);
        assert_eq!(full.h, lean.h);
        assert!(lean.r.is_empty() && !full.r.is_empty());
        assert!(full.h0.iter().all(|&x| x == 0.0));
    }

    /// Splitting the rows over threads changes nothing, to the bit: hidden states, gates and
    /// every gradient, for splits that do and do not divide the rows.
    #[test]
    fn every_thread_split_gives_the_same_bits() {
        let same = |a: &[f32], b: &[f32], what: &str| {
            let first = a
                .iter()
                .zip(b)
                .position(|(x, y)| x.to_bits() != y.to_bits());
            assert!(
                a.len() == b.len() && first.is_none(),
                "{what}: first difference at {first:?}"
            );
        };
        for (rows, steps, hidden) in [
            (3, 5, 4),
            (48, 6, 16),
            (96, 4, 64),
            (160, 3, 64),
            (100, 3, 64),
        ] {
            let c = case_sized(5, rows, steps, hidden);
            let (w, b) = plain_weights(&c.cell);
            let one = forward(&c.gi, &w, &b, &StepRows::full(c.rows, c.steps), true, 1);
            let g1 = backward(&one, &c.readout, &w, 1);
            for threads in [2, 3, 5, rows + 4] {
                let what = |x: &str| format!("{x}, {rows} rows, {threads} threads");
                let many = forward(
                    &c.gi,
                    &w,
                    &b,
                    &StepRows::full(c.rows, c.steps),
                    true,
                    threads,
                );
                same(&many.h, &one.h, &what("h"));
                for (x, y) in [(&many.r, &one.r), (&many.z, &one.z), (&many.n, &one.n)] {
                    same(x, y, &what("gates"));
                }
                same(&many.gh_n, &one.gh_n, &what("gh_n"));
                let g = backward(&many, &c.readout, &w, threads);
                same(&g.gi, &g1.gi, &what("dgi"));
                same(
                    &g.w_hh.host_values(),
                    &g1.w_hh.clone().host_values(),
                    &what("dW_hh"),
                );
                same(
                    &g.b_hh.host_values(),
                    &g1.b_hh.clone().host_values(),
                    &what("db_hh"),
                );
            }
        }
    }

    /// A step's rows from `live` (of `rows`) on, zeroed: the loss of a batch whose padding
    /// starts there.
    fn zero_after(v: &mut [f32], live: &StepRows, width: usize) {
        let step_len = live.rows() * width;
        for (s, step) in v.chunks_mut(step_len).enumerate() {
            step[live.live(s) * width..].fill(0.0);
        }
    }

    /// Running only the live rows changes nothing on them: the same bits for h and dgi as the
    /// run over every row (whose padding rows get no loss), `dW_hh` to rounding (it sums fewer
    /// rows), and for any thread split.
    #[test]
    fn live_rows_give_the_full_runs_values() {
        for (rows, live) in [
            (3, vec![3, 2, 2, 1, 0]),
            (160, vec![160, 150, 97, 40, 3, 0]),
            (100, vec![100, 100, 64, 33, 33, 1]),
        ] {
            let steps = live.len();
            let live = StepRows::new(rows, live);
            let mut c = case_sized(6, rows, steps, 16);
            zero_after(&mut c.readout, &live, c.hidden);
            let (w, b) = plain_weights(&c.cell);
            let full = forward(&c.gi, &w, &b, &StepRows::full(rows, steps), true, 1);
            let g_full = backward(&full, &c.readout, &w, 1);
            let gi_live = live.pack(&c.gi, 3 * c.hidden); // the live rows only, packed
            for threads in [1, 2, 3] {
                let tape = forward(&gi_live, &w, &b, &live, true, threads);
                let g = backward(&tape, &c.readout, &w, threads);
                // h is padded, and exactly 0 on the rows that are not live.
                let mut h_full = full.outputs().to_vec();
                zero_after(&mut h_full, &live, c.hidden);
                assert_eq!(tape.outputs(), h_full, "{rows} rows, {threads} threads: h");
                let dgi_full = live.pack(&g_full.gi, 3 * c.hidden);
                assert_eq!(g.gi, dgi_full, "{rows} rows, {threads} threads: dgi");
                let want = g_full.w_hh.clone().host_values();
                let scale = want.iter().fold(0.0f32, |m, x| m.max(x.abs()));
                let err = max_abs_diff(&g.w_hh.host_values(), &want);
                assert!(scale > 1e-3 && err <= 1e-5 * scale, "dW_hh: max |Δ| {err}");
                let err = max_abs_diff(&g.b_hh.host_values(), &g_full.b_hh.clone().host_values());
                assert!(err <= 1e-5 * scale, "db_hh: max |Δ| {err}");
            }
        }
    }

    #[test]
    fn live_rows_run_in_whole_blocks_from_their_part() {
        assert_eq!(rows_to_run(&(0..160), 160), 160);
        assert_eq!(rows_to_run(&(0..160), 97), 112);
        assert_eq!(rows_to_run(&(0..160), 3), 32);
        assert_eq!(rows_to_run(&(0..20), 3), 20);
        assert_eq!(rows_to_run(&(80..160), 97), 32);
        assert_eq!(rows_to_run(&(80..160), 80), 0);
        assert_eq!(rows_to_run(&(0..160), 0), 0);
    }

    #[test]
    fn row_parts_cover_every_row_once() {
        assert_eq!(row_parts(160, 2), vec![0..80, 80..160]);
        assert_eq!(row_parts(96, 3), vec![0..32, 32..64, 64..96]);
        assert_eq!(row_parts(100, 2), vec![0..48, 48..100]);
        assert_eq!(row_parts(100, 8), vec![0..32, 32..64, 64..100]);
        assert_eq!(row_parts(48, 2), vec![0..48]);
        assert_eq!(row_parts(12, 4), vec![0..12]);
        assert_eq!(row_parts(7, 0), vec![0..7]);
        assert!(row_parts(0, 2).is_empty());
    }
}
