//! MAPPO and IPPO (Yu et al. 2022; de Witt et al. 2020): recurrent PPO with parameter
//! sharing, one readable file.
//!
//! ```text
//! rollout of B episodes (actions sampled from the masked softmax of the actor's logits)
//!   → old log π(a|τ) and V(·) from the current networks, no grad
//!   → GAE(γ, λ) advantages and returns (time-limit endings bootstrap) → value norm update
//!   → advantages standardised over the filled steps
//!   → ppo_epochs × ppo_minibatches (episodes shuffled per epoch):
//!        actor:  −min(ρA, clip(ρ, 1±ε)A) − c_H·H(π)       ρ = π/π_old, masked mean
//!        critic: max(huber(R̂ − V), huber(R̂ − V_clip))    R̂ normalised, V_clip = V_old ± ε
//!        each gradient clipped to its own global norm, one Adam step over both
//! ```
//!
//! The actor is the Q-learners' agent network (`fc1 → ReLU → GRU → fc2`, inputs
//! `[o, a⁻, id]`) with logits where they have Q-values, so the runners, greedy tests,
//! `weights.bin` and the runtime treat it alike (greedy = argmax of the masked logits). The
//! critic is the same network with one output: MAPPO's reads `[s, id]` (the global state with
//! the agent id, the MAPPO paper's agent-specific state), IPPO's the actor's own input. Both
//! GRUs unroll over whole episodes with the hand-written BPTT ([`Recurrence`]).
//!
//! Chunked BPTT (`ppo_chunk_length`, MAPPO's `data_chunk_length`): each episode is cut into
//! chunks of L steps, each chunk unrolled from the hidden state the rollout's no-grad forward
//! pass had reached there (a constant), and minibatches are made of chunks; it bounds the
//! padding to L − 1 steps per episode instead of the rollout's longest episode.
//!
//! Deviations from the MAPPO code, each for the whole-episode data the runners collect: BPTT
//! over whole episodes by default (MAPPO: 10-step chunks); the value normaliser is updated once per
//! rollout (MAPPO: once per minibatch, with the same returns); PyTorch's default init instead of
//! orthogonal, and no input LayerNorm. `bench/torch_ppo_parity.py` redoes one update in PyTorch.

use std::path::Path;

use burn::module::Module;
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::tensor::activation::{log_softmax, relu};
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use crate::agents::gru_sequence::{self, Recurrence};
use crate::agents::{AgentInputSpec, RnnAgent, StepRows};
use crate::components::rng_state::rng_for;
use crate::components::{Episode, EpisodeBatch};

use super::batch::{BatchTensors, InputLayout};
use super::gae::{gae, ValueNorm};
use super::grad::{clip_global_grad_norm, merge_grads};
use super::learner::{Learner, LearnerCounters, ParameterCounts};
use super::persist::{self, ModuleFileError};
use super::UpdateStats;
use crate::host_values::HostValues;

/// What the critic reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CriticInput {
    /// MAPPO: `[s, onehot(i)]`, the global state with the agent id.
    GlobalState,
    /// IPPO: the actor's own input `[o_i, a_i⁻, onehot(i)]`.
    Local,
}

/// Hyper-parameters of the PPO update (MAPPO's names in brackets).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PpoConfig {
    /// Discount γ.
    pub gamma: f32,
    /// GAE λ (MAPPO's `gae_lambda`).
    pub gae_lambda: f32,
    /// Ratio and value clip ε (MAPPO's `clip_param`).
    pub clip: f32,
    /// Entropy bonus (MAPPO's `entropy_coef`).
    pub entropy_coef: f32,
    /// Value-loss weight (MAPPO's `value_loss_coef`).
    pub value_loss_coef: f32,
    /// Huber δ of the value loss (MAPPO's `huber_delta`).
    pub huber_delta: f32,
    /// Standardise the critic's targets with [`ValueNorm`] (MAPPO's `use_valuenorm`).
    pub value_norm: bool,
    /// Passes over each rollout (MAPPO's `ppo_epoch`).
    pub epochs: usize,
    /// Minibatches per pass, split by episode (by chunk with `chunk_length`) (MAPPO's `num_mini_batch`).
    pub minibatches: usize,
    /// BPTT chunk length, 0 for whole episodes (MAPPO's `data_chunk_length`).
    #[serde(default)]
    pub chunk_length: usize,
    /// Above 0: the actor's output layer is orthogonal × this gain with a zero bias (MAPPO's
    /// `gain = 0.01`); 0: PyTorch's default init.
    #[serde(default)]
    pub actor_head_gain: f32,
    /// Adam learning rate of both networks (MAPPO's `lr`, `critic_lr`).
    pub lr: f64,
    /// Adam ε (MAPPO's `opti_eps`).
    pub optim_eps: f64,
    /// Global grad-norm clip, applied to actor and critic separately (MAPPO's `max_grad_norm`).
    pub grad_norm_clip: f32,
    /// What the critic reads.
    pub critic_input: CriticInput,
}

/// The trainable networks.
#[derive(Module, Debug)]
pub struct PpoNetworks {
    /// Policy: logits over actions (what acts and what is exported).
    pub actor: RnnAgent,
    /// Value function, one output (training only).
    pub critic: RnnAgent,
}

/// The MAPPO / IPPO learner.
pub struct PpoLearner {
    /// Hyper-parameters.
    pub cfg: PpoConfig,
    /// Input layout of the actor.
    pub spec: AgentInputSpec,
    /// Global state size.
    pub state_dim: usize,
    nets: Option<PpoNetworks>,
    optim: ModuleOptimizer,
    plain: Device,
    ad: Device,
    /// Updates (rollouts trained on) so far.
    pub updates: u64,
    /// The critic's target normalisation (part of the checkpoint).
    pub value_norm: ValueNorm,
    /// Seed of the minibatch shuffles (each update's order derives from it and `updates`).
    pub seed: u64,
    /// Threads of the GRU's forward and BPTT (same bits for any count).
    pub threads: usize,
}

