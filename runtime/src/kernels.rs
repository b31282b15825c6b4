//! Scalar reference kernels: dot product, linear layer, ReLU, sigmoid/tanh, the PyTorch GRU
//! cell and the masked argmax.
//!
//! Weights are read as little-endian f32 straight from the file's bytes ([`F32Le`],
//! [`MatrixLe`]); activations are plain `f32` slices owned by the caller.
//!
//! Speed without a second arithmetic: [`dot3`]/[`dot4`] (used by [`linear`], [`gru_cell`] and
//! the policy's `fc1`) sum several rows against one pass over `x`, each row still in index
//! order, and 4-byte-aligned weights are read as native `f32` on little-endian targets. Both are
//! bit-identical to one [`dot`] per row on byte-decoded weights (`tests/kernels.rs`).
//!
//! # Accuracy contract
//! - Every sum runs sequentially in index order, `acc = 0; acc += w[j] * x[j]`, then adds the
//!   bias. Rust never contracts `a * b + c` into a fused multiply-add, and `sigmoid`/`tanh` come
//!   from `libm` (`expf`, `tanhf`), so the result is a function of the bits of the inputs alone:
//!   bit-identical on x86_64 and on `thumbv7em-none-eabihf` (the firmware example checks a
//!   checksum of every Q-value's bits against the host's).
//! - Against PyTorch's float32 `nn.Linear`/`nn.GRUCell` (other summation orders, SIMD,
//!   other `exp`/`tanh`), Q-values and hidden states agree within 1e-5 absolute on the
//!   reference models in `tests/golden/reference.json` (checked by `tests/reference.rs`).
//!   In general the difference is that of reordered f32 sums: a few ulp of
//!   `Σ|w_j x_j|` per layer.
//! - `libm`'s `expf`/`tanhf` (ports of musl's) are accurate to about an ulp; the PyTorch test
//!   bounds their end-to-end effect. `sigmoid(x) = 1 / (1 + expf(-x))` saturates cleanly to
//!   0 and 1 (no NaN for any non-NaN input, infinities included).
//!
//! Lengths are the caller's contract: a kernel handed mismatched lengths uses the common prefix
//! (it never panics). [`Policy`](crate::Policy) checks every length before calling a kernel.

/// A vector of little-endian f32 stored in bytes (a weights-file slice).
#[derive(Debug, Clone, Copy)]
pub struct F32Le<'a> {
    bytes: &'a [u8],
}

impl<'a> F32Le<'a> {
    /// A view of `bytes`, or `None` when the length is not a multiple of 4.
    pub fn new(bytes: &'a [u8]) -> Option<Self> {
        bytes.len().is_multiple_of(4).then_some(F32Le { bytes })
    }

    /// Number of f32 elements.
    pub fn len(&self) -> usize {
        self.bytes.len() / 4
    }

    /// Whether the vector has no elements.
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// Element `i`, if in range.
    pub fn get(&self, i: usize) -> Option<f32> {
        let at = i.checked_mul(4)?;
        let b = self.bytes.get(at..at.checked_add(4)?)?;
        Some(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// Elements `start..end` (empty when out of range).
    pub fn slice(&self, start: usize, end: usize) -> F32Le<'a> {
        let bytes = start
            .checked_mul(4)
            .zip(end.checked_mul(4))
            .and_then(|(s, e)| self.bytes.get(s..e))
            .unwrap_or(&[]);
        F32Le { bytes }
    }

    /// The little-endian bytes of the vector.
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// All elements in order.
    pub fn iter(&self) -> impl Iterator<Item = f32> + 'a {
        self.bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
    }
}

/// A row-major `rows × cols` matrix of little-endian f32 stored in bytes.
#[derive(Debug, Clone, Copy)]
pub struct MatrixLe<'a> {
    data: F32Le<'a>,
    rows: usize,
    cols: usize,
}

impl<'a> MatrixLe<'a> {
    /// A view of `bytes` as `rows × cols`, or `None` when the length does not match.
    pub fn new(bytes: &'a [u8], rows: usize, cols: usize) -> Option<Self> {
        let data = F32Le::new(bytes)?;
        (rows.checked_mul(cols)? == data.len()).then_some(MatrixLe { data, rows, cols })
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Row `r` (empty when out of range).
    pub fn row(&self, r: usize) -> F32Le<'a> {
        let start = r.saturating_mul(self.cols);
        self.data.slice(start, start.saturating_add(self.cols))
    }
}

/// Decodes one 4-byte chunk (always from `chunks_exact(4)`).
#[inline(always)]
pub(crate) fn f32_le(c: &[u8]) -> f32 {
    f32::from_le_bytes([c[0], c[1], c[2], c[3]])
}

