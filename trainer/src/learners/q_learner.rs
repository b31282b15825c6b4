//! The Q-learning update for QMIX and VDN (pymarl2's `NQLearner`), one readable file.
//!
//! ```text
//! sample B episodes → agent unroll over T+1 steps (online, with grad; target, without)
//!   → Q_i(a_i) chosen → Q_tot = mixer(Q_i, s)
//!   → double-Q: a* = argmax_avail Q_online(s'), y from Q_target(s', a*) mixed by the target mixer
//!   → TD(λ) targets (time-limit endings bootstrap) → masked MSE
//!   → global grad-norm clip → Adam → hard target update every N episodes
//! ```
//!
//! The fast path (the default) keeps burn's autodiff out of the update's hot loops: the input
//! side (fc1, the GRU input gates, APS's intention encoder; [`InputSide`]) runs on plain
//! buffers over all `(T+1)·B·n` rows, the GRU is unrolled on plain buffers ([`gru_sequence`]),
//! and the head — fc2, the chosen Qs, the QMIX / VDN mixer, the targets and the TD loss
//! (`learners/head.rs`) — too; each has a hand-written backward whose row pieces run on both cores, and
//! the GRU's BPTT connects the head's `dL/dh` to the input side. APS's teacher, identity encoder
//! and aux losses run on plain buffers with their own backward ([`crate::aps::fused`]) on a
//! helper thread beside the head. Burn keeps the parameters, Adam and the gradient clip. QPLEX
//! keeps an autodiff head graph on the hidden states; the per-op autodiff unroll (with
//! [`ApsModules::step`]) stays for APS with `teacher_detach_hidden = false` (L_info then
//! reaches the GRU) and as the test reference.

use std::path::Path;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::agents::gru_sequence::{self, Recurrence};
use crate::agents::input_side::{AuxInputGrads, InputSide};
use crate::agents::{AgentInputSpec, RnnAgent};
use crate::aps::fused::{self, AuxBatch, AuxOutput, AuxWeights};
use crate::aps::{dead_agents, ApsConfig, ApsLossAccumulator, ApsLosses, ApsModules};
use crate::components::{Episode, EpisodeBatch, StateNorm};
use crate::helper_threads::{self, Helper};

use super::batch::{BatchTensors, InputLayout};
use super::head::{self, HeadBatch, HeadSettings, HeadUpdate, HeadWeights, PlainMixer};
use super::td_lambda::td_lambda_targets_time_major;
use crate::mixers::{mix, Dueling, Mixing, QMixer, QplexMixer, QplexShape};

use super::grad::clip_global_grad_norm;
use super::learner::{Learner, LearnerCounters, ParameterCounts};
use super::persist::{self, ModuleFileError};
use crate::host_values::HostValues;

/// A plain tensor copied onto `device` (e.g. into the autodiff graph as a constant).
fn to_device(x: Tensor<2>, device: &Device) -> Tensor<2> {
    Tensor::from_data(x.into_data(), device)
}

/// One-hot rows of per-agent action indices.
///
/// # Shapes
/// - `actions`: `[R, n]` (Int) → `[R, n·A]`
fn one_hot(actions: Tensor<2, burn::tensor::Int>, n_actions: usize, device: &Device) -> Tensor<2> {
    let [rows, n] = actions.dims();
    let idx = actions
        .into_data()
        .try_into_vec_as::<i64>()
        .expect("int tensor");
    let mut out = vec![0.0f32; rows * n * n_actions];
    for (k, &u) in idx.iter().enumerate() {
        if let Some(slot) = usize::try_from(u).ok().filter(|&u| u < n_actions) {
            out[k * n_actions + slot] = 1.0;
        }
    }
    Tensor::from_data(TensorData::new(out, [rows, n * n_actions]), device)
}

/// APS's teacher and aux losses of one update, ready for [`fused::run`] (on a helper thread
/// while the head runs).
struct AuxJob {
    cfg: ApsConfig,
    weights: AuxWeights,
    batch: AuxBatch,
}

impl AuxJob {
    /// Runs the head: the aux losses, their gradients at ō and l, and the APS modules'.
    fn run(cfg: ApsConfig, weights: AuxWeights, batch: AuxBatch, threads: usize) -> AuxOutput {
        fused::run(&cfg, &weights, batch, threads)
    }
}

/// The rows the APS aux head reads at each decision step `s < T`: the agents of the episodes
/// up to the last one filled at `s` (episodes come longest first, so the filled ones are a
/// prefix of the step's live rows; a group left in unfilled is masked by its flag).
fn filled_rows_per_step(bt: &BatchTensors, b: usize, n: usize) -> Vec<usize> {
    let t = bt.steps - 1;
    (0..t)
        .map(|s| {
            let mask = &bt.host.mask[s * b..(s + 1) * b];
            mask.iter().rposition(|&m| m != 0.0).map_or(0, |e| e + 1) * n
        })
        .collect()
}

/// What the online unroll of the fast path keeps for the backward: the recurrence's tape and
/// the input side's activations.
struct OnlineBackward {
    recurrence: Recurrence,
    input_side: InputSide,
}

/// The head of one update: on plain buffers (QMIX / VDN with the BPTT) or as a graph.
enum Head {
    Plain(Box<HeadUpdate>),
    Graph(Box<GraphHead>),
}

/// The autodiff head's loss and the values its statistics come from.
struct GraphHead {
    /// `mask · Q_tot` and `mask · (Q_tot − y)`, `[T·B]`, detached.
    q_taken: Tensor<1>,
    td_error: Tensor<1>,
    /// The masked MSE, `[1]`, in the graph.
    loss_td: Tensor<1>,
    target_sum: f32,
}

impl GraphHead {
    fn sums(&self) -> HeadSums {
        HeadSums {
            loss_td: self.loss_td.clone().detach().into_scalar::<f32>(),
            td_error_abs_sum: self.td_error.clone().abs().sum().into_scalar::<f32>(),
            q_taken_sum: self.q_taken.clone().sum().into_scalar::<f32>(),
            target_sum: self.target_sum,
        }
    }
}

