//! pymarl's `components/`: the episode replay buffer and the on-policy rollout behind one
//! [`Experience`], the ε schedule, masked ε-greedy action selection, the mixer-state
//! standardisation and RNG snapshots. Plain Rust, no tensors: the learner turns sampled
//! batches into tensors.

pub mod action_selector;
pub mod episode_buffer;
pub mod epsilon;
pub mod experience;
pub mod rng_state;
pub mod state_norm;

pub use action_selector::{sample_actions, select_actions, SelectError};
pub use episode_buffer::{Episode, EpisodeBatch, EpisodeShape, ReplayBuffer};
pub use epsilon::EpsilonSchedule;
pub use experience::{DataPlan, Experience, Rollout};
pub use rng_state::RngState;
pub use state_norm::StateNorm;
