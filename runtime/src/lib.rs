//! Allocation-free inference runtime for trained APS/QMIX agent policies: it owns the weights
//! format and runs one agent's decision (intention encoder → fc1 → GRU cell → fc2 → masked
//! argmax) on a microcontroller or a host, reading the weights in place from a byte slice.
//!
//! `#![no_std]` without `alloc`; the `std` feature (default) adds the format writer.
//!
//! - [`format`]: the versioned weights format (preamble, postcard header, tensor table,
//!   16-byte-aligned little-endian tensors, CRC-32), its parser and (with `std`) its writer.
//! - [`policy`]: [`Policy::from_bytes`] validates a file; [`Policy::act`] takes a decision,
//!   [`Policy::act_batch`] those of `N` agents in one call (for simulators).
//! - [`state`]: [`AgentState`], the caller-owned per-agent GRU state of compile-time size.
//! - [`kernels`]: scalar reference kernels (dot, linear, ReLU, sigmoid/tanh via `libm`, the
//!   PyTorch GRU cell) and their accuracy contract, and the one masked-argmax rule of both
//!   paths ([`kernels::argmax_masked_generic`]; ties to the lowest index, NaN never chosen).
//! - [`lanes`]: the same f32 layers with 8 accumulators per row (SIMD from portable code);
//!   another fixed summation order, within 1e-5 of the reference.
//! - [`float`]: the f32 path (numeric kind 0): [`float::F32Net`], the agent network on the
//!   kernels, reading little-endian f32 weights in place, in either summation order
//!   ([`float::F32Kernels`]: lanes on hosts by default, the reference on Cortex-M).
//! - [`fixed`]: the integer path (numeric kind 1): [`fixed::QNet`], `i8`/`i16` weights with
//!   per-row requantisation, Q3.12 activations, Q0.15 state, table sigmoid/tanh; no floating
//!   point. The quantiser is [`format::quantize_int8`] (with `std`).
//! - [`dsp`]: the integer dot products on the Cortex-M4's DSP instructions (`SMLAD`, `SMLALD`,
//!   `SXTB16`; inline assembly on `thumbv7em`, portable twins elsewhere), bit-identical to
//!   [`fixed`]'s portable kernels.
//! - [`fpu`]: the reference f32 three- and four-row dot products, on the Cortex-M4F's FPU
//!   (`VLDM`, `VMLA.F32`; inline assembly on `thumbv7em-none-eabihf`) bit-identical to them.
//!
//!   Both networks have the same API (`step` to the new hidden state, then `q_value` per
//!   action) and read `fc1`'s columns at the [`format::Fc1Layout`] computed on load; a
//!   [`Policy`] checks the arguments and dispatches to the one of its kind.
//! - `testing` (with `std`): deterministic random models for tests, benches and demos.
//! - [`error`]: the flat error enums [`LoadError`], [`ActError`] and [`WriteError`].
//!
//! ```
//! # #[cfg(feature = "std")] {
//! use runtime::format::{self, F32Weights, InputFeatures, LinearF32, ModelSpec, NumericKind};
//! use runtime::{AgentState, Policy};
//!
//! // A tiny model with zero weights, written through the runtime's own writer.
//! let spec = ModelSpec {
//!     numeric_kind: NumericKind::F32,
//!     obs_dim: 3, n_actions: 2, n_agents: 2, d_h: 4, d_e: 0,
//!     features: InputFeatures { last_action: true, agent_id: true, intention_encoder: false },
//! };
//! let z = [0.0f32; 64];
//! let lin = |rows: usize, cols: usize| LinearF32 { weight: &z[..rows * cols], bias: &z[..rows] };
//! let weights = F32Weights {
//!     input_encoder: None, intention: None,
//!     fc1: lin(4, 3 + 2 + 2), gru_ih: lin(12, 4), gru_hh: lin(12, 4), fc2: lin(2, 4),
//! };
//! let bytes = format::write_f32(&spec, &weights).unwrap();
//!
//! let policy = Policy::from_bytes(&bytes).unwrap();
//! let mut state = AgentState::<64>::new(&policy).unwrap();
//! let decision = policy.act(&mut state, 0, &[0.1, 0.2, 0.3], &[false, true], None).unwrap();
//! assert_eq!(decision.action, 1); // the only available action
//! # }
//! ```

#![no_std]
#![warn(missing_docs)]

#[cfg(feature = "std")]
extern crate std;

#[cfg(feature = "columns")]
pub mod columns;
pub mod dsp;
pub mod error;
pub mod fixed;
mod fixed_table;
pub mod float;
pub mod format;
pub mod fpu;
pub mod kernels;
pub mod lanes;
pub mod policy;
#[cfg(feature = "std")]
mod quantize;
pub mod state;
#[cfg(feature = "std")]
pub mod testing;

pub use error::{ActError, BatchError, BatchPart, Dim, LoadError, WriteError};
pub use policy::{Batch, Decision, DecisionFixed, Policy};
pub use state::AgentState;
