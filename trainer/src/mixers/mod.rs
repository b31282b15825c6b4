//! Value mixers: Q_tot from the chosen per-agent Qs (pymarl's `modules/mixers`).
//!
//! - [`qmix`]: the monotonic hypernetwork mixer (abs weights, ELU, embed 32, hypernet 64).
//! - [`vdn`]: the sum.

pub mod qmix;
pub mod vdn;

use burn::tensor::Tensor;

pub use qmix::QMixer;

/// Mixes with QMIX when a mixer is given, else with VDN's sum.
///
/// # Shapes
/// - `agent_qs`: `[R, n]`, `states`: `[R, S]` → `[R]`
pub fn mix(mixer: Option<&QMixer>, agent_qs: Tensor<2>, states: Tensor<2>) -> Tensor<1> {
    match mixer {
        Some(m) => m.forward(agent_qs, states),
        None => vdn::forward(agent_qs),
    }
}
