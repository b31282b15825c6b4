//! Serialisable snapshot of a `ChaCha8Rng`, so a checkpoint resumes the exact random stream.

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Seed, stream and word position of a ChaCha8 generator.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    /// The 32-byte seed.
    pub seed: [u8; 32],
    /// The stream id.
    pub stream: u64,
    /// Position in the stream, in 32-bit words (a decimal string: TOML/JSON have no u128).
    pub word_pos: String,
}

impl RngState {
    /// Captures `rng`.
    pub fn capture(rng: &ChaCha8Rng) -> Self {
        Self {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    /// Rebuilds the generator; `None` if `word_pos` is not a number.
    pub fn restore(&self) -> Option<ChaCha8Rng> {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos.parse().ok()?);
        Some(rng)
    }
}

/// A generator for one purpose (`stream`) of one run (`seed`): the streams never overlap.
pub fn rng_for(seed: u64, stream: u64) -> ChaCha8Rng {
    use rand::SeedableRng;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn round_trip_continues_the_stream() {
        let mut rng = rng_for(7, 3);
        for _ in 0..13 {
            rng.random::<u32>();
        }
        let mut restored = RngState::capture(&rng).restore().unwrap();
        let a: Vec<u64> = (0..5).map(|_| rng.random()).collect();
        let b: Vec<u64> = (0..5).map(|_| restored.random()).collect();
        assert_eq!(a, b);
    }
}