impl std::fmt::Debug for PpoLearner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PpoLearner")
            .field("cfg", &self.cfg)
            .field("spec", &self.spec)
            .field("updates", &self.updates)
            .finish_non_exhaustive()
    }
}

/// A rollout's inputs and targets as flat time-major arrays (rows `(t, e, i)`), from which
/// each minibatch gathers its episodes.
struct Rollout {
    b: usize,
    t: usize,
    n: usize,
    n_actions: usize,
    /// `[(T+1)·B·n, d_actor]`.
    actor_x: Vec<f32>,
    d_actor: usize,
    /// `[(T+1)·B·n, d_critic]`.
    critic_x: Vec<f32>,
    d_critic: usize,
    /// `[T·B·n]`.
    actions: Vec<i64>,
    /// `[T·B·n, A]`, true where unavailable.
    unavail: Vec<bool>,
    /// `[T·B·n]`: 1 on filled steps.
    mask: Vec<f32>,
    /// `[T·B·n]` each.
    old_logp: Vec<f32>,
    advantages: Vec<f32>,
    /// Critic targets (normalised when value norm is on) and the old values in the same
    /// units, `[T·B·n]`.
    targets: Vec<f32>,
    old_values: Vec<f32>,
    /// Filled steps of every episode, `[B]`.
    lengths: Vec<usize>,
    /// Hidden size of both GRUs.
    hidden: usize,
    /// The no-grad forward pass's hidden states after every step, `[(T+1)·B·n, H]` each
    /// (chunked BPTT starts each chunk from them); empty for whole-episode BPTT.
    actor_h: Vec<f32>,
    critic_h: Vec<f32>,
}

/// One minibatch as tensors on the autodiff device (constants) and the plain device.
struct MiniBatch {
    rows: usize,
    steps: usize,
    /// Decision rows `[decisions]` of the outputs (the first `decisions` of `steps·rows`).
    decisions: usize,
    /// Initial hidden states `[rows, H]` of actor and critic (chunks; `None`: zeros).
    actor_h0: Option<Vec<f32>>,
    critic_h0: Option<Vec<f32>>,
    actor_x: Tensor<2>,
    critic_x: Tensor<2>,
    actions: Tensor<2, Int>,
    unavail: Tensor<2, Bool>,
    mask: Tensor<1>,
    mask_sum: f32,
    old_logp: Tensor<1>,
    advantages: Tensor<1>,
    targets: Tensor<1>,
    old_values: Tensor<1>,
}

impl Rollout {
    /// The rows of `episodes`, in the same time-major layout with `B' = episodes.len()`.
    fn gather(&self, episodes: &[usize], ad: &Device) -> MiniBatch {
        let (b, n, a) = (self.b, self.n, self.n_actions);
        let bm = episodes.len();
        let rows_of = |steps: usize| {
            (0..steps).flat_map(move |s| {
                episodes
                    .iter()
                    .flat_map(move |&e| (0..n).map(move |i| (s * b + e) * n + i))
            })
        };
        let pick = |src: &[f32], width: usize, steps: usize| -> Vec<f32> {
            rows_of(steps)
                .flat_map(|r| src[r * width..(r + 1) * width].iter().copied())
                .collect()
        };
        let steps = self.t + 1;
        let decisions = self.t * bm * n;
        let tensor1 = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [decisions]), ad);
        let mask = pick(&self.mask, 1, self.t);
        let mask_sum = mask.iter().sum::<f32>().max(1.0);
        let actions: Vec<i64> = rows_of(self.t).map(|r| self.actions[r]).collect();
        let unavail: Vec<bool> = rows_of(self.t)
            .flat_map(|r| self.unavail[r * a..(r + 1) * a].iter().copied())
            .collect();
        MiniBatch {
            rows: bm * n,
            steps,
            decisions,
            actor_h0: None,
            critic_h0: None,
            actor_x: Tensor::from_data(
                TensorData::new(
                    pick(&self.actor_x, self.d_actor, steps),
                    [steps * bm * n, self.d_actor],
                ),
                ad,
            ),
            critic_x: Tensor::from_data(
                TensorData::new(
                    pick(&self.critic_x, self.d_critic, steps),
                    [steps * bm * n, self.d_critic],
                ),
                ad,
            ),
            actions: Tensor::from_data(TensorData::new(actions, [decisions, 1]), ad),
            unavail: Tensor::from_data(TensorData::new(unavail, [decisions, a]), ad),
            mask: tensor1(mask),
            mask_sum,
            old_logp: tensor1(pick(&self.old_logp, 1, self.t)),
            advantages: tensor1(pick(&self.advantages, 1, self.t)),
            targets: tensor1(pick(&self.targets, 1, self.t)),
            old_values: tensor1(pick(&self.old_values, 1, self.t)),
        }
    }
}

/// Filled steps of every episode of `batch`.
fn episode_lengths(batch: &EpisodeBatch) -> Vec<usize> {
    let t = batch.t;
    (0..batch.b)
        .map(|e| {
            batch.filled[e * t..(e + 1) * t]
                .iter()
                .filter(|&&f| f)
                .count()
        })
        .collect()
}

/// The chunks `(episode, first step)` of `len` steps that cover every filled step, episode
/// by episode (MAPPO's `data_chunk_length` split); none for `len = 0` (whole episodes).
fn chunks_of(lengths: &[usize], len: usize) -> Vec<(usize, usize)> {
    if len == 0 {
        return Vec::new();
    }
    lengths
        .iter()
        .enumerate()
        .flat_map(|(e, &l)| (0..l).step_by(len).map(move |c| (e, c)))
        .collect()
}

