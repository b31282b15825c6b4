//! A learner's networks and optimizer as burn record files (`*.bpk`) in a checkpoint
//! directory.

use std::path::Path;

use burn::module::Module;

use super::{PpoLearner, QLearner, QNetworks};

/// burn could not save or load a module or optimizer record.
#[derive(Debug, thiserror::Error)]
#[error("{what} {path}: {message}")]
pub struct ModuleFileError {
    /// `save` or `load`.
    pub what: &'static str,
    /// File.
    pub path: String,
    /// burn's message.
    pub message: String,
}

pub(crate) fn save_module<M: Module>(module: M, path: &Path) -> Result<(), ModuleFileError> {
    module.save_file(path).map_err(|e| ModuleFileError {
        what: "save",
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

pub(crate) fn load_module<M: Module>(template: M, path: &Path) -> Result<M, ModuleFileError> {
    template.try_load_file(path).map_err(|e| ModuleFileError {
        what: "load",
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

fn save_networks(nets: &QNetworks, dir: &Path, prefix: &str) -> Result<(), ModuleFileError> {
    save_module(nets.agent.clone(), &dir.join(format!("{prefix}agent.bpk")))?;
    if let Some(mixer) = &nets.mixer {
        save_module(mixer.clone(), &dir.join(format!("{prefix}mixer.bpk")))?;
    }
    if let Some(qplex) = &nets.qplex {
        save_module(qplex.clone(), &dir.join(format!("{prefix}qplex.bpk")))?;
    }
    if let Some(aps) = &nets.aps {
        save_module(aps.clone(), &dir.join(format!("{prefix}aps.bpk")))?;
    }
    Ok(())
}

fn load_networks(
    template: &QNetworks,
    dir: &Path,
    prefix: &str,
) -> Result<QNetworks, ModuleFileError> {
    let agent = load_module(
        template.agent.clone(),
        &dir.join(format!("{prefix}agent.bpk")),
    )?;
    let mixer = match &template.mixer {
        Some(m) => Some(load_module(
            m.clone(),
            &dir.join(format!("{prefix}mixer.bpk")),
        )?),
        None => None,
    };
    let qplex = match &template.qplex {
        Some(m) => Some(load_module(
            m.clone(),
            &dir.join(format!("{prefix}qplex.bpk")),
        )?),
        None => None,
    };
    let aps = match &template.aps {
        Some(m) => Some(load_module(
            m.clone(),
            &dir.join(format!("{prefix}aps.bpk")),
        )?),
        None => None,
    };
    Ok(QNetworks {
        agent,
        mixer,
        qplex,
        aps,
    })
}

/// Adam's state as `optimizer.bpk` in `dir`.
fn save_optimizer(optim: &burn::optim::ModuleOptimizer, dir: &Path) -> Result<(), ModuleFileError> {
    let path = dir.join("optimizer.bpk");
    optim.save(&path).map_err(|e| ModuleFileError {
        what: "save",
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// `fresh` with the state [`save_optimizer`] wrote into `dir`.
fn load_optimizer(
    fresh: burn::optim::ModuleOptimizer,
    dir: &Path,
) -> Result<burn::optim::ModuleOptimizer, ModuleFileError> {
    let path = dir.join("optimizer.bpk");
    fresh.load(&path).map_err(|e| ModuleFileError {
        what: "load",
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// A Q-learner's part of a checkpoint: online and target networks and Adam's state.
pub(crate) fn save_q_learner(learner: &QLearner, dir: &Path) -> Result<(), ModuleFileError> {
    save_networks(learner.online(), dir, "")?;
    save_networks(learner.target(), dir, "target_")?;
    save_optimizer(learner.optimizer(), dir)
}

/// Loads what [`save_q_learner`] wrote into `learner`.
pub(crate) fn load_q_learner(dir: &Path, learner: &mut QLearner) -> Result<(), ModuleFileError> {
    let online = load_networks(learner.online(), dir, "")?;
    let target = load_networks(learner.target(), dir, "target_")?;
    let optim = load_optimizer(learner.fresh_optimizer(), dir)?;
    learner.restore(online, target, optim);
    Ok(())
}

/// A PPO learner's part of a checkpoint: the actor as `agent.bpk` (what `export` reads, as for
/// the Q-learners), the critic as `critic.bpk`, and Adam's state.
pub(crate) fn save_ppo_learner(learner: &PpoLearner, dir: &Path) -> Result<(), ModuleFileError> {
    let nets = learner.networks();
    save_module(nets.actor.clone(), &dir.join("agent.bpk"))?;
    save_module(nets.critic.clone(), &dir.join("critic.bpk"))?;
    save_optimizer(learner.optimizer(), dir)
}

/// Loads what [`save_ppo_learner`] wrote into `learner`.
pub(crate) fn load_ppo_learner(
    dir: &Path,
    learner: &mut PpoLearner,
) -> Result<(), ModuleFileError> {
    let template = learner.networks();
    let actor = load_module(template.actor.clone(), &dir.join("agent.bpk"))?;
    let critic = load_module(template.critic.clone(), &dir.join("critic.bpk"))?;
    let optim = load_optimizer(learner.fresh_optimizer(), dir)?;
    learner.restore(super::PpoNetworks { actor, critic }, optim);
    Ok(())
}
