//! Which rows of a time-major batch are live at each step: the learner's way of not computing
//! the padding after an episode's end.
//!
//! A batch's episodes are padded to the longest one, and on SMAX-style maps 30–40 % of the
//! `[T+1, B·n]` rows of an update are that padding (`trainer bench --loop` reports it as
//! `padded_share`). The replay buffer hands the learner its episodes longest first, so the rows
//! still running at step `s` are a prefix of the step's rows: [`StepRows`] records that prefix
//! per step, and the GRU ([`super::gru_sequence`]), the input side and the target unroll
//! compute only it, in the packed layout (every step's live rows, step after step — what
//! PyTorch calls a packed sequence); [`StepRows::pack`] defines it from the padded layout
//! `[S, R, width]`.

/// The live rows of every step of a `[S, R, …]` time-major batch: the first `live[s]` of the
/// step's `R` rows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StepRows {
    rows: usize,
    live: Vec<usize>,
}

impl StepRows {
    /// Every row of every step live (no padding skipped).
    pub fn full(rows: usize, steps: usize) -> Self {
        Self {
            rows,
            live: vec![rows; steps],
        }
    }

    /// The first `live[s]` of `rows` rows live at step `s`.
    ///
    /// # Panics
    /// If a step has more live rows than rows, or more than the step before (a row that
    /// stops being live does not become live again: the GRU relies on it).
    pub fn new(rows: usize, live: Vec<usize>) -> Self {
        assert!(
            live.iter().all(|&l| l <= rows),
            "a step cannot have more live rows than rows"
        );
        assert!(
            live.windows(2).all(|w| w[1] <= w[0]),
            "a step cannot have more live rows than the step before"
        );
        Self { rows, live }
    }

    /// The live rows of the `S + 1` unroll steps of a batch of episodes of lengths `lens`
    /// (`R = B·n_agents`, episode-major within a step): step `s` runs an episode while
    /// `s ≤ len` (its last observation included, which the TD target bootstraps from), so the
    /// live prefix ends after the last such episode — all of them when the episodes are not
    /// sorted, only those running when they are longest first.
    pub fn of_episodes(lens: &[usize], n_agents: usize, steps: usize) -> Self {
        let live = (0..steps)
            .map(|s| {
                let last = lens.iter().rposition(|&len| s <= len);
                last.map_or(0, |e| (e + 1) * n_agents)
            })
            .collect();
        Self::new(lens.len() * n_agents, live)
    }

    /// Rows per step R.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Steps S.
    pub fn steps(&self) -> usize {
        self.live.len()
    }

    /// Live rows of step `s`.
    pub fn live(&self, s: usize) -> usize {
        self.live[s]
    }

    /// Live rows over all steps (the packed layout's height).
    pub fn total_live(&self) -> usize {
        self.live.iter().sum()
    }

    /// Where each step's rows start in the packed layout, and its height: `[S + 1]`
    /// (`offsets[s] = Σ_{s' < s} live_s'`).
    pub fn offsets(&self) -> Vec<usize> {
        std::iter::once(0)
            .chain(self.live.iter().scan(0, |at, &l| {
                *at += l;
                Some(*at)
            }))
            .collect()
    }

    /// The live rows of `padded` `[S', R, width]` (S' ≤ S steps), step after step:
    /// `[Σ_{s<S'} live_s, width]`.
    pub fn pack(&self, padded: &[f32], width: usize) -> Vec<f32> {
        let step_len = self.rows * width;
        assert_eq!(
            padded.len() % step_len.max(1),
            0,
            "padded must be [S', R, width]"
        );
        let steps = padded.len().checked_div(step_len).unwrap_or(0);
        assert!(steps <= self.steps(), "more steps than the batch has");
        let mut out = Vec::with_capacity(self.live[..steps].iter().sum::<usize>() * width);
        for (s, &live) in self.live[..steps].iter().enumerate() {
            out.extend_from_slice(&padded[s * step_len..s * step_len + live * width]);
        }
        out
    }

    /// The first `counts[s]` rows (≤ `live(s)`) of each of the first `counts.len()` steps of
    /// `packed` `[L, width]`, step after step: `[Σ counts, width]`.
    pub fn prefix_of_packed<T: Copy>(
        &self,
        packed: &[T],
        width: usize,
        counts: &[usize],
    ) -> Vec<T> {
        assert!(
            counts.len() <= self.steps(),
            "more steps than the batch has"
        );
        assert_eq!(
            packed.len(),
            self.total_live() * width,
            "packed must be [L, width]"
        );
        let offsets = self.offsets();
        let mut out = Vec::with_capacity(counts.iter().sum::<usize>() * width);
        for (s, &k) in counts.iter().enumerate() {
            assert!(k <= self.live[s], "a prefix of the live rows");
            out.extend_from_slice(&packed[offsets[s] * width..(offsets[s] + k) * width]);
        }
        out
    }

