//! A run's parts built from its config — the environments, the agent input layout, the learner —
//! and [`load_run`], the one way a saved run (config + networks + checkpoint) comes back for
//! `eval`, recordings, `weights.bin` and `export`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::tensor::Device;

use crate::agents::{AgentInputSpec, RnnAgent};
use crate::aps::Teacher;
use crate::checkpoint::{self, CheckpointError, TrainerState};
use crate::components::rng_state::rng_for;
use crate::config::{Algo, Config, ConfigError};
use crate::learners::{CriticInput, Learner, LearnerConfig, PpoConfig, PpoLearner, QLearner};
use crate::mixers::QplexShape;
use crate::run_dir::{RunDir, RunDirError};

/// RNG stream ids (one per purpose, all derived from the run seed).
pub(crate) mod stream {
    pub const INIT: u64 = 0;
    pub const ACTOR: u64 = 1;
    pub const TEST: u64 = 2;
    pub const SAMPLE: u64 = 3;
    pub const EVAL: u64 = 4;
}

/// A run's parts could not be built or loaded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SetupError {
    /// Bad configuration (also an unusable backend).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Unknown map or env failure at construction.
    #[error("environment `{map}`: {source}")]
    Env {
        /// Map name.
        map: String,
        /// Cause.
        source: envs::EnvError,
    },
    /// The run directory or its config is missing or unreadable.
    #[error(transparent)]
    RunDir(#[from] RunDirError),
    /// A resumed run's environment is not the one it started on.
    #[error("environment `{map}` has changed since the run started: it recorded {recorded:?}, now {actual:?}")]
    EnvChanged {
        /// Map name.
        map: String,
        /// The dimensions in `env_info.json`.
        recorded: Box<envs::EnvInfo>,
        /// The dimensions of the environment built now.
        actual: Box<envs::EnvInfo>,
    },
    /// The checkpoint is unreadable.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
}

/// Builds one environment; a caller's own simulator (e.g. a Python `ParallelEnv`, see the
/// `aps_rl` package) enters the trainer through this.
pub type EnvFactory =
    Arc<dyn Fn() -> Result<Box<dyn envs::MultiAgentEnv>, envs::EnvError> + Send + Sync>;

/// Where a run's environments come from.
#[derive(Clone, Default)]
pub enum EnvSource {
    /// `envs::make_with(cfg.map, cfg.env_args)`: the simulators in `envs`.
    #[default]
    Registry,
    /// A caller's constructor; `cfg.map` only names the run. Such a run records its
    /// dimensions in `env_info.json`, so `export` and `weights.bin` work without the env.
    Custom(EnvFactory),
}

impl std::fmt::Debug for EnvSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Registry => "EnvSource::Registry",
            Self::Custom(_) => "EnvSource::Custom",
        })
    }
}

impl EnvSource {
    /// `n` fresh environments for `cfg`.
    pub fn make(
        &self,
        cfg: &Config,
        n: usize,
    ) -> Result<Vec<Box<dyn envs::MultiAgentEnv>>, SetupError> {
        let env_err = |source| SetupError::Env {
            map: cfg.map.clone(),
            source,
        };
        (0..n)
            .map(|_| match self {
                Self::Registry => envs::make_with(&cfg.map, cfg.env_args).map_err(env_err),
                Self::Custom(factory) => factory().map_err(env_err),
            })
            .collect()
    }
}

/// `n` fresh environments of the configured map, built with the config's `[env_args]`.
pub fn make_envs(cfg: &Config, n: usize) -> Result<Vec<Box<dyn envs::MultiAgentEnv>>, SetupError> {
    EnvSource::Registry.make(cfg, n)
}

/// The environment's dimensions for a saved run: from the registry when `cfg.map` is one of
/// its maps, else from the `env_info.json` the run wrote (a custom environment's run).
fn run_env_info(dir: &RunDir, cfg: &Config) -> Result<envs::EnvInfo, SetupError> {
    match make_envs(cfg, 1) {
        Ok(envs) => Ok(envs[0].info()),
        Err(SetupError::Env {
            source: envs::EnvError::UnknownMap { .. },
            ..
        }) if dir.env_info_path().is_file() => Ok(dir.env_info()?),
        Err(e) => Err(e),
    }
}

/// The agent-input layout the config asks for.
pub fn input_spec(cfg: &Config, info: &envs::EnvInfo) -> AgentInputSpec {
    AgentInputSpec {
        obs_dim: info.obs_dim,
        n_agents: info.n_agents,
        n_actions: info.n_actions,
        last_action: cfg.obs_last_action,
        agent_id: cfg.obs_agent_id,
    }
}

/// Builds the config's learner, networks initialised from the seed: the Q-learner
/// ([`build_learner`]) or, for MAPPO / IPPO, the PPO learner ([`build_ppo_learner`]).
pub fn build_any_learner(cfg: &Config, info: &envs::EnvInfo, device: &Device) -> Box<dyn Learner> {
    if cfg.algo.is_on_policy() {
        Box::new(build_ppo_learner(cfg, info, device))
    } else {
        Box::new(build_learner(cfg, info, device))
    }
}

