//! `aps_rl._core`: the Rust side of the `aps-rl` Python package (PyO3, abi3).
//!
//! - [`Env`]: one simulator from `envs` (SMAC semantics); `aps_rl.parallel_env` wraps it as a
//!   PettingZoo `ParallelEnv` (in `py/aps_rl/__init__.py`).
//! - [`VectorEnv`]: `E` simulators stepped in one call on numpy arrays, with the GIL released
//!   and auto-reset.
//! - [`Policy`]: a `weights.bin` (f32 or int8) run by the no_std runtime, one GRU state per
//!   agent id (`act`) or per batch slot (`act_batch`).
//! - [`training`]: `train` / `resume` / `export_weights`, the trainer learning on a user's
//!   PettingZoo `ParallelEnv` ([`pettingzoo`] adapts it to the trainer's env trait).
//!
//! Every bad input (unknown map, wrong array shape, unavailable action, malformed weights file)
//! is a Python `ValueError` with the Rust error's message, never a panic.

use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use envs::{EnvInfo, EnvOptions, MultiAgentEnv};

mod pettingzoo;
mod training;
use runtime::columns::VectorUnit;
use runtime::float::F32Kernels;
use runtime::AgentState;

/// Largest GRU width (`d_h`, and `d_e`) a [`Policy`] serves.
const MAX_HIDDEN: usize = 256;

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// `env_args` keyword arguments (`state="smax"`, `football_reward="scoring_checkpoints"`) as
/// the trainer's `[env_args]` table; unknown keys and values are errors that name them.
fn env_options(env_args: Option<&Bound<'_, PyDict>>) -> PyResult<EnvOptions> {
    let Some(args) = env_args else {
        return Ok(EnvOptions::default());
    };
    let mut table = serde_json::Map::new();
    for (k, v) in args.iter() {
        let key: String = k.extract()?;
        let value: String = v
            .extract()
            .map_err(|_| value_error(format!("env_args.{key} must be a string")))?;
        table.insert(key, serde_json::Value::String(value));
    }
    serde_json::from_value(serde_json::Value::Object(table))
        .map_err(|e| value_error(format!("env_args: {e}")))
}

fn make_env(map_name: &str, options: EnvOptions) -> PyResult<Box<dyn MultiAgentEnv>> {
    envs::make_with(map_name, options).map_err(value_error)
}

/// The seed of episode `episode` of environment `env` in a [`VectorEnv`] seeded `seed`:
/// `seed + env·2³² + episode` (wrapping), so environments never share an episode seed.
fn episode_seed(seed: u64, env: usize, episode: u64) -> u64 {
    seed.wrapping_add((env as u64) << 32).wrapping_add(episode)
}

/// The names of every map (`envs::map_names`).
#[pyfunction]
fn map_names() -> Vec<&'static str> {
    envs::map_names()
}

/// The seed of episode `episode` of environment `env` in a `VectorEnv(seed=seed)`.
#[pyfunction(name = "episode_seed")]
fn episode_seed_py(seed: u64, env: usize, episode: u64) -> u64 {
    episode_seed(seed, env, episode)
}

/// One simulator (SMAC semantics): shared team reward, per-agent observations and action
/// masks, a global state. Call `reset(seed)` before the first step and after every step that
/// ends the episode.
#[pyclass(module = "aps_rl._core")]
struct Env {
    env: std::sync::Mutex<Box<dyn MultiAgentEnv>>,
    info: EnvInfo,
    name: String,
}

impl Env {
    fn with_env<T>(&self, f: impl FnOnce(&mut dyn MultiAgentEnv) -> T) -> PyResult<T> {
        let mut guard = self
            .env
            .lock()
            .map_err(|_| PyRuntimeError::new_err("environment lock poisoned"))?;
        Ok(f(guard.as_mut()))
    }
}

fn obs_array(env: &dyn MultiAgentEnv, info: &EnvInfo) -> PyResult<Array2<f32>> {
    let mut out = vec![0.0f32; info.n_agents * info.obs_dim];
    env.obs_all(&mut out).map_err(value_error)?;
    Array2::from_shape_vec((info.n_agents, info.obs_dim), out).map_err(value_error)
}

fn avail_array(env: &dyn MultiAgentEnv, info: &EnvInfo) -> PyResult<Array2<bool>> {
    let mut out = vec![false; info.n_agents * info.n_actions];
    env.avail_actions_all(&mut out).map_err(value_error)?;
    Array2::from_shape_vec((info.n_agents, info.n_actions), out).map_err(value_error)
}

