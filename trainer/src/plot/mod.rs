//! Figures as SVG (text is left to the viewer's fonts, so nothing needs system fonts here).
//!
//! - [`attention`]: APS's partner-selection heat maps beside the unit positions (paper Fig. 6).
//! - [`curves`]: learning curves, median across seeds with a 25–75% band (paper Fig. 2).
//! - [`scores`]: IQM bars with bootstrap intervals (Fig. 4) and λ sensitivity (Fig. 5).

pub mod attention;
pub mod curves;
pub mod scores;

use std::path::PathBuf;

/// Drawing a figure failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// Reading the attention recording failed.
    #[error(transparent)]
    Recording(#[from] crate::recording::RecordingError),
    /// A run directory's files could not be read.
    #[error("{path}: {message}")]
    Run {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Nothing to draw.
    #[error("nothing to plot: {0}")]
    Empty(String),
    /// A requested step is not in the recording.
    #[error("episode {episode} has no step {t} (it has steps 0..={last})")]
    NoSuchStep {
        /// The episode.
        episode: u64,
        /// The missing step.
        t: u64,
        /// Its last step.
        last: u64,
    },
    /// The SVG backend failed.
    #[error("drawing {path}: {message}")]
    Draw {
        /// The output file.
        path: PathBuf,
        /// The backend's message.
        message: String,
    },
}

/// Wraps a plotters error with the output path.
fn draw_err<E: std::fmt::Display>(path: &std::path::Path) -> impl Fn(E) -> PlotError + '_ {
    move |e| PlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}
