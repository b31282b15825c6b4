//! C interface to the APS runtime (`aps-runtime`): load a weights file of either numeric kind
//! (f32 or int8) into caller-owned storage, keep per-agent GRU state in caller-owned storage,
//! and take decisions; every function returns an [`ApsStatus`].
//!
//! # Storage (nothing is allocated)
//! - [`ApsPolicy`]: an opaque block of [`APS_POLICY_STORAGE_WORDS`] `u64` words (1024 bytes,
//!   8-byte aligned as any `uint64_t` array), filled by [`aps_policy_load`]. The policy
//!   **borrows the weights bytes**: they must stay valid and unchanged while the policy is
//!   used (flash, a static array or a buffer the caller keeps).
//! - [`ApsAgentState`]: one agent's hidden state, [`APS_AGENT_STATE_WORDS`] words (552
//!   bytes), for models with `d_h`, `d_e` ≤ [`APS_MAX_HIDDEN`]; filled by
//!   [`aps_agent_state_init`]. Plain memory: it may be copied or saved.
//!
//! Both begin with a tag word that [`aps_policy_load`] / [`aps_agent_state_init`] write, so a
//! zeroed or never-initialised block gives [`ApsStatus::BadStorage`] instead of undefined
//! behaviour in the common case (garbage that happens to match the tag cannot be detected).
//!
//! # Panics
//! None reach C: the runtime does not panic on any input, and every entry point also runs
//! inside `catch_unwind` ([`ApsStatus::Panic`]).

use std::ffi::c_char;
use std::mem::{align_of, size_of};
use std::panic::{catch_unwind, AssertUnwindSafe};

use runtime::columns::VectorUnit;
use runtime::{ActError, AgentState, Batch, BatchError, LoadError, Policy};

/// Largest `d_h` and `d_e` an [`ApsAgentState`] serves (its capacity `H`).
pub const APS_MAX_HIDDEN: usize = 128;
/// Largest number of actions [`aps_act`] accepts (its mask buffer).
pub const APS_MAX_ACTIONS: usize = 256;
/// Agents that [`aps_act_batch`] converts per pass (its stack buffers); any `n` is accepted.
pub const APS_BATCH_CHUNK: usize = 16;
/// Size of [`ApsPolicy`] in `u64` words (1024 bytes).
pub const APS_POLICY_STORAGE_WORDS: usize = 128;
/// Size of [`ApsAgentState`] in `u64` words (552 bytes).
pub const APS_AGENT_STATE_WORDS: usize = 69;

const POLICY_TAG: u64 = 0x4150_5350_4f4c_3031; // "APSPOL01"
const STATE_TAG: u64 = 0x4150_5353_5441_3031; // "APSSTA01"

/// Caller-owned storage of a loaded policy (opaque; see the crate doc).
#[repr(C)]
#[derive(Debug)]
pub struct ApsPolicy {
    words: [u64; APS_POLICY_STORAGE_WORDS],
}

/// Caller-owned storage of one agent's hidden state (opaque; see the crate doc).
#[repr(C)]
#[derive(Debug)]
pub struct ApsAgentState {
    words: [u64; APS_AGENT_STATE_WORDS],
}

/// What is stored in an [`ApsPolicy`].
#[repr(C)]
struct PolicyCell {
    tag: u64,
    // The lifetime is the caller's promise that the weights outlive the storage.
    policy: Policy<'static>,
}

/// What is stored in an [`ApsAgentState`].
#[repr(C)]
struct StateCell {
    tag: u64,
    state: AgentState<APS_MAX_HIDDEN>,
}

const _: () = assert!(size_of::<PolicyCell>() <= size_of::<ApsPolicy>());
const _: () = assert!(align_of::<PolicyCell>() <= align_of::<ApsPolicy>());
const _: () = assert!(size_of::<StateCell>() <= size_of::<ApsAgentState>());
const _: () = assert!(align_of::<StateCell>() <= align_of::<ApsAgentState>());

/// An [`ApsAgentState`] whose tag [`aps_act_batch`] has checked, so that the runtime's
/// `Policy::act_batch` can take the caller's array in place.
#[repr(transparent)]
struct StateSlot(ApsAgentState);

impl AsMut<AgentState<APS_MAX_HIDDEN>> for StateSlot {
    fn as_mut(&mut self) -> &mut AgentState<APS_MAX_HIDDEN> {
        // SAFETY: a `StateSlot` exists only behind `checked_states`, which verified that
        // `aps_agent_state_init` wrote a `StateCell` here (size and alignment fit, asserted at
        // compile time); `&mut self` is exclusive.
        unsafe { &mut (*(&raw mut self.0).cast::<StateCell>()).state }
    }
}

