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
//! The recurrence runs outside burn's autodiff graph ([`gru_sequence`]): the input side (fc1,
//! the GRU input gates, APS's intention encoder) is one graph over all `(T+1)·B·n` rows, the
//! GRU is unrolled on plain buffers, the head (fc2, mixer, TD loss) is a second graph on the
//! hidden states as a leaf, and the GRU's hand-written BPTT connects the two backward passes.
//! Same update, ≈ 2× faster; the per-op autodiff unroll stays for APS with
//! `teacher_detach_hidden = false` (L_info then reaches the GRU) and as the test reference.

use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::relu;
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::agents::{gru_sequence, AgentInputSpec, RnnAgent};
use crate::aps::{dead_agents, ApsConfig, ApsLossAccumulator, ApsLosses, ApsModules};
use crate::components::EpisodeBatch;
use crate::mixers::{mix, QMixer};

/// The trainable networks: the shared agent, (QMIX, APS) the mixer and (APS) the
/// training-only teacher and identity encoder.
#[derive(Module, Debug)]
pub struct QNetworks {
    /// Shared agent network (with APS's intention encoder for the APS algorithms).
    pub agent: RnnAgent,
    /// QMIX mixer; `None` means VDN.
    pub mixer: Option<QMixer>,
    /// APS's teacher and identity encoder; `None` for QMIX / VDN.
    pub aps: Option<ApsModules>,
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
}

/// TD(λ) targets for a batch-major `[B, T]` batch.
///
/// `next_q[b, t]` is the target network's value of the state after step t. With `G_L = Q_L` at
/// an episode's last observation,
/// `G_t = r_t + γ (1 − term_t) ((1 − λ) Q_{t+1} + λ G_{t+1})`: a time-limit ending (not
/// terminated) bootstraps from the final state, a terminal ending does not. Padded steps get 0.
pub fn td_lambda_targets(
    batch: &EpisodeBatch,
    next_q: &[f32],
    gamma: f32,
    lambda: f32,
) -> Vec<f32> {
    let (b, t) = (batch.b, batch.t);
    assert_eq!(next_q.len(), b * t, "next_q must be [B, T]");
    let mut out = vec![0.0; b * t];
    for e in 0..b {
        let len = batch.lens[e];
        let at = |s: usize| e * t + s;
        let mut g_next = if len > 0 { next_q[at(len - 1)] } else { 0.0 };
        for s in (0..len).rev() {
            let q_next = next_q[at(s)];
            let not_done = if batch.terminated[at(s)] { 0.0 } else { 1.0 };
            let g = batch.reward[at(s)]
                + gamma * not_done * ((1.0 - lambda) * q_next + lambda * g_next);
            out[at(s)] = g;
            g_next = g;
        }
    }
    out
}

/// Per-feature standardisation of the global state fed to the mixers, `(s − mean) · scale`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateNorm {
    /// Per-feature mean.
    pub mean: Vec<f32>,
    /// Per-feature 1 / std (1 where the feature is constant).
    pub scale: Vec<f32>,
}

impl StateNorm {
    /// Fits mean and std over every state of `episodes`; a feature's scale is
    /// `1 / max(std, min_std)` (1 for a constant feature).
    pub fn fit(episodes: &[crate::components::Episode], state_dim: usize, min_std: f32) -> Self {
        let mut sum = vec![0.0f64; state_dim];
        let mut sq = vec![0.0f64; state_dim];
        let mut count = 0.0f64;
        for e in episodes {
            for s in e.state.chunks_exact(state_dim) {
                for (k, &v) in s.iter().enumerate() {
                    sum[k] += f64::from(v);
                    sq[k] += f64::from(v) * f64::from(v);
                }
                count += 1.0;
            }
        }
        let count = count.max(1.0);
        let mean: Vec<f32> = sum.iter().map(|s| (s / count) as f32).collect();
        let scale = sq
            .iter()
            .zip(&sum)
            .map(|(q, s)| {
                let var = (q / count - (s / count).powi(2)).max(0.0);
                if var > 1e-8 {
                    (1.0 / var.sqrt().max(f64::from(min_std))) as f32
                } else {
                    1.0
                }
            })
            .collect();
        Self { mean, scale }
    }

