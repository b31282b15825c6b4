//! [`SkirmishEnv`]: the ally team as agents against the heuristic enemy
//! (JaxMARL's `HeuristicEnemySMAX`), behind [`MultiAgentEnv`].

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::heuristic::{friend_of_slot, opponent_of_slot, HeuristicPolicy, FIRST_TARGET, STOP};
use super::observe::{
    write_observation, write_smac_state, write_state, Layout, SmacLayout, StateKind,
};
use super::scenario::Scenario;
use super::terrain::MOVE_DIRECTIONS;
use super::world::{Command, Team, World, TICKS_PER_STEP};
use crate::env::{check_len, EnvInfo, MultiAgentEnv, Step, StepInfo};
use crate::error::EnvError;

/// Reward bonus for winning (`won_battle_bonus`).
pub const WIN_BONUS: f32 = 1.0;

/// A skirmish: the learner controls the allies; the enemies follow [`HeuristicPolicy`].
#[derive(Debug, Clone)]
pub struct SkirmishEnv {
    scenario: Scenario,
    layout: Layout,
    world: World,
    rng: ChaCha8Rng,
    enemy_policy: HeuristicPolicy,
    steps: usize,
    over: bool,
    enemy_actions: Vec<usize>,
    commands: Vec<Command>,
    health_before: Vec<f32>,
    state_kind: StateKind,
    smac: SmacLayout,
    /// The allies' last actions (SMAC's state), `None` before the first step.
    last_actions: Option<Vec<usize>>,
}

impl SkirmishEnv {
    /// An environment for `scenario` with SMAC's state, reset with seed 0.
    pub fn new(scenario: Scenario) -> Self {
        Self::with_state(scenario, StateKind::default())
    }

    /// An environment for `scenario` reporting the `state_kind` global state, reset with seed 0.
    pub fn with_state(scenario: Scenario, state_kind: StateKind) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let world = World::spawn(&scenario, &mut rng);
        let layout = Layout {
            type_bits: scenario.type_bits,
            n_ally_actions: scenario.n_ally_actions(),
            n_enemy_actions: scenario.n_enemy_actions(),
        };
        let n = scenario.n_units();
        let mut env = Self {
            enemy_policy: HeuristicPolicy::new(Team::Enemy, scenario.n_enemies()),
            enemy_actions: vec![STOP; scenario.n_enemies()],
            commands: vec![Command::Stop; n],
            health_before: vec![0.0; n],
            state_kind,
            smac: SmacLayout::new(&scenario),
            last_actions: None,
            scenario,
            layout,
            world,
            rng,
            steps: 0,
            over: false,
        };
        env.reset(0);
        env
    }

    /// The map.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// Which global state [`MultiAgentEnv::state`] writes.
    pub fn state_kind(&self) -> StateKind {
        self.state_kind
    }

    /// Length of the global state.
    pub fn state_dim(&self) -> usize {
        match self.state_kind {
            StateKind::Smac => self.smac.dim(),
            StateKind::Smax => self.scenario.state_dim(),
        }
    }

    /// The current world state (read-only).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Env steps taken in this episode.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Mutable world access for scenario tests and scripted set-ups.
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// Writes the observation of any unit (ally or enemy) by world index, e.g. to inspect the
    /// enemy's view.
    pub fn observe_unit(&self, unit: usize, out: &mut [f32]) -> Result<(), EnvError> {
        if unit >= self.world.n_units() {
            return Err(EnvError::AgentOutOfRange {
                agent: unit,
                n_agents: self.world.n_units(),
            });
        }
        check_len("observe_unit", self.scenario.obs_dim(), out.len())?;
        write_observation(&self.world, &self.layout, unit, out);
        Ok(())
    }

    /// Decodes a discrete action of `unit` (world index) into a per-tick command.
    fn decode(&self, unit: usize, action: usize) -> Command {
        let team = self.world.team_of(unit);
        match action {
            0..=3 => Command::Move(MOVE_DIRECTIONS[action]),
            STOP => Command::Stop,
            _ if self.world.types[unit].is_healer() => {
                Command::Target(friend_of_slot(&self.world, team, action - FIRST_TARGET))
            }
            _ => Command::Target(opponent_of_slot(&self.world, team, action - FIRST_TARGET)),
        }
    }

    /// SMAX availability for `unit` (world index): stop always; moves iff alive (and, on
    /// terrain maps, not into blocked terrain); target `k` iff alive and the target is valid
    /// and strictly in range (cooldown ignored).
    fn avail(&self, unit: usize, action: usize) -> bool {
        let w = &self.world;
        let team = w.team_of(unit);
        match action {
            0..=3 => w.can_move(unit, action),
            STOP => true,
            _ => {
                let k = action - FIRST_TARGET;
                let (slots, target) = if w.types[unit].is_healer() {
                    (w.team_range(team).len(), friend_of_slot(w, team, k))
                } else {
                    let n_opp = w.n_units() - w.team_range(team).len();
                    if k >= n_opp {
                        return false;
                    }
                    (n_opp, opponent_of_slot(w, team, k))
                };
                k < slots && w.can_target(unit, target)
            }
        }
    }
}

impl MultiAgentEnv for SkirmishEnv {
    fn info(&self) -> EnvInfo {
        EnvInfo {
            n_agents: self.scenario.n_allies(),
            n_actions: self.scenario.n_ally_actions(),
            obs_dim: self.scenario.obs_dim(),
            state_dim: self.state_dim(),
            episode_limit: self.scenario.max_steps + 1,
        }
    }

    fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.world = World::spawn(&self.scenario, &mut self.rng);
        self.enemy_policy.reset();
        self.steps = 0;
        self.over = false;
        self.last_actions = None;
    }

    fn step(&mut self, actions: &[usize]) -> Result<Step, EnvError> {
        if self.over {
            return Err(EnvError::EpisodeOver);
        }
        let (n_allies, n_actions) = (self.scenario.n_allies(), self.scenario.n_ally_actions());
        crate::env::check_joint_action(actions, n_allies, n_actions, |a, k| self.avail(a, k))?;
        // Enemy decisions read the pre-step state, like the allies'.
        self.enemy_policy
            .act(&self.world, &mut self.rng, &mut self.enemy_actions);
        for (unit, &action) in actions.iter().chain(&self.enemy_actions).enumerate() {
            self.commands[unit] = self.decode(unit, action);
            self.world.prev_move[unit] = match self.commands[unit] {
                Command::Move(v) => v,
                _ => [0.0; 2],
            };
            self.world.prev_attack[unit] = if action >= FIRST_TARGET { action } else { 0 };
        }
        match &mut self.last_actions {
            Some(last) => last.copy_from_slice(actions),
            None => self.last_actions = Some(actions.to_vec()),
        }
        self.health_before.copy_from_slice(&self.world.health);
        for _ in 0..TICKS_PER_STEP {
            self.world.tick(&self.commands, &mut self.rng);
        }
        // Damage dealt to the enemies, as a fraction of their health, averaged over enemies.
        // Healing never counts (SMAX has none; on MMM2 a healed enemy must not pay the allies).
        let enemies = self.world.team_range(Team::Enemy);
        let n_enemies = enemies.len();
        let damage: f32 = enemies
            .map(|u| {
                (self.health_before[u] - self.world.health[u]).max(0.0)
                    / self.world.stats[u].max_health
            })
            .sum::<f32>()
            / n_enemies as f32;
        let dead_allies = self.world.dead_count(Team::Ally);
        let dead_enemies = self.world.dead_count(Team::Enemy);
        let allies_wiped = dead_allies == n_allies;
        let enemies_wiped = dead_enemies == n_enemies;
        let battle_won = enemies_wiped && !allies_wiped;
        let terminated = allies_wiped || enemies_wiped;
        // SMAX checks the time limit before incrementing the step counter: 101-step episodes.
        let truncated = !terminated && self.steps >= self.scenario.max_steps;
        self.steps += 1;
        self.over = terminated || truncated;
        Ok(Step {
            reward: damage + if battle_won { WIN_BONUS } else { 0.0 },
            terminated,
            truncated,
            info: StepInfo {
                battle_won,
                dead_allies,
                dead_enemies,
            },
        })
    }

    fn obs_agent(&self, agent: usize, out: &mut [f32]) -> Result<(), EnvError> {
        let n_agents = self.scenario.n_allies();
        if agent >= n_agents {
            return Err(EnvError::AgentOutOfRange { agent, n_agents });
        }
        self.observe_unit(agent, out)
    }

    fn state(&self, out: &mut [f32]) -> Result<(), EnvError> {
        check_len("state", self.state_dim(), out.len())?;
        match self.state_kind {
            StateKind::Smac => {
                write_smac_state(&self.world, &self.smac, self.last_actions.as_deref(), out)
            }
            StateKind::Smax => write_state(&self.world, &self.layout, out),
        }
        Ok(())
    }

    fn avail_actions_agent(&self, agent: usize, out: &mut [bool]) -> Result<(), EnvError> {
        let n_agents = self.scenario.n_allies();
        if agent >= n_agents {
            return Err(EnvError::AgentOutOfRange { agent, n_agents });
        }
        check_len(
            "avail_actions_agent",
            self.scenario.n_ally_actions(),
            out.len(),
        )?;
        for (action, slot) in out.iter_mut().enumerate() {
            *slot = self.avail(agent, action);
        }
        Ok(())
    }

    fn name(&self) -> &str {
        self.scenario.name
    }

    fn as_render(&self) -> Option<&dyn crate::replay::Render> {
        Some(self)
    }
}

impl crate::replay::Render for SkirmishEnv {
    fn arena(&self) -> crate::replay::Arena {
        let blocked = match &self.world.terrain {
            None => vec![],
            Some(t) => (0..t.height())
                .flat_map(|y| (0..t.width()).map(move |x| (x, y)))
                .filter(|&(x, y)| t.is_blocked_cell(x, y))
                .collect(),
        };
        crate::replay::Arena {
            width: self.world.width,
            height: self.world.height,
            blocked,
        }
    }

    fn frame(&self) -> crate::replay::Frame {
        let w = &self.world;
        crate::replay::Frame {
            step: self.steps,
            reward: 0.0,
            sprites: (0..w.n_units())
                .map(|u| crate::replay::Sprite {
                    x: w.pos[u][0],
                    y: w.pos[u][1],
                    radius: w.stats[u].radius,
                    team: (w.team_of(u) == Team::Enemy) as u8,
                    health: w.health[u] / w.stats[u].max_health,
                    label: w.types[u].short(),
                })
                .collect(),
        }
    }
}
