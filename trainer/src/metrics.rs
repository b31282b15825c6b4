//! The training statistics of `metrics.jsonl` (pymarl names): the running sums of one logging
//! window ([`LogAccum`], saved in checkpoints so resumed lines are byte-identical) and the
//! records they become.

use serde::{Deserialize, Serialize};
use serde_json::{json, Map, Value};

use crate::components::Episode;
use crate::learners::UpdateStats;

/// f64 as its IEEE bits in JSON: decimal text does not always parse back to the same bits, and
/// resumed metrics must be byte-identical.
mod f64_bits {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u64(v.to_bits())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        u64::deserialize(d).map(f64::from_bits)
    }
}

/// Running sums for the training-statistics window (saved so resumed log lines are identical).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LogAccum {
    /// Episodes in the window.
    pub episodes: u64,
    /// Σ returns.
    #[serde(with = "f64_bits")]
    pub return_sum: f64,
    /// Σ battle_won.
    #[serde(with = "f64_bits")]
    pub won_sum: f64,
    /// Σ episode lengths.
    #[serde(with = "f64_bits")]
    pub length_sum: f64,
    /// Updates in the window.
    pub updates: u64,
    /// Σ loss_td.
    #[serde(with = "f64_bits")]
    pub loss_td_sum: f64,
    /// Σ grad_norm.
    #[serde(with = "f64_bits")]
    pub grad_norm_sum: f64,
    /// Σ td_error_abs.
    #[serde(with = "f64_bits")]
    pub td_error_abs_sum: f64,
    /// Σ q_taken_mean.
    #[serde(with = "f64_bits")]
    pub q_taken_sum: f64,
    /// Σ target_mean.
    #[serde(with = "f64_bits")]
    pub target_sum: f64,
    /// Σ loss_info (APS).
    #[serde(with = "f64_bits", default)]
    pub loss_info_sum: f64,
    /// Σ loss_contra (APS).
    #[serde(with = "f64_bits", default)]
    pub loss_contra_sum: f64,
    /// Σ pg_loss (MAPPO / IPPO).
    #[serde(with = "f64_bits", default)]
    pub pg_loss_sum: f64,
    /// Σ critic_loss (MAPPO / IPPO).
    #[serde(with = "f64_bits", default)]
    pub critic_loss_sum: f64,
    /// Σ entropy (MAPPO / IPPO).
    #[serde(with = "f64_bits", default)]
    pub entropy_sum: f64,
    /// Σ entropy over agent-steps with a choice (MAPPO / IPPO).
    #[serde(with = "f64_bits", default)]
    pub entropy_alive_sum: f64,
    /// Σ approx_kl (MAPPO / IPPO).
    #[serde(with = "f64_bits", default)]
    pub approx_kl_sum: f64,
    /// Σ clip_fraction (MAPPO / IPPO).
    #[serde(with = "f64_bits", default)]
    pub clip_fraction_sum: f64,
    /// Σ critic_grad_norm (MAPPO / IPPO).
    #[serde(with = "f64_bits", default)]
    pub critic_grad_norm_sum: f64,
    /// Σ advantage_mean (MAPPO / IPPO).
    #[serde(with = "f64_bits", default)]
    pub advantage_sum: f64,
}

/// Which update statistics an algorithm's log lines carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpdateKeys {
    /// QMIX, VDN, QPLEX: the TD statistics.
    Q,
    /// APS: the TD statistics and the auxiliary losses.
    Aps,
    /// MAPPO / IPPO: the PPO statistics (EPyMARL names) and the critic's `td_error_abs`,
    /// `q_taken_mean` (mean value) and `target_mean` (mean return).
    Ppo,
}

impl UpdateKeys {
    /// The keys of `algo`.
    pub fn of(algo: crate::config::Algo) -> Self {
        if algo.is_on_policy() {
            UpdateKeys::Ppo
        } else if algo.is_aps() {
            UpdateKeys::Aps
        } else {
            UpdateKeys::Q
        }
    }
}

impl LogAccum {
    /// Adds finished training episodes.
    pub fn add_episodes(&mut self, episodes: &[Episode]) {
        for e in episodes {
            self.episodes += 1;
            self.return_sum += f64::from(e.episode_return);
            self.won_sum += f64::from(u8::from(e.battle_won));
            self.length_sum += e.len as f64;
        }
    }

    /// Adds one update's statistics.
    pub fn add_update(&mut self, s: &UpdateStats) {
        self.updates += 1;
        self.loss_td_sum += f64::from(s.loss_td);
        self.grad_norm_sum += f64::from(s.grad_norm);
        self.td_error_abs_sum += f64::from(s.td_error_abs);
        self.q_taken_sum += f64::from(s.q_taken_mean);
        self.target_sum += f64::from(s.target_mean);
        self.loss_info_sum += f64::from(s.loss_info);
        self.loss_contra_sum += f64::from(s.loss_contra);
        self.pg_loss_sum += f64::from(s.pg_loss);
        self.critic_loss_sum += f64::from(s.critic_loss);
        self.entropy_sum += f64::from(s.entropy);
        self.entropy_alive_sum += f64::from(s.entropy_alive);
        self.approx_kl_sum += f64::from(s.approx_kl);
        self.clip_fraction_sum += f64::from(s.clip_fraction);
        self.critic_grad_norm_sum += f64::from(s.critic_grad_norm);
        self.advantage_sum += f64::from(s.advantage_mean);
    }

