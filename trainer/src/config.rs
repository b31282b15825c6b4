//! Typed training configuration: TOML presets, `key=value` overrides, validation.
//!
//! Every field has a one-line doc; the defaults are pymarl2's fine-tuned QMIX. Unknown keys are
//! errors that name the key, both in files and in `--set` overrides.

use std::path::Path;

use serde::{Deserialize, Serialize};

/// Which value-decomposition algorithm is trained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// QMIX: monotonic hypernetwork mixer conditioned on the global state.
    Qmix,
    /// VDN: Q_tot = Σ Q_i.
    Vdn,
    /// QPLEX: duplex dueling mixer with multi-head attention λ weights (Wang et al. 2021).
    Qplex,
    /// APS: QMIX + intention encoder + teacher, with L_info and L_contra.
    Aps,
    /// APS-w/o-infor: λ_i = 0 (the intention encoder is trained by TD only).
    ApsNoInfo,
    /// APS-w/o-contra: λ_c = 0, no identity encoder.
    ApsNoContra,
    /// MAPPO (Yu et al. 2022): recurrent PPO actor, centralised critic on the global state
    /// with the agent id.
    Mappo,
    /// IPPO (de Witt et al. 2020): recurrent PPO actor, decentralised critic on the agent's
    /// own input.
    Ippo,
}

impl Algo {
    /// The name used in configs and run directories.
    pub fn name(self) -> &'static str {
        match self {
            Algo::Qmix => "qmix",
            Algo::Vdn => "vdn",
            Algo::Qplex => "qplex",
            Algo::Aps => "aps",
            Algo::ApsNoInfo => "aps-no-info",
            Algo::ApsNoContra => "aps-no-contra",
            Algo::Mappo => "mappo",
            Algo::Ippo => "ippo",
        }
    }

    /// True for the on-policy actor-critic learners (MAPPO, IPPO): rollouts instead of replay,
    /// actions sampled from the policy instead of ε-greedy.
    pub fn is_on_policy(self) -> bool {
        matches!(self, Algo::Mappo | Algo::Ippo)
    }

    /// True for the APS family.
    pub fn is_aps(self) -> bool {
        self.aps_variant().is_some()
    }

    /// The APS variant, if this is one.
    pub fn aps_variant(self) -> Option<crate::aps::ApsVariant> {
        use crate::aps::ApsVariant;
        match self {
            Algo::Aps => Some(ApsVariant::Aps),
            Algo::ApsNoInfo => Some(ApsVariant::NoInfo),
            Algo::ApsNoContra => Some(ApsVariant::NoContra),
            Algo::Qmix | Algo::Vdn | Algo::Qplex | Algo::Mappo | Algo::Ippo => None,
        }
    }

    /// Parses a name as written in configs (`qmix`, `vdn`).
    pub fn parse(name: &str) -> Result<Self, ConfigError> {
        match name {
            "qmix" => Ok(Algo::Qmix),
            "vdn" => Ok(Algo::Vdn),
            "qplex" => Ok(Algo::Qplex),
            "aps" => Ok(Algo::Aps),
            "aps-no-info" => Ok(Algo::ApsNoInfo),
            "aps-no-contra" => Ok(Algo::ApsNoContra),
            "mappo" => Ok(Algo::Mappo),
            "ippo" => Ok(Algo::Ippo),
            _ => Err(ConfigError::BadValue {
                key: "algo".into(),
                value: name.into(),
                reason:
                    "expected one of: qmix, vdn, qplex, aps, aps-no-info, aps-no-contra, mappo, ippo"
                        .into(),
            }),
        }
    }
}

/// Which burn backend runs the networks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BackendKind {
    /// burn-flex, the pure-Rust CPU backend (default).
    Flex,
    /// burn-ndarray (needs the `ndarray` cargo feature).
    Ndarray,
}