/// The bytes as native f32 when they are 4-byte aligned on a little-endian target: then the
/// kernels use plain FPU loads (ARMv7-M's `vldr` needs alignment; a byte slice otherwise costs
/// an integer load and a move per weight). Same values, so bit-identical results.
#[inline(always)]
pub(crate) fn aligned_f32(bytes: &[u8]) -> Option<&[f32]> {
    #[cfg(target_endian = "little")]
    {
        bytemuck::try_cast_slice(bytes).ok()
    }
    #[cfg(not(target_endian = "little"))]
    {
        let _ = bytes;
        None
    }
}

#[inline(always)]
fn decoded(bytes: &[u8]) -> impl Iterator<Item = f32> + '_ {
    bytes.chunks_exact(4).map(f32_le)
}

#[inline(always)]
fn dot_iter(w: impl Iterator<Item = f32>, x: &[f32]) -> f32 {
    w.zip(x).fold(0.0, |acc, (wj, &xj)| acc + wj * xj)
}

#[inline(always)]
fn dot3_iter(
    a: impl Iterator<Item = f32>,
    b: impl Iterator<Item = f32>,
    c: impl Iterator<Item = f32>,
    x: &[f32],
) -> [f32; 3] {
    let mut acc = [0.0f32; 3];
    for (((wa, wb), wc), &xj) in a.zip(b).zip(c).zip(x) {
        acc[0] += wa * xj;
        acc[1] += wb * xj;
        acc[2] += wc * xj;
    }
    acc
}

#[inline(always)]
fn dot4_iter(
    a: impl Iterator<Item = f32>,
    b: impl Iterator<Item = f32>,
    c: impl Iterator<Item = f32>,
    d: impl Iterator<Item = f32>,
    x: &[f32],
) -> [f32; 4] {
    let mut acc = [0.0f32; 4];
    for ((((wa, wb), wc), wd), &xj) in a.zip(b).zip(c).zip(d).zip(x) {
        acc[0] += wa * xj;
        acc[1] += wb * xj;
        acc[2] += wc * xj;
        acc[3] += wd * xj;
    }
    acc
}

/// `Σ_j w[j] · x[j]`, summed in index order over the common prefix.
pub fn dot(w: F32Le<'_>, x: &[f32]) -> f32 {
    match aligned_f32(w.bytes) {
        Some(w) => dot_iter(w.iter().copied(), x),
        None => dot_iter(decoded(w.bytes), x),
    }
}

