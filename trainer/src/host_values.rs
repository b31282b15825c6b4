//! A tensor's values as a host `Vec<f32>`: the one way the trainer reads them back.
//!
//! Every tensor the trainer makes is `f32` on burn's CPU backend, so reading one back cannot
//! fail; a failure would mean a broken invariant (another dtype, a lost device), and it panics
//! with that message rather than returning an empty or partial buffer.

use burn::tensor::Tensor;

/// Reading a tensor's values back to the host, row-major, as `f32`.
pub trait HostValues {
    /// The values, flattened row-major (`[d0, d1, …]` → `d0·d1·…` values).
    ///
    /// # Panics
    /// If the tensor cannot be read back as `f32` (never for the trainer's own tensors).
    fn host_values(self) -> Vec<f32>;
}

impl<const D: usize> HostValues for Tensor<D> {
    fn host_values(self) -> Vec<f32> {
        // Same dtype: the conversion is a no-op, the bits are the tensor's.
        self.try_into_vec_as::<f32>()
            .unwrap_or_else(|err| panic!("reading an f32 tensor back to the host: {err}"))
    }
}

#[cfg(test)]
mod tests {
    use super::HostValues;
    use burn::tensor::{Device, Tensor, TensorData};

    #[test]
    fn values_come_back_row_major_and_unchanged() {
        let device = Device::flex();
        let v = [1.5f32, -0.0, f32::MIN_POSITIVE, 3.0e-39, 7.0, -2.25];
        let t = Tensor::<2>::from_data(TensorData::new(v.to_vec(), [2, 3]), &device);
        let got = t.host_values();
        assert_eq!(got.len(), 6);
        for (g, w) in got.iter().zip(&v) {
            assert_eq!(g.to_bits(), w.to_bits());
        }
        let t = Tensor::<2>::from_data(TensorData::new(v.to_vec(), [2, 3]), &device);
        assert_eq!(
            t.transpose().host_values(),
            vec![1.5, 3.0e-39, -0.0, 7.0, f32::MIN_POSITIVE, -2.25]
        );
    }
}
