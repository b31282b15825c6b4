//! Errors of the two phases: loading a weights file ([`LoadError`]) and taking a decision
//! ([`ActError`]).
//!
//! Both are flat, `Copy`, `#[non_exhaustive]` enums whose variant names say what went wrong and
//! whose fields carry the context (the value found, the value expected). Nothing in this crate
//! panics on bad input: every fault in a file or in the arguments of a call ends up here.

use core::fmt;

use crate::format::{NumericKind, Shape, TensorId};

/// A weights file that [`Policy::from_bytes`](crate::Policy::from_bytes) refused.
///
/// The checks run in this order, so a file with several faults reports the first:
/// length of the fixed preamble, magic, version, declared total length, checksum, header
/// decoding, numeric kind, dimensions, tensor table, tensor section size, finite weights.
#[cfg_attr(feature = "ufmt", derive(ufmt::derive::uDebug))]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum LoadError {
    /// The slice ends before the data the file declares (or before the fixed preamble).
    Truncated {
        /// Bytes the file needs.
        needed: usize,
        /// Bytes the slice has.
        available: usize,
    },
    /// The slice is longer than the total length the preamble declares.
    TrailingBytes {
        /// Bytes the file declares.
        expected: usize,
        /// Bytes the slice has.
        actual: usize,
    },
    /// The first four bytes are not [`MAGIC`](crate::format::MAGIC).
    BadMagic {
        /// The four bytes found.
        found: [u8; 4],
    },
    /// The format version is not the one this runtime reads.
    UnsupportedVersion {
        /// Version in the file.
        found: u16,
        /// Version this runtime reads ([`FORMAT_VERSION`](crate::format::FORMAT_VERSION)).
        supported: u16,
    },
    /// The CRC-32 stored in the preamble does not match the file's contents.
    BadChecksum {
        /// Checksum stored in the file.
        stored: u32,
        /// Checksum computed over the file.
        computed: u32,
    },
    /// The postcard-encoded header could not be decoded (a checksum-valid but ill-formed file,
    /// e.g. from a buggy exporter).
    MalformedHeader,
    /// The numeric kind is not one this build executes (0 = f32 and 1 = int8 are known).
    UnsupportedNumericKind {
        /// The raw kind byte found in the header.
        found: u8,
    },
    /// A model dimension is zero or above [`MAX_DIM`](crate::format::MAX_DIM).
    InvalidDimension {
        /// Which dimension.
        dim: Dim,
        /// Its value in the header.
        value: u32,
    },
    /// The tensor table lists a different tensor at this position than the model needs.
    UnexpectedTensor {
        /// Position in the tensor table.
        index: usize,
        /// Tensor the model needs there (`None`: the table should have ended).
        expected: Option<TensorId>,
        /// Raw id found there (`None`: the table ended early).
        found: Option<u8>,
    },
    /// A tensor's shape does not match the model dimensions in the header.
    ShapeMismatch {
        /// Which tensor.
        tensor: TensorId,
        /// Shape the dimensions imply.
        expected: Shape,
        /// Shape the tensor table declares.
        actual: Shape,
    },
    /// The tensor section's length disagrees with the tensor table.
    SizeMismatch {
        /// Total file length the header and tensor table imply.
        expected: usize,
        /// Total file length declared in the preamble.
        actual: usize,
    },
    /// A weight is NaN or infinite.
    NonFiniteWeight {
        /// Which tensor.
        tensor: TensorId,
        /// Element index inside the tensor (row-major).
        index: usize,
    },
    /// An int8 layer has more columns than its `i32` row sums can hold without overflow.
    IntegerRange {
        /// Which tensor.
        tensor: TensorId,
        /// Its columns.
        cols: usize,
        /// The limit ([`MAX_INT8_COLS`](crate::fixed::MAX_INT8_COLS)).
        max: usize,
    },
    /// An int8 row's requantisation pair is out of range (`m < 0` or `shift ∉ 1..=62`) or its
    /// padding is not zero.
    InvalidQuantization {
        /// Which tensor.
        tensor: TensorId,
        /// The row.
        row: usize,
    },
    /// The storage given to [`Policy::with_column_storage`](crate::Policy::with_column_storage)
    /// is shorter than [`Policy::column_storage_len`](crate::Policy::column_storage_len).
    ColumnStorageTooShort {
        /// f32 elements needed.
        needed: usize,
        /// f32 elements given.
        actual: usize,
    },
    /// The storage given to
    /// [`Policy::with_filled_column_storage`](crate::Policy::with_filled_column_storage) is
    /// not the transposed weights of this policy.
    ColumnStorageMismatch {
        /// The first element that differs.
        index: usize,
    },
}