/// The chunks of `len` steps chunked BPTT trains `batch` on (see [`PpoConfig::chunk_length`]);
/// `minibatch_plan` indexes them.
pub fn ppo_chunks(batch: &EpisodeBatch, len: usize) -> Vec<(usize, usize)> {
    chunks_of(&episode_lengths(batch), len)
}

impl Rollout {
    /// The chunks of `len` steps of this rollout ([`ppo_chunks`]).
    fn chunks(&self, len: usize) -> Vec<(usize, usize)> {
        chunks_of(&self.lengths, len)
    }

    /// `chunks` (`(episode, first step)`, `len` steps each) as one minibatch, time-major over
    /// `(step, chunk, agent)`; steps past the rollout's end are zero rows with mask 0. Each
    /// chunk starts from the hidden states the rollout's forward pass had after its step
    /// `first − 1` (zeros at an episode's start).
    fn gather_chunks(&self, chunks: &[(usize, usize)], len: usize, ad: &Device) -> MiniBatch {
        let (b, n, a, hd) = (self.b, self.n, self.n_actions, self.hidden);
        let k = chunks.len();
        let rows = k * n;
        let decisions = len * rows;
        // Source row of (step s, chunk j, agent i) in the rollout, if inside it.
        let source = |s: usize, j: usize, i: usize, limit: usize| -> Option<usize> {
            let (e, c) = chunks[j];
            (c + s < limit).then_some(((c + s) * b + e) * n + i)
        };
        let layout = |limit: usize| {
            (0..len).flat_map(move |s| {
                (0..k).flat_map(move |j| (0..n).map(move |i| source(s, j, i, limit)))
            })
        };
        let pick = |src: &[f32], width: usize, limit: usize| -> Vec<f32> {
            layout(limit)
                .flat_map(|r| match r {
                    Some(r) => src[r * width..(r + 1) * width].to_vec(),
                    None => vec![0.0; width],
                })
                .collect()
        };
        let h0 = |h: &[f32]| -> Vec<f32> {
            chunks
                .iter()
                .flat_map(|&(e, c)| {
                    (0..n).flat_map(move |i| match c {
                        0 => vec![0.0; hd],
                        c => {
                            let r = ((c - 1) * b + e) * n + i;
                            h[r * hd..(r + 1) * hd].to_vec()
                        }
                    })
                })
                .collect()
        };
        let t = self.t;
        let tensor1 = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [decisions]), ad);
        let mask = pick(&self.mask, 1, t);
        let mask_sum = mask.iter().sum::<f32>().max(1.0);
        let actions: Vec<i64> = layout(t)
            .map(|r| r.map_or(0, |r| self.actions[r]))
            .collect();
        let unavail: Vec<bool> = layout(t)
            .flat_map(|r| match r {
                Some(r) => self.unavail[r * a..(r + 1) * a].to_vec(),
                None => vec![false; a],
            })
            .collect();
        MiniBatch {
            rows,
            steps: len,
            decisions,
            actor_h0: Some(h0(&self.actor_h)),
            critic_h0: Some(h0(&self.critic_h)),
            actor_x: Tensor::from_data(
                TensorData::new(
                    pick(&self.actor_x, self.d_actor, t + 1),
                    [decisions, self.d_actor],
                ),
                ad,
            ),
            critic_x: Tensor::from_data(
                TensorData::new(
                    pick(&self.critic_x, self.d_critic, t + 1),
                    [decisions, self.d_critic],
                ),
                ad,
            ),
            actions: Tensor::from_data(TensorData::new(actions, [decisions, 1]), ad),
            unavail: Tensor::from_data(TensorData::new(unavail, [decisions, a]), ad),
            mask: tensor1(mask),
            mask_sum,
            old_logp: tensor1(pick(&self.old_logp, 1, t)),
            advantages: tensor1(pick(&self.advantages, 1, t)),
            targets: tensor1(pick(&self.targets, 1, t)),
            old_values: tensor1(pick(&self.old_values, 1, t)),
        }
    }
}

/// Huber loss of `e` with threshold δ: `0.5 q² + δ(|e| − q)`, `q = min(|e|, δ)`.
fn huber(e: Tensor<1>, delta: f32) -> Tensor<1> {
    let a = e.abs();
    let q = a.clone().clamp_max(delta);
    q.clone().square() * 0.5 + (a - q) * delta
}

/// Masked log-probabilities of every action: unavailable logits become −1e10 before the
/// log-softmax, so their probability is exactly 0 (as the runner's sampler).
///
/// # Shapes
/// - `logits`: `[R, A]`, `unavail`: `[R, A]` → `[R, A]`
fn masked_log_probs(logits: Tensor<2>, unavail: Tensor<2, Bool>) -> Tensor<2> {
    log_softmax(logits.mask_fill(unavail, -1e10), 1)
}

/// Runs `net` over all `steps` of `x` (`[steps·rows, d]`) on the plain device: its hidden
/// states `[steps·rows, H]` (only with `keep_hidden`, else empty) and outputs `[steps·rows, out]`.
fn unroll_plain(
    net: &RnnAgent,
    x: Tensor<2>,
    rows: usize,
    steps: usize,
    threads: usize,
    keep_hidden: bool,
) -> (Vec<f32>, Vec<f32>) {
    let gi = net.rnn.ih.forward(relu(net.fc1.forward(x))); // [steps·rows, 3H]
    let h = gru_sequence::hidden_states(net, gi, &StepRows::full(rows, steps), threads); // [steps·rows, H]
    let out = net.fc2.forward(h.clone()).host_values();
    let h = if keep_hidden {
        h.host_values()
    } else {
        Vec::new()
    };
    (h, out)
}

/// What one pass (one minibatch) of the update measured.
#[derive(Debug, Clone, Copy, Default)]
struct PassStats {
    pg_loss: f32,
    value_loss: f32,
    entropy: f32,
    entropy_alive: f32,
    approx_kl: f32,
    clip_fraction: f32,
    actor_grad_norm: f32,
    critic_grad_norm: f32,
}

