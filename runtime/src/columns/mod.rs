//! Column-major f32 kernels ([`F32Kernels::Columns`](crate::float::F32Kernels)): the agent
//! network on a transposed copy of its weights in **caller-owned** f32 storage
//! ([`crate::Policy::with_column_storage`]), for hosts (simulators, robots with an
//! application processor) where a decision should cost little more than streaming the weights.
//!
//! # Why a transposed copy
//! The file stores every matrix row-major (`[rows][cols]`), which suits one dot product per
//! output (the reference and [`crate::lanes`]). At this crate's sizes (rows of 64–200 columns)
//! a dot product per row spends as much time reducing its SIMD lanes and finishing its tail as
//! multiplying. Column-major (`wᵀ[j][r] = W[r][j]`) turns a layer into `acc[r] += wᵀ[j][r]·x[j]`
//! over `j`: a block of [`BLOCK`] outputs stays in registers, every step is one broadcast and
//! [`BLOCK`] contiguous multiply-adds, and nothing needs reducing.
//!
//! # Numerics
//! - **Sums:** each output still runs `acc = 0; acc += W[r][j]·x[j]` for `j` in increasing
//!   order, then adds the bias: exactly the reference's order, so every pre-activation (every
//!   layer output before `sigmoid`/`tanh`) is **bit-identical** to [`crate::kernels`].
//! - **Activations:** `sigmoid` and `tanh` use [`exp`], a branch-free polynomial the compiler
//!   vectorises over a block of units, instead of `libm`'s scalar `expf`/`tanhf`. Its relative
//!   error is below 2.5 ε (3e-7) on `[−87, 88]` (tested against `f64`), so hidden states and Q-values
//!   differ from the reference by rounding only: within 1e-5 and with identical greedy actions
//!   on the tested models (`tests/columns.rs`). The result is still a function of the input
//!   bits alone (no fused multiply-add, no reassociation, no table), the same on every target.
//!
//! The storage layout, in `f32` elements: a header (element 0: the offset `s` of the layers,
//! as bits), slack up to the first 64-byte boundary after it, then from `s` layer after layer
//! (`ξ`, `φ` when the model has the intention encoder; then `fc1`, `W_ih`, `W_hh`, `fc2`): `wᵀ`
//! (`cols` columns of `rows` elements) then the bias (`rows`), every column and the bias
//! padded with zeros to whole 64-byte lines. So every block's vector loads are aligned
//! wherever the caller's storage lies (unaligned ones cost 1.6× per decision), and a copy at
//! another address still reads right. [`storage_len`] gives its length; [`fill`] writes it
//! from the file's layers.

mod vector_unit;

pub use vector_unit::VectorUnit;

use crate::float::{F32Net, LinearLe};
use crate::format::Fc1Layout;
use crate::kernels;

/// Outputs summed together in registers (8 SSE / 4 AVX registers of accumulators).
pub const BLOCK: usize = 32;

/// f32 elements per 64-byte cache line: the storage puts every column on a line boundary, so
/// that no vector load of a block straddles two lines (a misaligned AVX-512 load touches two
/// lines every time: 1.6× slower decisions, measured).
const LINE: usize = 16;

/// Elements between consecutive columns of a layer of `rows` outputs in the storage: `rows`
/// rounded up to whole cache lines.
fn column_stride(rows: usize) -> usize {
    rows.div_ceil(LINE).saturating_mul(LINE)
}

/// Elements of one layer in the storage: `cols` columns and the bias, each padded to
/// [`column_stride`].
fn section_len(rows: usize, cols: usize) -> usize {
    column_stride(rows).saturating_mul(cols.saturating_add(1))
}

/// Where [`fill`] starts the layers in `storage`: its first element after the header (element
/// 0) on a 64-byte boundary, `1..=LINE` (`f32` storage is always 4-byte aligned).
fn aligned_start(storage: &[f32]) -> usize {
    let after_header = storage.get(1..).unwrap_or(&[]);
    match after_header.as_ptr().align_offset(LINE * 4) {
        off if off < LINE => 1 + off,
        _ => 1,
    }
}

/// Where the layers start in filled storage: its header (element 0) holds the offset's bits,
/// so a copy at another address still reads right (if perhaps unaligned). `None` for a header
/// [`fill`] does not write.
fn recorded_start(storage: &[f32]) -> Option<usize> {
    let start = storage.first()?.to_bits() as usize;
    (1..=LINE).contains(&start).then_some(start)
}

