//! The weights format (version 1): a fixed preamble, a postcard-encoded header with the model
//! dimensions and a tensor table, and a 16-byte-aligned section of little-endian tensors that is
//! read in place (from flash) without being copied.
//!
//! # Byte layout
//!
//! | offset | size | field |
//! | --- | --- | --- |
//! | 0 | 4 | magic `b"APSW"` ([`MAGIC`]) |
//! | 4 | 2 | format version, u16 LE ([`FORMAT_VERSION`]) |
//! | 6 | 2 | header length `L`, u16 LE |
//! | 8 | 4 | total file length in bytes, u32 LE |
//! | 12 | 4 | CRC-32 (ISO-HDLC, as zlib) over bytes `0..12` then `16..total`, u32 LE |
//! | 16 | `L` | [`Header`], postcard encoding |
//! | 16 + `L` | 0–15 | zero padding to a multiple of 16 |
//! | `T = align16(16 + L)` | … | tensors in tensor-table order, row-major; f32 LE for kind 0, the int8 layout below for kind 1 |
//!
//! # Int8 tensors (numeric kind 1, [`NumericKind::Int8`])
//!
//! Same table, same shapes; only the bytes of each tensor differ ([`NumericKind::tensor_bytes`]):
//! a weight `[rows][cols]` is `rows` pairs `(m: i32, shift: i32)` (Q31 multiplier and right
//! shift of the row's requantisation, [`crate::fixed`]), then `rows` rows of `i8` (`i16` for
//! `W_hh`, id 8), each zero-padded to a multiple of 4 bytes; a bias is `rows` `i32` in Q.12.
//! Every tensor is a multiple of 4 bytes, so rows stay word aligned.
//!
//! Numeric kind 2 ([`NumericKind::Int8Compact`]) is the same layout with `W_hh` in `i8` too:
//! 12 KB less for a 3m-sized agent, and the recurrent rows run on the `i8` kernels.
//!
//! # Tensors (row-major `[out][in]`, as PyTorch's `nn.Linear.weight` / `nn.GRUCell`)
//!
//! The table must list exactly these, in this order (the first four only when the intention
//! encoder is present); biases have `cols = 1`:
//!
//! | id | tensor | shape |
//! | --- | --- | --- |
//! | 0 | `f_ξ` weight | `[d_e][d_o]` |
//! | 1 | `f_ξ` bias | `[d_e]` |
//! | 2 | `f_φ` weight | `[d_e][d_e]` |
//! | 3 | `f_φ` bias | `[d_e]` |
//! | 4 | `fc1` weight | `[d_h][d_x]`, `d_x = d_o (+ n_actions) (+ n_agents) (+ d_e)` |
//! | 5 | `fc1` bias | `[d_h]` |
//! | 6 | GRU `W_ih` (rows: r, z, n chunks) | `[3 d_h][d_h]` |
//! | 7 | GRU `b_ih` | `[3 d_h]` |
//! | 8 | GRU `W_hh` (rows: r, z, n chunks) | `[3 d_h][d_h]` |
//! | 9 | GRU `b_hh` | `[3 d_h]` |
//! | 10 | `fc2` weight | `[n_actions][d_h]` |
//! | 11 | `fc2` bias | `[n_actions]` |
//!
//! burn stores `Linear` weights as `[in][out]`: an exporter transposes them.
//!
//! The checks on load are listed on [`LoadError`].

use serde::{Deserialize, Serialize};

use crate::error::{Dim, LoadError};
use crate::fixed;

/// First four bytes of every weights file.
pub const MAGIC: [u8; 4] = *b"APSW";
/// The format version this runtime reads and writes.
pub const FORMAT_VERSION: u16 = 1;
/// Length of the fixed preamble (magic, version, header length, total length, checksum).
pub const PREAMBLE_LEN: usize = 16;
/// Alignment of the tensor section relative to the start of the file.
pub const TENSOR_ALIGN: usize = 16;
/// Largest accepted value of any model dimension.
pub const MAX_DIM: u32 = 4096;
/// Capacity of the tensor table.
pub const MAX_TENSORS: usize = 16;

/// Numeric kind of the tensor section (the header's `numeric_kind` byte).
#[cfg_attr(feature = "ufmt", derive(ufmt::derive::uDebug))]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum NumericKind {
    /// 0: IEEE-754 binary32, little endian.
    F32,
    /// 1: integer path ([`crate::fixed`]): `i8` weights with per-row requantisation pairs
    /// (`i16` for the recurrent `W_hh`), `i32` Q.12 biases; Q3.12 activations, Q0.15 state.
    Int8,
    /// 2: the integer path of kind 1 with `W_hh` in `i8` as well (smaller and faster on a
    /// microcontroller; decisions bit-identical to kind 1 quantised with 8 recurrent bits).
    Int8Compact,
    /// 3: kind 2's numbers (every weight `i8`, the same pairs and biases) with each weight
    /// tensor's rows stored in quads, two rows per halfword
    /// ([`crate::fixed::quad_offset`]), so that on the Cortex-M4 one `SMLAD` does four
    /// multiply-accumulates' worth of work with one `SXTB16`; decisions bit-identical to kind 2.
    Int8Interleaved,
}