    fn apply(&self, s: &mut [f32]) {
        for ((v, m), c) in s.iter_mut().zip(&self.mean).zip(&self.scale) {
            *v = (*v - m) * c;
        }
    }
}

/// A sampled batch as time-major tensors.
struct BatchTensors {
    /// `[(T+1)·B·n, d_in]` plain.
    inputs_all: Tensor<2>,
    /// The same on the autodiff device (a constant).
    inputs_all_ad: Tensor<2>,
    /// T + 1.
    steps: usize,
    /// `[T, B, n, 1]`
    actions: Tensor<4, Int>,
    /// `[T+1, B, n, A]` true where unavailable.
    unavail: Tensor<4, Bool>,
    /// `[T+1, B, S]`
    states: Tensor<3>,
    /// `[T·B]` time-major filled mask.
    mask: Tensor<1>,
    mask_sum: f32,
}

impl BatchTensors {
    /// The inputs of one step, `[B·n, d_in]` on the autodiff device (a constant slice).
    fn input_step(&self, step: usize) -> Tensor<2> {
        let rows = self.inputs_all_ad.dims()[0] / self.steps;
        self.inputs_all_ad.clone().narrow(0, step * rows, rows)
    }

    fn new(
        batch: &EpisodeBatch,
        spec: &AgentInputSpec,
        norm: Option<&StateNorm>,
        plain: &Device,
        ad: &Device,
    ) -> Self {
        let (b, t) = (batch.b, batch.t);
        let s = batch.shape;
        let (n, o, a, sd) = (s.n_agents, s.obs_dim, s.n_actions, s.state_dim);
        let d = spec.dim();
        let rows = b * n;
        // [T+1, B, n, d_in]
        let mut inputs = vec![0.0f32; (t + 1) * rows * d];
        for step in 0..=t {
            for e in 0..b {
                for i in 0..n {
                    let obs_at = ((e * (t + 1) + step) * n + i) * o;
                    let last =
                        (step > 0).then(|| batch.actions[(e * t + step - 1) * n + i] as usize);
                    let out_at = ((step * b + e) * n + i) * d;
                    spec.write(
                        &batch.obs[obs_at..obs_at + o],
                        last,
                        i,
                        &mut inputs[out_at..out_at + d],
                    );
                }
            }
        }
        let inputs_all_ad =
            Tensor::from_data(TensorData::new(inputs.clone(), [(t + 1) * rows, d]), ad);
        let inputs_all = Tensor::from_data(TensorData::new(inputs, [(t + 1) * rows, d]), plain);
        let mut actions = vec![0i64; t * b * n]; // [T, B, n]
        let mut mask = vec![0.0f32; t * b]; // [T, B]
        for step in 0..t {
            for e in 0..b {
                mask[step * b + e] = batch.filled[e * t + step] as u8 as f32;
                for i in 0..n {
                    actions[(step * b + e) * n + i] = batch.actions[(e * t + step) * n + i] as i64;
                }
            }
        }
        let mut unavail = vec![false; (t + 1) * b * n * a]; // [T+1, B, n, A]
        let mut states = vec![0.0f32; (t + 1) * b * sd]; // [T+1, B, S]
        for step in 0..=t {
            for e in 0..b {
                let src = (e * (t + 1) + step) * n * a;
                let dst = (step * b + e) * n * a;
                for k in 0..n * a {
                    unavail[dst + k] = !batch.avail[src + k];
                }
                let src = (e * (t + 1) + step) * sd;
                let dst = (step * b + e) * sd;
                states[dst..dst + sd].copy_from_slice(&batch.state[src..src + sd]);
                if let Some(norm) = norm {
                    norm.apply(&mut states[dst..dst + sd]);
                }
            }
        }
        let mask_sum = mask.iter().sum::<f32>().max(1.0);
        Self {
            inputs_all,
            inputs_all_ad,
            steps: t + 1,
            actions: Tensor::from_data(TensorData::new(actions, [t, b, n, 1]), plain),
            unavail: Tensor::from_data(TensorData::new(unavail, [t + 1, b, n, a]), plain),
            states: Tensor::from_data(TensorData::new(states, [t + 1, b, sd]), plain),
            mask: Tensor::from_data(TensorData::new(mask, [t * b]), plain),
            mask_sum,
        }
    }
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
    /// APS hyper-parameters; `None` for QMIX / VDN.
    pub aps: Option<ApsConfig>,
    /// Unroll the GRU with the hand-written BPTT (the default; see the module doc). `false`
    /// records every step in burn's autodiff graph instead — same update, slower.
    pub bptt: bool,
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
            aps: None,
            bptt: true,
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

