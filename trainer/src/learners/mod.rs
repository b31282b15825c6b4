//! Learners: the gradient updates (pymarl's `learners/`).
//!
//! - [`q_learner`]: QMIX / VDN — double-Q, TD(λ) targets, masked MSE, global grad-norm clip,
//!   Adam, hard target updates; one file, top to bottom.

pub mod q_learner;

pub use q_learner::{
    td_lambda_targets, LearnerConfig, QLearner, QNetworks, StateNorm, UpdateStats,
};
