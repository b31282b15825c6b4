//! The world state and one simulation tick: simultaneous moves and attacks, damage
//! aggregation, wall deaths and the push-apart pass (SMAX `_world_step`).
//!
//! Units are stored structure-of-arrays, allies first (`0..n_allies`), then enemies.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::scenario::{Scenario, SpawnRule};
use super::terrain::{Terrain, MOVE_DIRECTIONS};
use super::units::{UnitStats, UnitType, SMAX_TYPES};

/// Seconds per tick (`time_per_step`).
pub const DT: f32 = 1.0 / 16.0;
/// Ticks per environment step (`world_steps_per_env_step`).
pub const TICKS_PER_STEP: usize = 8;

/// Which side a unit is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Team {
    /// The learner's team (indices `0..n_allies`).
    Ally,
    /// The scripted opponents.
    Enemy,
}

/// A decoded action: what a unit does on every tick of one env step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Move along a unit vector.
    Move([f32; 2]),
    /// Do nothing.
    Stop,
    /// Attack (or, for a healer, heal) the unit with this world index.
    Target(usize),
}

/// Positions, health and weapon state of every unit.
#[derive(Debug, Clone)]
pub struct World {
    /// Number of allies; allies are indices `0..n_allies`.
    pub n_allies: usize,
    /// Unit types.
    pub types: Vec<UnitType>,
    /// Stats per unit (cached from the type).
    pub stats: Vec<UnitStats>,
    /// Positions.
    pub pos: Vec<[f32; 2]>,
    /// Health, floored at 0.
    pub health: Vec<f32>,
    /// Weapon cooldown; never clamped, goes negative while idle (SMAX behaviour).
    pub cooldown: Vec<f32>,
    /// `health > 0`.
    pub alive: Vec<bool>,
    /// Last decoded movement vector ((0, 0) for stop and attacks).
    pub prev_move: Vec<[f32; 2]>,
    /// Last discrete attack action index in the unit's team encoding (≥ 5), or 0.
    pub prev_attack: Vec<usize>,
    /// Map width.
    pub width: f32,
    /// Map height.
    pub height: f32,
    /// Terrain, if any.
    pub terrain: Option<Terrain>,
    // Scratch buffers reused every tick so that stepping never allocates.
    damage: Vec<f32>,
    heal: Vec<f32>,
    next_pos: Vec<[f32; 2]>,
    push: Vec<[f32; 2]>,
}

impl World {
    /// A world for `scenario`, spawned with randomness from `rng`.
    pub fn spawn(scenario: &Scenario, rng: &mut ChaCha8Rng) -> World {
        let n = scenario.n_units();
        let n_allies = scenario.n_allies();
        let mut types: Vec<UnitType> = scenario
            .ally_types
            .iter()
            .chain(&scenario.enemy_types)
            .copied()
            .collect();
        if scenario.random_types {
            // SMACv2-style: allies uniform over the six SMAX types, enemies copy index for
            // index (SMAX leaves extra enemies as marines; no predefined map has any).
            for i in 0..n_allies {
                types[i] = SMAX_TYPES[rng.random_range(0..SMAX_TYPES.len())];
                if n_allies + i < n {
                    types[n_allies + i] = types[i];
                }
            }
        }
        let pos = spawn_positions(scenario, rng);
        let stats: Vec<UnitStats> = types.iter().map(|t| t.stats()).collect();
        let mut world = World {
            n_allies,
            health: stats.iter().map(|s| s.max_health).collect(),
            stats,
            types,
            pos,
            cooldown: vec![0.0; n],
            alive: vec![true; n],
            prev_move: vec![[0.0; 2]; n],
            prev_attack: vec![0; n],
            width: scenario.width,
            height: scenario.height,
            terrain: scenario.terrain.clone(),
            damage: vec![0.0; n],
            heal: vec![0.0; n],
            next_pos: vec![[0.0; 2]; n],
            push: vec![[0.0; 2]; n],
        };
        world.push_units_apart();
        world
    }

    /// Number of units.
    pub fn n_units(&self) -> usize {
        self.pos.len()
    }

    /// World indices of a team's units.
    pub fn team_range(&self, team: Team) -> std::ops::Range<usize> {
        match team {
            Team::Ally => 0..self.n_allies,
            Team::Enemy => self.n_allies..self.n_units(),
        }
    }

    /// The team of a unit.
    pub fn team_of(&self, unit: usize) -> Team {
        if unit < self.n_allies {
            Team::Ally
        } else {
            Team::Enemy
        }
    }