    /// The online unroll of the fast path: the input graph over all rows at once, the GRU on
    /// plain buffers ([`gru_sequence::forward`]), Q from the hidden states as a new leaf; with
    /// APS the teacher (on detached h, so no gradient reaches the GRU) and its losses.
    /// [`Recurrence::backward`] finishes the gradient.
    fn unroll_online_bptt(
        agent: &RnnAgent,
        aps: Option<(&ApsModules, &ApsConfig)>,
        bt: &BatchTensors,
        b: usize,
        n: usize,
        ad: &Device,
    ) -> (Tensor<4>, Option<ApsLosses>, Recurrence) {
        let (t1, rows, hd) = (bt.steps, b * n, agent.hidden_dim);
        let (x_all, intention) = agent.encode_input(bt.inputs_all_ad.clone()); // [(T+1)·B·n, d_in (+ d_e)]
        let gi_all = agent.rnn.ih.forward(relu(agent.fc1.forward(x_all))); // [(T+1)·B·n, 3H]
        let (w_hh, b_hh) = hidden_weights(agent); // [H, 3H], [3H]
        let gi = gi_all
            .clone()
            .detach()
            .without_autodiff()
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 tensor");
        let tape = gru_sequence::forward(&gi, &w_hh, &b_hh, rows, t1, true);
        let h_leaf = Tensor::<2>::from_data(
            TensorData::new(tape.outputs().to_vec(), [t1 * rows, hd]),
            ad,
        )
        .require_grad(); // [(T+1)·B·n, H]

        let teacher = aps.filter(|(_, cfg)| cfg.uses_teacher() && t1 > 1);
        let mut acc = ApsLossAccumulator::new();
        if let (Some((modules, cfg)), Some((obs_embedding, l))) = (teacher, intention) {
            // The teacher reads the decision steps 0..T (the last observation is not one).
            let t = t1 - 1;
            let d_e = cfg.embed_dim;
            let first_t = |x: Tensor<2>, d: usize| x.narrow(0, 0, t * rows).reshape([t * b, n, d]);
            let hidden = h_leaf.clone().detach(); // [T+1·B·n, H]
            let dead = cfg.teacher_mask_dead.then(|| {
                let obs = bt.inputs_all_ad.clone().narrow(1, 0, agent.obs_dim);
                dead_agents(first_t(obs, agent.obs_dim))
            }); // [T·B, n]
            let out = modules.step(
                cfg,
                first_t(hidden, hd),         // [T·B, n, H]
                first_t(obs_embedding, d_e), // [T·B, n, d_e]
                first_t(l, d_e),             // [T·B, n, d_e]
                bt.mask.clone(),             // [T·B], time-major like the rows
                dead,
            );
            acc.push(&out);
        }
        let a = agent.fc2.weight.dims()[1];
        let q = agent.q_values(h_leaf.clone()).reshape([t1, b, n, a]); // [T+1, B, n, A]
        let losses = aps.map(|(_, cfg)| acc.finish(cfg, bt.mask_sum, n));
        let recurrence = Recurrence {
            gi_all,
            h_leaf,
            tape,
            w_hh,
        };
        (q, losses, recurrence)
    }

    /// Unrolls the target agent (no grad): fc1 and the GRU input gates over all steps at once,
    /// the recurrence on plain buffers.
    fn unroll_target(agent: &RnnAgent, bt: &BatchTensors, b: usize, n: usize) -> Tensor<4> {
        let (t1, rows) = (bt.steps, b * n);
        let (x_all, _) = agent.encode_input(bt.inputs_all.clone()); // [(T+1)·B·n, d_in (+ d_e)]
        let y_all = relu(agent.fc1.forward(x_all)); // [(T+1)·B·n, H]
        let gi_all = agent.rnn.ih.forward(y_all); // [(T+1)·B·n, 3H]
        let device = gi_all.device();
        let gi = gi_all
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 tensor");
        let (w_hh, b_hh) = hidden_weights(agent);
        let tape = gru_sequence::forward(&gi, &w_hh, &b_hh, rows, t1, false);
        let h_all = Tensor::<2>::from_data(
            TensorData::new(tape.outputs().to_vec(), [t1 * rows, agent.hidden_dim]),
            &device,
        ); // [(T+1)·B·n, H]
        let a = agent.fc2.weight.dims()[1];
        agent.q_values(h_all).reshape([t1, b, n, a]) // [T+1, B, n, A]
    }