fn state_vec(env: &dyn MultiAgentEnv, info: &EnvInfo) -> PyResult<Vec<f32>> {
    let mut out = vec![0.0f32; info.state_dim];
    env.state(&mut out).map_err(value_error)?;
    Ok(out)
}

#[pymethods]
impl Env {
    /// `Env(map_name, env_args=None)`; `env_args` as the trainer's `[env_args]` table.
    #[new]
    #[pyo3(signature = (map_name, env_args=None))]
    fn new(map_name: &str, env_args: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let env = make_env(map_name, env_options(env_args)?)?;
        let info = env.info();
        Ok(Self {
            env: std::sync::Mutex::new(env),
            info,
            name: map_name.to_string(),
        })
    }

    /// The map name.
    #[getter]
    fn name(&self) -> &str {
        &self.name
    }
    #[getter]
    fn n_agents(&self) -> usize {
        self.info.n_agents
    }
    #[getter]
    fn n_actions(&self) -> usize {
        self.info.n_actions
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.info.obs_dim
    }
    #[getter]
    fn state_dim(&self) -> usize {
        self.info.state_dim
    }
    #[getter]
    fn episode_limit(&self) -> usize {
        self.info.episode_limit
    }

    /// Starts an episode whose randomness comes from `seed` alone.
    fn reset(&self, seed: u64) -> PyResult<()> {
        self.with_env(|e| e.reset(seed))
    }

    /// One action per agent → `(reward, terminated, truncated, info)`; `info` holds
    /// `battle_won`, `dead_allies`, `dead_enemies`. An unavailable action, a wrong number of
    /// actions or a step after the end is a `ValueError` and changes nothing.
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: Vec<usize>,
    ) -> PyResult<(f32, bool, bool, Bound<'py, PyDict>)> {
        let step = self.with_env(|e| e.step(&actions))?.map_err(value_error)?;
        let info = PyDict::new(py);
        info.set_item("battle_won", step.info.battle_won)?;
        info.set_item("dead_allies", step.info.dead_allies)?;
        info.set_item("dead_enemies", step.info.dead_enemies)?;
        Ok((step.reward, step.terminated, step.truncated, info))
    }

    /// Every agent's observation, `[n_agents, obs_dim]` float32.
    fn obs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let info = self.info;
        Ok(self.with_env(|e| obs_array(e, &info))??.into_pyarray(py))
    }

    /// The global state, `[state_dim]` float32.
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let info = self.info;
        Ok(self.with_env(|e| state_vec(e, &info))??.into_pyarray(py))
    }

    /// Every agent's action mask, `[n_agents, n_actions]` bool.
    fn avail<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<bool>>> {
        let info = self.info;
        Ok(self.with_env(|e| avail_array(e, &info))??.into_pyarray(py))
    }

    /// The current frame as ASCII art (`cols` characters wide), or `None` for an environment
    /// without a picture (the two-step game).
    #[pyo3(signature = (cols=64))]
    fn render(&self, cols: usize) -> PyResult<Option<String>> {
        self.with_env(|e| {
            e.as_render()
                .map(|r| envs::replay::render_ascii(&r.arena(), &r.frame(), cols))
        })
    }
}

/// `E` simulators of one map stepped together. Environment `e`'s `k`-th episode has seed
/// `episode_seed(seed, e, k)`; an environment whose episode ends is reset at once (the arrays a
/// step returns then hold the new episode's first observation, while `rewards`, `terminated`,
/// `truncated` and `won` describe the step just taken).
#[pyclass(module = "aps_rl._core")]
struct VectorEnv {
    /// The simulators (a `Mutex` only to make the class `Sync`; `&mut self` methods reach
    /// them without locking).
    envs: std::sync::Mutex<Vec<Box<dyn MultiAgentEnv>>>,
    num_envs: usize,
    episodes: Vec<u64>,
    seed: u64,
    info: EnvInfo,
}

/// What one environment's step produced (filled with the GIL released).
#[derive(Default)]
struct VecOut {
    obs: Vec<f32>,
    state: Vec<f32>,
    avail: Vec<bool>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    won: Vec<bool>,
}

type Observed<'py> = (
    Bound<'py, PyArray3<f32>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray3<bool>>,
);

