//! The quantiser (with `std`): f32 weights → a numeric-kind-1 (int8) weights file.
//!
//! Deterministic: computed in f64 with round-half-away-from-zero (`f64::round`) everywhere, so
//! the same f32 weights always give the same bytes on every host.
//!
//! Per weight row `r` with `b`-bit levels `L = 2^(b−1) − 1` (127 for `i8`; 32767 for the `i16`
//! recurrent `W_hh`, or fewer levels with [`QuantizeOptions::recurrent_bits`]):
//! `s_r = max_j |w_rj| / L`, `q_rj = round(w_rj / s_r)`, and the requantisation pair
//! `(m, shift)` of `M_r = s_r · 2^(12 − f_in)` (`f_in` = 12 for layers reading Q3.12, 15 for
//! those reading the Q0.15 state): `M_r = f · 2^e` with `f ∈ [0.5, 1)`, `m = round(f · 2^31)`,
//! `shift = 31 − e` (halving `m` while `shift > 62`). Biases: `round(b · 4096)`.

use std::vec::Vec;

use crate::error::WriteError;
use crate::fixed::{self, ACT_FRAC_BITS, STATE_FRAC_BITS};
use crate::format::{
    self, write_raw_bytes, F32Weights, ModelSpec, NumericKind, ParsedFile, TensorId,
};
use crate::LoadError;

/// Choices of the quantiser.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QuantizeOptions {
    /// Bits of the recurrent weights `W_hh`, clamped to `2..=16` (`2..=8` when
    /// `compact_recurrent`). 16 (the default) uses the full `i16` range; fewer bits space the
    /// levels `2^(16 − bits)` apart (`2^(8 − bits)` in `i8`), e.g. 8 reproduces an all-`i8`
    /// model in the `i16` layout for comparison.
    pub recurrent_bits: u32,
    /// Store `W_hh` in `i8` as well: numeric kind 2 ([`NumericKind::Int8Compact`]), half the
    /// recurrent bytes and the `i8` kernels for it. Its decisions are bit-identical to kind 1
    /// with the same `recurrent_bits` (≤ 8).
    pub compact_recurrent: bool,
    /// With `compact_recurrent`: store the rows in quads, numeric kind 3
    /// ([`NumericKind::Int8Interleaved`]), the layout of the Cortex-M4's fastest kernel.
    /// The same numbers as kind 2, so the same decisions, bit for bit.
    pub row_quads: bool,
}

impl Default for QuantizeOptions {
    fn default() -> Self {
        QuantizeOptions {
            recurrent_bits: 16,
            compact_recurrent: false,
            row_quads: false,
        }
    }
}

impl QuantizeOptions {
    /// Numeric kind 2: every weight in `i8`, `W_hh` included.
    pub const COMPACT: QuantizeOptions = QuantizeOptions {
        recurrent_bits: 8,
        compact_recurrent: true,
        row_quads: false,
    };

    /// Numeric kind 3: kind 2's numbers with the rows stored in quads.
    pub const INTERLEAVED: QuantizeOptions = QuantizeOptions {
        recurrent_bits: 8,
        compact_recurrent: true,
        row_quads: true,
    };
}

/// Quantises an f32 model to the int8 kind with the default options ([`quantize_int8_with`]).
///
/// # Errors
/// As [`quantize_int8_with`].
pub fn quantize_int8(spec: &ModelSpec, weights: &F32Weights<'_>) -> Result<Vec<u8>, WriteError> {
    quantize_int8_with(spec, weights, &QuantizeOptions::default())
}