/// The TD loss and the sums the update's statistics divide.
struct HeadSums {
    loss_td: f32,
    td_error_abs_sum: f32,
    q_taken_sum: f32,
    target_sum: f32,
}

impl HeadSums {
    fn of_plain(u: &HeadUpdate) -> Self {
        Self {
            loss_td: u.loss_td,
            td_error_abs_sum: u.td_error_abs_sum,
            q_taken_sum: u.q_taken_sum,
            target_sum: u.target_sum,
        }
    }
}

/// The aux head of one update: running on a helper thread, or to be run when asked for.
enum PendingAux {
    Running(helper_threads::Pending<AuxOutput>),
    Deferred(Box<(ApsConfig, AuxWeights, AuxBatch)>),
}

impl PendingAux {
    fn finish(self) -> AuxOutput {
        match self {
            PendingAux::Running(handle) => handle
                .join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic)),
            PendingAux::Deferred(job) => {
                let (cfg, weights, batch) = *job;
                AuxJob::run(cfg, weights, batch, 1)
            }
        }
    }
}

/// The trainable networks: the shared agent, (QMIX, APS) the mixer and (APS) the
/// training-only teacher and identity encoder.
#[derive(Module, Debug)]
pub struct QNetworks {
    /// Shared agent network (with APS's intention encoder for the APS algorithms).
    pub agent: RnnAgent,
    /// QMIX mixer; `None` (and no `qplex`) means VDN.
    pub mixer: Option<QMixer>,
    /// QPLEX's mixer (instead of `mixer`).
    pub qplex: Option<QplexMixer>,
    /// APS's teacher and identity encoder; `None` for QMIX / VDN.
    pub aps: Option<ApsModules>,
}

impl QNetworks {
    /// The mixer these networks hold.
    pub fn mixing(&self) -> Mixing<'_> {
        match (&self.qplex, &self.mixer) {
            (Some(m), _) => Mixing::Qplex(m),
            (None, Some(m)) => Mixing::Qmix(m),
            (None, None) => Mixing::Vdn,
        }
    }
}

/// Hyper-parameters of the update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LearnerConfig {
    /// Discount γ.
    pub gamma: f32,
    /// TD(λ).
    pub td_lambda: f32,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam ε.
    pub optim_eps: f64,
    /// Global gradient-norm clip.
    pub grad_norm_clip: f32,
    /// Double-Q targets.
    pub double_q: bool,
    /// Hard target update period in episodes.
    pub target_update_interval: u64,
}

/// What one update reports (pymarl metric names). APS adds its auxiliary losses here.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct UpdateStats {
    /// The optimised loss (sum of all terms).
    pub loss: f32,
    /// The TD term (masked MSE).
    pub loss_td: f32,
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
    /// Mean |TD error| over filled steps.
    pub td_error_abs: f32,
    /// Mean chosen Q_tot over filled steps, divided by n (pymarl's definition).
    pub q_taken_mean: f32,
    /// Mean target over filled steps, divided by n (pymarl's definition).
    pub target_mean: f32,
    /// APS `L_info` (0 when not computed).
    pub loss_info: f32,
    /// APS `L_contra` (0 when not computed).
    pub loss_contra: f32,
    /// MAPPO / IPPO: the clipped surrogate loss (0 for the Q-learners).
    pub pg_loss: f32,
    /// MAPPO / IPPO: the value loss before its weight.
    pub critic_loss: f32,
    /// MAPPO / IPPO: mean policy entropy over the filled steps.
    pub entropy: f32,
    /// MAPPO / IPPO: mean policy entropy over the filled steps with a choice (≥ 2 available
    /// actions: SMAC's dead agents, which have only no-op, left out).
    pub entropy_alive: f32,
    /// MAPPO / IPPO: mean KL(π_old ‖ π) estimate over the passes.
    pub approx_kl: f32,
    /// MAPPO / IPPO: fraction of decisions whose ratio left `1 ± ε`.
    pub clip_fraction: f32,
    /// MAPPO / IPPO: the critic's gradient norm before clipping (`grad_norm` is the actor's).
    pub critic_grad_norm: f32,
    /// MAPPO / IPPO: mean GAE advantage before standardisation.
    pub advantage_mean: f32,
}

/// The QMIX / VDN learner: online networks, target networks, Adam.
pub struct QLearner {
    /// Hyper-parameters.
    pub cfg: LearnerConfig,
    /// Input layout of the agent network.
    pub spec: AgentInputSpec,
    online: Option<QNetworks>,
    target: QNetworks,
    optim: ModuleOptimizer,
    plain: Device,
    ad: Device,
    /// Episode count at the last hard target update.
    pub last_target_update_episode: u64,
    /// Number of updates done.
    pub updates: u64,
    /// Mixer state standardisation (fitted once, then frozen; part of the checkpoint).
    pub state_norm: Option<StateNorm>,
    /// `Some(min_std)`: fit [`state_norm`](Self::state_norm) with that std floor on the
    /// stored episodes before the first update (`state_norm = true`); `None`: never.
    pub state_norm_fit: Option<f32>,
    /// Global state size (the mixer's input).
    pub state_dim: usize,
    /// APS hyper-parameters; `None` for QMIX / VDN.
    pub aps: Option<ApsConfig>,
    /// Unroll the GRU with the hand-written BPTT (the default; see the module doc). `false`
    /// records every step in burn's autodiff graph instead — same update, slower.
    pub bptt: bool,
    /// Threads of one update (`learner_threads`): with 2 or more, the target network's unroll
    /// runs beside the online pass and the online GRU's forward and BPTT split their rows.
    /// Every count gives the same bits (tested).
    pub threads: usize,
}

impl std::fmt::Debug for QLearner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("QLearner")
            .field("cfg", &self.cfg)
            .field("spec", &self.spec)
            .field("updates", &self.updates)
            .finish_non_exhaustive()
    }
}

