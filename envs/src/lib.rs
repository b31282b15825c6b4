//! Multi-agent simulators for cooperative MARL, behind one SMAC-style trait.
//!
//! - [`env`](mod@env): the [`MultiAgentEnv`] trait (SMAC semantics, caller-owned buffers) and its types.
//! - [`registry`]: builds an environment from a map name ([`make`]); unknown names are errors.
//! - [`skirmish`]: the SMAX-faithful StarCraft-style skirmish simulator and its maps.
//! - [`rollout`]: scripted-policy rollouts and their summary (the `rollout` example).
//! - [`replay`]: ASCII and SVG replays of an episode (the `replay` example).
//! - [`football`]: a 2D approximation of the GRF academy scenarios in the pymarl protocol.
//! - [`toy`]: tiny cooperative games for learning tests (the QMIX two-step game).
//! - [`conformance`]: the generic API-conformance and determinism checks every env must pass.
//!
//! ```
//! let mut env = envs::make("two_step").unwrap();
//! env.reset(0);
//! let step = env.step(&[1, 1]).unwrap();
//! assert!(!step.done());
//! ```

pub mod conformance;
pub mod env;
pub mod error;
pub mod football;
pub mod registry;
pub mod replay;
pub mod rollout;
pub mod skirmish;
pub mod toy;

pub use env::{EnvInfo, MultiAgentEnv, Step, StepInfo};
pub use error::EnvError;
pub use registry::{make, make_with, map_names, EnvOptions};
