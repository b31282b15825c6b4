//! The seam between the training loop and an algorithm.
//!
//! The loop ([`crate::training`]) owns the runners, the [`Experience`](crate::components::Experience)
//! store, the schedule, tests, logging and checkpoints; a [`Learner`] owns its networks,
//! optimizer and update rule. Off-policy value learners (QMIX, VDN, QPLEX, APS) train on replay
//! samples; on-policy actor-critic learners (MAPPO, IPPO) train on
//! [`DataPlan::OnPolicy`](crate::components::DataPlan) rollouts,
//! recomputing the old policy's log-probabilities from the batch at the start of their update,
//! so the episodes the runners collect are the same for both families. How to add one:
//! `trainer/README.md`.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::agents::RnnAgent;
use crate::components::{Episode, EpisodeBatch, StateNorm};

use super::gae::ValueNorm;
use super::persist::ModuleFileError;
use super::UpdateStats;

/// A learner's counters and fitted statistics: what a checkpoint's `state.json` keeps of it
/// besides the networks.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LearnerCounters {
    /// Updates so far.
    pub updates: u64,
    /// Episode count at the last hard target update.
    pub last_target_update_episode: u64,
    /// The frozen mixer-state standardisation, if fitted.
    #[serde(default)]
    pub state_norm: Option<StateNorm>,
    /// MAPPO / IPPO: the critic's running return normalisation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value_norm: Option<ValueNorm>,
}

/// Parameter counts of a learner's networks (what `export` reports as kept and dropped).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParameterCounts {
    /// All trainable parameters (agent, mixer, teacher, critic…).
    pub online: usize,
    /// The agent network's (what is exported).
    pub agent: usize,
    /// The target networks' (0 without).
    pub target: usize,
}

/// What the training loop asks of an algorithm.
pub trait Learner: std::fmt::Debug {
    /// A no-grad copy of the network the runners act with (the Q network; an actor's logits
    /// for policy-gradient learners).
    fn acting_agent(&self) -> RnnAgent;

    /// Called before every update with the stored episodes; a learner that fits statistics on
    /// its first data (QMIX's `state_norm`) does it here. Returns a line for the run log when
    /// it did something.
    fn prepare(&mut self, episodes: &[Episode]) -> Option<String>;

    /// One update on `batch`; `episode_num` (training episodes so far) drives schedules such
    /// as hard target updates.
    fn train(&mut self, batch: &EpisodeBatch, episode_num: u64) -> UpdateStats;

    /// Updates made so far.
    fn updates(&self) -> u64;

    /// The counters and fitted statistics a checkpoint keeps in `state.json`.
    fn counters(&self) -> LearnerCounters;

    /// Writes the networks and optimizer into the checkpoint directory `dir`.
    fn save(&self, dir: &Path) -> Result<(), ModuleFileError>;

    /// Restores what [`save`](Self::save) wrote and the saved `counters`.
    fn load(&mut self, dir: &Path, counters: &LearnerCounters) -> Result<(), ModuleFileError>;

    /// APS's teacher without autodiff (to record attention); `None` for every other learner.
    fn acting_teacher(&self) -> Option<crate::aps::Teacher> {
        None
    }

    /// Parameter counts of the networks.
    fn parameter_counts(&self) -> ParameterCounts;
}
