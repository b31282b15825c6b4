//! Aggregate statistics of runs the way `rliable` (Agarwal et al., 2021) defines them.
//!
//! Scores are `[tasks][runs]` (per task, one score per run, e.g. the final evaluation's win
//! rate of each seed); tasks may have different numbers of runs.
//!
//! - [`iqm`]: interquartile mean over every (task, run) score pooled — `scipy.stats.trim_mean(x,
//!   0.25)`: sort, drop `⌊0.25·N⌋` from each end, average the rest.
//! - [`median_of_task_means`]: rliable's `aggregate_median` (median over tasks of each task's
//!   mean); with one task that is the mean over runs, so per-task tables use [`median`].
//! - [`stratified_bootstrap_ci`]: percentile interval of a statistic under rliable's
//!   `StratifiedBootstrap` (runs resampled with replacement within each task).
//! - [`independent_bootstrap_ci`]: the same for a statistic of two samples, each resampled on
//!   its own (rliable's `StratifiedIndependentBootstrap`, used for the probability of
//!   improvement's interval).
//! - [`probability_of_improvement`]: mean over tasks of `P(X > Y) + ½ P(X = Y)` (the
//!   Mann–Whitney U statistic over `n_x · n_y`, 0.5 for identical samples).

use rand::Rng;

use crate::components::rng_state::rng_for;

