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
