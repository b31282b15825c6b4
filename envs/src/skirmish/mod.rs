//! A SMAX-faithful StarCraft-style skirmish simulator (JaxMARL SMAX at HEAD `c793d09`),
//! plus two clearly labelled extension maps (`MMM2` with medivacs, `corridor` with terrain).
//!
//! - [`units`]: the unit types and stats table.
//! - [`scenario`]: the maps, their spawn rules and dimensions.
//! - [`world`]: the state and one tick of simulation (moves, attacks, walls, push-apart).
//! - [`observe`]: the `unit_list` observation, SMAC's bounded state and SMAX's world state.
//! - [`heuristic`]: SMAX's scripted policy (the enemy, and the allies in mirror matches).
//! - [`focus_fire`]: a scripted ally policy, the ceiling learned policies are compared against.
//! - [`terrain`]: blocked cells and grid path-finding (extension).
//! - [`env`](mod@env): [`SkirmishEnv`], the [`crate::MultiAgentEnv`] implementation.

pub mod env;
pub mod focus_fire;
pub mod heuristic;
pub mod observe;
pub mod scenario;
pub mod terrain;
pub mod units;
pub mod world;

#[cfg(test)]
mod tests;

pub use env::SkirmishEnv;
pub use focus_fire::FocusFire;
pub use heuristic::HeuristicPolicy;
pub use observe::StateKind;
pub use scenario::{Scenario, EXTENSION_MAPS, SMAX_MAPS};
pub use units::UnitType;
pub use world::{Team, World};
