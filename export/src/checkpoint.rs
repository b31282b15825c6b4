//! A trained run's checkpoint → the deployable model.

use std::path::Path;

use burn::module::Module;
use trainer::deploy::DeployModel;
use trainer::run_dir::RunDir;
use trainer::training::{build_learner, input_spec, make_envs, TrainError};

use crate::error::ExportError;

/// What was kept and dropped, for the exporter's report.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ExportSummary {
    /// Checkpoint `t_env`.
    pub checkpoint: u64,
    /// Parameters kept (f_ξ, f_φ, fc1, GRU, fc2).
    pub kept_parameters: usize,
    /// Training-only parameters dropped (the mixer; for APS also the teacher and the identity
    /// encoder).
    pub dropped_parameters: usize,
    /// Parameters of the target networks, also dropped.
    pub dropped_target_parameters: usize,
}

/// The deployable model of checkpoint `t` (default: the latest) of `run_dir`, and what was
/// kept and dropped.
pub fn from_run(
    run_dir: &Path,
    t: Option<u64>,
) -> Result<(DeployModel, ExportSummary), ExportError> {
    let dir = RunDir::open(run_dir).map_err(TrainError::from)?;
    let cfg = dir.config().map_err(TrainError::from)?;
    let (t, ckpt) = dir.checkpoint(t).map_err(TrainError::from)?;
    let device = cfg.backend.device().map_err(TrainError::from)?;
    let info = make_envs(&cfg, 1)?[0].info();
    let spec = input_spec(&cfg, &info);
    let mut learner = build_learner(&cfg, &info, &device);
    trainer::checkpoint::load_into(&ckpt, &mut learner).map_err(TrainError::from)?;
    let online = learner.online();
    let model = DeployModel::from_agent(&online.agent, &spec)?;
    let total = online.num_params();
    let summary = ExportSummary {
        checkpoint: t,
        kept_parameters: model.parameter_count(),
        dropped_parameters: total - online.agent.num_params(),
        dropped_target_parameters: learner.target().num_params(),
    };
    Ok((model, summary))
}