impl QLearner {
    /// Builds the learner around freshly initialised networks (drawn from `rng`).
    #[allow(clippy::too_many_arguments)]
    pub fn new<R: Rng>(
        cfg: LearnerConfig,
        spec: AgentInputSpec,
        state_dim: usize,
        hidden_dim: usize,
        mixer: Option<(usize, usize)>,
        rng: &mut R,
        plain: &Device,
    ) -> Self {
        let ad = plain.clone().autodiff();
        let agent = RnnAgent::new(spec.dim(), hidden_dim, spec.n_actions, rng, &ad);
        let mixer = mixer.map(|(embed, hypernet)| {
            QMixer::new(spec.n_agents, state_dim, embed, hypernet, rng, &ad)
        });
        let online = QNetworks {
            agent,
            mixer,
            qplex: None,
            aps: None,
        };
        let target = online.valid();
        Self {
            cfg,
            spec,
            online: Some(online),
            target,
            optim: Self::adam(&cfg),
            plain: plain.clone(),
            ad,
            last_target_update_episode: 0,
            updates: 0,
            state_norm: None,
            state_norm_fit: None,
            state_dim,
            aps: None,
            bptt: true,
            threads: 1,
        }
    }

    /// Turns the learner into APS: the agent gets the intention encoder (its `l` joins the
    /// agent input) and the teacher / identity encoder are added, freshly initialised from
    /// `rng` (in that order), with a new optimizer over all parameters.
    pub fn with_aps<R: Rng>(mut self, aps: ApsConfig, rng: &mut R) -> Self {
        let spec = self.spec;
        let mut online = self.online.take().expect("online networks present");
        let hidden = online.agent.hidden_dim;
        online.agent = RnnAgent::with_intention(
            spec.dim(),
            spec.obs_dim,
            aps.embed_dim,
            hidden,
            spec.n_actions,
            rng,
            &self.ad,
        );
        online.aps = Some(ApsModules::new(&aps, spec.n_agents, hidden, rng, &self.ad));
        self.target = online.valid();
        self.online = Some(online);
        self.optim = Self::adam(&self.cfg);
        self.aps = Some(aps);
        self
    }

    /// Turns the learner into QPLEX: the mixer becomes QPLEX's duplex dueling mixer, freshly
    /// initialised from `rng`, with a new optimizer over all parameters.
    pub fn with_qplex<R: Rng>(mut self, shape: &QplexShape, rng: &mut R) -> Self {
        let mut online = self.online.take().expect("online networks present");
        online.mixer = None;
        online.qplex = Some(QplexMixer::new(shape, rng, &self.ad));
        self.target = online.valid();
        self.online = Some(online);
        self.optim = Self::adam(&self.cfg);
        self
    }

    fn adam(cfg: &LearnerConfig) -> ModuleOptimizer {
        AdamConfig::new().with_epsilon(cfg.optim_eps as f32).init()
    }

    /// A new optimizer with this learner's settings and no state (to load a record into).
    pub fn fresh_optimizer(&self) -> ModuleOptimizer {
        Self::adam(&self.cfg)
    }

    /// The online networks (autodiff device).
    pub fn online(&self) -> &QNetworks {
        self.online
            .as_ref()
            .expect("online networks are only absent inside `train`")
    }

    /// The target networks (plain device).
    pub fn target(&self) -> &QNetworks {
        &self.target
    }

    /// The optimizer.
    pub fn optimizer(&self) -> &ModuleOptimizer {
        &self.optim
    }

    /// A no-grad copy of the online agent for acting.
    pub fn acting_agent(&self) -> RnnAgent {
        self.online().agent.valid()
    }

    /// APS's teacher without autodiff (to record the intention matrix); `None` for QMIX / VDN.
    pub fn acting_teacher(&self) -> Option<crate::aps::Teacher> {
        self.online().aps.as_ref().map(|m| m.teacher.valid())
    }

    /// Replaces all learner state (used when loading a checkpoint).
    pub fn restore(&mut self, online: QNetworks, target: QNetworks, optim: ModuleOptimizer) {
        self.online = Some(online);
        self.target = target;
        self.optim = optim;
    }

    /// Unrolls `agent` over all T+1 steps with gradients: Q `[T+1, B, n, A]`, and with APS the
    /// teacher and auxiliary losses of every filled decision step.
    fn unroll_online(
        agent: &RnnAgent,
        aps: Option<(&ApsModules, &ApsConfig)>,
        bt: &BatchTensors,
        b: usize,
        n: usize,
        ad: &Device,
    ) -> (Tensor<4>, Option<ApsLosses>) {
        let t1 = bt.steps;
        let mut h = agent.init_hidden(b * n, ad); // [B·n, H]
        let mut hs = Vec::with_capacity(t1);
        // APS: the teacher's inputs of every decision step (the last observation is not one),
        // gathered so that the teacher and aux losses run once over all T·B rows.
        let teacher = aps.filter(|(_, cfg)| cfg.uses_teacher());
        let (mut obs_embeddings, mut intentions, mut obs_steps) = (vec![], vec![], vec![]);
        for step in 0..t1 {
            let x = bt.input_step(step); // [B·n, d_in]
            let (h_next, intention) = agent.step_hidden_with_intention(x.clone(), h);
            h = h_next; // [B·n, H]
            if let (Some(_), Some((obs_embedding, l))) = (teacher, intention) {
                if step + 1 < t1 {
                    obs_embeddings.push(obs_embedding); // [B·n, d_e]
                    intentions.push(l); // [B·n, d_e]
                    obs_steps.push(x.clone().narrow(1, 0, agent.obs_dim)); // [B·n, d_o]
                }
            }
            hs.push(h.clone());
        }
        let mut acc = ApsLossAccumulator::new();
        if let Some((modules, cfg)) = teacher.filter(|_| !intentions.is_empty()) {
            let t = intentions.len();
            let d_e = cfg.embed_dim;
            let rows = |v: Vec<Tensor<2>>, d: usize| Tensor::cat(v, 0).reshape([t * b, n, d]);
            let hidden = rows(hs[..t].to_vec(), agent.hidden_dim); // [T·B, n, H]
            let dead = cfg
                .teacher_mask_dead
                .then(|| dead_agents(rows(obs_steps, agent.obs_dim))); // [T·B, n]
            let out = modules.step(
                cfg,
                hidden,
                rows(obs_embeddings, d_e), // [T·B, n, d_e]
                rows(intentions, d_e),     // [T·B, n, d_e]
                bt.mask.clone(),           // [T·B], time-major like the rows
                dead,
            );
            acc.push(&out);
        }
        let h_all: Tensor<3> = Tensor::stack(hs, 0); // [T+1, B·n, H]
        let a = agent.fc2.weight.dims()[1];
        let q = agent.q_values(h_all).reshape([t1, b, n, a]); // [T+1, B, n, A]
        let losses = aps.map(|(_, cfg)| acc.finish(cfg, bt.mask_sum, n));
        (q, losses)
    }

