//! Value mixers: Q_tot from the chosen per-agent Qs (pymarl's `modules/mixers`).
//!
//! - [`qmix`]: the monotonic hypernetwork mixer (abs weights, ELU, embed 32, hypernet 64).
//! - [`qplex`]: QPLEX's duplex dueling mixer (transformation, multi-head attention λ).
//! - [`vdn`]: the sum.

pub mod qmix;
pub mod qplex;
pub mod vdn;

use burn::tensor::Tensor;

pub use qmix::QMixer;
pub use qplex::{Dueling, QplexMixer, QplexShape};

/// Which mixer a learner's networks hold.
#[derive(Debug, Clone, Copy)]
pub enum Mixing<'a> {
    /// VDN's sum.
    Vdn,
    /// QMIX.
    Qmix(&'a QMixer),
    /// QPLEX.
    Qplex(&'a QplexMixer),
}

/// Q_tot of the chosen per-agent Qs; `dueling` is asked for only by QPLEX.
///
/// # Shapes
/// - `agent_qs`: `[R, n]`, `states`: `[R, S]` → `[R]`
pub fn mix(
    mixing: Mixing<'_>,
    agent_qs: Tensor<2>,
    states: Tensor<2>,
    dueling: impl FnOnce() -> Dueling,
) -> Tensor<1> {
    match mixing {
        Mixing::Vdn => vdn::forward(agent_qs),
        Mixing::Qmix(m) => m.forward(agent_qs, states),
        Mixing::Qplex(m) => m.forward(agent_qs, states, dueling()),
    }
}
