//! [`FootballEnv`]: the GRF academy protocol of CDS/GoMARL behind [`MultiAgentEnv`].

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::actions::{Action, N_ACTIONS};
use super::game::{Ending, Match, Side};
use super::pitch::{to_env, velocity_to_env};
use super::scenario::FootballScenario;
use crate::env::{check_len, EnvInfo, MultiAgentEnv, Step, StepInfo};
use crate::error::EnvError;

/// Which reward the learner gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FootballReward {
    /// The pymarl protocol (CDS, GoMARL, the paper's baselines): +100 when the left team
    /// scores, −1 on any other terminal step (the time limit included), 0 otherwise.
    #[default]
    Protocol,
    /// GRF's `scoring,checkpoints`, summed over agents: ±1 per goal per agent, plus 0.1 for
    /// each of 10 distance checkpoints collected while that agent has the ball (all remaining
    /// ones paid on a goal).
    ScoringCheckpoints,
}

/// Checkpoint thresholds on the ball's env distance to the goal: `0.99 − (0.8/9)·k`.
fn checkpoint_threshold(k: usize) -> f32 {
    0.99 - (0.8 / 9.0) * k as f32
}

/// A football academy scenario with the left team's agents as learners.
#[derive(Debug, Clone)]
pub struct FootballEnv {
    scenario: FootballScenario,
    reward_kind: FootballReward,
    game: Match,
    rng: ChaCha8Rng,
    steps: usize,
    over: bool,
    checkpoints: Vec<usize>,
}

impl FootballEnv {
    /// An environment for `scenario` with the protocol reward.
    pub fn new(scenario: FootballScenario) -> Self {
        Self::with_reward(scenario, FootballReward::Protocol)
    }

    /// An environment for `scenario` with the given reward.
    pub fn with_reward(scenario: FootballScenario, reward_kind: FootballReward) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let game = Match::new(&scenario, &mut rng);
        let n = scenario.n_agents;
        Self {
            scenario,
            reward_kind,
            game,
            rng,
            steps: 0,
            over: false,
            checkpoints: vec![0; n],
        }
    }

    /// The match (read-only).
    pub fn game(&self) -> &Match {
        &self.game
    }

    /// The match, for scenario tests and scripted set-ups.
    pub fn game_mut(&mut self) -> &mut Match {
        &mut self.game
    }

    /// The scenario.
    pub fn scenario(&self) -> &FootballScenario {
        &self.scenario
    }

    fn checkpoint_reward(&mut self, scored: bool) -> f32 {
        let mut total = 0.0;
        for agent in 0..self.scenario.n_agents {
            if scored {
                total += 0.1 * (10 - self.checkpoints[agent]) as f32;
                self.checkpoints[agent] = 10;
                continue;
            }
            if self.game.owner != Some((Side::Left, self.game.agents[agent])) {
                continue;
            }
            let b = to_env(self.game.ball.pos);
            let d = ((b[0] - 1.0).powi(2) + b[1].powi(2)).sqrt();
            while self.checkpoints[agent] < 10 && d <= checkpoint_threshold(self.checkpoints[agent])
            {
                self.checkpoints[agent] += 1;
                total += 0.1;
            }
        }
        total
    }

    fn write_fields(&self, ego: Option<usize>, out: &mut [f32]) {
        let g = &self.game;
        let origin = ego.map_or([0.0, 0.0], |e| to_env(g.left[g.agents[e]].pos));
        let rel = |p: [f32; 2]| {
            let q = to_env(p);
            [q[0] - origin[0], q[1] - origin[1]]
        };
        let mut w = 0;
        let mut put = |v: &[f32]| {
            out[w..w + v.len()].copy_from_slice(v);
            w += v.len();
        };
        let mates: Vec<usize> = (0..g.agents.len()).filter(|&a| Some(a) != ego).collect();
        match ego {
            Some(e) => {
                // Observation: ego position, teammates relative, ego direction, teammates'.
                let me = &g.left[g.agents[e]];
                put(&to_env(me.pos));
                for &a in &mates {
                    put(&rel(g.left[g.agents[a]].pos));
                }
                put(&velocity_to_env(me.vel));
                for &a in &mates {
                    put(&velocity_to_env(g.left[g.agents[a]].vel));
                }
            }
            None => {
                // State: every controlled player's absolute position, then directions.
                for &a in &mates {
                    put(&to_env(g.left[g.agents[a]].pos));
                }
                for &a in &mates {
                    put(&velocity_to_env(g.left[g.agents[a]].vel));
                }
            }
        }
        for &o in &self.scenario.observed_opponents {
            put(&rel(g.right[o].pos));
        }
        for &o in &self.scenario.observed_opponents {
            put(&velocity_to_env(g.right[o].vel));
        }
        put(&rel(g.ball.pos));
        put(&[g.ball.z]);
        let bv = velocity_to_env(g.ball.vel);
        put(&[bv[0], bv[1], g.ball.vz * super::pitch::STEP_SECONDS]);
    }
}

impl MultiAgentEnv for FootballEnv {
    fn info(&self) -> EnvInfo {
        EnvInfo {
            n_agents: self.scenario.n_agents,
            n_actions: N_ACTIONS,
            obs_dim: self.scenario.obs_dim(),
            state_dim: self.scenario.state_dim(),
            episode_limit: self.scenario.episode_limit,
        }
    }

    fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.game = Match::new(&self.scenario, &mut self.rng);
        self.steps = 0;
        self.over = false;
        self.checkpoints.fill(0);
    }

    fn step(&mut self, actions: &[usize]) -> Result<Step, EnvError> {
        if self.over {
            return Err(EnvError::EpisodeOver);
        }
        let n = self.scenario.n_agents;
        if actions.len() != n {
            return Err(EnvError::WrongActionCount {
                expected: n,
                actual: actions.len(),
            });
        }
        let mut decoded = Vec::with_capacity(n);
        for (agent, &action) in actions.iter().enumerate() {
            decoded.push(
                Action::from_index(action).ok_or(EnvError::ActionOutOfRange {
                    agent,
                    action,
                    n_actions: N_ACTIONS,
                })?,
            );
        }
        for (agent, action) in decoded.into_iter().enumerate() {
            self.game.apply_action(agent, action);
        }
        let ending = self.game.step(&mut self.rng);
        self.steps += 1;
        let scored = ending == Some(Ending::LeftGoal);
        let terminated = ending.is_some();
        let truncated = !terminated && self.steps >= self.scenario.episode_limit;
        self.over = terminated || truncated;
        let reward = match self.reward_kind {
            FootballReward::Protocol => {
                if scored {
                    100.0
                } else if self.over {
                    -1.0
                } else {
                    0.0
                }
            }
            FootballReward::ScoringCheckpoints => {
                let scoring = match ending {
                    Some(Ending::LeftGoal) => 1.0,
                    Some(Ending::RightGoal) => -1.0,
                    _ => 0.0,
                };
                scoring * n as f32 + self.checkpoint_reward(scored)
            }
        };
        Ok(Step {
            reward,
            terminated,
            truncated,
            info: StepInfo {
                battle_won: scored,
                dead_allies: 0,
                dead_enemies: 0,
            },
        })
    }

    fn obs_agent(&self, agent: usize, out: &mut [f32]) -> Result<(), EnvError> {
        let n_agents = self.scenario.n_agents;
        if agent >= n_agents {
            return Err(EnvError::AgentOutOfRange { agent, n_agents });
        }
        check_len("obs_agent", self.scenario.obs_dim(), out.len())?;
        self.write_fields(Some(agent), out);
        Ok(())
    }

    fn state(&self, out: &mut [f32]) -> Result<(), EnvError> {
        check_len("state", self.scenario.state_dim(), out.len())?;
        self.write_fields(None, out);
        Ok(())
    }

    fn avail_actions_agent(&self, agent: usize, out: &mut [bool]) -> Result<(), EnvError> {
        let n_agents = self.scenario.n_agents;
        if agent >= n_agents {
            return Err(EnvError::AgentOutOfRange { agent, n_agents });
        }
        check_len("avail_actions_agent", N_ACTIONS, out.len())?;
        // CDS/GoMARL: all 19 actions are always available.
        out.fill(true);
        Ok(())
    }

    fn name(&self) -> &str {
        self.scenario.name
    }

    fn as_render(&self) -> Option<&dyn crate::replay::Render> {
        Some(self)
    }
}

impl crate::replay::Render for FootballEnv {
    fn arena(&self) -> crate::replay::Arena {
        crate::replay::Arena {
            width: 2.0 * super::pitch::HALF_LENGTH,
            height: 2.0 * super::pitch::HALF_WIDTH,
            blocked: vec![],
        }
    }

    fn frame(&self) -> crate::replay::Frame {
        let g = &self.game;
        let shift = |p: [f32; 2]| {
            (
                p[0] + super::pitch::HALF_LENGTH,
                p[1] + super::pitch::HALF_WIDTH,
            )
        };
        let mut sprites = Vec::new();
        // The controlled players first, in agent order (as the skirmish maps list their
        // allies), then the left team's other players, then the right team.
        let left_order = g
            .agents
            .iter()
            .copied()
            .chain((0..g.left.len()).filter(|i| !g.agents.contains(i)));
        let right_order = 0..g.right.len();
        for (team, players, order) in [
            (0u8, &g.left, left_order.collect::<Vec<_>>()),
            (1u8, &g.right, right_order.collect::<Vec<_>>()),
        ] {
            for i in order {
                let p = &players[i];
                let (x, y) = shift(p.pos);
                let controlled = team == 0 && g.agents.contains(&i);
                let keeper = p.role == super::scenario::Role::Goalkeeper;
                sprites.push(crate::replay::Sprite {
                    x,
                    y,
                    radius: 0.9,
                    team,
                    health: 1.0,
                    label: if keeper {
                        'g'
                    } else if controlled {
                        'a'
                    } else {
                        'p'
                    },
                });
            }
        }
        let (x, y) = shift(g.ball.pos);
        sprites.push(crate::replay::Sprite {
            x,
            y,
            radius: 0.5,
            team: 2,
            health: 1.0,
            label: 'o',
        });
        crate::replay::Frame {
            step: self.steps,
            reward: 0.0,
            sprites,
        }
    }
}