/// [`dot`] of three rows with the same `x` in one pass (each `x[j]` loaded once), over the
/// common prefix of all rows and `x`. Each sum runs in index order, so every result is
/// bit-identical to [`dot`] of that row.
pub fn dot3(w: [F32Le<'_>; 3], x: &[f32]) -> [f32; 3] {
    let [a, b, c] = w.map(|r| r.bytes);
    match (aligned_f32(a), aligned_f32(b), aligned_f32(c)) {
        #[cfg(aps_fpu)]
        (Some(a), Some(b), Some(c)) => crate::fpu::dot3(a, b, c, x),
        #[cfg(not(aps_fpu))]
        (Some(a), Some(b), Some(c)) => {
            dot3_iter(a.iter().copied(), b.iter().copied(), c.iter().copied(), x)
        }
        _ => dot3_iter(decoded(a), decoded(b), decoded(c), x),
    }
}

/// [`dot`] of four rows with the same `x` in one pass; bit-identical to four [`dot`]s (see
/// [`dot3`]).
pub fn dot4(w: [F32Le<'_>; 4], x: &[f32]) -> [f32; 4] {
    let [a, b, c, d] = w.map(|r| r.bytes);
    match (
        aligned_f32(a),
        aligned_f32(b),
        aligned_f32(c),
        aligned_f32(d),
    ) {
        #[cfg(aps_fpu)]
        (Some(a), Some(b), Some(c), Some(d)) => crate::fpu::dot4(a, b, c, d, x),
        #[cfg(not(aps_fpu))]
        (Some(a), Some(b), Some(c), Some(d)) => dot4_iter(
            a.iter().copied(),
            b.iter().copied(),
            c.iter().copied(),
            d.iter().copied(),
            x,
        ),
        _ => dot4_iter(decoded(a), decoded(b), decoded(c), decoded(d), x),
    }
}

/// `out[r] = dot(w.row(r), x) + b[r]` for every `r` in range of `out`, `b` and `w`; four rows
/// per pass ([`dot4`]), bit-identical to one [`dot`] per row.
pub fn linear(w: MatrixLe<'_>, b: F32Le<'_>, x: &[f32], out: &mut [f32]) {
    linear_by(w, b, x, out, dot4, dot)
}

/// [`linear`] with the row sums of `dot4` (four rows) and `dot` (the remainder): one loop for
/// every summation order ([`crate::lanes::linear`] passes its own).
#[inline(always)]
pub(crate) fn linear_by(
    w: MatrixLe<'_>,
    b: F32Le<'_>,
    x: &[f32],
    out: &mut [f32],
    dot4: impl Fn([F32Le<'_>; 4], &[f32]) -> [f32; 4],
    dot: impl Fn(F32Le<'_>, &[f32]) -> f32,
) {
    let rows = out.len().min(b.len()).min(w.rows());
    let out = out.get_mut(..rows).unwrap_or(&mut []);
    let mut blocks = out.chunks_exact_mut(4);
    let mut r = 0;
    for block in &mut blocks {
        let sums = dot4([w.row(r), w.row(r + 1), w.row(r + 2), w.row(r + 3)], x);
        for (k, (o, s)) in block.iter_mut().zip(sums).enumerate() {
            *o = s + b.get(r + k).unwrap_or(0.0);
        }
        r += 4;
    }
    for (k, o) in blocks.into_remainder().iter_mut().enumerate() {
        *o = dot(w.row(r + k), x) + b.get(r + k).unwrap_or(0.0);
    }
}

/// `max(x, 0)`; NaN maps to 0.
pub fn relu(x: f32) -> f32 {
    if x > 0.0 {
        x
    } else {
        0.0
    }
}

/// [`relu`] on every element.
pub fn relu_in_place(xs: &mut [f32]) {
    for x in xs {
        *x = relu(*x);
    }
}

/// Logistic sigmoid `1 / (1 + e^{-x})` via `libm::expf`; exact 0 below about −104, 1 above 17.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + libm::expf(-x))
}

/// Hyperbolic tangent via `libm::tanhf`.
pub fn tanh(x: f32) -> f32 {
    libm::tanhf(x)
}

/// The GRU cell's parameters in PyTorch's layout: `w_ih`, `w_hh` are `[3H][in]`/`[3H][H]` with
/// row chunks r, z, n; biases `[3H]`.
#[derive(Debug, Clone, Copy)]
pub struct GruParams<'a> {
    /// Input weights `[3H][in]`.
    pub w_ih: MatrixLe<'a>,
    /// Input biases `[3H]`.
    pub b_ih: F32Le<'a>,
    /// Hidden weights `[3H][H]`.
    pub w_hh: MatrixLe<'a>,
    /// Hidden biases `[3H]`.
    pub b_hh: F32Le<'a>,
}

/// One step of `torch.nn.GRUCell` (reset gate applied after the hidden matmul):
///
/// ```text
/// r  = σ(W_ir x + b_ir + W_hr h + b_hr)
/// z  = σ(W_iz x + b_iz + W_hz h + b_hz)
/// n  = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn))
/// h' = (1 − z) ⊙ n + z ⊙ h
/// ```
///
/// `h_new` gets `H = h_new.len()` units (it must not alias `h`); the three gate rows of a unit
/// are summed in one pass ([`dot3`]). Units whose biases are missing are left untouched.
pub fn gru_cell(p: &GruParams<'_>, x: &[f32], h: &[f32], h_new: &mut [f32]) {
    let units = h_new.len();
    for (j, (out, &h_j)) in h_new.iter_mut().zip(h).enumerate() {
        let (rz, zz, nz) = (j, units + j, 2 * units + j);
        let gi = dot3([p.w_ih.row(rz), p.w_ih.row(zz), p.w_ih.row(nz)], x);
        let gh = dot3([p.w_hh.row(rz), p.w_hh.row(zz), p.w_hh.row(nz)], h);
        let biases = (
            p.b_ih.get(rz).zip(p.b_ih.get(zz)).zip(p.b_ih.get(nz)),
            p.b_hh.get(rz).zip(p.b_hh.get(zz)).zip(p.b_hh.get(nz)),
        );
        if let (Some(((bir, biz), bin)), Some(((bhr, bhz), bhn))) = biases {
            let r = sigmoid((gi[0] + bir) + (gh[0] + bhr));
            let z = sigmoid((gi[1] + biz) + (gh[1] + bhz));
            let n = tanh((gi[2] + bin) + r * (gh[2] + bhn));
            *out = (1.0 - z) * n + z * h_j;
        }
    }
}

/// The masked argmax rule of both paths: the index and value of the largest `q[a]` with
/// `avail[a]`; ties go to the lowest index, and a value that does not compare with itself (an
/// f32 NaN) is never chosen, not even as the first available one. `None` when no available
/// action has a comparable value. `q` and `avail` are read over their common prefix.
///
/// Generic over the value type so that the f32 path ([`argmax_masked`]) and the integer path
/// ([`crate::fixed::argmax_masked_i32`], `Policy::act_fixed`) share one implementation; for a
/// totally ordered type such as `i32` every value compares with itself, so only the mask and
/// the ties matter. No allocation, no `std`.
pub fn argmax_masked_generic<T: PartialOrd + Copy>(
    q: impl IntoIterator<Item = T>,
    avail: &[bool],
) -> Option<(usize, T)> {
    let mut best: Option<(usize, T)> = None;
    for (a, (v, &ok)) in q.into_iter().zip(avail).enumerate() {
        // `partial_cmp` with itself is `None` exactly for NaN; a strict `>` keeps the first
        // of equal values.
        let comparable = v.partial_cmp(&v).is_some();
        if ok && comparable && best.is_none_or(|(_, b)| v > b) {
            best = Some((a, v));
        }
    }
    best
}

/// Index and value of the largest `q[a]` with `avail[a]`; ties go to the lowest index and NaN
/// is never chosen. `None` when no available action has a non-NaN value. The f32 entry point
/// of [`argmax_masked_generic`] (which states and tests the rule); a slice `q` is passed as
/// `q.iter().copied()`.
///
/// ```
/// use runtime::kernels::argmax_masked;
/// let q = [f32::NAN, 2.0, 5.0, 2.0];
/// assert_eq!(argmax_masked(q.iter().copied(), &[true, true, false, true]), Some((1, 2.0)));
/// ```
pub fn argmax_masked(q: impl IntoIterator<Item = f32>, avail: &[bool]) -> Option<(usize, f32)> {
    argmax_masked_generic(q, avail)
}

#[cfg(test)]
mod tests {
    use super::{argmax_masked, argmax_masked_generic};

    const NAN: f32 = f32::NAN;

    #[test]
    fn ties_go_to_the_lowest_index() {
        assert_eq!(argmax_masked([2.0, 2.0], &[true, true]), Some((0, 2.0)));
        assert_eq!(
            argmax_masked([1.0, 3.0, 3.0, 3.0], &[true, false, true, true]),
            Some((2, 3.0))
        );
        // -0.0 == 0.0: a tie, so the first stays.
        let best = argmax_masked([-0.0, 0.0], &[true, true]).map(|(a, v)| (a, v.to_bits()));
        assert_eq!(best, Some((0, (-0.0f32).to_bits())));
        assert_eq!(
            argmax_masked_generic([7i32, 7, 7], &[true, true, true]),
            Some((0, 7))
        );
    }

    #[test]
    fn unavailable_actions_are_never_chosen() {
        assert_eq!(
            argmax_masked([1.0, 5.0, 3.0], &[true, false, true]),
            Some((2, 3.0))
        );
        assert_eq!(
            argmax_masked([f32::INFINITY, -4.0], &[false, true]),
            Some((1, -4.0))
        );
        assert_eq!(
            argmax_masked([f32::NEG_INFINITY], &[true]),
            Some((0, f32::NEG_INFINITY))
        );
        // Only the common prefix of `q` and `avail` is read.
        assert_eq!(argmax_masked([1.0, 9.0], &[true]), Some((0, 1.0)));
        assert_eq!(argmax_masked([1.0], &[false, true]), None);
    }

    #[test]
    fn nan_is_never_chosen() {
        // First available value.
        assert_eq!(argmax_masked([NAN, -1.0], &[true, true]), Some((1, -1.0)));
        assert_eq!(
            argmax_masked([NAN, f32::NEG_INFINITY], &[true, true]),
            Some((1, f32::NEG_INFINITY))
        );
        // In the middle: neither taken nor breaking the comparison after it.
        assert_eq!(
            argmax_masked([1.0, NAN, 2.0, NAN, 0.5], &[true; 5]),
            Some((2, 2.0))
        );
        assert_eq!(
            argmax_masked([3.0, NAN, 2.0], &[true, true, true]),
            Some((0, 3.0))
        );
        // Only NaN available.
        assert_eq!(argmax_masked([NAN, NAN], &[true, true]), None);
        assert_eq!(argmax_masked([NAN, 5.0], &[true, false]), None);
    }

    #[test]
    fn nothing_available_gives_none() {
        assert_eq!(argmax_masked([1.0, 2.0], &[false, false]), None);
        assert_eq!(argmax_masked([], &[]), None);
        assert_eq!(argmax_masked_generic([1i32, 2], &[false, false]), None);
        assert_eq!(argmax_masked_generic::<i32>([], &[]), None);
    }

    #[test]
    fn integer_values() {
        assert_eq!(
            argmax_masked_generic([-5i32, 9, 3, 9], &[true, false, true, true]),
            Some((3, 9))
        );
        assert_eq!(
            argmax_masked_generic([i32::MIN, i32::MIN], &[true, true]),
            Some((0, i32::MIN))
        );
        assert_eq!(
            argmax_masked_generic([i32::MAX, 0], &[false, true]),
            Some((1, 0))
        );
        assert_eq!(
            crate::fixed::argmax_masked_i32(&[4, -2, 4], &[false, true, true]),
            Some((2, 4))
        );
    }
}
