//! VDN: `Q_tot = Σ_i Q_i` (no parameters, no state).

use burn::tensor::Tensor;

/// # Shapes
/// - `agent_qs`: `[R, n]` → `[R]`
pub fn forward(agent_qs: Tensor<2>) -> Tensor<1> {
    agent_qs.sum_dim(1).squeeze_dim(1) // [R]
}
