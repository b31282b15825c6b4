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
