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

use serde::Serialize;
use serde_json::{json, Map, Value};

use crate::agents::{AgentInputSpec, RnnAgent};
use crate::checkpoint::{self, CheckpointError, TrainerState};
use crate::components::rng_state::rng_for;
use crate::components::{Episode, EpisodeShape, EpsilonSchedule, Experience, RngState};
use crate::config::{Config, ConfigError};
use crate::helper_threads::{self, Helper};
use crate::learners::{Learner, LearnerCounters, UpdateStats};
use crate::metrics::{LogAccum, TestStats, UpdateKeys};
use crate::run_dir::{MetricsWriter, RunDir, RunDirError};
use crate::runners::{ParallelRunner, RunMode, RunnerError};
use crate::setup::{build_any_learner, load_run, stream, EnvSource, SetupError};

/// Training failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The run's parts (environments, a saved run) could not be built or loaded.
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// Episode collection failed.
    #[error(transparent)]
    Runner(#[from] RunnerError),
    /// Run directory I/O.
    #[error(transparent)]
    RunDir(#[from] RunDirError),
    /// Checkpoint I/O.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// Recording the final agent's attention failed.
    #[error(transparent)]
    Deploy(#[from] Box<crate::deploy::DeployError>),
    /// The actor thread panicked.
    #[error("actor thread panicked")]
    ActorPanic,
}

/// Held for the whole of every learner update. burn 0.22's autodiff graph bookkeeping is
/// process-wide, and a backward pass on one thread can free another thread's graph steps and
/// silently lose a gradient (tracel-ai/burn#5573); so runs trained concurrently in one process
/// (Python threads, `sweep::run_local` with `jobs > 1`) take turns for their updates. A single
/// run never waits on it: its actor thread uses no autodiff.
pub static UPDATE_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// One learner update under [`UPDATE_LOCK`].
fn locked_update(
    learner: &mut dyn Learner,
    batch: &crate::components::EpisodeBatch,
    episode: u64,
) -> UpdateStats {
    let _turn = UPDATE_LOCK
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    learner.train(batch, episode)
}

/// Episodes the final evaluation of an APS run records to measure its teacher's attention
/// entropy (`final_attention_entropy`).
pub const ATTENTION_ENTROPY_EPISODES: usize = 32;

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
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct RunSummary {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Env steps reached.
    pub t_env: u64,
    /// Wall-clock seconds of this session.
    pub wall_s: f64,
    /// Latest greedy test win rate.
    pub last_test_win: Option<f32>,
    /// Win rate of the final evaluation (`final_test_nepisode` episodes), when it ran.
    pub final_test_win: Option<f32>,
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

/// Starts a new run under `runs_base`.
pub fn train(
    cfg: Config,
    runs_base: &Path,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<RunSummary, TrainError> {
    train_with(cfg, runs_base, EnvSource::Registry, on_progress)
}

/// Starts a new run under `runs_base` on the environments `source` builds (a caller's own
/// simulator: `cfg.map` then only names the run).
pub fn train_with(
    cfg: Config,
    runs_base: &Path,
    source: EnvSource,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<RunSummary, TrainError> {
    cfg.validate()?;
    std::fs::create_dir_all(runs_base).map_err(crate::run_dir::io_err("create", runs_base))?;
    let dir = RunDir::create(runs_base, &cfg)?;
    Trainer::new(dir, cfg, None, source)?.run(on_progress)
}

/// Starts a new run in exactly `root` (tests, scripted sweeps).
pub fn train_at(
    cfg: Config,
    root: &Path,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<RunSummary, TrainError> {
    cfg.validate()?;
    let dir = RunDir::create_at(root, &cfg)?;
    Trainer::new(dir, cfg, None, EnvSource::Registry)?.run(on_progress)
}

/// Continues `run_dir` from its latest checkpoint, optionally to a new `t_max`.
pub fn resume(
    run_dir: &Path,
    t_max: Option<u64>,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<RunSummary, TrainError> {
    resume_with(run_dir, t_max, EnvSource::Registry, on_progress)
}

/// [`resume`] on the environments `source` builds (the same ones the run started on).
pub fn resume_with(
    run_dir: &Path,
    t_max: Option<u64>,
    source: EnvSource,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<RunSummary, TrainError> {
    let dir = RunDir::open(run_dir)?;
    let mut cfg = dir.config()?;
    if let Some(t) = t_max {
        cfg.t_max = t;
        // Atomic: a kill here must not leave a run that cannot be resumed.
        crate::atomic_file::write(&dir.config_path(), cfg.to_toml())
            .map_err(crate::run_dir::io_err("write", &dir.config_path()))?;
    }
    cfg.validate()?;
    let (_, ckpt) = dir.checkpoint(None)?;
    Trainer::new(dir, cfg, Some(ckpt), source)?.run(on_progress)
}

/// One iteration of the loop: the episodes collected, the update's statistics (if one was made)
/// and where its wall-clock time went (never written to `metrics.jsonl`).
struct Iteration {
    episodes: Vec<Episode>,
    stats: Option<UpdateStats>,
    /// Seconds the runner spent collecting.
    act_s: f64,
    /// Seconds the learner spent on its update (0 without one).
    learn_s: f64,
    /// Seconds of the whole iteration.
    wall_s: f64,
}

struct Trainer {
    dir: RunDir,
    cfg: Config,
    learner: Box<dyn Learner>,
    runner: ParallelRunner,
    test_runner: ParallelRunner,
    experience: Experience,
    sample_rng: rand_chacha::ChaCha8Rng,
    schedule: EpsilonSchedule,
    state: TrainerState,
    metrics: MetricsWriter,
    spec: AgentInputSpec,
    source: EnvSource,
}

impl Trainer {
    fn new(
        dir: RunDir,
        cfg: Config,
        resume_from: Option<PathBuf>,
        source: EnvSource,
    ) -> Result<Self, TrainError> {
        let device = cfg.backend.device()?;
        let envs = source.make(&cfg, cfg.n_envs)?;
        let info = envs[0].info();
        if resume_from.is_some() && dir.env_info_path().is_file() {
            let recorded = dir.env_info()?;
            if recorded != info {
                return Err(SetupError::EnvChanged {
                    map: cfg.map.clone(),
                    recorded: Box::new(recorded),
                    actual: Box::new(info),
                }
                .into());
            }
        } else {
            dir.write_env_info(&info)?;
        }
        let spec = crate::setup::input_spec(&cfg, &info);
        let shape = EpisodeShape {
            n_agents: info.n_agents,
            n_actions: info.n_actions,
            obs_dim: info.obs_dim,
            state_dim: info.state_dim,
        };
        let mut learner = build_any_learner(&cfg, &info, &device);
        let mut state = TrainerState {
            t_env: 0,
            episode: 0,
            test_episode: 0,
            last_test_t: None,
            last_log_t: 0,
            last_save_t: 0,
            learner: LearnerCounters::default(),
            rng_actor: RngState::capture(&rng_for(cfg.seed, stream::ACTOR)),
            rng_test: RngState::capture(&rng_for(cfg.seed, stream::TEST)),
            rng_sample: RngState::capture(&rng_for(cfg.seed, stream::SAMPLE)),
            metrics_bytes: 0,
            accum: LogAccum::default(),
            last_test_win: None,
        };
        let mut experience = Experience::new(cfg.data_plan(), shape);
        if let Some(ckpt) = &resume_from {
            state = checkpoint::load_into(ckpt, learner.as_mut())?;
            if let Some(b) = checkpoint::load_buffer(ckpt, shape)? {
                experience.restore_replay(b);
            }
            dir.log(&format!(
                "resumed from {} (t_env {}, episode {}, buffer {} episodes)",
                ckpt.display(),
                state.t_env,
                state.episode,
                experience.episodes().len()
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
        let runner = ParallelRunner::new(envs, spec, cfg.seed, restore(&state.rng_actor)?);
        let test_runner = ParallelRunner::new(
            source.make(&cfg, cfg.n_envs)?,
            spec,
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
            experience,
            sample_rng,
            schedule,
            state,
            metrics,
            spec,
            source,
        })
    }

    /// Collects one batch of training episodes and makes (at most) one update.
    fn iterate(&mut self, epsilon: f32) -> Result<Iteration, TrainError> {
        let started = Instant::now();
        let acting = self.learner.acting_agent();
        let mode = if self.cfg.algo.is_on_policy() {
            RunMode::Sample
        } else {
            RunMode::Train { epsilon }
        };
        let first = self.state.episode;
        if self.experience.ready() {
            if let Some(line) = self.learner.prepare(self.experience.episodes()) {
                self.dir.log(&line);
            }
        }
        if self.cfg.overlap && self.experience.allows_overlap() {
            // Learner on this thread, on the stored episodes as they were; actor on another,
            // with the parameters of the previous update. Joined before anything reads either
            // result.
            let can_train = self.experience.ready();
            let runner = &mut self.runner;
            let learner = &mut self.learner;
            let experience = &mut self.experience;
            let sample_rng = &mut self.sample_rng;
            let episode_num = self.state.episode;
            let act = move || {
                let t = Instant::now();
                (runner.run(&acting, mode, first), t.elapsed().as_secs_f64())
            };
            let learn = || {
                let t = Instant::now();
                let stats = can_train.then(|| {
                    let batch = experience.next_batch(sample_rng);
                    locked_update(learner.as_mut(), &batch, episode_num)
                });
                (stats, t.elapsed().as_secs_f64())
            };
            let (acted, (stats, learn_s)) = helper_threads::join(Helper::Actor, act, learn);
            let (episodes, act_s) = acted.map_err(|_| TrainError::ActorPanic)?;
            let episodes = episodes?;
            self.add_episodes(&episodes);
            Ok(Iteration {
                episodes,
                stats,
                act_s,
                learn_s,
                wall_s: started.elapsed().as_secs_f64(),
            })
        } else {
            let episodes = self.runner.run(&acting, mode, first)?;
            let act_s = started.elapsed().as_secs_f64();
            self.add_episodes(&episodes);
            let stats = self.experience.ready().then(|| {
                let batch = self.experience.next_batch(&mut self.sample_rng);
                locked_update(self.learner.as_mut(), &batch, self.state.episode)
            });
            let wall_s = started.elapsed().as_secs_f64();
            Ok(Iteration {
                episodes,
                stats,
                act_s,
                learn_s: wall_s - act_s,
                wall_s,
            })
        }
    }

    fn add_episodes(&mut self, episodes: &[Episode]) {
        for e in episodes {
            self.state.t_env += e.len as u64;
            self.state.episode += 1;
            self.experience
                .insert(scaled_rewards(e, self.cfg.reward_scale));
        }
    }

    fn test(&mut self) -> Result<TestStats, TrainError> {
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
        Ok(TestStats::of(&played))
    }

    /// The final evaluation: `final_test_nepisode` greedy episodes of the final agent (the one
    /// the last checkpoint holds), played exactly as `trainer eval` plays them, logged as one
    /// `final_test_*` metrics line after the last checkpoint (so a resume redoes it).
    fn final_test(&mut self) -> Result<Option<f32>, TrainError> {
        let episodes = self.cfg.final_test_nepisode;
        if episodes == 0 {
            return Ok(None);
        }
        let agent = self.learner.acting_agent();
        let played = play_evaluation(&self.source, &self.cfg, self.spec, &agent, episodes)?;
        let stats = TestStats::of(&played);
        let mut line = Map::new();
        line.insert("t_env".into(), json!(self.state.t_env));
        line.insert("episode".into(), json!(self.state.episode));
        line.insert("final_test_battle_won_mean".into(), json!(stats.won_mean));
        line.insert("final_test_return_mean".into(), json!(stats.return_mean));
        line.insert(
            "final_test_ep_length_mean".into(),
            json!(stats.ep_length_mean),
        );
        line.insert("final_test_nepisode".into(), json!(played.len()));
        // APS: how selective the teacher's attention ended up (1 = uniform, i.e. collapsed),
        // from greedy episodes of the last checkpoint, which holds this agent.
        if self.cfg.aps_config().is_some() {
            let recorded = crate::deploy::record_run_with(
                &self.source,
                self.dir.root(),
                None,
                ATTENTION_ENTROPY_EPISODES,
                true,
            );
            match recorded {
                Ok(recording) => {
                    if let Some(h) = recording.attention_entropy() {
                        line.insert("final_attention_entropy".into(), json!(h));
                    }
                }
                Err(crate::deploy::DeployError::NoTeacher(_)) => {}
                Err(e) => return Err(Box::new(e).into()),
            }
        }
        self.metrics.write(&Value::Object(line))?;
        self.dir.log(&format!(
            "final evaluation: {} episodes, won {:.3}, return {:.3}",
            played.len(),
            stats.won_mean,
            stats.return_mean
        ));
        Ok(Some(stats.won_mean))
    }

    fn save(&mut self) -> Result<(), TrainError> {
        self.state.learner = self.learner.counters();
        self.state.rng_actor = RngState::capture(&self.runner.rng);
        self.state.rng_test = RngState::capture(&self.test_runner.rng);
        self.state.rng_sample = RngState::capture(&self.sample_rng);
        self.state.metrics_bytes = self.metrics.bytes();
        self.state.last_save_t = self.state.t_env;
        let buffer = self
            .experience
            .replay()
            .filter(|_| self.cfg.checkpoint_buffer);
        let path = checkpoint::save(
            &self.dir.checkpoints_dir(),
            self.learner.as_ref(),
            &self.state,
            buffer,
        )?;
        self.dir.log(&format!("checkpoint {}", path.display()));
        Ok(())
    }

    /// Train → test when due → log when due → checkpoint when due, until `t_max`.
    fn run(mut self, on_progress: &mut dyn FnMut(&Progress)) -> Result<RunSummary, TrainError> {
        let started = Instant::now();
        let t_start = self.state.t_env;
        while self.state.t_env < self.cfg.t_max {
            // On-policy learners explore by sampling their policy: no ε.
            let epsilon = if self.cfg.algo.is_on_policy() {
                0.0
            } else {
                self.schedule.value(self.state.t_env)
            };
            let Iteration {
                episodes, stats, ..
            } = self.iterate(epsilon)?;
            self.state.accum.add_episodes(&episodes);
            if let Some(s) = &stats {
                self.state.accum.add_update(s);
            }

            let t = self.state.t_env;
            let mut record = Map::new();
            let test_due = self
                .state
                .last_test_t
                .is_none_or(|last| t - last >= self.cfg.test_interval);
            if test_due {
                let test = self.test()?;
                self.state.last_test_t = Some(t);
                self.state.last_test_win = Some(test.won_mean);
                test.write(&mut record);
            }
            let done = t >= self.cfg.t_max;
            if t - self.state.last_log_t >= self.cfg.log_interval || done {
                let acc = std::mem::take(&mut self.state.accum);
                acc.write_means(epsilon, UpdateKeys::of(self.cfg.algo), &mut record);
                self.state.last_log_t = t;
                let elapsed = started.elapsed().as_secs_f64();
                self.dir.log(&format!(
                    "t_env {t} episode {} updates {} return_mean {:.3} test_won {} eps {epsilon:.3} | {:.0} steps/s, {elapsed:.0} s",
                    self.state.episode,
                    self.learner.updates(),
                    acc.return_mean(),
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
        let final_test_win = self.final_test()?;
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
            final_test_win,
        })
    }
}

/// What `trainer bench --loop` measured: the real training loop (acting, buffer, updates,
/// target sync; no tests, logs or checkpoints) over a timed window after a warm-up that filled
/// the buffer and made the first updates.
#[derive(Debug, Clone, Serialize)]
pub struct LoopReport {
    /// Map.
    pub map: String,
    /// Algorithm.
    pub algo: String,
    /// Environments stepped together.
    pub n_envs: usize,
    /// Episodes per update.
    pub batch_size: usize,
    /// Actor and learner on two threads (`overlap`).
    pub overlap: bool,
    /// Env steps of the warm-up (not timed).
    pub warmup_env_steps: u64,
    /// Episodes in the replay buffer when the timing started (0 on-policy).
    pub warmup_buffer_episodes: usize,
    /// Seconds timed.
    pub timed_s: f64,
    /// Env steps in the timed window.
    pub env_steps: u64,
    /// Updates in the timed window.
    pub updates: u64,
    /// Env steps per second.
    pub env_steps_per_s: f64,
    /// Updates per second.
    pub updates_per_s: f64,
    /// Share of wall time the runner was collecting.
    pub acting_share: f64,
    /// Share of wall time the learner was updating.
    pub learning_share: f64,
    /// Share of wall time the learner thread waited for the runner (overlap), or 0.
    pub learner_waiting_share: f64,
    /// Share of wall time the runner waited for the learner (overlap), or 0.
    pub actor_waiting_share: f64,
    /// Mean milliseconds per update.
    pub learn_ms_per_update: f64,
    /// Mean milliseconds of collection per iteration (`n_envs` episodes).
    pub act_ms_per_iteration: f64,
    /// Share of a sampled batch's `B·T` steps that are padding (a batch is as long as its
    /// longest episode), the mean of [`PADDING_DRAWS`] batches drawn from the replay buffer
    /// after the timing as the learner draws them; `None` on-policy.
    pub padded_share: Option<f64>,
}

/// Batches [`bench_loop`] draws to measure [`LoopReport::padded_share`].
pub const PADDING_DRAWS: usize = 256;

/// The mean share of padded steps in `draws` batches of `batch` distinct episodes drawn
/// uniformly from `episodes` (`None` when there are fewer than `batch`).
pub fn padded_share<R: rand::Rng>(
    episodes: &[Episode],
    batch: usize,
    draws: usize,
    rng: &mut R,
) -> Option<f64> {
    if batch == 0 || episodes.len() < batch || draws == 0 {
        return None;
    }
    let mut sum = 0.0;
    for _ in 0..draws {
        let picked = rand::seq::index::sample(rng, episodes.len(), batch);
        let lens: Vec<usize> = picked.iter().map(|i| episodes[i].len).collect();
        let longest = lens.iter().copied().max().unwrap_or(0).max(1);
        let filled: usize = lens.iter().sum();
        sum += 1.0 - filled as f64 / (batch * longest) as f64;
    }
    Some(sum / draws as f64)
}

/// How long [`bench_loop`] warms up before it times.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopWarmup {
    /// Until the first three updates: the buffer holds a batch (the loop's speed early in a
    /// run, while the replay buffer still grows and its memory is first touched).
    FirstUpdates,
    /// Until the replay buffer holds `buffer_size` episodes, and three updates: the steady
    /// state of the rest of a long run (on-policy learners: as `FirstUpdates`).
    FullBuffer,
}

/// Runs the training loop of `cfg` for about `seconds` of wall time after `warmup`, in a
/// temporary run directory that is removed afterwards.
pub fn bench_loop(cfg: Config, seconds: f64, warmup: LoopWarmup) -> Result<LoopReport, TrainError> {
    cfg.validate()?;
    let root = std::env::temp_dir().join(format!(
        "aps-bench-loop-{}-{}",
        std::process::id(),
        crate::run_dir::timestamp()
    ));
    let dir = RunDir::create_at(&root, &cfg)?;
    let result = (|| {
        let mut trainer = Trainer::new(dir, cfg.clone(), None, EnvSource::Registry)?;
        let buffered = |t: &Trainer| t.experience.replay().map_or(0, |b| b.len());
        let target = match warmup {
            LoopWarmup::FirstUpdates => 0,
            LoopWarmup::FullBuffer => cfg.buffer_size,
        };
        let mut warm_updates = 0;
        while warm_updates < 3
            || (trainer.experience.replay().is_some() && buffered(&trainer) < target)
        {
            let epsilon = trainer.schedule.value(trainer.state.t_env);
            warm_updates += usize::from(trainer.iterate(epsilon)?.stats.is_some());
        }
        let warmup_buffer_episodes = buffered(&trainer);
        let (t0, u0) = (trainer.state.t_env, trainer.learner.updates());
        let (mut act, mut learn, mut wall) = (0.0, 0.0, 0.0);
        let mut iterations = 0u64;
        while wall < seconds {
            let epsilon = trainer.schedule.value(trainer.state.t_env);
            let it = trainer.iterate(epsilon)?;
            act += it.act_s;
            learn += it.learn_s;
            wall += it.wall_s;
            iterations += 1;
        }
        let env_steps = trainer.state.t_env - t0;
        let updates = trainer.learner.updates() - u0;
        let padded = trainer.experience.replay().and_then(|b| {
            let mut rng = rng_for(cfg.seed, 0xBA7C);
            padded_share(b.episodes(), cfg.batch_size, PADDING_DRAWS, &mut rng)
        });
        let overlap = cfg.overlap && trainer.experience.allows_overlap();
        let idle = |busy: f64| if overlap { (wall - busy) / wall } else { 0.0 };
        Ok(LoopReport {
            map: cfg.map.clone(),
            algo: cfg.algo.name().into(),
            n_envs: cfg.n_envs,
            batch_size: cfg.batch_size,
            overlap,
            warmup_env_steps: t0,
            warmup_buffer_episodes,
            timed_s: wall,
            env_steps,
            updates,
            env_steps_per_s: env_steps as f64 / wall,
            updates_per_s: updates as f64 / wall,
            acting_share: act / wall,
            learning_share: learn / wall,
            learner_waiting_share: idle(learn),
            actor_waiting_share: idle(act),
            learn_ms_per_update: 1e3 * learn / updates.max(1) as f64,
            act_ms_per_iteration: 1e3 * act / iterations.max(1) as f64,
            padded_share: padded,
        })
    })();
    let _ = std::fs::remove_dir_all(&root);
    result
}

/// `episodes` greedy episodes of `agent` on `cfg`'s map, from the evaluation seed stream (the
/// same episodes for the final evaluation and `trainer eval`).
fn play_evaluation(
    source: &EnvSource,
    cfg: &Config,
    spec: AgentInputSpec,
    agent: &RnnAgent,
    episodes: usize,
) -> Result<Vec<Episode>, TrainError> {
    let envs = source.make(cfg, cfg.n_envs.min(episodes.max(1)))?;
    let eval_seed = cfg.seed ^ 0x0E7A_1000_0000_0000;
    let mut runner = ParallelRunner::new(envs, spec, eval_seed, rng_for(cfg.seed, stream::EVAL));
    let mut played = Vec::with_capacity(episodes);
    while played.len() < episodes {
        let eps = runner.run(agent, RunMode::Test, played.len() as u64)?;
        played.extend(eps.into_iter().take(episodes - played.len()));
    }
    Ok(played)
}

/// Plays `episodes` greedy episodes with the agent of a checkpoint.
pub fn evaluate(
    run_dir: &Path,
    checkpoint_t: Option<u64>,
    episodes: usize,
) -> Result<EvalReport, TrainError> {
    let run = load_run(run_dir, checkpoint_t)?;
    let agent = run.acting_agent();
    let played = play_evaluation(
        &EnvSource::Registry,
        &run.config,
        run.spec,
        &agent,
        episodes,
    )?;
    let stats = TestStats::of(&played);
    let k = played.len().max(1) as f32;
    let var = played
        .iter()
        .map(|e| (e.episode_return - stats.return_mean).powi(2))
        .sum::<f32>()
        / k;
    Ok(EvalReport {
        run_dir: run_dir.to_path_buf(),
        checkpoint: run.checkpoint_t,
        episodes: played.len(),
        win_rate: stats.won_mean,
        return_mean: stats.return_mean,
        return_std: var.sqrt(),
        ep_length_mean: stats.ep_length_mean,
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

    #[test]
    fn padded_share_is_the_unfilled_part_of_each_batch() {
        let of_len = |len| Episode {
            len,
            ..Episode::new()
        };
        let mut rng = rng_for(1, 2);
        // Every batch of two from {2, 2}: no padding; from {1, 3}: 1 − 4 / 6.
        let same = [of_len(2), of_len(2)];
        assert_eq!(padded_share(&same, 2, 5, &mut rng), Some(0.0));
        let mixed = [of_len(1), of_len(3)];
        let share = padded_share(&mixed, 2, 5, &mut rng).unwrap();
        assert!((share - (1.0 - 4.0 / 6.0)).abs() < 1e-12);
        assert_eq!(
            padded_share(&mixed, 3, 5, &mut rng),
            None,
            "fewer episodes than a batch"
        );
    }
}
