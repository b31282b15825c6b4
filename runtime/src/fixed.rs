//! The integer path (numeric kind 1): scalar reference kernels and the agent network, with no
//! floating point anywhere in this module (`tests/fixed.rs` fails if this file names a float
//! type).
//!
//! # Number formats
//!
//! | quantity | type | format | range |
//! | --- | --- | --- | --- |
//! | observation, `f_ξ`/`f_φ`/`fc1` outputs (`x`, `l`, `y`) | `i16` | Q3.12 (`4096` = 1.0) | ±8, saturating |
//! | hidden state `h` | `i16` | Q0.15 (`32768` = 1.0) | (−1, 1) |
//! | pre-activations, gate sums, Q-values | `i32` | Q.12 (12 fraction bits) | ±524 288 |
//! | gates `r`, `z`, `n` | `i32` | Q.15 | `[0, 32768]`, `[−32768, 32768]` |
//! | weights, all but `W_hh` | `i8` | symmetric, per-row scale `s_r = max_j |w_rj| / 127` | ±127 |
//! | `W_hh` (recurrent) | `i16` | symmetric, per-row scale `s_r = max_j |w_rj| / 32767` | ±32767 |
//! | biases | `i32` | Q.12 of the layer output | |
//!
//! A row's sum `acc = Σ_j q_rj · x_j` (an `i32` for `i8` rows, exact while `cols ≤`
//! [`MAX_INT8_COLS`]; an `i64` for the `i16` recurrent rows) becomes Q.12 through the row's
//! requantisation pair `(m, shift)`: `out = round(acc · m / 2^shift)` (half rounded towards
//! +∞), `m` a Q31 multiplier in `[2^30, 2^31)` (or 0 for an all-zero row) and `1 ≤ shift ≤ 62`,
//! so that `m / 2^shift ≈ s_r · 2^(12 − f_in)` with `f_in` the input's fraction bits (12, or 15
//! for layers reading `h`). Then the bias is added (saturating).
//!
//! # Activations
//! - ReLU: `max(v, 0)`; then saturated to `i16`.
//! - σ: [`sigmoid_q15`], linear interpolation in [`SIGMOID_Q24`] (513 `u32` entries in Q0.24
//!   over `|x| ∈ [0, 16]`, step 1/32, 2 KB), symmetry `σ(−x) = 1 − σ(x)`, 1.0 beyond 16, one
//!   rounding to Q0.15 at the end. Error against the exact real `σ(x) · 32768`: at most
//!   **1 LSB** of Q0.15 (3.05e-5; measured 0.88) for every `i32` input (tested exhaustively on
//!   ±20 in Q.12 steps plus the extremes, `tests/fixed.rs`).
//! - tanh: [`tanh_q15`] `= 2 σ(2x) − 1` from the same table, in Q0.24 before the one rounding:
//!   at most **1.5 LSB** (4.6e-5; measured 1.26).
//!
//! # GRU (PyTorch semantics, reset after the hidden matmul)
//! `r = σ(gi_r + gh_r)`, `z = σ(gi_z + gh_z)`, `n = tanh(gi_n + ⌊r · gh_n / 2^15⌉)`,
//! `h' = n + ⌊z · (h − n) / 2^15⌉` (the same as `(1 − z) n + z h`), saturated to `i16`; `gi`,
//! `gh` are the requantised input/hidden sums with their own biases, so `b_hn` stays inside
//! `r ⊙ (W_hn h + b_hn)`.
//!
//! Every operation is integer arithmetic with a fixed order and defined overflow (wrapping
//! sums, saturating stores), so results are bit-identical on every target.

pub use crate::fixed_table::SIGMOID_Q24;
use crate::format::Fc1Layout;

/// Fraction bits of activations and pre-activations (Q3.12 / Q.12).
pub const ACT_FRAC_BITS: u32 = 12;
/// Fraction bits of the hidden state and gates (Q0.15 / Q.15).
pub const STATE_FRAC_BITS: u32 = 15;
/// 1.0 in Q3.12 (the value of a one-hot entry).
pub const ACT_ONE: i32 = 1 << ACT_FRAC_BITS;
/// 1.0 in Q0.15 / Q.15.
pub const STATE_ONE: i32 = 1 << STATE_FRAC_BITS;
/// Largest column count of an `i8` layer for which the `i32` row sum cannot overflow:
/// `511 · 128 · 32768 < 2^31`.
pub const MAX_INT8_COLS: usize = 511;
/// Table steps per unit of `x` (`1 / 32` per step), as a shift of Q.12: one step is `2^7`.
const STEP_SHIFT: u32 = ACT_FRAC_BITS - 5;
/// Last table index (`x = 16`).
const TABLE_LAST: usize = 512;
/// 1.0 in the table's Q0.24.
const Q24_ONE: i32 = 1 << 24;
/// Right shift from Q0.24 to Q0.15.
const Q24_TO_Q15: u32 = 24 - STATE_FRAC_BITS;

/// σ(|x|) in Q0.24 for `x` in Q.12: linear interpolation between table entries, 1.0 beyond 16.
fn sigmoid_abs_q24(x: i32) -> i32 {
    let ax = x.unsigned_abs();
    let i = (ax >> STEP_SHIFT) as usize;
    if i >= TABLE_LAST {
        return Q24_ONE;
    }
    let at = |k: usize| SIGMOID_Q24.get(k).map_or(Q24_ONE, |&v| v as i32);
    let (a, b) = (at(i), at(i + 1));
    let f = (ax & ((1 << STEP_SHIFT) - 1)) as i32;
    // Adjacent entries differ by at most 2^24 / 128, so the product fits i32.
    a + (((b - a) * f + (1 << (STEP_SHIFT - 1))) >> STEP_SHIFT)
}

/// σ(x) for `x` in Q.12, result in Q0.15 (`0..=32768`): the table value interpolated in Q0.24
/// and rounded once. At most 1 LSB from the exact σ(x) · 32768 (see the module doc).
pub fn sigmoid_q15(x: i32) -> i32 {
    let s = (sigmoid_abs_q24(x) + (1 << (Q24_TO_Q15 - 1))) >> Q24_TO_Q15;
    // Symmetry after the rounding, so σ(x) + σ(−x) = 1 exactly.
    if x < 0 {
        STATE_ONE - s
    } else {
        s
    }
}

/// tanh(x) for `x` in Q.12, result in Q.15 (`−32768..=32768`), as `2 σ(2x) − 1` from the same
/// table in Q0.24, rounded once. At most 1.5 LSB from the exact tanh(x) · 32768.
pub fn tanh_q15(x: i32) -> i32 {
    let s = sigmoid_abs_q24(x.saturating_mul(2));
    let t = 2 * s - Q24_ONE; // tanh(|x|) in Q0.24, in [0, 2^24]
    let t = (t + (1 << (Q24_TO_Q15 - 1))) >> Q24_TO_Q15;
    if x < 0 {
        -t
    } else {
        t
    }
}