/// Builds the MAPPO / IPPO learner (actor, then critic, drawn from the init stream).
pub fn build_ppo_learner(cfg: &Config, info: &envs::EnvInfo, device: &Device) -> PpoLearner {
    let ppo = PpoConfig {
        gamma: cfg.gamma,
        gae_lambda: cfg.ppo_gae_lambda,
        clip: cfg.ppo_clip,
        entropy_coef: cfg.ppo_entropy_coef,
        value_loss_coef: cfg.ppo_value_loss_coef,
        huber_delta: cfg.ppo_huber_delta,
        value_norm: cfg.ppo_value_norm,
        epochs: cfg.ppo_epochs,
        minibatches: cfg.ppo_minibatches,
        chunk_length: cfg.ppo_chunk_length,
        actor_head_gain: cfg.ppo_actor_head_gain,
        lr: cfg.ppo_lr,
        optim_eps: cfg.ppo_optim_eps,
        grad_norm_clip: cfg.grad_norm_clip,
        critic_input: if cfg.algo == Algo::Mappo {
            CriticInput::GlobalState
        } else {
            CriticInput::Local
        },
    };
    let mut rng = rng_for(cfg.seed, stream::INIT);
    let mut learner = PpoLearner::new(
        ppo,
        input_spec(cfg, info),
        info.state_dim,
        cfg.rnn_hidden_dim,
        &mut rng,
        device,
    );
    learner.seed = cfg.seed;
    learner.threads = cfg.learner_threads;
    learner
}

/// Builds a Q-learner (QMIX, VDN, QPLEX, APS) whose networks are initialised from the seed.
pub fn build_learner(cfg: &Config, info: &envs::EnvInfo, device: &Device) -> QLearner {
    let lcfg = LearnerConfig {
        gamma: cfg.gamma,
        td_lambda: cfg.td_lambda,
        lr: cfg.lr,
        optim_eps: cfg.optim_eps,
        grad_norm_clip: cfg.grad_norm_clip,
        double_q: cfg.double_q,
        target_update_interval: cfg.target_update_interval,
    };
    let mixer = match cfg.algo {
        Algo::Vdn | Algo::Qplex => None,
        _ => Some((cfg.mixing_embed_dim, cfg.hypernet_embed)),
    };
    let mut rng = rng_for(cfg.seed, stream::INIT);
    let mut learner = QLearner::new(
        lcfg,
        input_spec(cfg, info),
        info.state_dim,
        cfg.rnn_hidden_dim,
        mixer,
        &mut rng,
        device,
    );
    learner.state_norm_fit = cfg.state_norm.then_some(cfg.state_norm_min_std);
    learner.threads = cfg.learner_threads;
    if cfg.algo == Algo::Qplex {
        let shape = QplexShape {
            n_agents: info.n_agents,
            n_actions: info.n_actions,
            state_dim: info.state_dim,
            hypernet_embed: cfg.hypernet_embed,
            adv_hypernet_embed: cfg.adv_hypernet_embed,
            heads: cfg.num_kernel,
        };
        learner = learner.with_qplex(&shape, &mut rng);
    }
    match cfg.aps_config() {
        Some(aps) => learner.with_aps(aps, &mut rng),
        None => learner,
    }
}

/// A saved run, loaded: its config, the environment's dimensions and a learner holding the
/// checkpoint's networks, target networks and optimizer.
#[derive(Debug)]
pub struct LoadedRun {
    /// The run directory.
    pub dir: RunDir,
    /// The run's resolved config.
    pub config: Config,
    /// `t_env` of the loaded checkpoint.
    pub checkpoint_t: u64,
    /// The checkpoint directory.
    pub checkpoint: PathBuf,
    /// The environment's dimensions.
    pub info: envs::EnvInfo,
    /// The agent's input layout.
    pub spec: AgentInputSpec,
    /// The learner with the checkpoint loaded.
    pub learner: Box<dyn Learner>,
    /// The checkpoint's counters and RNG states.
    pub state: TrainerState,
    /// The device the networks live on.
    pub device: Device,
}

impl LoadedRun {
    /// A no-grad copy of the online agent (what acts and what is exported).
    pub fn acting_agent(&self) -> RnnAgent {
        self.learner.acting_agent()
    }

    /// APS's teacher without autodiff; `None` for QMIX / VDN.
    pub fn acting_teacher(&self) -> Option<Teacher> {
        self.learner.acting_teacher()
    }
}

/// Loads checkpoint `checkpoint` (default: the latest) of the run in `run_dir`.
pub fn load_run(run_dir: &Path, checkpoint: Option<u64>) -> Result<LoadedRun, SetupError> {
    let dir = RunDir::open(run_dir)?;
    let config = dir.config()?;
    let (checkpoint_t, ckpt) = dir.checkpoint(checkpoint)?;
    let device = config.backend.device()?;
    let info = run_env_info(&dir, &config)?;
    let spec = input_spec(&config, &info);
    // The full learner template knows every algorithm's architecture (APS's intention encoder,
    // teacher and identity encoder included).
    let mut learner = build_any_learner(&config, &info, &device);
    let state = checkpoint::load_into(&ckpt, learner.as_mut())?;
    Ok(LoadedRun {
        dir,
        config,
        checkpoint_t,
        checkpoint: ckpt,
        info,
        spec,
        learner,
        state,
        device,
    })
}