impl BackendKind {
    /// The plain (inference) device of this backend.
    pub fn device(self) -> Result<burn::tensor::Device, ConfigError> {
        match self {
            BackendKind::Flex => Ok(burn::tensor::Device::flex()),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            // ndarray is deprecated upstream but still selectable for comparison
            BackendKind::Ndarray => Ok(burn::tensor::Device::ndarray()),
            #[cfg(not(feature = "ndarray"))]
            BackendKind::Ndarray => Err(ConfigError::BadValue {
                key: "backend".into(),
                value: "ndarray".into(),
                reason: "this binary was built without the `ndarray` cargo feature".into(),
            }),
        }
    }
}

/// The full, resolved configuration of a training run (saved as `config.toml` in the run dir).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Environment name, as registered in `envs::make`.
    pub map: String,
    /// Algorithm: `qmix`, `vdn`, `qplex`, `aps`, `aps-no-info`, `aps-no-contra`, `mappo` or
    /// `ippo`.
    pub algo: Algo,
    /// Master seed: network init, exploration, replay sampling and env seeds derive from it.
    pub seed: u64,
    /// Total environment steps to train for.
    pub t_max: u64,
    /// Tensor backend: `flex` or `ndarray`.
    pub backend: BackendKind,
    /// Number of environments stepped together (pymarl `batch_size_run`).
    pub n_envs: usize,
    /// Episodes per training batch.
    pub batch_size: usize,
    /// Replay buffer capacity in episodes.
    pub buffer_size: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam epsilon.
    pub optim_eps: f64,
    /// Discount factor γ.
    pub gamma: f32,
    /// TD(λ) mixing factor λ (0 = one-step targets).
    pub td_lambda: f32,
    /// Global gradient-norm clip.
    pub grad_norm_clip: f32,
    /// Use double-Q targets (online argmax, target evaluation).
    pub double_q: bool,
    /// Initial exploration rate ε.
    pub epsilon_start: f32,
    /// Final exploration rate ε.
    pub epsilon_finish: f32,
    /// Env steps over which ε decays linearly.
    pub epsilon_anneal_time: u64,
    /// Hard target update every this many episodes.
    pub target_update_interval: u64,
    /// Greedy test episodes per evaluation.
    pub test_nepisode: usize,
    /// Greedy episodes of the final evaluation on the last checkpoint, logged as `final_test_*`
    /// (0 = none). 256 gives a win-rate standard error ≤ 0.03 (32 episodes: ≈ 0.09).
    pub final_test_nepisode: usize,
    /// Env steps between evaluations.
    pub test_interval: u64,
    /// Env steps between training-statistics log lines.
    pub log_interval: u64,
    /// Env steps between checkpoints (0 = only at the end).
    pub save_model_interval: u64,
    /// Also write the replay buffer into checkpoints, so a resume is bit-identical to an
    /// uninterrupted run (pymarl does not; large files).
    pub checkpoint_buffer: bool,
    /// GRU hidden size of the agent network.
    pub rnn_hidden_dim: usize,
    /// Mixer embedding size.
    pub mixing_embed_dim: usize,
    /// Hidden size of the mixer's hypernetworks.
    pub hypernet_embed: usize,
    /// QPLEX: attention heads of the λ weights (pymarl2 `qplex.yaml`: 4).
    pub num_kernel: usize,
    /// QPLEX: hidden width of the attention extractors (pymarl2 `qplex.yaml`: 64).
    pub adv_hypernet_embed: usize,
    /// Append the one-hot previous action to the agent input.
    pub obs_last_action: bool,
    /// Append the one-hot agent id to the agent input.
    pub obs_agent_id: bool,
    /// Collect the next episodes while the learner updates (actors lag one update behind).
    pub overlap: bool,
    /// Standardise the mixer's state input per feature with mean/std frozen from the replay
    /// buffer at the first update. Needed with SMAX's raw state (`env_args.state = "smax"`:
    /// raw positions; without it QMIX did not learn 3m); with the bounded SMAC state, the
    /// default since session 5, it is off (pymarl's behaviour): on 3m it changes nothing, on
    /// 2s3z it stalled QMIX at 0.07–0.18 where `false` reached a median 0.90 (docs/results.md).
    pub state_norm: bool,
    /// Floor on the per-feature std used by `state_norm` (0 = none, the default). Features that
    /// barely move in the early buffer (e.g. enemy alive flags before the agents learn to kill)
    /// otherwise get scales of 10–20 and later push the mixer far out of range: QMIX diverged on
    /// 5m_vs_6m and learned 2s3z in 1 of 3 seeds without the floor, 2 of 3 with 0.5 — which,
    /// however, slows early learning on 3m (see docs/results.md), hence not the default.
    pub state_norm_min_std: f32,
    /// Rewards are multiplied by this before they enter the replay buffer (logged returns stay
    /// in env units). 1 = pymarl. JaxMARL's Q-learning baselines use 10 on SMAX, "to the original
    /// scale of SMAC" (max return ≈ 20), which pymarl2's hyper-parameters were tuned for.
    pub reward_scale: f32,
    /// APS: weight λ_i of the information-distillation loss (the variant may zero it).
    pub lambda_info: f32,
    /// APS: weight λ_c of the contrastive loss (the variant may zero it).
    pub lambda_contra: f32,
    /// APS: embedding size d_e of the intention encoder and the teacher.
    pub aps_embed_dim: usize,
    /// APS: KL direction of L_info, `student_teacher` (KL(P_l‖P_z)) or `teacher_student`.
    pub info_kl: crate::aps::InfoKl,
    /// APS: the aux losses do not train the GRU (stop-gradient on the hidden state).
    pub teacher_detach_hidden: bool,
    /// APS: also mask dead agents' keys (all-zero observation) in the teacher's attention.
    pub teacher_mask_dead: bool,
    /// APS, not in the paper: the identity encoder sees only each row's n − 1 partner entries
    /// of e (see `ApsConfig::contra_partners_only`).
    pub contra_partners_only: bool,
    /// MAPPO / IPPO: episodes per on-policy rollout (collected with the current policy, used
    /// for `ppo_epochs` passes, then dropped). 32 episodes of 3m ≈ 1–2k env steps.
    pub ppo_rollout_episodes: usize,
    /// MAPPO / IPPO: env steps per rollout, at least (0, the default: no minimum; MAPPO's
    /// SMAC rollouts are 8 envs × 400 steps = 3 200). A rollout is then the first whole
    /// batches of `n_envs` episodes with at least `ppo_rollout_episodes` episodes and this
    /// many steps.
    pub ppo_rollout_steps: usize,
    /// MAPPO / IPPO: passes over each rollout (MAPPO's `ppo_epoch`, 15 in its SMAC runs).
    pub ppo_epochs: usize,
    /// MAPPO / IPPO: minibatches per pass, split by episode (MAPPO's `num_mini_batch`, 1);
    /// by chunk with `ppo_chunk_length`.
    pub ppo_minibatches: usize,
    /// MAPPO / IPPO: BPTT over chunks of this many steps (MAPPO's `data_chunk_length`, 10),
    /// each starting from the hidden state the rollout's forward pass reached there; 0 (the
    /// default): whole episodes.
    pub ppo_chunk_length: usize,
    /// MAPPO / IPPO: above 0 initialises the actor's output layer orthogonally with this gain and
    /// a zero bias (MAPPO: 0.01, an initial policy close to uniform over the available
    /// actions); 0 (the default): PyTorch's default init, as every other layer.
    pub ppo_actor_head_gain: f32,
    /// MAPPO / IPPO: Adam learning rate of actor and critic (MAPPO: 5e-4).
    pub ppo_lr: f64,
    /// MAPPO / IPPO: Adam ε (MAPPO's `opti_eps`: 1e-5).
    pub ppo_optim_eps: f64,
    /// MAPPO / IPPO: PPO ratio clip ε, also the value clip (MAPPO: 0.2).
    pub ppo_clip: f32,
    /// MAPPO / IPPO: entropy bonus coefficient (MAPPO: 0.01).
    pub ppo_entropy_coef: f32,
    /// MAPPO / IPPO: GAE λ (MAPPO: 0.95).
    pub ppo_gae_lambda: f32,
    /// MAPPO / IPPO: weight of the value loss (MAPPO: 1).
    pub ppo_value_loss_coef: f32,
    /// MAPPO / IPPO: Huber δ of the value loss (MAPPO: 10).
    pub ppo_huber_delta: f32,
    /// MAPPO / IPPO: value normalisation (MAPPO's `ValueNorm`: the critic predicts returns
    /// standardised by a running mean and variance).
    pub ppo_value_norm: bool,
    /// Threads of one learner update (1 = all on one thread; 2 = the target network's unroll
    /// beside the online pass and the GRU's rows split). Results are identical for any value.
    pub learner_threads: usize,
    /// How the map is built (`[env_args]` in TOML, `--set env_args.football_reward=...`):
    /// see `envs::EnvOptions`.
    pub env_args: envs::EnvOptions,
    /// The per-map preset `trainer run` applied (`trainer/presets/maps/…`), if any; informational.
    pub preset: Option<String>,
}

