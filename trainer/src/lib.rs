//! QMIX / VDN / APS trainer on burn with the pymarl component split and run directories.
//!
//! Main flow: [`training::train`] builds a [`runners::ParallelRunner`] over `n_envs`
//! environments and a [`learners::QLearner`], then loops collect → store → sample → update →
//! test → log → checkpoint, writing `runs/{map}__{algo}__seed{S}__{timestamp}/`.
//!
//! - [`config`]: typed config, TOML presets, `key=value` overrides.
//! - [`components`]: episode buffer `[B, T, n, …]` with a `filled` mask, ε schedule, masked
//!   ε-greedy action selection, RNG snapshots.
//! - [`agents`]: input builder and the fc1 → ReLU → GRU cell → fc2 agent network.
//! - [`aps`]: APS's intention encoder (exported), teacher, identity encoder, auxiliary losses.
//! - [`mixers`]: QMIX hypernetwork mixer, VDN sum.
//! - [`runners`]: N environments stepped together, one batched forward per step.
//! - [`learners`]: the Q-learning update (double-Q, TD(λ), masked MSE, grad clip, Adam, targets).
//! - [`training`]: the loop (actor/learner overlap with a fixed one-update lag), resume, eval.
//! - [`run_dir`], [`checkpoint`]: the run directory and atomic checkpoints.
//! - [`deploy`]: the execution path in the runtime's layout (`weights.bin`), recordings.
//! - [`attention`]: recorded intention matrices (`eval --record-attention`).
//! - [`plot`]: SVG heat maps of `e` beside unit positions, learning curves across seeds.
//! - [`bench`]: timing of one update and one acting step.
//! - [`init`]: deterministic parameter initialisation.

pub mod agents;
pub mod aps;
pub mod attention;
pub mod bench;
pub mod checkpoint;
pub mod components;
pub mod config;
pub mod deploy;
pub mod init;
pub mod learners;
pub mod mixers;
pub mod plot;
pub mod run_dir;
pub mod runners;
pub mod training;

pub use config::{Algo, BackendKind, Config};
