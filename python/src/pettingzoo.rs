//! A user's PettingZoo `ParallelEnv` (discrete actions) as an `envs::MultiAgentEnv`, so the
//! trainer learns on it through its own loop.
//!
//! SMAC's conventions from PettingZoo's:
//! - agents are `possible_agents`, in that order, fixed for the env's lifetime;
//! - observations are flattened to float32; agents with smaller observations are zero-padded to
//!   the largest (`obs_dim`), agents with fewer actions have the extra ones masked;
//! - the action mask is `infos[agent]["action_mask"]` or, for dict observations,
//!   `obs[agent]["action_mask"]` (with the features in `obs[agent]["observation"]`); without
//!   one every action is available;
//! - the global state is `env.state()`, or, where the env does not implement it, the agents'
//!   observations concatenated;
//! - the team reward is the sum of the agents' rewards (EPyMARL's `common_reward`), or their
//!   mean;
//! - an agent that left `env.agents` observes zeros and may only take action 0, which is not
//!   sent to the env; the episode ends when every agent has left or is terminated / truncated,
//!   or at `episode_limit` steps (truncated); it is won when an agent's info says
//!   `battle_won`.
//!
//! Every call takes the GIL itself; the first Python exception is kept in an [`ErrorSlot`] so
//! the caller can re-raise it (KeyboardInterrupt included) instead of a message.

use std::sync::{Arc, Mutex};

use numpy::PyReadonlyArray1;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use envs::{EnvError, EnvInfo, MultiAgentEnv, Step, StepInfo};

/// The first Python exception any environment of one training run raised.
pub type ErrorSlot = Arc<Mutex<Option<PyErr>>>;

/// How the agents' rewards become the team reward.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TeamReward {
    /// Sum over agents (EPyMARL's `common_reward` with `reward_scalarisation: sum`).
    Sum,
    /// Mean over the agents that reported one.
    Mean,
}

impl TeamReward {
    /// `"sum"` or `"mean"`.
    pub fn parse(name: &str) -> PyResult<Self> {
        match name {
            "sum" => Ok(Self::Sum),
            "mean" => Ok(Self::Mean),
            other => Err(PyValueError::new_err(format!(
                "team_reward must be \"sum\" or \"mean\", got {other:?}"
            ))),
        }
    }
}

/// What the adapter needs to build an environment.
#[derive(Debug, Clone)]
pub struct AdapterOptions {
    /// Name of the environment (the run's `map`).
    pub name: String,
    /// Episode limit; `None`: the env's `unwrapped.max_cycles`.
    pub episode_limit: Option<usize>,
    /// Team reward.
    pub team_reward: TeamReward,
}

/// One PettingZoo `ParallelEnv` behind the SMAC-style trait.
pub struct PettingZooEnv {
    env: Py<PyAny>,
    asarray: Py<PyAny>,
    options: AdapterOptions,
    agents: Vec<String>,
    obs_dims: Vec<usize>,
    agent_actions: Vec<usize>,
    info: EnvInfo,
    has_state: bool,
    // The current step's view, written by reset/step.
    obs: Vec<f32>,
    avail: Vec<bool>,
    state: Vec<f32>,
    active: Vec<bool>,
    t: usize,
    over: bool,
    /// A failure in `reset` (which cannot return one), reported by the next call.
    pending: Option<String>,
    errors: ErrorSlot,
}

impl std::fmt::Debug for PettingZooEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PettingZooEnv")
            .field("name", &self.options.name)
            .field("info", &self.info)
            .finish()
    }
}

/// `shape` of a gymnasium space as a flat length; dict spaces use their `"observation"` part.
fn flat_len(space: &Bound<'_, PyAny>) -> PyResult<usize> {
    let space = match space.get_item("observation") {
        Ok(inner) if space.hasattr("spaces")? => inner,
        _ => space.clone(),
    };
    let shape: Vec<usize> = space.getattr("shape")?.extract()?;
    Ok(shape.iter().product::<usize>().max(1))
}

