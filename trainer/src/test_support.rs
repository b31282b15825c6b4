//! Synthetic batches and learners at fixed shapes: the inputs of `trainer bench`, of the
//! PyTorch update-parity dump and of the learner and checkpoint unit tests. Deterministic
//! (seeded ChaCha8), no environment needed.

use burn::tensor::Device;
use rand::Rng;
use serde::Serialize;

use crate::agents::AgentInputSpec;
use crate::aps::ApsVariant;
use crate::components::rng_state::rng_for;
use crate::components::{Episode, EpisodeBatch, EpisodeShape};
use crate::learners::{CriticInput, LearnerConfig, PpoConfig, PpoLearner, QLearner};
use crate::mixers::QplexShape;

/// Bench shapes and repetitions.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct BenchConfig {
    /// Episodes per batch.
    pub batch: usize,
    /// Steps per episode.
    pub steps: usize,
    /// Agents.
    pub n_agents: usize,
    /// Observation size.
    pub obs_dim: usize,
    /// Actions.
    pub n_actions: usize,
    /// State size.
    pub state_dim: usize,
    /// Environments for the acting bench.
    pub n_envs: usize,
    /// Timed updates.
    pub iters: usize,
    /// Untimed warm-up updates.
    pub warmup: usize,
    /// APS variant on top of QMIX (`None`: plain QMIX), to price APS's teacher and losses.
    pub aps: Option<ApsVariant>,
    /// QPLEX's mixer instead of QMIX's ([`PARITY_QPLEX`]'s sizes in the parity dump,
    /// pymarl2's `qplex.yaml` in the bench).
    pub qplex: bool,
    /// Time the per-op autodiff GRU unroll instead of the hand-written BPTT (`QLearner::bptt`).
    pub autodiff_unroll: bool,
    /// Threads of one update (`QLearner::threads`, the trainer's `learner_threads`).
    pub threads: usize,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            batch: 32,
            steps: 60,
            n_agents: 5,
            obs_dim: 80,
            n_actions: 12,
            state_dim: 120,
            n_envs: 8,
            iters: 20,
            warmup: 3,
            aps: None,
            qplex: false,
            autodiff_unroll: false,
            threads: 2,
        }
    }
}

/// A one-agent, one-action episode with these rewards, terminated at its end or cut by the
/// time limit (the TD(λ) and GAE tests).
pub fn reward_episode(rewards: &[f32], terminal: bool) -> Episode {
    let l = rewards.len();
    Episode {
        len: l,
        obs: vec![0.0; l + 1],
        state: vec![0.0; l + 1],
        avail: vec![true; l + 1],
        actions: vec![0; l],
        reward: rewards.to_vec(),
        terminated: (0..l).map(|s| terminal && s + 1 == l).collect(),
        episode_return: rewards.iter().sum(),
        battle_won: false,
    }
}

/// The shape of [`reward_episode`]s.
pub const REWARD_EPISODE_SHAPE: EpisodeShape = EpisodeShape {
    n_agents: 1,
    n_actions: 1,
    obs_dim: 1,
    state_dim: 1,
};

/// The episode shape of a bench config.
pub fn bench_shape(c: &BenchConfig) -> EpisodeShape {
    EpisodeShape {
        n_agents: c.n_agents,
        n_actions: c.n_actions,
        obs_dim: c.obs_dim,
        state_dim: c.state_dim,
    }
}

/// A full-length synthetic batch with a random half of the actions masked out.
pub fn synthetic_batch(c: &BenchConfig, seed: u64) -> EpisodeBatch {
    let episodes = synthetic_episodes(c, seed);
    let refs: Vec<&Episode> = episodes.iter().collect();
    EpisodeBatch::from_episodes(bench_shape(c), &refs)
}

/// A synthetic rollout for the PPO tests and parity dump: [`synthetic_episodes`] with
/// episode 1 cut by the time limit after `steps − 3` steps and episode 3 (if any) terminated
/// after `steps − 5`, so GAE's bootstrap and the padding are exercised.
pub fn synthetic_rollout(c: &BenchConfig, seed: u64) -> EpisodeBatch {
    let mut episodes = synthetic_episodes(c, seed);
    for (e, cut, terminal) in [(1, 3, false), (3, 5, true)] {
        if let Some(ep) = episodes.get_mut(e) {
            cut_episode(c, ep, c.steps.saturating_sub(cut).max(1), terminal);
        }
    }
    let refs: Vec<&Episode> = episodes.iter().collect();
    EpisodeBatch::from_episodes(bench_shape(c), &refs)
}

/// [`synthetic_episodes`] cut to the lengths `lens` (one per episode, ≤ `c.steps`; a cut one
/// terminates), in that order — longest first, as the replay buffer samples them, makes the
/// padding a suffix of every step's rows.
pub fn synthetic_batch_of_lengths(c: &BenchConfig, seed: u64, lens: &[usize]) -> EpisodeBatch {
    assert_eq!(lens.len(), c.batch, "one length per episode");
    let mut episodes = synthetic_episodes(c, seed);
    for (ep, &len) in episodes.iter_mut().zip(lens) {
        if len < c.steps {
            cut_episode(c, ep, len.max(1), true);
        }
    }
    let refs: Vec<&Episode> = episodes.iter().collect();
    EpisodeBatch::from_episodes(bench_shape(c), &refs)
}