/// A model dimension named in [`LoadError::InvalidDimension`] and [`ActError`] context.
#[cfg_attr(feature = "ufmt", derive(ufmt::derive::uDebug))]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Dim {
    /// Observation length `d_o`.
    Obs,
    /// Number of actions.
    Actions,
    /// Number of agents.
    Agents,
    /// GRU hidden width `d_h`.
    Hidden,
    /// Intention-embedding width `d_e`.
    Embed,
}

/// A call to [`Policy::act`](crate::Policy::act) that was refused; the state is left untouched.
#[cfg_attr(feature = "ufmt", derive(ufmt::derive::uDebug))]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ActError {
    /// `obs.len()` differs from the model's observation length.
    ObservationLength {
        /// The model's `d_o`.
        expected: usize,
        /// `obs.len()`.
        actual: usize,
    },
    /// An observation entry is NaN or infinite.
    NonFiniteObservation {
        /// Index of the first such entry.
        index: usize,
    },
    /// `avail.len()` differs from the number of actions.
    MaskLength {
        /// The model's number of actions.
        expected: usize,
        /// `avail.len()`.
        actual: usize,
    },
    /// No action is available in the mask.
    NoAvailableAction,
    /// `agent_id` is not below the model's number of agents.
    AgentIdOutOfRange {
        /// The id passed.
        agent_id: usize,
        /// The model's number of agents.
        n_agents: usize,
    },
    /// `last_action` is not below the number of actions.
    LastActionOutOfRange {
        /// The action passed.
        action: usize,
        /// The model's number of actions.
        n_actions: usize,
    },
    /// The state was made for a different hidden width than this policy's `d_h`.
    StateMismatch {
        /// The policy's `d_h`.
        expected: usize,
        /// The state's width.
        actual: usize,
    },
    /// The state's compile-time capacity `H` is below a layer width of this policy.
    StateCapacity {
        /// Which width (`Hidden` or `Embed`).
        dim: Dim,
        /// The width needed.
        needed: usize,
        /// The capacity `H`.
        capacity: usize,
    },
    /// The Q-value output buffer is shorter than the number of actions.
    QBufferTooShort {
        /// The model's number of actions.
        needed: usize,
        /// The buffer's length.
        actual: usize,
    },
    /// Every available action has a NaN Q-value (cannot happen with finite weights and
    /// observations unless sums overflow).
    NonFiniteQ,
    /// The call or the state is for another numeric kind than the policy's (an integer-path
    /// call on an f32 policy, or a state made for a policy of the other kind).
    NumericKindMismatch {
        /// The policy's kind.
        policy: NumericKind,
        /// The kind of the call or state.
        requested: NumericKind,
    },
    /// A batch array of [`Policy::act_batch`](crate::Policy::act_batch) has the wrong length
    /// for the batch size `N = states.len()`.
    BatchLength {
        /// Which array.
        part: BatchPart,
        /// Its required length (`N`, or `N` × the row width).
        expected: usize,
        /// Its length.
        actual: usize,
    },
}

/// An array of a batched call ([`Policy::act_batch`](crate::Policy::act_batch)).
#[cfg_attr(feature = "ufmt", derive(ufmt::derive::uDebug))]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum BatchPart {
    /// `agent_ids`, `N` entries.
    AgentIds,
    /// `obs`, `N × d_o` entries.
    Observations,
    /// `avail`, `N × n_actions` entries.
    Masks,
    /// `last_actions`, `N` entries.
    LastActions,
    /// `actions` (output), `N` entries.
    Actions,
    /// `q_values` (output), `N × n_actions` entries.
    QValues,
}