    /// One gradient update on `batch`; `episode_num` drives the hard target updates.
    pub fn train(&mut self, batch: &EpisodeBatch, episode_num: u64) -> UpdateStats {
        let (b, t) = (batch.b, batch.t);
        let s = batch.shape;
        let (n, sd) = (s.n_agents, s.state_dim);
        let bt = BatchTensors::new(
            batch,
            &self.spec,
            self.state_norm.as_ref(),
            &self.plain,
            &self.ad,
        );
        let online = self.online.take().expect("online networks present");

        // Online Qs with gradient, and the chosen action values.
        let aps = online.aps.as_ref().zip(self.aps.as_ref());
        let bptt = self.bptt && self.aps.as_ref().is_none_or(|c| c.teacher_detach_hidden);
        let (q_all, aps_losses, recurrence) = if bptt {
            let (q, l, r) = Self::unroll_online_bptt(&online.agent, aps, &bt, b, n, &self.ad);
            (q, l, Some(r))
        } else {
            let (q, l) = Self::unroll_online(&online.agent, aps, &bt, b, n, &self.ad);
            (q, l, None)
        }; // [T+1, B, n, A]
        let chosen = q_all
            .clone()
            .narrow(0, 0, t)
            .gather(3, bt.actions.clone())
            .reshape([t * b, n]); // [T·B, n]
        let states_now = bt.states.clone().narrow(0, 0, t).reshape([t * b, sd]); // [T·B, S]
        let q_tot = mix(online.mixer.as_ref(), chosen, states_now); // [T·B]

        // Targets, without gradient.
        let tq_all = Self::unroll_target(&self.target.agent, &bt, b, n); // [T+1, B, n, A]
        let unavail_next = bt.unavail.clone().narrow(0, 1, t); // [T, B, n, A]
        let tq_next = tq_all.narrow(0, 1, t); // [T, B, n, A]
        let tq_best = if self.cfg.double_q {
            let q_det = q_all.detach().without_autodiff().narrow(0, 1, t); // [T, B, n, A]
            let best = q_det.mask_fill(unavail_next, -1e7).argmax(3); // [T, B, n, 1]
            tq_next.gather(3, best) // [T, B, n, 1]
        } else {
            tq_next.mask_fill(unavail_next, -1e7).max_dim(3) // [T, B, n, 1]
        };
        let states_next = bt.states.clone().narrow(0, 1, t).reshape([t * b, sd]); // [T·B, S]
        let next_tot = mix(
            self.target.mixer.as_ref(),
            tq_best.reshape([t * b, n]),
            states_next,
        ); // [T·B]
        let next_tot = next_tot
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 tensor"); // [T, B]
        let mut next_bm = vec![0.0f32; b * t]; // [B, T]
        for step in 0..t {
            for e in 0..b {
                next_bm[e * t + step] = next_tot[step * b + e];
            }
        }
        let targets_bm = td_lambda_targets(batch, &next_bm, self.cfg.gamma, self.cfg.td_lambda);
        let mut targets_tm = vec![0.0f32; t * b]; // [T, B]
        for step in 0..t {
            for e in 0..b {
                targets_tm[step * b + e] = targets_bm[e * t + step];
            }
        }
        let target_sum: f32 = targets_tm.iter().sum();
        let targets = Tensor::<1>::from_data(TensorData::new(targets_tm, [t * b]), &self.plain);

        // Masked MSE.
        let td_error = (q_tot.clone() - targets) * bt.mask.clone(); // [T·B]
        let loss_td = td_error.clone().square().sum() / bt.mask_sum; // [1]
        let scalar = |x: &Option<Tensor<1>>| {
            x.as_ref()
                .map_or(0.0, |v| v.clone().detach().into_scalar::<f32>())
        };
        let (loss_info, loss_contra) = aps_losses
            .as_ref()
            .map_or((0.0, 0.0), |l| (scalar(&l.info), scalar(&l.contra)));
        // L = L_TD + λ_i L_info + λ_c L_contra (exactly L_TD when both λ are 0).
        let aux = aps_losses.as_ref().and_then(|l| l.weighted.clone()); // [1]
        let loss = match aux.clone() {
            Some(aux) => loss_td.clone() + aux.detach(),
            None => loss_td.clone(),
        }; // [1]
        let mut grads = match recurrence {
            Some(recurrence) => recurrence.backward(&loss_td, aux, &online, &self.plain),
            None => {
                let total = match aux {
                    Some(aux) => loss_td.clone() + aux,
                    None => loss_td.clone(),
                };
                GradientsParams::from_grads(total.backward(), &online)
            }
        };
        let grad_norm = clip_global_grad_norm(&online, &mut grads, self.cfg.grad_norm_clip);
        let online = self.optim.step(self.cfg.lr, online, grads);

        let scale = 1.0 / (bt.mask_sum * n as f32);
        let stats = UpdateStats {
            loss: loss.into_scalar::<f32>(),
            loss_td: loss_td.into_scalar::<f32>(),
            grad_norm,
            td_error_abs: td_error.abs().sum().into_scalar::<f32>() / bt.mask_sum,
            q_taken_mean: (q_tot.detach() * bt.mask).sum().into_scalar::<f32>() * scale,
            target_mean: target_sum * scale,
            loss_info,
            loss_contra,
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
}

/// The plain-device recurrent weights of `agent`'s GRU: `W_hh` `[H, 3H]` and `b_hh` `[3H]`.
fn hidden_weights(agent: &RnnAgent) -> (Tensor<2>, Vec<f32>) {
    let hh = &agent.rnn.hh;
    let w = hh.weight.val().detach().without_autodiff(); // [H, 3H]
    let b = match &hh.bias {
        Some(b) => b
            .val()
            .detach()
            .without_autodiff()
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 tensor"),
        None => vec![0.0; w.dims()[1]],
    };
    (w, b)
}

/// What the fast path keeps between the online forward pass and the backward pass.
struct Recurrence {
    /// GRU input gates of every row, in the input graph, `[(T+1)·B·n, 3H]`.
    gi_all: Tensor<2>,
    /// Hidden states as the head graph's leaf, `[(T+1)·B·n, H]`.
    h_leaf: Tensor<2>,
    tape: gru_sequence::GruTape,
    /// `[H, 3H]`, plain.
    w_hh: Tensor<2>,
}

impl Recurrence {
    /// The gradient of `loss_td + aux` over all of `online`'s parameters, through the head graph,
    /// the hand-written BPTT and the input graph (`Σ gi ⊙ dL/dgi` back-propagates the chain
    /// rule into fc1, W_ih and the intention encoder, together with `aux`).
    fn backward(
        self,
        loss_td: &Tensor<1>,
        aux: Option<Tensor<1>>,
        online: &QNetworks,
        plain: &Device,
    ) -> GradientsParams {
        let mut head = loss_td.backward();
        let dh = self
            .h_leaf
            .grad_remove(&mut head)
            .map(|g| g.into_data().try_into_vec::<f32>().expect("f32 tensor"))
            .unwrap_or_else(|| vec![0.0; self.tape.outputs().len()]); // [(T+1)·B·n, H]
        let mut grads = GradientsParams::from_grads(head, online);
        let g = gru_sequence::backward(&self.tape, &dh, &self.w_hh);
        let [rows, three_h] = self.gi_all.dims();
        let dgi = Tensor::<2>::from_data(TensorData::new(g.gi, [rows, three_h]), plain);
        let surrogate = (self.gi_all * dgi).sum(); // [1]
        let surrogate = match aux {
            Some(aux) => surrogate + aux,
            None => surrogate,
        };
        let inputs = GradientsParams::from_grads(surrogate.backward(), online);
        online.visit(&mut MergeGrads {
            into: &mut grads,
            from: inputs,
        });
        let hh = &online.agent.rnn.hh;
        grads.register(hh.weight.id, g.w_hh);
        if let Some(bias) = &hh.bias {
            grads.register(bias.id, g.b_hh);
        }
        grads
    }
}

/// Moves every gradient of `from` into `into`, adding where both have one.
struct MergeGrads<'a> {
    into: &'a mut GradientsParams,
    from: GradientsParams,
}

impl ModuleVisitor for MergeGrads<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.from.remove::<D>(param.id) {
            let sum = match self.into.remove::<D>(param.id) {
                Some(a) => a + g,
                None => g,
            };
            self.into.register::<D>(param.id, sum);
        }
    }
}

