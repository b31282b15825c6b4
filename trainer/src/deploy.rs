//! The deployable part of a trained agent, in the runtime's layout: what `export` writes and
//! what `trainer run` leaves in its run directory as `weights.bin`.
//!
//! Kept: f_ξ and f_φ (APS's intention encoder, when present), fc1, the GRU cell and fc2.
//! Dropped: the teacher attention, the identity encoder, the mixer and all target networks.

use std::path::Path;

use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};
use envs::MultiAgentEnv;
use runtime::format::{self, F32Weights, InputFeatures, ModelSpec, NumericKind, TensorId};

use crate::agents::{AgentInputSpec, RnnAgent};
use crate::aps::{dead_agents, Teacher};
use crate::host_values::HostValues;
use crate::recording::{AttentionStep, RecordLine};
use crate::setup::{load_run, EnvSource, SetupError};

/// Everything that can go wrong turning an agent into a deployable file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DeployError {
    /// The runtime's writer refused the tensors.
    #[error("cannot write the weights file: {0}")]
    Write(#[from] runtime::WriteError),
    /// The runtime's loader refused a weights file.
    #[error("invalid weights file: {0}")]
    Load(#[from] runtime::LoadError),
    /// A dimension does not fit the format's u32 fields.
    #[error("dimension {what} = {value} does not fit the weights format")]
    Dimension {
        /// Which dimension.
        what: &'static str,
        /// Its value.
        value: usize,
    },
    /// The run directory, its config or checkpoint could not be loaded.
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// The environment failed while recording.
    #[error("environment: {0}")]
    Env(#[from] envs::EnvError),
    /// The weights file is not f32 (the exporter converts f32 files only).
    #[error("the weights file is {0:?}, not f32: convert the f32 file it was quantised from")]
    NotF32(NumericKind),
    /// `--record-attention` on a run without a teacher.
    #[error("algorithm `{0}` has no teacher attention to record (use an APS run)")]
    NoTeacher(String),
    /// The file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// The kept tensors of one trained policy, row-major `[out][in]` (PyTorch's and the runtime's
/// layout), with the model's dimensions and input features.
#[derive(Debug, Clone, PartialEq)]
pub struct DeployModel {
    /// Dimensions and input features.
    pub spec: ModelSpec,
    /// Every tensor of `spec.tensor_table()`, by id.
    pub tensors: Vec<(TensorId, Vec<f32>)>,
}

/// `[in, out]` burn weights → row-major `[out][in]`.
fn weight_rows(weight: Tensor<2>) -> Vec<f32> {
    weight.transpose().host_values()
}

fn bias(linear: &Linear) -> Vec<f32> {
    linear
        .bias
        .as_ref()
        .map_or_else(Vec::new, |b| b.val().host_values())
}

fn push_linear(out: &mut Vec<(TensorId, Vec<f32>)>, w: TensorId, b: TensorId, linear: &Linear) {
    out.push((w, weight_rows(linear.weight.val())));
    out.push((b, bias(linear)));
}

fn dim(what: &'static str, value: usize) -> Result<u32, DeployError> {
    u32::try_from(value).map_err(|_| DeployError::Dimension { what, value })
}

impl DeployModel {
    /// Extracts the execution path of `agent`, whose inputs are laid out by `spec`.
    pub fn from_agent(agent: &RnnAgent, spec: &AgentInputSpec) -> Result<Self, DeployError> {
        let intention = agent.intention.as_ref();
        let d_e = intention.map_or(0, |enc| enc.embed_dim());
        let model_spec = ModelSpec {
            numeric_kind: NumericKind::F32,
            obs_dim: dim("obs_dim", spec.obs_dim)?,
            n_actions: dim("n_actions", spec.n_actions)?,
            n_agents: dim("n_agents", spec.n_agents)?,
            d_h: dim("d_h", agent.hidden_dim)?,
            d_e: dim("d_e", d_e)?,
            features: InputFeatures {
                last_action: spec.last_action,
                agent_id: spec.agent_id,
                intention_encoder: intention.is_some(),
            },
        };
        let mut tensors = Vec::new();
        if let Some(enc) = intention {
            push_linear(
                &mut tensors,
                TensorId::InputEncoderWeight,
                TensorId::InputEncoderBias,
                &enc.input_encoder,
            );
            push_linear(
                &mut tensors,
                TensorId::IntentionWeight,
                TensorId::IntentionBias,
                &enc.intention,
            );
        }
        push_linear(
            &mut tensors,
            TensorId::Fc1Weight,
            TensorId::Fc1Bias,
            &agent.fc1,
        );
        push_linear(
            &mut tensors,
            TensorId::GruWeightIh,
            TensorId::GruBiasIh,
            &agent.rnn.ih,
        );
        push_linear(
            &mut tensors,
            TensorId::GruWeightHh,
            TensorId::GruBiasHh,
            &agent.rnn.hh,
        );
        push_linear(
            &mut tensors,
            TensorId::Fc2Weight,
            TensorId::Fc2Bias,
            &agent.fc2,
        );
        Ok(Self {
            spec: model_spec,
            tensors,
        })
    }

    /// The tensor with this id (empty if the model does not have it).
    pub fn tensor(&self, id: TensorId) -> &[f32] {
        self.tensors
            .iter()
            .find(|(t, _)| *t == id)
            .map(|(_, v)| v.as_slice())
            .unwrap_or(&[])
    }

    /// Number of parameters kept.
    pub fn parameter_count(&self) -> usize {
        self.tensors.iter().map(|(_, v)| v.len()).sum()
    }

    /// Encodes the model in the runtime's `weights.bin` format through the runtime's own
    /// writer (which checks every length and that all weights are finite).
    pub fn to_weights_bin(&self) -> Result<Vec<u8>, DeployError> {
        let weights = F32Weights::from_lookup(self.spec.features, |id| self.tensor(id));
        Ok(format::write_f32(&self.spec, &weights)?)
    }

    /// Decodes an f32 `weights.bin` (validated by the runtime's parser); an int8 file is
    /// [`DeployError::NotF32`] (its integers are not the trained values).
    pub fn from_weights_bin(bytes: &[u8]) -> Result<Self, DeployError> {
        let parsed = format::parse(bytes)?;
        let tensors = format::decode_f32_tensors(&parsed)
            .ok_or(DeployError::NotF32(parsed.spec.numeric_kind))?;
        Ok(Self {
            spec: parsed.spec,
            tensors,
        })
    }

    /// Writes [`to_weights_bin`](Self::to_weights_bin) to `path` atomically (temp + rename).
    pub fn write_weights_bin(&self, path: &Path) -> Result<usize, DeployError> {
        let bytes = self.to_weights_bin()?;
        let io = |source| DeployError::Io {
            path: path.to_path_buf(),
            source,
        };
        crate::atomic_file::write(path, &bytes).map_err(io)?;
        Ok(bytes.len())
    }
}

/// The greedy available action by the runtime's rule (`runtime::kernels::argmax_masked`: the
/// largest Q among available actions, ties to the lowest index, NaN never chosen); 0 when no
/// available action has a value.
pub fn greedy(q: &[f32], avail: &[bool]) -> usize {
    runtime::kernels::argmax_masked(q.iter().copied(), avail).map_or(0, |(a, _)| a)
}

/// Plays `episodes` greedy episodes with the trainer's own forward pass and records every
/// decision. Episode `e` is reset with seed `seed + e`.
pub fn record_episodes(
    agent: &RnnAgent,
    spec: &AgentInputSpec,
    env: &mut dyn MultiAgentEnv,
    episodes: usize,
    seed: u64,
    device: &Device,
) -> Result<Vec<RecordLine>, envs::EnvError> {
    Ok(record(agent, None, spec, env, episodes, seed, device)?.decisions)
}

/// APS's training-only teacher, run beside the agent while recording to get the intention
/// matrix `e` of every step (`trainer eval --record-attention`).
#[derive(Debug, Clone, Copy)]
pub struct AttentionProbe<'a> {
    /// The trained teacher.
    pub teacher: &'a Teacher,
    /// Mask dead agents' keys, as in training (`teacher_mask_dead`).
    pub mask_dead: bool,
}

/// What [`record`] saw: one line per decision, and with a teacher one line per step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Recording {
    /// Every agent's decision of every step.
    pub decisions: Vec<RecordLine>,
    /// The intention matrix and unit positions of every step (empty without a teacher).
    pub steps: Vec<AttentionStep>,
}

impl Recording {
    /// The teacher's mean normalised row entropy over partners: for every live agent's row of
    /// `e` (its observation not all zero) with `k ≥ 2` partners it can attend to (`e_ij > 0`,
    /// `j ≠ i`; masked dead partners are exactly 0), `H(e_i) / ln k`, averaged. 1 is uniform
    /// attention (a collapsed teacher that selects nobody); it tends to 0 as a row puts all its
    /// weight on one partner. `None` without such rows.
    pub fn attention_entropy(&self) -> Option<f64> {
        let (mut sum, mut rows) = (0.0, 0usize);
        for line in &self.decisions {
            let Some(row) = &line.attention else { continue };
            if line.obs.iter().all(|&v| v == 0.0) {
                continue;
            }
            let partners = row
                .iter()
                .enumerate()
                .filter(|&(j, &p)| j != line.agent && p > 0.0)
                .map(|(_, &p)| f64::from(p));
            let (k, h) = partners.fold((0usize, 0.0), |(k, h), p| (k + 1, h - p * p.ln()));
            if k >= 2 {
                sum += h / (k as f64).ln();
                rows += 1;
            }
        }
        (rows > 0).then(|| sum / rows as f64)
    }
}

/// [`record_episodes`], optionally also running APS's teacher on the agents' hidden states:
/// then each decision carries its row of `e` and [`Recording::steps`] has the whole matrix.
pub fn record(
    agent: &RnnAgent,
    probe: Option<AttentionProbe<'_>>,
    spec: &AgentInputSpec,
    env: &mut dyn MultiAgentEnv,
    episodes: usize,
    seed: u64,
    device: &Device,
) -> Result<Recording, envs::EnvError> {
    let info = env.info();
    let (n, a, o, d) = (info.n_agents, info.n_actions, info.obs_dim, spec.dim());
    let mut obs = vec![0.0; n * o];
    let mut avail = vec![false; n * a];
    let mut x = vec![0.0; n * d];
    let mut out = Recording::default();
    for episode in 0..episodes {
        env.reset(seed.wrapping_add(episode as u64));
        let mut h = agent.init_hidden(n, device); // [n, H]
        let mut last: Vec<Option<usize>> = vec![None; n];
        for t in 0..=info.episode_limit {
            env.obs_all(&mut obs)?;
            env.avail_actions_all(&mut avail)?;
            for i in 0..n {
                spec.write(
                    &obs[i * o..(i + 1) * o],
                    last[i],
                    i,
                    &mut x[i * d..(i + 1) * d],
                );
            }
            let input = Tensor::<2>::from_data(TensorData::new(x.clone(), [n, d]), device);
            // One agent step; its ō (APS) also feeds the teacher's V.
            let (h_next, intention) = agent.step_hidden_with_intention(input, h); // [n, H]
            let q = agent.q_values(h_next.clone()); // [n, A]
            let attention = probe.map(|probe| {
                let obs_embedding = intention.map(|(obs_embedding, _)| obs_embedding);
                intention_matrix(probe, &obs, obs_embedding, h_next.clone(), n, o)
            });
            h = h_next;
            let q = q.host_values();
            let mut actions = vec![0; n];
            for i in 0..n {
                let q_i = &q[i * a..(i + 1) * a];
                let mask = &avail[i * a..(i + 1) * a];
                actions[i] = greedy(q_i, mask);
                out.decisions.push(RecordLine {
                    episode: episode as u64,
                    t: t as u64,
                    agent: i,
                    obs: obs[i * o..(i + 1) * o].to_vec(),
                    avail: mask.to_vec(),
                    last_action: last[i],
                    q: q_i.to_vec(),
                    action: actions[i],
                    attention: attention.as_ref().map(|e| e[i * n..(i + 1) * n].to_vec()),
                });
            }
            if let Some(e) = attention {
                let render = env.as_render();
                out.steps.push(AttentionStep {
                    episode: episode as u64,
                    t: t as u64,
                    attention: e.chunks_exact(n).map(<[f32]>::to_vec).collect(),
                    actions: actions.clone(),
                    sprites: render.map_or_else(Vec::new, |r| r.frame().sprites),
                    arena: render.filter(|_| t == 0).map(|r| r.arena()),
                });
            }
            let step = env.step(&actions)?;
            for (l, &act) in last.iter_mut().zip(&actions) {
                *l = Some(act);
            }
            if step.done() {
                break;
            }
        }
    }
    Ok(out)
}

/// The teacher's `e` for one step of one environment, row-major `[n·n]`.
///
/// # Shapes
/// - `obs`: `[n·d_o]` (agent-major), `obs_embedding`: `[n, d_e]` (ō of this step, if the
///   agent has an intention encoder), `hidden`: `[n, H]` (h^t after this step's GRU)
fn intention_matrix(
    probe: AttentionProbe<'_>,
    obs: &[f32],
    obs_embedding: Option<Tensor<2>>,
    hidden: Tensor<2>,
    n: usize,
    obs_dim: usize,
) -> Vec<f32> {
    let device = hidden.device();
    let hidden_dim = hidden.dims()[1];
    let obs = Tensor::<3>::from_data(TensorData::new(obs.to_vec(), [1, n, obs_dim]), &device);
    let d_e = probe.teacher.embed_dim();
    // ō only feeds V (and so z); e needs the hidden states alone.
    let obs_embedding = match obs_embedding {
        Some(o) => o.reshape([1, n, d_e]), // [1, n, d_e]
        None => Tensor::zeros([1, n, d_e], &device),
    };
    let dead = probe.mask_dead.then(|| dead_agents(obs)); // [1, n]
    let (e, _) = probe
        .teacher
        .forward(hidden.reshape([1, n, hidden_dim]), obs_embedding, dead); // [1, n, n]
    e.host_values()
}

/// What [`export_run`] wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exported {
    /// File size.
    pub bytes: usize,
    /// Parameters kept.
    pub parameters: usize,
}

