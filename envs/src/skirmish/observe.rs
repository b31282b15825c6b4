//! SMAX's `unit_list` observation and world state (`get_obs_unit_list`, `get_world_state`).

use super::world::{Team, World};

/// Layout constants derived from a scenario, shared by observation and state writers.
#[derive(Debug, Clone, Copy)]
pub struct Layout {
    /// Length of the unit-type one-hot.
    pub type_bits: usize,
    /// Discrete actions of the ally team.
    pub n_ally_actions: usize,
    /// Discrete actions of the enemy team.
    pub n_enemy_actions: usize,
}

impl Layout {
    /// Features per observed unit.
    pub fn unit_features(&self) -> usize {
        7 + self.type_bits
    }

    /// Own features.
    pub fn own_features(&self) -> usize {
        4 + self.type_bits
    }

    fn n_actions(&self, team: Team) -> usize {
        match team {
            Team::Ally => self.n_ally_actions,
            Team::Enemy => self.n_enemy_actions,
        }
    }
}

/// Order in which `observer` sees the other units: for an ally the other allies in
/// increasing index, then the enemies in increasing index; for an enemy (SMAX quirk, kept on
/// purpose) the other enemies in *decreasing* index, then the allies in decreasing index.
pub fn observation_order(world: &World, observer: usize) -> impl Iterator<Item = usize> + '_ {
    let n = world.n_units();
    let na = world.n_allies;
    let (ally_view, enemy_view) = if observer < na {
        (Some((0..na).chain(na..n)), None)
    } else {
        (None, Some((na..n).rev().chain((0..na).rev())))
    };
    ally_view
        .into_iter()
        .flatten()
        .chain(enemy_view.into_iter().flatten())
        .filter(move |&j| j != observer)
}

/// Writes `observer`'s observation: (N−1) blocks of other-unit features, then own features.
/// `out` must have length `unit_features·(N−1) + own_features`.
pub fn write_observation(world: &World, layout: &Layout, observer: usize, out: &mut [f32]) {
    out.fill(0.0);
    let uf = layout.unit_features();
    let i = observer;
    if world.alive[i] {
        let sight = world.stats[i].sight_range;
        for (slot, j) in observation_order(world, i).enumerate() {
            if !world.alive[j] {
                continue;
            }
            let dx = world.pos[j][0] - world.pos[i][0];
            let dy = world.pos[j][1] - world.pos[i][1];
            if (dx * dx + dy * dy).sqrt() >= sight {
                continue;
            }
            let block = &mut out[slot * uf..(slot + 1) * uf];
            let stats = &world.stats[j];
            block[0] = world.health[j] / stats.max_health;
            block[1] = dx / sight;
            block[2] = dy / sight;
            block[3] = world.prev_move[j][0];
            block[4] = world.prev_move[j][1];
            let team_actions = layout.n_actions(world.team_of(j));
            block[5] = world.prev_attack[j] as f32 / (team_actions - 1) as f32;
            block[6] = (world.cooldown[j] / stats.cooldown).clamp(0.0, 1.0);
            block[7 + world.types[j].index()] = 1.0;
        }
        let own = &mut out[(world.n_units() - 1) * uf..];
        let stats = &world.stats[i];
        own[0] = world.health[i] / stats.max_health;
        own[1] = world.pos[i][0] / world.width;
        own[2] = world.pos[i][1] / world.height;
        own[3] = (world.cooldown[i] / stats.cooldown).clamp(0.0, 1.0);
        own[4 + world.types[i].index()] = 1.0;
    }
}

/// Writes the world state: per unit `[health/max, x, y, cooldown, type one-hot]` (raw
/// position and raw, unclipped cooldown; zeros if dead), then the N team ids (0 ally,
/// 1 enemy), then the N raw type ids.
pub fn write_state(world: &World, layout: &Layout, out: &mut [f32]) {
    out.fill(0.0);
    let n = world.n_units();
    let of = layout.own_features();
    for u in 0..n {
        if world.alive[u] {
            let block = &mut out[u * of..(u + 1) * of];
            block[0] = world.health[u] / world.stats[u].max_health;
            block[1] = world.pos[u][0];
            block[2] = world.pos[u][1];
            block[3] = world.cooldown[u];
            block[4 + world.types[u].index()] = 1.0;
        }
        out[n * of + u] = match world.team_of(u) {
            Team::Ally => 0.0,
            Team::Enemy => 1.0,
        };
        out[n * of + n + u] = world.types[u].index() as f32;
    }
}
