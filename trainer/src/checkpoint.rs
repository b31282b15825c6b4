//! Checkpoints: `checkpoints/{t_env}/` holding
//!
//! | file | content |
//! |---|---|
//! | `agent.bpk` | the online agent (its own burn Module: what `export` reads) |
//! | `mixer.bpk` | the online QMIX mixer (absent for VDN) |
//! | `target_agent.bpk`, `target_mixer.bpk` | the target networks |
//! | `optimizer.bpk` | Adam state |
//! | `state.json` | counters, schedule position, RNG states, metric accumulators |
//! | `buffer.bin` | the replay buffer, only with `checkpoint_buffer = true` |
//!
//! A checkpoint is written into `checkpoints/.tmp-{t_env}/` and renamed into place, so a crash
//! never leaves a half-written `checkpoints/{t_env}/`.
//!
//! The replay buffer is not saved by default (as in pymarl): a resumed run then refills it and
//! continues deterministically from the checkpoint (same result every time it is resumed), but
//! not identically to an uninterrupted run. With `checkpoint_buffer = true` resume is
//! bit-identical to never having stopped; both claims are tested.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::components::{EpisodeShape, ReplayBuffer, RngState};
use crate::learners::persist::{load_module, ModuleFileError};
use crate::learners::{Learner, LearnerCounters};
use crate::metrics::LogAccum;
use crate::run_dir::{io_err, RunDirError};

/// Checkpoint I/O failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CheckpointError {
    /// File system.
    #[error(transparent)]
    Io(#[from] RunDirError),
    /// burn could not save or load a module / optimizer record.
    #[error(transparent)]
    Record(#[from] ModuleFileError),
    /// `state.json` is unreadable.
    #[error("bad checkpoint state {path}: {message}")]
    State {
        /// File.
        path: String,
        /// Cause.
        message: String,
    },
    /// The replay buffer file is unreadable.
    #[error("replay buffer {path}: {source}")]
    Buffer {
        /// File.
        path: String,
        /// Cause.
        source: crate::components::episode_buffer::BufferIoError,
    },
}

/// Everything besides tensors that a resume needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainerState {
    /// Env steps so far.
    pub t_env: u64,
    /// Training episodes so far.
    pub episode: u64,
    /// Test episodes so far (test env seeds derive from it).
    pub test_episode: u64,
    /// `t_env` of the last test (`None`: not tested yet).
    pub last_test_t: Option<u64>,
    /// `t_env` of the last statistics line.
    pub last_log_t: u64,
    /// `t_env` of the last checkpoint.
    pub last_save_t: u64,
    /// The learner's counters and fitted statistics (flattened into `state.json`).
    #[serde(flatten)]
    pub learner: LearnerCounters,
    /// Exploration RNG of the training runner.
    pub rng_actor: RngState,
    /// Exploration RNG of the test runner.
    pub rng_test: RngState,
    /// Replay-sampling RNG.
    pub rng_sample: RngState,
    /// Length of `metrics.jsonl` when the checkpoint was written.
    pub metrics_bytes: u64,
    /// Open statistics window.
    pub accum: LogAccum,
    /// Latest test win rate (for the progress bar).
    pub last_test_win: Option<f32>,
}

/// Writes `checkpoints/{t_env}/` atomically: the learner's networks and optimizer, the replay
/// buffer if given, then `state` as `state.json`; returns its path.
pub fn save(
    checkpoints_dir: &Path,
    learner: &dyn Learner,
    state: &TrainerState,
    buffer: Option<&ReplayBuffer>,
) -> Result<PathBuf, CheckpointError> {
    let t = state.t_env;
    let tmp = checkpoints_dir.join(format!(".tmp-{t}"));
    let dest = checkpoints_dir.join(t.to_string());
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io_err("remove", &tmp))?;
    }
    std::fs::create_dir_all(&tmp).map_err(io_err("create", &tmp))?;
    learner.save(&tmp)?;
    if let Some(buffer) = buffer {
        let path = tmp.join("buffer.bin");
        let file = std::fs::File::create(&path).map_err(io_err("create", &path))?;
        let mut w = std::io::BufWriter::new(file);
        buffer
            .write_to(&mut w)
            .and_then(|()| std::io::Write::flush(&mut w).map_err(Into::into))
            .map_err(|source| CheckpointError::Buffer {
                path: path.display().to_string(),
                source,
            })?;
    }
    let state_path = tmp.join("state.json");
    let json = serde_json::to_string_pretty(state).expect("state serialises");
    std::fs::write(&state_path, json).map_err(io_err("write", &state_path))?;
    // On disk before the rename makes the checkpoint visible (a crash of the machine, not only
    // of the process, then finds either no checkpoint `t` or a whole one).
    crate::atomic_file::sync_files_in(&tmp).map_err(io_err("sync", &tmp))?;
    if dest.exists() {
        std::fs::remove_dir_all(&dest).map_err(io_err("remove", &dest))?;
    }
    std::fs::rename(&tmp, &dest).map_err(io_err("rename", &tmp))?;
    Ok(dest)
}

