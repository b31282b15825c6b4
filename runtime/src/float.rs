//! The f32 path (numeric kind 0): the agent network on little-endian f32 weights read in place,
//! built from the reference kernels of [`crate::kernels`] (whose accuracy contract it inherits).
//! The counterpart of [`crate::fixed::QNet`]: [`F32Net::step`] advances the hidden state and
//! [`F32Net::q_value`] reads one action's Q-value from it.
//!
//! Two summation orders ([`F32Kernels`]): the sequential reference of [`crate::kernels`] and
//! the lane-parallel one of [`crate::lanes`] (SIMD on hosts). Both are deterministic functions
//! of the input bits on every target; they differ from each other by reordered f32 sums.

#[cfg(feature = "columns")]
use crate::columns::ColumnNet;
use crate::format::Fc1Layout;
use crate::kernels::{self, F32Le, GruParams, MatrixLe};
use crate::lanes;

/// Which f32 kernels (summation order) a policy runs; see [`crate::Policy::with_f32_kernels`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum F32Kernels {
    /// The scalar reference kernels ([`crate::kernels`]): every sum sequential in index order.
    /// The firmware's recorded Q-value bits are of this order.
    Reference,
    /// The lane-parallel kernels ([`crate::lanes`]): 8 accumulators per row, vectorised by the
    /// compiler; Q-values within 1e-5 of the reference and identical greedy actions on the
    /// tested models.
    Lanes,
    /// The column-major kernels ([`crate::columns`]) on a transposed copy of the weights in
    /// caller-owned storage, set by [`crate::Policy::with_column_storage`]: the reference's
    /// sums bit for bit, polynomial `sigmoid`/`tanh`; the fastest on hosts. A policy without
    /// that storage cannot run them ([`crate::Policy::with_f32_kernels`] keeps its kernels).
    Columns,
}

impl F32Kernels {
    /// The default of [`crate::Policy::from_bytes`]: [`Lanes`](Self::Lanes) on targets with
    /// SIMD units the compiler vectorises for (x86, x86_64, aarch64, Arm with NEON, wasm with
    /// simd128), [`Reference`](Self::Reference) elsewhere (Cortex-M: no f32 SIMD, and the
    /// firmware's recorded bits stay valid).
    pub const DEFAULT: F32Kernels = if cfg!(any(
        target_arch = "x86_64",
        target_arch = "x86",
        target_arch = "aarch64",
        target_feature = "neon",
        target_feature = "simd128"
    )) {
        F32Kernels::Lanes
    } else {
        F32Kernels::Reference
    };
}

impl Default for F32Kernels {
    fn default() -> Self {
        F32Kernels::DEFAULT
    }
}

/// Stands in for `ColumnNet` when the `columns` feature is off (never constructed).
#[cfg(not(feature = "columns"))]
enum NoColumns {}

#[cfg(not(feature = "columns"))]
impl NoColumns {
    fn step<const H: usize>(&self, _: &[f32], _: usize, _: Option<usize>, _: &mut [f32]) {
        match *self {}
    }
    fn q_value(&self, _: usize, _: &[f32]) -> f32 {
        match *self {}
    }
    fn q_values(&self, _: &[f32], _: &mut [f32]) {
        match *self {}
    }
}