impl PettingZooEnv {
    /// Builds `env_fn()` and reads its agents, spaces, state and episode limit.
    pub fn new(
        py: Python<'_>,
        env_fn: &Py<PyAny>,
        options: AdapterOptions,
        errors: ErrorSlot,
    ) -> PyResult<Self> {
        let env = env_fn.bind(py).call0()?;
        let agents: Vec<String> = env.getattr("possible_agents")?.extract()?;
        if agents.is_empty() {
            return Err(PyValueError::new_err(
                "the environment has no possible_agents",
            ));
        }
        let mut obs_dims = Vec::with_capacity(agents.len());
        let mut agent_actions = Vec::with_capacity(agents.len());
        for a in &agents {
            let action_space = env.call_method1("action_space", (a,))?;
            let n = action_space.getattr("n").map_err(|_| {
                PyValueError::new_err(format!(
                    "agent {a}: the action space must be Discrete, got {}",
                    action_space.repr().map_or("?".into(), |r| r.to_string())
                ))
            })?;
            agent_actions.push(n.extract::<usize>()?);
            obs_dims.push(flat_len(&env.call_method1("observation_space", (a,))?)?);
        }
        let episode_limit = match options.episode_limit {
            Some(limit) => limit,
            None => env
                .getattr("unwrapped")
                .and_then(|u| u.getattr("max_cycles"))
                .and_then(|m| m.extract::<usize>())
                .map_err(|_| {
                    PyValueError::new_err(
                        "the environment has no `unwrapped.max_cycles`: pass episode_limit=",
                    )
                })?,
        };
        if episode_limit == 0 {
            return Err(PyValueError::new_err("episode_limit must be ≥ 1"));
        }
        let n = agents.len();
        let obs_dim = *obs_dims.iter().max().unwrap_or(&1);
        let n_actions = *agent_actions.iter().max().unwrap_or(&1);
        let mut me = Self {
            env: env.unbind(),
            asarray: py.import("numpy")?.getattr("asarray")?.unbind(),
            options,
            agents,
            obs_dims,
            agent_actions,
            info: EnvInfo {
                n_agents: n,
                n_actions,
                obs_dim,
                state_dim: n * obs_dim,
                episode_limit,
            },
            has_state: false,
            obs: vec![0.0; n * obs_dim],
            avail: vec![false; n * n_actions],
            state: Vec::new(),
            active: vec![false; n],
            t: 0,
            over: true,
            pending: None,
            errors,
        };
        // One reset tells whether `state()` exists and how long it is.
        let (obs, infos) = me.reset_py(py, 0)?;
        me.has_state = match me.env.bind(py).call_method0("state") {
            Ok(s) => {
                me.info.state_dim = me.flat_f32(py, &s)?.len();
                true
            }
            Err(e)
                if e.is_instance_of::<pyo3::exceptions::PyNotImplementedError>(py)
                    || e.is_instance_of::<pyo3::exceptions::PyAttributeError>(py) =>
            {
                false
            }
            Err(e) => return Err(e),
        };
        me.observe(py, &obs, &infos)?;
        me.over = true;
        Ok(me)
    }

    fn flat_f32(&self, py: Python<'_>, value: &Bound<'_, PyAny>) -> PyResult<Vec<f32>> {
        let array = self.asarray.bind(py).call1((value, "float32"))?;
        let flat: PyReadonlyArray1<'_, f32> = array.call_method1("reshape", (-1,))?.extract()?;
        Ok(flat.as_array().iter().copied().collect())
    }

