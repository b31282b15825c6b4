//! Matrix products on host buffers with burn's bits and without its tensor round trip.
//!
//! burn-flex's `matmul` hands its operands' strides straight to the `gemm` crate, but every
//! call also copies its inputs into tensors, allocates a zeroed output that it copies again to
//! realign it, and copies the result out. The learner's plain-buffer pieces (the GRU's
//! recurrence, APS's fused aux head) call `gemm` here with the arguments flex would pass for the
//! same strides — so the sums are flex's, bit for bit (tested) — on slices they already hold.

/// A `[rows, cols]` f32 matrix on the host as the strides gemm reads it with: row-major, or
/// the transpose of a row-major one (a view, no copy).
#[derive(Debug, Clone, Copy)]
pub(crate) struct HostMatrix<'a> {
    data: &'a [f32],
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> HostMatrix<'a> {
    /// `data` as a row-major `[rows, cols]` matrix.
    pub(crate) fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        assert_eq!(data.len(), rows * cols, "matrix data must be [rows, cols]");
        HostMatrix {
            data,
            rows,
            cols,
            row_stride: cols,
            col_stride: 1,
        }
    }

    /// The transpose, `[cols, rows]`, reading the same data.
    pub(crate) fn transposed(self) -> Self {
        HostMatrix {
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
            ..self
        }
    }

    /// `out = x · self` for a row-major `x` of `m` rows (see [`product_into`]).
    ///
    /// # Shapes
    /// - `x`: `[m, rows]` flattened; `out`: `[m, cols]` flattened, overwritten
    pub(crate) fn left_multiply(&self, x: &[f32], m: usize, out: &mut [f32]) {
        assert_eq!(x.len(), m * self.rows, "x must be [m, K]");
        product_into(HostMatrix::row_major(x, m, self.rows), *self, out);
    }
}

/// `lhs · rhs`, a new row-major `[lhs.rows, rhs.cols]` buffer (see [`product_into`]).
pub(crate) fn product(lhs: HostMatrix<'_>, rhs: HostMatrix<'_>) -> Vec<f32> {
    let mut out = vec![0.0f32; lhs.rows * rhs.cols];
    product_into(lhs, rhs, &mut out);
    out
}

/// `out = lhs · rhs` (row-major `[lhs.rows, rhs.cols]`, overwritten) through the `gemm` crate
/// with the arguments burn-flex's `matmul` passes it for operands of these strides (its
/// parallelism rule too: rayon from 192³ multiply-adds), so the sums are the ones the burn
/// matmul gives, bit for bit — without its per-call tensor round trip.
pub(crate) fn product_into(lhs: HostMatrix<'_>, rhs: HostMatrix<'_>, out: &mut [f32]) {
    let (m, k, n) = (lhs.rows, lhs.cols, rhs.cols);
    assert_eq!(rhs.rows, k, "inner dimensions must match");
    assert_eq!(out.len(), m * n, "out must be [m, N]");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        out.fill(0.0);
        return;
    }
    for mat in [&lhs, &rhs] {
        let last = (mat.rows - 1) * mat.row_stride + (mat.cols - 1) * mat.col_stride;
        assert!(last < mat.data.len(), "matrix strides run past its data");
    }
    let parallelism = if m.saturating_mul(n).saturating_mul(k) >= 192 * 192 * 192 {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    let stride = |v: usize| isize::try_from(v).expect("stride fits isize");
    // SAFETY: gemm reads `lhs.data` at `i·row_stride + p·col_stride` for `i < m`, `p < k`, and
    // `rhs.data` at `p·row_stride + j·col_stride` for `p < k`, `j < n`; the largest offset of
    // each is inside its slice (asserted). It writes `out` as `[m, n]` with strides (n, 1),
    // inside `out` (`m·n`, asserted), which no other reference aliases (`&mut`).
    // `read_dst = false`: `out`'s old values are not read.
    #[allow(unsafe_code)]
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            out.as_mut_ptr(),
            1,
            stride(n),
            false,
            lhs.data.as_ptr(),
            stride(lhs.col_stride),
            stride(lhs.row_stride),
            rhs.data.as_ptr(),
            stride(rhs.col_stride),
            stride(rhs.row_stride),
            0.0f32,
            1.0f32,
            false,
            false,
            false,
            parallelism,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;
    use crate::host_values::HostValues;
    use burn::tensor::{Device, Tensor, TensorData};
    use rand::Rng;

    fn bits_equal(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    /// The direct gemm calls give burn's `matmul` bits for every stride combination the
    /// learner uses — `x · W`, `x · Wᵀ`, `Aᵀ · B` — at the recurrence's and the aux head's
    /// shapes and above flex's parallel threshold.
    #[test]
    fn host_products_equal_burn_matmul_bit_for_bit() {
        let mut rng = rng_for(11, 0);
        let device = Device::flex();
        let tensor = |v: &[f32], dims: [usize; 2]| {
            Tensor::<2>::from_data(TensorData::new(v.to_vec(), dims), &device)
        };
        for (m, k, n) in [
            (1, 1, 1),
            (7, 5, 3),
            (160, 64, 192),
            (640, 64, 192),
            (3000, 64, 64),
        ] {
            let mut random = |len: usize| -> Vec<f32> {
                (0..len).map(|_| rng.random_range(-2.0..2.0)).collect()
            };
            let (x, w) = (random(m * k), random(k * n));
            let host = HostMatrix::row_major(&w, k, n);
            let mut out = vec![f32::NAN; m * n];
            host.left_multiply(&x, m, &mut out);
            let want = (tensor(&x, [m, k]).matmul(tensor(&w, [k, n]))).host_values();
            assert!(bits_equal(&out, &want), "x·W {m}x{k}x{n}");

            let x_t = random(m * n); // left operand of the transposed product, [m, n]
            let mut out_t = vec![f32::NAN; m * k];
            host.transposed().left_multiply(&x_t, m, &mut out_t);
            let want_t =
                (tensor(&x_t, [m, n]).matmul(tensor(&w, [k, n]).transpose())).host_values();
            assert!(bits_equal(&out_t, &want_t), "x·Wᵀ {m}x{n}x{k}");

            // Aᵀ · B with A [m, k] and B [m, n] (a weight gradient: a sum over the m rows).
            let b = random(m * n);
            let got = product(
                HostMatrix::row_major(&x, m, k).transposed(),
                HostMatrix::row_major(&b, m, n),
            );
            let want = (tensor(&x, [m, k]).transpose().matmul(tensor(&b, [m, n]))).host_values();
            assert!(bits_equal(&got, &want), "Aᵀ·B {k}x{m}x{n}");
        }
    }

    #[test]
    #[should_panic(expected = "inner dimensions must match")]
    fn mismatched_products_are_refused() {
        let a = [0.0f32; 6];
        product(
            HostMatrix::row_major(&a, 2, 3),
            HostMatrix::row_major(&a, 2, 3),
        );
    }
}