impl PpoLearner {
    /// Builds the learner around freshly initialised actor then critic (drawn from `rng`).
    pub fn new<R: rand::Rng>(
        cfg: PpoConfig,
        spec: AgentInputSpec,
        state_dim: usize,
        hidden_dim: usize,
        rng: &mut R,
        plain: &Device,
    ) -> Self {
        let ad = plain.clone().autodiff();
        let actor = RnnAgent::new(spec.dim(), hidden_dim, spec.n_actions, rng, &ad);
        let critic_dim = match cfg.critic_input {
            CriticInput::GlobalState => state_dim + spec.n_agents,
            CriticInput::Local => spec.dim(),
        };
        let critic = RnnAgent::new(critic_dim, hidden_dim, 1, rng, &ad);
        let mut actor = actor;
        if cfg.actor_head_gain > 0.0 {
            // Drawn after both networks, so the default init's streams are unchanged.
            crate::init::reinit_orthogonal(&mut actor.fc2, cfg.actor_head_gain, rng);
        }
        Self {
            cfg,
            spec,
            state_dim,
            nets: Some(PpoNetworks { actor, critic }),
            optim: Self::adam(&cfg),
            plain: plain.clone(),
            ad,
            updates: 0,
            value_norm: ValueNorm::default(),
            seed: 0,
            threads: 1,
        }
    }

    fn adam(cfg: &PpoConfig) -> ModuleOptimizer {
        AdamConfig::new().with_epsilon(cfg.optim_eps as f32).init()
    }

    /// The networks (autodiff device).
    pub fn networks(&self) -> &PpoNetworks {
        self.nets
            .as_ref()
            .expect("networks are only absent inside `train`")
    }

    /// The critic's input rows `[(T+1)·B·n, d_critic]`, time-major, and their width.
    fn critic_inputs(&self, batch: &EpisodeBatch, actor_x: &[f32]) -> (Vec<f32>, usize) {
        match self.cfg.critic_input {
            CriticInput::Local => (actor_x.to_vec(), self.spec.dim()),
            CriticInput::GlobalState => {
                let (b, t, n, sd) = (batch.b, batch.t, batch.shape.n_agents, self.state_dim);
                let d = sd + n;
                let mut x = vec![0.0f32; (t + 1) * b * n * d];
                for step in 0..=t {
                    for e in 0..b {
                        let src = (e * (t + 1) + step) * sd;
                        for i in 0..n {
                            let at = ((step * b + e) * n + i) * d;
                            x[at..at + sd].copy_from_slice(&batch.state[src..src + sd]);
                            x[at + sd + i] = 1.0;
                        }
                    }
                }
                (x, d)
            }
        }
    }

    /// The rollout's old log-probabilities, values, advantages and targets (no gradient).
    fn prepare_rollout(&mut self, batch: &EpisodeBatch) -> (Rollout, UpdateStats) {
        let (b, t) = (batch.b, batch.t);
        let (n, a) = (batch.shape.n_agents, batch.shape.n_actions);
        let layout = InputLayout::LiveAndPadded;
        let bt = BatchTensors::new(batch, &self.spec, None, layout, &self.plain, &self.plain);
        let actor_x = bt.inputs_all().host_values(); // [(T+1)·B·n, d]
        let (critic_x, d_critic) = self.critic_inputs(batch, &actor_x);
        let nets = self.networks();
        let (actor, critic) = (nets.actor.valid(), nets.critic.valid());
        let rows = b * n;
        let chunked = self.cfg.chunk_length > 0; // chunks start from the rollout's hidden states
        let (actor_h, logits) =
            unroll_plain(&actor, bt.inputs_all(), rows, t + 1, self.threads, chunked); // [(T+1)·B·n, H], [(T+1)·B·n, A]
        let critic_in = Tensor::<2>::from_data(
            TensorData::new(critic_x.clone(), [(t + 1) * rows, d_critic]),
            &self.plain,
        );
        let (critic_h, values_raw) =
            unroll_plain(&critic, critic_in, rows, t + 1, self.threads, chunked); // [(T+1)·B·n, H], [(T+1)·B·n]

        let decisions = t * rows;
        let actions: Vec<i64> = bt
            .actions
            .clone()
            .into_data()
            .try_into_vec_as::<i64>()
            .expect("int tensor"); // [T·B·n]
        let unavail_all: Vec<bool> = bt
            .unavail
            .clone()
            .into_data()
            .try_to_vec::<bool>()
            .expect("bool tensor"); // [(T+1)·B·n·A]
        let unavail = unavail_all[..decisions * a].to_vec();
        let logp_all = masked_log_probs(
            Tensor::<2>::from_data(
                TensorData::new(logits[..decisions * a].to_vec(), [decisions, a]),
                &self.plain,
            ),
            Tensor::from_data(
                TensorData::new(unavail.clone(), [decisions, a]),
                &self.plain,
            ),
        );
        let old_logp = logp_all
            .gather(
                1,
                Tensor::from_data(
                    TensorData::new(actions.clone(), [decisions, 1]),
                    &self.plain,
                ),
            )
            .host_values(); // [T·B·n]

        // Values in env units for GAE; the critic predicts normalised ones with value norm.
        let norm = self.cfg.value_norm;
        let values: Vec<f32> = values_raw
            .iter()
            .map(|&v| {
                if norm {
                    self.value_norm.denormalize(v)
                } else {
                    v
                }
            })
            .collect(); // [(T+1)·B·n]
        let (mut advantages, returns) = gae(batch, &values, self.cfg.gamma, self.cfg.gae_lambda);
        let mask: Vec<f32> = (0..decisions)
            .map(|r| f32::from(u8::from(batch.filled[(r / n % b) * t + r / rows])))
            .collect(); // [T·B·n]
        let filled = |v: &[f32]| -> Vec<f32> {
            v.iter()
                .zip(&mask)
                .filter(|(_, &m)| m > 0.0)
                .map(|(&x, _)| x)
                .collect()
        };
        let (filled_returns, filled_values) = (filled(&returns), filled(&values[..decisions]));
        let count = filled_returns.len().max(1) as f32;
        let stats = UpdateStats {
            q_taken_mean: filled_values.iter().sum::<f32>() / count,
            target_mean: filled_returns.iter().sum::<f32>() / count,
            td_error_abs: filled_returns
                .iter()
                .zip(&filled_values)
                .map(|(r, v)| (r - v).abs())
                .sum::<f32>()
                / count,
            advantage_mean: filled(&advantages).iter().sum::<f32>() / count,
            ..UpdateStats::default()
        };
        if norm {
            self.value_norm.update(filled_returns.iter().copied());
        }
        let (targets, old_values) = if norm {
            (
                returns
                    .iter()
                    .map(|&r| self.value_norm.normalize(r))
                    .collect(),
                values_raw[..decisions].to_vec(),
            )
        } else {
            (returns, values[..decisions].to_vec())
        };
        // Advantages standardised over the filled steps (MAPPO: std + 1e-5).
        let adv_f = filled(&advantages);
        let mean = adv_f.iter().sum::<f32>() / count;
        let var = adv_f.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / count;
        let std = var.sqrt();
        for (x, &m) in advantages.iter_mut().zip(&mask) {
            *x = if m > 0.0 {
                (*x - mean) / (std + 1e-5)
            } else {
                0.0
            };
        }
        let lengths = episode_lengths(batch);
        let rollout = Rollout {
            lengths,
            hidden: actor.hidden_dim,
            actor_h,
            critic_h,
            b,
            t,
            n,
            n_actions: a,
            d_actor: self.spec.dim(),
            actor_x,
            critic_x,
            d_critic,
            actions,
            unavail,
            mask,
            old_logp,
            advantages,
            targets,
            old_values,
        };
        (rollout, stats)
    }