impl NumericKind {
    /// The byte stored in the header.
    pub const fn to_u8(self) -> u8 {
        match self {
            NumericKind::F32 => 0,
            NumericKind::Int8 => 1,
            NumericKind::Int8Compact => 2,
            NumericKind::Int8Interleaved => 3,
        }
    }

    /// Whether the tensors are integers (kinds 1, 2 and 3: the integer path of
    /// [`crate::fixed`]).
    pub const fn is_integer(self) -> bool {
        matches!(
            self,
            NumericKind::Int8 | NumericKind::Int8Compact | NumericKind::Int8Interleaved
        )
    }

    /// Whether this build loads the kind: f32 always, kinds 1 and 2 with the feature
    /// `int8-rows`, kind 3 with `int8-quads` (both default; firmware picks one).
    pub const fn is_built(self) -> bool {
        match self {
            NumericKind::F32 => true,
            NumericKind::Int8 | NumericKind::Int8Compact => cfg!(feature = "int8-rows"),
            NumericKind::Int8Interleaved => cfg!(feature = "int8-quads"),
        }
    }

    /// The kind for a header byte, if this build knows it.
    pub const fn from_u8(raw: u8) -> Option<Self> {
        match raw {
            0 => Some(NumericKind::F32),
            1 => Some(NumericKind::Int8),
            2 => Some(NumericKind::Int8Compact),
            3 => Some(NumericKind::Int8Interleaved),
            _ => None,
        }
    }

    /// Bytes per stored weight element of tensor `id` (biases: 4 in both kinds).
    pub const fn element_bytes(self, id: TensorId) -> usize {
        match (self, id) {
            (NumericKind::F32, _) => 4,
            (_, id) if (id as u8) % 2 == 1 => 4,
            (NumericKind::Int8, TensorId::GruWeightHh) => 2,
            (NumericKind::Int8 | NumericKind::Int8Compact | NumericKind::Int8Interleaved, _) => 1,
        }
    }

    /// Bytes tensor `id` of `shape` takes in the tensor section: `4 · rows · cols` for f32;
    /// for int8, a bias is `4 · rows` (`i32`) and a weight `rows · (8 + row_stride)` (one
    /// `(i32 m, i32 shift)` pair per row, then the rows, each zero-padded to 4 bytes); in
    /// kind 3 the pairs are followed by `⌈rows / 4⌉` quads of `4 · row_stride` bytes.
    pub fn tensor_bytes(self, id: TensorId, shape: Shape) -> u64 {
        let elem = self.element_bytes(id) as u64;
        let stride = (u64::from(shape.cols) * elem).div_ceil(4) * 4;
        let rows = u64::from(shape.rows);
        match self {
            NumericKind::F32 => shape.len() * 4,
            _ if id.is_bias() => shape.len() * 4,
            NumericKind::Int8 | NumericKind::Int8Compact => rows * (8 + stride),
            NumericKind::Int8Interleaved => rows * 8 + rows.div_ceil(4) * 4 * stride,
        }
    }
}

/// Which optional parts make up the agent input `x = [o, onehot(a_prev), onehot(i), l]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputFeatures {
    /// One-hot of the previous action (pymarl `obs_last_action`).
    pub last_action: bool,
    /// One-hot of the agent id (pymarl `obs_agent_id`).
    pub agent_id: bool,
    /// The intention encoder `l = f_φ(ReLU(f_ξ(o)))` is present and `l` is appended.
    pub intention_encoder: bool,
}

/// Dimensions and input features of a model: everything in the header except the tensor table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModelSpec {
    /// Numeric kind of the tensors.
    pub numeric_kind: NumericKind,
    /// Observation length `d_o`.
    pub obs_dim: u32,
    /// Number of actions.
    pub n_actions: u32,
    /// Number of agents (size of the agent-id one-hot).
    pub n_agents: u32,
    /// GRU hidden width `d_h`.
    pub d_h: u32,
    /// Intention-embedding width `d_e` (unused without the intention encoder).
    pub d_e: u32,
    /// Input features the trainer used.
    pub features: InputFeatures,
}

/// Identity of a tensor in the table (see the module doc for shapes).
#[cfg_attr(feature = "ufmt", derive(ufmt::derive::uDebug))]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
#[repr(u8)]
pub enum TensorId {
    /// `f_ξ` weight `[d_e][d_o]`.
    InputEncoderWeight = 0,
    /// `f_ξ` bias `[d_e]`.
    InputEncoderBias = 1,
    /// `f_φ` weight `[d_e][d_e]`.
    IntentionWeight = 2,
    /// `f_φ` bias `[d_e]`.
    IntentionBias = 3,
    /// `fc1` weight `[d_h][d_x]`.
    Fc1Weight = 4,
    /// `fc1` bias `[d_h]`.
    Fc1Bias = 5,
    /// GRU input weights `[3 d_h][d_h]`, gate chunks r, z, n.
    GruWeightIh = 6,
    /// GRU input biases `[3 d_h]`.
    GruBiasIh = 7,
    /// GRU hidden weights `[3 d_h][d_h]`, gate chunks r, z, n.
    GruWeightHh = 8,
    /// GRU hidden biases `[3 d_h]`.
    GruBiasHh = 9,
    /// `fc2` weight `[n_actions][d_h]`.
    Fc2Weight = 10,
    /// `fc2` bias `[n_actions]`.
    Fc2Bias = 11,
}

