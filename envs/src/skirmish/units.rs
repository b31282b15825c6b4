//! Unit types and their stats.
//!
//! The first six types and every number in their rows are SMAX's constructor defaults
//! (`jaxmarl/environments/smax/smax_env.py`, `SMAX.__init__`). The medivac is this project's
//! extension for the MMM2 map (SMAX has no healer); its numbers are SC2's (health 150, speed
//! 3.5, heal 12.6 HP/s) and SMACv2's (heal range 4, sight 11).

/// A unit type. The discriminant is the index of the type one-hot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[repr(u8)]
pub enum UnitType {
    /// Terran marine (`m`).
    Marine = 0,
    /// Terran marauder (`M`).
    Marauder = 1,
    /// Protoss stalker (`s`).
    Stalker = 2,
    /// Protoss zealot (`Z`).
    Zealot = 3,
    /// Zerg zergling (`z`).
    Zergling = 4,
    /// Zerg hydralisk (`h`).
    Hydralisk = 5,
    /// Terran medivac (extension, not in SMAX): heals instead of attacking.
    Medivac = 6,
}

/// The six SMAX types, in one-hot order.
pub const SMAX_TYPES: [UnitType; 6] = [
    UnitType::Marine,
    UnitType::Marauder,
    UnitType::Stalker,
    UnitType::Zealot,
    UnitType::Zergling,
    UnitType::Hydralisk,
];

/// Stats of one unit type. Times are in seconds, distances in map units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitStats {
    /// Movement speed per second.
    pub velocity: f32,
    /// Damage per valid attack (0 for the medivac).
    pub damage: f32,
    /// Attack range (heal range for the medivac); a target must be strictly closer.
    pub attack_range: f32,
    /// Sight range; other units are observed when strictly closer.
    pub sight_range: f32,
    /// Collision radius.
    pub radius: f32,
    /// Maximum (and starting) health.
    pub max_health: f32,
    /// Base weapon cooldown; each valid attack adds a jitter drawn from U(−dt, 2dt).
    pub cooldown: f32,
    /// Healing per second applied to the target of a heal action (medivac only).
    pub heal_per_second: f32,
}

impl UnitType {
    /// The stats table.
    pub const fn stats(self) -> UnitStats {
        let (velocity, damage, attack_range, sight_range, radius, max_health, cooldown) = match self
        {
            UnitType::Marine => (3.15, 9.0, 5.0, 9.0, 0.375, 45.0, 0.61),
            UnitType::Marauder => (2.25, 10.0, 6.0, 10.0, 0.5625, 125.0, 1.07),
            UnitType::Stalker => (4.13, 13.0, 6.0, 10.0, 0.625, 160.0, 1.87),
            UnitType::Zealot => (3.15, 8.0, 2.0, 9.0, 0.5, 150.0, 0.86),
            UnitType::Zergling => (4.13, 5.0, 2.0, 8.0, 0.375, 35.0, 0.5),
            UnitType::Hydralisk => (3.15, 12.0, 5.0, 9.0, 0.625, 80.0, 0.59),
            // Cooldown 1.0 only keeps the cooldown feature's division finite; a medivac never
            // attacks, so its cooldown feature is always 0.
            UnitType::Medivac => (3.5, 0.0, 4.0, 11.0, 0.75, 150.0, 1.0),
        };
        UnitStats {
            velocity,
            damage,
            attack_range,
            sight_range,
            radius,
            max_health,
            cooldown,
            heal_per_second: if matches!(self, UnitType::Medivac) {
                12.6
            } else {
                0.0
            },
        }
    }

    /// The one-hot index.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Heals friends instead of attacking enemies.
    pub const fn is_healer(self) -> bool {
        matches!(self, UnitType::Medivac)
    }

    /// Can be healed by a medivac (SC2: biological units only).
    pub const fn is_biological(self) -> bool {
        matches!(
            self,
            UnitType::Marine
                | UnitType::Marauder
                | UnitType::Zealot
                | UnitType::Zergling
                | UnitType::Hydralisk
        )
    }

    /// The one-letter code used in map names and replays.
    pub const fn short(self) -> char {
        match self {
            UnitType::Marine => 'm',
            UnitType::Marauder => 'M',
            UnitType::Stalker => 's',
            UnitType::Zealot => 'Z',
            UnitType::Zergling => 'z',
            UnitType::Hydralisk => 'h',
            UnitType::Medivac => 'V',
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smax_stats_table() {
        let s = UnitType::Stalker.stats();
        assert_eq!(
            (s.velocity, s.damage, s.attack_range, s.sight_range),
            (4.13, 13.0, 6.0, 10.0)
        );
        assert_eq!((s.radius, s.max_health, s.cooldown), (0.625, 160.0, 1.87));
        let z = UnitType::Zergling.stats();
        assert_eq!((z.max_health, z.cooldown, z.attack_range), (35.0, 0.5, 2.0));
        for (i, t) in SMAX_TYPES.iter().enumerate() {
            assert_eq!(t.index(), i);
            assert_eq!(t.stats().heal_per_second, 0.0);
        }
    }
}