/// `round(acc · m / 2^shift)`, half towards +∞, saturated to `i32`, for an `i8` layer's `i32`
/// sum. `shift` outside `1..=62` (refused on load) gives 0.
///
/// Every trained row has `shift ≥ 33` (`m / 2^shift` is far below `2^−1`), where the result
/// comes from the product's high word alone: with `acc · m = hi · 2^32 + lo`, `0 ≤ lo < 2^32`,
/// `⌊(acc · m + 2^(s−1)) / 2^s⌋ = ⌊(hi + 2^(s−33)) / 2^(s−32)⌋` exactly, and it fits `i32`
/// without saturation (one `SMULL`, an add and a shift on the Cortex-M4; `tests/fixed.rs`
/// checks it against the 128-bit reference).
pub fn requantize(acc: i32, m: i32, shift: u32) -> i32 {
    if HIGH_WORD_SHIFTS.contains(&shift) {
        return requantize_high_word(acc, m, shift);
    }
    if !(1..=62).contains(&shift) {
        return 0;
    }
    // |acc · m| < 2^62, plus the rounding half < 2^61: no overflow.
    let p = i64::from(acc) * i64::from(m) + (1i64 << (shift - 1));
    saturate_i32(p >> shift)
}

/// The shifts for which [`requantize`] reads only the high word of `acc · m`.
const HIGH_WORD_SHIFTS: core::ops::RangeInclusive<u32> = 33..=62;

/// [`requantize`] for `shift` in `33..=62` (other shifts give an unspecified value; the
/// caller checks).
#[inline]
pub(crate) fn requantize_high_word(acc: i32, m: i32, shift: u32) -> i32 {
    // |acc · m| < 2^62, so |hi| ≤ 2^30 and hi + 2^29 cannot overflow.
    let hi = ((i64::from(acc) * i64::from(m)) >> 32) as i32;
    hi.wrapping_add(1i32.wrapping_shl(shift.wrapping_sub(33)))
        .wrapping_shr(shift.wrapping_sub(32))
}

/// [`requantize`] for the `i16` recurrent layer's `i64` sum. The product can need 128 bits;
/// for `|acc| < 2^46` and `shift ≥ 16` (every realistic row) it is computed exactly in 64 bits
/// by splitting `m = m_hi · 2^16 + m_lo`:
/// `⌊(acc·m + 2^(s−1)) / 2^s⌋ = ⌊(acc·m_hi + ⌊(acc·m_lo + 2^(s−1)) / 2^16⌋) / 2^(s−16)⌋`
/// (nested floor divisions by powers of two), 5× fewer instructions on the Cortex-M4 than the
/// 128-bit reference [`requantize_wide_reference`], to which it is bit-identical
/// (`tests/fixed.rs`).
///
/// For `shift ≥ 33` (every trained recurrent row) it needs only `T = ⌊acc · m / 2^32⌋`, which
/// splits `acc = a_hi · 2^32 + a_lo` instead: `T = a_hi · m + ⌊a_lo · m / 2^32⌋` (one `SMULL`,
/// one `UMULL`), then `⌊(T + 2^(s−33)) / 2^(s−32)⌋` as in [`requantize`].
#[inline(never)]
pub fn requantize_wide(acc: i64, m: i32, shift: u32) -> i32 {
    const LIMIT: i64 = 1 << 46;
    if !(16..=62).contains(&shift) || !(-LIMIT..LIMIT).contains(&acc) || m < 0 {
        return requantize_wide_reference(acc, m, shift);
    }
    if shift >= 33 {
        // |a_hi| ≤ 2^14 and 0 ≤ m < 2^31: |T| < 2^46, and the rounding term is ≤ 2^29.
        let (a_hi, a_lo) = (acc >> 32, acc as u32);
        let t = a_hi * i64::from(m) + ((u64::from(a_lo) * m as u64) >> 32) as i64;
        return saturate_i32((t + (1i64 << (shift - 33))) >> (shift - 32));
    }
    let m = i64::from(m);
    let (m_hi, m_lo) = (m >> 16, m & 0xFFFF);
    // |acc · m_lo| < 2^62 and the rounding half is at most 2^61; |acc · m_hi| < 2^61.
    let low = (acc * m_lo + (1i64 << (shift - 1))) >> 16;
    saturate_i32((acc * m_hi + low) >> (shift - 16))
}

/// `round(acc · m / 2^shift)` in 128 bits (half towards +∞, saturated; 0 for a shift outside
/// `1..=62`): the reference [`requantize_wide`] is tested against.
pub fn requantize_wide_reference(acc: i64, m: i32, shift: u32) -> i32 {
    if !(1..=62).contains(&shift) {
        return 0;
    }
    let p = i128::from(acc) * i128::from(m) + (1i128 << (shift - 1));
    let v = p >> shift;
    if v > i128::from(i32::MAX) {
        i32::MAX
    } else if v < i128::from(i32::MIN) {
        i32::MIN
    } else {
        v as i32
    }
}

fn saturate_i32(v: i64) -> i32 {
    v.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
}

/// Saturates to `i16`.
pub fn saturate_i16(v: i32) -> i16 {
    v.clamp(i32::from(i16::MIN), i32::from(i16::MAX)) as i16
}

/// `⌊a · b / 2^15⌉` (half towards +∞) for Q.15 × Q.n → Q.n, saturated to `i32`.
pub fn mul_q15(a: i32, b: i32) -> i32 {
    saturate_i32((i64::from(a) * i64::from(b) + (1 << 14)) >> STATE_FRAC_BITS)
}

/// [`mul_q15`] for the GRU's `z · (h − n)`: `z` a gate in `0..=32768` and `d` in
/// `−65536..=65535` (a Q0.15 state minus a tanh), where the product and its rounding fit
/// `i32` (`32768 · 65535 + 2^14 < 2^31`, `32768 · −65536 = −2^31`) and need no saturation, so
/// 32-bit arithmetic gives [`mul_q15`]'s result (`tests/fixed.rs` checks the whole range's
/// corners). Other arguments give an unspecified value, never a panic.
#[inline]
pub fn mul_q15_gate(z: i32, d: i32) -> i32 {
    z.wrapping_mul(d).wrapping_add(1 << 14) >> STATE_FRAC_BITS
}

/// `Σ_j w[j] · x[j]` over the common prefix, in index order, wrapping on overflow (which
/// cannot happen for `len ≤` [`MAX_INT8_COLS`]).
pub fn dot_i8(w: &[i8], x: &[i16]) -> i32 {
    w.iter().zip(x).fold(0i32, |acc, (&wj, &xj)| {
        acc.wrapping_add(i32::from(wj) * i32::from(xj))
    })
}