    fn reset_py<'py>(
        &mut self,
        py: Python<'py>,
        seed: u64,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let kwargs = PyDict::new(py);
        kwargs.set_item("seed", seed)?;
        let out = self.env.bind(py).call_method("reset", (), Some(&kwargs))?;
        let out = out
            .cast::<PyTuple>()
            .map_err(|_| PyValueError::new_err("reset() must return (observations, infos)"))?;
        if out.len() != 2 {
            return Err(PyValueError::new_err(
                "reset() must return (observations, infos)",
            ));
        }
        Ok((out.get_item(0)?, out.get_item(1)?))
    }

    /// Reads observations, masks, the state and who is still active.
    fn observe(
        &mut self,
        py: Python<'_>,
        obs: &Bound<'_, PyAny>,
        infos: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let EnvInfo {
            obs_dim, n_actions, ..
        } = self.info;
        for i in 0..self.agents.len() {
            let agent = self.agents[i].as_str();
            // An agent the observations still include (the last step's included) is active.
            let present = obs.get_item(agent).ok();
            let active = present.is_some();
            // (features, mask) of an active agent, read before anything is written.
            let read = match present.filter(|_| active) {
                None => None,
                Some(o) => {
                    let mut mask: Option<Bound<'_, PyAny>> = None;
                    let features =
                        if o.is_instance_of::<PyDict>() && o.get_item("observation").is_ok() {
                            mask = o.get_item("action_mask").ok();
                            o.get_item("observation")?
                        } else {
                            o
                        };
                    if mask.is_none() {
                        mask = infos
                            .get_item(agent)
                            .and_then(|info| info.get_item("action_mask"))
                            .ok();
                    }
                    let flat = self.flat_f32(py, &features)?;
                    if flat.len() != self.obs_dims[i] {
                        return Err(PyValueError::new_err(format!(
                            "agent {agent}: observation has {} values, its observation_space {}",
                            flat.len(),
                            self.obs_dims[i]
                        )));
                    }
                    let bits = mask.map(|m| self.flat_f32(py, &m)).transpose()?;
                    Some((flat, bits))
                }
            };
            let k = self.agent_actions[i];
            let o_out = &mut self.obs[i * obs_dim..(i + 1) * obs_dim];
            let m_out = &mut self.avail[i * n_actions..(i + 1) * n_actions];
            o_out.fill(0.0);
            m_out.fill(false);
            self.active[i] = active;
            let Some((flat, bits)) = read else {
                m_out[0] = true; // an agent that left observes zeros and may only take action 0
                continue;
            };
            o_out[..flat.len()].copy_from_slice(&flat);
            match bits {
                Some(bits) => {
                    if bits.len() != k {
                        return Err(PyValueError::new_err(format!(
                            "agent {agent}: action_mask has {} entries, the action space {k}",
                            bits.len()
                        )));
                    }
                    for (m, b) in m_out.iter_mut().zip(bits) {
                        *m = b != 0.0;
                    }
                    if !m_out.iter().any(|&m| m) {
                        return Err(PyValueError::new_err(format!(
                            "agent {agent}: action_mask allows no action"
                        )));
                    }
                }
                None => m_out[..k].fill(true),
            }
        }
        self.state = if self.has_state {
            let s = self.env.bind(py).call_method0("state")?;
            let s = self.flat_f32(py, &s)?;
            if s.len() != self.info.state_dim {
                return Err(PyValueError::new_err(format!(
                    "state() has {} values, {} at the first reset",
                    s.len(),
                    self.info.state_dim
                )));
            }
            s
        } else {
            self.obs.clone()
        };
        Ok(())
    }

    fn step_py(&mut self, py: Python<'_>, actions: &[usize]) -> PyResult<Step> {
        // Only the agents still in `env.agents` act.
        let live: Vec<String> = self.env.bind(py).getattr("agents")?.extract()?;
        let joint = PyDict::new(py);
        for (i, agent) in self.agents.iter().enumerate() {
            if live.contains(agent) {
                joint.set_item(agent, actions[i])?;
            }
        }
        let out = self.env.bind(py).call_method1("step", (joint,))?;
        let out = out.cast::<PyTuple>().map_err(|_| {
            PyValueError::new_err(
                "step() must return (observations, rewards, terminations, truncations, infos)",
            )
        })?;
        if out.len() != 5 {
            return Err(PyValueError::new_err(
                "step() must return (observations, rewards, terminations, truncations, infos)",
            ));
        }
        let (obs, rewards, terms, truncs, infos) = (
            out.get_item(0)?,
            out.get_item(1)?,
            out.get_item(2)?,
            out.get_item(3)?,
            out.get_item(4)?,
        );
        let flag = |d: &Bound<'_, PyAny>, agent: &str| -> PyResult<bool> {
            match d.get_item(agent) {
                Ok(v) => v.is_truthy(),
                Err(_) => Ok(false),
            }
        };
        let (mut reward, mut reported) = (0.0f64, 0usize);
        let (mut any_term, mut any_trunc, mut won) = (false, false, false);
        let mut finished = true;
        for agent in &self.agents {
            if let Ok(r) = rewards.get_item(agent) {
                reward += r.extract::<f64>()?;
                reported += 1;
            }
            let (term, trunc) = (flag(&terms, agent)?, flag(&truncs, agent)?);
            any_term |= term;
            any_trunc |= trunc;
            if let Ok(info) = infos.get_item(agent) {
                won |= info
                    .get_item("battle_won")
                    .map_or(Ok(false), |w| w.is_truthy())?;
            }
            finished &= !live.contains(agent) || term || trunc;
        }
        if self.options.team_reward == TeamReward::Mean && reported > 0 {
            reward /= reported as f64;
        }
        self.t += 1;
        let remaining = self.env.bind(py).getattr("agents")?.len()?;
        let finished = finished || remaining == 0;
        let at_limit = self.t >= self.info.episode_limit;
        self.observe(py, &obs, &infos)?;
        let terminated = finished && (any_term || !any_trunc);
        let truncated = !terminated && (finished || at_limit);
        self.over = terminated || truncated;
        let dead = self.active.iter().filter(|&&a| !a).count();
        Ok(Step {
            reward: reward as f32,
            terminated,
            truncated,
            info: StepInfo {
                battle_won: won,
                dead_allies: dead,
                dead_enemies: 0,
            },
        })
    }

    /// A Python exception as the trait's error; the exception itself goes to the slot.
    fn external(&self, py: Python<'_>, e: PyErr) -> EnvError {
        let message = e.to_string();
        if let Ok(mut slot) = self.errors.lock() {
            slot.get_or_insert_with(|| e.clone_ref(py));
        }
        EnvError::External {
            env: self.options.name.clone(),
            message,
        }
    }

    fn check_pending(&self) -> Result<(), EnvError> {
        match &self.pending {
            Some(message) => Err(EnvError::External {
                env: self.options.name.clone(),
                message: message.clone(),
            }),
            None => Ok(()),
        }
    }
}