/// Model dimensions, from [`aps_policy_info`].
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct ApsPolicyInfo {
    /// 0 = f32, 1 = int8 (integer path, `W_hh` in `i16`), 2 = int8 compact (`W_hh` in `i8`).
    pub numeric_kind: u32,
    /// Observation length `d_o`.
    pub obs_dim: u32,
    /// Number of actions.
    pub n_actions: u32,
    /// Number of agents.
    pub n_agents: u32,
    /// GRU hidden width.
    pub d_h: u32,
    /// Intention-embedding width (0 without the intention encoder).
    pub d_e: u32,
}

/// Result of every function: `APS_STATUS_OK` (0) or the reason for refusing. Codes 10–29 are
/// the runtime's load errors, 30–49 its decision errors (same names as `LoadError` /
/// `ActError` in the Rust API).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ApsStatus {
    /// Success.
    Ok = 0,
    /// A required pointer is NULL.
    NullPointer = 1,
    /// The policy or state storage was not initialised by `aps_policy_load` /
    /// `aps_agent_state_init`.
    BadStorage = 2,
    /// A pointer is misaligned for its type, or more than `APS_MAX_ACTIONS` mask entries.
    InvalidArgument = 3,
    /// A Rust panic was caught (a bug: report it).
    Panic = 4,
    /// The weights end before the length the file declares.
    Truncated = 10,
    /// More bytes than the file declares.
    TrailingBytes = 11,
    /// Not a weights file (magic).
    BadMagic = 12,
    /// Unsupported format version.
    UnsupportedVersion = 13,
    /// CRC-32 mismatch.
    BadChecksum = 14,
    /// The header does not decode.
    MalformedHeader = 15,
    /// Unknown numeric kind.
    UnsupportedNumericKind = 16,
    /// A dimension is zero or too large.
    InvalidDimension = 17,
    /// The tensor table lists an unexpected tensor.
    UnexpectedTensor = 18,
    /// A tensor's shape disagrees with the dimensions.
    ShapeMismatch = 19,
    /// The tensor section's size is wrong.
    SizeMismatch = 20,
    /// A NaN or infinite f32 weight.
    NonFiniteWeight = 21,
    /// An int8 layer wider than its `i32` sums allow.
    IntegerRange = 22,
    /// An int8 requantisation pair or row padding is invalid.
    InvalidQuantization = 23,
    /// The column storage given to `aps_policy_use_columns` is too short.
    ColumnStorageTooShort = 24,
    /// Another load error (a newer runtime's).
    LoadOther = 29,
    /// Wrong observation length.
    ObservationLength = 30,
    /// A NaN or infinite observation entry.
    NonFiniteObservation = 31,
    /// Wrong mask length.
    MaskLength = 32,
    /// No action is available.
    NoAvailableAction = 33,
    /// Agent id not below the number of agents.
    AgentIdOutOfRange = 34,
    /// Last action not below the number of actions.
    LastActionOutOfRange = 35,
    /// The state was made for another policy's hidden width.
    StateMismatch = 36,
    /// The model is wider than `APS_MAX_HIDDEN`.
    StateCapacity = 37,
    /// The Q-value buffer is shorter than the number of actions.
    QBufferTooShort = 38,
    /// Every available Q-value is NaN.
    NonFiniteQ = 39,
    /// f32 call or state on an int8 policy, or the reverse.
    NumericKindMismatch = 40,
    /// A batch array of [`aps_act_batch`] has the wrong length for its `n` agents.
    BatchLength = 41,
    /// Another decision error (a newer runtime's).
    ActOther = 49,
}

impl From<LoadError> for ApsStatus {
    fn from(e: LoadError) -> Self {
        match e {
            LoadError::Truncated { .. } => ApsStatus::Truncated,
            LoadError::TrailingBytes { .. } => ApsStatus::TrailingBytes,
            LoadError::BadMagic { .. } => ApsStatus::BadMagic,
            LoadError::UnsupportedVersion { .. } => ApsStatus::UnsupportedVersion,
            LoadError::BadChecksum { .. } => ApsStatus::BadChecksum,
            LoadError::MalformedHeader => ApsStatus::MalformedHeader,
            LoadError::UnsupportedNumericKind { .. } => ApsStatus::UnsupportedNumericKind,
            LoadError::InvalidDimension { .. } => ApsStatus::InvalidDimension,
            LoadError::UnexpectedTensor { .. } => ApsStatus::UnexpectedTensor,
            LoadError::ShapeMismatch { .. } => ApsStatus::ShapeMismatch,
            LoadError::SizeMismatch { .. } => ApsStatus::SizeMismatch,
            LoadError::NonFiniteWeight { .. } => ApsStatus::NonFiniteWeight,
            LoadError::IntegerRange { .. } => ApsStatus::IntegerRange,
            LoadError::InvalidQuantization { .. } => ApsStatus::InvalidQuantization,
            LoadError::ColumnStorageTooShort { .. } => ApsStatus::ColumnStorageTooShort,
            _ => ApsStatus::LoadOther,
        }
    }
}