/// Four rows of [`dot_i8`] against one pass over `x`; each sum in index order, so each result
/// equals [`dot_i8`] of that row (`tests/fixed.rs`). Not used by the network: on the
/// Cortex-M4 four accumulators spill registers and [`dot3_i8`] is faster.
pub fn dot4_i8(w: [&[i8]; 4], x: &[i16]) -> [i32; 4] {
    let [a, b, c, d] = w;
    let mut acc = [0i32; 4];
    for ((((&wa, &wb), &wc), &wd), &xj) in a.iter().zip(b).zip(c).zip(d).zip(x) {
        let xj = i32::from(xj);
        acc[0] = acc[0].wrapping_add(i32::from(wa) * xj);
        acc[1] = acc[1].wrapping_add(i32::from(wb) * xj);
        acc[2] = acc[2].wrapping_add(i32::from(wc) * xj);
        acc[3] = acc[3].wrapping_add(i32::from(wd) * xj);
    }
    acc
}

/// Three rows of [`dot_i8`] against one pass over `x` (the r, z, n rows of a GRU unit); each
/// equals [`dot_i8`] of that row over the common prefix.
pub fn dot3_i8(w: [&[i8]; 3], x: &[i16]) -> [i32; 3] {
    let [a, b, c] = w;
    let mut acc = [0i32; 3];
    for (((&wa, &wb), &wc), &xj) in a.iter().zip(b).zip(c).zip(x) {
        let xj = i32::from(xj);
        acc[0] = acc[0].wrapping_add(i32::from(wa) * xj);
        acc[1] = acc[1].wrapping_add(i32::from(wb) * xj);
        acc[2] = acc[2].wrapping_add(i32::from(wc) * xj);
    }
    acc
}

/// Three rows of [`dot_i16`] against one pass over `x`; each equals [`dot_i16`] of that row
/// over the common prefix.
pub fn dot3_i16(w: [I16Le<'_>; 3], x: &[i16]) -> [i64; 3] {
    let [a, b, c] = w;
    match (a.aligned(), b.aligned(), c.aligned()) {
        (Some(a), Some(b), Some(c)) => {
            let mut acc = [0i64; 3];
            for (((&wa, &wb), &wc), &xj) in a.iter().zip(b).zip(c).zip(x) {
                let xj = i32::from(xj);
                acc[0] = acc[0].wrapping_add(i64::from(i32::from(wa) * xj));
                acc[1] = acc[1].wrapping_add(i64::from(i32::from(wb) * xj));
                acc[2] = acc[2].wrapping_add(i64::from(i32::from(wc) * xj));
            }
            acc
        }
        _ => {
            let n = x.len().min(a.len()).min(b.len()).min(c.len());
            let x = x.get(..n).unwrap_or(&[]);
            [dot_i16(a, x), dot_i16(b, x), dot_i16(c, x)]
        }
    }
}

/// `Σ_j w[j] · x[j]` of `i16` weights and `i16` values in an `i64` (each product fits `i32`).
pub fn dot_i16(w: I16Le<'_>, x: &[i16]) -> i64 {
    match w.aligned() {
        Some(w) => w.iter().zip(x).fold(0i64, |acc, (&wj, &xj)| {
            acc.wrapping_add(i64::from(i32::from(wj) * i32::from(xj)))
        }),
        None => w.iter().zip(x).fold(0i64, |acc, (wj, &xj)| {
            acc.wrapping_add(i64::from(i32::from(wj) * i32::from(xj)))
        }),
    }
}

/// Words of the packed form of an observation (the longest `i8` layer input): packed on DSP
/// targets, and everywhere for layers in row quads.
const OBS_WORDS: usize = crate::dsp::packed_len(MAX_INT8_COLS);

/// An activation vector that many `i8` rows multiply: on the Cortex-M4 (`thumbv7em`) packed
/// once for the `SMLAD` kernels ([`crate::dsp`]), elsewhere used as it is by the portable
/// kernels. Both give the same sums, bit for bit.
#[derive(Debug, Clone, Copy)]
pub struct Operand<'x> {
    x: &'x [i16],
    packed: &'x [u32],
    /// `Some(128 · Σ x)` when `packed` holds the natural pairs of [`crate::dsp::pack_pairs`]
    /// (for layers in row quads), `None` for [`crate::dsp::pack_i8_operand`]'s order.
    pairs_correction: Option<i32>,
}

impl<'x> Operand<'x> {
    /// `x`, packed into `buf` on DSP targets (`buf` needs [`crate::dsp::packed_len`]`(x.len())`
    /// words there; a shorter one packs a prefix and the rest runs scalar).
    #[inline]
    pub fn new(x: &'x [i16], buf: &'x mut [u32]) -> Self {
        #[cfg(aps_dsp)]
        let packed = crate::dsp::pack_i8_operand(x, buf);
        #[cfg(not(aps_dsp))]
        let packed: &[u32] = {
            let _ = buf;
            &[]
        };
        Operand {
            x,
            packed,
            pairs_correction: None,
        }
    }

    /// `x` packed into `buf` in natural pairs for layers stored in row quads (numeric kind 3),
    /// on every target (`buf` needs [`crate::dsp::packed_len`]`(x.len())` words; with a
    /// shorter one the layers take their scalar path).
    #[inline]
    pub fn pairs(x: &'x [i16], buf: &'x mut [u32]) -> Self {
        let (packed, correction) = crate::dsp::pack_pairs(x, buf);
        Operand {
            x,
            packed,
            pairs_correction: Some(correction),
        }
    }

    /// `out[r]` = [`dot_i8`] of these values with row `r` of a layer stored in row quads
    /// (quads `quad_stride` bytes apart from `weights[0]`, each row with `row_len` columns
    /// from there on) in one loop over the layer ([`crate::dsp::quad_sums`], finishing the
    /// leading rows with `finish`), and how many leading rows are finished; `None`, with
    /// nothing written, when these values are not packed in pairs, the packing does not cover
    /// `x`, a row cannot hold its zero-filled last group or the layer is not 4-byte aligned.
    #[inline]
    pub fn quad_sums(
        &self,
        weights: &[u8],
        quad_stride: usize,
        row_len: usize,
        finish: Option<crate::dsp::HighWordFinish<'_>>,
        out: &mut [i32],
    ) -> Option<usize> {
        let correction = self.pairs_correction?;
        let groups = self.x.len().div_ceil(4);
        if groups > self.packed.len() / 2 || groups * 4 > row_len {
            return None;
        }
        crate::dsp::quad_sums(
            weights,
            quad_stride,
            (self.packed, correction),
            groups,
            finish,
            out,
        )
    }

