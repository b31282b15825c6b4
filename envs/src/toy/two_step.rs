//! The two-step cooperative matrix game of the QMIX paper (Rashid et al. 2018, §6.1).
//!
//! Two agents, two actions. In the first step agent 0's action chooses the second state
//! (0 → 2A, 1 → 2B) and no reward is given. In state 2A every joint action pays 7; in state 2B
//! the payoff matrix is `[[0, 1], [1, 8]]`. The optimal joint policy (go to 2B, both play 1)
//! returns 8; a value factorisation that cannot represent the state-dependent interaction (VDN
//! without state) tends to settle for 7. Tiny enough to learn in seconds: a learning test for
//! mixers.

use crate::env::{check_len, EnvInfo, MultiAgentEnv, Step, StepInfo};
use crate::error::EnvError;

/// Payoffs of the second step in state 2B, indexed `[a0][a1]`.
pub const PAYOFF_2B: [[f32; 2]; 2] = [[0.0, 1.0], [1.0, 8.0]];
/// Payoff of every joint action in state 2A.
pub const PAYOFF_2A: f32 = 7.0;
/// The best achievable return.
pub const OPTIMAL_RETURN: f32 = 8.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    First,
    State2A,
    State2B,
    Over,
}

/// The two-step game.
#[derive(Debug, Clone)]
pub struct TwoStepGame {
    phase: Phase,
}

impl Default for TwoStepGame {
    fn default() -> Self {
        Self::new()
    }
}

impl TwoStepGame {
    /// A new game in its first state.
    pub fn new() -> Self {
        Self {
            phase: Phase::First,
        }
    }

    fn one_hot(&self) -> [f32; 3] {
        match self.phase {
            Phase::First => [1.0, 0.0, 0.0],
            Phase::State2A => [0.0, 1.0, 0.0],
            Phase::State2B => [0.0, 0.0, 1.0],
            Phase::Over => [0.0; 3],
        }
    }
}

impl MultiAgentEnv for TwoStepGame {
    fn info(&self) -> EnvInfo {
        EnvInfo {
            n_agents: 2,
            n_actions: 2,
            obs_dim: 3,
            state_dim: 3,
            episode_limit: 2,
        }
    }

    fn reset(&mut self, _seed: u64) {
        self.phase = Phase::First;
    }

    fn step(&mut self, actions: &[usize]) -> Result<Step, EnvError> {
        if actions.len() != 2 {
            return Err(EnvError::WrongActionCount {
                expected: 2,
                actual: actions.len(),
            });
        }
        for (agent, &action) in actions.iter().enumerate() {
            if action >= 2 {
                return Err(EnvError::ActionOutOfRange {
                    agent,
                    action,
                    n_actions: 2,
                });
            }
        }
        let (reward, next) = match self.phase {
            Phase::First if actions[0] == 0 => (0.0, Phase::State2A),
            Phase::First => (0.0, Phase::State2B),
            Phase::State2A => (PAYOFF_2A, Phase::Over),
            Phase::State2B => (PAYOFF_2B[actions[0]][actions[1]], Phase::Over),
            Phase::Over => return Err(EnvError::EpisodeOver),
        };
        self.phase = next;
        let terminated = next == Phase::Over;
        Ok(Step {
            reward,
            terminated,
            truncated: false,
            info: StepInfo {
                battle_won: terminated && reward >= OPTIMAL_RETURN,
                ..StepInfo::default()
            },
        })
    }

    fn obs_agent(&self, agent: usize, out: &mut [f32]) -> Result<(), EnvError> {
        if agent >= 2 {
            return Err(EnvError::AgentOutOfRange { agent, n_agents: 2 });
        }
        check_len("obs_agent", 3, out.len())?;
        out.copy_from_slice(&self.one_hot());
        Ok(())
    }

    fn state(&self, out: &mut [f32]) -> Result<(), EnvError> {
        check_len("state", 3, out.len())?;
        out.copy_from_slice(&self.one_hot());
        Ok(())
    }

    fn avail_actions_agent(&self, agent: usize, out: &mut [bool]) -> Result<(), EnvError> {
        if agent >= 2 {
            return Err(EnvError::AgentOutOfRange { agent, n_agents: 2 });
        }
        check_len("avail_actions_agent", 2, out.len())?;
        out.fill(true);
        Ok(())
    }

    fn name(&self) -> &str {
        "two_step"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn play(a: [usize; 2], b: [usize; 2]) -> f32 {
        let mut env = TwoStepGame::new();
        env.reset(0);
        let first = env.step(&a).unwrap();
        assert!(!first.done());
        let second = env.step(&b).unwrap();
        assert!(second.terminated);
        first.reward + second.reward
    }

    #[test]
    fn payoffs_match_the_paper() {
        assert_eq!(play([0, 0], [1, 1]), 7.0);
        assert_eq!(play([0, 1], [0, 1]), 7.0);
        assert_eq!(play([1, 0], [1, 1]), 8.0);
        assert_eq!(play([1, 1], [0, 0]), 0.0);
        assert_eq!(play([1, 1], [0, 1]), 1.0);
    }

    #[test]
    fn stepping_after_the_end_is_an_error() {
        let mut env = TwoStepGame::new();
        env.reset(0);
        env.step(&[0, 0]).unwrap();
        env.step(&[0, 0]).unwrap();
        assert_eq!(env.step(&[0, 0]), Err(EnvError::EpisodeOver));
    }
}
