//! Where collected episodes go and how the learner's batches come out of them: an episode
//! replay buffer (off-policy: QMIX, VDN, APS, QPLEX) or an on-policy rollout (MAPPO, IPPO:
//! every batch is the episodes just collected, used once).

use rand::Rng;

use super::episode_buffer::{Episode, EpisodeBatch, EpisodeShape, ReplayBuffer};

/// What a learner asks of the training loop's data (see [`Config::data_plan`](crate::config::Config::data_plan)).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataPlan {
    /// Uniform samples of `batch_size` episodes from the last `capacity` episodes.
    Replay {
        /// Buffer capacity in episodes.
        capacity: usize,
        /// Episodes per update.
        batch_size: usize,
    },
    /// Each update gets the episodes collected with the current parameters since the last
    /// one — at least `episodes` of them and at least `steps` env steps in all — and they are
    /// then dropped.
    OnPolicy {
        /// Episodes per rollout (at least).
        episodes: usize,
        /// Env steps per rollout (at least; 0: no minimum).
        steps: usize,
    },
}

/// The training loop's store of collected episodes.
#[derive(Debug, Clone)]
pub enum Experience {
    /// Off-policy episode replay.
    Replay {
        /// The buffer.
        buffer: ReplayBuffer,
        /// Episodes per update.
        batch_size: usize,
    },
    /// On-policy rollout.
    OnPolicy(Rollout),
}

impl Experience {
    /// An empty store for `plan`.
    pub fn new(plan: DataPlan, shape: EpisodeShape) -> Self {
        match plan {
            DataPlan::Replay {
                capacity,
                batch_size,
            } => Experience::Replay {
                buffer: ReplayBuffer::new(shape, capacity),
                batch_size,
            },
            DataPlan::OnPolicy { episodes, steps } => {
                Experience::OnPolicy(Rollout::new(shape, episodes, steps))
            }
        }
    }

    /// Adds one finished episode.
    pub fn insert(&mut self, episode: Episode) {
        match self {
            Experience::Replay { buffer, .. } => buffer.insert(episode),
            Experience::OnPolicy(rollout) => rollout.episodes.push(episode),
        }
    }

    /// Whether an update can be made now.
    pub fn ready(&self) -> bool {
        match self {
            Experience::Replay { buffer, batch_size } => buffer.can_sample(*batch_size),
            Experience::OnPolicy(rollout) => rollout.is_complete(),
        }
    }

    /// The next update's batch (call only when [`ready`](Self::ready)): a replay sample drawn
    /// with `rng`, or the whole rollout, which is then cleared.
    pub fn next_batch<R: Rng>(&mut self, rng: &mut R) -> EpisodeBatch {
        match self {
            Experience::Replay { buffer, batch_size } => buffer.sample(*batch_size, rng),
            Experience::OnPolicy(rollout) => rollout.take(),
        }
    }

    /// The stored episodes (what a learner fits statistics on before its first update).
    pub fn episodes(&self) -> &[Episode] {
        match self {
            Experience::Replay { buffer, .. } => buffer.episodes(),
            Experience::OnPolicy(rollout) => &rollout.episodes,
        }
    }

    /// Whether the learner may update on the stored data while the runner collects the next
    /// episodes with the previous parameters (the actor/learner overlap): true for replay,
    /// false on-policy, whose batch must come from the current parameters.
    pub fn allows_overlap(&self) -> bool {
        matches!(self, Experience::Replay { .. })
    }

    /// The replay buffer, if this is one (checkpoints save it with `checkpoint_buffer`).
    pub fn replay(&self) -> Option<&ReplayBuffer> {
        match self {
            Experience::Replay { buffer, .. } => Some(buffer),
            Experience::OnPolicy(_) => None,
        }
    }

    /// Replaces the replay buffer (a resumed checkpoint's); no-op on-policy.
    pub fn restore_replay(&mut self, restored: ReplayBuffer) {
        if let Experience::Replay { buffer, .. } = self {
            *buffer = restored;
        }
    }
}

