//! Generic checks every [`MultiAgentEnv`] must pass: the API contract and same-seed
//! determinism. Run by the tests for every registered map; usable by new simulators.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::env::MultiAgentEnv;
use crate::error::EnvError;

/// One recorded episode: everything the env emitted, for equality comparisons.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// Per step: all observations (agent-major).
    pub obs: Vec<Vec<f32>>,
    /// Per step: the global state.
    pub states: Vec<Vec<f32>>,
    /// Per step: all action masks (agent-major).
    pub avail: Vec<Vec<bool>>,
    /// Per step: the joint action taken.
    pub actions: Vec<Vec<usize>>,
    /// Per step: the reward.
    pub rewards: Vec<f32>,
    /// How the episode ended: (terminated, truncated, battle_won).
    pub ending: (bool, bool, bool),
}

/// Plays one episode with uniformly random available actions drawn from `action_seed`,
/// checking the API contract at every step. Returns the trace.
pub fn random_episode(
    env: &mut dyn MultiAgentEnv,
    env_seed: u64,
    action_seed: u64,
) -> Result<Trace, String> {
    let info = env.info();
    let mut rng = ChaCha8Rng::seed_from_u64(action_seed);
    let mut obs = vec![0.0; info.n_agents * info.obs_dim];
    let mut state = vec![0.0; info.state_dim];
    let mut avail = vec![false; info.n_agents * info.n_actions];
    let mut trace = Trace {
        obs: vec![],
        states: vec![],
        avail: vec![],
        actions: vec![],
        rewards: vec![],
        ending: (false, false, false),
    };
    env.reset(env_seed);
    for t in 0..=info.episode_limit {
        env.obs_all(&mut obs).map_err(|e| e.to_string())?;
        env.state(&mut state).map_err(|e| e.to_string())?;
        env.avail_actions_all(&mut avail)
            .map_err(|e| e.to_string())?;
        if obs.iter().chain(&state).any(|x| !x.is_finite()) {
            return Err(format!("step {t}: non-finite observation or state"));
        }
        let mut actions = Vec::with_capacity(info.n_agents);
        for agent in 0..info.n_agents {
            let mask = &avail[agent * info.n_actions..(agent + 1) * info.n_actions];
            let choices: Vec<usize> = (0..info.n_actions).filter(|&a| mask[a]).collect();
            if choices.is_empty() {
                return Err(format!("step {t}: agent {agent} has no available action"));
            }
            actions.push(choices[rng.random_range(0..choices.len())]);
        }
        let step = env.step(&actions).map_err(|e| format!("step {t}: {e}"))?;
        if !step.reward.is_finite() {
            return Err(format!("step {t}: non-finite reward"));
        }
        trace.obs.push(obs.clone());
        trace.states.push(state.clone());
        trace.avail.push(avail.clone());
        trace.actions.push(actions);
        trace.rewards.push(step.reward);
        if step.terminated && step.truncated {
            return Err(format!("step {t}: both terminated and truncated"));
        }
        if step.done() {
            if step.truncated && t + 1 != info.episode_limit {
                return Err(format!(
                    "truncated after {} steps, episode_limit is {}",
                    t + 1,
                    info.episode_limit
                ));
            }
            trace.ending = (step.terminated, step.truncated, step.info.battle_won);
            return Ok(trace);
        }
    }
    Err(format!(
        "episode ran past episode_limit = {} without ending",
        info.episode_limit
    ))
}

/// Checks the error contract: bad inputs give errors, not panics, and change nothing.
pub fn check_errors(env: &mut dyn MultiAgentEnv) -> Result<(), String> {
    let info = env.info();
    env.reset(7);
    let mut before = vec![0.0; info.state_dim];
    env.state(&mut before).map_err(|e| e.to_string())?;

    let too_few = vec![0; info.n_agents.saturating_sub(1)];
    match env.step(&too_few) {
        Err(EnvError::WrongActionCount { .. }) => {}
        other => return Err(format!("wrong action count gave {other:?}")),
    }
    let out_of_range = vec![info.n_actions; info.n_agents];
    match env.step(&out_of_range) {
        Err(EnvError::ActionOutOfRange { .. }) => {}
        other => return Err(format!("out-of-range action gave {other:?}")),
    }
    let mut short = vec![0.0; info.obs_dim.saturating_sub(1)];
    if env.obs_agent(0, &mut short).is_ok() {
        return Err("short observation buffer accepted".into());
    }
    let mut obs = vec![0.0; info.obs_dim];
    if env.obs_agent(info.n_agents, &mut obs).is_ok() {
        return Err("agent index out of range accepted".into());
    }
    let mut after = vec![0.0; info.state_dim];
    env.state(&mut after).map_err(|e| e.to_string())?;
    if before != after {
        return Err("a rejected step changed the state".into());
    }
    Ok(())
}

/// Checks that the same seeds give the same episode, and that different env seeds differ
/// for environments with randomness (`expect_randomness`).
pub fn check_determinism(
    env: &mut dyn MultiAgentEnv,
    expect_randomness: bool,
) -> Result<(), String> {
    let a = random_episode(env, 11, 3)?;
    let b = random_episode(env, 11, 3)?;
    if a != b {
        return Err("same env seed and actions gave different episodes".into());
    }
    if expect_randomness {
        // Some episodes never touch the env's randomness (a football episode that ends before
        // any shot or tackle), so look for a difference among a few seeds.
        let mut differs = false;
        for seed in 12..18 {
            differs |= random_episode(env, seed, 3)? != a;
        }
        if !differs {
            return Err("different env seeds gave identical episodes".into());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry::{make, map_names};

    #[test]
    fn every_map_conforms_and_is_deterministic() {
        for name in map_names() {
            let mut env = make(name).unwrap();
            for seed in 0..3 {
                random_episode(env.as_mut(), seed, seed + 100)
                    .unwrap_or_else(|e| panic!("{name}: {e}"));
            }
            check_errors(env.as_mut()).unwrap_or_else(|e| panic!("{name}: {e}"));
            check_determinism(env.as_mut(), name != "two_step")
                .unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }
}
