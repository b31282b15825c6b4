//! `trainer::stats` against the `rliable` package on fixed numbers
//! (`trainer/tests/data/rliable_fixture.json`, written by `scripts/rliable_fixture.py`).
//! Point estimates must agree to rounding; bootstrap intervals (different random streams,
//! 50 000 resamples there, 20 000 here) to 0.01.

use serde_json::Value;
use trainer::stats::{
    independent_bootstrap_ci, iqm, median_of_task_means, probability_of_improvement,
    stratified_bootstrap_ci,
};

fn tasks(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|t| {
            t.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect()
}

#[test]
fn iqm_median_improvement_and_intervals_match_rliable() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/rliable_fixture.json"
    );
    let f: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let (x, y) = (tasks(&f["x_runs_by_task"]), tasks(&f["y_runs_by_task"]));
    let close = |a: f64, b: f64, tol: f64, what: &str| {
        assert!((a - b).abs() <= tol, "{what}: ours {a}, rliable {b}");
    };
    close(iqm(&x), f["iqm_x"].as_f64().unwrap(), 1e-12, "IQM");
    close(
        median_of_task_means(&x),
        f["median_of_task_means_x"].as_f64().unwrap(),
        1e-12,
        "median",
    );
    close(
        probability_of_improvement(&x, &y),
        f["probability_of_improvement_x_over_y"].as_f64().unwrap(),
        1e-12,
        "P(X > Y)",
    );
    for (stat, key) in [
        (iqm as fn(&[Vec<f64>]) -> f64, "iqm_x_ci95"),
        (median_of_task_means, "median_x_ci95"),
    ] {
        let (lo, hi) = stratified_bootstrap_ci(&x, stat, 20_000, 0.95, 7);
        close(lo, f[key][0].as_f64().unwrap(), 0.01, key);
        close(hi, f[key][1].as_f64().unwrap(), 0.01, key);
    }
    // The probability of improvement's interval: each algorithm resampled on its own.
    let key = "probability_of_improvement_x_over_y_ci95";
    let (lo, hi) = independent_bootstrap_ci(&x, &y, probability_of_improvement, 20_000, 0.95, 7);
    close(lo, f[key][0].as_f64().unwrap(), 0.01, key);
    close(hi, f[key][1].as_f64().unwrap(), 0.01, key);
}