/// A refused batched call ([`Policy::act_batch`](crate::Policy::act_batch)): which agent (batch
/// index) and why. `agent` is `None` for an array of the wrong length
/// ([`ActError::BatchLength`]).
#[cfg_attr(feature = "ufmt", derive(ufmt::derive::uDebug))]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchError {
    /// The batch index of the refused agent (`None`: the whole batch's shape).
    pub agent: Option<usize>,
    /// The reason, as a single [`Policy::act`](crate::Policy::act) would give it.
    pub error: ActError,
}

impl fmt::Display for BatchPart {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            BatchPart::AgentIds => "agent_ids",
            BatchPart::Observations => "obs",
            BatchPart::Masks => "avail",
            BatchPart::LastActions => "last_actions",
            BatchPart::Actions => "actions",
            BatchPart::QValues => "q_values",
        })
    }
}

impl fmt::Display for BatchError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.agent {
            Some(agent) => write!(f, "batch agent {agent}: {}", self.error),
            None => write!(f, "batch: {}", self.error),
        }
    }
}

impl fmt::Display for Dim {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Dim::Obs => "observation length",
            Dim::Actions => "number of actions",
            Dim::Agents => "number of agents",
            Dim::Hidden => "hidden width d_h",
            Dim::Embed => "embedding width d_e",
        })
    }
}

impl fmt::Display for LoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            LoadError::Truncated { needed, available } => {
                write!(
                    f,
                    "truncated weights: need {needed} bytes, have {available}"
                )
            }
            LoadError::TrailingBytes { expected, actual } => {
                write!(
                    f,
                    "trailing bytes: file declares {expected} bytes, slice has {actual}"
                )
            }
            LoadError::BadMagic { found } => write!(f, "bad magic {found:02x?}, expected \"APSW\""),
            LoadError::UnsupportedVersion { found, supported } => {
                write!(
                    f,
                    "unsupported format version {found} (this runtime reads {supported})"
                )
            }
            LoadError::BadChecksum { stored, computed } => {
                write!(
                    f,
                    "bad checksum: stored {stored:#010x}, computed {computed:#010x}"
                )
            }
            LoadError::MalformedHeader => f.write_str("malformed header"),
            LoadError::ColumnStorageTooShort { needed, actual } => write!(
                f,
                "column storage too short: {needed} f32 elements needed, {actual} given"
            ),
            LoadError::ColumnStorageMismatch { index } => write!(
                f,
                "column storage is not this policy's transposed weights (element {index} differs)"
            ),
            LoadError::UnsupportedNumericKind { found } => {
                write!(f, "unsupported numeric kind {found}")
            }
            LoadError::InvalidDimension { dim, value } => write!(f, "invalid {dim}: {value}"),
            LoadError::UnexpectedTensor {
                index,
                expected,
                found,
            } => write!(
                f,
                "tensor table entry {index}: expected {expected:?}, found id {found:?}"
            ),
            LoadError::ShapeMismatch {
                tensor,
                expected,
                actual,
            } => write!(
                f,
                "shape mismatch for {tensor:?}: expected {expected}, found {actual}"
            ),
            LoadError::SizeMismatch { expected, actual } => write!(
                f,
                "size mismatch: tensors imply {expected} bytes, preamble declares {actual}"
            ),
            LoadError::NonFiniteWeight { tensor, index } => {
                write!(f, "non-finite weight in {tensor:?} at element {index}")
            }
            LoadError::IntegerRange { tensor, cols, max } => write!(
                f,
                "int8 tensor {tensor:?} has {cols} columns, at most {max} fit an i32 sum"
            ),
            LoadError::InvalidQuantization { tensor, row } => write!(
                f,
                "int8 tensor {tensor:?} row {row}: invalid requantisation pair or padding"
            ),
        }
    }
}