/// Cuts `ep` to its first `len` steps, terminating at the last one if `terminal`.
fn cut_episode(c: &BenchConfig, ep: &mut Episode, len: usize, terminal: bool) {
    let (n, a, o, sd) = (c.n_agents, c.n_actions, c.obs_dim, c.state_dim);
    ep.len = len;
    ep.obs.truncate((len + 1) * n * o);
    ep.state.truncate((len + 1) * sd);
    ep.avail.truncate((len + 1) * n * a);
    ep.actions.truncate(len * n);
    ep.reward.truncate(len);
    ep.terminated = (0..len).map(|s| terminal && s + 1 == len).collect();
}

/// Full-length synthetic episodes with a random half of the actions masked out (even ones
/// terminate at the end, odd ones hit the time limit).
pub fn synthetic_episodes(c: &BenchConfig, seed: u64) -> Vec<Episode> {
    let mut rng = rng_for(seed, 77);
    let (n, a, t) = (c.n_agents, c.n_actions, c.steps);
    (0..c.batch)
        .map(|e| {
            let mut avail = vec![true; (t + 1) * n * a];
            let mut actions = Vec::with_capacity(t * n);
            for step in 0..=t {
                for i in 0..n {
                    let row = &mut avail[(step * n + i) * a..(step * n + i + 1) * a];
                    for x in row.iter_mut().skip(1) {
                        *x = rng.random::<bool>();
                    }
                    if step < t {
                        let ok: Vec<usize> = (0..a).filter(|&k| row[k]).collect();
                        actions.push(ok[rng.random_range(0..ok.len())] as u32);
                    }
                }
            }
            Episode {
                len: t,
                obs: (0..(t + 1) * n * c.obs_dim).map(|_| rng.random()).collect(),
                state: (0..(t + 1) * c.state_dim).map(|_| rng.random()).collect(),
                avail,
                actions,
                reward: (0..t).map(|_| rng.random()).collect(),
                terminated: (0..t).map(|s| e % 2 == 0 && s + 1 == t).collect(),
                episode_return: 0.0,
                battle_won: false,
            }
        })
        .collect()
}

/// The agent input layout of the bench learners: obs, last action, agent id.
fn bench_spec(c: &BenchConfig) -> AgentInputSpec {
    AgentInputSpec {
        obs_dim: c.obs_dim,
        n_agents: c.n_agents,
        n_actions: c.n_actions,
        last_action: true,
        agent_id: true,
    }
}

/// A QMIX learner at the bench's shapes with pymarl2's update settings (inputs obs + last
/// action + agent id; `nets` = GRU size, mixer embed, hypernet size), initialised from seed 0.
pub fn bench_learner(c: &BenchConfig, nets: (usize, usize, usize), device: &Device) -> QLearner {
    let spec = bench_spec(c);
    let lcfg = LearnerConfig {
        gamma: 0.99,
        td_lambda: 0.6,
        lr: 1e-3,
        optim_eps: 1e-8,
        grad_norm_clip: 10.0,
        double_q: true,
        target_update_interval: 200,
    };
    let (hidden, embed, hypernet) = nets;
    QLearner::new(
        lcfg,
        spec,
        c.state_dim,
        hidden,
        Some((embed, hypernet)),
        &mut rng_for(0, 0),
        device,
    )
}

/// A MAPPO (`critic` = [`CriticInput::GlobalState`]) or IPPO learner at the bench's shapes
/// with the MAPPO paper's update settings, except `epochs` and `minibatches`; GRU size
/// `hidden`, initialised from seed 0.
pub fn bench_ppo_learner(
    c: &BenchConfig,
    hidden: usize,
    critic_input: CriticInput,
    (epochs, minibatches): (usize, usize),
    device: &Device,
) -> PpoLearner {
    let spec = bench_spec(c);
    let cfg = PpoConfig {
        gamma: 0.99,
        gae_lambda: 0.95,
        clip: 0.2,
        entropy_coef: 0.01,
        value_loss_coef: 1.0,
        huber_delta: 10.0,
        value_norm: true,
        epochs,
        minibatches,
        chunk_length: 0,
        actor_head_gain: 0.0,
        lr: 5e-4,
        optim_eps: 1e-5,
        grad_norm_clip: 10.0,
        critic_input,
    };
    let mut l = PpoLearner::new(cfg, spec, c.state_dim, hidden, &mut rng_for(0, 0), device);
    l.threads = c.threads;
    l
}

/// Shapes of the update-parity dump (small, so the JSON stays readable).
pub const PARITY_SHAPES: BenchConfig = BenchConfig {
    batch: 4,
    steps: 8,
    n_agents: 3,
    obs_dim: 10,
    n_actions: 5,
    state_dim: 12,
    n_envs: 1,
    iters: 3,
    warmup: 0,
    aps: None,
    qplex: false,
    autodiff_unroll: false,
    threads: 1,
};
/// GRU size, mixer embed and hypernet size of the parity dump.
pub const PARITY_NETS: (usize, usize, usize) = (16, 8, 16);
/// QPLEX's attention heads and extractor width in the parity dump (W and V use the
/// hypernet size of [`PARITY_NETS`]).
pub const PARITY_QPLEX: (usize, usize) = (4, 16);

/// The QPLEX mixer's sizes for a bench config (`heads`, `adv_hypernet_embed`; W and V
/// `hypernet` wide).
pub fn qplex_shape(c: &BenchConfig, hypernet: usize, heads: usize, adv: usize) -> QplexShape {
    QplexShape {
        n_agents: c.n_agents,
        n_actions: c.n_actions,
        state_dim: c.state_dim,
        hypernet_embed: hypernet,
        adv_hypernet_embed: adv,
        heads,
    }
}

/// The largest absolute difference of two equally long slices.
///
/// # Panics
/// If the lengths differ.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}
