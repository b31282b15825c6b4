//! Scenarios (maps): team compositions, spawn rules, map size, terrain and time limit.
//!
//! The fourteen SMAX maps follow `MAP_NAME_TO_SCENARIO` in `smax_env.py`. `MMM2` and
//! `corridor` are this project's extensions (SMAX has neither a healer nor terrain); their
//! docs below say what comes from SMAC and what is our choice.

use super::terrain::Terrain;
use super::units::UnitType;

/// How units are placed at reset.
#[derive(Debug, Clone, PartialEq)]
pub enum SpawnRule {
    /// SMAX's default: each team at one point plus independent U(−noise, noise)² per unit.
    Groups {
        /// Centre of the ally group.
        ally_center: [f32; 2],
        /// Centre of the enemy group.
        enemy_center: [f32; 2],
        /// Half-width of the uniform per-unit noise.
        noise: f32,
    },
    /// SMACv2's surround-or-reflect distribution (`SurroundAndReflectPositionDistribution`).
    Smacv2,
}

/// Everything that defines a map.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Registry name.
    pub name: &'static str,
    /// Ally unit types, in agent order.
    pub ally_types: Vec<UnitType>,
    /// Enemy unit types.
    pub enemy_types: Vec<UnitType>,
    /// Ally types are drawn uniformly over the six SMAX types at reset and copied to the
    /// enemies (SMACv2-style maps).
    pub random_types: bool,
    /// Unit placement at reset.
    pub spawn: SpawnRule,
    /// Map width.
    pub width: f32,
    /// Map height.
    pub height: f32,
    /// `max_steps`: the episode times out after `max_steps + 1` env steps (SMAX quirk).
    pub max_steps: usize,
    /// Impassable terrain, if any (extension).
    pub terrain: Option<Terrain>,
    /// Length of the unit-type one-hot: 6 for SMAX maps, 7 where medivacs exist.
    pub type_bits: usize,
    /// Not a SMAX map: a clearly labelled extension of this project.
    pub extension: bool,
}

/// Names of the SMAX maps, as in `MAP_NAME_TO_SCENARIO`.
pub const SMAX_MAPS: [&str; 14] = [
    "3m",
    "8m",
    "25m",
    "5m_vs_6m",
    "10m_vs_11m",
    "27m_vs_30m",
    "2s3z",
    "3s5z",
    "3s5z_vs_3s6z",
    "3s_vs_5z",
    "6h_vs_8z",
    "smacv2_5_units",
    "smacv2_10_units",
    "smacv2_20_units",
];

/// Names of this project's extension maps.
pub const EXTENSION_MAPS: [&str; 2] = ["MMM2", "corridor"];

fn units(groups: &[(usize, UnitType)]) -> Vec<UnitType> {
    groups
        .iter()
        .flat_map(|&(n, t)| std::iter::repeat_n(t, n))
        .collect()
}

/// A SMAX map: the 32×32 open square, SMAX's default spawn, `max_steps` 100, 6 type bits.
fn smax_scenario(
    name: &'static str,
    allies: &[(usize, UnitType)],
    enemies: &[(usize, UnitType)],
) -> Scenario {
    Scenario {
        name,
        ally_types: units(allies),
        enemy_types: units(enemies),
        random_types: false,
        spawn: SpawnRule::Groups {
            ally_center: [8.0, 16.0],
            enemy_center: [24.0, 16.0],
            noise: 2.0,
        },
        width: 32.0,
        height: 32.0,
        max_steps: 100,
        terrain: None,
        type_bits: 6,
        extension: false,
    }
}