    /// The values.
    pub fn values(&self) -> &'x [i16] {
        self.x
    }

    /// [`dot_i8`] of row `w` with these values: the row-wise path, which the M4 takes only
    /// when [`layer_sums`](Self::layer_sums) cannot serve (a packing buffer too short for
    /// `x`), so it runs the portable kernel there too (the packed row kernels,
    /// [`crate::dsp::dot_i8`] and [`crate::dsp::dot3_i8`], would add ≈ 1 KB of flash for a
    /// path the runtime's own buffers never take).
    #[inline]
    pub fn dot(&self, w: &[i8]) -> i32 {
        dot_i8(w, self.x)
    }

    /// [`dot3_i8`] of three rows with these values (the row-wise path, as [`dot`](Self::dot)).
    #[inline]
    pub fn dot3(&self, w: [&[i8]; 3]) -> [i32; 3] {
        dot3_i8(w, self.x)
    }

    /// On the M4, `out[r]` = [`dot_i8`] of these values with row `r` of a stored layer (rows
    /// of `row_len` bytes, `stride` apart from `weights[0]`) in one loop over the layer
    /// ([`crate::dsp::layer_sums`], which also finishes the leading rows with `finish`), and
    /// how many leading rows are finished; `None`, with nothing written, elsewhere or when the
    /// packed values do not cover `x` or a row cannot hold its zero-filled last group (the
    /// row-wise kernels then serve).
    #[inline]
    pub fn layer_sums(
        &self,
        weights: &[u8],
        stride: usize,
        row_len: usize,
        finish: Option<crate::dsp::HighWordFinish<'_>>,
        out: &mut [i32],
    ) -> Option<usize> {
        let groups = self.x.len().div_ceil(4);
        if !cfg!(aps_dsp) || groups > self.packed.len() / 2 || groups * 4 > row_len {
            return None;
        }
        Some(crate::dsp::layer_sums(
            weights,
            stride,
            self.packed,
            groups,
            finish,
            out,
        ))
    }
}

/// [`dot3_i16`] on the target's best kernel (`SMLALD` on the Cortex-M4).
#[inline]
fn dot3_i16_fast(w: [I16Le<'_>; 3], x: &[i16]) -> [i64; 3] {
    if cfg!(aps_dsp) {
        crate::dsp::dot3_i16(w, x)
    } else {
        dot3_i16(w, x)
    }
}

/// A vector of little-endian `i16` stored in bytes.
#[derive(Debug, Clone, Copy)]
pub struct I16Le<'a> {
    bytes: &'a [u8],
}

impl<'a> I16Le<'a> {
    /// The first `len` elements of `bytes` (fewer when `bytes` is shorter).
    #[inline]
    pub fn new(bytes: &'a [u8], len: usize) -> Self {
        let n = len.saturating_mul(2).min(bytes.len() & !1);
        I16Le {
            bytes: bytes.get(..n).unwrap_or(&[]),
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.bytes.len() / 2
    }

    /// Whether there are no elements.
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// Elements in order.
    pub fn iter(&self) -> impl Iterator<Item = i16> + 'a {
        self.bytes
            .chunks_exact(2)
            .map(|c| i16::from_le_bytes([c[0], c[1]]))
    }

    /// The little-endian bytes (two per element).
    #[inline]
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// Native view when 2-byte aligned on a little-endian target (same values).
    #[inline]
    fn aligned(&self) -> Option<&'a [i16]> {
        #[cfg(target_endian = "little")]
        {
            bytemuck::try_cast_slice(self.bytes).ok()
        }
        #[cfg(not(target_endian = "little"))]
        {
            None
        }
    }
}

/// Bytes of one stored row of `cols` elements of `elem_bytes` each: padded to 4.
pub const fn row_stride(cols: usize, elem_bytes: usize) -> usize {
    (cols * elem_bytes).div_ceil(4) * 4
}

/// Bytes of one quad (four rows) of an `i8` layer stored in row quads (numeric kind 3):
/// `4 · row_stride(cols, 1)`.
pub const fn quad_stride(cols: usize) -> usize {
    4 * row_stride(cols, 1)
}

/// Byte offset of element `(r, c)` in a layer stored in row quads, and whether it is a row's
/// high byte (stored as is) or low byte (stored `+ 128`): quad `r / 4`, then per column pair
/// `c / 2` eight bytes, word A (rows `4q`, `4q + 1`) then word B (rows `4q + 2`, `4q + 3`),
/// each word `[lo(c), hi(c), lo(c + 1), hi(c + 1)]` for columns `c`, `c + 1` (`c` even).
pub const fn quad_offset(cols: usize, r: usize, c: usize) -> (usize, bool) {
    let in_quad = r % 4;
    let offset = (r / 4) * quad_stride(cols) + (c / 2) * 8 + (in_quad / 2) * 4 + (c % 2) * 2;
    (offset + in_quad % 2, in_quad % 2 == 1)
}

/// A quantised linear layer read in place: `rows` requantisation pairs `(m: i32, shift: i32)`,
/// then `rows` rows of `cols` elements (`i8`, or `i16` for the recurrent layer), each row
/// zero-padded to a multiple of 4 bytes, and the `i32` Q.12 biases.
#[derive(Debug, Clone, Copy)]
pub struct QLinear<'a> {
    rows: usize,
    cols: usize,
    /// 1 or 2 (a byte, so that with `high_word` the view stays nine words: the C interface
    /// embeds a policy in fixed storage).
    elem_bytes: u8,
    /// `(m, shift)` of each row, as stored (two little-endian `i32`).
    requant: &'a [[u8; 8]],
    weights: &'a [u8],
    /// Each row's `i32` bias.
    bias: &'a [[u8; 4]],
    /// Every row's shift is in `33..=62`, where [`requantize`] needs only the product's high
    /// word (so [`finish_all`](Self::finish_all) skips the range checks).
    high_word: bool,
    /// The `i8` rows are stored in row quads (numeric kind 3, [`quad_offset`]), not one after
    /// the other.
    quads: bool,
}

impl<'a> QLinear<'a> {
    /// A view of a weight tensor's bytes and its bias tensor's bytes, or `None` when the
    /// lengths do not match `rows × cols` of `elem_bytes` (1 or 2).
    pub fn new(
        weight: &'a [u8],
        bias: &'a [u8],
        rows: usize,
        cols: usize,
        elem_bytes: usize,
    ) -> Option<Self> {
        if elem_bytes != 1 && elem_bytes != 2 {
            return None;
        }
        let stride = cols.checked_mul(elem_bytes)?.checked_add(3)? / 4 * 4;
        let pairs = rows.checked_mul(8)?;
        let total = pairs.checked_add(rows.checked_mul(stride)?)?;
        if weight.len() != total || bias.len() != rows.checked_mul(4)? {
            return None;
        }
        // elem_bytes is 1 or 2, checked above.
        Some(Self::from_parts(
            weight,
            bias,
            (rows, cols),
            elem_bytes as u8,
            false,
        ))
    }

