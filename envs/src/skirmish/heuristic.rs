//! SMAX's scripted policy (`heuristic_enemy.py`, `attack_mode="closest"`), for either team.
//!
//! Per unit and step: shoot the closest shootable opponent, keeping the previous target while
//! it stays shootable (sticky targeting); otherwise walk towards a visible opponent chosen
//! uniformly at random each step, or, with none visible, towards a default target fixed on the
//! first call as the unit's position rotated 180° about the map centre. It never stops,
//! retreats or kites. Decisions read the pre-step state.
//!
//! Extensions: a medivac heals the most injured friend in range, else follows its nearest
//! friend; on maps with terrain the walk follows a grid path instead of a straight line.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::terrain::{greedy_direction, PathFinder};
use super::world::{Team, World};

/// Action index of "stop".
pub const STOP: usize = 4;
/// First target action index.
pub const FIRST_TARGET: usize = 5;

/// The heuristic policy for one team, with its per-unit memory.
#[derive(Debug, Clone)]
pub struct HeuristicPolicy {
    team: Team,
    /// Per team member: the target slot attacked last step, if it is still shootable.
    last_target: Vec<Option<usize>>,
    /// Per team member: the walk target used when no opponent is visible.
    default_target: Vec<Option<[f32; 2]>>,
    visible: Vec<usize>,
    paths: PathFinder,
}

/// World index of opponent slot `k` as seen by `team` (allies see enemies in natural order,
/// enemies see allies in reverse order: SMAX's observation and action order).
pub fn opponent_of_slot(world: &World, team: Team, k: usize) -> usize {
    match team {
        Team::Ally => world.n_allies + k,
        Team::Enemy => world.n_allies - 1 - k,
    }
}

/// World index of friendly slot `k` for a healer of `team` (natural order within the team).
pub fn friend_of_slot(world: &World, team: Team, k: usize) -> usize {
    world.team_range(team).start + k
}

impl HeuristicPolicy {
    /// A policy for `team` with fresh memory.
    pub fn new(team: Team, team_size: usize) -> Self {
        Self {
            team,
            last_target: vec![None; team_size],
            default_target: vec![None; team_size],
            visible: Vec::new(),
            paths: PathFinder::default(),
        }
    }

    /// Forgets everything (call at episode reset).
    pub fn reset(&mut self) {
        self.last_target.fill(None);
        self.default_target.fill(None);
    }

    /// Writes one discrete action per team member into `out`.
    pub fn act(&mut self, world: &World, rng: &mut ChaCha8Rng, out: &mut [usize]) {
        let members = world.team_range(self.team);
        let n_opponents = world.n_units() - members.len();
        for (m, unit) in members.clone().enumerate() {
            let own = world.pos[unit];
            let default = *self.default_target[m]
                .get_or_insert([world.width - own[0], world.height - own[1]]);
            if !world.alive[unit] {
                out[m] = STOP;
                continue;
            }
            if world.types[unit].is_healer() {
                out[m] = self.healer_action(world, unit, default);
                continue;
            }
            let sight = world.stats[unit].sight_range;
            let range = world.stats[unit].attack_range;
            self.visible.clear();
            let mut closest: Option<(f32, usize)> = None;
            let mut last_still_shootable = false;
            for k in 0..n_opponents {
                let other = opponent_of_slot(world, self.team, k);
                if !world.alive[other] {
                    continue;
                }
                let d = world.distance(unit, other);
                if d >= sight {
                    continue;
                }
                self.visible.push(other);
                if d < range {
                    if closest.is_none_or(|(best, _)| d < best) {
                        closest = Some((d, k));
                    }
                    if self.last_target[m] == Some(k) {
                        last_still_shootable = true;
                    }
                }
            }
            let target = if last_still_shootable {
                self.last_target[m]
            } else {
                closest.map(|(_, k)| k)
            };
            self.last_target[m] = target;
            out[m] = match target {
                Some(k) => FIRST_TARGET + k,
                None => {
                    let goal = if self.visible.is_empty() {
                        default
                    } else {
                        world.pos[self.visible[rng.random_range(0..self.visible.len())]]
                    };
                    self.walk(world, own, goal)
                }
            };
        }
    }

    fn healer_action(&mut self, world: &World, unit: usize, default: [f32; 2]) -> usize {
        let members = world.team_range(self.team);
        let mut most_injured: Option<(f32, usize)> = None;
        let mut nearest: Option<(f32, usize)> = None;
        for (k, friend) in members.enumerate() {
            if friend == unit || !world.alive[friend] {
                continue;
            }
            if world.can_target(unit, friend) {
                let missing = world.stats[friend].max_health - world.health[friend];
                if most_injured.is_none_or(|(best, _)| missing > best) {
                    most_injured = Some((missing, k));
                }
            }
            if world.types[friend].is_biological() {
                let d = world.distance(unit, friend);
                if nearest.is_none_or(|(best, _)| d < best) {
                    nearest = Some((d, friend));
                }
            }
        }
        match (most_injured, nearest) {
            (Some((_, k)), _) => FIRST_TARGET + k,
            (None, Some((_, friend))) => self.walk(world, world.pos[unit], world.pos[friend]),
            (None, None) => self.walk(world, world.pos[unit], default),
        }
    }

    fn walk(&mut self, world: &World, from: [f32; 2], to: [f32; 2]) -> usize {
        match &world.terrain {
            Some(terrain) => self.paths.direction(terrain, from, to),
            None => greedy_direction([to[0] - from[0], to[1] - from[1]]),
        }
    }
}