/// Reads `state.json` of a checkpoint.
pub fn load_state(dir: &Path) -> Result<TrainerState, CheckpointError> {
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path).map_err(io_err("read", &path))?;
    serde_json::from_str(&text).map_err(|e| CheckpointError::State {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Loads a checkpoint into `learner` (networks, target networks, optimizer, counters);
/// returns the trainer state.
pub fn load_into(dir: &Path, learner: &mut dyn Learner) -> Result<TrainerState, CheckpointError> {
    let state = load_state(dir)?;
    learner.load(dir, &state.learner)?;
    Ok(state)
}

/// Loads only the online agent of a checkpoint into `template` (for `eval` and `export`).
pub fn load_agent(
    dir: &Path,
    template: crate::agents::RnnAgent,
) -> Result<crate::agents::RnnAgent, CheckpointError> {
    Ok(load_module(template, &dir.join("agent.bpk"))?)
}

/// Loads `buffer.bin` if the checkpoint has one.
pub fn load_buffer(
    dir: &Path,
    shape: EpisodeShape,
) -> Result<Option<ReplayBuffer>, CheckpointError> {
    let path = dir.join("buffer.bin");
    if !path.is_file() {
        return Ok(None);
    }
    let file = std::fs::File::open(&path).map_err(io_err("open", &path))?;
    ReplayBuffer::read_from(shape, &mut std::io::BufReader::new(file))
        .map(Some)
        .map_err(|source| CheckpointError::Buffer {
            path: path.display().to_string(),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;
    use crate::config::Config;
    use crate::setup::build_learner;
    use crate::test_support::{synthetic_batch, BenchConfig};
    use burn::tensor::{Device, Tensor};

    fn state() -> TrainerState {
        TrainerState {
            t_env: 42,
            episode: 7,
            test_episode: 3,
            last_test_t: Some(40),
            last_log_t: 40,
            last_save_t: 0,
            learner: LearnerCounters {
                updates: 3,
                last_target_update_episode: 2,
                state_norm: None,
                value_norm: Some(crate::learners::gae::ValueNorm::default()),
            },
            rng_actor: RngState::capture(&rng_for(1, 1)),
            rng_test: RngState::capture(&rng_for(1, 2)),
            rng_sample: RngState::capture(&rng_for(1, 3)),
            metrics_bytes: 99,
            accum: LogAccum {
                episodes: 2,
                return_sum: 1.5,
                ..LogAccum::default()
            },
            last_test_win: Some(0.5),
        }
    }

    #[test]
    fn round_trip_restores_networks_targets_and_adam() {
        let c = BenchConfig {
            batch: 4,
            steps: 5,
            n_agents: 3,
            obs_dim: 6,
            n_actions: 4,
            state_dim: 7,
            ..BenchConfig::default()
        };
        let info = envs::EnvInfo {
            n_agents: 3,
            n_actions: 4,
            obs_dim: 6,
            state_dim: 7,
            episode_limit: 5,
        };
        let device = Device::flex();
        let mut cfg = Config {
            target_update_interval: 2,
            ..Config::default()
        };
        let batch = synthetic_batch(&c, 0);
        let mut a = build_learner(&cfg, &info, &device);
        for ep in 0..3 {
            a.train(&batch, ep * 4);
        }
        let tmp = tempfile::tempdir().unwrap();
        let path = save(tmp.path(), &a, &state(), None).unwrap();
        assert_eq!(path, tmp.path().join("42"));
        assert!(!tmp.path().join(".tmp-42").exists());

        cfg.seed = 99; // different initial weights, overwritten by the load
        let mut b = build_learner(&cfg, &info, &device);
        let loaded = load_into(&path, &mut b).unwrap();
        assert_eq!(loaded, state());
        assert_eq!((b.updates, b.last_target_update_episode), (3, 2));
        // Same next update ⇔ same online, target and Adam moments.
        for ep in 3..5 {
            assert_eq!(a.train(&batch, ep * 4), b.train(&batch, ep * 4));
        }
        let x = Tensor::<2>::ones([3, a.spec.dim()], &device);
        let qa = a
            .acting_agent()
            .forward(x.clone(), Tensor::zeros([3, 64], &device))
            .0;
        let qb = b
            .acting_agent()
            .forward(x, Tensor::zeros([3, 64], &device))
            .0;
        assert_eq!(qa.into_data(), qb.into_data());
        // The agent loads on its own, as `export` and `eval` do.
        let agent = load_agent(&path, b.acting_agent()).unwrap();
        assert_eq!(agent.fc1.weight.dims(), [a.spec.dim(), 64]);
    }

    #[test]
    fn missing_files_are_errors_with_paths() {
        let tmp = tempfile::tempdir().unwrap();
        let err = load_state(tmp.path()).unwrap_err();
        assert!(err.to_string().contains("state.json"), "{err}");
    }
}
