//! A trained run's checkpoint → the deployable model.

use std::path::Path;

use burn::module::Module;
use trainer::deploy::DeployModel;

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
    let run = trainer::load_run(run_dir, t)?;
    let learner = &run.learner;
    let online = learner.online();
    let model = DeployModel::from_agent(&online.agent, &run.spec)?;
    let total = online.num_params();
    let summary = ExportSummary {
        checkpoint: run.checkpoint_t,
        kept_parameters: model.parameter_count(),
        dropped_parameters: total - online.agent.num_params(),
        dropped_target_parameters: learner.target().num_params(),
    };
    Ok((model, summary))
}