/// Every environment's observations, states and masks into `out`.
fn observe_into(
    envs: &[Box<dyn MultiAgentEnv>],
    i: EnvInfo,
    out: &mut VecOut,
) -> Result<(), envs::EnvError> {
    {
        out.obs.resize(envs.len() * i.n_agents * i.obs_dim, 0.0);
        out.state.resize(envs.len() * i.state_dim.max(1), 0.0);
        out.avail
            .resize(envs.len() * i.n_agents * i.n_actions, false);
        let obs = out.obs.chunks_exact_mut(i.n_agents * i.obs_dim);
        let state = out.state.chunks_exact_mut(i.state_dim.max(1));
        let avail = out.avail.chunks_exact_mut(i.n_agents * i.n_actions);
        for (((env, o), s), a) in envs.iter().zip(obs).zip(state).zip(avail) {
            env.obs_all(o)?;
            env.state(&mut s[..i.state_dim])?;
            env.avail_actions_all(a)?;
        }
        out.state.truncate(envs.len() * i.state_dim);
        Ok(())
    }
}

impl VectorEnv {
    fn envs_mut(&mut self) -> PyResult<&mut Vec<Box<dyn MultiAgentEnv>>> {
        self.envs
            .get_mut()
            .map_err(|_| PyRuntimeError::new_err("environment lock poisoned"))
    }

    fn arrays<'py>(&self, py: Python<'py>, out: VecOut) -> PyResult<Observed<'py>> {
        let (e, i) = (self.num_envs, self.info);
        let obs =
            Array3::from_shape_vec((e, i.n_agents, i.obs_dim), out.obs).map_err(value_error)?;
        let state = Array2::from_shape_vec((e, i.state_dim), out.state).map_err(value_error)?;
        let avail =
            Array3::from_shape_vec((e, i.n_agents, i.n_actions), out.avail).map_err(value_error)?;
        Ok((
            obs.into_pyarray(py),
            state.into_pyarray(py),
            avail.into_pyarray(py),
        ))
    }
}

/// `(obs, state, avail, rewards, terminated, truncated, won)` of [`VectorEnv::step`].
type Stepped<'py> = (
    Bound<'py, PyArray3<f32>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray3<bool>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
);

#[pymethods]
impl VectorEnv {
    /// `VectorEnv(map_name, num_envs, seed=0, env_args=None)`.
    #[new]
    #[pyo3(signature = (map_name, num_envs, seed=0, env_args=None))]
    fn new(
        map_name: &str,
        num_envs: usize,
        seed: u64,
        env_args: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(value_error("num_envs must be ≥ 1"));
        }
        let options = env_options(env_args)?;
        let envs = (0..num_envs)
            .map(|_| make_env(map_name, options))
            .collect::<PyResult<Vec<_>>>()?;
        let info = envs[0].info();
        Ok(Self {
            envs: std::sync::Mutex::new(envs),
            num_envs,
            episodes: vec![0; num_envs],
            seed,
            info,
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }
    #[getter]
    fn n_agents(&self) -> usize {
        self.info.n_agents
    }
    #[getter]
    fn n_actions(&self) -> usize {
        self.info.n_actions
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.info.obs_dim
    }
    #[getter]
    fn state_dim(&self) -> usize {
        self.info.state_dim
    }

    /// Starts every environment's first episode → `(obs [E, n, d_o], state [E, S],
    /// avail [E, n, A])`.
    fn reset<'py>(&mut self, py: Python<'py>) -> PyResult<Observed<'py>> {
        let (seed, info) = (self.seed, self.info);
        self.episodes.iter_mut().for_each(|k| *k = 0);
        let envs = self.envs_mut()?;
        for (e, env) in envs.iter_mut().enumerate() {
            env.reset(episode_seed(seed, e, 0));
        }
        let mut out = VecOut::default();
        observe_into(envs, info, &mut out).map_err(value_error)?;
        self.arrays(py, out)
    }

    /// One joint action per environment (`[E, n]` integers) → `(obs, state, avail, rewards
    /// [E], terminated [E], truncated [E], won [E])`, stepping with the GIL released. A bad
    /// action in any environment is a `ValueError` naming it; environments before it have
    /// stepped.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, i64>,
    ) -> PyResult<Stepped<'py>> {
        let (e, n) = (self.num_envs, self.info.n_agents);
        let shape = actions.shape();
        if shape != [e, n] {
            return Err(value_error(format!(
                "actions have shape {shape:?}, expected [{e}, {n}]"
            )));
        }
        let actions: Vec<usize> = actions
            .as_array()
            .iter()
            .map(|&a| usize::try_from(a).map_err(|_| value_error(format!("negative action {a}"))))
            .collect::<PyResult<_>>()?;
        let (seed, info) = (self.seed, self.info);
        let mut episodes = std::mem::take(&mut self.episodes);
        let envs = self.envs_mut()?;
        let result = py.detach(|| -> Result<VecOut, String> {
            let mut out = VecOut::default();
            for (k, (env, joint)) in envs.iter_mut().zip(actions.chunks_exact(n)).enumerate() {
                let step = env.step(joint).map_err(|err| format!("env {k}: {err}"))?;
                out.rewards.push(step.reward);
                out.terminated.push(step.terminated);
                out.truncated.push(step.truncated);
                out.won.push(step.info.battle_won);
                if step.done() {
                    episodes[k] += 1;
                    env.reset(episode_seed(seed, k, episodes[k]));
                }
            }
            observe_into(envs, info, &mut out).map_err(|err| err.to_string())?;
            Ok(out)
        });
        self.episodes = episodes;
        let mut out = result.map_err(value_error)?;
        let rewards = std::mem::take(&mut out.rewards);
        let terminated = std::mem::take(&mut out.terminated);
        let truncated = std::mem::take(&mut out.truncated);
        let won = std::mem::take(&mut out.won);
        let (obs, state, avail) = self.arrays(py, out)?;
        Ok((
            obs,
            state,
            avail,
            rewards.into_pyarray(py),
            terminated.into_pyarray(py),
            truncated.into_pyarray(py),
            won.into_pyarray(py),
        ))
    }
}