    /// The view of `weight` (its `rows` pairs, then the rows' storage) and `bias`, whose
    /// lengths the caller has checked.
    fn from_parts(
        weight: &'a [u8],
        bias: &'a [u8],
        (rows, cols): (usize, usize),
        elem_bytes: u8,
        quads: bool,
    ) -> Self {
        let (requant, weights) = weight.split_at(rows * 8);
        let requant = requant.as_chunks::<8>().0;
        let high_word = requant
            .iter()
            .all(|pair| HIGH_WORD_SHIFTS.contains(&decode_pair(pair).1));
        QLinear {
            rows,
            cols,
            elem_bytes,
            requant,
            weights,
            bias: bias.as_chunks::<4>().0,
            high_word,
            quads,
        }
    }

    /// A view of an `i8` layer stored in row quads (numeric kind 3): `rows` pairs, then
    /// `⌈rows / 4⌉` quads of [`quad_stride`]`(cols)` bytes; `None` when the lengths do not
    /// match.
    pub fn in_quads(weight: &'a [u8], bias: &'a [u8], rows: usize, cols: usize) -> Option<Self> {
        let pairs = rows.checked_mul(8)?;
        let body = rows
            .div_ceil(4)
            .checked_mul(cols.checked_add(3)? / 4 * 16)?;
        if weight.len() != pairs.checked_add(body)? || bias.len() != rows.checked_mul(4)? {
            return None;
        }
        Some(Self::from_parts(weight, bias, (rows, cols), 1, true))
    }

    /// Whether the rows are stored in row quads (numeric kind 3). A constant in a build with
    /// only one of the features `int8-rows` and `int8-quads` (which loads only files of that
    /// layout), so the other layout's code is left out.
    #[inline]
    pub fn in_row_quads(&self) -> bool {
        match (cfg!(feature = "int8-rows"), cfg!(feature = "int8-quads")) {
            (true, true) => self.quads,
            (rows, _) => !rows,
        }
    }

    /// Element `(r, c)` of an `i8` layer (0 out of range), in either storage.
    #[inline]
    pub fn weight(&self, r: usize, c: usize) -> i32 {
        if r >= self.rows || c >= self.cols {
            return 0;
        }
        if !self.in_row_quads() {
            return self.row_i8(r).get(c).map_or(0, |&w| i32::from(w));
        }
        let (at, high) = quad_offset(self.cols, r, c);
        match self.weights.get(at) {
            Some(&b) if high => i32::from(b as i8),
            Some(&b) => i32::from((b ^ 0x80) as i8),
            None => 0,
        }
    }

    /// `sums[r] += w[r][c] · scale` (wrapping) for the rows `sums` has: a one-hot input
    /// column, gathered without a multiply per row (0 for a column out of range).
    pub fn add_column(&self, c: usize, scale: i32, sums: &mut [i32]) {
        if c >= self.cols {
            return;
        }
        if !self.in_row_quads() {
            for (s, row) in sums.iter_mut().zip(self.rows_i8()) {
                let w = row.get(c).map_or(0, |&w| i32::from(w));
                *s = s.wrapping_add(w * scale);
            }
            return;
        }
        // Rows 4q .. 4q + 4 of column c: the low and high byte of word A, then of word B.
        let (first, quad) = (quad_offset(self.cols, 0, c).0, quad_stride(self.cols));
        let (whole, last) = sums.as_chunks_mut::<4>();
        let at = |q: usize| {
            self.weights
                .get(first + q * quad..)
                .and_then(|b| b.first_chunk::<6>())
        };
        let value = |b: u8, high: bool| i32::from(if high { b } else { b ^ 0x80 } as i8) * scale;
        for (q, four) in whole.iter_mut().enumerate() {
            let Some(&[a0, a1, _, _, b0, b1]) = at(q) else {
                return;
            };
            four[0] = four[0].wrapping_add(value(a0, false));
            four[1] = four[1].wrapping_add(value(a1, true));
            four[2] = four[2].wrapping_add(value(b0, false));
            four[3] = four[3].wrapping_add(value(b1, true));
        }
        if let Some(b) = at(whole.len()) {
            let bytes = [(b[0], false), (b[1], true), (b[4], false), (b[5], true)];
            for (s, (b, high)) in last.iter_mut().zip(bytes) {
                *s = s.wrapping_add(value(b, high));
            }
        }
    }

    /// `Σ_j w[r][c0 + j] · x_j` over the columns from `c0` (wrapping, as [`dot_i8`]): the
    /// scalar path, bit-identical to the kernels, in either storage.
    pub fn row_dot(&self, r: usize, c0: usize, x: &[i16]) -> i32 {
        if !self.in_row_quads() {
            return dot_i8(self.row_i8(r).get(c0..).unwrap_or(&[]), x);
        }
        let n = self.cols.saturating_sub(c0).min(x.len());
        (0..n).fold(0i32, |acc, j| {
            acc.wrapping_add(self.weight(r, c0 + j) * i32::from(x[j]))
        })
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Bytes per stored element: 1 (`i8`) or 2 (`i16`).
    pub fn elem_bytes(&self) -> usize {
        usize::from(self.elem_bytes)
    }

    /// Row `r`'s element bytes (empty when out of range). `r · stride` cannot overflow for
    /// `r < rows` (`new` checked `rows · stride`), so one comparison and one slice check remain.
    #[inline]
    fn row_bytes(&self, r: usize) -> &'a [u8] {
        if r >= self.rows || self.in_row_quads() {
            return &[];
        }
        let len = self.cols * self.elem_bytes();
        let start = r * row_stride(self.cols, self.elem_bytes());
        self.weights.get(start..start + len).unwrap_or(&[])
    }

    /// Rows `first .. first + count` as a layer of their own (`None` when out of range).
    pub fn row_range(&self, first: usize, count: usize) -> Option<Self> {
        let end = first.checked_add(count).filter(|&e| e <= self.rows)?;
        let weights = if self.in_row_quads() {
            // Whole quads only: `first` a multiple of 4.
            if !first.is_multiple_of(4) {
                return None;
            }
            let quad = quad_stride(self.cols);
            self.weights.get(first / 4 * quad..end.div_ceil(4) * quad)?
        } else {
            let stride = row_stride(self.cols, self.elem_bytes());
            self.weights.get(first * stride..end * stride)?
        };
        Some(QLinear {
            rows: count,
            requant: self.requant.get(first..end)?,
            weights,
            bias: self.bias.get(first..end)?,
            ..*self
        })
    }

