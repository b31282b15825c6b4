//! Builds environments by map name.

use crate::env::MultiAgentEnv;
use crate::error::EnvError;
use crate::skirmish::{Scenario, SkirmishEnv, EXTENSION_MAPS, SMAX_MAPS};
use crate::toy::TwoStepGame;

/// Every name [`make`] accepts.
pub fn map_names() -> Vec<&'static str> {
    let mut names = vec!["two_step"];
    names.extend(SMAX_MAPS);
    names.extend(EXTENSION_MAPS);
    names.sort_unstable();
    names
}

/// Builds the environment registered under `name`.
pub fn make(name: &str) -> Result<Box<dyn MultiAgentEnv>, EnvError> {
    match name {
        "two_step" => Ok(Box::new(TwoStepGame::new())),
        _ => match Scenario::by_name(name) {
            Some(scenario) => Ok(Box::new(SkirmishEnv::new(scenario))),
            None => Err(EnvError::UnknownMap {
                name: name.to_string(),
                known: map_names(),
            }),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_map_lists_known_names() {
        let err = make("4m_vs_nothing").err().expect("must fail");
        let text = err.to_string();
        assert!(text.contains("4m_vs_nothing"), "{text}");
        for name in map_names() {
            assert!(text.contains(name), "{text} lacks {name}");
        }
    }

    #[test]
    fn every_registered_name_builds() {
        for name in map_names() {
            let env = make(name).unwrap();
            assert_eq!(env.name(), name);
        }
    }
}
