//! The lane-parallel f32 kernels (`runtime::lanes`, `F32Kernels::Lanes`) against the scalar
//! reference (`runtime::kernels`): layers within 1e-5 on random shapes, each multi-row kernel
//! bit-identical to one `dot` per row, the byte-decoding path bit-identical to the native one,
//! and whole policies: the same greedy actions as the reference, Q within 1e-5, on the
//! firmware's recorded episode of the trained 3m agent and on random models.

mod common;

use common::{layer, le, spec, GruCase};
use proptest::prelude::*;
use runtime::float::F32Kernels;
use runtime::kernels::{self, F32Le, MatrixLe};
use runtime::lanes;
use runtime::testing::random_model;
use runtime::Policy;

const TOLERANCE: f32 = 1e-5;

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|f| f.to_bits()).collect()
}

#[test]
fn hosts_default_to_the_lane_kernels() {
    let expected = if cfg!(any(target_arch = "x86_64", target_arch = "aarch64")) {
        F32Kernels::Lanes
    } else {
        F32Kernels::DEFAULT
    };
    assert_eq!(F32Kernels::DEFAULT, expected);
    assert_eq!(F32Kernels::default(), F32Kernels::DEFAULT);
    let bytes = random_model(&spec(5, 4, 2, 8, 6), 1).unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    assert_eq!(policy.f32_kernels(), Some(F32Kernels::DEFAULT));
    let reference = policy.with_f32_kernels(F32Kernels::Reference);
    assert_eq!(reference.f32_kernels(), Some(F32Kernels::Reference));
    // An int8 policy has no f32 kernels and ignores the setting.
    let q = runtime::format::quantize_int8_file(&bytes, &Default::default()).unwrap();
    let int8 = Policy::from_bytes(&q).unwrap();
    assert_eq!(
        int8.with_f32_kernels(F32Kernels::Reference).f32_kernels(),
        None
    );
}

/// Short rows (fewer than 8 columns) have no full lane chunk: the tail alone runs, in index
/// order, so they give exactly the reference's bits.
#[test]
fn rows_shorter_than_a_lane_chunk_equal_the_reference_bits() {
    for cols in 1..8 {
        let (w, _, x) = layer(cols as u64, 1, cols);
        let wb = le(&w);
        let row = F32Le::new(&wb).unwrap();
        assert_eq!(
            lanes::dot(row, &x).to_bits(),
            kernels::dot(row, &x).to_bits()
        );
    }
}

