//! Per-agent recurrent state, owned by the caller.
//!
//! `AgentState<H>` holds the GRU hidden state `h` in a `[f32; H]` array: its size is fixed at
//! compile time (`4·H` bytes plus the width), it lives wherever the caller puts it (a `static`,
//! the stack, an array of agents) and needs no allocator. `H` is also the capacity of the
//! scratch buffers [`Policy::act`](crate::Policy::act) puts on the stack, so it must be at least
//! `d_h` and, with the intention encoder, `d_e`.

use crate::error::{ActError, Dim};
use crate::policy::Policy;

/// GRU hidden state of one agent for models with `d_h ≤ H` (and `d_e ≤ H`).
#[derive(Debug, Clone, PartialEq)]
pub struct AgentState<const H: usize> {
    h: [f32; H],
    width: usize,
}

impl<const H: usize> AgentState<H> {
    /// Capacity: the largest `d_h` / `d_e` this state type serves.
    pub const CAPACITY: usize = H;

    /// A zero state (episode start) sized for `policy`.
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
            h: [0.0; H],
            width: d_h,
        })
    }

    /// Zeroes the hidden state (start of an episode).
    pub fn reset(&mut self) {
        self.h = [0.0; H];
    }

    /// The hidden state `h`, `d_h` values.
    pub fn hidden(&self) -> &[f32] {
        self.h.get(..self.width).unwrap_or(&[])
    }

    /// The hidden width `d_h` this state was made for.
    pub fn width(&self) -> usize {
        self.width
    }

    pub(crate) fn hidden_mut(&mut self) -> &mut [f32] {
        self.h.get_mut(..self.width).unwrap_or(&mut [])
    }
}