impl From<ActError> for ApsStatus {
    fn from(e: ActError) -> Self {
        match e {
            ActError::ObservationLength { .. } => ApsStatus::ObservationLength,
            ActError::NonFiniteObservation { .. } => ApsStatus::NonFiniteObservation,
            ActError::MaskLength { .. } => ApsStatus::MaskLength,
            ActError::NoAvailableAction => ApsStatus::NoAvailableAction,
            ActError::AgentIdOutOfRange { .. } => ApsStatus::AgentIdOutOfRange,
            ActError::LastActionOutOfRange { .. } => ApsStatus::LastActionOutOfRange,
            ActError::StateMismatch { .. } => ApsStatus::StateMismatch,
            ActError::StateCapacity { .. } => ApsStatus::StateCapacity,
            ActError::QBufferTooShort { .. } => ApsStatus::QBufferTooShort,
            ActError::NonFiniteQ => ApsStatus::NonFiniteQ,
            ActError::NumericKindMismatch { .. } => ApsStatus::NumericKindMismatch,
            ActError::BatchLength { .. } => ApsStatus::BatchLength,
            _ => ApsStatus::ActOther,
        }
    }
}

/// Runs `f`, mapping a panic (none is expected) to [`ApsStatus::Panic`].
fn guarded(f: impl FnOnce() -> Result<(), ApsStatus>) -> ApsStatus {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => ApsStatus::Ok,
        Ok(Err(status)) => status,
        Err(_) => ApsStatus::Panic,
    }
}

/// A slice from a C pointer and length: NULL is allowed only with length 0.
///
/// # Safety
/// A non-NULL `ptr` must point to `len` readable, initialised `T` that stay valid and are not
/// written during `'a`.
unsafe fn slice_in<'a, T>(ptr: *const T, len: usize) -> Result<&'a [T], ApsStatus> {
    if ptr.is_null() {
        return if len == 0 {
            Ok(&[])
        } else {
            Err(ApsStatus::NullPointer)
        };
    }
    if !ptr.is_aligned() {
        return Err(ApsStatus::InvalidArgument);
    }
    // SAFETY: non-NULL and aligned (checked); validity for `len` elements is the caller's
    // contract (function doc).
    Ok(unsafe { std::slice::from_raw_parts(ptr, len) })
}

/// A mutable slice from a C pointer and length; NULL gives `None`.
///
/// # Safety
/// A non-NULL `ptr` must point to `len` writable `T`, not aliased during `'a`.
unsafe fn slice_out<'a, T>(ptr: *mut T, len: usize) -> Result<Option<&'a mut [T]>, ApsStatus> {
    if ptr.is_null() {
        return Ok(None);
    }
    if !ptr.is_aligned() {
        return Err(ApsStatus::InvalidArgument);
    }
    // SAFETY: non-NULL and aligned (checked); validity and exclusivity are the caller's
    // contract (function doc).
    Ok(Some(unsafe { std::slice::from_raw_parts_mut(ptr, len) }))
}

/// The policy in initialised storage.
///
/// # Safety
/// `p` is NULL or points to an `ApsPolicy` (any contents).
unsafe fn policy_ref<'a>(p: *const ApsPolicy) -> Result<&'a Policy<'static>, ApsStatus> {
    if p.is_null() {
        return Err(ApsStatus::NullPointer);
    }
    if !p.is_aligned() {
        return Err(ApsStatus::InvalidArgument);
    }
    // SAFETY: `p` is non-NULL, aligned and points to an `ApsPolicy`, whose first word is
    // always readable as a `u64`.
    let tag = unsafe { std::ptr::read(p.cast::<u64>()) };
    if tag != POLICY_TAG {
        return Err(ApsStatus::BadStorage);
    }
    // SAFETY: the tag says `aps_policy_load` wrote a `PolicyCell` here (size and alignment
    // fit, asserted at compile time).
    Ok(unsafe { &(*p.cast::<PolicyCell>()).policy })
}

/// The agent state in initialised storage.
///
/// # Safety
/// `s` is NULL or points to an `ApsAgentState` not aliased during `'a`.
unsafe fn state_mut<'a>(
    s: *mut ApsAgentState,
) -> Result<&'a mut AgentState<APS_MAX_HIDDEN>, ApsStatus> {
    if s.is_null() {
        return Err(ApsStatus::NullPointer);
    }
    if !s.is_aligned() {
        return Err(ApsStatus::InvalidArgument);
    }
    // SAFETY: non-NULL, aligned, points to an `ApsAgentState`; the first word is a `u64`.
    let tag = unsafe { std::ptr::read(s.cast::<u64>()) };
    if tag != STATE_TAG {
        return Err(ApsStatus::BadStorage);
    }
    // SAFETY: the tag says `aps_agent_state_init` wrote a `StateCell` here; exclusive access
    // is the caller's contract.
    Ok(unsafe { &mut (*s.cast::<StateCell>()).state })
}