/// Median of `x` (mean of the two middle values for an even count). `x` must not be empty.
pub fn median(x: &[f64]) -> f64 {
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// `scipy.stats.trim_mean(x, cut)`: the mean after dropping `⌊cut·N⌋` values from each end.
pub fn trim_mean(x: &[f64], cut: f64) -> f64 {
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    let k = (cut * v.len() as f64).floor() as usize;
    mean(&v[k..v.len() - k])
}

/// Interquartile mean of every score of every task, pooled.
pub fn iqm(scores: &[Vec<f64>]) -> f64 {
    let all: Vec<f64> = scores.iter().flatten().copied().collect();
    trim_mean(&all, 0.25)
}

/// rliable's `aggregate_median`: the median over tasks of each task's mean score.
pub fn median_of_task_means(scores: &[Vec<f64>]) -> f64 {
    let means: Vec<f64> = scores.iter().map(|t| mean(t)).collect();
    median(&means)
}

/// The `level` (e.g. 0.95) percentile interval of `statistic` over `reps` stratified bootstrap
/// resamples of `scores`, from a seeded ChaCha stream (deterministic).
pub fn stratified_bootstrap_ci(
    scores: &[Vec<f64>],
    statistic: impl Fn(&[Vec<f64>]) -> f64,
    reps: usize,
    level: f64,
    seed: u64,
) -> (f64, f64) {
    let mut rng = rng_for(seed, 0xB007);
    let values = (0..reps)
        .map(|_| statistic(&resample(scores, &mut rng)))
        .collect();
    interval(values, level)
}

/// The `level` percentile interval of a two-sample `statistic` (e.g.
/// [`probability_of_improvement`]) when `x` and `y` are resampled independently, each within
/// its tasks: rliable's `StratifiedIndependentBootstrap`. Seeded, deterministic.
pub fn independent_bootstrap_ci(
    x: &[Vec<f64>],
    y: &[Vec<f64>],
    statistic: impl Fn(&[Vec<f64>], &[Vec<f64>]) -> f64,
    reps: usize,
    level: f64,
    seed: u64,
) -> (f64, f64) {
    let mut rng = rng_for(seed, 0xB008);
    let values = (0..reps)
        .map(|_| {
            let xs = resample(x, &mut rng);
            statistic(&xs, &resample(y, &mut rng))
        })
        .collect();
    interval(values, level)
}

/// One stratified resample: every task's runs drawn with replacement, as many as it has.
fn resample(scores: &[Vec<f64>], rng: &mut impl Rng) -> Vec<Vec<f64>> {
    scores
        .iter()
        .map(|task| {
            (0..task.len())
                .map(|_| task[rng.random_range(0..task.len())])
                .collect()
        })
        .collect()
}

/// The central `level` percentile interval of `values`.
fn interval(mut values: Vec<f64>, level: f64) -> (f64, f64) {
    values.sort_by(f64::total_cmp);
    let tail = (1.0 - level) / 2.0;
    (percentile(&values, tail), percentile(&values, 1.0 - tail))
}

/// Linear-interpolation percentile (`numpy.percentile`'s default) of sorted `v`, `q` in [0, 1].
fn percentile(v: &[f64], q: f64) -> f64 {
    let pos = q * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// `P(X > Y)`, averaged over tasks: per task `(#{x > y} + ½ #{x = y}) / (n_x n_y)` over all
/// pairs, 0.5 when both samples are identical.
pub fn probability_of_improvement(x: &[Vec<f64>], y: &[Vec<f64>]) -> f64 {
    assert_eq!(x.len(), y.len(), "the same tasks for both");
    let per_task: Vec<f64> = x
        .iter()
        .zip(y)
        .map(|(xs, ys)| {
            if xs == ys {
                return 0.5;
            }
            let u: f64 = xs
                .iter()
                .flat_map(|a| {
                    ys.iter().map(move |b| match a.total_cmp(b) {
                        std::cmp::Ordering::Greater => 1.0,
                        std::cmp::Ordering::Equal => 0.5,
                        std::cmp::Ordering::Less => 0.0,
                    })
                })
                .sum();
            u / (xs.len() * ys.len()) as f64
        })
        .collect();
    mean(&per_task)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trim_mean_and_median_by_hand() {
        let x = [5.0, 1.0, 3.0, 2.0, 100.0, 4.0, 0.0, 6.0];
        // ⌊0.25·8⌋ = 2 cut from each end: mean of 2, 3, 4, 5.
        assert_eq!(trim_mean(&x, 0.25), 3.5);
        assert_eq!(median(&x), 3.5);
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(
            probability_of_improvement(&[vec![1.0, 2.0]], &[vec![1.0, 2.0]]),
            0.5
        );
        assert_eq!(
            probability_of_improvement(&[vec![2.0, 3.0]], &[vec![1.0, 2.0]]),
            0.875
        );
    }

    #[test]
    fn bootstrap_interval_contains_the_estimate_and_is_deterministic() {
        let scores = vec![vec![0.1, 0.4, 0.5, 0.9, 0.7], vec![0.2, 0.3, 0.8]];
        let ci = stratified_bootstrap_ci(&scores, iqm, 2000, 0.95, 3);
        let est = iqm(&scores);
        assert!(ci.0 <= est && est <= ci.1, "{ci:?} vs {est}");
        assert_eq!(ci, stratified_bootstrap_ci(&scores, iqm, 2000, 0.95, 3));
    }

    #[test]
    fn improvement_interval_brackets_the_estimate_and_reaches_the_extremes() {
        let x = vec![vec![0.80, 0.74, 0.79, 0.71, 0.81, 0.76]];
        let y = vec![vec![0.77, 0.72, 0.78, 0.70, 0.75, 0.80]];
        let ci = independent_bootstrap_ci(&x, &y, probability_of_improvement, 4000, 0.95, 1);
        let est = probability_of_improvement(&x, &y);
        assert!(ci.0 < est && est < ci.1, "{ci:?} vs {est}");
        // Interleaved samples: the interval straddles 0.5 and stays inside (0, 1).
        assert!(
            0.0 < ci.0 && ci.0 < 0.5 && 0.5 < ci.1 && ci.1 < 1.0,
            "{ci:?} ({est})"
        );
        assert_eq!(
            ci,
            independent_bootstrap_ci(&x, &y, probability_of_improvement, 4000, 0.95, 1)
        );
        // Every x above every y: every resample says 1.
        let low = vec![vec![0.1, 0.2, 0.3]];
        let high = vec![vec![0.6, 0.7, 0.9]];
        let all = independent_bootstrap_ci(&high, &low, probability_of_improvement, 500, 0.95, 2);
        assert_eq!(all, (1.0, 1.0));
        // The two samples resampled on their own: x's resample never constrains y's.
        let swapped =
            independent_bootstrap_ci(&low, &high, probability_of_improvement, 500, 0.95, 2);
        assert_eq!(swapped, (0.0, 0.0));
    }
}
