//! The Cortex-M4 DSP kernels (`src/dsp.rs`) through their portable twins: the instruction
//! models against their ISA definitions, and the packed kernels against the portable integer
//! kernels of `src/fixed.rs`, bit for bit, on any lengths, offsets and extreme values. (On the
//! M4 the same kernels run the real instructions; `firmware/run-qemu.sh int8` checks those
//! bit-exactly against the host.)

use proptest::prelude::*;
use runtime::dsp::{self, packed_len, portable};
use runtime::fixed::{self, I16Le};

fn halves(v: u32) -> (i32, i32) {
    (
        i32::from(v as u16 as i16),
        i32::from((v >> 16) as u16 as i16),
    )
}

proptest! {
    #[test]
    fn the_instruction_models_follow_the_isa(a in any::<u32>(), b in any::<u32>(), acc in any::<i32>(), acc64 in any::<i64>()) {
        let bytes = a.to_le_bytes().map(|v| i32::from(v as i8));
        prop_assert_eq!(halves(portable::sxtb16(a)), (bytes[0], bytes[2]));
        prop_assert_eq!(halves(portable::sxtb16_ror8(a)), (bytes[1], bytes[3]));
        let ((a0, a1), (b0, b1)) = (halves(a), halves(b));
        let exact = i64::from(acc) + i64::from(a0) * i64::from(b0) + i64::from(a1) * i64::from(b1);
        prop_assert_eq!(portable::smlad(a, b, acc), exact as i32); // modulo 2^32
        let exact64 = i128::from(acc64) + i128::from(a0 * b0) + i128::from(a1 * b1);
        prop_assert_eq!(portable::smlald(a, b, acc64), exact64 as i64); // modulo 2^64
    }

    /// Rows taken at any byte offset of a larger buffer (as `fc1`'s intention segment is),
    /// any length, every value: the packed kernels give the portable kernels' sums.
    #[test]
    fn packed_i8_kernels_equal_the_portable_ones(
        rows in proptest::collection::vec(proptest::collection::vec(any::<i8>(), 0..48), 3),
        x in proptest::collection::vec(any::<i16>(), 0..48),
        offset in 0usize..4,
        short_buffer in any::<bool>(),
    ) {
        let padded: Vec<Vec<i8>> = rows.iter().map(|r| {
            let mut v = vec![0i8; offset];
            v.extend_from_slice(r);
            v
        }).collect();
        let w = [0, 1, 2].map(|k| &padded[k][offset..]);
        let mut buf = vec![0u32; packed_len(x.len())];
        if short_buffer {
            buf.truncate(buf.len() / 2); // a prefix packed, the rest scalar
        }
        let packed = dsp::pack_i8_operand(&x, &mut buf);
        prop_assert_eq!(dsp::dot3_i8(w, packed, &x), fixed::dot3_i8(w, &x));
        for row in w {
            prop_assert_eq!(dsp::dot_i8(row, packed, &x), fixed::dot_i8(row, &x));
        }
    }

    /// A stored layer (rows `stride` bytes apart, any padding bytes) summed in one call, as
    /// the M4 runs `fc1`'s two parts and every other `i8` layer: each row's sum is the
    /// portable kernel's over the row's first `cols` bytes; rows the buffer cannot hold are 0.
    #[test]
    fn layer_sums_equal_the_portable_row_sums(
        rows in 0usize..11,
        x in proptest::collection::vec(any::<i16>(), 0..40),
        extra in 0usize..9,
        short_by in 0usize..3,
        bytes in proptest::collection::vec(any::<i8>(), 11 * 48),
    ) {
        let cols = x.len();
        let stride = packed_len(cols) * 2 + extra; // ≥ the zero-filled last group
        let weights: Vec<u8> = bytes.iter().take(rows * stride).map(|&b| b as u8).collect();
        let weights = &weights[..weights.len().saturating_sub(short_by)];
        let mut buf = vec![0u32; packed_len(cols)];
        let packed = dsp::pack_i8_operand(&x, &mut buf);
        let mut out = vec![i32::MIN; rows];
        let finished = dsp::layer_sums(weights, stride, packed, cols.div_ceil(4), None, &mut out);
        prop_assert_eq!(finished, 0);
        let mut sums = Vec::new();
        for (r, &sum) in out.iter().enumerate() {
            let row = weights.get(r * stride..).unwrap_or(&[]);
            let want = if row.len() >= cols.div_ceil(4) * 4 {
                fixed::dot_i8(bytemuck::cast_slice(&row[..cols]), &x)
            } else {
                0
            };
            prop_assert_eq!(sum, want, "row {} of {}", r, rows);
            sums.push(want);
        }
        // Finishing in the same pass: the rows of whole triples come out requantised (every
        // shift in 33..=62) and biased, as `fixed::requantize` plus a saturating bias.
        let (pairs, bias) = finishing(rows);
        let finish = dsp::HighWordFinish { pairs: &pairs, bias: &bias };
        let mut out = vec![i32::MIN; rows];
        let finished = dsp::layer_sums(weights, stride, packed, cols.div_ceil(4), Some(finish), &mut out);
        let need = cols.div_ceil(4) * 4; // bytes a row must hold
        let held = match weights.len().checked_sub(need) {
            Some(room) => room.checked_div(stride).map_or(usize::MAX, |k| k + 1),
            None => 0,
        };
        let whole = out.len().min(held);
        prop_assert_eq!(finished, whole / 3 * 3);
        for r in 0..rows {
            let want = if r < finished { finished_row(&pairs, &bias, r, sums[r]) } else { sums[r] };
            prop_assert_eq!(out[r], want, "finished row {} of {}", r, rows);
        }
    }

    /// The row-quad kernel (numeric kind 3) against the row-major portable sums: any rows
    /// (a partial last quad included), columns and values, with and without finishing.
    #[test]
    fn quad_sums_equal_the_portable_row_sums(
        rows in 0usize..11,
        x in proptest::collection::vec(any::<i16>(), 0..40),
        values in proptest::collection::vec(any::<i8>(), 11 * 40),
    ) {
        let cols = x.len();
        let w = |r: usize, c: usize| values[r * 40 + c];
        let quads = quad_bytes(rows, cols, w);
        let mut buf = vec![0u32; packed_len(cols)];
        let packed = dsp::pack_pairs(&x, &mut buf);
        let stride = fixed::quad_stride(cols);
        let mut out = vec![i32::MIN; rows];
        let groups = cols.div_ceil(4);
        let finished = dsp::quad_sums(&quads, stride, packed, groups, None, &mut out);
        prop_assert_eq!(finished, Some(0));
        let sums: Vec<i32> = (0..rows)
            .map(|r| {
                let row: Vec<i8> = (0..cols).map(|c| w(r, c)).collect();
                fixed::dot_i8(&row, &x)
            })
            .collect();
        prop_assert_eq!(&out, &sums);
        let (pairs, bias) = finishing(rows);
        let finish = dsp::HighWordFinish { pairs: &pairs, bias: &bias };
        let mut out = vec![i32::MIN; rows];
        let finished = dsp::quad_sums(&quads, stride, packed, groups, Some(finish), &mut out);
        prop_assert_eq!(finished, Some(rows / 4 * 4));
        for r in 0..rows {
            let want = if r < rows / 4 * 4 { finished_row(&pairs, &bias, r, sums[r]) } else { sums[r] };
            prop_assert_eq!(out[r], want, "finished row {} of {}", r, rows);
        }
        // A misaligned layer is refused (the scalar path serves it), with nothing written.
        let mut words = vec![0u32; quads.len() / 4 + 1];
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut words);
        bytes[1..=quads.len()].copy_from_slice(&quads);
        let mut out = vec![7i32; rows];
        let refused = dsp::quad_sums(&bytes[1..=quads.len()], stride, packed, groups, None, &mut out);
        if !quads.is_empty() {
            prop_assert_eq!(refused, None);
            prop_assert!(out.iter().all(|&v| v == 7));
        }
    }

    #[test]
    fn smlald_i16_kernel_equals_the_portable_one(
        rows in proptest::collection::vec(proptest::collection::vec(any::<i16>(), 0..48), 3),
        x in proptest::collection::vec(any::<i16>(), 0..48),
        offset in 0usize..3,
    ) {
        let n = rows.iter().map(Vec::len).min().unwrap_or(0).min(x.len());
        let bytes: Vec<Vec<u8>> = rows.iter().map(|r| {
            let mut b = vec![0u8; offset];
            b.extend(r[..n].iter().flat_map(|v| v.to_le_bytes()));
            b
        }).collect();
        let views = [0, 1, 2].map(|k| I16Le::new(&bytes[k][offset..], n));
        prop_assert_eq!(dsp::dot3_i16(views, &x), fixed::dot3_i16(views, &x));
    }
}

