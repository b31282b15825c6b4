//! Training on a user's PettingZoo environment: `train`, `resume` and `export_weights`, the
//! trainer's own loop, run directory and export behind three functions.
//!
//! The training runs with the GIL released; the environments take it for each call (see
//! [`crate::pettingzoo`]), so the trainer's actor thread and the learner overlap as they do on
//! our simulators, and Ctrl-C (a `KeyboardInterrupt` raised inside the env) stops the run,
//! which `resume` continues from its last checkpoint.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyString};

use trainer::setup::EnvSource;
use trainer::training::{Progress, RunSummary, TrainError};
use trainer::{Algo, Config};

use crate::pettingzoo::{AdapterOptions, ErrorSlot, PettingZooEnv, TeamReward};

/// `key=value` for [`Config::set`] from a Python keyword argument.
fn assignment(key: &str, value: &Bound<'_, PyAny>) -> PyResult<String> {
    let text = if value.is_instance_of::<PyBool>() {
        value.extract::<bool>()?.to_string()
    } else if value.is_instance_of::<PyInt>() {
        value.extract::<i64>()?.to_string()
    } else if value.is_instance_of::<PyFloat>() {
        format!("{:?}", value.extract::<f64>()?)
    } else if value.is_instance_of::<PyString>() {
        serde_json::to_string(&value.extract::<String>()?).expect("strings serialise")
    } else {
        return Err(PyValueError::new_err(format!(
            "config key {key}: expected a bool, int, float or str"
        )));
    };
    Ok(format!("{key}={text}"))
}

/// A run name from the env's `metadata["name"]`: what `Config::validate` accepts.
fn env_name(py: Python<'_>, env_fn: &Py<PyAny>) -> PyResult<String> {
    let env = env_fn.bind(py).call0()?;
    let raw: String = env
        .getattr("metadata")
        .and_then(|m| m.get_item("name"))
        .and_then(|n| n.extract())
        .unwrap_or_else(|_| "pettingzoo".into());
    let name: String = raw
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "_-.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    Ok(name.trim_start_matches('.').to_string())
}

/// The trainer's source of environments: `env_fn()` wrapped, every env sharing one error
/// slot. One env is built here first, so its errors are Python exceptions raised before a run
/// directory exists.
fn env_source(
    py: Python<'_>,
    env_fn: Py<PyAny>,
    options: AdapterOptions,
    errors: ErrorSlot,
) -> PyResult<EnvSource> {
    PettingZooEnv::new(py, &env_fn, options.clone(), errors.clone())?;
    Ok(EnvSource::Custom(Arc::new(move || {
        Python::attach(|py| {
            PettingZooEnv::new(py, &env_fn, options.clone(), errors.clone())
                .map(|env| Box::new(env) as Box<dyn envs::MultiAgentEnv>)
                .map_err(|e| envs::EnvError::External {
                    env: options.name.clone(),
                    message: e.to_string(),
                })
        })
    })))
}

/// The summary as a dict.
fn summary_dict<'py>(py: Python<'py>, s: &RunSummary) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("run_dir", s.run_dir.display().to_string())?;
    d.set_item("t_env", s.t_env)?;
    d.set_item("wall_s", s.wall_s)?;
    d.set_item("last_test_win", s.last_test_win)?;
    d.set_item("final_test_win", s.final_test_win)?;
    Ok(d)
}

/// Runs `body` with the GIL released, calling `progress(dict)` at most once a second; the
/// environment's own exception (the first one) is re-raised as it was.
fn run_released(
    py: Python<'_>,
    errors: &ErrorSlot,
    progress: Option<Py<PyAny>>,
    body: impl FnOnce(&mut dyn FnMut(&Progress)) -> Result<RunSummary, TrainError> + Send,
) -> PyResult<RunSummary> {
    let callback_error: Mutex<Option<PyErr>> = Mutex::new(None);
    let result = py.detach(|| {
        let mut last = Instant::now();
        let mut on_progress = |p: &Progress| {
            let Some(cb) = &progress else { return };
            if last.elapsed().as_secs_f64() < 1.0 && p.t_env < p.t_max {
                return;
            }
            last = Instant::now();
            Python::attach(|py| {
                let d = PyDict::new(py);
                let called = (|| {
                    d.set_item("t_env", p.t_env)?;
                    d.set_item("t_max", p.t_max)?;
                    d.set_item("steps_per_s", p.steps_per_s)?;
                    d.set_item("last_test_win", p.last_test_win)?;
                    d.set_item("epsilon", p.epsilon)?;
                    cb.bind(py).call1((d,)).map(|_| ())
                })();
                if let Err(e) = called {
                    if let Ok(mut slot) = callback_error.lock() {
                        slot.get_or_insert(e);
                    }
                }
            });
        };
        body(&mut on_progress)
    });
    if let Some(e) = callback_error.lock().ok().and_then(|mut s| s.take()) {
        return Err(e);
    }
    result.map_err(|e| match errors.lock().ok().and_then(|mut s| s.take()) {
        Some(original) => original,
        None => PyRuntimeError::new_err(e.to_string()),
    })
}