/// A weights file and, for an f32 file, the transposed copy of its weights that the runtime's
/// column kernels run on (`runtime::columns`, the fastest f32 path on hosts).
struct PolicyFiles {
    bytes: Vec<u8>,
    columns: Vec<f32>,
}

self_cell::self_cell!(
    /// A weights file and the policy parsed from it.
    struct OwnedPolicy {
        owner: PolicyFiles,
        #[covariant]
        dependent: RuntimePolicy,
    }
);

type RuntimePolicy<'a> = runtime::Policy<'a>;

/// One decision-maker's recurrent state and last action.
struct Slot {
    state: AgentState<MAX_HIDDEN>,
    last: Option<usize>,
}

/// A `weights.bin` run by the no_std runtime (`aps-runtime`), as on a robot: f32 files on the
/// host's fastest kernels (`runtime::columns`: the robot's sums bit for bit, polynomial
/// activations, Q within 1e-5 and the same actions), int8 files on the integer path.
#[pyclass(module = "aps_rl._core")]
struct Policy {
    policy: OwnedPolicy,
    /// `act`'s state per agent id.
    agents: Vec<Slot>,
    /// `act_batch`'s state per slot.
    batch: Vec<Slot>,
}

/// The f32 kernels a Python `Policy` runs, from its `kernels=` argument.
fn parse_kernels(name: &str) -> PyResult<F32Kernels> {
    match name {
        "columns" => Ok(F32Kernels::Columns),
        "lanes" => Ok(F32Kernels::Lanes),
        "reference" => Ok(F32Kernels::Reference),
        other => Err(value_error(format!(
            "kernels={other:?}: expected \"columns\", \"lanes\" or \"reference\""
        ))),
    }
}

impl Policy {
    fn from_bytes(bytes: Vec<u8>, kernels: &str) -> PyResult<Self> {
        let kernels = parse_kernels(kernels)?;
        let columns = if kernels == F32Kernels::Columns {
            let policy = runtime::Policy::from_bytes(&bytes).map_err(value_error)?;
            let mut columns = vec![0.0f32; policy.column_storage_len()];
            policy
                .fill_column_storage(&mut columns)
                .map_err(value_error)?;
            columns
        } else {
            Vec::new()
        };
        let policy = OwnedPolicy::try_new(PolicyFiles { bytes, columns }, |files| {
            let policy = runtime::Policy::from_bytes(&files.bytes)?;
            match kernels {
                F32Kernels::Columns => policy.with_filled_column_storage(&files.columns),
                other => Ok(policy.with_f32_kernels(other)),
            }
        })
        .map_err(value_error)?;
        let me = Self {
            policy,
            agents: Vec::new(),
            batch: Vec::new(),
        };
        let n = me.spec().n_agents as usize;
        let agents = (0..n).map(|_| me.fresh_slot()).collect::<PyResult<_>>()?;
        Ok(Self { agents, ..me })
    }