    /// The online unroll of the fast path: the input side over all rows at once and the GRU,
    /// both on plain buffers ([`InputSide`], [`gru_sequence::forward`]), Q from the hidden
    /// states as a new leaf; with APS the values the teacher and its losses need ([`AuxJob`];
    /// the hidden states are detached, so no gradient reaches the GRU).
    /// [`Recurrence::backward_to_gates`] and [`InputSide::backward`] finish the gradient.
    #[allow(clippy::too_many_arguments)]
    fn unroll_online_bptt(
        agent: &RnnAgent,
        aps: Option<(&ApsModules, &ApsConfig)>,
        bt: &BatchTensors,
        b: usize,
        n: usize,
        threads: usize,
        ad: &Device,
    ) -> (OnlineBackward, Option<AuxJob>) {
        let (t1, rows, hd) = (bt.steps, b * n, agent.hidden_dim);
        let live = &bt.live;
        // The input side and the GRU's gates over the live rows only (L of them, packed); the
        // hidden states come out padded, [(T+1)·B·n, H].
        let (input_side, gi_live) = InputSide::forward(agent, bt.inputs_live.clone()); // [L, 3H]
        let intention = input_side.intention(); // [L, d_e] each
        let gi_live = gi_live.host_values();
        let recurrence = Recurrence::forward_plain(agent, &gi_live, live, threads, ad, None);

        let teacher = aps.filter(|(_, cfg)| cfg.uses_teacher() && t1 > 1);
        let job = match (teacher, intention) {
            (Some((modules, cfg)), Some((obs_embedding, l))) => {
                // The teacher and the aux losses read the filled decision steps only (the last
                // observation is not one): a prefix of each step's live rows, gathered into
                // `[F·n, d_e]` (F filled groups).
                let counts = filled_rows_per_step(bt, b, n);
                let d_e = obs_embedding.dims()[1];
                let of_live = |x: Tensor<2>| live.prefix_of_packed(&x.host_values(), d_e, &counts);
                let (obs_embedding, l) = (of_live(obs_embedding), of_live(l));
                let dead = cfg.teacher_mask_dead.then(|| {
                    let inputs_all = bt.inputs_all();
                    let d_in = inputs_all.dims()[1];
                    let inputs = inputs_all.host_values();
                    let dead: Vec<bool> = inputs
                        .chunks_exact(d_in)
                        .take((t1 - 1) * rows)
                        .map(|x| x[..agent.obs_dim].iter().all(|v| *v == 0.0))
                        .collect(); // [T·B·n]
                    live.prefix_of_padded(&dead, 1, &counts)
                }); // [F·n]
                let filled = (0..t1 - 1)
                    .flat_map(|s| &bt.host.mask[s * b..s * b + counts[s] / n])
                    .copied()
                    .collect(); // [F]
                let batch = AuxBatch {
                    hidden: live.prefix_of_padded(recurrence.tape_hidden(), hd, &counts),
                    obs_embedding,
                    intention: l,
                    filled,
                    dead,
                    filled_steps: bt.mask_sum,
                    n_agents: n,
                };
                Some(AuxJob {
                    cfg: *cfg,
                    weights: AuxWeights::of(modules),
                    batch,
                })
            }
            _ => None,
        };
        (
            OnlineBackward {
                recurrence,
                input_side,
            },
            job,
        )
    }

    /// Unrolls the target agent (no grad): fc1 and the GRU input gates over all steps at once,
    /// the recurrence on plain buffers.
    fn unroll_target(
        agent: &RnnAgent,
        bt: &BatchTensors,
        b: usize,
        n: usize,
        threads: usize,
    ) -> Tensor<4> {
        let t1 = bt.steps;
        let (y_live, _) = agent.fc1_of_input(bt.inputs_live.clone()); // [L, H]
        let gi_live = agent.rnn.ih.forward(relu(y_live)); // [L, 3H]
        let device = gi_live.device();
        let gi_live = gi_live.host_values();
        let h_all = gru_sequence::hidden_states_of(agent, &gi_live, &bt.live, threads, &device); // [(T+1)·B·n, H], 0 where not live
        let a = agent.fc2.weight.dims()[1];
        agent.q_values(h_all).reshape([t1, b, n, a]) // [T+1, B, n, A]
    }

