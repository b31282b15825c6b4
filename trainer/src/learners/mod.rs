//! Learners: the gradient updates (pymarl's `learners/`), behind the [`Learner`] seam the
//! training loop drives.
//!
//! - [`q_learner`]: QMIX / VDN / APS — double-Q, TD(λ) targets, masked MSE, global grad-norm
//!   clip, Adam, hard target updates; the algorithm, top to bottom.
//! - [`ppo_learner`]: MAPPO / IPPO — recurrent PPO with GAE, value normalisation, clipped
//!   surrogate and value losses, on-policy rollouts.
//! - [`gae`]: GAE advantages and MAPPO's value normalisation.
//! - [`batch`]: a sampled episode batch as time-major tensors.
//! - [`td_lambda`]: TD(λ) targets with time-limit bootstrapping.
//! - [`grad`]: gradient merging and the global grad-norm clip.
//! - [`learner`]: the [`Learner`] trait (what the loop asks of any algorithm).
//! - [`persist`]: networks and optimizer as burn record files in a checkpoint.

pub mod batch;
pub mod gae;
pub mod grad;
pub(crate) mod head;
pub mod learner;
pub mod persist;
pub mod ppo_learner;
pub mod q_learner;
pub mod td_lambda;

pub use learner::{Learner, LearnerCounters, ParameterCounts};
pub use ppo_learner::{ppo_chunks, CriticInput, PpoConfig, PpoLearner, PpoNetworks};
pub use q_learner::{LearnerConfig, QLearner, QNetworks, UpdateStats};
pub use td_lambda::{td_lambda_targets, td_lambda_targets_time_major};
