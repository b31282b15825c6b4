//! The SMAC-style multi-agent environment interface every simulator implements.
//!
//! The trait is written for a trainer that batches without allocating: observations, the
//! global state and the action masks are written into caller-owned slices.

use crate::error::EnvError;

/// Static dimensions of an environment, fixed for its lifetime (SMAC's `get_env_info`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct EnvInfo {
    /// Number of agents controlled by the learner.
    pub n_agents: usize,
    /// Number of discrete actions per agent (the same for every agent).
    pub n_actions: usize,
    /// Length of one agent's observation vector.
    pub obs_dim: usize,
    /// Length of the global state vector (training only).
    pub state_dim: usize,
    /// Maximum number of steps in an episode; an episode reaching it is truncated.
    pub episode_limit: usize,
}

/// Per-step diagnostics in SMAC's vocabulary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct StepInfo {
    /// The learner's team won (all opponents dead, or the scenario's win condition met).
    pub battle_won: bool,
    /// Number of the learner's agents dead after this step.
    pub dead_allies: usize,
    /// Number of opponents dead after this step.
    pub dead_enemies: usize,
}

/// Result of one environment step.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Step {
    /// Team reward for this step (shared by all agents).
    pub reward: f32,
    /// The episode ended for a reason inside the game (win, loss, goal, …): do not bootstrap.
    pub terminated: bool,
    /// The episode ended because it hit `episode_limit`: bootstrap from the next state.
    pub truncated: bool,
    /// Diagnostics.
    pub info: StepInfo,
}

impl Step {
    /// The episode is over, for whatever reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// A cooperative multi-agent environment with SMAC semantics: shared team reward, per-agent
/// partial observations, a global state for centralised training and per-agent action masks.
///
/// Call [`reset`](MultiAgentEnv::reset) before the first [`step`](MultiAgentEnv::step) and after
/// every step whose result is [`done`](Step::done). All randomness comes from the seed given to
/// `reset`, so the same seed and the same actions give the same episode.
pub trait MultiAgentEnv: Send {
    /// Static dimensions.
    fn info(&self) -> EnvInfo;

    /// Starts a new episode whose randomness is derived from `seed` alone.
    fn reset(&mut self, seed: u64);

    /// Applies one action per agent. An unavailable action (see
    /// [`avail_actions_agent`](MultiAgentEnv::avail_actions_agent)), a wrong number of actions
    /// or a step after the episode ended is an error and leaves the state unchanged.
    fn step(&mut self, actions: &[usize]) -> Result<Step, EnvError>;

    /// Writes agent `agent`'s observation into `out` (length `obs_dim`).
    fn obs_agent(&self, agent: usize, out: &mut [f32]) -> Result<(), EnvError>;

    /// Writes the global state into `out` (length `state_dim`).
    fn state(&self, out: &mut [f32]) -> Result<(), EnvError>;

    /// Writes agent `agent`'s action mask into `out` (length `n_actions`).
    fn avail_actions_agent(&self, agent: usize, out: &mut [bool]) -> Result<(), EnvError>;

    /// Short name of the scenario (the registry name).
    fn name(&self) -> &str;

    /// The simulator as something that can be drawn (unit positions for replays and the
    /// trainer's attention plots); `None` for environments without a picture.
    fn as_render(&self) -> Option<&dyn crate::replay::Render> {
        None
    }

    /// Writes every agent's observation, agent-major, into `out` (length `n_agents · obs_dim`).
    fn obs_all(&self, out: &mut [f32]) -> Result<(), EnvError> {
        let info = self.info();
        check_len("obs_all", info.n_agents * info.obs_dim, out.len())?;
        for (agent, chunk) in out.chunks_exact_mut(info.obs_dim).enumerate() {
            self.obs_agent(agent, chunk)?;
        }
        Ok(())
    }

    /// Writes every agent's action mask, agent-major, into `out` (length `n_agents · n_actions`).
    fn avail_actions_all(&self, out: &mut [bool]) -> Result<(), EnvError> {
        let info = self.info();
        check_len(
            "avail_actions_all",
            info.n_agents * info.n_actions,
            out.len(),
        )?;
        for (agent, chunk) in out.chunks_exact_mut(info.n_actions).enumerate() {
            self.avail_actions_agent(agent, chunk)?;
        }
        Ok(())
    }
}

/// Checks a joint action before a step: one action per agent, each in `0..n_actions` and
/// allowed by `avail(agent, action)` (the trait's contract for [`MultiAgentEnv::step`]).
pub fn check_joint_action(
    actions: &[usize],
    n_agents: usize,
    n_actions: usize,
    avail: impl Fn(usize, usize) -> bool,
) -> Result<(), EnvError> {
    if actions.len() != n_agents {
        return Err(EnvError::WrongActionCount {
            expected: n_agents,
            actual: actions.len(),
        });
    }
    for (agent, &action) in actions.iter().enumerate() {
        if action >= n_actions {
            return Err(EnvError::ActionOutOfRange {
                agent,
                action,
                n_actions,
            });
        }
        if !avail(agent, action) {
            return Err(EnvError::UnavailableAction { agent, action });
        }
    }
    Ok(())
}

/// Returns [`EnvError::BufferSize`] unless `actual == expected`.
pub fn check_len(what: &'static str, expected: usize, actual: usize) -> Result<(), EnvError> {
    if expected == actual {
        Ok(())
    } else {
        Err(EnvError::BufferSize {
            what,
            expected,
            actual,
        })
    }
}
