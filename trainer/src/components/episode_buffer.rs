//! Episode storage and uniform replay (pymarl's `EpisodeBatch` / `ReplayBuffer`).
//!
//! Episodes are stored at their true length; [`ReplayBuffer::sample`] pads a batch to its longest
//! episode and returns `[B, T, n, …]` arrays with a `filled` mask, as pymarl does.

use std::io::{Read, Write};

use rand::Rng;

/// Static per-step sizes shared by every episode of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeShape {
    /// Agents.
    pub n_agents: usize,
    /// Actions per agent.
    pub n_actions: usize,
    /// Observation length per agent.
    pub obs_dim: usize,
    /// Global state length.
    pub state_dim: usize,
}

/// One finished episode of `len` transitions (`len + 1` observations: the last one is the state
/// the episode ended in, needed to bootstrap a time-limit ending).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Episode {
    /// Number of transitions.
    pub len: usize,
    /// `[len + 1, n, obs]`
    pub obs: Vec<f32>,
    /// `[len + 1, state]`
    pub state: Vec<f32>,
    /// `[len + 1, n, A]`
    pub avail: Vec<bool>,
    /// `[len, n]`
    pub actions: Vec<u32>,
    /// `[len]` team reward.
    pub reward: Vec<f32>,
    /// `[len]` the game ended at this step for an in-game reason (never for a time limit).
    pub terminated: Vec<bool>,
    /// Return (sum of rewards).
    pub episode_return: f32,
    /// The team won.
    pub battle_won: bool,
}

impl Episode {
    /// An empty episode that will grow step by step.
    pub fn new() -> Self {
        Self::default()
    }

    /// Checks that every array has the length `len` and `shape` imply.
    pub fn is_consistent(&self, s: &EpisodeShape) -> bool {
        let l = self.len;
        self.obs.len() == (l + 1) * s.n_agents * s.obs_dim
            && self.state.len() == (l + 1) * s.state_dim
            && self.avail.len() == (l + 1) * s.n_agents * s.n_actions
            && self.actions.len() == l * s.n_agents
            && self.reward.len() == l
            && self.terminated.len() == l
    }
}

/// A sampled batch, padded to `t` transitions; batch-major like pymarl.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeBatch {
    /// Episodes in the batch.
    pub b: usize,
    /// Transitions per episode after padding (the longest episode's length).
    pub t: usize,
    /// Sizes.
    pub shape: EpisodeShape,
    /// `[B, T + 1, n, obs]`
    pub obs: Vec<f32>,
    /// `[B, T + 1, state]`
    pub state: Vec<f32>,
    /// `[B, T + 1, n, A]` (padding: every action available, so masked maxima stay finite)
    pub avail: Vec<bool>,
    /// `[B, T, n]` (padding: 0)
    pub actions: Vec<u32>,
    /// `[B, T]`
    pub reward: Vec<f32>,
    /// `[B, T]`
    pub terminated: Vec<bool>,
    /// `[B, T]` the step is a real transition.
    pub filled: Vec<bool>,
    /// `[B]` true episode lengths.
    pub lens: Vec<usize>,
}

impl EpisodeBatch {
    /// Pads `episodes` to a common length.
    pub fn from_episodes(shape: EpisodeShape, episodes: &[&Episode]) -> Self {
        let b = episodes.len();
        let t = episodes.iter().map(|e| e.len).max().unwrap_or(0);
        let (n, o, s, a) = (
            shape.n_agents,
            shape.obs_dim,
            shape.state_dim,
            shape.n_actions,
        );
        let mut batch = Self {
            b,
            t,
            shape,
            obs: vec![0.0; b * (t + 1) * n * o],
            state: vec![0.0; b * (t + 1) * s],
            avail: vec![true; b * (t + 1) * n * a],
            actions: vec![0; b * t * n],
            reward: vec![0.0; b * t],
            terminated: vec![false; b * t],
            filled: vec![false; b * t],
            lens: episodes.iter().map(|e| e.len).collect(),
        };
        for (i, e) in episodes.iter().enumerate() {
            let l = e.len;
            let obs_at = i * (t + 1) * n * o;
            batch.obs[obs_at..obs_at + e.obs.len()].copy_from_slice(&e.obs);
            let st_at = i * (t + 1) * s;
            batch.state[st_at..st_at + e.state.len()].copy_from_slice(&e.state);
            let av_at = i * (t + 1) * n * a;
            batch.avail[av_at..av_at + e.avail.len()].copy_from_slice(&e.avail);
            batch.actions[i * t * n..i * t * n + e.actions.len()].copy_from_slice(&e.actions);
            batch.reward[i * t..i * t + l].copy_from_slice(&e.reward);
            batch.terminated[i * t..i * t + l].copy_from_slice(&e.terminated);
            batch.filled[i * t..i * t + l].fill(true);
        }
        batch
    }
}