/// A `rows × cols` layer of values `w(r, c)` in row quads, laid out from
/// [`fixed::quad_offset`]'s definition (padding the value 0).
fn quad_bytes(rows: usize, cols: usize, w: impl Fn(usize, usize) -> i8) -> Vec<u8> {
    let stride = fixed::quad_stride(cols);
    let mut out = vec![0u8; rows.div_ceil(4) * stride];
    for r in 0..rows.div_ceil(4) * 4 {
        for c in 0..fixed::row_stride(cols, 1) {
            let v = if r < rows && c < cols { w(r, c) } else { 0 };
            let (at, high) = fixed::quad_offset(cols, r, c);
            out[at] = if high { v as u8 } else { (v as u8) ^ 0x80 };
        }
    }
    out
}

/// Row `r`'s sum requantised with its pair and biased, as the kernels' finishing should give it.
fn finished_row(pairs: &[[u8; 8]], bias: &[[u8; 4]], r: usize, sum: i32) -> i32 {
    let m = i32::from_le_bytes(pairs[r][..4].try_into().unwrap());
    let shift = u32::from_le_bytes(pairs[r][4..].try_into().unwrap());
    fixed::requantize(sum, m, shift).saturating_add(i32::from_le_bytes(bias[r]))
}

/// Requantisation pairs (every shift in 33..=62) and biases near `i32::MAX` for `rows` rows.
fn finishing(rows: usize) -> (Vec<[u8; 8]>, Vec<[u8; 4]>) {
    let pairs = (0..rows)
        .map(|r| {
            let (m, shift) = (0x2345_6789 - 7919 * r as i32, 33 + (r as i32 * 5) % 30);
            let mut p = [0u8; 8];
            p[..4].copy_from_slice(&m.to_le_bytes());
            p[4..].copy_from_slice(&shift.to_le_bytes());
            p
        })
        .collect();
    let bias = (0..rows)
        .map(|r| (i32::MAX - 3 * r as i32).to_le_bytes())
        .collect();
    (pairs, bias)
}

