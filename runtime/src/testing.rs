//! Deterministic random models for tests, benchmarks and demos (with the `std` feature).
//!
//! Weights are drawn uniformly from `±1/√fan_in` (PyTorch's default `Linear` init range) with a
//! SplitMix64 generator, so the same spec and seed always give the same file on every host.

use std::vec::Vec;

use crate::error::WriteError;
use crate::format::{self, F32Weights, ModelSpec, TensorId};

/// SplitMix64: a tiny, portable, seedable generator (not for cryptography).
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[-1, 1)`.
    pub fn next_signed_unit(&mut self) -> f32 {
        // 24 random bits -> exactly representable in f32.
        let u = (self.next_u64() >> 40) as f32 / (1u32 << 24) as f32;
        2.0 * u - 1.0
    }
}

/// Every tensor of `spec` filled with uniform `±1/√cols` values, in table order.
pub fn random_tensors(spec: &ModelSpec, seed: u64) -> Vec<(TensorId, Vec<f32>)> {
    let mut rng = SplitMix64::new(seed);
    let table = spec.tensor_table();
    let mut out: Vec<(TensorId, Vec<f32>)> = Vec::new();
    let mut fan_in = 1u32;
    for &(id, shape) in &table {
        // A bias uses the fan-in of the weight just before it.
        if !id.is_bias() {
            fan_in = shape.cols.max(1);
        }
        let bound = 1.0 / libm::sqrtf(fan_in as f32);
        let n = usize::try_from(shape.len()).unwrap_or(0);
        out.push((id, (0..n).map(|_| bound * rng.next_signed_unit()).collect()));
    }
    out
}

/// Writes a model of `spec` with [`random_tensors`] weights.
///
/// # Errors
/// As [`format::write_f32`] (an invalid spec).
pub fn random_model(spec: &ModelSpec, seed: u64) -> Result<Vec<u8>, WriteError> {
    let tensors = random_tensors(spec, seed);
    write_tensors(spec, &tensors)
}

/// Writes `spec` with tensors given by id (in any order; missing ones are empty).
///
/// # Errors
/// As [`format::write_f32`].
pub fn write_tensors(
    spec: &ModelSpec,
    tensors: &[(TensorId, Vec<f32>)],
) -> Result<Vec<u8>, WriteError> {
    let get = |id: TensorId| -> &[f32] {
        tensors
            .iter()
            .find(|(t, _)| *t == id)
            .map(|(_, v)| v.as_slice())
            .unwrap_or(&[])
    };
    let weights = F32Weights::from_lookup(spec.features, get);
    format::write_f32(spec, &weights)
}