    /// One gradient update on `batch`; `episode_num` drives the hard target updates.
    pub fn train(&mut self, batch: &EpisodeBatch, episode_num: u64) -> UpdateStats {
        let (b, t) = (batch.b, batch.t);
        let n = batch.shape.n_agents;
        let bptt = self.bptt && self.aps.as_ref().is_none_or(|c| c.teacher_detach_hidden);
        // The fast path reads the live rows only; the per-op unroll and the teacher's
        // dead-agent mask read every row.
        let layout = if !bptt || self.aps.as_ref().is_some_and(|c| c.teacher_mask_dead) {
            InputLayout::LiveAndPadded
        } else {
            InputLayout::Live
        };
        let bt = BatchTensors::new(
            batch,
            &self.spec,
            self.state_norm.as_ref(),
            layout,
            &self.plain,
            &self.ad,
        );
        let online = self.online.take().expect("online networks present");

        // Online pass with gradient on this thread; with `threads > 1` the target network's
        // unroll (plain tensors, independent of the online pass) on a second one. Same values
        // either way.
        let aps = online.aps.as_ref().zip(self.aps.as_ref());
        // The head on plain buffers needs the BPTT's plain hidden states and a QMIX / VDN mixer.
        let plain_head = bptt
            .then(|| {
                let online_head = HeadWeights::of(&online.agent.fc2, online.mixing(), n)?;
                let target_mixer = PlainMixer::of(self.target.mixing(), n)?;
                Some((online_head, target_mixer))
            })
            .flatten();
        let target_agent = &self.target.agent;
        let threads = self.threads.max(1);
        let online_pass = || {
            if bptt {
                let (fast, job) =
                    Self::unroll_online_bptt(&online.agent, aps, &bt, b, n, threads, &self.ad);
                let q = plain_head.is_none().then(|| {
                    let a = online.agent.fc2.weight.dims()[1];
                    let h = fast.recurrence.hidden(); // [(T+1)·B·n, H]
                    online.agent.q_values(h).reshape([t + 1, b, n, a]) // [T+1, B, n, A]
                });
                (q, None, Some((fast, job)))
            } else {
                let (q, l) = Self::unroll_online(&online.agent, aps, &bt, b, n, &self.ad);
                (Some(q), l, None)
            }
        };
        let target_pass = || Self::unroll_target(target_agent, &bt, b, n, 1); // [T+1, B, n, A]
        let ((q_all, aps_losses, fast), tq_all) = if threads > 1 {
            let (target, online) = helper_threads::join(Helper::Target, target_pass, online_pass);
            let target = target.unwrap_or_else(|panic| std::panic::resume_unwind(panic));
            (online, target)
        } else {
            (online_pass(), target_pass())
        };
        // APS's teacher and aux losses on plain buffers: on a helper thread with `threads > 1`
        // (it needs nothing the rest of the update computes), else when the BPTT asks for it.
        let (fast, aux) = match fast {
            Some((fast, job)) => {
                let aux = job.map(|job| {
                    let (cfg, weights, batch) = (job.cfg, job.weights, job.batch);
                    if threads > 1 {
                        // Its group pieces share the cores with the head's.
                        PendingAux::Running(helper_threads::spawn(Helper::Aux, move || {
                            AuxJob::run(cfg, weights, batch, threads)
                        }))
                    } else {
                        PendingAux::Deferred(Box::new((cfg, weights, batch)))
                    }
                });
                (Some(fast), aux)
            }
            None => (None, None),
        };

        let head = match (&plain_head, &fast) {
            (Some((online_head, target_mixer)), Some(fast)) => {
                let host = &bt.host;
                let target_q = tq_all.host_values(); // [(T+1)·B·n, A]
                let head_batch = HeadBatch {
                    hidden: fast.recurrence.tape_hidden(),
                    target_q: &target_q,
                    actions: &host.actions,
                    unavail: &host.unavail,
                    states: &host.states,
                    mask: &host.mask,
                    mask_sum: bt.mask_sum,
                    episodes: batch,
                };
                let settings = HeadSettings {
                    gamma: self.cfg.gamma,
                    td_lambda: self.cfg.td_lambda,
                    double_q: self.cfg.double_q,
                };
                Head::Plain(Box::new(head::update(
                    online_head,
                    target_mixer,
                    head_batch,
                    settings,
                    threads,
                )))
            }
            _ => {
                let q_all = q_all.expect("the online Qs of the autodiff head");
                Head::Graph(Box::new(
                    self.graph_head(&online, batch, &bt, q_all, tq_all),
                ))
            }
        };

        let scalar = |x: &Option<Tensor<1>>| {
            x.as_ref()
                .map_or(0.0, |v| v.clone().detach().into_scalar::<f32>())
        };
        let (mut loss_info, mut loss_contra) = aps_losses
            .as_ref()
            .map_or((0.0, 0.0), |l| (scalar(&l.info), scalar(&l.contra)));
        // L = L_TD + λ_i L_info + λ_c L_contra (exactly L_TD when both λ are 0).
        let aux_loss = aps_losses.as_ref().and_then(|l| l.weighted.clone()); // [1]
        let mut aux_value = scalar(&aux_loss);
        let (mut grads, sums) = match (fast, head) {
            (
                Some(OnlineBackward {
                    recurrence,
                    input_side,
                }),
                head,
            ) => {
                let hh = &online.agent.rnn.hh;
                let (mut grads, d_gates, sums) = match head {
                    Head::Plain(update) => {
                        let mut grads = GradientsParams::new();
                        let d_gates =
                            recurrence.backward_from_hidden(&update.d_hidden, hh, &mut grads);
                        let sums = HeadSums::of_plain(&update);
                        update
                            .grads
                            .register(&online.agent.fc2, online.mixing(), &mut grads);
                        (grads, d_gates, sums)
                    }
                    Head::Graph(graph) => {
                        let (grads, d_gates) =
                            recurrence.backward_to_gates(&graph.loss_td, &online, hh);
                        (grads, d_gates, graph.sums())
                    }
                };
                let aux_out = aux.map(PendingAux::finish);
                // The input side ran on the live rows: its gradients packed the same way.
                let d_e = online
                    .aps
                    .as_ref()
                    .zip(self.aps.as_ref())
                    .map_or(0, |(_, c)| c.embed_dim);
                let aux_live = aux_out.as_ref().map(|out| {
                    let counts = filled_rows_per_step(&bt, b, n);
                    (
                        bt.live.packed_of_prefix(&out.d_obs_embedding, d_e, &counts),
                        bt.live.packed_of_prefix(&out.d_intention, d_e, &counts),
                    )
                });
                let aux_grads = aux_live.as_ref().map(|(o, l)| AuxInputGrads {
                    d_obs_embedding: o,
                    d_intention: l,
                });
                input_side
                    .backward(d_gates, aux_grads, threads)
                    .register(&online.agent, &mut grads);
                if let (Some(out), Some(modules)) = (&aux_out, online.aps.as_ref()) {
                    out.register_grads(modules, &mut grads, &self.plain);
                    loss_info = out.info.unwrap_or(0.0);
                    loss_contra = out.contra.unwrap_or(0.0);
                    aux_value = out.weighted;
                }
                (grads, sums)
            }
            (None, Head::Graph(graph)) => {
                let total = match aux_loss {
                    Some(aux) => graph.loss_td.clone() + aux,
                    None => graph.loss_td.clone(),
                };
                let grads = GradientsParams::from_grads(total.backward(), &online);
                (grads, graph.sums())
            }
            (None, Head::Plain(_)) => unreachable!("the plain head runs only with the BPTT"),
        };
        let grad_norm = clip_global_grad_norm(&online, &mut grads, self.cfg.grad_norm_clip);
        let online = self.optim.step(self.cfg.lr, online, grads);

        let scale = 1.0 / (bt.mask_sum * n as f32);
        let stats = UpdateStats {
            loss: sums.loss_td + aux_value,
            loss_td: sums.loss_td,
            grad_norm,
            td_error_abs: sums.td_error_abs_sum / bt.mask_sum,
            q_taken_mean: sums.q_taken_sum * scale,
            target_mean: sums.target_sum * scale,
            loss_info,
            loss_contra,
            ..UpdateStats::default()
        };

        self.updates += 1;
        if self.cfg.target_update_interval > 0
            && episode_num.saturating_sub(self.last_target_update_episode)
                >= self.cfg.target_update_interval
        {
            self.target = online.valid();
            self.last_target_update_episode = episode_num;
        }
        self.online = Some(online);
        stats
    }