/// A layer in column storage: `wᵀ` `[cols][stride]` (column `j` holds `W[..][j]` in its first
/// `rows` elements) and the bias `[rows]`.
#[derive(Debug, Clone, Copy)]
pub struct ColumnLinear<'a> {
    wt: &'a [f32],
    bias: &'a [f32],
    rows: usize,
    stride: usize,
}

impl<'a> ColumnLinear<'a> {
    /// A layer of `rows` outputs from `wt` (`[cols][rows]`, dense: `cols = wt.len() / rows`)
    /// and `bias` (`[rows]`), or `None` when the lengths do not fit.
    pub fn new(wt: &'a [f32], bias: &'a [f32], rows: usize) -> Option<Self> {
        (rows > 0 && wt.len().is_multiple_of(rows) && bias.len() == rows).then_some(ColumnLinear {
            wt,
            bias,
            rows,
            stride: rows,
        })
    }

    /// Number of outputs.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Column `j` of `W` (`W[..][j]`, contiguous); empty when out of range.
    fn column(&self, j: usize) -> &'a [f32] {
        let start = j.saturating_mul(self.stride);
        self.wt
            .get(start..start.saturating_add(self.rows))
            .unwrap_or(&[])
    }

    /// `acc[k] = Σ_j W[row0 + k][col0 + j] · x[j]` in increasing `j` from 0 (the reference's
    /// order; the bias is not added). Rows or columns out of range contribute nothing.
    #[inline(always)]
    fn block_sums<const B: usize>(&self, row0: usize, col0: usize, x: &[f32]) -> [f32; B] {
        let [acc] = self.group_sums::<B, 1>(row0, col0, [x]);
        acc
    }

    /// [`block_sums`](Self::block_sums) of `K` inputs at once (`acc[a]` from `xs[a]`, each in
    /// the reference's order): every weight block is loaded once for all `K`. The inputs are
    /// read up to the shortest one's length.
    #[inline(always)]
    fn group_sums<const B: usize, const K: usize>(
        &self,
        row0: usize,
        col0: usize,
        xs: [&[f32]; K],
    ) -> [[f32; B]; K] {
        let mut acc = [[0.0f32; B]; K];
        if self.rows == 0 {
            return acc;
        }
        let len = xs.iter().map(|x| x.len()).min().unwrap_or(0);
        let xs = xs.map(|x| x.get(..len).unwrap_or(&[]));
        let columns = self
            .wt
            .get(col0.saturating_mul(self.stride)..)
            .unwrap_or(&[])
            .chunks_exact(self.stride)
            .take(len);
        if K == 1 {
            // One input (a single decision): zipped, so no per-column index check, and the
            // sums in a local array (through `acc`'s reference LLVM keeps them in memory).
            if let (Some(x), Some(acc)) = (xs.first(), acc.first_mut()) {
                *acc = sums_from([0.0; B], columns, x, row0);
            }
            return acc;
        }
        for (j, column) in columns.enumerate() {
            if let Some(w) = column.get(row0..).and_then(|c| c.first_chunk::<B>()) {
                let xj: [f32; K] = core::array::from_fn(|a| xs[a].get(j).copied().unwrap_or(0.0));
                for a in 0..K {
                    for k in 0..B {
                        acc[a][k] += w[k] * xj[a];
                    }
                }
            }
        }
        acc
    }

    /// `W[row0 + k][j]` for `k < B` (zeros out of range).
    #[inline(always)]
    fn column_block<const B: usize>(&self, row0: usize, j: usize) -> [f32; B] {
        self.column(j)
            .get(row0..)
            .and_then(|c| c.first_chunk::<B>())
            .copied()
            .unwrap_or([0.0; B])
    }

    /// `b[row0 + k]` for `k < B` (zeros out of range).
    #[inline(always)]
    fn bias_block<const B: usize>(&self, row0: usize) -> [f32; B] {
        self.bias
            .get(row0..)
            .and_then(|c| c.first_chunk::<B>())
            .copied()
            .unwrap_or([0.0; B])
    }

    /// `out[r] = Σ_j W[r][j]·x[j] + b[r]` for every `r` in range of `out` (the reference's
    /// `linear`, bit for bit).
    pub fn forward(&self, x: &[f32], out: &mut [f32]) {
        self.forward_group::<BLOCK, 1>([x], [out]);
    }

    /// [`forward`](Self::forward) of `K` inputs, `B` outputs per block.
    #[inline(always)]
    fn forward_group<const B: usize, const K: usize>(
        &self,
        xs: [&[f32]; K],
        outs: [&mut [f32]; K],
    ) {
        let rows = outs
            .iter()
            .map(|o| o.len())
            .min()
            .unwrap_or(0)
            .min(self.rows);
        run_blocks::<B, K, _>(&LinearGroup { layer: self, xs }, rows, outs);
    }

    /// `Σ_j W[r][j]·x[j] + b[r]` for one row `r` (0 out of range), strided over the columns.
    pub fn row_value(&self, r: usize, x: &[f32]) -> f32 {
        if r >= self.rows {
            return 0.0;
        }
        let s = self.block_sums::<1>(r, 0, x)[0];
        s + self.bias.get(r).copied().unwrap_or(0.0)
    }
}