/// Bytes of [`ApsPolicy`] (1024), for callers that allocate it dynamically.
#[no_mangle]
pub extern "C" fn aps_policy_storage_size() -> usize {
    size_of::<ApsPolicy>()
}

/// Bytes of [`ApsAgentState`] (552).
#[no_mangle]
pub extern "C" fn aps_agent_state_size() -> usize {
    size_of::<ApsAgentState>()
}

/// Validates a weights file (f32 or int8) and writes the loaded policy to `out`. The policy
/// borrows `bytes`: keep them valid and unchanged while `out` is used. On failure `out` is
/// marked uninitialised.
///
/// # Safety
/// `bytes` points to `len` readable bytes; `out` points to writable `ApsPolicy` storage.
#[no_mangle]
pub unsafe extern "C" fn aps_policy_load(
    bytes: *const u8,
    len: usize,
    out: *mut ApsPolicy,
) -> ApsStatus {
    guarded(|| {
        if out.is_null() || bytes.is_null() {
            return Err(ApsStatus::NullPointer);
        }
        if !out.is_aligned() {
            return Err(ApsStatus::InvalidArgument);
        }
        // SAFETY: `out` is non-NULL and aligned; writing the tag word marks it uninitialised
        // until a policy is stored.
        unsafe { std::ptr::write(out.cast::<u64>(), 0) };
        // SAFETY: `bytes` points to `len` readable bytes (contract); the caller keeps them
        // alive as long as the policy, which is what the `'static` stands for.
        let file: &'static [u8] = unsafe { slice_in(bytes, len)? };
        let policy = Policy::from_bytes(file)?;
        let cell = PolicyCell {
            tag: POLICY_TAG,
            policy,
        };
        // SAFETY: `out` is valid for writes of an `ApsPolicy`, which is at least as large and
        // as aligned as a `PolicyCell` (compile-time asserts).
        unsafe { std::ptr::write(out.cast::<PolicyCell>(), cell) };
        Ok(())
    })
}

/// Writes to `out` the number of `float`s `aps_policy_use_columns` needs for `policy` (its
/// weights once more; 0 for an int8 policy).
///
/// # Safety
/// `policy` points to `ApsPolicy` storage; `out` to a writable `size_t`.
#[no_mangle]
pub unsafe extern "C" fn aps_policy_column_storage_len(
    policy: *const ApsPolicy,
    out: *mut usize,
) -> ApsStatus {
    guarded(|| {
        // SAFETY: contract of this function.
        let p = unsafe { policy_ref(policy)? };
        // SAFETY: contract of this function.
        let out = unsafe { slice_out(out, 1)? }.ok_or(ApsStatus::NullPointer)?;
        out[0] = p.column_storage_len();
        Ok(())
    })
}

/// Switches a loaded f32 policy to the column-major kernels (the fastest on hosts; see the
/// runtime's `columns` module): writes a transposed copy of the weights into `storage`
/// (`len` floats, at least `aps_policy_column_storage_len`) and keeps using it. Keep `storage`
/// valid and unchanged while `policy` is used. An int8 policy is left as it is. On
/// `APS_STATUS_COLUMN_STORAGE_TOO_SHORT` nothing changes.
///
/// # Safety
/// `policy` points to loaded `ApsPolicy` storage not used elsewhere during the call; `storage`
/// to `len` writable floats that nothing else writes while the policy is used.
#[no_mangle]
pub unsafe extern "C" fn aps_policy_use_columns(
    policy: *mut ApsPolicy,
    storage: *mut f32,
    len: usize,
) -> ApsStatus {
    guarded(|| {
        // SAFETY: contract of this function.
        let current = *unsafe { policy_ref(policy)? };
        // SAFETY: `storage` is `len` writable floats that the caller keeps valid and does
        // not write while the policy lives (function doc), which the `'static` stands for.
        let storage: &'static mut [f32] = match unsafe { slice_out(storage, len)? } {
            Some(s) => s,
            None if len == 0 => &mut [],
            None => return Err(ApsStatus::NullPointer),
        };
        let policy_new = current.with_column_storage(storage)?;
        let cell = PolicyCell {
            tag: POLICY_TAG,
            policy: policy_new,
        };
        // SAFETY: `policy` points to a loaded `PolicyCell` (checked by `policy_ref`), which
        // this call replaces as a whole.
        unsafe { std::ptr::write(policy.cast::<PolicyCell>(), cell) };
        Ok(())
    })
}

/// [`aps_policy_vector_unit`]: the column kernels are off (lane or reference kernels, int8).
pub const APS_VECTOR_UNIT_NONE: u32 = 0;
/// [`aps_policy_vector_unit`]: the target's baseline vector unit (SSE2 on x86-64).
pub const APS_VECTOR_UNIT_BASELINE: u32 = 1;
/// [`aps_policy_vector_unit`]: AVX2.
pub const APS_VECTOR_UNIT_AVX2: u32 = 2;
/// [`aps_policy_vector_unit`]: AVX-512F.
pub const APS_VECTOR_UNIT_AVX512: u32 = 3;