    /// One gradient step on one minibatch.
    fn pass(&mut self, mb: &MiniBatch) -> PassStats {
        let nets = self.nets.take().expect("networks present");
        let cfg = self.cfg;
        let (rows, steps, decisions) = (mb.rows, mb.steps, mb.decisions);
        let live = StepRows::full(rows, steps);
        let masked_mean = |x: Tensor<1>| (x * mb.mask.clone()).sum() / mb.mask_sum; // [1]

        // Actor: clipped surrogate and entropy bonus.
        let actor = &nets.actor;
        let gi = actor
            .rnn
            .ih
            .forward(relu(actor.fc1.forward(mb.actor_x.clone()))); // [steps·rows, 3H]
        let h0 = mb.actor_h0.as_deref();
        let rec = Recurrence::forward_from(actor, gi, &live, self.threads, &self.ad, h0);
        let logits = actor.fc2.forward(rec.hidden()).narrow(0, 0, decisions); // [T·rows, A]
        let logp_all = masked_log_probs(logits, mb.unavail.clone()); // [T·rows, A]
        let logp = logp_all
            .clone()
            .gather(1, mb.actions.clone())
            .reshape([decisions]); // [T·rows]
        let entropy = -(logp_all.clone().exp() * logp_all)
            .sum_dim(1)
            .reshape([decisions]); // [T·rows]
        let log_ratio = logp - mb.old_logp.clone(); // [T·rows]
        let ratio = log_ratio.clone().exp();
        let surr1 = ratio.clone() * mb.advantages.clone();
        let surr2 = ratio.clone().clamp(1.0 - cfg.clip, 1.0 + cfg.clip) * mb.advantages.clone();
        let pg_loss = -masked_mean(surr1.min_pair(surr2)); // [1]
                                                           // Entropy over the rows with a choice (≥ 2 available actions), for the log only.
        let choice = mb
            .unavail
            .clone()
            .bool_not()
            .int()
            .sum_dim(1)
            .reshape([decisions])
            .greater_elem(1)
            .float()
            * mb.mask.clone(); // [T·rows]
        let choice_sum = choice.clone().sum().into_scalar::<f32>().max(1.0);
        let entropy_alive = (entropy.clone().detach() * choice)
            .sum()
            .into_scalar::<f32>()
            / choice_sum;
        let entropy_mean = masked_mean(entropy); // [1]
        let actor_loss = pg_loss.clone() - entropy_mean.clone() * cfg.entropy_coef;
        let g = rec.backward(&actor_loss, || None, actor, &actor.rnn.hh, &self.plain);
        let mut grads = g.head;
        merge_grads(actor, &mut grads, g.inputs);
        let actor_grad_norm = clip_global_grad_norm(actor, &mut grads, cfg.grad_norm_clip);

        // Critic: clipped, Huber value loss on (normalised) returns. (Not on a second thread
        // beside the actor's pass: two concurrent backward passes in burn 0.22 can free each
        // other's graph steps and silently lose gradients, tracel-ai/burn#5573.)
        let critic = &nets.critic;
        let gi = critic
            .rnn
            .ih
            .forward(relu(critic.fc1.forward(mb.critic_x.clone()))); // [steps·rows, 3H]
        let h0 = mb.critic_h0.as_deref();
        let rec = Recurrence::forward_from(critic, gi, &live, self.threads, &self.ad, h0);
        let values = critic
            .fc2
            .forward(rec.hidden())
            .narrow(0, 0, decisions)
            .reshape([decisions]); // [T·rows]
        let clipped = mb.old_values.clone()
            + (values.clone() - mb.old_values.clone()).clamp(-cfg.clip, cfg.clip);
        let loss_clipped = huber(mb.targets.clone() - clipped, cfg.huber_delta);
        let loss_original = huber(mb.targets.clone() - values, cfg.huber_delta);
        let value_loss = masked_mean(loss_clipped.max_pair(loss_original)); // [1]
        let critic_loss = value_loss.clone() * cfg.value_loss_coef;
        let g = rec.backward(&critic_loss, || None, critic, &critic.rnn.hh, &self.plain);
        let mut critic_grads = g.head;
        merge_grads(critic, &mut critic_grads, g.inputs);
        let critic_grad_norm = clip_global_grad_norm(critic, &mut critic_grads, cfg.grad_norm_clip);
        merge_grads(critic, &mut grads, critic_grads);

        let scalar = |x: Tensor<1>| x.detach().into_scalar::<f32>();
        let outside = (ratio.clone().detach() - 1.0)
            .abs()
            .greater_elem(cfg.clip)
            .float(); // [T·rows]
        let stats = PassStats {
            pg_loss: scalar(pg_loss),
            value_loss: scalar(value_loss),
            entropy: scalar(entropy_mean),
            entropy_alive,
            // The (k3) estimator E[(ρ − 1) − log ρ] ≥ 0.
            approx_kl: scalar(masked_mean((ratio.detach() - 1.0) - log_ratio.detach())),
            clip_fraction: scalar(masked_mean(outside)),
            actor_grad_norm,
            critic_grad_norm,
        };
        self.nets = Some(self.optim.step(cfg.lr, nets, grads));
        stats
    }