    fn fresh_slot(&self) -> PyResult<Slot> {
        Ok(Slot {
            state: AgentState::new(self.policy.borrow_dependent()).map_err(value_error)?,
            last: None,
        })
    }

    fn spec(&self) -> &runtime::format::ModelSpec {
        self.policy.borrow_dependent().spec()
    }

    /// One decision of `slot` (its state and last action advance).
    fn decide(
        policy: &runtime::Policy<'_>,
        slot: &mut Slot,
        obs: &[f32],
        avail: &[bool],
        agent_id: usize,
        q: &mut [f32],
    ) -> PyResult<usize> {
        let d = policy
            .act_with_q_values(&mut slot.state, agent_id, obs, avail, slot.last, q)
            .map_err(value_error)?;
        slot.last = Some(d.action);
        Ok(d.action)
    }
}

#[pymethods]
impl Policy {
    /// `Policy(data, kernels="columns")`: the bytes of a weights file (f32 or int8), checked
    /// (magic, version, CRC, shapes); a malformed file is a `ValueError`. `kernels` picks the
    /// f32 kernels: `"columns"` (the fastest), `"lanes"`, or `"reference"` (a Cortex-M's bits
    /// exactly); int8 files ignore it.
    #[new]
    #[pyo3(signature = (data, kernels = "columns"))]
    fn new(data: &Bound<'_, PyBytes>, kernels: &str) -> PyResult<Self> {
        Self::from_bytes(data.as_bytes().to_vec(), kernels)
    }

    /// `Policy.load(path, kernels="columns")`: reads and checks a weights file (an unreadable
    /// file is an `OSError`, a malformed one a `ValueError`).
    #[staticmethod]
    #[pyo3(signature = (path, kernels = "columns"))]
    fn load(path: std::path::PathBuf, kernels: &str) -> PyResult<Self> {
        let bytes = std::fs::read(&path).map_err(|e| {
            pyo3::exceptions::PyOSError::new_err(format!("{}: {e}", path.display()))
        })?;
        Self::from_bytes(bytes, kernels)
    }