/// Writes to `out` the vector unit the column kernels run on (`APS_VECTOR_UNIT_*`: the widest
/// the processor has, picked by `aps_policy_use_columns`; every unit gives the same bits), or
/// `APS_VECTOR_UNIT_NONE` when they are off.
///
/// # Safety
/// `policy` points to `ApsPolicy` storage; `out` to a writable `uint32_t`.
#[no_mangle]
pub unsafe extern "C" fn aps_policy_vector_unit(
    policy: *const ApsPolicy,
    out: *mut u32,
) -> ApsStatus {
    guarded(|| {
        // SAFETY: contract of this function.
        let p = unsafe { policy_ref(policy)? };
        // SAFETY: contract of this function.
        let out = unsafe { slice_out(out, 1)? }.ok_or(ApsStatus::NullPointer)?;
        out[0] = match p.vector_unit() {
            None => APS_VECTOR_UNIT_NONE,
            Some(VectorUnit::Baseline) => APS_VECTOR_UNIT_BASELINE,
            Some(VectorUnit::Avx2) => APS_VECTOR_UNIT_AVX2,
            Some(VectorUnit::Avx512) => APS_VECTOR_UNIT_AVX512,
        };
        Ok(())
    })
}

/// Writes the policy's dimensions to `out`.
///
/// # Safety
/// `policy` points to `ApsPolicy` storage; `out` to a writable `ApsPolicyInfo`.
#[no_mangle]
pub unsafe extern "C" fn aps_policy_info(
    policy: *const ApsPolicy,
    out: *mut ApsPolicyInfo,
) -> ApsStatus {
    guarded(|| {
        // SAFETY: contract of this function.
        let p = unsafe { policy_ref(policy)? };
        // SAFETY: contract of this function.
        let out = unsafe { slice_out(out, 1)? }.ok_or(ApsStatus::NullPointer)?;
        let s = p.spec();
        out[0] = ApsPolicyInfo {
            numeric_kind: u32::from(s.numeric_kind.to_u8()),
            obs_dim: s.obs_dim,
            n_actions: s.n_actions,
            n_agents: s.n_agents,
            d_h: s.d_h,
            d_e: if s.features.intention_encoder {
                s.d_e
            } else {
                0
            },
        };
        Ok(())
    })
}

/// Writes a zero hidden state for `policy` (episode start) to `out`.
///
/// # Safety
/// `policy` points to `ApsPolicy` storage; `out` to writable `ApsAgentState` storage.
#[no_mangle]
pub unsafe extern "C" fn aps_agent_state_init(
    policy: *const ApsPolicy,
    out: *mut ApsAgentState,
) -> ApsStatus {
    guarded(|| {
        // SAFETY: contract of this function.
        let p = unsafe { policy_ref(policy)? };
        if out.is_null() {
            return Err(ApsStatus::NullPointer);
        }
        if !out.is_aligned() {
            return Err(ApsStatus::InvalidArgument);
        }
        let state = AgentState::<APS_MAX_HIDDEN>::new(p)?;
        let cell = StateCell {
            tag: STATE_TAG,
            state,
        };
        // SAFETY: `out` is valid for writes of an `ApsAgentState`, at least as large and as
        // aligned as a `StateCell` (compile-time asserts).
        unsafe { std::ptr::write(out.cast::<StateCell>(), cell) };
        Ok(())
    })
}

/// Zeroes an initialised state (start of an episode).
///
/// # Safety
/// `state` points to `ApsAgentState` storage.
#[no_mangle]
pub unsafe extern "C" fn aps_agent_state_reset(state: *mut ApsAgentState) -> ApsStatus {
    guarded(|| {
        // SAFETY: contract of this function.
        unsafe { state_mut(state)? }.reset();
        Ok(())
    })
}

fn last_action(raw: i32) -> Option<usize> {
    usize::try_from(raw).ok()
}

/// Converts a C mask (0 = unavailable, anything else = available) into `buf`.
fn mask<'b>(avail: &[u8], buf: &'b mut [bool; APS_MAX_ACTIONS]) -> Result<&'b [bool], ApsStatus> {
    if avail.len() > APS_MAX_ACTIONS {
        return Err(ApsStatus::InvalidArgument);
    }
    for (b, &a) in buf.iter_mut().zip(avail) {
        *b = a != 0;
    }
    Ok(buf.get(..avail.len()).unwrap_or(&[]))
}