/// The quad kernel's wrapping sums are exact at the extremes too: every product −128 · −32768
/// over the longest row the format allows, where the intermediate `(a + 128) + 256 b` sums
/// leave `i32` and come back.
#[test]
fn quad_sums_are_exact_at_the_extremes() {
    let n = fixed::MAX_INT8_COLS;
    let x = vec![i16::MIN; n];
    let mut buf = vec![0u32; packed_len(n)];
    let packed = dsp::pack_pairs(&x, &mut buf);
    for (weight, want) in [
        (i8::MIN, 128 * 32768 * n as i32),
        (i8::MAX, -127 * 32768 * n as i32),
    ] {
        let quads = quad_bytes(5, n, |_, _| weight);
        let mut out = [0i32; 5];
        let stride = fixed::quad_stride(n);
        dsp::quad_sums(&quads, stride, packed, n.div_ceil(4), None, &mut out).unwrap();
        assert_eq!(out, [want; 5]);
    }
}

#[test]
fn extreme_values_sum_exactly() {
    // Every product at its largest magnitude, over the longest int8 row the format allows.
    let n = fixed::MAX_INT8_COLS;
    let (w, x) = (vec![i8::MIN; n], vec![i16::MIN; n]);
    let mut buf = vec![0u32; packed_len(n)];
    let packed = dsp::pack_i8_operand(&x, &mut buf);
    let want = fixed::dot_i8(&w, &x);
    assert_eq!(want, 128 * 32768 * n as i32);
    assert_eq!(dsp::dot3_i8([&w, &w, &w], packed, &x), [want; 3]);
    let wb: Vec<u8> = vec![i16::MIN; n]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let v = I16Le::new(&wb, n);
    assert_eq!(dsp::dot3_i16([v, v, v], &x), [32768 * 32768 * n as i64; 3]);
}
