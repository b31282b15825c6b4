//! Runners: collect episodes from N environments stepped together (pymarl's `runners/`).
//!
//! - [`parallel`]: [`ParallelRunner`], one batched agent forward per step for all environments.

pub mod parallel;

pub use parallel::{env_seed, ParallelRunner, RunMode, RunnerError};
