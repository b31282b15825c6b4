//! A 2D football simulator for the three GRF academy scenarios of the APS paper, in the
//! pymarl protocol of CDS and GoMARL. An approximation of Google Research Football, honestly
//! labelled: `docs/envs.md` lists what it does like GRF and what it approximates.
//!
//! - [`pitch`]: metres, GRF's anisotropic env coordinates, time.
//! - [`scenario`]: the scenarios' starting positions, agents and observed opponents.
//! - [`actions`]: the 19 GRF actions and their sticky semantics.
//! - [`ball`]: ball physics (friction, drag, gravity, bounces).
//! - [`game`]: players, possession, passes, shots, tackles and the built-in AI.
//! - [`env`](mod@env): [`FootballEnv`], the [`crate::MultiAgentEnv`] implementation and rewards.
//! - [`scripted`]: scripted baselines.

pub mod actions;
pub mod ball;
pub mod env;
pub mod game;
pub mod pitch;
pub mod scenario;
pub mod scripted;

#[cfg(test)]
mod tests;

pub use env::{FootballEnv, FootballReward};
pub use scenario::{FootballScenario, FOOTBALL_MAPS};