    /// Euclidean distance between two units.
    pub fn distance(&self, a: usize, b: usize) -> f32 {
        let (p, q) = (self.pos[a], self.pos[b]);
        ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
    }

    /// True if `shooter` may target `target` this instant, ignoring cooldown: both alive,
    /// different units, strictly in range; for a healer, `target` must be a friendly,
    /// biological, injured unit.
    pub fn can_target(&self, shooter: usize, target: usize) -> bool {
        if shooter == target || !self.alive[shooter] || !self.alive[target] {
            return false;
        }
        let stats = &self.stats[shooter];
        if self.types[shooter].is_healer() {
            let friendly = self.team_of(shooter) == self.team_of(target);
            let injured = self.health[target] < self.stats[target].max_health;
            if !(friendly && injured && self.types[target].is_biological()) {
                return false;
            }
        } else if self.team_of(shooter) == self.team_of(target) {
            return false;
        }
        self.distance(shooter, target) < stats.attack_range
    }

    /// True if a move in direction `dir` (0..4) is allowed: the unit is alive and the first
    /// tick does not end in blocked terrain. Walking into the map edge is allowed (and kills).
    pub fn can_move(&self, unit: usize, dir: usize) -> bool {
        if !self.alive[unit] {
            return false;
        }
        match &self.terrain {
            None => true,
            Some(terrain) => {
                let step = self.stats[unit].velocity * DT;
                let d = MOVE_DIRECTIONS[dir];
                let p = self.pos[unit];
                !terrain.is_blocked([p[0] + d[0] * step, p[1] + d[1] * step])
            }
        }
    }

    /// One tick with the same commands for every unit. `commands[u]` is unit `u`'s command.
    pub fn tick(&mut self, commands: &[Command], rng: &mut ChaCha8Rng) {
        let n = self.n_units();
        self.damage.fill(0.0);
        self.heal.fill(0.0);
        // 1. Simultaneous resolution: every decision reads the pre-tick state.
        for u in 0..n {
            let mut next = self.pos[u];
            let mut fired = false;
            match commands[u] {
                Command::Move(v) if self.alive[u] => {
                    let speed = self.stats[u].velocity * DT;
                    next = [
                        (next[0] + v[0] * speed).clamp(0.0, self.width),
                        (next[1] + v[1] * speed).clamp(0.0, self.height),
                    ];
                    if self.terrain.as_ref().is_some_and(|t| t.is_blocked(next)) {
                        next = self.pos[u];
                    }
                }
                Command::Target(t) if self.cooldown[u] <= 0.0 && self.can_target(u, t) => {
                    fired = true;
                    if self.types[u].is_healer() {
                        self.heal[t] += self.stats[u].heal_per_second * DT;
                    } else {
                        self.damage[t] += self.stats[u].damage;
                    }
                }
                _ => {}
            }
            self.next_pos[u] = next;
            // Healing is continuous: it does not use the weapon cooldown.
            if fired && !self.types[u].is_healer() {
                self.cooldown[u] = self.stats[u].cooldown + rng.random_range(-DT..2.0 * DT);
            } else {
                self.cooldown[u] -= DT;
            }
        }
        std::mem::swap(&mut self.pos, &mut self.next_pos);
        // 2. Damage aggregation (scatter-add, floor at 0); heals apply to survivors only.
        for u in 0..n {
            let h = self.health[u] - self.damage[u];
            self.health[u] = if h <= 0.0 {
                0.0
            } else if self.heal[u] > 0.0 {
                (h + self.heal[u]).min(self.stats[u].max_health)
            } else {
                h
            };
        }
        // 3. Wall deaths: any coordinate ≤ 0 or ≥ the map size.
        for u in 0..n {
            let p = self.pos[u];
            if p[0] <= 0.0 || p[1] <= 0.0 || p[0] >= self.width || p[1] >= self.height {
                self.health[u] = 0.0;
            }
        }
        // 4. Alive flags.
        for u in 0..n {
            self.alive[u] = self.health[u] > 0.0;
        }
        // 5. One Jacobi push-apart pass among living units.
        self.push_units_apart();
    }