    /// The units (episodes, or chunks with chunked BPTT) of every minibatch of the next
    /// update, epoch by epoch, for a rollout of `b` units: with one minibatch all units in
    /// order, else a fresh shuffle per epoch (drawn from the seed and the update count, so a
    /// resumed run redraws the same).
    pub fn minibatch_plan(&self, b: usize) -> Vec<Vec<Vec<usize>>> {
        let mut order: Vec<usize> = (0..b).collect();
        let mut shuffle = rng_for(self.seed ^ 0x5050_4f5f_4d42, self.updates);
        let m = self.cfg.minibatches.clamp(1, b.max(1));
        (0..self.cfg.epochs)
            .map(|_| {
                if m > 1 {
                    order.shuffle(&mut shuffle);
                }
                (0..m)
                    .map(|k| order[k * b / m..(k + 1) * b / m].to_vec())
                    .collect()
            })
            .collect()
    }

    /// One update: `epochs × minibatches` passes over the rollout `batch`.
    pub fn train(&mut self, batch: &EpisodeBatch) -> UpdateStats {
        let (rollout, mut stats) = self.prepare_rollout(batch);
        // Minibatches are made of episodes, or of chunks with chunked BPTT.
        let len = self.cfg.chunk_length;
        let chunks = if len > 0 {
            rollout.chunks(len)
        } else {
            Vec::new()
        };
        let plan = self.minibatch_plan(if len > 0 { chunks.len() } else { batch.b });
        let mut sum = PassStats::default();
        let mut passes = 0usize;
        // With one minibatch every epoch trains on the same rows: gathered once.
        let mut cached: Option<(Vec<usize>, MiniBatch)> = None;
        for epoch in plan {
            for part in epoch {
                if cached.as_ref().is_none_or(|(rows, _)| *rows != part) {
                    let mb = if len > 0 {
                        let picked: Vec<(usize, usize)> = part.iter().map(|&c| chunks[c]).collect();
                        rollout.gather_chunks(&picked, len, &self.ad)
                    } else {
                        rollout.gather(&part, &self.ad)
                    };
                    cached = Some((part, mb));
                }
                let (_, mb) = cached.as_ref().expect("gathered above");
                let p = self.pass(mb);
                sum.pg_loss += p.pg_loss;
                sum.value_loss += p.value_loss;
                sum.entropy += p.entropy;
                sum.entropy_alive += p.entropy_alive;
                sum.approx_kl += p.approx_kl;
                sum.clip_fraction += p.clip_fraction;
                sum.actor_grad_norm += p.actor_grad_norm;
                sum.critic_grad_norm += p.critic_grad_norm;
                passes += 1;
            }
        }
        let k = passes.max(1) as f32;
        stats.pg_loss = sum.pg_loss / k;
        stats.critic_loss = sum.value_loss / k;
        stats.entropy = sum.entropy / k;
        stats.entropy_alive = sum.entropy_alive / k;
        stats.approx_kl = sum.approx_kl / k;
        stats.clip_fraction = sum.clip_fraction / k;
        stats.grad_norm = sum.actor_grad_norm / k;
        stats.critic_grad_norm = sum.critic_grad_norm / k;
        stats.loss = stats.pg_loss - self.cfg.entropy_coef * stats.entropy
            + self.cfg.value_loss_coef * stats.critic_loss;
        self.updates += 1;
        stats
    }

    /// The optimizer (checkpoints).
    pub fn optimizer(&self) -> &ModuleOptimizer {
        &self.optim
    }

    /// Replaces networks and optimizer (a checkpoint's).
    pub fn restore(&mut self, nets: PpoNetworks, optim: ModuleOptimizer) {
        self.nets = Some(nets);
        self.optim = optim;
    }

    /// A new optimizer with this learner's settings and no state.
    pub fn fresh_optimizer(&self) -> ModuleOptimizer {
        Self::adam(&self.cfg)
    }
}

impl Learner for PpoLearner {
    fn acting_agent(&self) -> RnnAgent {
        self.networks().actor.valid()
    }

    fn prepare(&mut self, _episodes: &[Episode]) -> Option<String> {
        None
    }

