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
    Setup(#[from] trainer::setup::SetupError),
    /// A recording could not be read.
    #[error(transparent)]
    Recording(#[from] trainer::recording::RecordingError),
    /// The runtime's quantiser refused the model.
    #[error("cannot quantise to int8: {0}")]
    Quantize(runtime::WriteError),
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
}
