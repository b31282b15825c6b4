//! QMIX / VDN / QPLEX / APS and MAPPO / IPPO trainer on burn with the pymarl component split and
//! run directories.
//!
//! Main flow: [`training::train`] builds the run's parts ([`setup`]: environments, input
//! layout, learner), then loops collect → store → update → test → log → checkpoint
//! ([`training`]), writing `runs/{map}__{algo}__seed{S}__{timestamp}/`. [`setup::load_run`]
//! brings a saved run back for `eval`, recordings, `weights.bin` and `export`.
//!
//! Floors, bottom up (a module imports only from its own floor or below):
//! 1. [`config`] (and the per-map [`presets`]), [`init`], [`components`] (episode buffer and on-policy rollout behind one
//!    `Experience`, ε schedule, masked ε-greedy, mixer-state standardisation, RNG snapshots),
//!    [`row_pieces`] (the fixed row pieces the update's hand-written backward passes share),
//!    [`helper_threads`] (the kept threads the actor, the target unroll and the pieces run on),
//!    `host_gemm` (matrix products on host buffers with burn-flex's bits), [`host_values`] (a
//!    tensor's values read back to the host, the one way the trainer does it).
//! 2. [`agents`] (input layout, fc1 → ReLU → GRU → fc2, the GRU's hand-written BPTT),
//!    [`aps`] (intention encoder, teacher, identity encoder, auxiliary losses), [`mixers`].
//! 3. [`learners`]: the [`learners::Learner`] seam, the Q-learning update and the PPO update.
//! 4. [`run_dir`], [`metrics`], [`checkpoint`]: the run directory, `metrics.jsonl`'s
//!    statistics, atomic checkpoints ([`atomic_file`]: every file rewritten in place).
//! 5. [`runners`]: N environments stepped together, one batched forward per step.
//! 6. [`setup`]: a run's parts from its config, and [`setup::load_run`].
//! 7. [`training`]: the loop (actor/learner overlap with a fixed one-update lag), resume, eval;
//!    [`sweep`]: grids of runs from a TOML spec, N at a time, resumable;
//!    [`deploy`]: the execution path as the runtime's `weights.bin`, greedy recordings;
//!    [`recording`]: the decision and attention recordings' format and their one reader.
//! 8. [`report`] (with [`stats`], rliable's aggregate statistics): per-map tables of many runs;
//!    [`plot`]: SVG heat maps of `e` beside unit positions, learning curves across seeds;
//!    [`bench`](mod@bench): timing of one update and one acting step; [`test_support`]: synthetic batches
//!    and learners at fixed shapes for the bench and the tests.

pub mod agents;
pub mod aps;
pub mod atomic_file;
pub mod bench;
pub mod checkpoint;
pub mod components;
pub mod config;
pub mod deploy;
pub mod helper_threads;
mod host_gemm;
pub mod host_values;
pub mod init;
pub mod learners;
pub mod metrics;
pub mod mixers;
pub mod plot;
pub mod presets;
pub mod recording;
pub mod report;
pub mod row_pieces;
pub mod run_dir;
pub mod runners;
pub mod setup;
pub mod stats;
pub mod sweep;
pub mod test_support;
pub mod training;

pub use config::{Algo, BackendKind, Config};
pub use setup::{load_run, LoadedRun};