    fn train(&mut self, batch: &EpisodeBatch, _episode_num: u64) -> UpdateStats {
        PpoLearner::train(self, batch)
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    fn counters(&self) -> LearnerCounters {
        LearnerCounters {
            updates: self.updates,
            value_norm: Some(self.value_norm.clone()),
            ..LearnerCounters::default()
        }
    }

    fn save(&self, dir: &Path) -> Result<(), ModuleFileError> {
        persist::save_ppo_learner(self, dir)
    }

    fn load(&mut self, dir: &Path, counters: &LearnerCounters) -> Result<(), ModuleFileError> {
        persist::load_ppo_learner(dir, self)?;
        self.updates = counters.updates;
        self.value_norm = counters.value_norm.clone().unwrap_or_default();
        Ok(())
    }

    fn parameter_counts(&self) -> ParameterCounts {
        let nets = self.networks();
        ParameterCounts {
            online: nets.num_params(),
            agent: nets.actor.num_params(),
            target: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;
    use crate::test_support::{bench_ppo_learner, synthetic_rollout, BenchConfig, PARITY_SHAPES};
    use burn::nn::Linear;

    fn flat(nets: &PpoNetworks) -> Vec<f32> {
        use burn::module::{ModuleVisitor, Param};
        struct Flat(Vec<f32>);
        impl ModuleVisitor for Flat {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let v = param.val().host_values();
                self.0.extend(v);
            }
        }
        let mut f = Flat(vec![]);
        nets.visit(&mut f);
        f.0
    }

    /// The learner rebuilds exactly what the runner acted on (the on-policy assumption):
    /// greedy 3m episodes of a random actor, unrolled by the learner's batch path, give
    /// logits whose masked argmax is the action the runner took at every filled step.
    #[test]
    fn the_learner_sees_what_the_runner_acted_on() {
        use crate::components::EpisodeShape;
        use crate::runners::{ParallelRunner, RunMode};
        let device = Device::flex();
        let envs: Vec<_> = (0..4).map(|_| envs::make("3m").unwrap()).collect();
        let info = envs[0].info();
        let spec = crate::setup::input_spec(&crate::Config::default(), &info);
        let base = bench_ppo_learner(&PARITY_SHAPES, 8, CriticInput::GlobalState, (1, 1), &device);
        for seed in 0..3 {
            let l = PpoLearner::new(
                base.cfg,
                spec,
                info.state_dim,
                32,
                &mut rng_for(seed, 0),
                &device,
            );
            let actor = l.acting_agent();
            let mut runner = ParallelRunner::new(
                envs.iter().map(|_| envs::make("3m").unwrap()).collect(),
                spec,
                seed,
                rng_for(seed, 1),
            );
            let eps = runner.run(&actor, RunMode::Test, 0).unwrap();
            let shape = EpisodeShape {
                n_agents: info.n_agents,
                n_actions: info.n_actions,
                obs_dim: info.obs_dim,
                state_dim: info.state_dim,
            };
            let refs: Vec<&Episode> = eps.iter().collect();
            let batch = EpisodeBatch::from_episodes(shape, &refs);
            let (b, t, n, a) = (batch.b, batch.t, info.n_agents, info.n_actions);
            let layout = InputLayout::LiveAndPadded;
            let bt = BatchTensors::new(&batch, &spec, None, layout, &device, &device);
            let (_, logits) = unroll_plain(&actor, bt.inputs_all(), b * n, t + 1, 1, false); // [(T+1)·B·n, A]
            let mut checked = 0;
            for e in 0..b {
                for step in 0..batch.lens[e] {
                    for i in 0..n {
                        let row = (step * b + e) * n + i;
                        let q = &logits[row * a..(row + 1) * a];
                        let av = &batch.avail[((e * (t + 1) + step) * n + i) * a..][..a];
                        let best = (0..a)
                            .filter(|&k| av[k])
                            .map(|k| q[k])
                            .fold(f32::MIN, f32::max);
                        let taken = batch.actions[(e * t + step) * n + i] as usize;
                        assert!(av[taken], "seed {seed}: unavailable action taken");
                        assert!(
                            q[taken] >= best - 1e-5,
                            "seed {seed} episode {e} step {step} agent {i}: took {taken} ({}), best {best}",
                            q[taken]
                        );
                        checked += 1;
                    }
                }
            }
            assert!(checked > 100, "{checked} decisions");
        }
    }

    /// `actor_head_gain`: the actor's output layer becomes orthogonal × gain with a zero bias
    /// (logits near 0: a near-uniform initial policy); everything else keeps the default init.
    #[test]
    fn the_actor_head_gain_reinitialises_only_the_output_layer() {
        let device = Device::flex();
        let c = PARITY_SHAPES;
        let base = bench_ppo_learner(&c, 16, CriticInput::GlobalState, (1, 1), &device);
        let mut cfg = base.cfg;
        cfg.actor_head_gain = 0.01;
        let spec = base.spec;
        let small = PpoLearner::new(cfg, spec, c.state_dim, 16, &mut rng_for(0, 0), &device);
        let vals = |l: &Linear| -> (Vec<f32>, Vec<f32>) {
            let w = l.weight.val().host_values();
            let b = l.bias.as_ref().unwrap().val().host_values();
            (w, b)
        };
        let (a, b) = (base.networks(), small.networks());
        assert_eq!(vals(&a.actor.fc1), vals(&b.actor.fc1));
        assert_eq!(vals(&a.critic.fc2), vals(&b.critic.fc2), "critic unchanged");
        let (w, bias) = vals(&b.actor.fc2); // [H, A]
        assert!(bias.iter().all(|&x| x == 0.0));
        let (h, n_act) = (16, c.n_actions);
        for i in 0..n_act {
            for j in 0..n_act {
                let d: f32 = (0..h).map(|k| w[k * n_act + i] * w[k * n_act + j]).sum();
                let want = if i == j { 1e-4 } else { 0.0 };
                assert!((d - want).abs() < 1e-7, "rows {i}, {j}: {d}");
            }
        }
    }

    /// Chunked BPTT: the chunks cover every filled step once, and because each chunk starts
    /// from the rollout's own hidden state, its first pass sees the rollout's policy and values
    /// (ρ = 1, the whole-episode pass's losses and entropy within float noise); updates with
    /// shuffled chunk minibatches are finite and do not depend on the thread count.
    #[test]
    fn chunks_start_from_the_rollouts_hidden_states() {
        let c = BenchConfig {
            batch: 4,
            steps: 7,
            ..PARITY_SHAPES
        };
        let batch = synthetic_rollout(&c, 2);
        let device = Device::flex();
        for critic in [CriticInput::GlobalState, CriticInput::Local] {
            let make = |chunk_length, threads, plan| {
                let c = BenchConfig { threads, ..c };
                let mut l = bench_ppo_learner(&c, 16, critic, plan, &device);
                l.cfg.chunk_length = chunk_length;
                l
            };
            let (rollout, _) = make(3, 1, (1, 1)).prepare_rollout(&batch);
            let chunks = rollout.chunks(3);
            assert_eq!(rollout.lengths, [7, 4, 7, 2]);
            assert_eq!(chunks.len(), 3 + 2 + 3 + 1);
            let mb = rollout.gather_chunks(&chunks, 3, &device.clone().autodiff());
            let filled: f32 = rollout.mask.iter().sum();
            assert_eq!(mb.mask_sum, filled, "every filled step once");

            let whole = make(0, 1, (1, 1)).train(&batch);
            let chunked = make(3, 1, (1, 1)).train(&batch);
            assert!(chunked.approx_kl.abs() < 1e-6, "{chunked:?}");
            assert_eq!(chunked.clip_fraction, 0.0);
            for (x, y) in [
                (whole.pg_loss, chunked.pg_loss),
                (whole.entropy, chunked.entropy),
                (whole.critic_loss, chunked.critic_loss),
            ] {
                assert!(
                    (x - y).abs() <= 1e-5 * x.abs().max(1.0),
                    "{whole:?} vs {chunked:?}"
                );
            }

            let (mut one, mut three) = (make(2, 1, (3, 2)), make(2, 3, (3, 2)));
            for update in 0..2 {
                let a = one.train(&batch);
                assert_eq!(a, three.train(&batch), "{critic:?} update {update}");
                assert!(a.pg_loss.is_finite() && a.critic_loss.is_finite() && a.grad_norm > 0.0);
            }
        }
    }

    /// MAPPO and IPPO: several updates (two minibatches, shuffled) give finite statistics,
    /// move both networks, lower the surrogate within a rollout (ρ moves away from 1), and do
    /// not depend on the thread count.
    #[test]
    fn updates_are_finite_move_both_networks_and_ignore_the_thread_count() {
        let c = BenchConfig {
            batch: 4,
            steps: 7,
            ..PARITY_SHAPES
        };
        let batch = synthetic_rollout(&c, 2);
        let device = Device::flex();
        for critic in [CriticInput::GlobalState, CriticInput::Local] {
            let make = |threads| {
                let c = BenchConfig { threads, ..c };
                bench_ppo_learner(&c, 16, critic, (3, 2), &device)
            };
            let (mut one, mut three) = (make(1), make(3));
            let before = flat(one.networks());
            for update in 0..3 {
                let a = one.train(&batch);
                assert_eq!(a, three.train(&batch), "{critic:?} update {update}");
                for v in [a.pg_loss, a.critic_loss, a.entropy, a.grad_norm] {
                    assert!(v.is_finite(), "{a:?}");
                }
                assert!(a.entropy > 0.0 && a.grad_norm > 0.0 && a.critic_grad_norm > 0.0);
                assert!(a.approx_kl >= -1e-6 && (0.0..=1.0).contains(&a.clip_fraction));
            }
            let after = flat(one.networks());
            let actor_len = one.networks().actor.num_params();
            let moved = |r: std::ops::Range<usize>| r.into_iter().any(|k| before[k] != after[k]);
            assert!(moved(0..actor_len), "actor unchanged");
            assert!(moved(actor_len..before.len()), "critic unchanged");
            assert_eq!(one.updates, 3);
            assert!(one.value_norm.debias > 0.0);
        }
    }

    /// The shuffles are a permutation of the episodes per epoch, and one minibatch keeps the
    /// collection order.
    #[test]
    fn minibatch_plans_partition_the_rollout() {
        let device = Device::flex();
        let l = bench_ppo_learner(&PARITY_SHAPES, 8, CriticInput::Local, (3, 2), &device);
        let plan = l.minibatch_plan(5);
        assert_eq!(plan.len(), 3);
        for epoch in &plan {
            assert_eq!(epoch.len(), 2);
            let mut all: Vec<usize> = epoch.concat();
            all.sort_unstable();
            assert_eq!(all, (0..5).collect::<Vec<_>>());
        }
        assert_ne!(plan[0], plan[1], "a fresh shuffle per epoch");
        let one = bench_ppo_learner(&PARITY_SHAPES, 8, CriticInput::Local, (2, 1), &device);
        assert_eq!(one.minibatch_plan(3), vec![vec![vec![0, 1, 2]]; 2]);
    }

    /// Masked actions have probability exactly 0 and the rest sum to 1.
    #[test]
    fn masked_log_probs_give_unavailable_actions_no_mass() {
        let device = Device::flex();
        let logits = Tensor::<2>::from_data(
            TensorData::new(vec![5.0f32, 1.0, 2.0, 50.0], [1, 4]),
            &device,
        );
        let unavail = Tensor::<2, Bool>::from_data(
            TensorData::new(vec![true, false, false, true], [1, 4]),
            &device,
        );
        let p = masked_log_probs(logits, unavail).exp().host_values();
        assert_eq!((p[0], p[3]), (0.0, 0.0));
        assert!((p[1] + p[2] - 1.0).abs() < 1e-6 && p[2] > p[1]);
    }

    #[test]
    fn huber_is_quadratic_then_linear() {
        let device = Device::flex();
        let e = Tensor::<1>::from_data(TensorData::new(vec![0.5f32, -3.0, 12.0], [3]), &device);
        let h = huber(e, 10.0).host_values();
        assert_eq!(h, vec![0.125, 4.5, 10.0 * (12.0 - 5.0)]);
    }
}