/// Quantises an f32 model (`spec`'s numeric kind is ignored) to a numeric-kind-1 file.
///
/// # Errors
/// Every check of [`format::write_f32`]; [`WriteError::Spec`] with
/// [`LoadError::IntegerRange`] when an `i8` layer has more than
/// [`fixed::MAX_INT8_COLS`] columns; [`WriteError::OutOfRange`] for a bias beyond ±524 288 or
/// a row scale too large for the requantisation pair.
pub fn quantize_int8_with(
    spec: &ModelSpec,
    weights: &F32Weights<'_>,
    options: &QuantizeOptions,
) -> Result<Vec<u8>, WriteError> {
    let f32_spec = ModelSpec {
        numeric_kind: NumericKind::F32,
        ..*spec
    };
    // Every length, presence and finiteness check of the f32 writer.
    format::write_f32(&f32_spec, weights)?;
    let (kind, recurrent_bits) = if options.compact_recurrent && options.row_quads {
        (
            NumericKind::Int8Interleaved,
            options.recurrent_bits.clamp(2, 8),
        )
    } else if options.compact_recurrent {
        (NumericKind::Int8Compact, options.recurrent_bits.clamp(2, 8))
    } else {
        (NumericKind::Int8, options.recurrent_bits.clamp(2, 16))
    };
    let int_spec = ModelSpec {
        numeric_kind: kind,
        ..*spec
    };
    let mut data = Vec::new();
    for &(id, shape) in &int_spec.tensor_table() {
        let tensor = weights.tensor(id).unwrap_or(&[]);
        if id.is_bias() {
            for (index, &b) in tensor.iter().enumerate() {
                let v = (f64::from(b) * f64::from(fixed::ACT_ONE)).round();
                if v.abs() > f64::from(i32::MAX) {
                    return Err(WriteError::OutOfRange { tensor: id, index });
                }
                data.extend_from_slice(&(v as i32).to_le_bytes());
            }
            continue;
        }
        let (rows, cols) = (shape.rows as usize, shape.cols as usize);
        let elem = kind.element_bytes(id);
        if elem == 1 && cols > fixed::MAX_INT8_COLS {
            return Err(WriteError::Spec(LoadError::IntegerRange {
                tensor: id,
                cols,
                max: fixed::MAX_INT8_COLS,
            }));
        }
        let in_frac = match id {
            TensorId::GruWeightHh | TensorId::Fc2Weight => STATE_FRAC_BITS,
            _ => ACT_FRAC_BITS,
        };
        let bits = if id == TensorId::GruWeightHh {
            recurrent_bits
        } else {
            8
        };
        let levels = f64::from((1u32 << (bits - 1)) - 1);
        // Storage wider than the bits: levels spaced 2^(8 · elem − bits) apart.
        let spread = 1i32 << (8 * elem as u32 - bits);
        let mut pairs = Vec::with_capacity(rows * 8);
        let mut body = Vec::with_capacity(rows * fixed::row_stride(cols, elem));
        for r in 0..rows {
            let row = tensor.get(r * cols..(r + 1) * cols).unwrap_or(&[]);
            let max = row.iter().fold(0.0f64, |m, &w| m.max(f64::from(w).abs()));
            let scale = if max > 0.0 { max / levels } else { 0.0 };
            let stored_scale = scale / f64::from(spread);
            let real = stored_scale * libm::exp2(f64::from(ACT_FRAC_BITS) - f64::from(in_frac));
            let (m, shift) = multiplier(real).ok_or(WriteError::OutOfRange {
                tensor: id,
                index: r,
            })?;
            pairs.extend_from_slice(&m.to_le_bytes());
            pairs.extend_from_slice(&shift.to_le_bytes());
            let start = body.len();
            for &w in row {
                let q = if scale > 0.0 {
                    (f64::from(w) / scale).round().clamp(-levels, levels) as i32
                } else {
                    0
                };
                if elem == 1 {
                    body.push((q * spread) as i8 as u8);
                } else {
                    body.extend_from_slice(&((q * spread) as i16).to_le_bytes());
                }
            }
            body.resize(start + fixed::row_stride(cols, elem), 0);
        }
        data.extend_from_slice(&pairs);
        if kind == NumericKind::Int8Interleaved {
            data.extend_from_slice(&to_row_quads(&body, rows, cols));
        } else {
            data.extend_from_slice(&body);
        }
    }
    write_raw_bytes(&int_spec.header(), &data)
}

/// Row-major `i8` rows (each padded to [`fixed::row_stride`]) re-laid out in row quads
/// ([`fixed::quad_offset`]): low bytes `+ 128`, and every byte outside the rows and columns
/// the value 0.
fn to_row_quads(body: &[u8], rows: usize, cols: usize) -> Vec<u8> {
    let stride = fixed::row_stride(cols, 1);
    let quad = fixed::quad_stride(cols);
    let mut out = std::vec![0u8; rows.div_ceil(4) * quad];
    for r in 0..rows.div_ceil(4) * 4 {
        for c in 0..stride {
            let value = if r < rows && c < cols {
                body[r * stride + c]
            } else {
                0
            };
            let (at, high) = fixed::quad_offset(cols, r, c);
            out[at] = if high { value } else { value ^ 0x80 };
        }
    }
    out
}

/// The Q31 multiplier and right shift of a positive real multiplier (see the module doc);
/// `(0, 31)` for 0, `None` when it would need a shift below 1.
fn multiplier(real: f64) -> Option<(i32, i32)> {
    if real <= 0.0 {
        return Some((0, 31));
    }
    let (frac, exp) = libm::frexp(real);
    let mut m = (frac * libm::exp2(31.0)).round() as i64;
    let mut exp = exp;
    if m == 1i64 << 31 {
        m = 1 << 30;
        exp += 1;
    }
    let mut shift = 31 - exp;
    if shift < 1 {
        return None;
    }
    while shift > 62 {
        m = (m + 1) >> 1;
        shift -= 1;
    }
    Some((i32::try_from(m).ok()?, shift))
}

/// Every tensor of an f32 file as `f32` values, in table order; `None` for another kind.
pub fn decode_f32_tensors(parsed: &ParsedFile<'_>) -> Option<Vec<(TensorId, Vec<f32>)>> {
    if parsed.spec.numeric_kind != NumericKind::F32 {
        return None;
    }
    Some(
        parsed
            .spec
            .tensor_table()
            .iter()
            .map(|&(id, _)| {
                let bytes = parsed.tensors.get(id as usize).copied().unwrap_or(&[]);
                let values = bytes
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect();
                (id, values)
            })
            .collect(),
    )
}

/// Quantises an f32 weights file (as an exporter's `--quantize int8` would).
///
/// # Errors
/// [`WriteError::Source`] when the file does not load, [`WriteError::NumericKind`] when it
/// is not f32, otherwise as [`quantize_int8_with`].
pub fn quantize_int8_file(
    f32_file: &[u8],
    options: &QuantizeOptions,
) -> Result<Vec<u8>, WriteError> {
    let parsed = format::parse(f32_file).map_err(WriteError::Source)?;
    let tensors = decode_f32_tensors(&parsed).ok_or(WriteError::NumericKind)?;
    let get = |id: TensorId| -> &[f32] {
        tensors
            .iter()
            .find(|(t, _)| *t == id)
            .map_or(&[][..], |(_, v)| v.as_slice())
    };
    let weights = F32Weights::from_lookup(parsed.spec.features, get);
    quantize_int8_with(&parsed.spec, &weights, options)
}