    /// Row `r` of an `i8` layer stored row after row (empty when out of range, and for a
    /// layer in row quads).
    #[inline]
    pub fn row_i8(&self, r: usize) -> &'a [i8] {
        bytemuck::cast_slice(self.row_bytes(r))
    }

    /// Row `r`'s requantisation pair `(m, shift)` (`(0, 0)`, which requantises to 0, when out
    /// of range).
    #[inline]
    pub fn requant(&self, r: usize) -> (i32, u32) {
        self.requant.get(r).map_or((0, 0), decode_pair)
    }

    /// Row `r`'s bias in Q.12.
    #[inline]
    pub fn bias(&self, r: usize) -> i32 {
        self.bias.get(r).map_or(0, |b| i32::from_le_bytes(*b))
    }

    /// Row `r`'s requantised `i8` sum `acc` plus its bias, in Q.12.
    #[inline]
    pub fn finish(&self, r: usize, acc: i32) -> i32 {
        let (m, shift) = self.requant(r);
        requantize(acc, m, shift).saturating_add(self.bias(r))
    }

    /// The rows of an `i8` layer in storage order (no per-row index arithmetic), each with its
    /// stored padding: [`row_stride`] elements, of which the first [`cols`](Self::cols) are the
    /// row. The kernels sum over the common prefix with their vector, so the padding meets
    /// nothing; the M4's packed kernels let its last group meet the vector's zero fill instead
    /// of running a scalar tail.
    #[inline]
    pub fn rows_i8(&self) -> impl Iterator<Item = &'a [i8]> + 'a {
        let rows = if self.in_row_quads() {
            &[][..]
        } else {
            self.weights
        };
        rows.chunks_exact(row_stride(self.cols, self.elem_bytes()))
            .map(|row| -> &'a [i8] { bytemuck::cast_slice(row) })
    }

    /// `out[r] = requant(Σ_j q_rj x_j) + b_r` (Q.12) for the first `out.len()` rows of an `i8`
    /// layer: the sums three rows per pass ([`dot3_i8`]; four rows spill registers on the
    /// Cortex-M4 and cost more), walking the rows in storage order, then the requantisation
    /// and biases in one pass. Not inlined: one copy serves every layer.
    #[inline(never)]
    pub fn forward_i8(&self, x: &Operand<'_>, out: &mut [i32]) {
        let rows = out.len().min(self.rows);
        let out = out.get_mut(..rows).unwrap_or(&mut []);
        let stride = row_stride(self.cols, 1);
        let finish = self.high_word.then_some(crate::dsp::HighWordFinish {
            pairs: self.requant,
            bias: self.bias,
        });
        if self.in_row_quads() {
            let quad = quad_stride(self.cols);
            let finished = x
                .quad_sums(self.weights, quad, stride, finish, out)
                .unwrap_or_else(|| {
                    for (r, o) in out.iter_mut().enumerate() {
                        *o = self.row_dot(r, 0, x.values());
                    }
                    0
                });
            let rest = out.get_mut(finished..).unwrap_or(&mut []);
            self.finish_rows(finished, rest);
            return;
        }
        if let Some(finished) = x.layer_sums(self.weights, stride, stride, finish, out) {
            let rest = out.get_mut(finished..).unwrap_or(&mut []);
            self.finish_rows(finished, rest);
            return;
        }
        let mut weights = self.rows_i8();
        let mut blocks = out.chunks_exact_mut(3);
        for block in &mut blocks {
            let (Some(a), Some(b), Some(c)) = (weights.next(), weights.next(), weights.next())
            else {
                break;
            };
            block.copy_from_slice(&x.dot3([a, b, c]));
        }
        for (o, w) in blocks.into_remainder().iter_mut().zip(weights) {
            *o = x.dot(w);
        }
        self.finish_all(out);
    }

    /// [`forward_i8`](Self::forward_i8) for the `i16` recurrent layer of numeric kind 1
    /// (`i64` sums, [`requantize_wide`]).
    #[inline(never)]
    pub fn forward_i16(&self, x: &[i16], out: &mut [i32]) {
        let rows = out.len().min(self.rows);
        let out = out.get_mut(..rows).unwrap_or(&mut []);
        let mut weights = self
            .weights
            .chunks_exact(row_stride(self.cols, self.elem_bytes()))
            .map(|row| I16Le::new(row, self.cols));
        let requant = self.requant.iter().map(decode_pair);
        let mut outputs = out.iter_mut().zip(requant).zip(self.bias);
        while let (Some(a), Some(b), Some(c)) = (weights.next(), weights.next(), weights.next()) {
            let sums = dot3_i16_fast([a, b, c], x);
            for (sum, ((o, (m, shift)), bias)) in sums.into_iter().zip(outputs.by_ref()) {
                *o = requantize_wide(sum, m, shift).saturating_add(i32::from_le_bytes(*bias));
            }
        }
        // The GRU's 3 d_h rows leave no remainder; another layer's last rows reuse the
        // three-row kernel (one copy of it in flash).
        for (w, ((o, (m, shift)), bias)) in weights.zip(outputs) {
            let [sum, _, _] = dot3_i16_fast([w, w, w], x);
            *o = requantize_wide(sum, m, shift).saturating_add(i32::from_le_bytes(*bias));
        }
    }

    /// `out[r] = requant(out[r]) + b_r` for the `i8` sums of the first `out.len()` rows.
    fn finish_all(&self, out: &mut [i32]) {
        self.finish_rows(0, out);
    }

    /// [`finish_all`](Self::finish_all) for the rows from `first` on (`out[0]` is row `first`).
    fn finish_rows(&self, first: usize, out: &mut [i32]) {
        let requant = self.requant.get(first..).unwrap_or(&[]);
        let bias = self.bias.get(first..).unwrap_or(&[]);
        let rows = out.iter_mut().zip(requant).zip(bias);
        if self.high_word {
            for ((o, pair), bias) in rows {
                let (m, shift) = decode_pair(pair);
                *o = requantize_high_word(*o, m, shift).saturating_add(i32::from_le_bytes(*bias));
            }
        } else {
            for ((o, pair), bias) in rows {
                let (m, shift) = decode_pair(pair);
                *o = requantize(*o, m, shift).saturating_add(i32::from_le_bytes(*bias));
            }
        }
    }
}

/// A stored requantisation pair `(m, shift)`; a negative shift (refused on load) reads as 0.
#[inline]
pub(crate) fn decode_pair(pair: &[u8; 8]) -> (i32, u32) {
    // Two 32-bit loads on the Cortex-M4 (byte-wise destructuring costs eight).
    let (m, shift) = pair.split_at(4);
    let word = |b: &[u8]| b.first_chunk::<4>().map_or(0, |w| i32::from_le_bytes(*w));
    (word(m), u32::try_from(word(shift)).unwrap_or(0))
}

/// The integer network's layers (see [`crate::format`] for the byte layout).
#[derive(Debug, Clone, Copy)]
pub struct QNet<'a> {
    /// `f_ξ` and `f_φ`, when the intention encoder is present.
    pub encoder: Option<(QLinear<'a>, QLinear<'a>)>,
    /// `fc1`, `[d_h][d_x]`.
    pub fc1: QLinear<'a>,
    /// Which `fc1` columns read which part of the agent input (from the header, at load).
    pub fc1_layout: Fc1Layout,
    /// GRU input side, `i8`, `[3 d_h][d_h]`.
    pub gru_ih: QLinear<'a>,
    /// GRU hidden side, `i16`, `[3 d_h][d_h]`.
    pub gru_hh: QLinear<'a>,
    /// `fc2`, `[n_actions][d_h]`.
    pub fc2: QLinear<'a>,
}