/// Episodes collected since the last on-policy update.
#[derive(Debug, Clone)]
pub struct Rollout {
    shape: EpisodeShape,
    want: usize,
    want_steps: usize,
    episodes: Vec<Episode>,
}

impl Rollout {
    /// An empty rollout that is ready at `want` episodes and `want_steps` env steps. (The
    /// training loop asks after each whole batch of environments, so a rollout never ends in
    /// the middle of one.)
    pub fn new(shape: EpisodeShape, want: usize, want_steps: usize) -> Self {
        Self {
            shape,
            want: want.max(1),
            want_steps,
            episodes: Vec::with_capacity(want),
        }
    }

    /// Whether both minimums are reached.
    fn is_complete(&self) -> bool {
        self.episodes.len() >= self.want
            && self.episodes.iter().map(|e| e.len).sum::<usize>() >= self.want_steps
    }

    /// All collected episodes as one padded batch, in collection order; the rollout is empty
    /// afterwards.
    pub fn take(&mut self) -> EpisodeBatch {
        let episodes = std::mem::take(&mut self.episodes);
        let refs: Vec<&Episode> = episodes.iter().collect();
        EpisodeBatch::from_episodes(self.shape, &refs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;

    const SHAPE: EpisodeShape = EpisodeShape {
        n_agents: 1,
        n_actions: 2,
        obs_dim: 1,
        state_dim: 1,
    };

    fn episode(len: usize, reward: f32) -> Episode {
        Episode {
            len,
            obs: vec![0.0; len + 1],
            state: vec![0.0; len + 1],
            avail: vec![true; 2 * (len + 1)],
            actions: vec![0; len],
            reward: vec![reward; len],
            terminated: (0..len).map(|s| s + 1 == len).collect(),
            episode_return: reward * len as f32,
            battle_won: false,
        }
    }

    #[test]
    fn replay_samples_and_keeps_its_episodes() {
        let plan = DataPlan::Replay {
            capacity: 4,
            batch_size: 2,
        };
        let mut x = Experience::new(plan, SHAPE);
        assert!(x.allows_overlap());
        x.insert(episode(3, 1.0));
        assert!(!x.ready());
        x.insert(episode(2, 2.0));
        assert!(x.ready());
        let batch = x.next_batch(&mut rng_for(0, 0));
        assert_eq!(batch.b, 2);
        assert_eq!(x.episodes().len(), 2, "replay keeps what it sampled");
        assert!(x.replay().is_some());
    }

    #[test]
    fn on_policy_batches_are_the_whole_rollout_once() {
        let mut x = Experience::new(
            DataPlan::OnPolicy {
                episodes: 2,
                steps: 0,
            },
            SHAPE,
        );
        assert!(!x.allows_overlap() && x.replay().is_none());
        x.insert(episode(3, 1.0));
        assert!(!x.ready());
        x.insert(episode(2, 2.0));
        assert!(x.ready());
        let batch = x.next_batch(&mut rng_for(0, 0));
        assert_eq!((batch.b, batch.t), (2, 3));
        assert_eq!(batch.lens, vec![3, 2], "collection order");
        assert_eq!(batch.reward[3], 2.0, "episode 1 starts at row 1");
        assert!(x.episodes().is_empty() && !x.ready(), "used once");
    }

    /// A step minimum (MAPPO's rollouts are 8 × 400 steps) holds the rollout open until the
    /// episodes add up to it, whatever their count beyond the episode minimum.
    #[test]
    fn on_policy_rollouts_wait_for_their_steps() {
        let plan = DataPlan::OnPolicy {
            episodes: 2,
            steps: 7,
        };
        let mut x = Experience::new(plan, SHAPE);
        for (len, ready) in [(3, false), (2, false), (1, false), (4, true)] {
            x.insert(episode(len, 1.0));
            assert_eq!(x.ready(), ready, "after an episode of {len}");
        }
        assert_eq!(x.next_batch(&mut rng_for(0, 0)).b, 4);
        assert!(!x.ready());
    }
}