    /// The head as one autodiff graph (QPLEX, and the per-op autodiff unroll): Q_tot of the
    /// chosen Qs `q_all` `[T+1, B, n, A]`, the targets from the target Qs `tq_all` (no
    /// gradient), the masked TD loss.
    fn graph_head(
        &self,
        online: &QNetworks,
        batch: &EpisodeBatch,
        bt: &BatchTensors,
        q_all: Tensor<4>,
        tq_all: Tensor<4>,
    ) -> GraphHead {
        let (b, t) = (batch.b, batch.t);
        let (n, sd) = (batch.shape.n_agents, batch.shape.state_dim);
        let chosen = q_all
            .clone()
            .narrow(0, 0, t)
            .gather(3, bt.actions.clone())
            .reshape([t * b, n]); // [T·B, n]
        let states_now = bt.states.clone().narrow(0, 0, t).reshape([t * b, sd]); // [T·B, S]
        let a = q_all.dims()[3];
        let dueling_now = || {
            // QPLEX: max_a Q_i over the available actions (no gradient) and the taken actions.
            let q_det = q_all.clone().detach().without_autodiff().narrow(0, 0, t); // [T, B, n, A]
            let unavail_now = bt.unavail.clone().narrow(0, 0, t); // [T, B, n, A]
            let greedy = q_det.clone().mask_fill(unavail_now, -1e7).argmax(3); // [T, B, n, 1]
            let max_q = q_det.gather(3, greedy); // [T, B, n, 1]
            Dueling {
                max_q: to_device(max_q.reshape([t * b, n]), &self.ad), // [T·B, n]
                actions_onehot: to_device(
                    one_hot(bt.actions.clone().reshape([t * b, n]), a, &self.plain),
                    &self.ad,
                ), // [T·B, n·A]
            }
        };
        let q_tot = mix(online.mixing(), chosen, states_now, dueling_now); // [T·B]

        // Targets, without gradient.
        let unavail_next = bt.unavail.clone().narrow(0, 1, t); // [T, B, n, A]
        let tq_next = tq_all.narrow(0, 1, t); // [T, B, n, A]
        let tq_masked = tq_next.clone().mask_fill(unavail_next.clone(), -1e7); // [T, B, n, A]
        let target_greedy = || tq_masked.clone().argmax(3); // [T, B, n, 1]
        let online_greedy = self.cfg.double_q.then(|| {
            let q_det = q_all.detach().without_autodiff().narrow(0, 1, t); // [T, B, n, A]
            q_det.mask_fill(unavail_next, -1e7).argmax(3) // [T, B, n, 1]
        });
        let tq_best = match &online_greedy {
            Some(best) => tq_next.clone().gather(3, best.clone()), // [T, B, n, 1]
            None => tq_masked.clone().max_dim(3),                  // [T, B, n, 1]
        };
        let states_next = bt.states.clone().narrow(0, 1, t).reshape([t * b, sd]); // [T·B, S]
        let dueling_next = || {
            // QPLEX: the target's max over the available actions, at the action taken in s'.
            let taken = online_greedy.unwrap_or_else(target_greedy); // [T, B, n, 1]
            Dueling {
                max_q: tq_next.gather(3, target_greedy()).reshape([t * b, n]), // [T·B, n]
                actions_onehot: one_hot(taken.reshape([t * b, n]), a, &self.plain), // [T·B, n·A]
            }
        };
        let next_tot = mix(
            self.target.mixing(),
            tq_best.reshape([t * b, n]),
            states_next,
            dueling_next,
        ); // [T·B]
        let next_tot = next_tot.host_values(); // [T, B]
        let targets_tm =
            td_lambda_targets_time_major(batch, &next_tot, self.cfg.gamma, self.cfg.td_lambda); // [T, B]
        let target_sum: f32 = targets_tm
            .iter()
            .zip(&bt.host.mask)
            .map(|(y, m)| y * m)
            .sum();
        let targets = Tensor::<1>::from_data(TensorData::new(targets_tm, [t * b]), &self.plain);

        // Masked MSE.
        let td_error = (q_tot.clone() - targets) * bt.mask.clone(); // [T·B]
        let loss_td = td_error.clone().square().sum() / bt.mask_sum; // [1]
        GraphHead {
            q_taken: q_tot.detach() * bt.mask.clone(),
            td_error: td_error.detach(),
            loss_td,
            target_sum,
        }
    }
}

