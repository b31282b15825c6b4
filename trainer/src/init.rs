//! Deterministic parameter initialisation from the run's own RNG.
//!
//! burn's initialisers draw from a backend-global generator, which parallel tests and the actor
//! thread would race on; drawing from a ChaCha stream instead makes the initial weights a pure
//! function of the seed, on every backend.

use burn::module::Param;
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;

/// `U(-bound, bound)` values.
fn uniform<R: Rng>(rng: &mut R, len: usize, bound: f32) -> Vec<f32> {
    (0..len).map(|_| rng.random_range(-bound..=bound)).collect()
}

/// A `Linear` with PyTorch's default init: weight and bias `U(±1/√d_in)`. Weight `[d_in, d_out]`.
pub fn linear<R: Rng>(d_in: usize, d_out: usize, rng: &mut R, device: &Device) -> Linear {
    linear_uniform(d_in, d_out, 1.0 / (d_in as f32).sqrt(), rng, device)
}

/// A `Linear` with every weight and bias drawn from `U(±bound)`.
pub fn linear_uniform<R: Rng>(
    d_in: usize,
    d_out: usize,
    bound: f32,
    rng: &mut R,
    device: &Device,
) -> Linear {
    let w = uniform(rng, d_in * d_out, bound);
    let b = uniform(rng, d_out, bound);
    Linear {
        weight: Param::from_tensor(Tensor::from_data(TensorData::new(w, [d_in, d_out]), device)),
        bias: Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(b, [d_out]),
            device,
        ))),
    }
}

/// A standard normal draw (Box–Muller on two uniform draws).
fn normal<R: Rng>(rng: &mut R) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// `gain ×` a random `[rows, cols]` matrix with orthonormal rows (`rows ≤ cols`) or columns
/// (otherwise), row-major: `torch.nn.init.orthogonal_`'s distribution (Gaussian, then
/// Gram–Schmidt in f64, which is the QR its sign-corrected `torch.linalg.qr` computes).
pub fn orthogonal<R: Rng>(rows: usize, cols: usize, gain: f32, rng: &mut R) -> Vec<f32> {
    // Orthonormalise the k vectors of length m along the shorter side.
    let (k, m) = if rows <= cols {
        (rows, cols)
    } else {
        (cols, rows)
    };
    let mut v: Vec<Vec<f64>> = (0..k)
        .map(|_| (0..m).map(|_| normal(rng)).collect())
        .collect();
    for i in 0..k {
        for j in 0..i {
            let d: f64 = (0..m).map(|x| v[i][x] * v[j][x]).sum();
            for x in 0..m {
                v[i][x] -= d * v[j][x];
            }
        }
        let norm = v[i]
            .iter()
            .map(|x| x * x)
            .sum::<f64>()
            .sqrt()
            .max(f64::MIN_POSITIVE);
        v[i].iter_mut().for_each(|x| *x /= norm);
    }
    let mut out = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let x = if rows <= cols { v[r][c] } else { v[c][r] };
            out[r * cols + c] = (f64::from(gain) * x) as f32;
        }
    }
    out
}

/// Replaces `linear`'s weight (`[d_in, d_out]`) by `gain ×` an orthogonal matrix of its
/// `[d_out, d_in]` (PyTorch layout) and its bias by zeros, as MAPPO initialises layers.
pub fn reinit_orthogonal<R: Rng>(linear: &mut Linear, gain: f32, rng: &mut R) {
    let [d_in, d_out] = linear.weight.dims();
    let device = linear.weight.device();
    let w_out_in = orthogonal(d_out, d_in, gain, rng); // [d_out, d_in]
    let mut w = vec![0.0f32; d_in * d_out]; // [d_in, d_out]
    for o in 0..d_out {
        for i in 0..d_in {
            w[i * d_out + o] = w_out_in[o * d_in + i];
        }
    }
    linear.weight = Param::from_tensor(Tensor::from_data(
        TensorData::new(w, [d_in, d_out]),
        &device,
    ));
    linear.bias = Some(Param::from_tensor(Tensor::from_data(
        TensorData::new(vec![0.0f32; d_out], [d_out]),
        &device,
    )));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;

    /// Orthonormal rows (wide) or columns (tall), scaled by the gain; deterministic per seed.
    #[test]
    fn orthogonal_matrices_are_orthonormal_times_the_gain() {
        for (rows, cols) in [(9, 64), (64, 64), (70, 12)] {
            let w = orthogonal(rows, cols, 0.5, &mut rng_for(3, 1));
            assert_eq!(w, orthogonal(rows, cols, 0.5, &mut rng_for(3, 1)));
            let (k, m) = if rows <= cols {
                (rows, cols)
            } else {
                (cols, rows)
            };
            let at = |a: usize, x: usize| {
                f64::from(if rows <= cols {
                    w[a * cols + x]
                } else {
                    w[x * cols + a]
                })
            };
            for a in 0..k {
                for b in 0..k {
                    let d: f64 = (0..m).map(|x| at(a, x) * at(b, x)).sum();
                    let want = if a == b { 0.25 } else { 0.0 };
                    assert!((d - want).abs() < 1e-5, "{rows}x{cols}: <{a},{b}> = {d}");
                }
            }
        }
    }
}