/// The lane order is the documented one (module doc of `runtime::lanes`): eight accumulators,
/// the fixed reduction tree, then the tail in order.
#[test]
fn dot_follows_the_documented_order() {
    let (w, _, x) = layer(3, 1, 21);
    let mut acc = [0.0f32; 8];
    for i in 0..2 {
        for k in 0..8 {
            acc[k] += w[8 * i + k] * x[8 * i + k];
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for j in 16..21 {
        s += w[j] * x[j];
    }
    let wb = le(&w);
    assert_eq!(
        lanes::dot(F32Le::new(&wb).unwrap(), &x).to_bits(),
        s.to_bits()
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// `linear` and `dot` within 1e-5 of the reference, and every multi-row result
    /// bit-identical to one lane `dot` per row (remainder rows of `linear` included).
    #[test]
    fn linear_is_close_to_the_reference_and_rows_are_consistent(
        seed in any::<u64>(),
        rows in 1usize..13,
        cols in 1usize..200,
    ) {
        let (w, b, x) = layer(seed, rows, cols);
        let (wb, bb) = (le(&w), le(&b));
        let m = MatrixLe::new(&wb, rows, cols).unwrap();
        let bias = F32Le::new(&bb).unwrap();
        let (mut fast, mut slow) = (vec![0.0; rows], vec![0.0; rows]);
        lanes::linear(m, bias, &x, &mut fast);
        kernels::linear(m, bias, &x, &mut slow);
        for r in 0..rows {
            prop_assert!((fast[r] - slow[r]).abs() <= TOLERANCE, "row {}: {} vs {}", r, fast[r], slow[r]);
            let one = lanes::dot(m.row(r), &x) + b[r];
            prop_assert_eq!(fast[r].to_bits(), one.to_bits());
        }
        if rows >= 4 {
            let four = lanes::dot4([m.row(0), m.row(1), m.row(2), m.row(3)], &x);
            for (k, v) in four.iter().enumerate() {
                prop_assert_eq!(v.to_bits(), lanes::dot(m.row(k), &x).to_bits());
            }
        }
    }

    /// The GRU cell within 1e-5 of the reference cell (the new state is in (−1, 1)).
    #[test]
    fn gru_cell_is_close_to_the_reference(
        seed in any::<u64>(),
        units in 1usize..70,
        input in 1usize..90,
    ) {
        let case = GruCase::new(seed, units, input);
        let (p, x, h) = (case.params(units, input), &case.x, &case.h);
        let (mut fast, mut slow) = (vec![0.0; units], vec![0.0; units]);
        lanes::gru_cell(&p, x, h, &mut fast);
        kernels::gru_cell(&p, x, h, &mut slow);
        for u in 0..units {
            prop_assert!((fast[u] - slow[u]).abs() <= TOLERANCE, "unit {}: {} vs {}", u, fast[u], slow[u]);
        }
    }

    /// Weights at a misaligned address take the byte-decoding path: the same bits as the
    /// native path on the same values.
    #[test]
    fn misaligned_weights_give_the_native_bits(
        seed in any::<u64>(),
        rows in 1usize..10,
        cols in 1usize..120,
    ) {
        let (w, b, x) = layer(seed, rows, cols);
        let (bytes, bb) = (le(&w), le(&b));
        let mut buf = vec![0u8; bytes.len() + 8];
        let aligned_at = (4 - buf.as_ptr() as usize % 4) % 4;
        let mut runs = Vec::new();
        for at in [aligned_at, aligned_at + 1] {
            buf[at..at + bytes.len()].copy_from_slice(&bytes);
            let slice = &buf[at..at + bytes.len()];
            prop_assert_eq!((slice.as_ptr() as usize).is_multiple_of(4), at == aligned_at);
            let m = MatrixLe::new(slice, rows, cols).unwrap();
            let mut out = vec![0.0; rows];
            lanes::linear(m, F32Le::new(&bb).unwrap(), &x, &mut out);
            out.push(lanes::dot(m.row(rows - 1), &x));
            if rows >= 4 {
                out.extend(lanes::dot4([m.row(0), m.row(1), m.row(2), m.row(3)], &x));
            }
            runs.push(bits(&out));
        }
        prop_assert_eq!(&runs[0], &runs[1]);
    }
}

/// Mismatched lengths use the common prefix, as the reference kernels do (no panic).
#[test]
fn mismatched_lengths_use_the_common_prefix() {
    let (w, b, x) = layer(9, 4, 20);
    let (wb, bb) = (le(&w), le(&b));
    let row = F32Le::new(&wb[..20 * 4]).unwrap();
    assert_eq!(
        lanes::dot(row, &x[..13]).to_bits(),
        lanes::dot(row.slice(0, 13), &x[..13]).to_bits()
    );
    assert_eq!(
        lanes::dot(row.slice(0, 11), &x).to_bits(),
        lanes::dot(row.slice(0, 11), &x[..11]).to_bits()
    );
    let m = MatrixLe::new(&wb, 4, 20).unwrap();
    let mut out = [7.0f32; 6];
    lanes::linear(m, F32Le::new(&bb).unwrap(), &x, &mut out);
    assert_eq!(
        &out[4..],
        &[7.0, 7.0],
        "rows beyond the matrix are left alone"
    );
    lanes::linear(m, F32Le::new(&bb).unwrap(), &[], &mut out);
    assert_eq!(&out[..4], &b[..], "an empty input leaves the biases");
}

/// The trained 3m agent on the firmware's recorded episode (`firmware/data/`): every greedy
/// action equals the reference's and the recording's, Q and h within 1e-5.
#[test]
fn lanes_take_the_recorded_actions_of_the_trained_agent() {
    let weights = common::firmware_weights();
    let policy = Policy::from_bytes(&weights).unwrap();
    let lanes = policy.with_f32_kernels(F32Kernels::Lanes);
    let pair =
        common::replay_firmware_episode(lanes, policy.with_f32_kernels(F32Kernels::Reference));
    common::assert_within(&pair, TOLERANCE, "trained 3m agent, recorded episode");
}

/// Random models of several shapes (3m-sized included), closed loop over random observations
/// and masks: identical actions, Q and h within 1e-5.
#[test]
fn lanes_take_the_reference_actions_on_random_models() {
    for (k, s) in common::closed_loop_specs().into_iter().enumerate() {
        let bytes = random_model(&s, 100 + k as u64).unwrap();
        let policy = Policy::from_bytes(&bytes).unwrap();
        let lanes = policy.with_f32_kernels(F32Kernels::Lanes);
        let pair = common::closed_loop(
            &s,
            lanes,
            policy.with_f32_kernels(F32Kernels::Reference),
            2026 + k as u64,
        );
        common::assert_within(&pair, TOLERANCE, &format!("{s:?}"));
    }
}