impl MultiAgentEnv for PettingZooEnv {
    fn info(&self) -> EnvInfo {
        self.info
    }

    fn reset(&mut self, seed: u64) {
        self.pending = Python::attach(|py| {
            let (obs, infos) = self.reset_py(py, seed)?;
            self.observe(py, &obs, &infos)
        })
        .err()
        .map(|e| Python::attach(|py| self.external(py, e)).to_string());
        self.t = 0;
        self.over = self.pending.is_some();
    }

    fn step(&mut self, actions: &[usize]) -> Result<Step, EnvError> {
        self.check_pending()?;
        let EnvInfo {
            n_agents,
            n_actions,
            ..
        } = self.info;
        if self.over {
            return Err(EnvError::EpisodeOver);
        }
        envs::env::check_joint_action(actions, n_agents, n_actions, |agent, action| {
            self.avail[agent * n_actions + action]
        })?;
        Python::attach(|py| self.step_py(py, actions).map_err(|e| self.external(py, e)))
    }

    fn obs_agent(&self, agent: usize, out: &mut [f32]) -> Result<(), EnvError> {
        self.check_pending()?;
        let d = self.info.obs_dim;
        check_agent(agent, self.info.n_agents)?;
        envs::env::check_len("obs_agent", d, out.len())?;
        out.copy_from_slice(&self.obs[agent * d..(agent + 1) * d]);
        Ok(())
    }

    fn state(&self, out: &mut [f32]) -> Result<(), EnvError> {
        self.check_pending()?;
        envs::env::check_len("state", self.info.state_dim, out.len())?;
        out.copy_from_slice(&self.state);
        Ok(())
    }

    fn avail_actions_agent(&self, agent: usize, out: &mut [bool]) -> Result<(), EnvError> {
        self.check_pending()?;
        let k = self.info.n_actions;
        check_agent(agent, self.info.n_agents)?;
        envs::env::check_len("avail_actions_agent", k, out.len())?;
        out.copy_from_slice(&self.avail[agent * k..(agent + 1) * k]);
        Ok(())
    }

    fn name(&self) -> &str {
        &self.options.name
    }
}

fn check_agent(agent: usize, n_agents: usize) -> Result<(), EnvError> {
    if agent < n_agents {
        Ok(())
    } else {
        Err(EnvError::AgentOutOfRange { agent, n_agents })
    }
}