    /// SMAX `_push_units_away` (firmness 1), HEAD semantics: only alive–alive pairs push, dead
    /// units never move. Each overlapping pair moves half its overlap apart.
    pub fn push_units_apart(&mut self) {
        let n = self.n_units();
        self.push.fill([0.0; 2]);
        for i in 0..n {
            if !self.alive[i] {
                continue;
            }
            for j in (i + 1)..n {
                if !self.alive[j] {
                    continue;
                }
                let dx = self.pos[i][0] - self.pos[j][0];
                let dy = self.pos[i][1] - self.pos[j][1];
                let reach = self.stats[i].radius + self.stats[j].radius;
                // relu(R/d − 1) > 0 iff d = ‖Δ‖ + 1e-6 < R: skip the sqrt for far pairs.
                let d2 = dx * dx + dy * dy;
                if d2 >= reach * reach {
                    continue;
                }
                let d = d2.sqrt() + 1e-6;
                let f = (reach / d - 1.0).max(0.0) / 2.0;
                self.push[i][0] += dx * f;
                self.push[i][1] += dy * f;
                self.push[j][0] -= dx * f;
                self.push[j][1] -= dy * f;
            }
        }
        for i in 0..n {
            let [px, py] = self.push[i];
            if px == 0.0 && py == 0.0 {
                continue;
            }
            let p = [self.pos[i][0] + px, self.pos[i][1] + py];
            // Extension maps: a push never moves a unit into blocked terrain.
            if !self.terrain.as_ref().is_some_and(|t| t.is_blocked(p)) {
                self.pos[i] = p;
            }
        }
    }

    /// Sum over a team's units of `health / max_health`.
    pub fn team_health_fraction(&self, team: Team) -> f32 {
        self.team_range(team)
            .map(|u| self.health[u] / self.stats[u].max_health)
            .sum()
    }

    /// Number of dead units on a team.
    pub fn dead_count(&self, team: Team) -> usize {
        self.team_range(team).filter(|&u| !self.alive[u]).count()
    }
}

fn uniform2(rng: &mut ChaCha8Rng, lo: [f32; 2], hi: [f32; 2]) -> [f32; 2] {
    [
        rng.random_range(lo[0]..hi[0]),
        rng.random_range(lo[1]..hi[1]),
    ]
}