/// One summation order's kernels, so that a step is monomorphised per order.
trait Sums {
    fn dot(w: F32Le<'_>, x: &[f32]) -> f32;
    fn dot4(w: [F32Le<'_>; 4], x: &[f32]) -> [f32; 4];
    fn linear(w: MatrixLe<'_>, b: F32Le<'_>, x: &[f32], out: &mut [f32]);
    fn gru_cell(p: &GruParams<'_>, x: &[f32], h: &[f32], h_new: &mut [f32]);
}

struct ReferenceSums;
struct LaneSums;

impl Sums for ReferenceSums {
    #[inline(always)]
    fn dot(w: F32Le<'_>, x: &[f32]) -> f32 {
        kernels::dot(w, x)
    }
    #[inline(always)]
    fn dot4(w: [F32Le<'_>; 4], x: &[f32]) -> [f32; 4] {
        kernels::dot4(w, x)
    }
    #[inline(always)]
    fn linear(w: MatrixLe<'_>, b: F32Le<'_>, x: &[f32], out: &mut [f32]) {
        kernels::linear(w, b, x, out)
    }
    #[inline(always)]
    fn gru_cell(p: &GruParams<'_>, x: &[f32], h: &[f32], h_new: &mut [f32]) {
        kernels::gru_cell(p, x, h, h_new)
    }
}

impl Sums for LaneSums {
    #[inline(always)]
    fn dot(w: F32Le<'_>, x: &[f32]) -> f32 {
        lanes::dot(w, x)
    }
    #[inline(always)]
    fn dot4(w: [F32Le<'_>; 4], x: &[f32]) -> [f32; 4] {
        lanes::dot4(w, x)
    }
    #[inline(always)]
    fn linear(w: MatrixLe<'_>, b: F32Le<'_>, x: &[f32], out: &mut [f32]) {
        lanes::linear(w, b, x, out)
    }
    #[inline(always)]
    fn gru_cell(p: &GruParams<'_>, x: &[f32], h: &[f32], h_new: &mut [f32]) {
        lanes::gru_cell(p, x, h, h_new)
    }
}

/// A linear layer `out = W x + b` read in place: `W` row-major `[rows][cols]`, `b` `[rows]`.
#[derive(Debug, Clone, Copy)]
pub struct LinearLe<'a> {
    /// Weights `[rows][cols]`.
    pub w: MatrixLe<'a>,
    /// Biases `[rows]`.
    pub b: F32Le<'a>,
}

impl<'a> LinearLe<'a> {
    /// A view of a weight tensor's bytes and its bias tensor's bytes, or `None` when the
    /// lengths do not match `rows × cols` and `rows` f32 values.
    pub fn new(weight: &'a [u8], bias: &'a [u8], rows: usize, cols: usize) -> Option<Self> {
        Some(LinearLe {
            w: MatrixLe::new(weight, rows, cols)?,
            b: F32Le::new(bias).filter(|b| b.len() == rows)?,
        })
    }

    /// Number of rows (outputs).
    pub fn rows(&self) -> usize {
        self.w.rows()
    }

    /// Number of columns (inputs).
    pub fn cols(&self) -> usize {
        self.w.cols()
    }
}

/// The f32 network's layers (see [`crate::format`] for the byte layout).
#[derive(Debug, Clone, Copy)]
pub struct F32Net<'a> {
    /// `f_ξ` and `f_φ`, when the intention encoder is present.
    pub encoder: Option<(LinearLe<'a>, LinearLe<'a>)>,
    /// `fc1`, `[d_h][d_x]`.
    pub fc1: LinearLe<'a>,
    /// Which `fc1` columns read which part of the agent input (from the header, at load).
    pub fc1_layout: Fc1Layout,
    /// The GRU cell, `[3 d_h][d_h]` on both sides.
    pub gru: GruParams<'a>,
    /// `fc2`, `[n_actions][d_h]`.
    pub fc2: LinearLe<'a>,
    /// The summation order of every layer.
    pub kernels: F32Kernels,
    /// The layers in the column storage written by [`columns::fill`](crate::columns::fill),
    /// with the vector unit they run on, when the caller gave one (needed by
    /// [`F32Kernels::Columns`]). Cut once, when the storage is given, not per decision.
    #[cfg(feature = "columns")]
    pub columns: Option<ColumnNet<'a>>,
}

impl<'a> F32Net<'a> {
    /// The column-major view of the layers, when [`F32Kernels::Columns`] runs.
    #[cfg(feature = "columns")]
    #[inline(always)]
    pub(crate) fn column_net(&self) -> Option<&ColumnNet<'a>> {
        match (self.kernels, &self.columns) {
            (F32Kernels::Columns, Some(net)) => Some(net),
            _ => None,
        }
    }

    /// Whether the caller gave column storage (so [`F32Kernels::Columns`] can run).
    #[cfg(feature = "columns")]
    pub(crate) fn has_columns(&self) -> bool {
        self.columns.is_some()
    }

    /// Without the `columns` feature no policy has column storage.
    #[cfg(not(feature = "columns"))]
    pub(crate) fn has_columns(&self) -> bool {
        false
    }

    /// Without the `columns` feature no policy has column storage.
    #[cfg(not(feature = "columns"))]
    #[inline(always)]
    fn column_net(&self) -> Option<NoColumns> {
        None
    }

    /// One step up to the new hidden state: reads `h` and writes `h'` into it, for agent
    /// `agent_id` after `last_action` (`None` at the first step). `H` bounds `d_h` and `d_e`
    /// (the caller has checked every length, id and action; mismatched lengths use common
    /// prefixes and never panic). Q-values then come from [`q_value`](Self::q_value).
    pub fn step<const H: usize>(
        &self,
        obs: &[f32],
        agent_id: usize,
        last_action: Option<usize>,
        h: &mut [f32],
    ) {
        match self.kernels {
            F32Kernels::Reference => {
                self.step_with::<ReferenceSums, H>(obs, agent_id, last_action, h)
            }
            F32Kernels::Lanes => self.step_with::<LaneSums, H>(obs, agent_id, last_action, h),
            F32Kernels::Columns => match self.column_net() {
                Some(net) => net.step::<H>(obs, agent_id, last_action, h),
                // Unreachable through `Policy` (it sets `Columns` only with storage).
                None => self.step_with::<LaneSums, H>(obs, agent_id, last_action, h),
            },
        }
    }

    /// `Q[a] = fc2(h)[a]` (0 for an action out of range).
    pub fn q_value(&self, a: usize, h: &[f32]) -> f32 {
        match self.fc2.b.get(a) {
            Some(b) if a < self.fc2.rows() => match (self.kernels, self.column_net()) {
                (F32Kernels::Reference, _) => kernels::dot(self.fc2.w.row(a), h) + b,
                (_, Some(net)) => net.q_value(a, h),
                _ => lanes::dot(self.fc2.w.row(a), h) + b,
            },
            _ => 0.0,
        }
    }

    /// All Q-values `fc2(h)` into `q[..n_actions]` (fewer when `q` is shorter), four rows per
    /// pass; each equal in bits to [`q_value`](Self::q_value).
    pub fn q_values(&self, h: &[f32], q: &mut [f32]) {
        match (self.kernels, self.column_net()) {
            (F32Kernels::Reference, _) => kernels::linear(self.fc2.w, self.fc2.b, h, q),
            (_, Some(net)) => net.q_values(h, q),
            _ => lanes::linear(self.fc2.w, self.fc2.b, h, q),
        }
    }

    #[inline(always)]
    fn step_with<K: Sums, const H: usize>(
        &self,
        obs: &[f32],
        agent_id: usize,
        last_action: Option<usize>,
        h: &mut [f32],
    ) {
        // Intention encoder: l = f_φ(ReLU(f_ξ(o))).
        let mut embed = [0.0f32; H]; // [d_e]
        let mut intention = [0.0f32; H]; // [d_e]
        let intention = match &self.encoder {
            Some((f_xi, f_phi)) => {
                let d_e = f_xi.rows();
                let embed = embed.get_mut(..d_e).unwrap_or(&mut []);
                K::linear(f_xi.w, f_xi.b, obs, embed);
                kernels::relu_in_place(embed);
                let l = intention.get_mut(..d_e).unwrap_or(&mut []);
                K::linear(f_phi.w, f_phi.b, embed, l);
                &*l
            }
            None => &[][..],
        };

        // y = ReLU(fc1([o, onehot(a_prev), onehot(i), l])) without building x.
        let layout = &self.fc1_layout;
        let action_col = layout.action_col(last_action);
        let agent_col = layout.agent_col(agent_id);
        let (obs_dim, intention_col) = (layout.obs_end, layout.intention_start());
        let d_h = self.fc1.rows();
        let mut y = [0.0f32; H]; // [d_h]
        let y = y.get_mut(..d_h).unwrap_or(&mut []);
        let fc1 = &self.fc1;
        let d_x = fc1.cols();
        let segment = |r: usize, start: usize, end: usize| fc1.w.row(r).slice(start, end);
        // Adds the one-hot columns and the bias to row r's sums, in a fixed order.
        let finish = |r: usize, obs_sum: f32, intention_sum: Option<f32>| -> f32 {
            let row = fc1.w.row(r);
            let mut acc = obs_sum;
            if let Some(c) = action_col {
                acc += row.get(c).unwrap_or(0.0);
            }
            if let Some(c) = agent_col {
                acc += row.get(c).unwrap_or(0.0);
            }
            if let Some(s) = intention_sum {
                acc += s;
            }
            kernels::relu(acc + fc1.b.get(r).unwrap_or(0.0))
        };
        let has_intention = !intention.is_empty();
        let mut blocks = y.chunks_exact_mut(4);
        let mut r = 0;
        for block in &mut blocks {
            let rows = [r, r + 1, r + 2, r + 3];
            let obs_sums = K::dot4(rows.map(|r| segment(r, 0, obs_dim)), obs);
            let intention_sums = if has_intention {
                K::dot4(rows.map(|r| segment(r, intention_col, d_x)), intention).map(Some)
            } else {
                [None; 4]
            };
            let sums = obs_sums.into_iter().zip(intention_sums);
            for (k, (y_k, (o, l))) in block.iter_mut().zip(sums).enumerate() {
                *y_k = finish(r + k, o, l);
            }
            r += 4;
        }
        for (k, y_k) in blocks.into_remainder().iter_mut().enumerate() {
            let row = r + k;
            let l = has_intention.then(|| K::dot(segment(row, intention_col, d_x), intention));
            *y_k = finish(row, K::dot(segment(row, 0, obs_dim), obs), l);
        }

        // h' = GRUCell(y, h).
        let mut h_new = [0.0f32; H]; // [d_h]
        let h_new = h_new.get_mut(..d_h).unwrap_or(&mut []);
        K::gru_cell(&self.gru, y, h, h_new);
        for (v, &n) in h.iter_mut().zip(h_new.iter()) {
            *v = n;
        }
    }
}