/// `ReLU` then saturation to a Q3.12 `i16`.
fn relu_i16(v: i32) -> i16 {
    saturate_i16(v.max(0))
}

impl<'a> QNet<'a> {
    /// `x` as an operand of this network's `i8` layers: packed for row quads when the file
    /// stores them so (numeric kind 3), else as [`Operand::new`] does.
    #[inline]
    pub fn operand<'x>(&self, x: &'x [i16], buf: &'x mut [u32]) -> Operand<'x> {
        if self.fc1.in_row_quads() {
            Operand::pairs(x, buf)
        } else {
            Operand::new(x, buf)
        }
    }

    /// One step up to the new hidden state: reads `h` (Q0.15) and writes `h'` into it, for
    /// agent `agent_id` after `last_action` (`None` at the first step); `obs` is Q3.12. `H`
    /// bounds `d_h` and `d_e` (the caller has checked every length, id and action; mismatched
    /// lengths use common prefixes and never panic). Q-values then come from
    /// [`q_value`](Self::q_value).
    pub fn step<const H: usize>(
        &self,
        obs: &[i16],
        agent_id: usize,
        last_action: Option<usize>,
        h: &mut [i16],
    ) {
        let d_h = self.fc1.rows().min(H).min(h.len());
        let mut y = [0i16; H];
        let y = y.get_mut(..d_h).unwrap_or(&mut []);
        self.input_layers::<H>(obs, agent_id, last_action, y);
        self.gru_cell::<H>(y, h);
    }

    /// `y = ReLU(fc1([o, onehot(a_prev), onehot(i), l]))` with `l` from the intention
    /// encoder, for `y.len()` rows. Not inlined, so its buffers (the packed observation
    /// among them) and the GRU's share the stack instead of adding up.
    #[inline(never)]
    fn input_layers<const H: usize>(
        &self,
        obs: &[i16],
        agent_id: usize,
        last_action: Option<usize>,
        y: &mut [i16],
    ) {
        // The observation feeds f_ξ and fc1: packed once (on the M4). Cut to fc1's observation
        // columns, so that whole fc1 rows can multiply it (a longer one never reaches here).
        let obs = obs.get(..self.fc1_layout.obs_end).unwrap_or(obs);
        let mut obs_words = [0u32; OBS_WORDS];
        let obs = self.operand(obs, &mut obs_words);
        // Intention encoder: l = f_φ(ReLU(f_ξ(o))), both Q3.12.
        let mut acc = [0i32; H];
        let mut embed = [0i16; H];
        let mut l = [0i16; H];
        let mut words = [0u32; H];
        let l: &[i16] = match &self.encoder {
            Some((f_xi, f_phi)) => {
                let d_e = f_xi.rows().min(H);
                let acc = acc.get_mut(..d_e).unwrap_or(&mut []);
                f_xi.forward_i8(&obs, acc);
                let embed = embed.get_mut(..d_e).unwrap_or(&mut []);
                for (e, &a) in embed.iter_mut().zip(acc.iter()) {
                    *e = relu_i16(a);
                }
                f_phi.forward_i8(&self.operand(embed, &mut words), acc);
                let l = l.get_mut(..d_e).unwrap_or(&mut []);
                for (v, &a) in l.iter_mut().zip(acc.iter()) {
                    *v = saturate_i16(a);
                }
                l
            }
            None => &[],
        };

        // y = ReLU(fc1([o, onehot(a_prev), onehot(i), l])) without building x.
        let layout = &self.fc1_layout;
        let action_col = layout.action_col(last_action);
        let agent_col = layout.agent_col(agent_id);
        let one_hot = |row: &[i8], col: Option<usize>| -> i32 {
            col.and_then(|c| row.get(c))
                .map_or(0, |&w| i32::from(w) * ACT_ONE)
        };
        // Each row's sum: observation columns, the one-hot columns, then the intention
        // columns, in this fixed order; then requantisation, bias and ReLU in one pass.
        let l_start = layout.intention_start();
        let l = self.operand(l, &mut words);
        let sums = acc.get_mut(..y.len()).unwrap_or(&mut []);
        let row_sum = |row: &[i8], obs_sum: i32, l_sum: i32| -> i32 {
            obs_sum
                .wrapping_add(one_hot(row, action_col))
                .wrapping_add(one_hot(row, agent_col))
                .wrapping_add(l_sum)
        };
        // The observation is at most `obs_end` long and the kernels sum over the common prefix,
        // so a whole row serves for its observation part (on the M4 the last group of four then
        // meets the next columns times the packed observation's zero fill, with no tail).
        let obs_part = |row: &'a [i8]| row;
        let l_part = |row: &'a [i8]| row.get(l_start..).unwrap_or(&[]);
        let stride = row_stride(self.fc1.cols(), 1);
        let mut l_sums = [0i32; H];
        let l_sums = l_sums.get_mut(..sums.len()).unwrap_or(&mut []);
        let weights = self.fc1.weights;
        let l_weights = weights.get(l_start..).unwrap_or(&[]);
        let l_row = stride.saturating_sub(l_start);
        if self.fc1.in_row_quads() {
            self.fc1_quads(&obs, &l, l_start, sums, l_sums);
            self.fc1_finish(sums, l_sums, [action_col, agent_col], y);
            return;
        }
        // On the M4: the observation and intention parts, one loop over the layer each.
        if obs
            .layer_sums(weights, stride, stride, None, sums)
            .is_some()
            && (l.values().is_empty()
                || l.layer_sums(l_weights, stride, l_row, None, l_sums)
                    .is_some())
        {
            if l.values().is_empty() {
                l_sums.fill(0);
            }
            self.fc1_finish(sums, l_sums, [action_col, agent_col], y);
            return;
        }
        let mut rows = self.fc1.rows_i8();
        let mut blocks = sums.chunks_exact_mut(3);
        for block in &mut blocks {
            let (Some(a), Some(b), Some(c)) = (rows.next(), rows.next(), rows.next()) else {
                break;
            };
            let three = [a, b, c];
            let obs_sums = obs.dot3(three.map(obs_part));
            let l_sums = if l.values().is_empty() {
                [0; 3]
            } else {
                l.dot3(three.map(l_part))
            };
            for (k, sum) in block.iter_mut().enumerate() {
                *sum = row_sum(three[k], obs_sums[k], l_sums[k]);
            }
        }
        for (sum, row) in blocks.into_remainder().iter_mut().zip(rows) {
            *sum = row_sum(row, obs.dot(obs_part(row)), l.dot(l_part(row)));
        }
        self.fc1.finish_all(sums);
        for (y_k, &sum) in y.iter_mut().zip(sums.iter()) {
            *y_k = relu_i16(sum);
        }
    }