impl Learner for QLearner {
    fn acting_agent(&self) -> RnnAgent {
        QLearner::acting_agent(self)
    }

    fn prepare(&mut self, episodes: &[Episode]) -> Option<String> {
        let min_std = self.state_norm_fit?;
        if self.state_norm.is_some() {
            return None;
        }
        self.state_norm = Some(StateNorm::fit(episodes, self.state_dim, min_std));
        Some(format!("state_norm fitted on {} episodes", episodes.len()))
    }

    fn train(&mut self, batch: &EpisodeBatch, episode_num: u64) -> UpdateStats {
        QLearner::train(self, batch, episode_num)
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    fn counters(&self) -> LearnerCounters {
        LearnerCounters {
            updates: self.updates,
            last_target_update_episode: self.last_target_update_episode,
            state_norm: self.state_norm.clone(),
            value_norm: None,
        }
    }

    fn save(&self, dir: &Path) -> Result<(), ModuleFileError> {
        persist::save_q_learner(self, dir)
    }

    fn load(&mut self, dir: &Path, counters: &LearnerCounters) -> Result<(), ModuleFileError> {
        persist::load_q_learner(dir, self)?;
        self.updates = counters.updates;
        self.last_target_update_episode = counters.last_target_update_episode;
        self.state_norm = counters.state_norm.clone();
        Ok(())
    }

    fn acting_teacher(&self) -> Option<crate::aps::Teacher> {
        QLearner::acting_teacher(self)
    }

    fn parameter_counts(&self) -> ParameterCounts {
        let online = self.online();
        ParameterCounts {
            online: online.num_params(),
            agent: online.agent.num_params(),
            target: self.target().num_params(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::{ModuleVisitor, Param};
    /// A 3-episode batch of `steps` steps at the parity shapes whose episode 0 ends after
    /// `ends_after` steps (the rest is padding).
    fn small_batch_with_padding(
        steps: usize,
        ends_after: usize,
        seed: u64,
    ) -> (crate::test_support::BenchConfig, EpisodeBatch) {
        use crate::test_support::{synthetic_batch, BenchConfig, PARITY_SHAPES};
        let c = BenchConfig {
            batch: 3,
            steps,
            ..PARITY_SHAPES
        };
        let mut batch = synthetic_batch(&c, seed);
        for t in ends_after..c.steps {
            batch.filled[t] = false;
        }
        (c, batch)
    }

    /// QPLEX on a batch with a padded episode: finite TD losses that fall on a fixed target,
    /// the mixer's parameters move (QMIX's mixer is gone), and 1 and 3 threads give the same bits.
    #[test]
    fn qplex_updates_train_its_mixer_whatever_the_thread_count() {
        use crate::components::rng_state::rng_for;
        use crate::test_support::{bench_learner, qplex_shape};
        let (c, batch) = small_batch_with_padding(6, 4, 5);
        let device = Device::flex();
        let make = |threads| {
            let mut l = bench_learner(&c, (16, 8, 16), &device)
                .with_qplex(&qplex_shape(&c, 16, 2, 8), &mut rng_for(4, 2));
            l.threads = threads;
            l
        };
        let (mut one, mut three) = (make(1), make(3));
        assert!(one.online().mixer.is_none() && one.target().qplex.is_some());
        let before = flat_params(one.online().qplex.as_ref().unwrap());
        let mut losses = vec![];
        for update in 0..5 {
            let a = one.train(&batch, update);
            assert_eq!(a, three.train(&batch, update), "update {update}");
            assert!(a.loss_td.is_finite() && a.grad_norm > 0.0, "{a:?}");
            losses.push(a.loss_td);
        }
        assert!(losses[4] < losses[0], "{losses:?}");
        let after = flat_params(one.online().qplex.as_ref().unwrap());
        assert!(before.iter().zip(&after).any(|(x, y)| x != y));
    }

    /// APS with a small embedding and dead-agent masking (every code path of the teacher).
    fn small_aps_config() -> ApsConfig {
        ApsConfig {
            embed_dim: 8,
            teacher_mask_dead: true,
            ..ApsConfig::for_variant(crate::aps::ApsVariant::Aps)
        }
    }

    /// The teacher and aux losses run once over all T·B rows; that must equal running them
    /// step by step and adding the per-step sums (padding included).
    #[test]
    fn aps_losses_over_all_steps_at_once_equal_the_per_step_sums() {
        use crate::components::rng_state::rng_for;
        use crate::test_support::bench_learner;
        let (c, batch) = small_batch_with_padding(5, 3, 3);
        let device = Device::flex();
        let cfg = small_aps_config();
        let learner = bench_learner(&c, (16, 8, 16), &device).with_aps(cfg, &mut rng_for(4, 1));
        let layout = InputLayout::LiveAndPadded;
        let bt = BatchTensors::new(
            &batch,
            &learner.spec,
            None,
            layout,
            &learner.plain,
            &learner.ad,
        );
        let online = learner.online();
        let modules = online.aps.as_ref().unwrap();
        let (b, n) = (c.batch, c.n_agents);
        let (_, losses) =
            QLearner::unroll_online(&online.agent, Some((modules, &cfg)), &bt, b, n, &learner.ad);
        let losses = losses.unwrap();

        let agent = &online.agent;
        let mut h = agent.init_hidden(b * n, &learner.ad);
        let mut acc = ApsLossAccumulator::new();
        for step in 0..c.steps {
            let x = bt.input_step(step);
            let (h_next, intention) = agent.step_hidden_with_intention(x.clone(), h);
            h = h_next;
            let (obs_embedding, l) = intention.unwrap();
            let obs = x
                .clone()
                .narrow(1, 0, agent.obs_dim)
                .reshape([b, n, agent.obs_dim]);
            acc.push(&modules.step(
                &cfg,
                h.clone().reshape([b, n, agent.hidden_dim]),
                obs_embedding.reshape([b, n, 8]),
                l.reshape([b, n, 8]),
                bt.mask.clone().narrow(0, step * b, b),
                Some(dead_agents(obs)),
            ));
        }
        let per_step = acc.finish(&cfg, bt.mask_sum, n);
        let value = |t: &Option<Tensor<1>>| t.clone().unwrap().into_scalar::<f32>();
        for (all, each) in [
            (value(&losses.info), value(&per_step.info)),
            (value(&losses.contra), value(&per_step.contra)),
        ] {
            assert!(
                all > 0.0 && (all - each).abs() <= 1e-6 * each.abs(),
                "{all} vs {each}"
            );
        }
    }

    /// Every parameter value of `m`, in visiting order.
    fn flat_params<M: Module>(m: &M) -> Vec<f32> {
        struct Flat(Vec<f32>);
        impl ModuleVisitor for Flat {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let v = param.val().host_values();
                self.0.extend(v);
            }
        }
        let mut flat = Flat(vec![]);
        m.visit(&mut flat);
        flat.0
    }

    /// The fast path (hand-written BPTT) and the per-op autodiff unroll give the same updates:
    /// three consecutive updates of QMIX and of APS (with dead-agent masking), on a batch with a
    /// padded episode and on one sorted longest first, whose padding the fast path skips.
    #[test]
    fn bptt_update_equals_the_autodiff_unroll() {
        use crate::agents::StepRows;
        use crate::components::rng_state::rng_for;
        use crate::test_support::{bench_learner, synthetic_batch_of_lengths};
        let (c, padded) = small_batch_with_padding(6, 4, 5);
        let sorted = synthetic_batch_of_lengths(&c, 6, &[6, 5, 2]);
        let live = StepRows::of_episodes(&sorted.lens, c.n_agents, c.steps + 1);
        assert!(live.total_live() < (c.steps + 1) * c.batch * c.n_agents);
        let device = Device::flex();
        let aps = small_aps_config();
        // QMIX, APS, VDN and QMIX without double-Q targets, on either batch.
        for ((with_aps, vdn, double_q), batch) in [
            (false, false, true),
            (true, false, true),
            (false, true, true),
            (false, false, false),
        ]
        .into_iter()
        .flat_map(|case| [(case, &padded), (case, &sorted)])
        {
            let make = |bptt: bool| {
                let mut l = bench_learner(&c, (16, 8, 16), &device);
                if with_aps {
                    l = l.with_aps(aps, &mut rng_for(4, 1));
                }
                if vdn {
                    l.online.as_mut().expect("online networks").mixer = None;
                    l.target.mixer = None;
                }
                l.cfg.double_q = double_q;
                l.bptt = bptt;
                l
            };
            let (mut fast, mut reference) = (make(true), make(false));
            assert_eq!(flat_params(fast.online()), flat_params(reference.online()));
            for update in 0..3 {
                let a = fast.train(batch, update);
                let b = reference.train(batch, update);
                let close = |x: f32, y: f32| (x - y).abs() <= 1e-5 * y.abs().max(1e-3);
                for (name, x, y) in [
                    ("loss", a.loss, b.loss),
                    ("grad_norm", a.grad_norm, b.grad_norm),
                    ("q_taken_mean", a.q_taken_mean, b.q_taken_mean),
                    ("target_mean", a.target_mean, b.target_mean),
                    ("td_error_abs", a.td_error_abs, b.td_error_abs),
                    ("loss_info", a.loss_info, b.loss_info),
                    ("loss_contra", a.loss_contra, b.loss_contra),
                ] {
                    assert!(
                        close(x, y),
                        "aps {with_aps} update {update} {name}: {x} vs {y}"
                    );
                }
                assert!(a.grad_norm > 0.0);
                if with_aps {
                    assert!(a.loss_info > 0.0 && a.loss_contra > 0.0);
                }
            }
            let (pa, pb) = (flat_params(fast.online()), flat_params(reference.online()));
            let worst = pa
                .iter()
                .zip(&pb)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "aps {with_aps}: params differ by {worst}");
            let moved = pa
                .iter()
                .zip(flat_params(make(true).online()))
                .any(|(x, y)| *x != y);
            assert!(moved, "the updates changed nothing");
        }
    }
}

#[cfg(test)]
mod thread_tests {
    use super::*;
    use crate::test_support::{
        bench_learner, synthetic_batch, synthetic_batch_of_lengths, BenchConfig,
    };

    /// One update's statistics and parameters do not depend on `threads`, at the trainer's
    /// GRU size (rows split into 16-row tiles), with and without padding to skip.
    #[test]
    fn updates_do_not_depend_on_the_thread_count() {
        let c = BenchConfig {
            batch: 32,
            steps: 6,
            n_agents: 3,
            obs_dim: 10,
            n_actions: 5,
            state_dim: 12,
            ..BenchConfig::default()
        };
        let full = synthetic_batch(&c, 3);
        // Longest first, from 6 steps down to 1: the live rows end inside the threads' parts.
        let lens: Vec<usize> = (0..c.batch).map(|e| 6 - 6 * e / c.batch).collect();
        let sorted = synthetic_batch_of_lengths(&c, 3, &lens);
        let device = Device::flex();
        for ((nets, aps), batch) in [
            ((64, 32, 64), false),
            ((64, 8, 16), false),
            ((64, 8, 16), true),
        ]
        .into_iter()
        .flat_map(|case| [(case, &full), (case, &sorted)])
        {
            let run = |threads: usize| {
                let mut l = bench_learner(&c, nets, &device);
                if aps {
                    let cfg = ApsConfig {
                        embed_dim: 8,
                        ..ApsConfig::default()
                    };
                    l = l.with_aps(cfg, &mut crate::components::rng_state::rng_for(5, 1));
                }
                l.threads = threads;
                (0..3).map(|u| l.train(batch, u)).collect::<Vec<_>>()
            };
            assert_eq!(run(1), run(3), "nets {nets:?}, aps {aps}");
        }
    }
}
