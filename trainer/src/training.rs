//! The training loop (pymarl's `run.py`), resume and greedy evaluation.
//!
//! One iteration: the runner plays one episode in each of the `n_envs` environments, the
//! episodes go into the replay buffer, and the learner makes one update on a sampled batch.
//! With `overlap = true` the two halves run at the same time on two threads: the learner updates
//! on the buffer as it was before this iteration's episodes while the runner collects them with
//! the parameters of the previous update. The lag is fixed (one update), so the results do not
//! depend on thread timing: same seed + config + machine ⇒ identical `metrics.jsonl`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::tensor::Device;
use serde::Serialize;
use serde_json::{json, Map, Value};

use crate::agents::AgentInputSpec;
use crate::checkpoint::{self, CheckpointError, LogAccum, TrainerState};
use crate::components::rng_state::rng_for;
use crate::components::{Episode, EpisodeShape, EpsilonSchedule, ReplayBuffer, RngState};
use crate::config::{Algo, Config, ConfigError};
use crate::learners::{LearnerConfig, QLearner, StateNorm, UpdateStats};
use crate::run_dir::{MetricsWriter, RunDir, RunDirError};
use crate::runners::{ParallelRunner, RunMode, RunnerError};

/// RNG stream ids (one per purpose, all derived from the run seed).
mod stream {
    pub const INIT: u64 = 0;
    pub const ACTOR: u64 = 1;
    pub const TEST: u64 = 2;
    pub const SAMPLE: u64 = 3;
    pub const EVAL: u64 = 4;
}

/// Training failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// Bad configuration.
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
    /// Episode collection failed.
    #[error(transparent)]
    Runner(#[from] RunnerError),
    /// Run directory I/O.
    #[error(transparent)]
    RunDir(#[from] RunDirError),
    /// Checkpoint I/O.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The actor thread panicked.
    #[error("actor thread panicked")]
    ActorPanic,
}

/// Progress report for the caller's progress bar (wall-clock figures are never written to
/// `metrics.jsonl`, which must be deterministic).
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Env steps so far.
    pub t_env: u64,
    /// Target env steps.
    pub t_max: u64,
    /// Env steps per wall-clock second in this session.
    pub steps_per_s: f64,
    /// Latest greedy test win rate.
    pub last_test_win: Option<f32>,
    /// Current ε.
    pub epsilon: f32,
}

/// What a finished run reports.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Env steps reached.
    pub t_env: u64,
    /// Wall-clock seconds of this session.
    pub wall_s: f64,
    /// Latest greedy test win rate.
    pub last_test_win: Option<f32>,
}

/// Greedy evaluation result (`trainer eval`).
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Run directory.
    pub run_dir: PathBuf,
    /// Checkpoint `t_env`.
    pub checkpoint: u64,
    /// Episodes played.
    pub episodes: usize,
    /// Fraction won.
    pub win_rate: f32,
    /// Mean return.
    pub return_mean: f32,
    /// Standard deviation of the return.
    pub return_std: f32,
    /// Mean episode length.
    pub ep_length_mean: f32,
}

/// `n` fresh environments of the configured map.
pub fn make_envs(cfg: &Config, n: usize) -> Result<Vec<Box<dyn envs::MultiAgentEnv>>, TrainError> {
    (0..n)
        .map(|_| {
            envs::make(&cfg.map).map_err(|source| TrainError::Env {
                map: cfg.map.clone(),
                source,
            })
        })
        .collect()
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

/// Builds a learner whose networks are initialised from the seed.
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
        Algo::Vdn => None,
        _ => Some((cfg.mixing_embed_dim, cfg.hypernet_embed)),
    };
    let mut rng = rng_for(cfg.seed, stream::INIT);
    let learner = QLearner::new(
        lcfg,
        input_spec(cfg, info),
        info.state_dim,
        cfg.rnn_hidden_dim,
        mixer,
        &mut rng,
        device,
    );
    match cfg.aps_config() {
        Some(aps) => learner.with_aps(aps, &mut rng),
        None => learner,
    }
}