impl Scenario {
    /// The scenario registered under `name`, if any.
    pub fn by_name(name: &str) -> Option<Scenario> {
        use UnitType::*;
        let smax = smax_scenario;
        let smacv2 = |name, n: usize| Scenario {
            random_types: true,
            spawn: SpawnRule::Smacv2,
            ..smax(name, &[(n, Marine)], &[(n, Marine)])
        };
        let scenario = match name {
            "3m" => smax("3m", &[(3, Marine)], &[(3, Marine)]),
            "8m" => smax("8m", &[(8, Marine)], &[(8, Marine)]),
            "25m" => smax("25m", &[(25, Marine)], &[(25, Marine)]),
            "5m_vs_6m" => smax("5m_vs_6m", &[(5, Marine)], &[(6, Marine)]),
            "10m_vs_11m" => smax("10m_vs_11m", &[(10, Marine)], &[(11, Marine)]),
            "27m_vs_30m" => smax("27m_vs_30m", &[(27, Marine)], &[(30, Marine)]),
            "2s3z" => smax(
                "2s3z",
                &[(2, Stalker), (3, Zealot)],
                &[(2, Stalker), (3, Zealot)],
            ),
            "3s5z" => smax(
                "3s5z",
                &[(3, Stalker), (5, Zealot)],
                &[(3, Stalker), (5, Zealot)],
            ),
            "3s5z_vs_3s6z" => smax(
                "3s5z_vs_3s6z",
                &[(3, Stalker), (5, Zealot)],
                &[(3, Stalker), (6, Zealot)],
            ),
            "3s_vs_5z" => smax("3s_vs_5z", &[(3, Stalker)], &[(5, Zealot)]),
            "6h_vs_8z" => smax("6h_vs_8z", &[(6, Hydralisk)], &[(8, Zealot)]),
            "smacv2_5_units" => smacv2("smacv2_5_units", 5),
            "smacv2_10_units" => smacv2("smacv2_10_units", 10),
            "smacv2_20_units" => smacv2("smacv2_20_units", 20),
            "MMM2" => Self::mmm2(),
            "corridor" => Self::corridor(),
            _ => return None,
        };
        Some(scenario)
    }

    /// `MMM2` (extension). From SMAC: the composition (1 medivac, 2 marauders, 7 marines vs
    /// 1 medivac, 3 marauders, 8 marines) and the episode limit of 180 SMAC steps. Our
    /// choices: SMAX's 32×32 open map and default spawn; the limit scaled to SMAX's 0.5 s steps
    /// (180 × 8/22.4 s = 64.3 s → 129 steps, `max_steps` 128); the medivac's stats (see
    /// [`UnitType::Medivac`]); a 7-bit type one-hot.
    fn mmm2() -> Scenario {
        use UnitType::*;
        Scenario {
            max_steps: 128,
            type_bits: 7,
            extension: true,
            ..smax_scenario(
                "MMM2",
                &[(1, Medivac), (2, Marauder), (7, Marine)],
                &[(1, Medivac), (3, Marauder), (8, Marine)],
            )
        }
    }

    /// `corridor` (extension). From SMAC: 6 zealots vs 24 zerglings, a choke point, and the
    /// episode limit of 400 SMAC steps. Our choices: a 40×24 map with two open rooms
    /// (x < 14 and x ≥ 26) joined by a corridor 4 cells wide (y ∈ [10, 14)); teams spawn at the
    /// room centres ((6, 12) ± 2 and (34, 12) ± 3); the limit scaled to SMAX's 0.5 s steps
    /// (400 × 8/22.4 s = 142.9 s → 286 steps, `max_steps` 285).
    fn corridor() -> Scenario {
        use UnitType::*;
        let mut terrain = Terrain::open(40, 24);
        terrain.block_rect(14, 26, 0, 24);
        terrain.open_rect(14, 26, 10, 14);
        Scenario {
            name: "corridor",
            ally_types: units(&[(6, Zealot)]),
            enemy_types: units(&[(24, Zergling)]),
            random_types: false,
            spawn: SpawnRule::Groups {
                ally_center: [6.0, 12.0],
                enemy_center: [34.0, 12.0],
                noise: 3.0,
            },
            width: 40.0,
            height: 24.0,
            max_steps: 285,
            terrain: Some(terrain),
            type_bits: 6,
            extension: true,
        }
    }

    /// Number of allies (agents).
    pub fn n_allies(&self) -> usize {
        self.ally_types.len()
    }

