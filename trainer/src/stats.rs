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
//! - [`wilcoxon_signed_rank_p`]: the exact two-sided p-value of paired differences (runs of two
//!   arms paired by seed), as `scipy.stats.wilcoxon`'s exact method.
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

/// The two-sided p-value of the Wilcoxon signed-rank test of paired differences `d` against
/// "no difference": zeros dropped (`zero_method = "wilcox"`), ties given their average rank, the
/// statistic's distribution under H0 enumerated exactly (every sign pattern equally likely,
/// by dynamic programming over the doubled ranks), `p = min(1, 2 min(P(T ≤ t), P(T ≥ t)))`
/// for `t` the sum of the positive differences' ranks. `None` when every difference is 0.
/// Without ties it is `scipy.stats.wilcoxon(d).pvalue` (exact for n ≤ 50) to rounding.
pub fn wilcoxon_signed_rank_p(d: &[f64]) -> Option<f64> {
    let mut nonzero: Vec<f64> = d.iter().copied().filter(|x| *x != 0.0).collect();
    if nonzero.is_empty() {
        return None;
    }
    nonzero.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    // Doubled average ranks (integers): a run of equal |d| at 0-based positions i..j gets
    // (i + 1 + j + 1) / 2, doubled i + j + 2.
    let n = nonzero.len();
    let mut ranks2 = vec![0usize; n];
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && nonzero[j + 1].abs() == nonzero[i].abs() {
            j += 1;
        }
        ranks2[i..=j].iter_mut().for_each(|r| *r = i + j + 2);
        i = j + 1;
    }
    let t: usize = ranks2
        .iter()
        .zip(&nonzero)
        .filter(|(_, x)| **x > 0.0)
        .map(|(r, _)| r)
        .sum();
    // counts[s]: sign patterns whose positive doubled ranks sum to s.
    let total: usize = ranks2.iter().sum();
    let mut counts = vec![0.0f64; total + 1];
    counts[0] = 1.0;
    for &r in &ranks2 {
        for s in (r..=total).rev() {
            counts[s] += counts[s - r];
        }
    }
    let patterns = 2f64.powi(n as i32);
    let below: f64 = counts[..=t].iter().sum::<f64>() / patterns;
    let above: f64 = counts[t..].iter().sum::<f64>() / patterns;
    Some((2.0 * below.min(above)).min(1.0))
}

/// The `level` percentile interval of the mean of paired differences `d`, pairs resampled with
/// replacement (seeded, deterministic).
pub fn paired_mean_ci(d: &[f64], reps: usize, level: f64, seed: u64) -> (f64, f64) {
    let mut rng = rng_for(seed, 0xB009);
    let pairs = [d.to_vec()]; // one task: the pairs
    let values = (0..reps)
        .map(|_| mean(&resample(&pairs, &mut rng)[0]))
        .collect();
    interval(values, level)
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

    /// Against `scipy.stats.wilcoxon(d).pvalue` (scipy 1.17, exact method) on tie-free
    /// differences; one with a tie of |d| is computed by hand.
    #[test]
    fn wilcoxon_matches_scipy_and_handles_zeros_and_ties() {
        let close = |a: Option<f64>, b: f64| (a.unwrap() - b).abs() < 1e-12;
        assert!(close(
            wilcoxon_signed_rank_p(&[0.5, -0.2, 1.3, 0.8, 0.9, -0.1, 1.1, 0.7]),
            0.0390625
        ));
        let d = [
            0.037, 0.074, 0.011, 0.036, -0.001, 0.06, 0.038, 0.026, 0.002, 0.034,
        ];
        assert!(close(wilcoxon_signed_rank_p(&d), 0.00390625));
        let all_up: Vec<f64> = (1..=10).map(f64::from).collect();
        assert!(close(wilcoxon_signed_rank_p(&all_up), 0.001953125));
        assert!(close(
            wilcoxon_signed_rank_p(&[0.3, -0.5, 0.2, -0.4, 0.1, 0.6]),
            0.84375
        ));
        // A zero is dropped: the same p as without it.
        assert_eq!(
            wilcoxon_signed_rank_p(&[0.0, 1.0, 2.0, 3.0]),
            wilcoxon_signed_rank_p(&[1.0, 2.0, 3.0])
        );
        assert_eq!(wilcoxon_signed_rank_p(&[0.0, 0.0]), None);
        // Ties: |d| = 1, 1, 2 get ranks 1.5, 1.5, 3; d = (+1, -1, +2) gives T = 4.5 of 6. The 8
        // sign patterns' T: 0, 1.5, 1.5, 3, 3, 4.5, 4.5, 6, so P(T ≥ 4.5) = 3/8 and p = 0.75.
        assert!(close(wilcoxon_signed_rank_p(&[1.0, -1.0, 2.0]), 0.75));
    }

    #[test]
    fn paired_interval_brackets_the_mean_and_is_deterministic() {
        let d = [
            0.037, 0.074, 0.011, 0.036, -0.001, 0.06, 0.038, 0.026, 0.002, 0.034,
        ];
        let ci = paired_mean_ci(&d, 5000, 0.95, 0);
        let m = mean(&d);
        assert!(ci.0 < m && m < ci.1 && ci.0 > 0.0, "{ci:?} vs {m}");
        assert_eq!(ci, paired_mean_ci(&d, 5000, 0.95, 0));
        assert_eq!(paired_mean_ci(&[0.5; 4], 100, 0.95, 0), (0.5, 0.5));
    }
}