/// One block of `N` outputs of a layer-like computation for `K` agents at once.
trait Blocks<const K: usize> {
    /// Outputs `row0..row0 + N` for every agent.
    fn block<const N: usize>(&self, row0: usize) -> [[f32; N]; K];
}

/// Fills `outs[a][..rows]` with blocks of `B`, then 8, then 1 outputs of `f`.
#[inline(always)]
fn run_blocks<const B: usize, const K: usize, F: Blocks<K>>(
    f: &F,
    rows: usize,
    mut outs: [&mut [f32]; K],
) {
    #[inline(always)]
    fn put<const N: usize, const K: usize>(
        outs: &mut [&mut [f32]; K],
        row0: usize,
        block: [[f32; N]; K],
    ) {
        for (out, src) in outs.iter_mut().zip(block) {
            let dst = out.get_mut(row0..).unwrap_or(&mut []);
            for (d, s) in dst.iter_mut().zip(src) {
                *d = s;
            }
        }
    }
    let mut row0 = 0;
    while row0 + B <= rows {
        put(&mut outs, row0, f.block::<B>(row0));
        row0 += B;
    }
    while row0 + 8 <= rows {
        put(&mut outs, row0, f.block::<8>(row0));
        row0 += 8;
    }
    while row0 < rows {
        put(&mut outs, row0, f.block::<1>(row0));
        row0 += 1;
    }
}

/// A plain layer `W x + b` for `K` inputs.
struct LinearGroup<'s, 'a, const K: usize> {
    layer: &'s ColumnLinear<'a>,
    xs: [&'s [f32]; K],
}

impl<const K: usize> Blocks<K> for LinearGroup<'_, '_, K> {
    #[inline(always)]
    fn block<const N: usize>(&self, row0: usize) -> [[f32; N]; K] {
        let mut s = self.layer.group_sums::<N, K>(row0, 0, self.xs);
        let b = self.layer.bias_block::<N>(row0);
        for s in s.iter_mut() {
            for k in 0..N {
                s[k] += b[k];
            }
        }
        s
    }
}

/// The network's layers in column storage (see the module doc for the layout).
#[derive(Debug, Clone, Copy)]
pub struct ColumnNet<'a> {
    /// `f_ξ` and `f_φ`, when the intention encoder is present.
    pub encoder: Option<(ColumnLinear<'a>, ColumnLinear<'a>)>,
    /// `fc1`, `d_h` outputs over `d_x` inputs.
    pub fc1: ColumnLinear<'a>,
    /// Which `fc1` columns read which part of the agent input.
    pub fc1_layout: Fc1Layout,
    /// `W_ih` and `W_hh`, `3 d_h` outputs each (gates r, z, n).
    pub gru_ih: ColumnLinear<'a>,
    /// See `gru_ih`.
    pub gru_hh: ColumnLinear<'a>,
    /// `fc2`, `n_actions` outputs.
    pub fc2: ColumnLinear<'a>,
    /// The vector unit the steps run on (the same bits on every one).
    pub unit: VectorUnit,
}

/// The row-major layers of `net` in storage order.
fn layers<'n, 'a>(net: &'n F32Net<'a>) -> impl Iterator<Item = LinearLe<'a>> + 'n {
    let gru = |w, b| LinearLe { w, b };
    net.encoder.iter().flat_map(|(xi, phi)| [*xi, *phi]).chain([
        net.fc1,
        gru(net.gru.w_ih, net.gru.b_ih),
        gru(net.gru.w_hh, net.gru.b_hh),
        net.fc2,
    ])
}

/// f32 elements of `net`'s column storage: a header element (where the layers start), up to
/// `LINE − 1` elements of slack so that they can start on a 64-byte boundary wherever the
/// storage lies, and every layer's section (its columns and bias, each padded to whole cache
/// lines).
pub fn storage_len(net: &F32Net<'_>) -> usize {
    layers(net)
        .map(|l| section_len(l.rows(), l.cols()))
        .fold(LINE, usize::saturating_add)
}