/// Starts a new run under `runs_base`.
pub fn train(
    cfg: Config,
    runs_base: &Path,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<RunSummary, TrainError> {
    cfg.validate()?;
    std::fs::create_dir_all(runs_base).map_err(crate::run_dir::io_err("create", runs_base))?;
    let dir = RunDir::create(runs_base, &cfg)?;
    Trainer::new(dir, cfg, None)?.run(on_progress)
}

/// Starts a new run in exactly `root` (tests, scripted sweeps).
pub fn train_at(
    cfg: Config,
    root: &Path,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<RunSummary, TrainError> {
    cfg.validate()?;
    let dir = RunDir::create_at(root, &cfg)?;
    Trainer::new(dir, cfg, None)?.run(on_progress)
}

/// Continues `run_dir` from its latest checkpoint, optionally to a new `t_max`.
pub fn resume(
    run_dir: &Path,
    t_max: Option<u64>,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<RunSummary, TrainError> {
    let dir = RunDir::open(run_dir)?;
    let mut cfg = dir.config()?;
    if let Some(t) = t_max {
        cfg.t_max = t;
        std::fs::write(dir.config_path(), cfg.to_toml())
            .map_err(crate::run_dir::io_err("write", &dir.config_path()))?;
    }
    cfg.validate()?;
    let (_, ckpt) = dir.checkpoint(None)?;
    Trainer::new(dir, cfg, Some(ckpt))?.run(on_progress)
}

struct Trainer {
    dir: RunDir,
    cfg: Config,
    learner: QLearner,
    runner: ParallelRunner,
    test_runner: ParallelRunner,
    buffer: ReplayBuffer,
    sample_rng: rand_chacha::ChaCha8Rng,
    schedule: EpsilonSchedule,
    state: TrainerState,
    metrics: MetricsWriter,
    buffer_state_dim: usize,
}

impl Trainer {
    fn new(dir: RunDir, cfg: Config, resume_from: Option<PathBuf>) -> Result<Self, TrainError> {
        let device = cfg.backend.device()?;
        let envs = make_envs(&cfg, cfg.n_envs)?;
        let info = envs[0].info();
        let spec = input_spec(&cfg, &info);
        let shape = EpisodeShape {
            n_agents: info.n_agents,
            n_actions: info.n_actions,
            obs_dim: info.obs_dim,
            state_dim: info.state_dim,
        };
        let mut learner = build_learner(&cfg, &info, &device);
        let mut state = TrainerState {
            t_env: 0,
            episode: 0,
            test_episode: 0,
            last_test_t: None,
            last_log_t: 0,
            last_save_t: 0,
            updates: 0,
            last_target_update_episode: 0,
            rng_actor: RngState::capture(&rng_for(cfg.seed, stream::ACTOR)),
            rng_test: RngState::capture(&rng_for(cfg.seed, stream::TEST)),
            rng_sample: RngState::capture(&rng_for(cfg.seed, stream::SAMPLE)),
            metrics_bytes: 0,
            accum: LogAccum::default(),
            last_test_win: None,
            state_norm: None,
        };
        let mut buffer = ReplayBuffer::new(shape, cfg.buffer_size);
        if let Some(ckpt) = &resume_from {
            state = checkpoint::load_into(ckpt, &mut learner)?;
            if let Some(b) = checkpoint::load_buffer(ckpt, shape)? {
                buffer = b;
            }
            dir.log(&format!(
                "resumed from {} (t_env {}, episode {}, buffer {} episodes)",
                ckpt.display(),
                state.t_env,
                state.episode,
                buffer.len()
            ));
        } else {
            dir.log(&format!(
                "new run: map {} algo {} seed {} ({} agents, {} actions, obs {}, state {}, limit {})",
                cfg.map,
                cfg.algo.name(),
                cfg.seed,
                info.n_agents,
                info.n_actions,
                info.obs_dim,
                info.state_dim,
                info.episode_limit
            ));
        }
        let restore = |r: &RngState| {
            r.restore().ok_or_else(|| {
                TrainError::Checkpoint(CheckpointError::State {
                    path: "state.json".into(),
                    message: "bad rng word_pos".into(),
                })
            })
        };
        let runner = ParallelRunner::new(
            envs,
            spec,
            device.clone(),
            cfg.seed,
            restore(&state.rng_actor)?,
        );
        let test_runner = ParallelRunner::new(
            make_envs(&cfg, cfg.n_envs)?,
            spec,
            device,
            cfg.seed,
            restore(&state.rng_test)?,
        );
        let sample_rng = restore(&state.rng_sample)?;
        let metrics = MetricsWriter::open(&dir, state.metrics_bytes)?;
        let schedule = EpsilonSchedule {
            start: cfg.epsilon_start,
            finish: cfg.epsilon_finish,
            anneal_time: cfg.epsilon_anneal_time,
        };
        Ok(Self {
            dir,
            cfg,
            learner,
            runner,
            test_runner,
            buffer,
            sample_rng,
            schedule,
            state,
            metrics,
            buffer_state_dim: shape.state_dim,
        })
    }

    /// Collects one batch of training episodes and makes (at most) one update.
    fn iterate(&mut self, epsilon: f32) -> Result<(Vec<Episode>, Option<UpdateStats>), TrainError> {
        let acting = self.learner.acting_agent();
        let mode = RunMode::Train { epsilon };
        let first = self.state.episode;
        let batch_size = self.cfg.batch_size;
        if self.cfg.state_norm
            && self.learner.state_norm.is_none()
            && self.buffer.can_sample(batch_size)
        {
            let norm = StateNorm::fit(
                self.buffer.episodes(),
                self.buffer_state_dim,
                self.cfg.state_norm_min_std,
            );
            self.dir.log(&format!(
                "state_norm fitted on {} episodes",
                self.buffer.len()
            ));
            self.learner.state_norm = Some(norm);
        }
        if self.cfg.overlap {
            // Learner on this thread, on the buffer as it was; actor on another, with the
            // parameters of the previous update. Joined before anything reads either result.
            let can_train = self.buffer.can_sample(batch_size);
            let runner = &mut self.runner;
            let learner = &mut self.learner;
            let buffer = &self.buffer;
            let sample_rng = &mut self.sample_rng;
            let episode_num = self.state.episode;
            let (episodes, stats) = std::thread::scope(|s| {
                let actor = s.spawn(move || runner.run(&acting, mode, first));
                let stats = can_train.then(|| {
                    let batch = buffer.sample(batch_size, sample_rng);
                    learner.train(&batch, episode_num)
                });
                (actor.join(), stats)
            });
            let episodes = episodes.map_err(|_| TrainError::ActorPanic)??;
            self.add_episodes(&episodes);
            Ok((episodes, stats))
        } else {
            let episodes = self.runner.run(&acting, mode, first)?;
            self.add_episodes(&episodes);
            let stats = self.buffer.can_sample(batch_size).then(|| {
                let batch = self.buffer.sample(batch_size, &mut self.sample_rng);
                self.learner.train(&batch, self.state.episode)
            });
            Ok((episodes, stats))
        }
    }

    fn add_episodes(&mut self, episodes: &[Episode]) {
        for e in episodes {
            self.state.t_env += e.len as u64;
            self.state.episode += 1;
            self.buffer.insert(scaled_rewards(e, self.cfg.reward_scale));
        }
    }

    fn test(&mut self) -> Result<(f32, f32, f32), TrainError> {
        let agent = self.learner.acting_agent();
        let want = self.cfg.test_nepisode;
        let mut played: Vec<Episode> = Vec::with_capacity(want);
        while played.len() < want {
            let eps = self
                .test_runner
                .run(&agent, RunMode::Test, self.state.test_episode)?;
            self.state.test_episode += eps.len() as u64;
            played.extend(eps.into_iter().take(want - played.len()));
        }
        let k = played.len().max(1) as f32;
        let ret = played.iter().map(|e| e.episode_return).sum::<f32>() / k;
        let won = played.iter().filter(|e| e.battle_won).count() as f32 / k;
        let len = played.iter().map(|e| e.len as f32).sum::<f32>() / k;
        Ok((ret, won, len))
    }

    fn save(&mut self) -> Result<(), TrainError> {
        self.state.updates = self.learner.updates;
        self.state.last_target_update_episode = self.learner.last_target_update_episode;
        self.state.rng_actor = RngState::capture(&self.runner.rng);
        self.state.rng_test = RngState::capture(&self.test_runner.rng);
        self.state.rng_sample = RngState::capture(&self.sample_rng);
        self.state.metrics_bytes = self.metrics.bytes();
        self.state.last_save_t = self.state.t_env;
        self.state.state_norm = self.learner.state_norm.clone();
        let buffer = self.cfg.checkpoint_buffer.then_some(&self.buffer);
        let path = checkpoint::save(
            &self.dir.checkpoints_dir(),
            &self.learner,
            &self.state,
            buffer,
        )?;
        self.dir.log(&format!("checkpoint {}", path.display()));
        Ok(())
    }

    fn run(mut self, on_progress: &mut dyn FnMut(&Progress)) -> Result<RunSummary, TrainError> {
        let started = Instant::now();
        let t_start = self.state.t_env;
        while self.state.t_env < self.cfg.t_max {
            let epsilon = self.schedule.value(self.state.t_env);
            let (episodes, stats) = self.iterate(epsilon)?;
            let acc = &mut self.state.accum;
            for e in &episodes {
                acc.episodes += 1;
                acc.return_sum += f64::from(e.episode_return);
                acc.won_sum += f64::from(u8::from(e.battle_won));
                acc.length_sum += e.len as f64;
            }
            if let Some(s) = stats {
                acc.updates += 1;
                acc.loss_td_sum += f64::from(s.loss_td);
                acc.grad_norm_sum += f64::from(s.grad_norm);
                acc.td_error_abs_sum += f64::from(s.td_error_abs);
                acc.q_taken_sum += f64::from(s.q_taken_mean);
                acc.target_sum += f64::from(s.target_mean);
                acc.loss_info_sum += f64::from(s.loss_info);
                acc.loss_contra_sum += f64::from(s.loss_contra);
            }

            let t = self.state.t_env;
            let mut record = Map::new();
            let test_due = self
                .state
                .last_test_t
                .is_none_or(|last| t - last >= self.cfg.test_interval);
            if test_due {
                let (ret, won, len) = self.test()?;
                self.state.last_test_t = Some(t);
                self.state.last_test_win = Some(won);
                record.insert("test_return_mean".into(), json!(ret));
                record.insert("test_battle_won_mean".into(), json!(won));
                record.insert("test_ep_length_mean".into(), json!(len));
            }
            let done = t >= self.cfg.t_max;
            if t - self.state.last_log_t >= self.cfg.log_interval || done {
                let acc = std::mem::take(&mut self.state.accum);
                let k = acc.episodes.max(1) as f64;
                record.insert("return_mean".into(), json!(acc.return_sum / k));
                record.insert("battle_won_mean".into(), json!(acc.won_sum / k));
                record.insert("ep_length_mean".into(), json!(acc.length_sum / k));
                record.insert("epsilon".into(), json!(epsilon));
                if acc.updates > 0 {
                    let u = acc.updates as f64;
                    record.insert("loss_td".into(), json!(acc.loss_td_sum / u));
                    record.insert("grad_norm".into(), json!(acc.grad_norm_sum / u));
                    record.insert("td_error_abs".into(), json!(acc.td_error_abs_sum / u));
                    record.insert("q_taken_mean".into(), json!(acc.q_taken_sum / u));
                    record.insert("target_mean".into(), json!(acc.target_sum / u));
                    if self.cfg.algo.is_aps() {
                        record.insert("loss_info".into(), json!(acc.loss_info_sum / u));
                        record.insert("loss_contra".into(), json!(acc.loss_contra_sum / u));
                    }
                }
                self.state.last_log_t = t;
                let elapsed = started.elapsed().as_secs_f64();
                self.dir.log(&format!(
                    "t_env {t} episode {} updates {} return_mean {:.3} test_won {} eps {epsilon:.3} | {:.0} steps/s, {elapsed:.0} s",
                    self.state.episode,
                    self.learner.updates,
                    acc.return_sum / k,
                    self.state.last_test_win.map_or("-".into(), |w| format!("{w:.3}")),
                    (t - t_start) as f64 / elapsed.max(1e-9),
                ));
            }
            if !record.is_empty() {
                let mut line = Map::new();
                line.insert("t_env".into(), json!(t));
                line.insert("episode".into(), json!(self.state.episode));
                line.extend(record);
                self.metrics.write(&Value::Object(line))?;
            }
            let save_due = self.cfg.save_model_interval > 0
                && t - self.state.last_save_t >= self.cfg.save_model_interval;
            if save_due || done {
                self.save()?;
            }
            on_progress(&Progress {
                t_env: t,
                t_max: self.cfg.t_max,
                steps_per_s: (t - t_start) as f64 / started.elapsed().as_secs_f64().max(1e-9),
                last_test_win: self.state.last_test_win,
                epsilon,
            });
        }
        let wall_s = started.elapsed().as_secs_f64();
        self.dir.log(&format!(
            "finished at t_env {} in {wall_s:.1} s",
            self.state.t_env
        ));
        Ok(RunSummary {
            run_dir: self.dir.root().to_path_buf(),
            t_env: self.state.t_env,
            wall_s,
            last_test_win: self.state.last_test_win,
        })
    }
}

/// Plays `episodes` greedy episodes with the agent of a checkpoint.
pub fn evaluate(
    run_dir: &Path,
    checkpoint_t: Option<u64>,
    episodes: usize,
) -> Result<EvalReport, TrainError> {
    let dir = RunDir::open(run_dir)?;
    let cfg = dir.config()?;
    let (t, ckpt) = dir.checkpoint(checkpoint_t)?;
    let device = cfg.backend.device()?;
    let envs = make_envs(&cfg, cfg.n_envs.min(episodes.max(1)))?;
    let info = envs[0].info();
    let spec = input_spec(&cfg, &info);
    // The full learner template knows every algorithm's architecture (APS's intention
    // encoder included); only its agent is used.
    let mut learner = build_learner(&cfg, &info, &device);
    checkpoint::load_into(&ckpt, &mut learner)?;
    let agent = learner.acting_agent();
    let eval_seed = cfg.seed ^ 0x0E7A_1000_0000_0000;
    let mut runner = ParallelRunner::new(
        envs,
        spec,
        device,
        eval_seed,
        rng_for(cfg.seed, stream::EVAL),
    );
    let mut played = Vec::with_capacity(episodes);
    while played.len() < episodes {
        let eps = runner.run(&agent, RunMode::Test, played.len() as u64)?;
        played.extend(eps.into_iter().take(episodes - played.len()));
    }
    let k = played.len().max(1) as f32;
    let mean = played.iter().map(|e| e.episode_return).sum::<f32>() / k;
    let var = played
        .iter()
        .map(|e| (e.episode_return - mean).powi(2))
        .sum::<f32>()
        / k;
    Ok(EvalReport {
        run_dir: run_dir.to_path_buf(),
        checkpoint: t,
        episodes: played.len(),
        win_rate: played.iter().filter(|e| e.battle_won).count() as f32 / k,
        return_mean: mean,
        return_std: var.sqrt(),
        ep_length_mean: played.iter().map(|e| e.len as f32).sum::<f32>() / k,
    })
}

/// The episode as the learner sees it: rewards times `scale` (`reward_scale`).
fn scaled_rewards(e: &Episode, scale: f32) -> Episode {
    let mut e = e.clone();
    if scale != 1.0 {
        e.reward.iter_mut().for_each(|r| *r *= scale);
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reward_scale_multiplies_only_the_learners_rewards() {
        let e = Episode {
            len: 2,
            reward: vec![0.5, -0.25],
            episode_return: 0.25,
            ..Episode::new()
        };
        let scaled = scaled_rewards(&e, 10.0);
        assert_eq!(scaled.reward, vec![5.0, -2.5]);
        assert_eq!(
            scaled.episode_return, 0.25,
            "logged returns stay in env units"
        );
        assert_eq!(scaled_rewards(&e, 1.0).reward, e.reward);
    }
}
