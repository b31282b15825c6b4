//! Linear ε decay keyed by `t_env` (pymarl's `DecayThenFlatSchedule`, linear).

use serde::{Deserialize, Serialize};

/// ε falls linearly from `start` to `finish` over `anneal_time` env steps, then stays flat.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpsilonSchedule {
    /// ε at `t_env = 0`.
    pub start: f32,
    /// ε from `t_env = anneal_time` on.
    pub finish: f32,
    /// Length of the decay in env steps.
    pub anneal_time: u64,
}

impl EpsilonSchedule {
    /// ε at env step `t_env`.
    pub fn value(&self, t_env: u64) -> f32 {
        if self.anneal_time == 0 || t_env >= self.anneal_time {
            return self.finish;
        }
        let frac = t_env as f64 / self.anneal_time as f64;
        (self.start as f64 - (self.start as f64 - self.finish as f64) * frac) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_then_flat() {
        let s = EpsilonSchedule {
            start: 1.0,
            finish: 0.05,
            anneal_time: 100_000,
        };
        assert_eq!(s.value(0), 1.0);
        assert!((s.value(50_000) - 0.525).abs() < 1e-6);
        assert_eq!(s.value(100_000), 0.05);
        assert_eq!(s.value(10_000_000), 0.05);
        assert!(s.value(30_000) > s.value(30_001));
    }
}
