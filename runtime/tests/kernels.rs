//! Reference kernels against hand-computed values.

use runtime::kernels::{
    dot, gru_cell, linear, relu, relu_in_place, sigmoid, tanh, F32Le, GruParams, MatrixLe,
};

fn le(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

#[test]
fn views_refuse_bad_lengths() {
    assert!(F32Le::new(&[0; 7]).is_none());
    assert!(MatrixLe::new(&le(&[1.0; 6]), 2, 2).is_none());
    let bytes = le(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    let m = MatrixLe::new(&bytes, 2, 3).unwrap();
    assert_eq!(m.row(1).iter().collect::<Vec<_>>(), [4.0, 5.0, 6.0]);
    assert!(m.row(2).is_empty());
    assert_eq!(F32Le::new(&le(&[1.0, 2.0])).unwrap().get(2), None);
}

#[test]
fn dot_and_linear() {
    let w = le(&[1.0, 2.0, 3.0]);
    assert_eq!(dot(F32Le::new(&w).unwrap(), &[4.0, 5.0, 6.0]), 32.0);
    // Mismatched lengths use the common prefix.
    assert_eq!(dot(F32Le::new(&w).unwrap(), &[4.0]), 4.0);

    let w = le(&[1.0, 2.0, 3.0, 4.0]);
    let b = le(&[0.5, -1.0]);
    let mut out = [0.0; 2];
    linear(
        MatrixLe::new(&w, 2, 2).unwrap(),
        F32Le::new(&b).unwrap(),
        &[1.0, -2.0],
        &mut out,
    );
    assert_eq!(out, [1.0 - 4.0 + 0.5, 3.0 - 8.0 - 1.0]);
}

#[test]
fn relu_sigmoid_tanh() {
    assert_eq!(relu(-1.0), 0.0);
    assert_eq!(relu(2.5), 2.5);
    assert_eq!(relu(f32::NAN), 0.0);
    let mut xs = [-3.0, 0.0, 3.0];
    relu_in_place(&mut xs);
    assert_eq!(xs, [0.0, 0.0, 3.0]);

    assert_eq!(sigmoid(0.0), 0.5);
    assert!((sigmoid(3f32.ln()) - 0.75).abs() < 1e-7);
    assert_eq!(sigmoid(-200.0), 0.0);
    assert_eq!(sigmoid(200.0), 1.0);
    assert_eq!(sigmoid(f32::NEG_INFINITY), 0.0);
    assert_eq!(tanh(0.0), 0.0);
    assert!((tanh(1.0) - 0.761_594_2).abs() < 1e-7);
    assert_eq!(tanh(50.0), 1.0);
}

/// One hidden unit, one input: weights chosen so each gate is known in closed form.
#[test]
fn gru_cell_applies_the_reset_gate_after_the_hidden_matmul() {
    // rows r, z, n
    let w_ih = le(&[0.0, 0.0, 1.0]);
    let b_ih = le(&[0.0, -100.0, 0.0]); // r = σ(0) = 0.5, z ≈ 0
    let w_hh = le(&[0.0, 0.0, 2.0]);
    let b_hh = le(&[0.0, 0.0, 1.0]);
    let p = GruParams {
        w_ih: MatrixLe::new(&w_ih, 3, 1).unwrap(),
        b_ih: F32Le::new(&b_ih).unwrap(),
        w_hh: MatrixLe::new(&w_hh, 3, 1).unwrap(),
        b_hh: F32Le::new(&b_hh).unwrap(),
    };
    let mut h_new = [0.0];
    gru_cell(&p, &[0.5], &[0.5], &mut h_new);
    // PyTorch: n = tanh(0.5 + 0.5 · (2 · 0.5 + 1)) = tanh(1.5); reset-before would give tanh(2).
    let z = sigmoid(-100.0);
    let expected = (1.0 - z) * 1.5f32.tanh() + z * 0.5;
    assert!(
        (h_new[0] - expected).abs() < 1e-7,
        "{} vs {expected}",
        h_new[0]
    );
    assert!((h_new[0] - 0.905_148_3).abs() < 1e-6);
}

#[test]
fn gru_cell_update_gate_keeps_the_old_state() {
    // All weights zero: r = z = 0.5, n = tanh(0) = 0, so h' = 0.5 · h.
    let zeros = le(&[0.0; 6]);
    let b = le(&[0.0; 6]);
    let w_hh = le(&[0.0; 12]);
    let p = GruParams {
        w_ih: MatrixLe::new(&zeros, 6, 1).unwrap(),
        b_ih: F32Le::new(&b).unwrap(),
        w_hh: MatrixLe::new(&w_hh, 6, 2).unwrap(),
        b_hh: F32Le::new(&b).unwrap(),
    };
    let mut h_new = [0.0; 2];
    gru_cell(&p, &[1.0], &[0.5, -0.8], &mut h_new);
    assert_eq!(h_new, [0.25, -0.4]);
}

/// The multi-row kernels are bit-identical to one `dot` per row (the accuracy contract's
/// "sequential sums" hold for them too), including `linear`'s remainder rows.
#[test]
fn blocked_kernels_are_bit_identical_to_dot() {
    let mut rng = runtime::testing::SplitMix64::new(42);
    for (rows, cols) in [(1, 1), (3, 5), (4, 17), (7, 64), (9, 75)] {
        let w: Vec<f32> = (0..rows * cols)
            .map(|_| rng.next_signed_unit() * 3.0)
            .collect();
        let b: Vec<f32> = (0..rows).map(|_| rng.next_signed_unit()).collect();
        let x: Vec<f32> = (0..cols).map(|_| rng.next_signed_unit() * 10.0).collect();
        let (wb, bb) = (le(&w), le(&b));
        let m = MatrixLe::new(&wb, rows, cols).unwrap();
        let bias = F32Le::new(&bb).unwrap();
        let mut out = vec![0.0; rows];
        linear(m, bias, &x, &mut out);
        for r in 0..rows {
            let want = dot(m.row(r), &x) + b[r];
            assert_eq!(out[r].to_bits(), want.to_bits(), "{rows}x{cols} row {r}");
        }
        if rows >= 4 {
            let four = runtime::kernels::dot4([m.row(0), m.row(1), m.row(2), m.row(3)], &x);
            let three = runtime::kernels::dot3([m.row(1), m.row(2), m.row(3)], &x);
            for (k, v) in four.iter().enumerate() {
                assert_eq!(v.to_bits(), dot(m.row(k), &x).to_bits());
            }
            for (k, v) in three.iter().enumerate() {
                assert_eq!(v.to_bits(), dot(m.row(k + 1), &x).to_bits());
            }
        }
    }
}

/// Aligned weights take the native-f32 path, misaligned ones the byte-decoding path; both give
/// the same bits.
#[test]
fn aligned_and_misaligned_weights_give_identical_bits() {
    let mut rng = runtime::testing::SplitMix64::new(7);
    let (rows, cols) = (6, 33);
    let w: Vec<f32> = (0..rows * cols).map(|_| rng.next_signed_unit()).collect();
    let x: Vec<f32> = (0..cols).map(|_| rng.next_signed_unit() * 4.0).collect();
    let bytes = le(&w);
    let mut buf = vec![0u8; bytes.len() + 8];
    let aligned_at = (4 - buf.as_ptr() as usize % 4) % 4;
    let views: Vec<Vec<f32>> = [aligned_at, aligned_at + 1]
        .into_iter()
        .map(|at| {
            buf[at..at + bytes.len()].copy_from_slice(&bytes);
            let slice = &buf[at..at + bytes.len()];
            assert_eq!(
                (slice.as_ptr() as usize).is_multiple_of(4),
                at == aligned_at
            );
            let m = MatrixLe::new(slice, rows, cols).unwrap();
            let mut out = vec![0.0; rows];
            let b = le(&[0.25; 6]);
            linear(m, F32Le::new(&b).unwrap(), &x, &mut out);
            out.push(dot(m.row(5), &x));
            out.extend(runtime::kernels::dot3([m.row(0), m.row(2), m.row(4)], &x));
            out
        })
        .collect();
    let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&views[0]), bits(&views[1]));
}
