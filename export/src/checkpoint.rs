//! A trained run's checkpoint → the deployable model.

use std::path::Path;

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
    /// encoder; for MAPPO / IPPO the critic).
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
    let model = DeployModel::from_agent(&run.acting_agent(), &run.spec)?;
    let counts = run.learner.parameter_counts();
    let summary = ExportSummary {
        checkpoint: run.checkpoint_t,
        kept_parameters: model.parameter_count(),
        dropped_parameters: counts.online - counts.agent,
        dropped_target_parameters: counts.target,
    };
    Ok((model, summary))
}