/// Collects the squared norms of every parameter's gradient.
struct GradNormVisitor<'a> {
    grads: &'a GradientsParams,
    squares: Vec<Tensor<1>>,
}

impl ModuleVisitor for GradNormVisitor<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            self.squares.push(g.without_autodiff().square().sum());
        }
    }
}

/// Collects parameter ids.
struct ParamIds(Vec<(ParamId, usize)>);

impl ModuleVisitor for ParamIds {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push((param.id, D));
    }
}

/// Scales every gradient by `min(1, max_norm / ‖g‖)` where ‖g‖ is the norm over all parameters
/// together (PyTorch `clip_grad_norm_`), and returns ‖g‖ before clipping.
pub fn clip_global_grad_norm<M: Module>(
    module: &M,
    grads: &mut GradientsParams,
    max_norm: f32,
) -> f32 {
    let mut norms = GradNormVisitor {
        grads,
        squares: Vec::new(),
    };
    module.visit(&mut norms);
    if norms.squares.is_empty() {
        return 0.0;
    }
    let total = Tensor::cat(norms.squares, 0)
        .sum()
        .into_scalar::<f32>()
        .sqrt();
    let coef = max_norm / (total + 1e-6);
    if coef < 1.0 {
        let mut ids = ParamIds(Vec::new());
        module.visit(&mut ids);
        for (id, rank) in ids.0 {
            match rank {
                1 => scale_grad::<1>(grads, id, coef),
                2 => scale_grad::<2>(grads, id, coef),
                3 => scale_grad::<3>(grads, id, coef),
                4 => scale_grad::<4>(grads, id, coef),
                _ => unreachable!("parameters here have rank ≤ 4"),
            }
        }
    }
    total
}