/// Number of distinct tensor ids.
pub const TENSOR_KINDS: usize = 12;

// Every spec's table fits the header's table (so building it cannot run out of room).
const _: () = assert!(TENSOR_KINDS <= MAX_TENSORS);

impl TensorId {
    /// All ids in table order.
    pub const ALL: [TensorId; TENSOR_KINDS] = [
        TensorId::InputEncoderWeight,
        TensorId::InputEncoderBias,
        TensorId::IntentionWeight,
        TensorId::IntentionBias,
        TensorId::Fc1Weight,
        TensorId::Fc1Bias,
        TensorId::GruWeightIh,
        TensorId::GruBiasIh,
        TensorId::GruWeightHh,
        TensorId::GruBiasHh,
        TensorId::Fc2Weight,
        TensorId::Fc2Bias,
    ];

    /// Whether this is a bias vector (odd ids) rather than a weight matrix.
    pub fn is_bias(self) -> bool {
        (self as u8) % 2 == 1
    }

    /// The id for a raw table byte.
    pub fn from_u8(raw: u8) -> Option<Self> {
        Self::ALL.get(usize::from(raw)).copied()
    }
}

/// Shape of a tensor: `rows × cols` (a bias has `cols = 1`).
#[cfg_attr(feature = "ufmt", derive(ufmt::derive::uDebug))]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shape {
    /// Rows (output features).
    pub rows: u32,
    /// Columns (input features).
    pub cols: u32,
}

impl Shape {
    /// Number of elements, without overflow.
    pub fn len(self) -> u64 {
        u64::from(self.rows) * u64::from(self.cols)
    }

    /// Whether the tensor has no elements.
    pub fn is_empty(self) -> bool {
        self.len() == 0
    }
}

impl core::fmt::Display for Shape {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "[{} x {}]", self.rows, self.cols)
    }
}

/// One entry of the tensor table as stored in the header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TensorEntry {
    /// Raw [`TensorId`].
    pub id: u8,
    /// Rows.
    pub rows: u32,
    /// Columns.
    pub cols: u32,
}

/// The header as encoded with postcard (varint integers, one byte per bool).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    /// Raw [`NumericKind`].
    pub numeric_kind: u8,
    /// Observation length `d_o`.
    pub obs_dim: u32,
    /// Number of actions.
    pub n_actions: u32,
    /// Number of agents.
    pub n_agents: u32,
    /// GRU hidden width.
    pub d_h: u32,
    /// Intention-embedding width.
    pub d_e: u32,
    /// [`InputFeatures::last_action`].
    pub last_action: bool,
    /// [`InputFeatures::agent_id`].
    pub agent_id: bool,
    /// [`InputFeatures::intention_encoder`].
    pub intention_encoder: bool,
    /// The tensors that follow, in order.
    pub tensors: heapless::Vec<TensorEntry, MAX_TENSORS>,
}

/// Where the parts of the agent input `x = [o, onehot(a_prev), onehot(i), l]` sit among `fc1`'s
/// columns, as consecutive ranges: observation `0..obs_end`, previous-action one-hot
/// `obs_end..last_action_end`, agent-id one-hot `last_action_end..agent_id_end`, intention
/// `agent_id_end..d_x`; a part the model does not read is an empty range. `x` is never built:
/// both networks ([`crate::float::F32Net`], [`crate::fixed::QNet`]) run `fc1` as a dot product
/// over the observation columns, one column gather per one-hot and a dot product over the
/// intention columns. Computed once from the header when a policy loads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fc1Layout {
    /// End of the observation columns (`d_o`).
    pub obs_end: usize,
    /// End of the previous action's one-hot (`n_actions` columns, or none).
    pub last_action_end: usize,
    /// End of the agent id's one-hot (`n_agents` columns, or none): the first intention column.
    pub agent_id_end: usize,
}

impl Fc1Layout {
    /// The layout of `spec`'s agent input (the parts its features select, in the order of
    /// `x`; saturating, so an unchecked spec gives a layout rather than a panic).
    pub fn new(spec: &ModelSpec) -> Self {
        let dim = |v: u32| usize::try_from(v).unwrap_or(usize::MAX);
        let f = spec.features;
        let part = |on: bool, len: u32| if on { dim(len) } else { 0 };
        let obs_end = dim(spec.obs_dim);
        let last_action_end = obs_end.saturating_add(part(f.last_action, spec.n_actions));
        let agent_id_end = last_action_end.saturating_add(part(f.agent_id, spec.n_agents));
        Fc1Layout {
            obs_end,
            last_action_end,
            agent_id_end,
        }
    }

