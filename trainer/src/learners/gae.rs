//! Generalised advantage estimation (Schulman et al. 2016) over padded episode batches, and
//! MAPPO's value normalisation.

use serde::{Deserialize, Serialize};

use crate::components::EpisodeBatch;

/// GAE advantages and returns `A + V` for every agent of every decision step, time-major
/// `[T, B, n]`; padding steps get 0.
///
/// `values` are the critic's values in env units, `[T+1, B, n]` time-major (index `len` of an
/// episode is its last observation). A step that terminates the episode has no successor
/// (`V(s') = 0`); the last step of an episode cut by the time limit bootstraps from the
/// value of its last observation, as the TD(λ) targets do.
pub fn gae(batch: &EpisodeBatch, values: &[f32], gamma: f32, lambda: f32) -> (Vec<f32>, Vec<f32>) {
    let (b, t, n) = (batch.b, batch.t, batch.shape.n_agents);
    assert_eq!(values.len(), (t + 1) * b * n, "values must be [T+1, B, n]");
    let at = |step: usize, e: usize, i: usize| (step * b + e) * n + i;
    let mut advantages = vec![0.0f32; t * b * n];
    let mut returns = vec![0.0f32; t * b * n];
    for e in 0..b {
        let len = batch.lens[e];
        for i in 0..n {
            let mut next_advantage = 0.0f32;
            for step in (0..len).rev() {
                let reward = batch.reward[e * t + step];
                let terminal = batch.terminated[e * t + step];
                let last = step + 1 == len;
                let next_value = if terminal {
                    0.0
                } else {
                    values[at(step + 1, e, i)]
                };
                if terminal || last {
                    next_advantage = 0.0;
                }
                let value = values[at(step, e, i)];
                let delta = reward + gamma * next_value - value;
                let advantage = delta + gamma * lambda * next_advantage;
                advantages[at(step, e, i)] = advantage;
                returns[at(step, e, i)] = advantage + value;
                next_advantage = advantage;
            }
        }
    }
    (advantages, returns)
}

/// MAPPO's `ValueNorm`: debiased exponential running mean and mean square of the returns
/// (β = 0.99999 per update); the critic predicts returns standardised by them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValueNorm {
    /// Running mean of the returns (not yet debiased).
    pub mean: f64,
    /// Running mean of the squared returns (not yet debiased).
    pub mean_sq: f64,
    /// Debiasing term `1 − β^k` after k updates.
    pub debias: f64,
    /// EMA weight β.
    pub beta: f64,
}

impl Default for ValueNorm {
    fn default() -> Self {
        Self {
            mean: 0.0,
            mean_sq: 0.0,
            debias: 0.0,
            beta: 0.99999,
        }
    }
}

impl ValueNorm {
    const EPS: f64 = 1e-5;

    /// Folds in one batch of returns (a no-op for an empty batch).
    pub fn update(&mut self, returns: impl Iterator<Item = f32>) {
        let (mut sum, mut sum_sq, mut k) = (0.0f64, 0.0f64, 0usize);
        for r in returns {
            let r = f64::from(r);
            sum += r;
            sum_sq += r * r;
            k += 1;
        }
        if k == 0 {
            return;
        }
        let w = self.beta;
        self.mean = self.mean * w + sum / k as f64 * (1.0 - w);
        self.mean_sq = self.mean_sq * w + sum_sq / k as f64 * (1.0 - w);
        self.debias = self.debias * w + (1.0 - w);
    }

    /// The debiased mean and standard deviation (variance floored at 0.01, as MAPPO's).
    pub fn mean_std(&self) -> (f32, f32) {
        let d = self.debias.max(Self::EPS);
        let mean = self.mean / d;
        let var = (self.mean_sq / d - mean * mean).max(1e-2);
        (mean as f32, var.sqrt() as f32)
    }

    /// `(x − μ) / σ`.
    pub fn normalize(&self, x: f32) -> f32 {
        let (m, s) = self.mean_std();
        (x - m) / s
    }

    /// `x σ + μ`.
    pub fn denormalize(&self, x: f32) -> f32 {
        let (m, s) = self.mean_std();
        x * s + m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_support::{reward_episode as ep, REWARD_EPISODE_SHAPE as SHAPE};

    #[test]
    fn gae_matches_the_recursion_by_hand() {
        let (a, b) = (ep(&[1.0, 0.0, 2.0], true), ep(&[0.5, 1.0], false));
        let batch = EpisodeBatch::from_episodes(SHAPE, &[&a, &b]);
        // values [T+1 = 4, B = 2, n = 1], time-major.
        let v = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8];
        let (g, l) = (0.9f32, 0.5f32);
        let (adv, ret) = gae(&batch, &v, g, l);
        // Episode 0 (values 0.1, 0.3, 0.5; terminal after step 2).
        let d2 = 2.0 - 0.5;
        let d1 = 0.0 + g * 0.5 - 0.3;
        let d0 = 1.0 + g * 0.3 - 0.1;
        let a2 = d2;
        let a1 = d1 + g * l * a2;
        let a0 = d0 + g * l * a1;
        // Episode 1 (values 0.2, 0.4, bootstrap 0.6 after the time limit).
        let e1 = 1.0 + g * 0.6 - 0.4;
        let e0 = 0.5 + g * 0.4 - 0.2 + g * l * e1;
        let expect = [a0, e0, a1, e1, a2, 0.0];
        for (k, (x, y)) in adv.iter().zip(expect).enumerate() {
            assert!((x - y).abs() < 1e-6, "advantage {k}: {x} vs {y}");
        }
        assert!((ret[0] - (a0 + 0.1)).abs() < 1e-6 && ret[5] == 0.0);
    }

    #[test]
    fn value_norm_tracks_the_returns() {
        let mut norm = ValueNorm::default();
        for _ in 0..3 {
            norm.update([1.0f32, 3.0, 5.0, 7.0].into_iter());
        }
        let (m, s) = norm.mean_std();
        assert!((m - 4.0).abs() < 1e-3, "{m}");
        assert!((s - 5.0f32.sqrt()).abs() < 1e-3, "{s}");
        assert!((norm.denormalize(norm.normalize(2.5)) - 2.5).abs() < 1e-5);
        let before = norm.clone();
        norm.update(std::iter::empty());
        assert_eq!(norm, before);
    }
}