    /// `fc1`'s observation and intention sums for a layer in row quads: one loop over the
    /// layer each (the intention part from its column on, when that column is even), else
    /// the scalar path.
    #[inline(never)]
    fn fc1_quads(
        &self,
        obs: &Operand<'_>,
        l: &Operand<'_>,
        l_start: usize,
        sums: &mut [i32],
        l_sums: &mut [i32],
    ) {
        let fc1 = &self.fc1;
        let (stride, quad) = (row_stride(fc1.cols(), 1), quad_stride(fc1.cols()));
        if obs
            .quad_sums(fc1.weights, quad, stride, None, sums)
            .is_none()
        {
            for (r, s) in sums.iter_mut().enumerate() {
                *s = fc1.row_dot(r, 0, obs.values());
            }
        }
        if l.values().is_empty() {
            l_sums.fill(0);
            return;
        }
        // Column c (even) of every row of a quad starts at byte 4c of the quad.
        let from_l = fc1.weights.get(4 * l_start..).unwrap_or(&[]);
        let row_len = stride.saturating_sub(l_start);
        let fast =
            l_start.is_multiple_of(2) && l.quad_sums(from_l, quad, row_len, None, l_sums).is_some();
        if !fast {
            for (r, s) in l_sums.iter_mut().enumerate() {
                *s = fc1.row_dot(r, l_start, l.values());
            }
        }
    }

    /// `y = ReLU(requant(sums + one-hot columns + l_sums) + b)` for `fc1`'s rows, given the
    /// observation part's sums (`sums`, overwritten) and the intention part's (`l_sums`).
    /// Not generic: one copy, compiled with the runtime's optimisation settings.
    #[inline(never)]
    fn fc1_finish(
        &self,
        sums: &mut [i32],
        l_sums: &[i32],
        one_hot_cols: [Option<usize>; 2],
        y: &mut [i16],
    ) {
        for (sum, &l_sum) in sums.iter_mut().zip(l_sums) {
            *sum = sum.wrapping_add(l_sum);
        }
        for c in one_hot_cols.into_iter().flatten() {
            self.fc1.add_column(c, ACT_ONE, sums);
        }
        self.fc1.finish_all(sums);
        for (y_k, &sum) in y.iter_mut().zip(sums.iter()) {
            *y_k = relu_i16(sum);
        }
    }

    /// `h' = GRUCell(y, h)` in place: both gate layers first, three rows per pass in storage
    /// order (r, z, n chunks), then the gates unit by unit.
    #[inline(never)]
    fn gru_cell<const H: usize>(&self, y: &[i16], h: &mut [i16]) {
        let d_h = y.len();
        let mut y_words = [0u32; H];
        let y = self.operand(y, &mut y_words);
        let mut gi = [[0i32; 3]; H];
        let gi = gi.as_flattened_mut().get_mut(..3 * d_h).unwrap_or(&mut []);
        self.gru_ih.forward_i8(&y, gi);
        let mut gh = [[0i32; 3]; H];
        let gh = gh.as_flattened_mut().get_mut(..3 * d_h).unwrap_or(&mut []);
        if self.gru_hh.elem_bytes() == 1 || !cfg!(feature = "int8-rows") {
            // W_hh in i8 (numeric kind 2): h is one more operand of the i8 kernels.
            let mut h_words = [0u32; H];
            self.gru_hh.forward_i8(&self.operand(h, &mut h_words), gh);
        } else {
            self.gru_hh.forward_i16(h, gh);
        }
        gru_gates(gi, gh, h);
    }

    /// `Q[a] = fc2(h)[a]` in Q.12 (0 for an action out of range).
    pub fn q_value(&self, a: usize, h: &[i16]) -> i32 {
        if a >= self.fc2.rows() {
            return 0;
        }
        self.fc2.finish(a, self.fc2.row_dot(a, 0, h))
    }

    /// `out[k] = Q[first + k]` ([`q_value`](Self::q_value) of each, bit for bit) for the
    /// actions in range, with `h` an operand of this network ([`operand`](Self::operand),
    /// packed once by a caller that asks for many chunks of actions); the rest of `out` is 0.
    /// On the M4 (and for row quads) one pass of the layer loop over those rows of `fc2`,
    /// elsewhere one `q_value` per action.
    #[inline(never)]
    pub fn q_values_of(&self, first: usize, h: &Operand<'_>, out: &mut [i32]) {
        let rows = self.fc2.rows().saturating_sub(first).min(out.len());
        let (mine, rest) = out.split_at_mut(rows);
        rest.fill(0);
        if cfg!(aps_dsp) || self.fc2.in_row_quads() {
            if let Some(layer) = self.fc2.row_range(first, rows) {
                layer.forward_i8(h, mine);
                return;
            }
        }
        for (k, q) in mine.iter_mut().enumerate() {
            *q = self.q_value(first + k, h.values());
        }
    }
}

/// The GRU's gates unit by unit, `h` updated in place from the two gate layers' outputs `gi`,
/// `gh` (`[r, z, n]` chunks of `h.len()` each, Q.12): not generic (one copy, compiled with the
/// runtime's optimisation settings wherever the caller's generic code is instantiated).
#[inline(never)]
fn gru_gates(gi: &[i32], gh: &[i32], h: &mut [i16]) {
    let d_h = h.len();
    let (gi_r, gi_zn) = gi.split_at(d_h.min(gi.len()));
    let (gi_z, gi_n) = gi_zn.split_at(d_h.min(gi_zn.len()));
    let (gh_r, gh_zn) = gh.split_at(d_h.min(gh.len()));
    let (gh_z, gh_n) = gh_zn.split_at(d_h.min(gh_zn.len()));
    let pre_activations = gi_r.iter().zip(gh_r).zip(gi_z.iter().zip(gh_z));
    let units = pre_activations.zip(gi_n.iter().zip(gh_n)).zip(h.iter_mut());
    for (((r_pre, z_pre), (&i_n, &h_n)), h_j) in units {
        let r = sigmoid_q15(r_pre.0.saturating_add(*r_pre.1));
        let z = sigmoid_q15(z_pre.0.saturating_add(*z_pre.1));
        let n = tanh_q15(i_n.saturating_add(mul_q15(r, h_n)));
        // Every gate has read the old h (the layers above), so h_j is updated in place.
        *h_j = saturate_i16(n.saturating_add(mul_q15_gate(z, i32::from(*h_j) - n)));
    }
}

/// Index and value of the largest `q[a]` with `avail[a]`; ties go to the lowest index. `None`
/// when nothing is available. The `i32` entry point of the one masked-argmax rule,
/// [`crate::kernels::argmax_masked_generic`].
pub fn argmax_masked_i32(q: &[i32], avail: &[bool]) -> Option<(usize, i32)> {
    crate::kernels::argmax_masked_generic(q.iter().copied(), avail)
}