    /// The column of `last_action`'s one-hot entry: `None` at the first step (`last_action`
    /// is `None`, an all-zero one-hot), when the model does not read the previous action, or
    /// for an action outside the one-hot.
    #[inline]
    pub fn action_col(&self, last_action: Option<usize>) -> Option<usize> {
        last_action
            .map(|a| self.obs_end.saturating_add(a))
            .filter(|&c| c < self.last_action_end)
    }

    /// The column of agent `agent_id`'s one-hot entry: `None` when the model does not read the
    /// agent id, or for an id outside the one-hot.
    #[inline]
    pub fn agent_col(&self, agent_id: usize) -> Option<usize> {
        Some(self.last_action_end.saturating_add(agent_id)).filter(|&c| c < self.agent_id_end)
    }

    /// The first intention column (the intention columns run to the end of the row, `d_x`;
    /// there are none without the intention encoder).
    #[inline]
    pub fn intention_start(&self) -> usize {
        self.agent_id_end
    }
}

impl ModelSpec {
    /// Length `d_x` of the agent input `x`.
    pub fn input_dim(&self) -> u64 {
        let f = self.features;
        u64::from(self.obs_dim)
            + if f.last_action {
                u64::from(self.n_actions)
            } else {
                0
            }
            + if f.agent_id {
                u64::from(self.n_agents)
            } else {
                0
            }
            + if f.intention_encoder {
                u64::from(self.d_e)
            } else {
                0
            }
    }

    /// The tensor table this spec needs, in order.
    pub fn tensor_table(&self) -> heapless::Vec<(TensorId, Shape), MAX_TENSORS> {
        // d_x fits u32 for dims <= MAX_DIM; saturate rather than wrap for unchecked specs.
        let d_x = u32::try_from(self.input_dim()).unwrap_or(u32::MAX);
        let three_h = self.d_h.saturating_mul(3);
        let s = |rows, cols| Shape { rows, cols };
        let mut table = heapless::Vec::new();
        let mut entries: [Option<(TensorId, Shape)>; TENSOR_KINDS] = [None; TENSOR_KINDS];
        if self.features.intention_encoder {
            entries[0] = Some((TensorId::InputEncoderWeight, s(self.d_e, self.obs_dim)));
            entries[1] = Some((TensorId::InputEncoderBias, s(self.d_e, 1)));
            entries[2] = Some((TensorId::IntentionWeight, s(self.d_e, self.d_e)));
            entries[3] = Some((TensorId::IntentionBias, s(self.d_e, 1)));
        }
        entries[4] = Some((TensorId::Fc1Weight, s(self.d_h, d_x)));
        entries[5] = Some((TensorId::Fc1Bias, s(self.d_h, 1)));
        entries[6] = Some((TensorId::GruWeightIh, s(three_h, self.d_h)));
        entries[7] = Some((TensorId::GruBiasIh, s(three_h, 1)));
        entries[8] = Some((TensorId::GruWeightHh, s(three_h, self.d_h)));
        entries[9] = Some((TensorId::GruBiasHh, s(three_h, 1)));
        entries[10] = Some((TensorId::Fc2Weight, s(self.n_actions, self.d_h)));
        entries[11] = Some((TensorId::Fc2Bias, s(self.n_actions, 1)));
        for entry in entries.into_iter().flatten() {
            // TENSOR_KINDS <= MAX_TENSORS, so this never runs out of room.
            let _ = table.push(entry);
        }
        table
    }

    /// Number of parameters (weights and biases).
    pub fn parameter_count(&self) -> u64 {
        // Saturating: a spec built by hand need not be valid.
        self.tensor_table()
            .iter()
            .fold(0u64, |acc, (_, s)| acc.saturating_add(s.len()))
    }

    /// Multiply-accumulates per agent decision: every weight matrix once, except that the
    /// one-hot parts of `fc1` are a column gather (no MACs).
    pub fn macs_per_decision(&self) -> u64 {
        let (o, a, h, e) = (
            u64::from(self.obs_dim),
            u64::from(self.n_actions),
            u64::from(self.d_h),
            u64::from(self.d_e),
        );
        // Saturating: a spec built by hand need not be valid (products of u32 can pass u64).
        let mul = u64::saturating_mul;
        let (encoder, l_cols) = if self.features.intention_encoder {
            (mul(e, o).saturating_add(mul(e, e)), e)
        } else {
            (0, 0)
        };
        encoder
            .saturating_add(mul(h, o.saturating_add(l_cols)))
            .saturating_add(mul(6, mul(h, h)))
            .saturating_add(mul(a, h))
    }

    /// Checks every dimension (non-zero, at most [`MAX_DIM`]).
    pub fn validate(&self) -> Result<(), LoadError> {
        let dims = [
            (Dim::Obs, self.obs_dim, true),
            (Dim::Actions, self.n_actions, true),
            (Dim::Agents, self.n_agents, true),
            (Dim::Hidden, self.d_h, true),
            (Dim::Embed, self.d_e, self.features.intention_encoder),
        ];
        for (dim, value, must_be_positive) in dims {
            if value > MAX_DIM || (must_be_positive && value == 0) {
                return Err(LoadError::InvalidDimension { dim, value });
            }
        }
        Ok(())
    }