fn scale_grad<const D: usize>(grads: &mut GradientsParams, id: ParamId, coef: f32) {
    if let Some(g) = grads.remove::<D>(id) {
        grads.register::<D>(id, g * coef);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::{Episode, EpisodeShape};

    const SHAPE: EpisodeShape = EpisodeShape {
        n_agents: 1,
        n_actions: 1,
        obs_dim: 1,
        state_dim: 1,
    };

    fn ep(rewards: &[f32], terminal: bool) -> Episode {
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

    #[test]
    fn td_lambda_hand_computed() {
        // Episode 0: 3 steps, terminal. Episode 1: 2 steps, time limit (bootstraps), padded.
        let e0 = ep(&[1.0, 2.0, 3.0], true);
        let e1 = ep(&[1.0, 1.0], false);
        let batch = EpisodeBatch::from_episodes(SHAPE, &[&e0, &e1]);
        assert_eq!(batch.t, 3);
        // next_q[b, t] = value of the state after step t.
        let next_q = [10.0, 20.0, 30.0, /* e1 */ 5.0, 6.0, 99.0];
        let (g, l) = (0.5f32, 0.6f32);
        let out = td_lambda_targets(&batch, &next_q, g, l);
        // e0: terminal at t=2 → G2 = 3.
        let g2 = 3.0;
        let g1 = 2.0 + g * ((1.0 - l) * 20.0 + l * g2);
        let g0 = 1.0 + g * ((1.0 - l) * 10.0 + l * g1);
        // e1: time limit at t=1 → G1 = r + γ Q(s_2) (full bootstrap), padded t=2 → 0.
        let h1 = 1.0 + g * 6.0;
        let h0 = 1.0 + g * ((1.0 - l) * 5.0 + l * h1);
        let expect = [g0, g1, g2, h0, h1, 0.0];
        for (o, e) in out.iter().zip(expect) {
            assert!((o - e).abs() < 1e-5, "{out:?} vs {expect:?}");
        }
    }

    #[test]
    fn td_lambda_zero_is_one_step_and_one_is_monte_carlo() {
        let e = ep(&[1.0, 2.0, 3.0], true);
        let batch = EpisodeBatch::from_episodes(SHAPE, &[&e]);
        let next_q = [4.0, 5.0, 6.0];
        let one_step = td_lambda_targets(&batch, &next_q, 0.9, 0.0);
        assert_eq!(one_step, vec![1.0 + 0.9 * 4.0, 2.0 + 0.9 * 5.0, 3.0]);
        let mc = td_lambda_targets(&batch, &next_q, 0.9, 1.0);
        let expect = [1.0 + 0.9 * (2.0 + 0.9 * 3.0), 2.0 + 0.9 * 3.0, 3.0];
        for (o, e) in mc.iter().zip(expect) {
            assert!((o - e).abs() < 1e-5);
        }
    }

    #[test]
    fn batch_tensors_index_the_right_actions_and_masks() {
        // i64 action indices must survive the backend's int dtype (i32 on flex).
        let shape = EpisodeShape {
            n_agents: 2,
            n_actions: 3,
            obs_dim: 1,
            state_dim: 1,
        };
        let mut e = Episode {
            len: 2,
            obs: vec![0.0; 6],
            state: vec![0.0, 1.0, 2.0],
            avail: vec![true; 18],
            actions: vec![2, 1, 0, 2],
            reward: vec![0.0; 2],
            terminated: vec![false, true],
            episode_return: 0.0,
            battle_won: false,
        };
        e.avail[6 + 1] = false; // step 1, agent 0, action 1
        let batch = EpisodeBatch::from_episodes(shape, &[&e]);
        let spec = AgentInputSpec {
            obs_dim: 1,
            n_agents: 2,
            n_actions: 3,
            last_action: true,
            agent_id: true,
        };
        let device = Device::flex();
        let bt = BatchTensors::new(&batch, &spec, None, &device, &device.clone().autodiff());
        // Q[t, b, i, a] = 10 t + 3 i + a, so the gathered value names its index.
        let q: Vec<f32> = (0..3 * 2 * 3)
            .map(|k| (10 * (k / 6) + (k % 6)) as f32)
            .collect();
        let q = Tensor::<4>::from_data(TensorData::new(q, [3, 1, 2, 3]), &device);
        let chosen = q.narrow(0, 0, 2).gather(3, bt.actions.clone());
        let chosen = chosen.into_data().try_into_vec::<f32>().unwrap();
        assert_eq!(chosen, vec![2.0, 4.0, 10.0, 15.0]);
        let unavail = bt
            .unavail
            .clone()
            .into_data()
            .iter::<bool>()
            .collect::<Vec<_>>();
        assert!(unavail[6 + 1] && unavail.iter().filter(|&&u| u).count() == 1);
        // Inputs: step 1 of agent 1 carries last action 1 and id 1: [obs, 0,1,0, 0,1].
        let x1 = bt.input_step(1).into_data().try_into_vec::<f32>().unwrap();
        assert_eq!(&x1[6..12], &[0.0, 0.0, 1.0, 0.0, 0.0, 1.0]);
        assert_eq!(
            bt.mask.into_data().try_into_vec::<f32>().unwrap(),
            vec![1.0, 1.0]
        );
    }

    #[test]
    fn state_norm_standardises_and_keeps_constant_features() {
        let mut e = ep(&[0.0, 0.0, 0.0], true);
        e.state = vec![1.0, 3.0, 1.0, 3.0]; // 4 states of 1 feature
        let mut f = ep(&[0.0], true);
        f.state = vec![5.0, 5.0];
        let all = StateNorm::fit(&[e.clone(), f.clone()], 1, 0.0);
        let mean = 18.0f32 / 6.0;
        assert!((all.mean[0] - mean).abs() < 1e-6);
        let var = (4.0 + 0.0 + 4.0 + 0.0 + 4.0 + 4.0) / 6.0; // Σ(v − 3)² / 6
        assert!((all.scale[0] - 1.0 / (var as f32).sqrt()).abs() < 1e-5);
        // A std floor above the feature's std caps its scale; below it changes nothing.
        let floored = StateNorm::fit(&[e.clone(), f.clone()], 1, 4.0);
        assert_eq!(floored.scale, vec![0.25]);
        assert_eq!(StateNorm::fit(&[e.clone(), f], 1, 0.1).scale, all.scale);
        let mut c = ep(&[0.0], true);
        c.state = vec![7.0, 7.0];
        let constant = StateNorm::fit(&[c], 1, 0.0);
        assert_eq!(constant.scale, vec![1.0]);
        let mut s = [9.0f32];
        constant.apply(&mut s);
        assert_eq!(s, [2.0]);
    }

    /// A 3-episode batch of `steps` steps at the parity shapes whose episode 0 ends after
    /// `ends_after` steps (the rest is padding).
    fn small_batch_with_padding(
        steps: usize,
        ends_after: usize,
        seed: u64,
    ) -> (crate::bench::BenchConfig, EpisodeBatch) {
        use crate::bench::{synthetic_batch, BenchConfig, PARITY_SHAPES};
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
        use crate::bench::bench_learner;
        use crate::components::rng_state::rng_for;
        let (c, batch) = small_batch_with_padding(5, 3, 3);
        let device = Device::flex();
        let cfg = small_aps_config();
        let learner = bench_learner(&c, (16, 8, 16), &device).with_aps(cfg, &mut rng_for(4, 1));
        let bt = BatchTensors::new(&batch, &learner.spec, None, &learner.plain, &learner.ad);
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
                let v = param.val().into_data().try_into_vec::<f32>().unwrap();
                self.0.extend(v);
            }
        }
        let mut flat = Flat(vec![]);
        m.visit(&mut flat);
        flat.0
    }

    /// The fast path (hand-written BPTT) and the per-op autodiff unroll give the same updates:
    /// three consecutive updates of QMIX and of APS (with dead-agent masking), on a batch with a
    /// padded episode.
    #[test]
    fn bptt_update_equals_the_autodiff_unroll() {
        use crate::bench::bench_learner;
        use crate::components::rng_state::rng_for;
        let (c, batch) = small_batch_with_padding(6, 4, 5);
        let device = Device::flex();
        let aps = small_aps_config();
        for with_aps in [false, true] {
            let make = |bptt: bool| {
                let mut l = bench_learner(&c, (16, 8, 16), &device);
                if with_aps {
                    l = l.with_aps(aps, &mut rng_for(4, 1));
                }
                l.bptt = bptt;
                l
            };
            let (mut fast, mut reference) = (make(true), make(false));
            assert_eq!(flat_params(fast.online()), flat_params(reference.online()));
            for update in 0..3 {
                let a = fast.train(&batch, update);
                let b = reference.train(&batch, update);
                let close = |x: f32, y: f32| (x - y).abs() <= 1e-5 * y.abs().max(1e-3);
                for (name, x, y) in [
                    ("loss", a.loss, b.loss),
                    ("grad_norm", a.grad_norm, b.grad_norm),
                    ("q_taken_mean", a.q_taken_mean, b.q_taken_mean),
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

    #[test]
    fn global_clip_scales_all_grads_together() {
        let device = Device::flex().autodiff();
        let mut rng = crate::components::rng_state::rng_for(0, 0);
        let lin = crate::init::linear(3, 2, &mut rng, &device);
        let x = Tensor::<2>::ones([4, 3], &device) * 100.0;
        let loss = lin.forward(x).sum();
        let mut grads = GradientsParams::from_grads(loss.backward(), &lin);
        let w_before = grads
            .get::<2>(lin.weight.id)
            .unwrap()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        let norm = clip_global_grad_norm(&lin, &mut grads, 1.0);
        // dL/dW = 400 everywhere (6 entries), dL/db = 4 (2 entries).
        let expect = (6.0f32 * 400.0 * 400.0 + 2.0 * 16.0).sqrt();
        assert!((norm - expect).abs() / expect < 1e-4, "{norm} vs {expect}");
        let w = grads
            .get::<2>(lin.weight.id)
            .unwrap()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        let bias_id = lin.bias.as_ref().unwrap().id;
        let bg = grads
            .get::<1>(bias_id)
            .unwrap()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        let clipped: f32 = w.iter().chain(&bg).map(|v| v * v).sum::<f32>().sqrt();
        assert!((clipped - 1.0).abs() < 1e-3, "{clipped}");
        assert!((w[0] / w_before[0] - 1.0 / expect).abs() < 1e-6);
    }
}
