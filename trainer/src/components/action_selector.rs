//! Masked ε-greedy action selection (pymarl's `EpsilonGreedyActionSelector`).

use rand::Rng;

/// Action selection failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SelectError {
    /// An agent has no available action: the environment broke its contract.
    #[error("row {row} has no available action")]
    NoAvailableAction {
        /// Row (env · n_agents + agent) with an all-false mask.
        row: usize,
    },
    /// Slices of inconsistent lengths.
    #[error(
        "shape mismatch: q has {q} values, avail {avail}, out {out} rows of {n_actions} actions"
    )]
    Shape {
        /// Length of `q`.
        q: usize,
        /// Length of `avail`.
        avail: usize,
        /// Length of `out`.
        out: usize,
        /// Actions per row.
        n_actions: usize,
    },
}

/// Picks one action per row of `q` (`[rows, n_actions]`, row-major) among the available ones:
/// with probability `epsilon` uniformly at random, otherwise the greedy action by the runtime's
/// rule (`runtime::kernels::argmax_masked`: first on ties, NaN never chosen).
///
/// Exactly two random numbers are drawn per row whatever the outcome, so the stream's position
/// never depends on the Q-values.
pub fn select_actions<R: Rng>(
    q: &[f32],
    avail: &[bool],
    n_actions: usize,
    epsilon: f32,
    rng: &mut R,
    out: &mut [usize],
) -> Result<(), SelectError> {
    if q.len() != avail.len() || q.len() != out.len() * n_actions {
        return Err(SelectError::Shape {
            q: q.len(),
            avail: avail.len(),
            out: out.len(),
            n_actions,
        });
    }
    for (row, ((qs, mask), action)) in q
        .chunks_exact(n_actions)
        .zip(avail.chunks_exact(n_actions))
        .zip(out.iter_mut())
        .enumerate()
    {
        let n_avail = mask.iter().filter(|&&a| a).count();
        if n_avail == 0 {
            return Err(SelectError::NoAvailableAction { row });
        }
        let explore = rng.random::<f32>() < epsilon;
        let pick = rng.random_range(0..n_avail);
        *action = if explore {
            mask.iter()
                .enumerate()
                .filter(|(_, &a)| a)
                .nth(pick)
                .map(|(i, _)| i)
                .expect("pick < n_avail")
        } else {
            // The runtime's rule (ties to the lowest index, NaN never chosen); an all-NaN row
            // falls back to its first available action.
            runtime::kernels::argmax_masked(qs.iter().copied(), mask)
                .map_or_else(|| mask.iter().position(|&a| a).unwrap_or(0), |(a, _)| a)
        };
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::rng_state::rng_for;

    #[test]
    fn greedy_takes_best_available() {
        let q = [5.0, 1.0, 3.0, /* row 1 */ 0.0, 9.0, 9.0];
        let avail = [false, true, true, true, true, true];
        let mut out = [0; 2];
        select_actions(&q, &avail, 3, 0.0, &mut rng_for(0, 0), &mut out).unwrap();
        assert_eq!(out, [2, 1], "masked best, first on ties");
    }

    #[test]
    fn never_picks_an_unavailable_action() {
        let mut rng = rng_for(1, 0);
        let n_actions = 6;
        let mut counts = [0usize; 6];
        for trial in 0..2000 {
            let avail: Vec<bool> = (0..n_actions).map(|a| (a + trial) % 3 != 0).collect();
            // Unavailable actions carry the largest Q, so a mask bug would show up.
            let q: Vec<f32> = avail.iter().map(|&a| if a { 0.0 } else { 100.0 }).collect();
            for eps in [0.0, 0.5, 1.0] {
                let mut out = [0];
                select_actions(&q, &avail, n_actions, eps, &mut rng, &mut out).unwrap();
                assert!(
                    avail[out[0]],
                    "picked unavailable {} at trial {trial}",
                    out[0]
                );
                counts[out[0]] += 1;
            }
        }
        assert!(
            counts.iter().all(|&c| c > 0),
            "exploration reaches every action: {counts:?}"
        );
    }

    #[test]
    fn all_masked_row_is_an_error() {
        let mut out = [0];
        let err = select_actions(
            &[1.0, 2.0],
            &[false, false],
            2,
            0.1,
            &mut rng_for(0, 0),
            &mut out,
        );
        assert_eq!(err, Err(SelectError::NoAvailableAction { row: 0 }));
    }

    #[test]
    fn full_exploration_is_roughly_uniform() {
        let mut rng = rng_for(2, 0);
        let mut counts = [0usize; 4];
        for _ in 0..4000 {
            let mut out = [0];
            select_actions(
                &[0.0, 1.0, 2.0, 3.0],
                &[true; 4],
                4,
                1.0,
                &mut rng,
                &mut out,
            )
            .unwrap();
            counts[out[0]] += 1;
        }
        assert!(
            counts.iter().all(|&c| (800..1200).contains(&c)),
            "{counts:?}"
        );
    }
}
