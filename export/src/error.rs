//! Errors of the exporter.

use std::path::PathBuf;

/// Everything that can go wrong while exporting.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// The runtime's writer refused the tensors.
    #[error("cannot write the weights file: {0}")]
    Write(#[from] runtime::WriteError),
    /// The runtime's loader refused a weights file.
    #[error("invalid weights file: {0}")]
    Load(#[from] runtime::LoadError),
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