    /// Number of enemies.
    pub fn n_enemies(&self) -> usize {
        self.enemy_types.len()
    }

    /// Number of units.
    pub fn n_units(&self) -> usize {
        self.n_allies() + self.n_enemies()
    }

    /// Discrete actions of the ally team: 4 moves, stop, one target slot per enemy (or per
    /// ally, if the team has a healer and more allies than enemies).
    pub fn n_ally_actions(&self) -> usize {
        5 + self.target_slots(&self.ally_types, self.n_enemies())
    }

    /// Discrete actions of the enemy team.
    pub fn n_enemy_actions(&self) -> usize {
        5 + self.target_slots(&self.enemy_types, self.n_allies())
    }

    fn target_slots(&self, own: &[UnitType], n_opponents: usize) -> usize {
        if own.iter().any(|t| t.is_healer()) {
            n_opponents.max(own.len())
        } else {
            n_opponents
        }
    }

    /// Features per observed unit: health, relative x/y, last move x/y, last target,
    /// cooldown, type one-hot.
    pub fn unit_feature_dim(&self) -> usize {
        7 + self.type_bits
    }

    /// Own features: health, x, y, cooldown, type one-hot.
    pub fn own_feature_dim(&self) -> usize {
        4 + self.type_bits
    }

    /// Observation length: `(7 + type_bits)·(N−1) + 4 + type_bits` (13·(N−1) + 10 in SMAX).
    pub fn obs_dim(&self) -> usize {
        self.unit_feature_dim() * (self.n_units() - 1) + self.own_feature_dim()
    }

    /// State length: `(4 + type_bits)·N + 2N` (12·N in SMAX).
    pub fn state_dim(&self) -> usize {
        (self.own_feature_dim() + 2) * self.n_units()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The spec's table of dimensions, measured by running JaxMARL.
    #[test]
    fn dimensions_match_the_smax_table() {
        let table = [
            ("3m", 75, 72, 8),
            ("2s3z", 127, 120, 10),
            ("3s5z", 205, 192, 13),
            ("8m", 205, 192, 13),
            ("5m_vs_6m", 140, 132, 11),
            ("10m_vs_11m", 270, 252, 16),
            ("27m_vs_30m", 738, 684, 35),
            ("3s5z_vs_3s6z", 218, 204, 14),
            ("3s_vs_5z", 101, 96, 10),
            ("6h_vs_8z", 179, 168, 13),
            ("25m", 647, 600, 30),
            ("smacv2_5_units", 127, 120, 10),
            ("smacv2_10_units", 257, 240, 15),
            ("smacv2_20_units", 517, 480, 25),
        ];
        assert_eq!(table.len(), SMAX_MAPS.len());
        for (name, obs, state, actions) in table {
            let s = Scenario::by_name(name).unwrap();
            assert_eq!(
                (s.obs_dim(), s.state_dim(), s.n_ally_actions()),
                (obs, state, actions),
                "{name}"
            );
        }
    }

    #[test]
    fn enemy_action_counts_match_the_smax_table() {
        for (name, actions) in [
            ("5m_vs_6m", 10),
            ("10m_vs_11m", 15),
            ("27m_vs_30m", 32),
            ("3s5z_vs_3s6z", 13),
            ("3s_vs_5z", 8),
            ("6h_vs_8z", 11),
        ] {
            assert_eq!(
                Scenario::by_name(name).unwrap().n_enemy_actions(),
                actions,
                "{name}"
            );
        }
    }

    #[test]
    fn extension_maps_are_labelled() {
        for name in EXTENSION_MAPS {
            assert!(Scenario::by_name(name).unwrap().extension);
        }
        for name in SMAX_MAPS {
            assert!(!Scenario::by_name(name).unwrap().extension);
        }
        let mmm2 = Scenario::by_name("MMM2").unwrap();
        assert_eq!((mmm2.n_allies(), mmm2.n_enemies()), (10, 12));
        assert_eq!(mmm2.n_ally_actions(), 17);
        assert_eq!(mmm2.obs_dim(), 21 * 14 + 11);
    }
}
