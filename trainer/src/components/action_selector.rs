//! Action selection: masked ε-greedy over Q-values (pymarl's `EpsilonGreedyActionSelector`)
//! and masked sampling from policy logits (MAPPO / IPPO; EPyMARL's `soft_policies` with
//! `mask_before_softmax`).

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

/// Samples one action per row of policy `logits` (`[rows, n_actions]`, row-major) from the
/// softmax over the available actions only: unavailable actions have probability exactly 0.
///
/// One uniform number is drawn per row (inverse CDF over the available actions in index
/// order), so the stream's position never depends on the logits. A row whose logits are not
/// finite falls back to its first available action.
pub fn sample_actions<R: Rng>(
    logits: &[f32],
    avail: &[bool],
    n_actions: usize,
    rng: &mut R,
    out: &mut [usize],
) -> Result<(), SelectError> {
    if logits.len() != avail.len() || logits.len() != out.len() * n_actions {
        return Err(SelectError::Shape {
            q: logits.len(),
            avail: avail.len(),
            out: out.len(),
            n_actions,
        });
    }
    for (row, ((ls, mask), action)) in logits
        .chunks_exact(n_actions)
        .zip(avail.chunks_exact(n_actions))
        .zip(out.iter_mut())
        .enumerate()
    {
        let first = mask
            .iter()
            .position(|&a| a)
            .ok_or(SelectError::NoAvailableAction { row })?;
        let u = rng.random::<f64>();
        let max = ls
            .iter()
            .zip(mask)
            .filter(|(_, &a)| a)
            .map(|(&l, _)| l)
            .fold(f32::NEG_INFINITY, f32::max);
        // exp(l − max) of the available actions, 0 elsewhere (f64: the CDF of a 0.999 action
        // must not round away its neighbours).
        let weight = |(l, a): (&f32, &bool)| {
            if *a {
                f64::from(l - max).exp()
            } else {
                0.0
            }
        };
        let total: f64 = ls.iter().zip(mask).map(weight).sum();
        if !max.is_finite() || !total.is_finite() || total <= 0.0 {
            *action = first;
            continue;
        }
        let target = u * total;
        let mut cumulative = 0.0;
        *action = first;
        for (k, w) in ls.iter().zip(mask).map(weight).enumerate() {
            if w > 0.0 {
                *action = k; // the last available action with weight absorbs rounding
                cumulative += w;
                if target < cumulative {
                    break;
                }
            }
        }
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

    #[test]
    fn sampling_never_picks_a_masked_action_and_follows_the_softmax() {
        let mut rng = rng_for(3, 0);
        // Masked actions carry the largest logits, so a mask bug would show up at once.
        let logits = [9.0f32, 0.0, (2.0f32).ln(), 9.0];
        let avail = [false, true, true, false];
        let mut counts = [0usize; 4];
        for _ in 0..6000 {
            let mut out = [0];
            sample_actions(&logits, &avail, 4, &mut rng, &mut out).unwrap();
            counts[out[0]] += 1;
        }
        assert_eq!((counts[0], counts[3]), (0, 0), "{counts:?}");
        // p = 1/3 and 2/3 over the two available actions.
        assert!((1800..2200).contains(&counts[1]), "{counts:?}");
        assert!((3800..4200).contains(&counts[2]), "{counts:?}");
    }

    #[test]
    fn sampling_errors_and_fallbacks() {
        let mut out = [0];
        let mut rng = rng_for(0, 0);
        let err = sample_actions(&[1.0, 2.0], &[false, false], 2, &mut rng, &mut out);
        assert_eq!(err, Err(SelectError::NoAvailableAction { row: 0 }));
        sample_actions(
            &[f32::NAN, 1.0, 0.0],
            &[false, true, true],
            3,
            &mut rng,
            &mut out,
        )
        .unwrap();
        assert!(out[0] == 1 || out[0] == 2);
        sample_actions(
            &[0.0, f32::NAN, 0.0],
            &[false, true, true],
            3,
            &mut rng,
            &mut out,
        )
        .unwrap();
        assert_eq!(
            out[0], 1,
            "non-finite logits fall back to the first available action"
        );
        let err = sample_actions(&[0.0; 3], &[true; 3], 2, &mut rng, &mut [0, 0]);
        assert!(matches!(err, Err(SelectError::Shape { .. })));
    }
}