/// One greedy decision with an f32 observation, for a policy of either kind (an int8 policy
/// converts the observation to Q3.12 at this boundary). `last_action < 0` means the first
/// step. `q_out` may be NULL; otherwise it gets `n_actions` Q-values (`q_len` ≥ `n_actions`).
/// The chosen action goes to `*action_out`. On error the state is unchanged.
///
/// # Safety
/// `policy`/`state` point to initialised storage (`state` not used elsewhere during the call);
/// `obs` to `obs_len` floats; `avail` to `avail_len` bytes; `q_out` (if not NULL) to `q_len`
/// writable floats; `action_out` to a writable `uint32_t`.
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn aps_act(
    policy: *const ApsPolicy,
    state: *mut ApsAgentState,
    agent_id: u32,
    obs: *const f32,
    obs_len: usize,
    avail: *const u8,
    avail_len: usize,
    last_action_or_negative: i32,
    q_out: *mut f32,
    q_len: usize,
    action_out: *mut u32,
) -> ApsStatus {
    guarded(|| {
        // SAFETY: contract of this function (each pointer as documented).
        let (p, s, obs, avail, q, action) = unsafe {
            (
                policy_ref(policy)?,
                state_mut(state)?,
                slice_in(obs, obs_len)?,
                slice_in(avail, avail_len)?,
                slice_out(q_out, q_len)?,
                slice_out(action_out, 1)?.ok_or(ApsStatus::NullPointer)?,
            )
        };
        let mut buf = [false; APS_MAX_ACTIONS];
        let avail = mask(avail, &mut buf)?;
        let agent = agent_id as usize;
        let last = last_action(last_action_or_negative);
        let d = match q {
            Some(q) => p.act_with_q_values(s, agent, obs, avail, last, q)?,
            None => p.act(s, agent, obs, avail, last)?,
        };
        action[0] = u32::try_from(d.action).map_err(|_| ApsStatus::ActOther)?;
        Ok(())
    })
}

/// [`aps_act`] for int8 policies with an already-quantised Q3.12 observation (`4096` = 1.0)
/// and Q.12 Q-values: no floating point runs. An f32 policy gives
/// `APS_STATUS_NUMERIC_KIND_MISMATCH`.
///
/// # Safety
/// As [`aps_act`], with `obs` pointing to `obs_len` `int16_t` and `q_out` to `q_len`
/// `int32_t`.
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn aps_act_fixed(
    policy: *const ApsPolicy,
    state: *mut ApsAgentState,
    agent_id: u32,
    obs_q12: *const i16,
    obs_len: usize,
    avail: *const u8,
    avail_len: usize,
    last_action_or_negative: i32,
    q_out: *mut i32,
    q_len: usize,
    action_out: *mut u32,
) -> ApsStatus {
    guarded(|| {
        // SAFETY: contract of this function (each pointer as documented).
        let (p, s, obs, avail, q, action) = unsafe {
            (
                policy_ref(policy)?,
                state_mut(state)?,
                slice_in(obs_q12, obs_len)?,
                slice_in(avail, avail_len)?,
                slice_out(q_out, q_len)?,
                slice_out(action_out, 1)?.ok_or(ApsStatus::NullPointer)?,
            )
        };
        let mut buf = [false; APS_MAX_ACTIONS];
        let avail = mask(avail, &mut buf)?;
        let agent = agent_id as usize;
        let last = last_action(last_action_or_negative);
        if !p.numeric_kind().is_integer() {
            return Err(ApsStatus::NumericKindMismatch);
        }
        let d = match q {
            Some(q) => p.act_fixed_with_q_values(s, agent, obs, avail, last, q)?,
            None => p.act_fixed(s, agent, obs, avail, last)?,
        };
        action[0] = u32::try_from(d.action).map_err(|_| ApsStatus::ActOther)?;
        Ok(())
    })
}

/// `n` caller-owned states whose tags are checked (the first bad one's index goes to `failed`).
///
/// # Safety
/// `states` is NULL or points to `n` `ApsAgentState`, not used elsewhere during `'a`.
unsafe fn checked_states<'a>(
    states: *mut ApsAgentState,
    n: usize,
    failed: &mut usize,
) -> Result<&'a mut [StateSlot], ApsStatus> {
    // SAFETY: contract of this function.
    let all = unsafe { slice_out(states, n)? }.unwrap_or(&mut []);
    if all.len() != n {
        return Err(ApsStatus::NullPointer);
    }
    if let Some(i) = all.iter().position(|s| s.words[0] != STATE_TAG) {
        *failed = i;
        return Err(ApsStatus::BadStorage);
    }
    let len = all.len();
    // SAFETY: `StateSlot` is `repr(transparent)` over `ApsAgentState` (same size, alignment and
    // array stride), and every element's tag was checked above.
    Ok(unsafe { std::slice::from_raw_parts_mut(all.as_mut_ptr().cast::<StateSlot>(), len) })
}

/// One chunk of a C batch in the runtime's types.
struct ChunkInputs {
    agent_ids: [usize; APS_BATCH_CHUNK],
    last_actions: [Option<usize>; APS_BATCH_CHUNK],
    avail: [bool; APS_BATCH_CHUNK * APS_MAX_ACTIONS],
}