    /// The header for this spec and its tensor table.
    pub fn header(&self) -> Header {
        Header {
            numeric_kind: self.numeric_kind.to_u8(),
            obs_dim: self.obs_dim,
            n_actions: self.n_actions,
            n_agents: self.n_agents,
            d_h: self.d_h,
            d_e: self.d_e,
            last_action: self.features.last_action,
            agent_id: self.features.agent_id,
            intention_encoder: self.features.intention_encoder,
            tensors: self
                .tensor_table()
                .iter()
                .map(|&(id, s)| TensorEntry {
                    id: id as u8,
                    rows: s.rows,
                    cols: s.cols,
                })
                .collect(),
        }
    }
}

/// CRC-32/ISO-HDLC (the zlib/PNG CRC), byte-wise with a 256-entry table built at compile time
/// (1 KiB of flash).
#[derive(Debug, Clone, Copy)]
pub struct Crc32(u32);

const CRC_POLY: u32 = 0xEDB8_8320;
const CRC_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ CRC_POLY
            } else {
                c >> 1
            };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

impl Default for Crc32 {
    fn default() -> Self {
        Self::new()
    }
}

impl Crc32 {
    /// A fresh checksum.
    pub const fn new() -> Self {
        Crc32(0xFFFF_FFFF)
    }

    /// Feeds bytes.
    pub fn update(&mut self, bytes: &[u8]) {
        let mut c = self.0;
        for &b in bytes {
            // A u8 index is always in range of the 256-entry table.
            c = (c >> 8) ^ CRC_TABLE[usize::from((c as u8) ^ b)];
        }
        self.0 = c;
    }

    /// The checksum of everything fed so far.
    pub const fn finish(self) -> u32 {
        !self.0
    }
}

/// The checksum a file of these bytes must store (bytes `0..12` and `16..`; the slice is the
/// whole file).
fn file_checksum(file: &[u8]) -> u32 {
    let mut crc = Crc32::new();
    crc.update(file.get(..12).unwrap_or(&[]));
    crc.update(file.get(PREAMBLE_LEN..).unwrap_or(&[]));
    crc.finish()
}

fn read_u16(bytes: &[u8], at: usize) -> Option<u16> {
    let b = bytes.get(at..at.checked_add(2)?)?;
    Some(u16::from_le_bytes([b[0], b[1]]))
}