/// `train(env_fn, *, algo="aps", t_max=200_000, seed=0, runs_dir=PathBuf::from("runs"), name=None,
/// episode_limit=None, team_reward="sum", progress=None, **config) -> dict`
///
/// Trains `algo` on the PettingZoo `ParallelEnv`s `env_fn()` builds (or, given a map name
/// such as `"3m"`, on our simulator with its preset), with the trainer's loop, and returns
/// `{run_dir, t_env, wall_s, last_test_win, final_test_win}`. `config` keys are the trainer's
/// config keys (`batch_size=32`, `lr=5e-4`, …); the base is `trainer run`'s (batch 32).
#[pyfunction]
#[pyo3(signature = (
    env_fn, *, algo="aps", t_max=200_000, seed=0, runs_dir=PathBuf::from("runs"), name=None,
    episode_limit=None, team_reward="sum", progress=None, **config
))]
#[allow(clippy::too_many_arguments)]
pub fn train<'py>(
    py: Python<'py>,
    env_fn: Py<PyAny>,
    algo: &str,
    t_max: u64,
    seed: u64,
    runs_dir: PathBuf,
    name: Option<String>,
    episode_limit: Option<usize>,
    team_reward: &str,
    progress: Option<Py<PyAny>>,
    config: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let bad = |e: trainer::config::ConfigError| PyValueError::new_err(e.to_string());
    // A map name trains on our own simulator, with its preset, as `trainer run --map` does.
    let map: Option<String> = env_fn.bind(py).extract().ok();
    let mut cfg = Config::quickstart();
    cfg.map = match (&map, name) {
        (Some(map), _) => {
            envs::make(map).map_err(|e| PyValueError::new_err(e.to_string()))?;
            map.clone()
        }
        (None, Some(n)) => n,
        (None, None) => env_name(py, &env_fn)?,
    };
    if let Some(preset) = map.as_deref().and_then(trainer::presets::for_map) {
        trainer::presets::apply(&mut cfg, &preset).map_err(bad)?;
    }
    cfg.algo = Algo::parse(algo).map_err(bad)?;
    cfg.t_max = t_max;
    cfg.seed = seed;
    for (k, v) in config.into_iter().flatten() {
        let key: String = k.extract()?;
        cfg.set(&assignment(&key, &v)?).map_err(bad)?;
    }
    cfg.validate().map_err(bad)?;
    let errors = ErrorSlot::default();
    let source = match map {
        Some(_) => EnvSource::Registry,
        None => {
            let options = AdapterOptions {
                name: cfg.map.clone(),
                episode_limit,
                team_reward: TeamReward::parse(team_reward)?,
            };
            env_source(py, env_fn, options, errors.clone())?
        }
    };
    let summary = run_released(py, &errors, progress, move |on_progress| {
        trainer::training::train_with(cfg, &runs_dir, source, on_progress)
    })?;
    summary_dict(py, &summary)
}

/// `resume(env_fn, run_dir, *, t_max=None, episode_limit=None, team_reward="sum",
/// progress=None) -> dict`: continues a run `train` started (same env or map name, same
/// options) from its last checkpoint, optionally to a new `t_max`.
#[pyfunction]
#[pyo3(signature = (
    env_fn, run_dir, *, t_max=None, episode_limit=None, team_reward="sum", progress=None
))]
pub fn resume<'py>(
    py: Python<'py>,
    env_fn: Py<PyAny>,
    run_dir: PathBuf,
    t_max: Option<u64>,
    episode_limit: Option<usize>,
    team_reward: &str,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let cfg = Config::from_file(&run_dir.join("config.toml"))
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    let errors = ErrorSlot::default();
    let source = if env_fn.bind(py).extract::<String>().is_ok() {
        EnvSource::Registry
    } else {
        let options = AdapterOptions {
            name: cfg.map,
            episode_limit,
            team_reward: TeamReward::parse(team_reward)?,
        };
        env_source(py, env_fn, options, errors.clone())?
    };
    let summary = run_released(py, &errors, progress, move |on_progress| {
        trainer::training::resume_with(&run_dir, t_max, source, on_progress)
    })?;
    summary_dict(py, &summary)
}

/// `export_weights(run_dir, to) -> dict`: the last checkpoint's execution path (GRU agent and
/// intention encoder) as the runtime's `weights.bin`, for `Policy.load`; returns
/// `{bytes, parameters}`. Needs only the run directory.
#[pyfunction]
pub fn export_weights<'py>(
    py: Python<'py>,
    run_dir: PathBuf,
    to: PathBuf,
) -> PyResult<Bound<'py, PyDict>> {
    let exported = py
        .detach(|| trainer::deploy::export_run(&run_dir, &to))
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    let d = PyDict::new(py);
    d.set_item("bytes", exported.bytes)?;
    d.set_item("parameters", exported.parameters)?;
    Ok(d)
}