    /// The f32 kernels running (`"columns"`, `"lanes"`, `"reference"`), `None` for int8.
    #[getter]
    fn kernels(&self) -> Option<&'static str> {
        self.policy
            .borrow_dependent()
            .f32_kernels()
            .map(|k| match k {
                F32Kernels::Columns => "columns",
                F32Kernels::Lanes => "lanes",
                _ => "reference",
            })
    }

    /// The vector unit the column kernels run on (`"avx512"`, `"avx2"`, `"baseline"`: the
    /// widest this processor has; the same bits on each), `None` on other kernels.
    #[getter]
    fn vector_unit(&self) -> Option<&'static str> {
        self.policy
            .borrow_dependent()
            .vector_unit()
            .map(|u| match u {
                VectorUnit::Avx512 => "avx512",
                VectorUnit::Avx2 => "avx2",
                VectorUnit::Baseline => "baseline",
            })
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        self.spec().obs_dim as usize
    }
    #[getter]
    fn n_actions(&self) -> usize {
        self.spec().n_actions as usize
    }
    #[getter]
    fn n_agents(&self) -> usize {
        self.spec().n_agents as usize
    }
    /// `"f32"`, `"int8"` (`W_hh` in `i16`), `"int8_compact"` (`W_hh` in `i8` too) or
    /// `"int8_interleaved"` (int8_compact's numbers, rows stored in quads).
    #[getter]
    fn numeric_kind(&self) -> &'static str {
        match self.spec().numeric_kind {
            runtime::format::NumericKind::F32 => "f32",
            runtime::format::NumericKind::Int8Compact => "int8_compact",
            runtime::format::NumericKind::Int8Interleaved => "int8_interleaved",
            _ => "int8",
        }
    }

    /// Forgets every agent's and slot's recurrent state (a new episode).
    fn reset(&mut self) -> PyResult<()> {
        for i in 0..self.agents.len() {
            self.agents[i] = self.fresh_slot()?;
        }
        self.batch.clear();
        Ok(())
    }

    /// Agent `agent_id`'s greedy available action for its observation (`[obs_dim]` float32)
    /// and action mask (`[n_actions]` bool); its recurrent state and last action advance.
    fn act(
        &mut self,
        obs: PyReadonlyArray1<'_, f32>,
        action_mask: PyReadonlyArray1<'_, bool>,
        agent_id: usize,
    ) -> PyResult<usize> {
        Ok(self.act_q(obs, action_mask, agent_id)?.0)
    }

    /// As `act`, also returning every action's Q-value (`[n_actions]` float32).
    fn act_q<'py>(
        &mut self,
        obs: PyReadonlyArray1<'py, f32>,
        action_mask: PyReadonlyArray1<'py, bool>,
        agent_id: usize,
    ) -> PyResult<(usize, Bound<'py, PyArray1<f32>>)> {
        let py = obs.py();
        let n = self.agents.len();
        let slot = self
            .agents
            .get_mut(agent_id)
            .ok_or_else(|| value_error(format!("agent_id {agent_id} out of range 0..{n}")))?;
        let mut q = vec![0.0f32; self.policy.borrow_dependent().spec().n_actions as usize];
        let action = Self::decide(
            self.policy.borrow_dependent(),
            slot,
            obs.as_slice()?,
            action_mask.as_slice()?,
            agent_id,
            &mut q,
        )?;
        Ok((action, q.into_pyarray(py)))
    }

    /// `N` decisions in one call: slot `i` decides for `agent_ids[i]` from `obs[i]`
    /// (`[N, obs_dim]` float32) and `action_masks[i]` (`[N, n_actions]` bool), each slot with
    /// its own recurrent state (kept across calls; a different `N` starts fresh slots) →
    /// actions `[N]` int64. Equal to `N` calls of `act` on separate policies.
    fn act_batch<'py>(
        &mut self,
        obs: PyReadonlyArray2<'py, f32>,
        action_masks: PyReadonlyArray2<'py, bool>,
        agent_ids: PyReadonlyArray1<'py, i64>,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let py = obs.py();
        let (d_o, a) = (self.obs_dim(), self.n_actions());
        let n = agent_ids.len();
        if obs.shape() != [n, d_o] || action_masks.shape() != [n, a] {
            return Err(value_error(format!(
                "obs {:?} and action_masks {:?} must be [{n}, {d_o}] and [{n}, {a}]",
                obs.shape(),
                action_masks.shape()
            )));
        }
        if self.batch.len() != n {
            self.batch = (0..n).map(|_| self.fresh_slot()).collect::<PyResult<_>>()?;
        }
        let (obs, masks, ids) = (
            obs.as_slice()?,
            action_masks.as_slice()?,
            agent_ids.as_slice()?,
        );
        let policy = self.policy.borrow_dependent();
        let slots = &mut self.batch;
        let actions = py.detach(|| -> Result<Vec<i64>, String> {
            let mut q = vec![0.0f32; a];
            let mut out = Vec::with_capacity(n);
            for (i, slot) in slots.iter_mut().enumerate() {
                let id = usize::try_from(ids[i])
                    .map_err(|_| format!("slot {i}: agent id {}", ids[i]))?;
                let d = policy
                    .act_with_q_values(
                        &mut slot.state,
                        id,
                        &obs[i * d_o..(i + 1) * d_o],
                        &masks[i * a..(i + 1) * a],
                        slot.last,
                        &mut q,
                    )
                    .map_err(|e| format!("slot {i}: {e}"))?;
                slot.last = Some(d.action);
                out.push(d.action as i64);
            }
            Ok(out)
        });
        Ok(Array1::from(actions.map_err(value_error)?).into_pyarray(py))
    }
}

/// The extension module.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // As `trainer` does: burn-flex's own rayon calls on one thread (`RAYON_NUM_THREADS`
    // overrides), the second core left to the actor and the update's helper threads.
    trainer::helper_threads::pin_global_pool();
    m.add_function(wrap_pyfunction!(training::train, m)?)?;
    m.add_function(wrap_pyfunction!(training::resume, m)?)?;
    m.add_function(wrap_pyfunction!(training::export_weights, m)?)?;
    m.add_function(wrap_pyfunction!(map_names, m)?)?;
    m.add_function(wrap_pyfunction!(episode_seed_py, m)?)?;
    m.add_class::<Env>()?;
    m.add_class::<VectorEnv>()?;
    m.add_class::<Policy>()?;
    Ok(())
}