    /// Mean training return of the window.
    pub fn return_mean(&self) -> f64 {
        self.return_sum / self.episodes.max(1) as f64
    }

    /// The window's means as `metrics.jsonl` keys: episode statistics and ε always, the
    /// `keys` update statistics when the window had updates.
    pub fn write_means(&self, epsilon: f32, keys: UpdateKeys, record: &mut Map<String, Value>) {
        let k = self.episodes.max(1) as f64;
        record.insert("return_mean".into(), json!(self.return_sum / k));
        record.insert("battle_won_mean".into(), json!(self.won_sum / k));
        record.insert("ep_length_mean".into(), json!(self.length_sum / k));
        record.insert("epsilon".into(), json!(epsilon));
        if self.updates > 0 {
            let u = self.updates as f64;
            if keys == UpdateKeys::Ppo {
                let ppo = [
                    ("pg_loss", self.pg_loss_sum),
                    ("critic_loss", self.critic_loss_sum),
                    ("entropy", self.entropy_sum),
                    ("entropy_alive", self.entropy_alive_sum),
                    ("approx_kl", self.approx_kl_sum),
                    ("clip_fraction", self.clip_fraction_sum),
                    ("agent_grad_norm", self.grad_norm_sum),
                    ("critic_grad_norm", self.critic_grad_norm_sum),
                    ("advantage_mean", self.advantage_sum),
                    ("td_error_abs", self.td_error_abs_sum),
                    ("q_taken_mean", self.q_taken_sum),
                    ("target_mean", self.target_sum),
                ];
                for (key, sum) in ppo {
                    record.insert(key.into(), json!(sum / u));
                }
                return;
            }
            record.insert("loss_td".into(), json!(self.loss_td_sum / u));
            record.insert("grad_norm".into(), json!(self.grad_norm_sum / u));
            record.insert("td_error_abs".into(), json!(self.td_error_abs_sum / u));
            record.insert("q_taken_mean".into(), json!(self.q_taken_sum / u));
            record.insert("target_mean".into(), json!(self.target_sum / u));
            if keys == UpdateKeys::Aps {
                record.insert("loss_info".into(), json!(self.loss_info_sum / u));
                record.insert("loss_contra".into(), json!(self.loss_contra_sum / u));
            }
        }
    }
}

/// The greedy test of one evaluation point, in env units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TestStats {
    /// Mean return.
    pub return_mean: f32,
    /// Fraction of episodes won.
    pub won_mean: f32,
    /// Mean episode length.
    pub ep_length_mean: f32,
}

impl TestStats {
    /// Means over played episodes (zeros for none).
    pub fn of(played: &[Episode]) -> Self {
        let k = played.len().max(1) as f32;
        Self {
            return_mean: played.iter().map(|e| e.episode_return).sum::<f32>() / k,
            won_mean: played.iter().filter(|e| e.battle_won).count() as f32 / k,
            ep_length_mean: played.iter().map(|e| e.len as f32).sum::<f32>() / k,
        }
    }

    /// As `metrics.jsonl` keys (`test_return_mean`, `test_battle_won_mean`,
    /// `test_ep_length_mean`).
    pub fn write(&self, record: &mut Map<String, Value>) {
        record.insert("test_return_mean".into(), json!(self.return_mean));
        record.insert("test_battle_won_mean".into(), json!(self.won_mean));
        record.insert("test_ep_length_mean".into(), json!(self.ep_length_mean));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(ret: f32, won: bool, len: usize) -> Episode {
        Episode {
            len,
            episode_return: ret,
            battle_won: won,
            ..Episode::new()
        }
    }

    #[test]
    fn window_means_use_pymarl_names_and_skip_absent_updates() {
        let mut acc = LogAccum::default();
        acc.add_episodes(&[episode(1.0, true, 10), episode(3.0, false, 20)]);
        let mut record = Map::new();
        acc.write_means(0.5, UpdateKeys::Aps, &mut record);
        assert_eq!(record["return_mean"], json!(2.0));
        assert_eq!(record["battle_won_mean"], json!(0.5));
        assert_eq!(record["ep_length_mean"], json!(15.0));
        assert!(!record.contains_key("loss_td"), "no update in the window");
        acc.add_update(&UpdateStats {
            loss_td: 2.0,
            loss_info: 0.25,
            ..UpdateStats::default()
        });
        acc.add_update(&UpdateStats::default());
        let mut record = Map::new();
        acc.write_means(0.5, UpdateKeys::Q, &mut record);
        assert_eq!(record["loss_td"], json!(1.0));
        assert!(!record.contains_key("loss_info"));
        acc.write_means(0.5, UpdateKeys::Aps, &mut record);
        assert_eq!(record["loss_info"], json!(0.125));
    }

    #[test]
    fn accumulators_survive_json_bit_exactly() {
        let acc = LogAccum {
            return_sum: 0.1 + 0.2,
            ..LogAccum::default()
        };
        let back: LogAccum = serde_json::from_str(&serde_json::to_string(&acc).unwrap()).unwrap();
        assert_eq!(back.return_sum.to_bits(), acc.return_sum.to_bits());
    }

    #[test]
    fn test_stats_are_means() {
        let s = TestStats::of(&[episode(1.0, true, 4), episode(0.0, false, 6)]);
        assert_eq!(
            (s.return_mean, s.won_mean, s.ep_length_mean),
            (0.5, 0.5, 5.0)
        );
    }
}