/// The C arrays of [`aps_act_batch`], already checked for length.
struct CBatch<'c> {
    agent_ids: &'c [u32],
    obs: &'c [f32],
    avail: &'c [u8],
    last_actions: &'c [i32],
    obs_dim: usize,
    n_actions: usize,
}

impl CBatch<'_> {
    /// Converts slots `start..start + len` (`len` ≤ [`APS_BATCH_CHUNK`]) into `buf`.
    fn chunk<'b>(&'b self, start: usize, len: usize, buf: &'b mut ChunkInputs) -> Batch<'b> {
        let ids = self.agent_ids.get(start..start + len).unwrap_or(&[]);
        for (slot, &id) in buf.agent_ids.iter_mut().zip(ids) {
            *slot = id as usize;
        }
        let lasts = self.last_actions.get(start..start + len).unwrap_or(&[]);
        for (slot, &raw) in buf.last_actions.iter_mut().zip(lasts) {
            *slot = last_action(raw);
        }
        let (a0, a1) = (start * self.n_actions, (start + len) * self.n_actions);
        let avail = self.avail.get(a0..a1).unwrap_or(&[]);
        for (b, &a) in buf.avail.iter_mut().zip(avail) {
            *b = a != 0;
        }
        let (o0, o1) = (start * self.obs_dim, (start + len) * self.obs_dim);
        Batch {
            agent_ids: buf.agent_ids.get(..len).unwrap_or(&[]),
            obs: self.obs.get(o0..o1).unwrap_or(&[]),
            avail: buf.avail.get(..avail.len()).unwrap_or(&[]),
            last_actions: buf.last_actions.get(..len).unwrap_or(&[]),
        }
    }
}

/// The decisions of `n` agents in one call (for simulators): slot `i` decides with
/// `states[i]`, `agent_ids[i]`, `obs[i·d_o ..][..d_o]`, `avail[i·n_actions ..][..n_actions]`
/// and `last_actions_or_negative[i]` (negative: first step), writing `actions_out[i]` and,
/// when `q_out` is not NULL, `q_out[i·n_actions ..][..n_actions]`. Each slot equals one [`aps_act`] call bit for
/// bit. `obs_len` must be `n·d_o`, `avail_len` `n·n_actions` and `q_len` at least
/// `n·n_actions` (else `APS_STATUS_BATCH_LENGTH`). Every slot is checked before any state
/// changes: on a refusal no state has changed, and `*failed_agent_out` (if not NULL) gets the
/// refused slot's index, or `SIZE_MAX` when the refusal is not about one slot. Nothing is
/// allocated (the arrays are converted [`APS_BATCH_CHUNK`] slots at a time on the stack).
///
/// # Safety
/// `policy` points to initialised storage; `states` to `n` initialised `ApsAgentState` (not
/// used elsewhere during the call); `agent_ids`, `last_actions_or_negative` and `actions_out`
/// to `n` elements each; `obs` to `obs_len` floats; `avail` to `avail_len` bytes; `q_out` (if
/// not NULL) to `q_len` writable floats; `failed_agent_out` is NULL or writable.
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn aps_act_batch(
    policy: *const ApsPolicy,
    states: *mut ApsAgentState,
    n: usize,
    agent_ids: *const u32,
    obs: *const f32,
    obs_len: usize,
    avail: *const u8,
    avail_len: usize,
    last_actions_or_negative: *const i32,
    q_out: *mut f32,
    q_len: usize,
    actions_out: *mut u32,
    failed_agent_out: *mut usize,
) -> ApsStatus {
    let mut failed = usize::MAX;
    let status = guarded(|| {
        // SAFETY: contract of this function (each pointer as documented).
        let (p, ids, obs, avail, lasts, q, actions) = unsafe {
            (
                policy_ref(policy)?,
                slice_in(agent_ids, n)?,
                slice_in(obs, obs_len)?,
                slice_in(avail, avail_len)?,
                slice_in(last_actions_or_negative, n)?,
                slice_out(q_out, q_len)?,
                slice_out(actions_out, n)?.ok_or(ApsStatus::NullPointer)?,
            )
        };
        let spec = p.spec();
        let (obs_dim, n_actions) = (spec.obs_dim as usize, spec.n_actions as usize);
        if n_actions > APS_MAX_ACTIONS {
            return Err(ApsStatus::InvalidArgument);
        }
        let rows = |width: usize| n.checked_mul(width).ok_or(ApsStatus::BatchLength);
        let (obs_total, q_total) = (rows(obs_dim)?, rows(n_actions)?);
        if obs.len() != obs_total || avail.len() != q_total {
            return Err(ApsStatus::BatchLength);
        }
        let mut q = match q {
            Some(q) => Some(q.get_mut(..q_total).ok_or(ApsStatus::BatchLength)?),
            None => None,
        };
        // SAFETY: contract of this function.
        let slots = unsafe { checked_states(states, n, &mut failed)? };
        let c = CBatch {
            agent_ids: ids,
            obs,
            avail,
            last_actions: lasts,
            obs_dim,
            n_actions,
        };
        let mut buf = ChunkInputs {
            agent_ids: [0; APS_BATCH_CHUNK],
            last_actions: [None; APS_BATCH_CHUNK],
            avail: [false; APS_BATCH_CHUNK * APS_MAX_ACTIONS],
        };
        let mut refused = |start: usize, e: BatchError| {
            if let Some(i) = e.agent {
                failed = start + i;
            }
            ApsStatus::from(e.error)
        };
        // Every chunk is checked before the first one decides.
        for (k, chunk) in slots.chunks_mut(APS_BATCH_CHUNK).enumerate() {
            let (start, len) = (k * APS_BATCH_CHUNK, chunk.len());
            let batch = c.chunk(start, len, &mut buf);
            let q_len = q.as_ref().map(|_| len * n_actions);
            p.check_batch(chunk, &batch, len, q_len)
                .map_err(|e| refused(start, e))?;
        }
        let mut chunk_actions = [0usize; APS_BATCH_CHUNK];
        for (k, chunk) in slots.chunks_mut(APS_BATCH_CHUNK).enumerate() {
            let (start, len) = (k * APS_BATCH_CHUNK, chunk.len());
            let batch = c.chunk(start, len, &mut buf);
            let chunk_q = match q.as_deref_mut() {
                Some(q) => q.get_mut(start * n_actions..(start + len) * n_actions),
                None => None,
            };
            let out = chunk_actions.get_mut(..len).unwrap_or(&mut []);
            p.act_batch(chunk, &batch, out, chunk_q)
                .map_err(|e| refused(start, e))?;
            for (slot, &a) in actions.iter_mut().skip(start).zip(out.iter()) {
                *slot = u32::try_from(a).map_err(|_| ApsStatus::ActOther)?;
            }
        }
        Ok(())
    });
    if !failed_agent_out.is_null() && failed_agent_out.is_aligned() {
        let index = if status == ApsStatus::Ok {
            usize::MAX
        } else {
            failed
        };
        // SAFETY: non-NULL and aligned; writable by the contract of this function.
        unsafe { std::ptr::write(failed_agent_out, index) };
    }
    status
}