impl fmt::Display for ActError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ActError::ObservationLength { expected, actual } => {
                write!(
                    f,
                    "observation has {actual} entries, model expects {expected}"
                )
            }
            ActError::NonFiniteObservation { index } => {
                write!(f, "observation entry {index} is not finite")
            }
            ActError::MaskLength { expected, actual } => {
                write!(
                    f,
                    "action mask has {actual} entries, model has {expected} actions"
                )
            }
            ActError::NoAvailableAction => f.write_str("no action is available"),
            ActError::AgentIdOutOfRange { agent_id, n_agents } => {
                write!(
                    f,
                    "agent id {agent_id} out of range (model has {n_agents} agents)"
                )
            }
            ActError::LastActionOutOfRange { action, n_actions } => write!(
                f,
                "last action {action} out of range (model has {n_actions} actions)"
            ),
            ActError::StateMismatch { expected, actual } => {
                write!(f, "state has hidden width {actual}, policy has {expected}")
            }
            ActError::StateCapacity {
                dim,
                needed,
                capacity,
            } => write!(f, "state capacity {capacity} below {dim} {needed}"),
            ActError::QBufferTooShort { needed, actual } => {
                write!(f, "Q buffer has {actual} entries, need {needed}")
            }
            ActError::NonFiniteQ => f.write_str("all available Q-values are NaN"),
            ActError::BatchLength {
                part,
                expected,
                actual,
            } => write!(f, "{part} has {actual} entries, the batch needs {expected}"),
            ActError::NumericKindMismatch { policy, requested } => write!(
                f,
                "numeric kind mismatch: policy is {policy:?}, call or state is {requested:?}"
            ),
        }
    }
}

impl core::error::Error for LoadError {}
impl core::error::Error for ActError {}
impl core::error::Error for BatchError {}

/// A model that [`format::write_f32`](crate::format) refused to write (the writer exists with
/// the `std` feature).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum WriteError {
    /// The spec fails the same dimension checks as a loaded file.
    Spec(LoadError),
    /// The spec's numeric kind is not `F32` (`write_f32`), or the quantiser's source file is
    /// not an f32 file.
    NumericKind,
    /// The encoder tensors are present when the spec says absent, or the reverse.
    EncoderPresence {
        /// Whether the spec has the intention encoder.
        expected: bool,
    },
    /// A tensor has the wrong number of elements.
    Length {
        /// Which tensor.
        tensor: TensorId,
        /// Elements the spec implies.
        expected: usize,
        /// Elements given.
        actual: usize,
    },
    /// A weight is NaN or infinite.
    NonFinite {
        /// Which tensor.
        tensor: TensorId,
        /// Element index.
        index: usize,
    },
    /// The header does not encode in at most 65535 bytes.
    HeaderEncoding,
    /// The file would not fit the 32-bit total-length field.
    TooLarge,
    /// A quantised value does not fit its integer type (a bias beyond ±524 288, a row scale
    /// too large for a Q31 multiplier with a shift of at least 1).
    OutOfRange {
        /// Which tensor.
        tensor: TensorId,
        /// Element (bias) or row (scale) index.
        index: usize,
    },
    /// The f32 file given to the quantiser does not load.
    Source(LoadError),
}

impl fmt::Display for WriteError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            WriteError::Spec(e) => write!(f, "invalid spec: {e}"),
            WriteError::NumericKind => {
                f.write_str("expected the f32 numeric kind (write_f32 spec or quantiser source)")
            }
            WriteError::EncoderPresence { expected } => write!(
                f,
                "intention-encoder tensors must be {} when the spec says {}",
                if expected { "given" } else { "absent" },
                if expected { "present" } else { "absent" }
            ),
            WriteError::Length {
                tensor,
                expected,
                actual,
            } => write!(
                f,
                "{tensor:?} has {actual} elements, the spec implies {expected}"
            ),
            WriteError::NonFinite { tensor, index } => {
                write!(f, "non-finite weight in {tensor:?} at element {index}")
            }
            WriteError::HeaderEncoding => f.write_str("header does not encode in 65535 bytes"),
            WriteError::TooLarge => f.write_str("file would exceed 4 GiB"),
            WriteError::OutOfRange { tensor, index } => {
                write!(
                    f,
                    "{tensor:?} element/row {index} does not fit its integer type"
                )
            }
            WriteError::Source(e) => write!(f, "source f32 file refused: {e}"),
        }
    }
}

impl core::error::Error for WriteError {}