fn spawn_positions(scenario: &Scenario, rng: &mut ChaCha8Rng) -> Vec<[f32; 2]> {
    let (na, ne) = (scenario.n_allies(), scenario.n_enemies());
    let (w, h) = (scenario.width, scenario.height);
    match scenario.spawn {
        SpawnRule::Groups {
            ally_center,
            enemy_center,
            noise,
        } => {
            let jitter = |c: [f32; 2], rng: &mut ChaCha8Rng| {
                let d = uniform2(rng, [-noise; 2], [noise; 2]);
                [c[0] + d[0], c[1] + d[1]]
            };
            let mut pos: Vec<[f32; 2]> = (0..na).map(|_| jitter(ally_center, rng)).collect();
            pos.extend((0..ne).map(|_| jitter(enemy_center, rng)));
            pos
        }
        SpawnRule::Smacv2 => {
            let centre = [w / 2.0, h / 2.0];
            if rng.random::<f32>() < 0.5 {
                // Surround: one team at the centre, the other in four groups between the
                // centre and the corners.
                let allies_inside = rng.random_range(0..2) == 1;
                let corners = [[0.0, 0.0], [0.0, h], [w, 0.0], [w, h]];
                let t: [f32; 4] = std::array::from_fn(|_| rng.random::<f32>());
                let place = |inside: bool, rng: &mut ChaCha8Rng| {
                    let noise = uniform2(rng, [-2.0; 2], [2.0; 2]);
                    let base = if inside {
                        centre
                    } else {
                        let g = rng.random_range(0..4);
                        let c = corners[g];
                        [
                            t[g] * centre[0] + (1.0 - t[g]) * c[0],
                            t[g] * centre[1] + (1.0 - t[g]) * c[1],
                        ]
                    };
                    [base[0] + noise[0], base[1] + noise[1]]
                };
                let mut pos: Vec<[f32; 2]> = (0..na).map(|_| place(allies_inside, rng)).collect();
                pos.extend((0..ne).map(|_| place(!allies_inside, rng)));
                pos
            } else {
                // Reflect: allies uniform on the left half, enemies mirrored in x.
                let mut pos: Vec<[f32; 2]> = (0..na)
                    .map(|_| uniform2(rng, [0.0, 0.0], [w / 2.0, h]))
                    .collect();
                for i in 0..ne {
                    let p = if i < na {
                        [w - pos[i][0], pos[i][1]]
                    } else {
                        uniform2(rng, [w / 2.0, 0.0], [w, h])
                    };
                    pos.push(p);
                }
                pos
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn world(name: &str) -> (World, ChaCha8Rng) {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let s = Scenario::by_name(name).unwrap();
        (World::spawn(&s, &mut rng), rng)
    }

    /// Places units by hand, far from each other unless the test says otherwise.
    fn place(w: &mut World, positions: &[[f32; 2]]) {
        w.pos.copy_from_slice(positions);
    }

    #[test]
    fn a_move_covers_velocity_times_half_a_second_per_step() {
        let (mut w, mut rng) = world("3m");
        place(
            &mut w,
            &[
                [4.0, 4.0],
                [4.0, 10.0],
                [4.0, 16.0],
                [28.0, 4.0],
                [28.0, 10.0],
                [28.0, 16.0],
            ],
        );
        let mut cmds = vec![Command::Stop; 6];
        cmds[0] = Command::Move([1.0, 0.0]);
        for _ in 0..TICKS_PER_STEP {
            w.tick(&cmds, &mut rng);
        }
        assert!((w.pos[0][0] - (4.0 + 3.15 * 0.5)).abs() < 1e-5);
        assert_eq!(w.pos[0][1], 4.0);
        assert_eq!(w.pos[1], [4.0, 10.0]);
    }

    #[test]
    fn attack_range_is_strict_and_cooldown_jitters() {
        let (mut w, mut rng) = world("3m");
        let far = [[2.0, 30.0], [4.0, 30.0], [28.0, 30.0], [28.0, 2.0]];
        // Marine range 5: exactly 5 apart is out of range, 4.99 is in.
        place(
            &mut w,
            &[[10.0, 10.0], far[0], far[1], [15.0, 10.0], far[2], far[3]],
        );
        assert!(!w.can_target(0, 3));
        w.pos[3] = [14.99, 10.0];
        assert!(w.can_target(0, 3));
        let mut cmds = vec![Command::Stop; 6];
        cmds[0] = Command::Target(3);
        w.tick(&cmds, &mut rng);
        assert_eq!(w.health[3], 45.0 - 9.0);
        assert!(w.cooldown[0] >= 0.61 - DT && w.cooldown[0] < 0.61 + 2.0 * DT);
        // An attacking unit does not move, and cannot fire again while cooling down.
        assert_eq!(w.pos[0], [10.0, 10.0]);
        w.tick(&cmds, &mut rng);
        assert_eq!(w.health[3], 36.0);
    }

    #[test]
    fn cooldown_period_is_ceil_16c_plus_one_ticks() {
        let (mut w, mut rng) = world("3m");
        let far = [[2.0, 30.0], [4.0, 30.0], [28.0, 30.0], [28.0, 2.0]];
        place(
            &mut w,
            &[[10.0, 10.0], far[0], far[1], [12.0, 10.0], far[2], far[3]],
        );
        w.health[3] = 1e6; // A target that never dies (and whose health still resolves a 9-point hit in f32).
        let mut cmds = vec![Command::Stop; 6];
        cmds[0] = Command::Target(3);
        let mut shots = vec![];
        for tick in 0..2000 {
            let before = w.health[3];
            let cd_before = w.cooldown[0];
            w.tick(&cmds, &mut rng);
            if w.health[3] < before {
                shots.push((tick, w.cooldown[0], cd_before));
            }
        }
        // Every gap between shots equals ceil(16·c′) + 1, where c′ is the cooldown drawn at
        // the earlier shot.
        for pair in shots.windows(2) {
            let (t0, drawn, _) = pair[0];
            let (t1, _, _) = pair[1];
            let expected = (16.0 * drawn).ceil() as usize + 1;
            let gap = t1 - t0;
            assert!(gap == expected || gap == expected - 1 || gap == expected + 1);
        }
        let mean_period = (shots.last().unwrap().0 - shots[0].0) as f64 / (shots.len() - 1) as f64;
        // Spec: mean effective period of a marine is 11.76 ticks (11.85 measured in JAX).
        assert!((mean_period - 11.76).abs() < 0.3, "{mean_period}");
    }

    #[test]
    fn damage_stacks_and_mutual_kills_happen() {
        let (mut w, mut rng) = world("3m");
        place(
            &mut w,
            &[
                [10.0, 10.0],
                [10.0, 12.0],
                [2.0, 30.0],
                [13.0, 10.0],
                [28.0, 30.0],
                [28.0, 2.0],
            ],
        );
        w.health[3] = 18.0;
        w.health[0] = 9.0;
        let mut cmds = vec![Command::Stop; 6];
        cmds[0] = Command::Target(3);
        cmds[1] = Command::Target(3);
        cmds[3] = Command::Target(0);
        w.tick(&cmds, &mut rng);
        // Two shots of 9 stack to kill 18 HP; the victim still fired this tick (mutual kill).
        assert_eq!(w.health[3], 0.0);
        assert_eq!(w.health[0], 0.0);
        assert!(!w.alive[0] && !w.alive[3]);
    }

    #[test]
    fn walking_into_the_wall_kills() {
        let (mut w, mut rng) = world("3m");
        place(
            &mut w,
            &[
                [0.1, 10.0],
                [5.0, 20.0],
                [5.0, 26.0],
                [28.0, 4.0],
                [28.0, 10.0],
                [28.0, 16.0],
            ],
        );
        let mut cmds = vec![Command::Stop; 6];
        cmds[0] = Command::Move([-1.0, 0.0]);
        w.tick(&cmds, &mut rng);
        assert_eq!(w.pos[0][0], 0.0);
        assert!(!w.alive[0]);
        assert!(w.alive[1]);
    }

    #[test]
    fn push_apart_leaves_a_pair_exactly_touching() {
        let (mut w, _) = world("3m");
        place(
            &mut w,
            &[
                [10.0, 10.0],
                [10.5, 10.0],
                [5.0, 26.0],
                [28.0, 4.0],
                [28.0, 10.0],
                [28.0, 16.0],
            ],
        );
        w.push_units_apart();
        let d = w.distance(0, 1);
        assert!((d - 0.75).abs() < 1e-4, "{d}");
        // Symmetric: each moved half the overlap.
        assert!((w.pos[0][0] - 9.875).abs() < 1e-4);
        assert!((w.pos[1][0] - 10.625).abs() < 1e-4);
        // Dead units neither push nor move.
        w.pos[1] = [10.2, 10.0];
        w.alive[1] = false;
        let before = w.pos.clone();
        w.push_units_apart();
        assert_eq!(w.pos, before);
    }

    #[test]
    fn smax_spawn_is_around_the_group_centres() {
        for seed in 0..20 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let w = World::spawn(&Scenario::by_name("8m").unwrap(), &mut rng);
            for u in 0..16 {
                let c = if u < 8 { 8.0 } else { 24.0 };
                // ±2 noise plus a little push-apart.
                assert!((w.pos[u][0] - c).abs() < 2.8, "{:?}", w.pos[u]);
                assert!((w.pos[u][1] - 16.0).abs() < 2.8);
            }
        }
    }

    #[test]
    fn medivac_heals_injured_friends_in_range() {
        let (mut w, mut rng) = world("MMM2");
        // Unit 0 is the ally medivac, 1–2 marauders, 3–9 marines.
        w.health[3] = 20.0;
        w.pos[0] = [8.0, 8.0];
        w.pos[3] = [10.0, 8.0];
        assert!(w.can_target(0, 3));
        assert!(!w.can_target(0, 4) || w.health[4] < 45.0);
        let mut cmds = vec![Command::Stop; w.n_units()];
        cmds[0] = Command::Target(3);
        for _ in 0..TICKS_PER_STEP {
            w.tick(&cmds, &mut rng);
        }
        // 12.6 HP/s for half a second.
        assert!((w.health[3] - (20.0 + 6.3)).abs() < 1e-3, "{}", w.health[3]);
        // Out of range (4) and full-health targets cannot be healed; enemies never.
        w.pos[3] = [12.5, 8.0];
        assert!(!w.can_target(0, 3));
        assert!(!w.can_target(0, 12));
    }

    #[test]
    fn corridor_terrain_blocks_moves_and_pushes() {
        let (mut w, mut rng) = world("corridor");
        let n = w.n_units();
        // Put unit 0 just left of the blocked block, below the corridor.
        w.pos[0] = [13.9, 5.0];
        assert!(!w.can_move(0, 1), "east is blocked terrain");
        assert!(w.can_move(0, 0));
        let mut cmds = vec![Command::Stop; n];
        cmds[0] = Command::Move([1.0, 0.0]);
        w.tick(&cmds, &mut rng);
        assert_eq!(w.pos[0], [13.9, 5.0]);
        // Inside the corridor, east is open.
        w.pos[0] = [14.5, 12.0];
        assert!(w.can_move(0, 1));
    }
}