/// Writes the latest checkpoint's execution path of `run_dir` to `path` as `weights.bin`.
pub fn export_run(run_dir: &Path, path: &Path) -> Result<Exported, DeployError> {
    let run = load_run(run_dir, None)?;
    let model = DeployModel::from_agent(&run.acting_agent(), &run.spec)?;
    let bytes = model.write_weights_bin(path)?;
    Ok(Exported {
        bytes,
        parameters: model.parameter_count(),
    })
}

/// Records `episodes` greedy episodes of checkpoint `t` of `run_dir` (`trainer eval --record`
/// and `--record-attention`); with `attention`, an APS run also records its teacher's `e`.
pub fn record_run(
    run_dir: &Path,
    t: Option<u64>,
    episodes: usize,
    attention: bool,
) -> Result<Recording, DeployError> {
    record_run_with(&EnvSource::Registry, run_dir, t, episodes, attention)
}

/// [`record_run`] on the environments `source` builds.
pub fn record_run_with(
    source: &EnvSource,
    run_dir: &Path,
    t: Option<u64>,
    episodes: usize,
    attention: bool,
) -> Result<Recording, DeployError> {
    let run = load_run(run_dir, t)?;
    let teacher = run.acting_teacher();
    let probe = match (&teacher, attention) {
        (Some(teacher), true) => Some(AttentionProbe {
            teacher,
            mask_dead: run.config.aps_config().is_some_and(|c| c.teacher_mask_dead),
        }),
        (None, true) => return Err(DeployError::NoTeacher(run.config.algo.name().into())),
        (_, false) => None,
    };
    let mut envs = source.make(&run.config, 1)?;
    let env = &mut envs[0];
    let seed = run.config.seed ^ 0x5EC0_4D00_0000_0000;
    Ok(record(
        &run.acting_agent(),
        probe,
        &run.spec,
        env.as_mut(),
        episodes,
        seed,
        &run.device,
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;
    use runtime::{AgentState, Policy};

    fn spec() -> AgentInputSpec {
        AgentInputSpec {
            obs_dim: 6,
            n_agents: 3,
            n_actions: 4,
            last_action: true,
            agent_id: true,
        }
    }

    /// The runtime running the exported file gives the trainer's own Q-values, with and
    /// without APS's intention encoder.
    fn attention_line(agent: usize, obs: Vec<f32>, row: Vec<f32>) -> RecordLine {
        RecordLine {
            episode: 0,
            t: 0,
            agent,
            obs,
            avail: vec![true],
            last_action: None,
            q: vec![0.0],
            action: 0,
            attention: Some(row),
        }
    }

    #[test]
    fn attention_entropy_is_one_for_uniform_rows_and_skips_dead_and_single_partner_rows() {
        let rec = |lines| Recording {
            decisions: lines,
            steps: Vec::new(),
        };
        let uniform = rec(vec![
            attention_line(0, vec![1.0], vec![0.0, 0.5, 0.5]),
            attention_line(1, vec![1.0], vec![0.5, 0.0, 0.5]),
        ]);
        assert!((uniform.attention_entropy().unwrap() - 1.0).abs() < 1e-6);
        // A peaked row counts by its entropy; a dead agent's row and a row with one partner
        // it can attend to (the others masked to exactly 0) are skipped.
        let mixed = rec(vec![
            attention_line(0, vec![1.0], vec![0.0, 0.9, 0.1, 0.0]),
            attention_line(1, vec![0.0], vec![0.3, 0.0, 0.3, 0.4]),
            attention_line(2, vec![1.0], vec![0.0, 1.0, 0.0, 0.0]),
            attention_line(3, vec![1.0], vec![1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0, 0.0]),
        ]);
        let peaked = -(0.9f64 * 0.9f64.ln() + 0.1f64 * 0.1f64.ln()) / 2f64.ln();
        let want = (peaked + 1.0) / 2.0;
        assert!((mixed.attention_entropy().unwrap() - want).abs() < 1e-6);
        assert_eq!(rec(Vec::new()).attention_entropy(), None);
    }

    #[test]
    fn the_runtime_reproduces_the_trainer_forward() {
        let device = Device::flex();
        let s = spec();
        let plain = RnnAgent::new(s.dim(), 8, s.n_actions, &mut rng_for(3, 0), &device);
        let aps = RnnAgent::with_intention(
            s.dim(),
            s.obs_dim,
            5,
            8,
            s.n_actions,
            &mut rng_for(3, 1),
            &device,
        );
        for agent in [plain, aps] {
            check_parity(&agent, &s, &device);
        }
    }

    fn check_parity(agent: &RnnAgent, s: &AgentInputSpec, device: &Device) {
        let s = *s;
        let model = DeployModel::from_agent(agent, &s).unwrap();
        let bytes = model.to_weights_bin().unwrap();
        assert_eq!(DeployModel::from_weights_bin(&bytes).unwrap(), model);
        let policy = Policy::from_bytes(&bytes).unwrap();
        assert_eq!(
            policy.spec().features.intention_encoder,
            agent.intention.is_some()
        );
        let mut state = AgentState::<16>::new(&policy).unwrap();
        let mut h = agent.init_hidden(1, device);
        let mut last = None;
        for t in 0..10 {
            let obs: Vec<f32> = (0..6).map(|k| ((t * 7 + k) as f32 * 0.37).sin()).collect();
            let mut x = vec![0.0; s.dim()];
            s.write(&obs, last, 1, &mut x);
            let (q, h_next) = agent.forward(
                Tensor::from_data(TensorData::new(x, [1, s.dim()]), device),
                h,
            );
            h = h_next;
            let q = q.host_values();
            let mut q_rt = vec![0.0; 4];
            let avail = [true; 4];
            let d = policy
                .act_with_q_values(&mut state, 1, &obs, &avail, last, &mut q_rt)
                .unwrap();
            for (a, b) in q.iter().zip(&q_rt) {
                assert!((a - b).abs() < 1e-5, "t {t}: {a} vs {b}");
            }
            assert_eq!(d.action, greedy(&q, &avail));
            last = Some(d.action);
        }
    }

    /// 3m and the agent input layout of a QMIX/APS agent on it (all features on).
    fn env_3m() -> (Box<dyn MultiAgentEnv>, AgentInputSpec) {
        let env = envs::make("3m").unwrap();
        let spec = crate::setup::input_spec(&crate::Config::default(), &env.info());
        (env, spec)
    }

    /// With the teacher, every step has a proper intention matrix (zero diagonal, rows summing
    /// to 1), each decision carries its agent's row, and the units are drawn.
    #[test]
    fn attention_recordings_carry_the_teachers_matrix() {
        let device = Device::flex();
        let (mut env, s) = env_3m();
        let agent = RnnAgent::with_intention(
            s.dim(),
            s.obs_dim,
            8,
            16,
            s.n_actions,
            &mut rng_for(1, 0),
            &device,
        );
        let teacher = Teacher::new(16, 8, true, &mut rng_for(1, 1), &device);
        let probe = AttentionProbe {
            teacher: &teacher,
            mask_dead: false,
        };
        let rec = record(&agent, Some(probe), &s, env.as_mut(), 1, 7, &device).unwrap();
        assert_eq!(rec.decisions.len(), rec.steps.len() * 3);
        assert!(rec.steps[0].arena.is_some() && rec.steps[1].arena.is_none());
        for (k, step) in rec.steps.iter().enumerate() {
            assert_eq!(step.sprites.len(), 6, "3 allies + 3 enemies");
            for (i, row) in step.attention.iter().enumerate() {
                assert_eq!(row[i], 0.0);
                assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5);
                assert_eq!(rec.decisions[3 * k + i].attention.as_ref(), Some(row));
                assert_eq!(rec.decisions[3 * k + i].action, step.actions[i]);
            }
        }
        // Without a probe the same episode is recorded without attention.
        let plain = record(&agent, None, &s, env.as_mut(), 1, 7, &device).unwrap();
        assert!(plain.steps.is_empty());
        assert!(plain.decisions.iter().all(|d| d.attention.is_none()));
        let actions = |r: &Recording| r.decisions.iter().map(|d| d.action).collect::<Vec<_>>();
        assert_eq!(actions(&plain), actions(&rec));
    }

    #[test]
    fn greedy_masks_and_breaks_ties_low() {
        assert_eq!(greedy(&[1.0, 5.0, 5.0], &[true, true, true]), 1);
        assert_eq!(greedy(&[1.0, 5.0, 3.0], &[true, false, true]), 2);
    }

    #[test]
    fn recordings_are_one_line_per_agent_and_step() {
        let device = Device::flex();
        let (mut env, s) = env_3m();
        let agent = RnnAgent::new(s.dim(), 16, s.n_actions, &mut rng_for(1, 0), &device);
        let lines = record_episodes(&agent, &s, env.as_mut(), 2, 7, &device).unwrap();
        assert_eq!(lines.len() % 3, 0);
        assert_eq!(lines[0].t, 0);
        assert_eq!(lines[0].last_action, None);
        assert_eq!(lines[3].last_action, Some(lines[0].action));
        assert!(lines.iter().all(|l| l.avail[l.action]));
        assert_eq!(lines.last().unwrap().episode, 1);
    }
}
