//! Per-agent recurrent state, owned by the caller.
//!
//! `AgentState<H>` holds the GRU hidden state `h` in `H` 32-bit words: `H` f32 values for an
//! f32 policy, or `d_h` Q0.15 `i16` values (two per word) for an int8 policy. Its size is fixed
//! at compile time (`4·H` bytes plus the width and kind), it lives wherever the caller puts it
//! (a `static`, the stack, an array of agents) and needs no allocator. `H` is also the capacity
//! of the scratch buffers [`Policy::act`](crate::Policy::act) puts on the stack, so it must be
//! at least `d_h` and, with the intention encoder, `d_e`.

use crate::error::{ActError, Dim};
use crate::format::NumericKind;
use crate::policy::Policy;

/// GRU hidden state of one agent for models with `d_h ≤ H` (and `d_e ≤ H`).
#[derive(Debug, Clone, PartialEq)]
pub struct AgentState<const H: usize> {
    words: [u32; H],
    width: usize,
    kind: NumericKind,
}

impl<const H: usize> AgentState<H> {
    /// Capacity: the largest `d_h` / `d_e` this state type serves.
    pub const CAPACITY: usize = H;

    /// A zero state (episode start) sized for `policy` and of its numeric kind.
    ///
    /// # Errors
    /// [`ActError::StateCapacity`] when `H` is below the policy's `d_h` or `d_e`.
    pub fn new(policy: &Policy<'_>) -> Result<Self, ActError> {
        let spec = policy.spec();
        let d_h = spec.d_h as usize;
        let d_e = if spec.features.intention_encoder {
            spec.d_e as usize
        } else {
            0
        };
        if d_h > H {
            return Err(ActError::StateCapacity {
                dim: Dim::Hidden,
                needed: d_h,
                capacity: H,
            });
        }
        if d_e > H {
            return Err(ActError::StateCapacity {
                dim: Dim::Embed,
                needed: d_e,
                capacity: H,
            });
        }
        Ok(AgentState {
            words: [0; H],
            width: d_h,
            kind: spec.numeric_kind,
        })
    }

    /// Zeroes the hidden state (start of an episode); zero bits are 0.0 in both kinds.
    pub fn reset(&mut self) {
        self.words = [0; H];
    }

    /// The f32 hidden state `h`, `d_h` values (empty for an int8 state).
    pub fn hidden(&self) -> &[f32] {
        if self.kind != NumericKind::F32 {
            return &[];
        }
        let all: &[f32] = bytemuck::cast_slice(&self.words);
        all.get(..self.width).unwrap_or(&[])
    }

    /// The Q0.15 hidden state of an int8 state, `d_h` values (empty for an f32 state).
    pub fn hidden_q15(&self) -> &[i16] {
        if !self.kind.is_integer() {
            return &[];
        }
        let all: &[i16] = bytemuck::cast_slice(&self.words);
        all.get(..self.width).unwrap_or(&[])
    }

    /// The hidden width `d_h` this state was made for.
    pub fn width(&self) -> usize {
        self.width
    }

    /// The numeric kind of the policy this state was made for.
    pub fn numeric_kind(&self) -> NumericKind {
        self.kind
    }

    pub(crate) fn hidden_mut(&mut self) -> &mut [f32] {
        if self.kind != NumericKind::F32 {
            return &mut [];
        }
        let all: &mut [f32] = bytemuck::cast_slice_mut(&mut self.words);
        all.get_mut(..self.width).unwrap_or(&mut [])
    }

    pub(crate) fn hidden_q15_mut(&mut self) -> &mut [i16] {
        if !self.kind.is_integer() {
            return &mut [];
        }
        let all: &mut [i16] = bytemuck::cast_slice_mut(&mut self.words);
        all.get_mut(..self.width).unwrap_or(&mut [])
    }
}

/// Lets [`Policy::act_batch`](crate::Policy::act_batch) take a plain slice of states (and
/// wrappers that hold one, such as the C interface's storage cells).
impl<const H: usize> AsMut<AgentState<H>> for AgentState<H> {
    fn as_mut(&mut self) -> &mut AgentState<H> {
        self
    }
}