fn read_u32(bytes: &[u8], at: usize) -> Option<u32> {
    let b = bytes.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

const fn align_up(n: usize, align: usize) -> Option<usize> {
    match n.checked_add(align - 1) {
        Some(v) => Some(v / align * align),
        None => None,
    }
}

/// A validated file: the spec and one little-endian f32 byte slice per tensor id (empty for
/// the tensors the spec does not have), all borrowed from the input.
#[derive(Debug, Clone, Copy)]
pub struct ParsedFile<'a> {
    /// Dimensions and features from the header.
    pub spec: ModelSpec,
    /// Tensor bytes indexed by `TensorId as usize`.
    pub tensors: [&'a [u8]; TENSOR_KINDS],
}

/// Validates a whole weights file and splits it into tensors, copying nothing.
///
/// # Errors
/// The first failed check, in the order listed on [`LoadError`].
pub fn parse(bytes: &[u8]) -> Result<ParsedFile<'_>, LoadError> {
    let available = bytes.len();
    let truncated = |needed| LoadError::Truncated { needed, available };
    let preamble = bytes.get(..PREAMBLE_LEN).ok_or(truncated(PREAMBLE_LEN))?;

    let mut found = [0u8; 4];
    found.copy_from_slice(preamble.get(..4).ok_or(truncated(PREAMBLE_LEN))?);
    if found != MAGIC {
        return Err(LoadError::BadMagic { found });
    }
    let version = read_u16(preamble, 4).ok_or(truncated(PREAMBLE_LEN))?;
    if version != FORMAT_VERSION {
        return Err(LoadError::UnsupportedVersion {
            found: version,
            supported: FORMAT_VERSION,
        });
    }
    let header_len = usize::from(read_u16(preamble, 6).ok_or(truncated(PREAMBLE_LEN))?);
    let total = read_u32(preamble, 8).ok_or(truncated(PREAMBLE_LEN))?;
    let total = usize::try_from(total).unwrap_or(usize::MAX);
    if available < total {
        return Err(truncated(total));
    }
    if available > total {
        return Err(LoadError::TrailingBytes {
            expected: total,
            actual: available,
        });
    }
    let stored = read_u32(preamble, 12).ok_or(truncated(PREAMBLE_LEN))?;
    let computed = file_checksum(bytes);
    if stored != computed {
        return Err(LoadError::BadChecksum { stored, computed });
    }

    let header_end = PREAMBLE_LEN + header_len;
    let header_bytes = bytes
        .get(PREAMBLE_LEN..header_end)
        .ok_or(LoadError::MalformedHeader)?;
    let (header, rest): (Header, &[u8]) =
        postcard::take_from_bytes(header_bytes).map_err(|_| LoadError::MalformedHeader)?;
    if !rest.is_empty() {
        return Err(LoadError::MalformedHeader);
    }
    let numeric_kind = NumericKind::from_u8(header.numeric_kind)
        .filter(|kind| kind.is_built())
        .ok_or(LoadError::UnsupportedNumericKind {
            found: header.numeric_kind,
        })?;
    let spec = ModelSpec {
        numeric_kind,
        obs_dim: header.obs_dim,
        n_actions: header.n_actions,
        n_agents: header.n_agents,
        d_h: header.d_h,
        d_e: header.d_e,
        features: InputFeatures {
            last_action: header.last_action,
            agent_id: header.agent_id,
            intention_encoder: header.intention_encoder,
        },
    };
    spec.validate()?;

    let expected_table = spec.tensor_table();
    let n = expected_table.len().max(header.tensors.len());
    for index in 0..n {
        let want = expected_table.get(index);
        let got = header.tensors.get(index);
        match (want, got) {
            (Some(&(id, expected)), Some(entry)) if entry.id == id as u8 => {
                let actual = Shape {
                    rows: entry.rows,
                    cols: entry.cols,
                };
                if actual != expected {
                    return Err(LoadError::ShapeMismatch {
                        tensor: id,
                        expected,
                        actual,
                    });
                }
            }
            (want, got) => {
                return Err(LoadError::UnexpectedTensor {
                    index,
                    expected: want.map(|&(id, _)| id),
                    found: got.map(|e| e.id),
                })
            }
        }
    }

    // All shapes are now the expected ones, so sizes are bounded by MAX_DIM and cannot overflow
    // u64; convert to usize with checks for 16-bit or 32-bit targets.
    let data_start = align_up(header_end, TENSOR_ALIGN).ok_or(LoadError::MalformedHeader)?;
    let data_bytes: u64 = expected_table
        .iter()
        .map(|&(id, s)| numeric_kind.tensor_bytes(id, s))
        .sum();
    let expected_total = usize::try_from(data_bytes)
        .ok()
        .and_then(|d| d.checked_add(data_start))
        .unwrap_or(usize::MAX);
    if expected_total != total {
        return Err(LoadError::SizeMismatch {
            expected: expected_total,
            actual: total,
        });
    }
    if bytes
        .get(header_end..data_start)
        .is_none_or(|pad| pad.iter().any(|&b| b != 0))
    {
        return Err(LoadError::MalformedHeader);
    }

    let mut tensors: [&[u8]; TENSOR_KINDS] = [&[]; TENSOR_KINDS];
    let mut offset = data_start;
    for &(id, shape) in &expected_table {
        // Bounded by `total` (checked above), so the conversions and additions hold.
        let len = usize::try_from(numeric_kind.tensor_bytes(id, shape))
            .map_err(|_| LoadError::MalformedHeader)?;
        let end = offset.checked_add(len).ok_or(LoadError::MalformedHeader)?;
        let data = bytes.get(offset..end).ok_or(truncated(end))?;
        match numeric_kind {
            NumericKind::F32 => {
                if let Some(index) = data
                    .chunks_exact(4)
                    .position(|c| !f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite())
                {
                    return Err(LoadError::NonFiniteWeight { tensor: id, index });
                }
            }
            NumericKind::Int8 | NumericKind::Int8Compact | NumericKind::Int8Interleaved => {
                check_int8_tensor(numeric_kind, id, shape, data)?
            }
        }
        if let Some(slot) = tensors.get_mut(id as usize) {
            *slot = data;
        }
        offset = end;
    }
    Ok(ParsedFile { spec, tensors })
}

/// Checks an int8 weight tensor: columns within [`fixed::MAX_INT8_COLS`] (for `i8` rows),
/// every requantisation pair valid (`0 ≤ m`, `1 ≤ shift ≤ 62`) and the row padding zero.
fn check_int8_tensor(
    kind: NumericKind,
    id: TensorId,
    shape: Shape,
    data: &[u8],
) -> Result<(), LoadError> {
    if id.is_bias() {
        return Ok(());
    }
    let rows = shape.rows as usize; // <= 3 * MAX_DIM
    let cols = shape.cols as usize;
    let elem = kind.element_bytes(id);
    if elem == 1 && cols > fixed::MAX_INT8_COLS {
        return Err(LoadError::IntegerRange {
            tensor: id,
            cols,
            max: fixed::MAX_INT8_COLS,
        });
    }
    let pairs = data.get(..rows * 8).ok_or(LoadError::MalformedHeader)?;
    for (row, p) in pairs.chunks_exact(8).enumerate() {
        let m = i32::from_le_bytes([p[0], p[1], p[2], p[3]]);
        let shift = i32::from_le_bytes([p[4], p[5], p[6], p[7]]);
        if m < 0 || !(1..=62).contains(&shift) {
            return Err(LoadError::InvalidQuantization { tensor: id, row });
        }
    }
    let stride = fixed::row_stride(cols, elem);
    let body = data.get(rows * 8..).unwrap_or(&[]);
    let quads = kind == NumericKind::Int8Interleaved;
    if (quads && cfg!(feature = "int8-quads")) || !cfg!(feature = "int8-rows") {
        // Every byte outside the rows and columns holds the value 0 (a low byte 0x80, a high
        // byte 0x00); the row named is the first of its quad.
        let quad = fixed::quad_stride(cols);
        for (q, bytes) in body.chunks_exact(quad).enumerate() {
            for (i, &b) in bytes.iter().enumerate() {
                let (pair, lane) = ((i / 4) % 2, i % 4);
                let col = (i / 8) * 2 + lane / 2;
                let row = 4 * q + 2 * pair + lane % 2;
                let zero = if lane % 2 == 1 { 0x00 } else { 0x80 };
                if (row >= rows || col >= cols) && b != zero {
                    return Err(LoadError::InvalidQuantization {
                        tensor: id,
                        row: 4 * q,
                    });
                }
            }
        }
        return Ok(());
    }
    if stride > cols * elem {
        for (row, r) in body.chunks_exact(stride).enumerate() {
            if r.get(cols * elem..)
                .is_some_and(|pad| pad.iter().any(|&b| b != 0))
            {
                return Err(LoadError::InvalidQuantization { tensor: id, row });
            }
        }
    }
    Ok(())
}