/// What [`fill`] writes into one layer's section, element by element: `W[r][j]` at
/// `j·stride + r`, the bias after the last column, zeros in the padding.
fn section_value(layer: &LinearLe<'_>, index: usize) -> f32 {
    let stride = column_stride(layer.rows());
    let (j, r) = (index / stride, index % stride);
    if r >= layer.rows() {
        0.0
    } else if j < layer.cols() {
        layer.w.row(r).get(j).unwrap_or(0.0)
    } else {
        layer.b.get(r).unwrap_or(0.0)
    }
}

/// Writes `net`'s transposed layers into `storage`, from its first 64-byte boundary after the
/// header (element 0, which records where); `false` (nothing written) when `storage` is
/// shorter than [`storage_len`]. The slack before the layers and the elements after them are
/// left untouched. Where the layers start depends on the storage's address: a copy elsewhere
/// still runs (the header says where they are) but its loads may be unaligned.
pub fn fill(net: &F32Net<'_>, storage: &mut [f32]) -> bool {
    if storage.len() < storage_len(net) {
        return false;
    }
    let start = aligned_start(storage);
    if let Some(header) = storage.first_mut() {
        *header = f32::from_bits(start as u32);
    }
    let mut rest: &mut [f32] = storage.get_mut(start..).unwrap_or(&mut []);
    for layer in layers(net) {
        let (rows, cols) = (layer.rows(), layer.cols());
        let Some((section, tail)) =
            core::mem::take(&mut rest).split_at_mut_checked(section_len(rows, cols))
        else {
            return false;
        };
        rest = tail;
        section.fill(0.0);
        let stride = column_stride(rows);
        for r in 0..rows {
            for (j, w) in layer.w.row(r).iter().enumerate() {
                if let Some(slot) = section.get_mut(j * stride + r) {
                    *slot = w;
                }
            }
        }
        let bias = section.get_mut(cols * stride..).unwrap_or(&mut []);
        for (slot, b) in bias.iter_mut().zip(layer.b.iter()) {
            *slot = b;
        }
    }
    true
}

/// The index of the first element of `storage` that differs (in bits) from what [`fill`]
/// writes for `net` (the header, then the layers where the header says they start; the slack
/// is not compared), or `None` when it holds exactly that (a storage shorter than
/// [`storage_len`] differs at its length).
pub fn first_difference(net: &F32Net<'_>, storage: &[f32]) -> Option<usize> {
    if storage.len() < storage_len(net) {
        return Some(storage.len());
    }
    let Some(mut at) = recorded_start(storage) else {
        return Some(0);
    };
    for layer in layers(net) {
        for index in 0..section_len(layer.rows(), layer.cols()) {
            let want = section_value(&layer, index);
            match storage.get(at) {
                Some(v) if v.to_bits() == want.to_bits() => at += 1,
                _ => return Some(at),
            }
        }
    }
    None
}

impl<'a> ColumnNet<'a> {
    /// The layers of `net` in `storage` written by [`fill`] (no copy), or `None` when
    /// `storage` is shorter than [`storage_len`].
    pub fn view(net: &F32Net<'_>, storage: &'a [f32], unit: VectorUnit) -> Option<Self> {
        let mut rest = storage.get(recorded_start(storage)?..)?;
        let mut cut = |layer: LinearLe<'_>| -> Option<ColumnLinear<'a>> {
            let (rows, cols) = (layer.rows(), layer.cols());
            let stride = column_stride(rows);
            let (section, tail) = rest.split_at_checked(section_len(rows, cols))?;
            rest = tail;
            let (wt, bias) = section.split_at_checked(stride.checked_mul(cols)?)?;
            Some(ColumnLinear {
                wt,
                bias: bias.get(..rows)?,
                rows,
                stride,
            })
        };
        let encoder = match &net.encoder {
            Some((xi, phi)) => Some((cut(*xi)?, cut(*phi)?)),
            None => None,
        };
        let fc1 = cut(net.fc1)?;
        let gru_ih = cut(LinearLe {
            w: net.gru.w_ih,
            b: net.gru.b_ih,
        })?;
        let gru_hh = cut(LinearLe {
            w: net.gru.w_hh,
            b: net.gru.b_hh,
        })?;
        let fc2 = cut(net.fc2)?;
        Some(ColumnNet {
            encoder,
            fc1,
            fc1_layout: net.fc1_layout,
            gru_ih,
            gru_hh,
            fc2,
            unit,
        })
    }
}

