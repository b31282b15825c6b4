//! Per-feature standardisation of the global state fed to the mixers (`state_norm`): fitted
//! once on the replay buffer, then frozen and checkpointed.

use serde::{Deserialize, Serialize};

use super::episode_buffer::Episode;

/// Per-feature standardisation of the global state fed to the mixers, `(s − mean) · scale`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateNorm {
    /// Per-feature mean.
    pub mean: Vec<f32>,
    /// Per-feature 1 / std (1 where the feature is constant).
    pub scale: Vec<f32>,
}

impl StateNorm {
    /// Fits mean and std over every state of `episodes`; a feature's scale is
    /// `1 / max(std, min_std)` (1 for a constant feature).
    pub fn fit(episodes: &[Episode], state_dim: usize, min_std: f32) -> Self {
        let mut sum = vec![0.0f64; state_dim];
        let mut sq = vec![0.0f64; state_dim];
        let mut count = 0.0f64;
        for e in episodes {
            for s in e.state.chunks_exact(state_dim) {
                for (k, &v) in s.iter().enumerate() {
                    sum[k] += f64::from(v);
                    sq[k] += f64::from(v) * f64::from(v);
                }
                count += 1.0;
            }
        }
        let count = count.max(1.0);
        let mean: Vec<f32> = sum.iter().map(|s| (s / count) as f32).collect();
        let scale = sq
            .iter()
            .zip(&sum)
            .map(|(q, s)| {
                let var = (q / count - (s / count).powi(2)).max(0.0);
                if var > 1e-8 {
                    (1.0 / var.sqrt().max(f64::from(min_std))) as f32
                } else {
                    1.0
                }
            })
            .collect();
        Self { mean, scale }
    }

    /// Standardises one state in place.
    pub fn apply(&self, s: &mut [f32]) {
        for ((v, m), c) in s.iter_mut().zip(&self.mean).zip(&self.scale) {
            *v = (*v - m) * c;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(len: usize) -> Episode {
        Episode {
            len,
            ..Episode::new()
        }
    }

    #[test]
    fn state_norm_standardises_and_keeps_constant_features() {
        let mut e = ep(3);
        e.state = vec![1.0, 3.0, 1.0, 3.0]; // 4 states of 1 feature
        let mut f = ep(1);
        f.state = vec![5.0, 5.0];
        let all = StateNorm::fit(&[e.clone(), f.clone()], 1, 0.0);
        let mean = 18.0f32 / 6.0;
        assert!((all.mean[0] - mean).abs() < 1e-6);
        let var = (4.0 + 0.0 + 4.0 + 0.0 + 4.0 + 4.0) / 6.0; // Σ(v − 3)² / 6
        assert!((all.scale[0] - 1.0 / (var as f32).sqrt()).abs() < 1e-5);
        // A std floor above the feature's std caps its scale; below it changes nothing.
        let floored = StateNorm::fit(&[e.clone(), f.clone()], 1, 4.0);
        assert_eq!(floored.scale, vec![0.25]);
        assert_eq!(StateNorm::fit(&[e.clone(), f], 1, 0.1).scale, all.scale);
        let mut c = ep(1);
        c.state = vec![7.0, 7.0];
        let constant = StateNorm::fit(&[c], 1, 0.0);
        assert_eq!(constant.scale, vec![1.0]);
        let mut s = [9.0f32];
        constant.apply(&mut s);
        assert_eq!(s, [2.0]);
    }
}