impl Config {
    /// What `trainer run` trains when no preset is given: APS on 3m for 1M env steps with
    /// batch 32 (final evaluation 0.90 for seed 0 in ≈ 3.5 min on 2 cores,
    /// `docs/results.md` session 11); every other key keeps pymarl2's defaults. `--algo`, `--map`, `--t-max` and `--set` change it as usual.
    pub fn quickstart() -> Self {
        Self {
            algo: Algo::Aps,
            map: "3m".into(),
            t_max: 1_000_000,
            batch_size: 32,
            ..Self::default()
        }
    }

    /// The APS hyper-parameters of this config (the variant applied), `None` for QMIX / VDN.
    pub fn aps_config(&self) -> Option<crate::aps::ApsConfig> {
        let variant = self.algo.aps_variant()?;
        Some(
            crate::aps::ApsConfig {
                lambda_info: self.lambda_info,
                lambda_contra: self.lambda_contra,
                embed_dim: self.aps_embed_dim,
                info_kl: self.info_kl,
                teacher_detach_hidden: self.teacher_detach_hidden,
                teacher_mask_dead: self.teacher_mask_dead,
                contra_partners_only: self.contra_partners_only,
            }
            .with_variant(variant),
        )
    }
}

impl Default for Config {
    fn default() -> Self {
        Self {
            map: "3m".into(),
            algo: Algo::Qmix,
            seed: 0,
            t_max: 2_050_000,
            backend: BackendKind::Flex,
            n_envs: 8,
            batch_size: 128,
            buffer_size: 5000,
            lr: 1e-3,
            optim_eps: 1e-8,
            gamma: 0.99,
            td_lambda: 0.6,
            grad_norm_clip: 10.0,
            double_q: true,
            epsilon_start: 1.0,
            epsilon_finish: 0.05,
            epsilon_anneal_time: 100_000,
            target_update_interval: 200,
            test_nepisode: 32,
            final_test_nepisode: 256,
            test_interval: 10_000,
            log_interval: 10_000,
            save_model_interval: 100_000,
            checkpoint_buffer: false,
            rnn_hidden_dim: 64,
            mixing_embed_dim: 32,
            hypernet_embed: 64,
            num_kernel: 4,
            adv_hypernet_embed: 64,
            obs_last_action: true,
            obs_agent_id: true,
            overlap: true,
            state_norm: false,
            state_norm_min_std: 0.0,
            reward_scale: 1.0,
            lambda_info: 0.1,
            lambda_contra: 0.01,
            aps_embed_dim: 64,
            info_kl: crate::aps::InfoKl::StudentTeacher,
            teacher_detach_hidden: true,
            teacher_mask_dead: false,
            contra_partners_only: false,
            ppo_rollout_episodes: 32,
            ppo_epochs: 15,
            ppo_minibatches: 1,
            ppo_chunk_length: 0,
            ppo_rollout_steps: 0,
            ppo_actor_head_gain: 0.0,
            ppo_lr: 5e-4,
            ppo_optim_eps: 1e-5,
            ppo_clip: 0.2,
            ppo_entropy_coef: 0.01,
            ppo_gae_lambda: 0.95,
            ppo_value_loss_coef: 1.0,
            ppo_huber_delta: 10.0,
            ppo_value_norm: true,
            learner_threads: 2,
            env_args: envs::EnvOptions::default(),
            preset: None,
        }
    }
}