    /// [`prefix_of_packed`](Self::prefix_of_packed) of a padded `[S', R, width]` buffer
    /// (S' ≥ `counts.len()`).
    pub fn prefix_of_padded<T: Copy>(
        &self,
        padded: &[T],
        width: usize,
        counts: &[usize],
    ) -> Vec<T> {
        let step_len = self.rows * width;
        assert!(
            padded.len() >= counts.len() * step_len,
            "padded must be [S', R, width]"
        );
        let mut out = Vec::with_capacity(counts.iter().sum::<usize>() * width);
        for (s, &k) in counts.iter().enumerate() {
            assert!(k <= self.live[s], "a prefix of the live rows");
            out.extend_from_slice(&padded[s * step_len..s * step_len + k * width]);
        }
        out
    }

    /// The packed layout `[L, width]` of `prefix` (as
    /// [`prefix_of_packed`](Self::prefix_of_packed) gives it), zeros in the other rows.
    pub fn packed_of_prefix(&self, prefix: &[f32], width: usize, counts: &[usize]) -> Vec<f32> {
        assert!(
            counts.len() <= self.steps(),
            "more steps than the batch has"
        );
        assert_eq!(
            prefix.len(),
            counts.iter().sum::<usize>() * width,
            "prefix must hold Σ counts rows"
        );
        let offsets = self.offsets();
        let mut out = vec![0.0f32; self.total_live() * width];
        let mut at = 0;
        for (s, &k) in counts.iter().enumerate() {
            assert!(k <= self.live[s], "a prefix of the live rows");
            out[offsets[s] * width..(offsets[s] + k) * width]
                .copy_from_slice(&prefix[at..at + k * width]);
            at += k * width;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sorted_episodes_give_a_shrinking_prefix() {
        // Lengths 3, 2, 0+… with 2 agents, 4 unroll steps (T = 3): step s runs episodes with
        // s ≤ len.
        let rows = StepRows::of_episodes(&[3, 2, 1], 2, 4);
        assert_eq!(rows.rows(), 6);
        assert_eq!(rows.live, vec![6, 6, 4, 2]);
        assert_eq!(rows.total_live(), 18);
        // Unsorted: the prefix reaches the last running episode.
        let rows = StepRows::of_episodes(&[1, 3, 2], 2, 4);
        assert_eq!(rows.live, vec![6, 6, 6, 4]);
        assert_eq!(StepRows::full(6, 4).live, vec![6; 4]);
    }

    #[test]
    fn pack_keeps_each_steps_live_rows_in_order() {
        let rows = StepRows::new(3, vec![3, 2, 0]);
        let padded: Vec<f32> = (0..9 * 2).map(|v| v as f32).collect(); // [3, 3, 2]
        let packed = rows.pack(&padded, 2);
        assert_eq!(packed, vec![0., 1., 2., 3., 4., 5., 6., 7., 8., 9.]);
        // The first steps only.
        assert_eq!(rows.pack(&padded[..12], 2), packed);
        assert_eq!(rows.pack(&padded[..6], 2), padded[..6].to_vec());
    }

    #[test]
    fn prefixes_of_the_live_rows_round_trip() {
        let rows = StepRows::new(3, vec![3, 2, 1]);
        let padded: Vec<f32> = (0..9).map(|v| v as f32).collect(); // [3, 3, 1]
        let packed = rows.pack(&padded, 1); // [0, 1, 2, 3, 4, 6]
        let counts = [2, 2, 0];
        let prefix = rows.prefix_of_packed(&packed, 1, &counts);
        assert_eq!(prefix, vec![0., 1., 3., 4.]);
        assert_eq!(rows.prefix_of_padded(&padded, 1, &counts), prefix);
        assert_eq!(
            rows.prefix_of_padded(&padded, 1, &counts[..1]),
            vec![0., 1.]
        );
        assert_eq!(
            rows.packed_of_prefix(&prefix, 1, &counts),
            vec![0., 1., 0., 3., 4., 0.]
        );
    }

    #[test]
    #[should_panic(expected = "a prefix of the live rows")]
    fn a_prefix_stays_inside_the_live_rows() {
        let rows = StepRows::new(3, vec![3, 1]);
        rows.prefix_of_padded(&[0.0f32; 6], 1, &[3, 2]);
    }

    #[test]
    fn offsets_start_each_step_in_the_packed_layout() {
        assert_eq!(StepRows::new(3, vec![3, 2, 0]).offsets(), vec![0, 3, 5, 5]);
        assert_eq!(StepRows::full(4, 2).offsets(), vec![0, 4, 8]);
        assert_eq!(StepRows::new(4, vec![]).offsets(), vec![0]);
    }

    #[test]
    #[should_panic(expected = "more live rows than the step before")]
    fn live_rows_never_grow() {
        StepRows::new(3, vec![2, 3]);
    }

    #[test]
    #[should_panic(expected = "more live rows than rows")]
    fn live_rows_cannot_exceed_the_rows() {
        StepRows::new(2, vec![3]);
    }
}