/// One agent's inputs to a step: its observation, id and previous action.
#[derive(Debug, Clone, Copy)]
pub struct StepInput<'s> {
    /// The observation `[d_o]`.
    pub obs: &'s [f32],
    /// The agent id (its one-hot column in `fc1`).
    pub agent_id: usize,
    /// The previous action (`None` at the first step).
    pub last_action: Option<usize>,
}

/// Agents stepped together by `ColumnNet::step_group` in [`crate::Policy::act_batch`].
pub const GROUP: usize = 4;

impl ColumnNet<'_> {
    /// One step up to the new hidden state, as [`F32Net::step`] (same inputs and contract).
    pub fn step<const H: usize>(
        &self,
        obs: &[f32],
        agent_id: usize,
        last_action: Option<usize>,
        h: &mut [f32],
    ) {
        let input = StepInput {
            obs,
            agent_id,
            last_action,
        };
        match self.unit {
            #[cfg(all(feature = "std", target_arch = "x86_64"))]
            VectorUnit::Avx512 => vector_unit::step_avx512::<H>(self, input, h),
            #[cfg(all(feature = "std", target_arch = "x86_64"))]
            VectorUnit::Avx2 => vector_unit::step_avx2::<H>(self, input, h),
            _ => self.step_group::<H, 1, BLOCK>([input], [h]),
        }
    }

    /// [`GROUP`] agents' steps at once, each equal in bits to [`step`](Self::step): every
    /// weight block is read once for all of them, so the step is bound by arithmetic rather
    /// than by streaming the weights, on the widest [`VectorUnit`] (multiplies and adds stay
    /// separate, so the bits do not change).
    pub fn step_group4<const H: usize>(
        &self,
        inputs: [StepInput<'_>; GROUP],
        hs: [&mut [f32]; GROUP],
    ) {
        match self.unit {
            #[cfg(all(feature = "std", target_arch = "x86_64"))]
            VectorUnit::Avx512 => vector_unit::group4_avx512::<H>(self, inputs, hs),
            #[cfg(all(feature = "std", target_arch = "x86_64"))]
            VectorUnit::Avx2 => vector_unit::group4_avx2::<H>(self, inputs, hs),
            // SSE2 / NEON: 8 outputs × 4 agents in 8 of the 16 vector registers.
            _ => self.step_group::<H, GROUP, 8>(inputs, hs),
        }
    }

    /// `K` agents' steps, `B` outputs per block (`hs[a]` is read and overwritten with `h'`).
    #[inline(always)]
    pub(crate) fn step_group<const H: usize, const K: usize, const B: usize>(
        &self,
        inputs: [StepInput<'_>; K],
        mut hs: [&mut [f32]; K],
    ) {
        // Intention encoder: l = f_φ(ReLU(f_ξ(o))).
        let mut embed = [[0.0f32; H]; K]; // [K, d_e]
        let mut intention = [[0.0f32; H]; K]; // [K, d_e]
        let d_e = match &self.encoder {
            Some((f_xi, f_phi)) => {
                let d_e = f_xi.rows().min(H);
                let mut embed = embed.each_mut().map(|e| &mut e[..d_e]);
                f_xi.forward_group::<B, K>(
                    inputs.map(|i| i.obs),
                    embed.each_mut().map(|e| &mut **e),
                );
                embed.iter_mut().for_each(|e| kernels::relu_in_place(e));
                let embed = embed.map(|e| &*e);
                f_phi.forward_group::<B, K>(embed, intention.each_mut().map(|l| &mut l[..d_e]));
                d_e
            }
            None => 0,
        };
        let intention = intention.each_ref().map(|l| &l[..d_e]);

        // y = ReLU(fc1([o, onehot(a_prev), onehot(i), l])) without building x.
        let d_h = self.fc1.rows().min(H);
        let mut y = [[0.0f32; H]; K]; // [K, d_h]
        let fc1 = Fc1Group {
            fc1: &self.fc1,
            layout: &self.fc1_layout,
            inputs,
            intention,
        };
        run_blocks::<B, K, _>(&fc1, d_h, y.each_mut().map(|y| &mut y[..d_h]));

        // h' = GRUCell(y, h).
        let mut h_new = [[0.0f32; H]; K]; // [K, d_h]
        let cell = GruGroup {
            ih: &self.gru_ih,
            hh: &self.gru_hh,
            units: d_h,
            xs: y.each_ref().map(|y| &y[..d_h]),
            hs: hs.each_ref().map(|h| &**h),
        };
        run_blocks::<B, K, _>(&cell, d_h, h_new.each_mut().map(|h| &mut h[..d_h]));
        for (h, new) in hs.iter_mut().zip(&h_new) {
            for (v, &n) in h.iter_mut().zip(&new[..d_h]) {
                *v = n;
            }
        }
    }

    /// `Q[a] = fc2(h)[a]` (0 for an action out of range).
    pub fn q_value(&self, a: usize, h: &[f32]) -> f32 {
        self.fc2.row_value(a, h)
    }

    /// All Q-values `fc2(h)` into `q[..n_actions]` (fewer when `q` is shorter), on the step's
    /// vector unit (the same bits on every one).
    pub fn q_values(&self, h: &[f32], q: &mut [f32]) {
        match self.unit {
            #[cfg(all(feature = "std", target_arch = "x86_64"))]
            VectorUnit::Avx512 => vector_unit::q_values_avx512(self, h, q),
            _ => self.fc2.forward(h, q),
        }
    }
}

/// `fc1` of one step for `K` agents: their inputs and intentions.
struct Fc1Group<'s, 'a, const K: usize> {
    fc1: &'s ColumnLinear<'a>,
    layout: &'s Fc1Layout,
    inputs: [StepInput<'s>; K],
    intention: [&'s [f32]; K],
}

impl<const K: usize> Blocks<K> for Fc1Group<'_, '_, K> {
    /// `y[row0 + k]`, summed as the reference's `fc1`: the observation sum, then the action's
    /// and the agent's one-hot column, then the intention sum, then the bias, then ReLU.
    #[inline(always)]
    fn block<const N: usize>(&self, row0: usize) -> [[f32; N]; K] {
        let obs_end = self.layout.obs_end;
        let obs = self.inputs.map(|i| i.obs.get(..obs_end).unwrap_or(i.obs));
        let mut acc = self.fc1.group_sums::<N, K>(row0, 0, obs);
        for (acc, input) in acc.iter_mut().zip(&self.inputs) {
            let cols = [
                self.layout.action_col(input.last_action),
                self.layout.agent_col(input.agent_id),
            ];
            for col in cols.into_iter().flatten() {
                let w = self.fc1.column_block::<N>(row0, col);
                for k in 0..N {
                    acc[k] += w[k];
                }
            }
        }
        if self.intention.iter().all(|l| !l.is_empty()) {
            let start = self.layout.intention_start();
            let l = self.fc1.group_sums::<N, K>(row0, start, self.intention);
            for (acc, l) in acc.iter_mut().zip(l) {
                for k in 0..N {
                    acc[k] += l[k];
                }
            }
        }
        let b = self.fc1.bias_block::<N>(row0);
        for acc in acc.iter_mut() {
            for k in 0..N {
                acc[k] = kernels::relu(acc[k] + b[k]);
            }
        }
        acc
    }
}

/// One step of `torch.nn.GRUCell` as [`kernels::gru_cell`] (same formulas, the same
/// pre-activation bits), [`sigmoid`]/[`tanh`] for `libm`'s, a block of units at a time:
/// `ih`/`hh` have `3H` outputs (gates r, z, n), `h_new` gets `H = h_new.len()` units (it must
/// not alias `h`; `h` is read whole before anything is written).
pub fn gru_cell(
    ih: &ColumnLinear<'_>,
    hh: &ColumnLinear<'_>,
    x: &[f32],
    h: &[f32],
    h_new: &mut [f32],
) {
    let units = h_new.len();
    let cell = GruGroup {
        ih,
        hh,
        units,
        xs: [x],
        hs: [h],
    };
    run_blocks::<BLOCK, 1, _>(&cell, units, [h_new]);
}

/// The GRU cell of one step for `K` agents.
struct GruGroup<'s, 'a, const K: usize> {
    ih: &'s ColumnLinear<'a>,
    hh: &'s ColumnLinear<'a>,
    units: usize,
    xs: [&'s [f32]; K],
    hs: [&'s [f32]; K],
}

impl<const K: usize> GruGroup<'_, '_, K> {
    /// Gate `g`'s input and hidden pre-activations (biases added) for units `u0..u0 + N`.
    ///
    /// The baseline's single-agent blocks ([`BLOCK`] outputs, one agent) call it out of line:
    /// inlined, its 16 SSE registers of sums and the other gates' spill into each other
    /// (3.83 against 3.64 µs per 3m decision, criterion). Every other shape must inline it so
    /// that it is compiled for the caller's vector unit.
    #[inline(always)]
    fn gate<const N: usize>(&self, g: usize, u0: usize) -> ([[f32; N]; K], [[f32; N]; K]) {
        if K == 1 && N == BLOCK {
            self.gate_out_of_line::<N>(g, u0)
        } else {
            self.gate_sums::<N>(g, u0)
        }
    }

    #[inline(never)]
    fn gate_out_of_line<const N: usize>(
        &self,
        g: usize,
        u0: usize,
    ) -> ([[f32; N]; K], [[f32; N]; K]) {
        self.gate_sums::<N>(g, u0)
    }

    #[inline(always)]
    fn gate_sums<const N: usize>(&self, g: usize, u0: usize) -> ([[f32; N]; K], [[f32; N]; K]) {
        let row0 = g * self.units + u0;
        let (mut i, mut h) = if K == 1 && N >= 64 {
            // One agent on a wide unit: the two sums side by side (two independent chains per
            // output), each still in the reference's order.
            let mut i = [[0.0f32; N]; K];
            let mut h = [[0.0f32; N]; K];
            if let (Some(x), Some(hx), Some(i0), Some(h0)) = (
                self.xs.first(),
                self.hs.first(),
                i.first_mut(),
                h.first_mut(),
            ) {
                (*i0, *h0) = dual_sums::<N>((self.ih, 0, x), (self.hh, 0, hx), row0);
            }
            (i, h)
        } else {
            (
                self.ih.group_sums::<N, K>(row0, 0, self.xs),
                self.hh.group_sums::<N, K>(row0, 0, self.hs),
            )
        };
        let (bi, bh) = (self.ih.bias_block::<N>(row0), self.hh.bias_block::<N>(row0));
        for (i, h) in i.iter_mut().zip(h.iter_mut()) {
            for k in 0..N {
                i[k] += bi[k];
                h[k] += bh[k];
            }
        }
        (i, h)
    }
}

impl<const K: usize> Blocks<K> for GruGroup<'_, '_, K> {
    /// `h'[u0 + k]` with the reference's gate formulas ([`kernels::gru_cell`]) and the same
    /// pre-activation bits; [`sigmoid`]/[`tanh`] replace `libm`'s.
    #[inline(always)]
    fn block<const N: usize>(&self, u0: usize) -> [[f32; N]; K] {
        // Gate by gate, so that only two blocks of sums are live at a time.
        let (ir, hr) = self.gate::<N>(0, u0);
        let mut r = [[0.0f32; N]; K];
        for a in 0..K {
            for k in 0..N {
                r[a][k] = sigmoid(ir[a][k] + hr[a][k]);
            }
        }
        let (iz, hz) = self.gate::<N>(1, u0);
        let mut z = [[0.0f32; N]; K];
        for a in 0..K {
            for k in 0..N {
                z[a][k] = sigmoid(iz[a][k] + hz[a][k]);
            }
        }
        let (in_, hn) = self.gate::<N>(2, u0);
        let mut out = [[0.0f32; N]; K];
        for a in 0..K {
            let h_old: [f32; N] = self.hs[a]
                .get(u0..)
                .and_then(|c| c.first_chunk::<N>())
                .copied()
                .unwrap_or([0.0; N]);
            for k in 0..N {
                let n = tanh(in_[a][k] + r[a][k] * hn[a][k]);
                out[a][k] = (1.0 - z[a][k]) * n + z[a][k] * h_old[k];
            }
        }
        out
    }
}

/// `acc[k] + Σ_j column_j[row0 + k]·x[j]` for `k < N` over the zipped columns and inputs, in
/// increasing `j` (columns too short for the block contribute nothing). The sums are a local
/// array: through a reference to the caller's, LLVM keeps them in memory.
#[inline(always)]
fn sums_from<'w, const N: usize>(
    mut acc: [f32; N],
    columns: impl Iterator<Item = &'w [f32]>,
    x: &[f32],
    row0: usize,
) -> [f32; N] {
    for (column, &xj) in columns.zip(x) {
        if let Some(w) = column.get(row0..).and_then(|c| c.first_chunk::<N>()) {
            for k in 0..N {
                acc[k] += w[k] * xj;
            }
        }
    }
    acc
}

/// One operand of [`dual_sums`]: a layer, its first column, and the inputs from there.
type Operand<'s, 'a> = (&'s ColumnLinear<'a>, usize, &'s [f32]);

/// For each operand `(layer, col0, x)`, `Σ_j layer.W[row0 + k][col0 + j]·x[j]` for `k < N`,
/// each in increasing `j` (the bits of two [`ColumnLinear::block_sums`]), the two chains
/// interleaved over their common columns so that the processor has twice the independent
/// additions in flight; the longer one then finishes alone.
#[inline(always)]
fn dual_sums<const N: usize>(
    a: Operand<'_, '_>,
    b: Operand<'_, '_>,
    row0: usize,
) -> ([f32; N], [f32; N]) {
    let ((la, col_a, xa), (lb, col_b, xb)) = (a, b);
    if la.stride == 0 || lb.stride == 0 {
        return (
            la.block_sums::<N>(row0, col_a, xa),
            lb.block_sums::<N>(row0, col_b, xb),
        );
    }
    let common = xa.len().min(xb.len());
    fn columns<'w>(l: &ColumnLinear<'w>, col0: usize, common: usize) -> (&'w [f32], &'w [f32]) {
        let w = l.wt.get(col0.saturating_mul(l.stride)..).unwrap_or(&[]);
        w.split_at(common.saturating_mul(l.stride).min(w.len()))
    }
    let ((wa, wa_rest), (wb, wb_rest)) = (columns(la, col_a, common), columns(lb, col_b, common));
    let ((xa, xa_rest), (xb, xb_rest)) = (xa.split_at(common), xb.split_at(common));
    let mut sa = [0.0f32; N];
    let mut sb = [0.0f32; N];
    let pairs = wa.chunks_exact(la.stride).zip(wb.chunks_exact(lb.stride));
    for ((ca, cb), (&x1, &x2)) in pairs.zip(xa.iter().zip(xb)) {
        let wa = ca.get(row0..).and_then(|c| c.first_chunk::<N>());
        let wb = cb.get(row0..).and_then(|c| c.first_chunk::<N>());
        if let (Some(wa), Some(wb)) = (wa, wb) {
            for k in 0..N {
                sa[k] += wa[k] * x1;
                sb[k] += wb[k] * x2;
            }
        } else {
            if let Some(wa) = wa {
                for k in 0..N {
                    sa[k] += wa[k] * x1;
                }
            }
            if let Some(wb) = wb {
                for k in 0..N {
                    sb[k] += wb[k] * x2;
                }
            }
        }
    }
    let sa = sums_from(sa, wa_rest.chunks_exact(la.stride), xa_rest, row0);
    let sb = sums_from(sb, wb_rest.chunks_exact(lb.stride), xb_rest, row0);
    (sa, sb)
}

/// `e^x` for the activations: Cody–Waite reduction `x = n·ln 2 + r` (`|r| ≤ ln 2 / 2`), a
/// degree-6 Taylor polynomial for `e^r`, and `2^n` built in the exponent bits. Branch-free
/// (the compiler vectorises it over a block); the input is clamped to `[−87, 88]`, so the
/// result is a normal finite number, and NaN stays NaN. Relative error below 2.5 ε (3e-7) on
/// the range.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    // `clamp` returns NaN for NaN (and never panics with these constant bounds).
    let x = x.clamp(-87.0, 88.0);
    // n = round(x / ln 2) by the 1.5·2^23 trick (exact for |x / ln 2| < 2^22).
    const ROUND: f32 = 12_582_912.0;
    let shifted = x * core::f32::consts::LOG2_E + ROUND; // 1.5·2^23 + n, exactly
    let n = shifted - ROUND;
    // ln 2 split so that n·LN2_HI is exact for |n| ≤ 128.
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // 2^n for n in [−126, 127]: the exponent field. `shifted` holds n in its low mantissa bits
    // (its bits are those of 1.5·2^23 plus n), so integer operations get it: `n as i32` is a
    // saturating conversion that the compiler does not vectorise (a scalar `cvttss2si`, two
    // compares and two moves per lane: a tenth of a decision). For NaN the bits are garbage,
    // and the product stays NaN through p.
    let n_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    let two_n = f32::from_bits(n_bits.wrapping_add(127) << 23);
    two_n * p
}

/// Logistic sigmoid `1 / (1 + e^{−x})` with [`exp`]; in `(0, 1]`, NaN for NaN.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// `tanh x = 2·sigmoid(2x) − 1`; within 1.2e-7 absolute of `tanh` (the rounding of the
/// subtraction near 0 dominates).
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    2.0 * sigmoid(2.0 * x) - 1.0
}
