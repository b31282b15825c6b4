//! Errors of the exporter.

use std::path::PathBuf;

/// Everything that can go wrong while exporting.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// Converting the model failed (the runtime's writer or loader refused it).
    #[error(transparent)]
    Deploy(#[from] trainer::deploy::DeployError),
    /// The run directory or its checkpoint could not be loaded.
    #[error(transparent)]
    Train(#[from] trainer::training::TrainError),
    /// The ONNX protobuf could not be encoded.
    #[error("cannot encode the ONNX model: {0}")]
    Onnx(#[from] protobuf::Error),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A recording line is malformed.
    #[error("{path}:{line}: {reason}")]
    Record {
        /// The recording.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
}
