//! pymarl's `components/`: the episode replay buffer, the ε schedule and masked ε-greedy action
//! selection. Plain Rust, no tensors: the learner turns sampled batches into tensors.

pub mod action_selector;
pub mod episode_buffer;
pub mod epsilon;
pub mod rng_state;

pub use action_selector::{select_actions, SelectError};
pub use episode_buffer::{Episode, EpisodeBatch, EpisodeShape, ReplayBuffer};
pub use epsilon::EpsilonSchedule;
pub use rng_state::RngState;