/// Errors while loading or overriding a configuration.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The preset file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// File path.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The TOML did not parse or did not match the schema.
    #[error("invalid config {origin}: {message}")]
    Parse {
        /// Where the TOML came from (a path or `--set`).
        origin: String,
        /// Parser message (names an unknown key).
        message: String,
    },
    /// An override named a key the config does not have.
    #[error("unknown config key `{key}` (known keys: {known})")]
    UnknownKey {
        /// The offending key.
        key: String,
        /// Every valid key.
        known: String,
    },
    /// An override was not of the form `key=value`.
    #[error("override `{0}` is not of the form key=value")]
    BadOverride(String),
    /// A value is out of its valid range.
    #[error("bad value `{value}` for `{key}`: {reason}")]
    BadValue {
        /// The key.
        key: String,
        /// The value given.
        value: String,
        /// Why it is rejected.
        reason: String,
    },
}

impl Config {
    /// Parses a TOML document (partial: missing keys keep their defaults).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.into(),
            message: e.to_string(),
        })
    }

    /// Loads a TOML preset from a file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The resolved configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a Config always serialises")
    }

    /// Applies one `key=value` override. The value is read as a TOML value (`0.5`, `true`,
    /// `"3m"`); a bare word that is not valid TOML is taken as a string (`map=3m`).
    pub fn set(&mut self, assignment: &str) -> Result<(), ConfigError> {
        let (key, value) = assignment
            .split_once('=')
            .ok_or_else(|| ConfigError::BadOverride(assignment.into()))?;
        let (key, value) = (key.trim(), value.trim());
        let mut table = toml::Table::try_from(&*self).expect("a Config always serialises");
        // `env_args.football_reward` names a key of the `[env_args]` table.
        let (path, leaf) = match key.rsplit_once('.') {
            Some((path, leaf)) => (path.split('.').collect::<Vec<_>>(), leaf),
            None => (Vec::new(), key),
        };
        let unknown = |known: &toml::Table| ConfigError::UnknownKey {
            key: key.into(),
            known: known.keys().cloned().collect::<Vec<_>>().join(", "),
        };
        let mut slot = &mut table;
        for part in path {
            if !matches!(slot.get(part), Some(toml::Value::Table(_))) {
                return Err(unknown(slot));
            }
            slot = match slot.get_mut(part) {
                Some(toml::Value::Table(t)) => t,
                _ => unreachable!("checked to be a table above"),
            };
        }
        let Some(current) = slot.get(leaf) else {
            return Err(unknown(slot));
        };
        let parsed = format!("v = {value}")
            .parse::<toml::Table>()
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.into()));
        // Integers written for float fields (`lr=1`) are fine; the reverse is not.
        let parsed = match (current, parsed) {
            (toml::Value::Float(_), toml::Value::Integer(i)) => toml::Value::Float(i as f64),
            (toml::Value::String(_), toml::Value::Integer(i)) => toml::Value::String(i.to_string()),
            (_, v) => v,
        };
        slot.insert(leaf.into(), parsed);
        *self = table
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::BadValue {
                key: key.into(),
                value: value.into(),
                reason: e.message().to_string(),
            })?;
        Ok(())
    }

    /// Where the training loop keeps episodes for this algorithm: the value learners sample
    /// `batch_size` episodes from a replay of `buffer_size`; MAPPO / IPPO train on each rollout
    /// of `ppo_rollout_episodes` once.
    pub fn data_plan(&self) -> crate::components::DataPlan {
        if self.algo.is_on_policy() {
            crate::components::DataPlan::OnPolicy {
                episodes: self.ppo_rollout_episodes,
                steps: self.ppo_rollout_steps,
            }
        } else {
            crate::components::DataPlan::Replay {
                capacity: self.buffer_size,
                batch_size: self.batch_size,
            }
        }
    }

    /// Checks ranges that serde cannot.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key: &str, value: String, reason: &str| {
            Err(ConfigError::BadValue {
                key: key.into(),
                value,
                reason: reason.into(),
            })
        };
        let name_char = |c: char| c.is_ascii_alphanumeric() || "_-.".contains(c);
        if self.map.is_empty() || !self.map.chars().all(name_char) || self.map.starts_with('.') {
            // It names the run directory (`{map}__{algo}__seed{S}__…`).
            return bad(
                "map",
                self.map.clone(),
                "must be a name of letters, digits, `_`, `-` and `.` (not starting with `.`)",
            );
        }
        if self.n_envs == 0 {
            return bad("n_envs", self.n_envs.to_string(), "must be ≥ 1");
        }
        if self.learner_threads == 0 {
            return bad(
                "learner_threads",
                self.learner_threads.to_string(),
                "must be ≥ 1",
            );
        }
        if !(self.reward_scale.is_finite() && self.reward_scale > 0.0) {
            return bad(
                "reward_scale",
                self.reward_scale.to_string(),
                "must be finite and > 0",
            );
        }
        if self.batch_size == 0 || self.batch_size > self.buffer_size {
            return bad(
                "batch_size",
                self.batch_size.to_string(),
                "must be in 1..=buffer_size",
            );
        }
        if !(0.0..=1.0).contains(&self.td_lambda) {
            return bad("td_lambda", self.td_lambda.to_string(), "must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma", self.gamma.to_string(), "must be in [0, 1]");
        }
        if self.lr.is_nan() || self.lr <= 0.0 {
            return bad("lr", self.lr.to_string(), "must be > 0");
        }
        if self.num_kernel == 0 || self.adv_hypernet_embed == 0 {
            return bad(
                "num_kernel",
                format!(
                    "{} (adv_hypernet_embed {})",
                    self.num_kernel, self.adv_hypernet_embed
                ),
                "QPLEX's heads and extractor width must be ≥ 1",
            );
        }
        if self.rnn_hidden_dim == 0 || self.mixing_embed_dim == 0 || self.hypernet_embed == 0 {
            return bad(
                "rnn_hidden_dim",
                self.rnn_hidden_dim.to_string(),
                "sizes must be ≥ 1",
            );
        }
        self.validate_ppo()
    }

    /// The ranges of the `ppo_*` keys (checked whatever the algorithm, so a sweep's bad
    /// override fails before any run starts).
    fn validate_ppo(&self) -> Result<(), ConfigError> {
        let bad = |key: &str, value: String, reason: &str| {
            Err(ConfigError::BadValue {
                key: key.into(),
                value,
                reason: reason.into(),
            })
        };
        let counts = [
            ("ppo_rollout_episodes", self.ppo_rollout_episodes),
            ("ppo_epochs", self.ppo_epochs),
            ("ppo_minibatches", self.ppo_minibatches),
        ];
        for (key, v) in counts {
            if v == 0 {
                return bad(key, v.to_string(), "must be ≥ 1");
            }
        }
        if self.ppo_minibatches > self.ppo_rollout_episodes {
            return bad(
                "ppo_minibatches",
                self.ppo_minibatches.to_string(),
                "must be ≤ ppo_rollout_episodes (minibatches are split by episode)",
            );
        }
        if !(self.ppo_lr > 0.0 && self.ppo_lr.is_finite()) {
            return bad("ppo_lr", self.ppo_lr.to_string(), "must be finite and > 0");
        }
        if !(self.ppo_optim_eps > 0.0 && self.ppo_optim_eps.is_finite()) {
            return bad(
                "ppo_optim_eps",
                self.ppo_optim_eps.to_string(),
                "must be finite and > 0",
            );
        }
        if !(self.ppo_actor_head_gain >= 0.0 && self.ppo_actor_head_gain.is_finite()) {
            return bad(
                "ppo_actor_head_gain",
                self.ppo_actor_head_gain.to_string(),
                "must be finite and ≥ 0 (0: default init)",
            );
        }
        let positive = [
            ("ppo_clip", self.ppo_clip),
            ("ppo_huber_delta", self.ppo_huber_delta),
        ];
        for (key, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                return bad(key, v.to_string(), "must be finite and > 0");
            }
        }
        let non_negative = [
            ("ppo_entropy_coef", self.ppo_entropy_coef),
            ("ppo_value_loss_coef", self.ppo_value_loss_coef),
        ];
        for (key, v) in non_negative {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(key, v.to_string(), "must be finite and ≥ 0");
            }
        }
        if !(0.0..=1.0).contains(&self.ppo_gae_lambda) {
            return bad(
                "ppo_gae_lambda",
                self.ppo_gae_lambda.to_string(),
                "must be in [0, 1]",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_pymarl2_qmix() {
        let c = Config::default();
        assert_eq!(
            (c.lr, c.batch_size, c.buffer_size, c.n_envs),
            (1e-3, 128, 5000, 8)
        );
        assert_eq!(
            (c.epsilon_start, c.epsilon_finish, c.epsilon_anneal_time),
            (1.0, 0.05, 100_000)
        );
        assert_eq!(
            (c.target_update_interval, c.td_lambda, c.gamma),
            (200, 0.6, 0.99)
        );
        assert_eq!((c.test_nepisode, c.test_interval), (32, 10_000));
    }

    #[test]
    fn the_algorithm_presets_load_and_validate() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("presets");
        for (file, algo) in [
            ("qmix.toml", Algo::Qmix),
            ("vdn.toml", Algo::Vdn),
            ("qplex.toml", Algo::Qplex),
            ("mappo.toml", Algo::Mappo),
            ("ippo.toml", Algo::Ippo),
        ] {
            let c = Config::from_file(&dir.join(file)).unwrap();
            c.validate().unwrap();
            assert_eq!(c.algo, algo, "{file}");
        }
        let q = Config::from_file(&dir.join("qplex.toml")).unwrap();
        assert_eq!(
            (q.num_kernel, q.adv_hypernet_embed, q.hypernet_embed),
            (4, 64, 64)
        );
        let mut bad = q;
        bad.num_kernel = 0;
        assert!(matches!(
            bad.validate(),
            Err(ConfigError::BadValue { key, .. }) if key == "num_kernel"
        ));
    }

    #[test]
    fn overrides_parse_typed_values() {
        let mut c = Config::default();
        c.set("lr=0.0005").unwrap();
        c.set("map=2s3z").unwrap();
        c.set("algo=vdn").unwrap();
        c.set("double_q=false").unwrap();
        c.set("t_max = 1000").unwrap();
        c.set("gamma=1").unwrap();
        assert_eq!(c.lr, 5e-4);
        assert_eq!(c.map, "2s3z");
        assert_eq!(c.algo, Algo::Vdn);
        assert!(!c.double_q);
        assert_eq!(c.t_max, 1000);
        assert_eq!(c.gamma, 1.0);
    }

    #[test]
    fn unknown_override_key_is_named() {
        let mut c = Config::default();
        let err = c.set("learning_rate=0.1").unwrap_err();
        assert!(matches!(err, ConfigError::UnknownKey { ref key, .. } if key == "learning_rate"));
        assert!(err.to_string().contains("learning_rate"));
        assert_eq!(
            c,
            Config::default(),
            "a failed override must not change the config"
        );
    }

    #[test]
    fn wrongly_typed_override_is_an_error() {
        let mut c = Config::default();
        let err = c.set("batch_size=big").unwrap_err();
        assert!(err.to_string().contains("batch_size"), "{err}");
        assert!(c.set("algo=ppo").is_err());
        assert!(c.set("no_equals_sign").is_err());
    }

    #[test]
    fn env_args_reach_the_env_options_from_toml_and_overrides() {
        use envs::football::FootballReward;
        let mut c = Config::default();
        assert_eq!(c.env_args.football_reward, FootballReward::Protocol);
        c.set("env_args.football_reward=scoring_checkpoints")
            .unwrap();
        assert_eq!(
            c.env_args.football_reward,
            FootballReward::ScoringCheckpoints
        );
        let text = c.to_toml();
        assert!(text.contains("[env_args]"), "{text}");
        assert_eq!(Config::from_toml_str(&text, "round trip").unwrap(), c);
        let from_file = Config::from_toml_str(
            "map = \"academy_3_vs_1_with_keeper\"\n[env_args]\nfootball_reward = \"scoring_checkpoints\"\n",
            "env.toml",
        )
        .unwrap();
        assert_eq!(from_file.env_args, c.env_args);
        for bad in [
            "env_args.reward=protocol",
            "env_arg.football_reward=protocol",
            "lr.x=1",
        ] {
            let err = c.set(bad).unwrap_err();
            assert!(
                matches!(err, ConfigError::UnknownKey { .. }),
                "{bad}: {err}"
            );
        }
        let err = c.set("env_args.football_reward=goals").unwrap_err();
        assert!(
            err.to_string().contains("env_args.football_reward"),
            "{err}"
        );
        let err = Config::from_toml_str("[env_args]\nreward = 1\n", "bad.toml").unwrap_err();
        assert!(err.to_string().contains("reward"), "{err}");
    }

    #[test]
    fn unknown_key_in_file_is_named() {
        let err = Config::from_toml_str("lr = 0.1\nbatchsize = 3\n", "test.toml").unwrap_err();
        assert!(err.to_string().contains("batchsize"), "{err}");
    }

    #[test]
    fn toml_round_trip() {
        let mut c = Config::default();
        c.set("map=two_step").unwrap();
        let back = Config::from_toml_str(&c.to_toml(), "round trip").unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn validation_rejects_bad_ranges() {
        let c = Config {
            batch_size: 10_000,
            ..Config::default()
        };
        assert!(c.validate().is_err());
        let c = Config {
            td_lambda: 1.5,
            ..Config::default()
        };
        assert!(c.validate().is_err());
        for scale in [0.0, -1.0, f32::NAN] {
            let c = Config {
                reward_scale: scale,
                ..Config::default()
            };
            let err = c.validate().unwrap_err();
            assert!(err.to_string().contains("reward_scale"), "{err}");
        }
        for (key, value) in [
            ("ppo_epochs", "0"),
            ("ppo_rollout_episodes", "0"),
            ("ppo_minibatches", "64"),
            ("ppo_clip", "0"),
            ("ppo_lr", "-1"),
            ("ppo_entropy_coef", "-0.1"),
            ("ppo_gae_lambda", "1.5"),
            ("ppo_huber_delta", "nan"),
            ("ppo_actor_head_gain", "-0.5"),
        ] {
            let mut c = Config {
                algo: Algo::Mappo,
                ..Config::default()
            };
            c.set(&format!("{key}={value}")).unwrap();
            let err = c.validate().unwrap_err();
            assert!(err.to_string().contains(key), "{key}={value}: {err}");
        }
        let c = Config {
            algo: Algo::Ippo,
            ..Config::default()
        };
        assert_eq!(
            c.data_plan(),
            crate::components::DataPlan::OnPolicy {
                episodes: 32,
                steps: 0
            }
        );
        assert_eq!(Algo::parse("mappo").unwrap().name(), "mappo");
        assert!(Algo::parse("ppo").unwrap_err().to_string().contains("ippo"));
        for map in ["", "../up", "a/b", ".hidden", "python:mod:fn"] {
            let c = Config {
                map: map.into(),
                ..Config::default()
            };
            let err = c.validate().unwrap_err();
            assert!(err.to_string().contains("map"), "{map}: {err}");
        }
        for map in envs::map_names() {
            let c = Config {
                map: map.into(),
                ..Config::default()
            };
            assert!(c.validate().is_ok(), "{map}");
        }
        assert!(Config::default().validate().is_ok());
    }
}

#[cfg(test)]
mod preset_tests {
    use super::*;

    #[test]
    fn shipped_presets_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("presets");
        let mut n = 0;
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                continue; // maps/: partial per-map presets (`crate::presets`)
            }
            let cfg = Config::from_file(&path).unwrap();
            cfg.validate().unwrap();
            n += 1;
        }
        assert!(n >= 3);
    }
}