/// A static, NUL-terminated English name of a status (never NULL).
#[no_mangle]
pub extern "C" fn aps_status_str(status: ApsStatus) -> *const c_char {
    // Byte strings with an explicit NUL (cbindgen's parser predates `c"..."` literals).
    let s: &'static [u8] = match status {
        ApsStatus::Ok => b"ok\0",
        ApsStatus::NullPointer => b"null pointer\0",
        ApsStatus::BadStorage => b"storage not initialised\0",
        ApsStatus::InvalidArgument => b"invalid argument\0",
        ApsStatus::Panic => b"internal panic\0",
        ApsStatus::Truncated => b"truncated weights\0",
        ApsStatus::TrailingBytes => b"trailing bytes\0",
        ApsStatus::BadMagic => b"bad magic\0",
        ApsStatus::UnsupportedVersion => b"unsupported format version\0",
        ApsStatus::BadChecksum => b"bad checksum\0",
        ApsStatus::MalformedHeader => b"malformed header\0",
        ApsStatus::UnsupportedNumericKind => b"unsupported numeric kind\0",
        ApsStatus::InvalidDimension => b"invalid dimension\0",
        ApsStatus::UnexpectedTensor => b"unexpected tensor\0",
        ApsStatus::ShapeMismatch => b"shape mismatch\0",
        ApsStatus::SizeMismatch => b"size mismatch\0",
        ApsStatus::NonFiniteWeight => b"non-finite weight\0",
        ApsStatus::IntegerRange => b"int8 layer too wide\0",
        ApsStatus::InvalidQuantization => b"invalid int8 quantisation\0",
        ApsStatus::ColumnStorageTooShort => b"column storage too short\0",
        ApsStatus::LoadOther => b"load error\0",
        ApsStatus::ObservationLength => b"wrong observation length\0",
        ApsStatus::NonFiniteObservation => b"non-finite observation\0",
        ApsStatus::MaskLength => b"wrong mask length\0",
        ApsStatus::NoAvailableAction => b"no available action\0",
        ApsStatus::AgentIdOutOfRange => b"agent id out of range\0",
        ApsStatus::LastActionOutOfRange => b"last action out of range\0",
        ApsStatus::StateMismatch => b"state made for another policy\0",
        ApsStatus::StateCapacity => b"model wider than APS_MAX_HIDDEN\0",
        ApsStatus::QBufferTooShort => b"Q buffer too short\0",
        ApsStatus::NonFiniteQ => b"all available Q-values NaN\0",
        ApsStatus::NumericKindMismatch => b"numeric kind mismatch\0",
        ApsStatus::BatchLength => b"wrong batch array length\0",
        ApsStatus::ActOther => b"decision error\0",
    };
    s.as_ptr().cast::<c_char>()
}