/// A FIFO ring of episodes with uniform sampling without replacement.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    shape: EpisodeShape,
    capacity: usize,
    episodes: Vec<Episode>,
    /// Next slot to overwrite once full.
    next: usize,
}

/// Buffer (de)serialisation failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BufferIoError {
    /// I/O.
    #[error("replay buffer i/o: {0}")]
    Io(#[from] std::io::Error),
    /// The file does not hold a buffer of this shape.
    #[error("replay buffer file is corrupt or of another shape: {0}")]
    Format(&'static str),
}

const MAGIC: &[u8; 8] = b"APSRB001";

impl ReplayBuffer {
    /// An empty buffer holding at most `capacity` episodes.
    pub fn new(shape: EpisodeShape, capacity: usize) -> Self {
        Self {
            shape,
            capacity,
            episodes: Vec::with_capacity(capacity.min(1024)),
            next: 0,
        }
    }

    /// Episodes held.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// Adds an episode, evicting the oldest when full.
    pub fn insert(&mut self, episode: Episode) {
        debug_assert!(episode.is_consistent(&self.shape));
        if self.episodes.len() < self.capacity {
            self.episodes.push(episode);
        } else {
            self.episodes[self.next] = episode;
            self.next = (self.next + 1) % self.capacity;
        }
    }

    /// The stored episodes (in slot order).
    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// Enough episodes for a batch of `batch_size`.
    pub fn can_sample(&self, batch_size: usize) -> bool {
        self.episodes.len() >= batch_size
    }

    /// `batch_size` distinct episodes, uniformly at random, longest first (equal lengths in
    /// the order drawn): so the rows still running at a step are a prefix of the step's rows,
    /// and the learner skips the padding after them (`agents::StepRows`).
    pub fn sample<R: Rng>(&self, batch_size: usize, rng: &mut R) -> EpisodeBatch {
        let picked = rand::seq::index::sample(rng, self.episodes.len(), batch_size);
        let mut episodes: Vec<&Episode> = picked.iter().map(|i| &self.episodes[i]).collect();
        episodes.sort_by_key(|e| std::cmp::Reverse(e.len)); // stable
        EpisodeBatch::from_episodes(self.shape, &episodes)
    }

    /// Writes the buffer (little-endian binary).
    pub fn write_to<W: Write>(&self, w: &mut W) -> Result<(), BufferIoError> {
        w.write_all(MAGIC)?;
        for v in [self.capacity, self.next, self.episodes.len()] {
            w.write_all(&(v as u64).to_le_bytes())?;
        }
        for e in &self.episodes {
            w.write_all(&(e.len as u64).to_le_bytes())?;
            w.write_all(&e.episode_return.to_le_bytes())?;
            w.write_all(&[e.battle_won as u8])?;
            for v in e.obs.iter().chain(&e.state).chain(&e.reward) {
                w.write_all(&v.to_le_bytes())?;
            }
            for a in &e.actions {
                w.write_all(&a.to_le_bytes())?;
            }
            let flags: Vec<u8> = e
                .avail
                .iter()
                .chain(&e.terminated)
                .map(|&b| b as u8)
                .collect();
            w.write_all(&flags)?;
        }
        Ok(())
    }

    /// Reads a buffer written by [`write_to`](Self::write_to) for the same shape.
    pub fn read_from<R: Read>(shape: EpisodeShape, r: &mut R) -> Result<Self, BufferIoError> {
        let mut magic = [0u8; 8];
        r.read_exact(&mut magic)?;
        if &magic != MAGIC {
            return Err(BufferIoError::Format("bad magic"));
        }
        let mut u64_buf = [0u8; 8];
        let mut read_u64 = |r: &mut R| -> Result<usize, BufferIoError> {
            r.read_exact(&mut u64_buf)?;
            Ok(u64::from_le_bytes(u64_buf) as usize)
        };
        let capacity = read_u64(r)?;
        let next = read_u64(r)?;
        let count = read_u64(r)?;
        if count > capacity || next >= capacity.max(1) {
            return Err(BufferIoError::Format("bad header"));
        }
        let mut buf = Self::new(shape, capacity);
        let (n, o, s, a) = (
            shape.n_agents,
            shape.obs_dim,
            shape.state_dim,
            shape.n_actions,
        );
        let read_f32s = |r: &mut R, k: usize| -> Result<Vec<f32>, BufferIoError> {
            let mut bytes = vec![0u8; 4 * k];
            r.read_exact(&mut bytes)?;
            Ok(bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect())
        };
        for _ in 0..count {
            let len = read_u64(r)?;
            let head = read_f32s(r, 1)?;
            let mut won = [0u8; 1];
            r.read_exact(&mut won)?;
            let obs = read_f32s(r, (len + 1) * n * o)?;
            let state = read_f32s(r, (len + 1) * s)?;
            let reward = read_f32s(r, len)?;
            let mut act_bytes = vec![0u8; 4 * len * n];
            r.read_exact(&mut act_bytes)?;
            let actions = act_bytes
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            let mut flags = vec![0u8; (len + 1) * n * a + len];
            r.read_exact(&mut flags)?;
            let avail = flags[..(len + 1) * n * a].iter().map(|&f| f != 0).collect();
            let terminated = flags[(len + 1) * n * a..].iter().map(|&f| f != 0).collect();
            buf.episodes.push(Episode {
                len,
                obs,
                state,
                avail,
                actions,
                reward,
                terminated,
                episode_return: head[0],
                battle_won: won[0] != 0,
            });
        }
        buf.next = next;
        Ok(buf)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;

    pub(crate) const SHAPE: EpisodeShape = EpisodeShape {
        n_agents: 2,
        n_actions: 3,
        obs_dim: 2,
        state_dim: 1,
    };

    /// An episode of `len` steps whose values all encode `id`.
    pub(crate) fn episode(id: usize, len: usize) -> Episode {
        let s = SHAPE;
        Episode {
            len,
            obs: vec![id as f32; (len + 1) * s.n_agents * s.obs_dim],
            state: vec![id as f32; (len + 1) * s.state_dim],
            avail: vec![true; (len + 1) * s.n_agents * s.n_actions],
            actions: vec![(id % 3) as u32; len * s.n_agents],
            reward: vec![id as f32; len],
            terminated: (0..len).map(|t| t + 1 == len).collect(),
            episode_return: (id * len) as f32,
            battle_won: id.is_multiple_of(2),
        }
    }

    #[test]
    fn ring_evicts_oldest() {
        let mut buf = ReplayBuffer::new(SHAPE, 3);
        for id in 0..5 {
            buf.insert(episode(id, 2));
        }
        assert_eq!(buf.len(), 3);
        let ids: Vec<f32> = buf.episodes.iter().map(|e| e.reward[0]).collect();
        let mut sorted = ids.clone();
        sorted.sort_by(f32::total_cmp);
        assert_eq!(sorted, vec![2.0, 3.0, 4.0]);
    }

    #[test]
    fn sample_is_distinct_padded_and_masked() {
        let mut buf = ReplayBuffer::new(SHAPE, 10);
        for id in 0..10 {
            buf.insert(episode(id, 1 + id % 4));
        }
        assert!(buf.can_sample(10) && !buf.can_sample(11));
        let batch = buf.sample(6, &mut rng_for(0, 0));
        assert_eq!(batch.b, 6);
        assert_eq!(batch.t, *batch.lens.iter().max().unwrap());
        assert!(
            batch.lens.windows(2).all(|w| w[0] >= w[1]),
            "longest first: {:?}",
            batch.lens
        );
        assert!(batch.lens[0] > batch.lens[5], "a mix of lengths");
        let mut ids: Vec<usize> = (0..6)
            .map(|i| batch.state[i * (batch.t + 1)] as usize)
            .collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), 6, "without replacement");
        for i in 0..6 {
            let id = batch.state[i * (batch.t + 1)] as usize;
            let len = 1 + id % 4;
            assert_eq!(batch.lens[i], len);
            for t in 0..batch.t {
                assert_eq!(batch.filled[i * batch.t + t], t < len);
                let r = batch.reward[i * batch.t + t];
                assert_eq!(r, if t < len { id as f32 } else { 0.0 });
                assert_eq!(batch.terminated[i * batch.t + t], t + 1 == len);
            }
        }
    }

    #[test]
    fn sampling_is_deterministic_per_seed() {
        let mut buf = ReplayBuffer::new(SHAPE, 50);
        for id in 0..50 {
            buf.insert(episode(id, 3));
        }
        let a = buf.sample(8, &mut rng_for(5, 1));
        let b = buf.sample(8, &mut rng_for(5, 1));
        let c = buf.sample(8, &mut rng_for(6, 1));
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn binary_round_trip() {
        let mut buf = ReplayBuffer::new(SHAPE, 4);
        for id in 0..6 {
            buf.insert(episode(id, id % 3 + 1));
        }
        let mut bytes = Vec::new();
        buf.write_to(&mut bytes).unwrap();
        let back = ReplayBuffer::read_from(SHAPE, &mut bytes.as_slice()).unwrap();
        assert_eq!(back.episodes, buf.episodes);
        assert_eq!(back.next, buf.next);
        assert!(ReplayBuffer::read_from(SHAPE, &mut &bytes[..bytes.len() - 1]).is_err());
    }
}