#[cfg(feature = "std")]
mod writer {
    use std::vec::Vec;

    use super::*;
    use crate::error::WriteError;

    /// A linear layer's parameters in the runtime's layout: `weight` row-major `[out][in]`.
    #[derive(Debug, Clone, Copy)]
    pub struct LinearF32<'t> {
        /// Row-major `[out][in]`.
        pub weight: &'t [f32],
        /// `[out]`.
        pub bias: &'t [f32],
    }

    /// All tensors of an f32 model, in the runtime's layout (see the module doc).
    #[derive(Debug, Clone, Copy)]
    pub struct F32Weights<'t> {
        /// `f_ξ` (`Some` exactly when the intention encoder is present).
        pub input_encoder: Option<LinearF32<'t>>,
        /// `f_φ` (`Some` exactly when the intention encoder is present).
        pub intention: Option<LinearF32<'t>>,
        /// `fc1`, `[d_h][d_x]`.
        pub fc1: LinearF32<'t>,
        /// GRU input side, `[3 d_h][d_h]`, row chunks r, z, n.
        pub gru_ih: LinearF32<'t>,
        /// GRU hidden side, `[3 d_h][d_h]`, row chunks r, z, n.
        pub gru_hh: LinearF32<'t>,
        /// `fc2`, `[n_actions][d_h]`.
        pub fc2: LinearF32<'t>,
    }

    impl<'t> F32Weights<'t> {
        /// The weights of a model with input `features`, each tensor taken from `get` by id
        /// (`get` returns the tensor in the runtime's layout, row-major `[out][in]`; the
        /// encoder's four tensors are asked for only when `features.intention_encoder`).
        /// Nothing is checked here: a missing tensor can be returned as `&[]`, and
        /// [`write_f32`] (or [`quantize_int8`](crate::format::quantize_int8)) then reports
        /// its length against the spec.
        ///
        /// ```
        /// # use runtime::format::{F32Weights, InputFeatures, TensorId};
        /// let tensors: Vec<(TensorId, Vec<f32>)> = Vec::new(); // e.g. decoded from a file
        /// let get = |id: TensorId| -> &[f32] {
        ///     tensors.iter().find(|(t, _)| *t == id).map_or(&[][..], |(_, v)| v.as_slice())
        /// };
        /// let features = InputFeatures {
        ///     last_action: true,
        ///     agent_id: true,
        ///     intention_encoder: false,
        /// };
        /// let weights = F32Weights::from_lookup(features, get);
        /// assert!(weights.input_encoder.is_none() && weights.fc1.weight.is_empty());
        /// ```
        pub fn from_lookup(features: InputFeatures, get: impl Fn(TensorId) -> &'t [f32]) -> Self {
            let lin = |weight: TensorId, bias: TensorId| LinearF32 {
                weight: get(weight),
                bias: get(bias),
            };
            let encoder = features.intention_encoder;
            F32Weights {
                input_encoder: encoder
                    .then(|| lin(TensorId::InputEncoderWeight, TensorId::InputEncoderBias)),
                intention: encoder.then(|| lin(TensorId::IntentionWeight, TensorId::IntentionBias)),
                fc1: lin(TensorId::Fc1Weight, TensorId::Fc1Bias),
                gru_ih: lin(TensorId::GruWeightIh, TensorId::GruBiasIh),
                gru_hh: lin(TensorId::GruWeightHh, TensorId::GruBiasHh),
                fc2: lin(TensorId::Fc2Weight, TensorId::Fc2Bias),
            }
        }

        pub(crate) fn tensor(&self, id: TensorId) -> Option<&'t [f32]> {
            let (layer, weight) = match id {
                TensorId::InputEncoderWeight => (self.input_encoder, true),
                TensorId::InputEncoderBias => (self.input_encoder, false),
                TensorId::IntentionWeight => (self.intention, true),
                TensorId::IntentionBias => (self.intention, false),
                TensorId::Fc1Weight => (Some(self.fc1), true),
                TensorId::Fc1Bias => (Some(self.fc1), false),
                TensorId::GruWeightIh => (Some(self.gru_ih), true),
                TensorId::GruBiasIh => (Some(self.gru_ih), false),
                TensorId::GruWeightHh => (Some(self.gru_hh), true),
                TensorId::GruBiasHh => (Some(self.gru_hh), false),
                TensorId::Fc2Weight => (Some(self.fc2), true),
                TensorId::Fc2Bias => (Some(self.fc2), false),
            };
            layer.map(|l| if weight { l.weight } else { l.bias })
        }
    }

    /// Writes an f32 model, checking the spec and every tensor's length first.
    ///
    /// # Errors
    /// [`WriteError`] for an invalid dimension, a wrong numeric kind, a missing, extra or
    /// wrong-length tensor, or a non-finite weight.
    pub fn write_f32(spec: &ModelSpec, weights: &F32Weights<'_>) -> Result<Vec<u8>, WriteError> {
        spec.validate().map_err(WriteError::Spec)?;
        if spec.numeric_kind != NumericKind::F32 {
            return Err(WriteError::NumericKind);
        }
        let encoder = spec.features.intention_encoder;
        if weights.input_encoder.is_some() != encoder || weights.intention.is_some() != encoder {
            return Err(WriteError::EncoderPresence { expected: encoder });
        }
        let table = spec.tensor_table();
        let mut data = Vec::with_capacity(usize::try_from(spec.parameter_count()).unwrap_or(0));
        for &(id, shape) in &table {
            let tensor = weights.tensor(id).unwrap_or(&[]);
            let expected = usize::try_from(shape.len()).unwrap_or(usize::MAX);
            if tensor.len() != expected {
                return Err(WriteError::Length {
                    tensor: id,
                    expected,
                    actual: tensor.len(),
                });
            }
            if let Some(index) = tensor.iter().position(|v| !v.is_finite()) {
                return Err(WriteError::NonFinite { tensor: id, index });
            }
            data.extend_from_slice(tensor);
        }
        write_raw(&spec.header(), &data)
    }

    /// Writes a header and tensor data as they are, without checking that they agree — for
    /// tools and tests that need to build invalid files. Prefer [`write_f32`].
    ///
    /// # Errors
    /// [`WriteError::HeaderEncoding`] when the header does not encode in 65535 bytes, and
    /// [`WriteError::TooLarge`] when the file would exceed 4 GiB.
    pub fn write_raw(header: &Header, tensor_data: &[f32]) -> Result<Vec<u8>, WriteError> {
        let bytes: Vec<u8> = tensor_data.iter().flat_map(|v| v.to_le_bytes()).collect();
        write_raw_bytes(header, &bytes)
    }

    /// [`write_raw`] with the tensor section given as bytes (for the int8 kind, whose elements
    /// are not all 4 bytes wide).
    ///
    /// # Errors
    /// As [`write_raw`].
    pub fn write_raw_bytes(header: &Header, tensor_data: &[u8]) -> Result<Vec<u8>, WriteError> {
        let encoded = postcard::to_stdvec(header).map_err(|_| WriteError::HeaderEncoding)?;
        let header_len = u16::try_from(encoded.len()).map_err(|_| WriteError::HeaderEncoding)?;
        let data_start =
            align_up(PREAMBLE_LEN + encoded.len(), TENSOR_ALIGN).ok_or(WriteError::TooLarge)?;
        let total = tensor_data
            .len()
            .checked_add(data_start)
            .ok_or(WriteError::TooLarge)?;
        let total_u32 = u32::try_from(total).map_err(|_| WriteError::TooLarge)?;

        let mut out = Vec::with_capacity(total);
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&header_len.to_le_bytes());
        out.extend_from_slice(&total_u32.to_le_bytes());
        out.extend_from_slice(&[0; 4]); // checksum, filled in below
        out.extend_from_slice(&encoded);
        out.resize(data_start, 0);
        out.extend_from_slice(tensor_data);
        let crc = file_checksum(&out);
        out[12..16].copy_from_slice(&crc.to_le_bytes());
        Ok(out)
    }

    /// Recomputes and stores the checksum of a file in place (for tests that patch a file and
    /// want the checks after the checksum to see the patch). Slices shorter than the preamble
    /// are left alone.
    pub fn reseal(file: &mut [u8]) {
        let crc = file_checksum(file);
        if let Some(slot) = file.get_mut(12..16) {
            slot.copy_from_slice(&crc.to_le_bytes());
        }
    }
}

#[cfg(feature = "std")]
pub use crate::quantize::{
    decode_f32_tensors, quantize_int8, quantize_int8_file, quantize_int8_with, QuantizeOptions,
};
#[cfg(feature = "std")]
pub use writer::{reseal, write_f32, write_raw, write_raw_bytes, F32Weights, LinearF32};
