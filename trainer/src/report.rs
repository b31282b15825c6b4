//! `trainer report`: per (map, algorithm) the final-evaluation median, IQM with a 95 %
//! stratified-bootstrap interval, and the probability of improvement over QMIX, as Markdown.
//! [`Scoring`] picks the score: the final evaluation, the last test at a step, or the area
//! under the test-win curve (how fast a run learns, not only where it ends).
//!
//! Runs are grouped by their config's map and a label: the algorithm, plus the override set
//! when the run directory is a sweep's `<map>__<algo>__<set>__seed<S>` with a set other than
//! `base` (so `3m__qmix__rs10__seed0` is `qmix/rs10`).

pub mod doc;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::config::Config;
use crate::plot::curves;
use crate::plot::scores::{self, ScorePoint};
use crate::plot::PlotError;
use crate::stats::{
    independent_bootstrap_ci, iqm, median, paired_mean_ci, probability_of_improvement,
    stratified_bootstrap_ci, wilcoxon_signed_rank_p,
};

/// One run's scores.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunScore {
    /// Run directory.
    pub dir: PathBuf,
    /// Map.
    pub map: String,
    /// Algorithm (and override set).
    pub label: String,
    /// The score ([`Scoring`]).
    pub score: f64,
    /// APS: the teacher's attention entropy at the last checkpoint (`final_attention_entropy`).
    pub attention_entropy: Option<f64>,
    /// The run's λ_i and λ_c (config values; what the variant zeroes is not applied here).
    pub lambdas: (f64, f64),
    /// The run's seed (pairs runs of two arms in [`paired_rows`]).
    pub seed: u64,
}

/// How [`collect`] scores a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scoring {
    /// The final evaluation's win rate (`final_test_battle_won_mean`; finished runs only).
    Final,
    /// The last test win at or before this `t_env`.
    At(u64),
    /// The normalised area under the test-win curve: the mean of the run's test win rates
    /// (tests are evenly spaced, every `test_interval` steps), so 0–1; 1 means won from the
    /// first test on. Up to `until` (the tests at or before it, for runs that got there), or
    /// over the whole run (finished runs only). Two runs that end level but learn at different
    /// speeds differ here.
    Auc {
        /// The last `t_env` counted.
        until: Option<u64>,
    },
}

impl Scoring {
    /// What the score is, for the table's header.
    pub fn describe(self) -> String {
        match self {
            Scoring::Final => "final win".into(),
            Scoring::At(t) => format!("test win at {t}"),
            Scoring::Auc { until: None } => "test-win AUC".into(),
            Scoring::Auc { until: Some(t) } => format!("test-win AUC to {t}"),
        }
    }
}

/// The scored runs, and the run directories without a score yet with the reason.
#[derive(Debug, Clone, PartialEq)]
pub struct Collected {
    /// Scored runs.
    pub scores: Vec<RunScore>,
    /// Unfinished runs (no final evaluation, or no test at `--at`).
    pub skipped: Vec<(PathBuf, String)>,
}

/// One row of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReportRow {
    /// Map.
    pub map: String,
    /// Algorithm (and override set).
    pub label: String,
    /// Runs.
    pub n: usize,
    /// Median score.
    pub median: f64,
    /// Interquartile mean.
    pub iqm: f64,
    /// 95 % stratified-bootstrap interval of the IQM.
    pub iqm_ci: (f64, f64),
    /// `P(this > QMIX)` on the same map, when QMIX runs exist and this is not QMIX (with
    /// [`rows_against`], against that arm; the field keeps its name in `report.json`).
    pub p_improve_over_qmix: Option<f64>,
    /// Its 95 % interval (both arms resampled independently, rliable's
    /// `StratifiedIndependentBootstrap`): above 0.5 as a whole is an improvement the seeds
    /// support; straddling 0.5 is not.
    pub p_improve_ci: Option<(f64, f64)>,
    /// Median of the runs' attention entropies (APS runs that logged one).
    pub attention_entropy: Option<f64>,
}

/// What can go wrong reading runs.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A run directory is unreadable or has no score.
    #[error("{path}: {reason}")]
    Run {
        /// Run directory.
        path: String,
        /// Why.
        reason: String,
    },
    /// Nothing to report.
    #[error("no scored run directories (config.toml and metrics.jsonl with a final evaluation) under the given paths")]
    Empty,
}

fn label_of(dir: &Path, cfg: &Config) -> String {
    let algo = cfg.algo.name().to_string();
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("");
    let parts: Vec<&str> = name.split("__").collect();
    match parts.as_slice() {
        [_, _, set, seed] if seed.starts_with("seed") && *set != "base" => format!("{algo}/{set}"),
        _ => algo,
    }
}

/// The run's score, and its final attention entropy when it logged one.
fn score_of(dir: &Path, scoring: Scoring) -> Result<(f64, Option<f64>), String> {
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).map_err(|e| e.to_string())?;
    let mut final_win = None;
    let mut entropy = None;
    let mut tests = Vec::new(); // (t_env, test win)
    let mut last_t = 0u64;
    for (k, line) in text.lines().enumerate() {
        let v: serde_json::Value =
            serde_json::from_str(line).map_err(|e| format!("metrics.jsonl line {}: {e}", k + 1))?;
        if let Some(w) = v["final_test_battle_won_mean"].as_f64() {
            final_win = Some(w);
            entropy = v["final_attention_entropy"].as_f64();
        }
        if let Some(t) = v["t_env"].as_u64() {
            last_t = last_t.max(t);
            if let Some(w) = v["test_battle_won_mean"].as_f64() {
                tests.push((t, w));
            }
        }
    }
    let no_final = || "no final evaluation (final_test_battle_won_mean)".to_string();
    let score = match scoring {
        Scoring::Final => final_win.ok_or_else(no_final)?,
        Scoring::At(at) => tests
            .iter()
            .rev()
            .find(|(t, _)| *t <= at)
            .map(|&(_, w)| w)
            .ok_or_else(|| format!("no test at or before t_env {at}"))?,
        Scoring::Auc { until } => {
            match until {
                Some(t) if last_t < t && final_win.is_none() => {
                    return Err(format!("reached t_env {last_t}, not {t}"))
                }
                None if final_win.is_none() => return Err(no_final()),
                _ => {}
            }
            let counted: Vec<f64> = tests
                .iter()
                .filter(|(t, _)| until.is_none_or(|u| *t <= u))
                .map(|&(_, w)| w)
                .collect();
            if counted.is_empty() {
                return Err("no test to integrate".into());
            }
            counted.iter().sum::<f64>() / counted.len() as f64
        }
    };
    Ok((score, entropy))
}

/// Every run directory at or directly under `paths`, scored; runs without a score yet (no
/// final evaluation: unfinished) are returned apart with the reason.
pub fn collect(paths: &[PathBuf], scoring: Scoring) -> Result<Collected, ReportError> {
    let mut dirs = Vec::new();
    for p in paths {
        if p.join("config.toml").is_file() {
            dirs.push(p.clone());
        } else if let Ok(entries) = std::fs::read_dir(p) {
            let mut children: Vec<PathBuf> = entries
                .filter_map(|e| Some(e.ok()?.path()))
                .filter(|c| c.join("config.toml").is_file() && c.join("metrics.jsonl").is_file())
                .collect();
            children.sort();
            dirs.extend(children);
        }
    }
    let (mut scores, mut skipped) = (Vec::new(), Vec::new());
    for dir in dirs {
        let cfg = Config::from_file(&dir.join("config.toml")).map_err(|e| ReportError::Run {
            path: dir.display().to_string(),
            reason: e.to_string(),
        })?;
        match score_of(&dir, scoring) {
            Ok((score, attention_entropy)) => scores.push(RunScore {
                map: cfg.map.clone(),
                label: label_of(&dir, &cfg),
                dir,
                score,
                attention_entropy,
                lambdas: (f64::from(cfg.lambda_info), f64::from(cfg.lambda_contra)),
                seed: cfg.seed,
            }),
            Err(reason) => skipped.push((dir, reason)),
        }
    }
    if scores.is_empty() {
        return Err(ReportError::Empty);
    }
    Ok(Collected { scores, skipped })
}

/// Bootstrap resamples `trainer report` draws for its intervals.
pub const BOOTSTRAP_REPS: usize = 10_000;

/// The rows, sorted by map and label (bootstrap: `reps` resamples, seeded), each arm compared
/// with QMIX.
pub fn rows(scores: &[RunScore], reps: usize) -> Vec<ReportRow> {
    rows_against(scores, reps, None)
}

/// [`rows`] with P(> ·) against the arm labelled `against` on the same map instead of QMIX
/// (`None`: QMIX, as [`rows`]).
pub fn rows_against(scores: &[RunScore], reps: usize, against: Option<&str>) -> Vec<ReportRow> {
    let mut groups: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    let mut entropies: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    for s in scores {
        let key = (s.map.clone(), s.label.clone());
        if let Some(h) = s.attention_entropy {
            entropies.entry(key.clone()).or_default().push(h);
        }
        groups.entry(key).or_default().push(s.score);
    }
    groups
        .iter()
        .map(|((map, label), v)| {
            let tasks = vec![v.clone()];
            let baseline = baseline_of(map, label, against, |key| groups.contains_key(key));
            let qmix = groups
                .get(&baseline)
                .filter(|_| *label != baseline.1)
                .map(|q| vec![q.clone()]);
            ReportRow {
                map: map.clone(),
                label: label.clone(),
                n: v.len(),
                median: median(v),
                iqm: iqm(&tasks),
                iqm_ci: stratified_bootstrap_ci(&tasks, iqm, reps, 0.95, 0),
                p_improve_over_qmix: qmix.as_ref().map(|q| probability_of_improvement(&tasks, q)),
                p_improve_ci: qmix.as_ref().map(|q| {
                    independent_bootstrap_ci(&tasks, q, probability_of_improvement, reps, 0.95, 0)
                }),
                attention_entropy: entropies
                    .get(&(map.clone(), label.clone()))
                    .map(|h| median(h)),
            }
        })
        .collect()
}

/// The arm `(map, label)` is compared with: `against` when given, else QMIX with the same
/// override set (`aps/checkpoints` against `qmix/checkpoints`) when `exists` says those runs
/// are there, else plain `qmix`.
fn baseline_of(
    map: &str,
    label: &str,
    against: Option<&str>,
    exists: impl Fn(&(String, String)) -> bool,
) -> (String, String) {
    if let Some(other) = against {
        return (map.to_string(), other.to_string());
    }
    label
        .split_once('/')
        .map(|(_, set)| (map.to_string(), format!("qmix/{set}")))
        .filter(|key| exists(key))
        .unwrap_or_else(|| (map.to_string(), "qmix".to_string()))
}

/// One arm against its QMIX baseline with runs paired by seed (the same seed in both arms),
/// for designs where a seed fixes what both arms share (environment seeds, evaluation
/// episodes), so that run-to-run spread common to both cancels.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairedRow {
    /// Map.
    pub map: String,
    /// Algorithm (and override set).
    pub label: String,
    /// The baseline's label (`qmix` or `qmix/<set>`).
    pub baseline: String,
    /// Seeds run exactly once in both arms.
    pub seeds: Vec<u64>,
    /// Mean of `score(arm) − score(baseline)` over the pairs.
    pub mean_diff: f64,
    /// Its 95 % interval (pairs resampled with replacement).
    pub diff_ci: (f64, f64),
    /// Pairs where the arm scored higher, the same, lower.
    pub better: usize,
    pub level: usize,
    pub worse: usize,
    /// Two-sided exact Wilcoxon signed-rank p-value of the differences (`None`: all equal).
    pub wilcoxon_p: Option<f64>,
}

/// Every arm with a baseline on its map (QMIX as in [`rows`], or the arm labelled `against`)
/// and at least one shared seed, paired by seed (a seed run more than once in an arm is left
/// out), sorted by map and label.
pub fn paired_rows(scores: &[RunScore], reps: usize, against: Option<&str>) -> Vec<PairedRow> {
    let mut groups: BTreeMap<(String, String), BTreeMap<u64, Vec<f64>>> = BTreeMap::new();
    for s in scores {
        groups
            .entry((s.map.clone(), s.label.clone()))
            .or_default()
            .entry(s.seed)
            .or_default()
            .push(s.score);
    }
    let once = |seeds: &BTreeMap<u64, Vec<f64>>, seed: u64| match seeds.get(&seed) {
        Some(v) if v.len() == 1 => Some(v[0]),
        _ => None,
    };
    let mut out = Vec::new();
    for ((map, label), arm) in &groups {
        let baseline = baseline_of(map, label, against, |key| groups.contains_key(key));
        if *label == baseline.1 {
            continue;
        }
        let Some(base) = groups.get(&baseline) else {
            continue;
        };
        let pairs: Vec<(u64, f64)> = arm
            .keys()
            .filter_map(|&seed| Some((seed, once(arm, seed)? - once(base, seed)?)))
            .collect();
        if pairs.is_empty() {
            continue;
        }
        let d: Vec<f64> = pairs.iter().map(|(_, x)| *x).collect();
        out.push(PairedRow {
            map: map.clone(),
            label: label.clone(),
            baseline: baseline.1.clone(),
            seeds: pairs.iter().map(|(seed, _)| *seed).collect(),
            mean_diff: d.iter().sum::<f64>() / d.len() as f64,
            diff_ci: paired_mean_ci(&d, reps, 0.95, 0),
            better: d.iter().filter(|x| **x > 0.0).count(),
            level: d.iter().filter(|x| **x == 0.0).count(),
            worse: d.iter().filter(|x| **x < 0.0).count(),
            wilcoxon_p: wilcoxon_signed_rank_p(&d),
        });
    }
    out
}

/// The paired rows as a Markdown table.
pub fn paired_markdown(rows: &[PairedRow], what: &str) -> String {
    let mut out = format!(
        "| map | algorithm | against | seeds paired | mean Δ {what} | Δ 95 % CI | higher / same / lower | Wilcoxon p |\n|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        out += &format!(
            "| {} | {} | {} | {} | {:+.3} | [{:+.3}, {:+.3}] | {} / {} / {} | {} |\n",
            r.map,
            r.label,
            r.baseline,
            r.seeds.len(),
            r.mean_diff,
            r.diff_ci.0,
            r.diff_ci.1,
            r.better,
            r.level,
            r.worse,
            r.wilcoxon_p.map_or("-".into(), |p| format!("{p:.4}")),
        );
    }
    out
}

/// The rows as a Markdown table.
pub fn markdown(rows: &[ReportRow], what: &str) -> String {
    markdown_against(rows, what, "QMIX")
}

/// [`markdown`] for rows of [`rows_against`]: the P column names `against`.
pub fn markdown_against(rows: &[ReportRow], what: &str, against: &str) -> String {
    let mut out = format!(
        "| map | algorithm | runs | median {what} | IQM | IQM 95 % CI | P(> {against}) [95 % CI] | attention entropy |\n|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        out += &format!(
            "| {} | {} | {} | {:.3} | {:.3} | [{:.3}, {:.3}] | {} | {} |\n",
            r.map,
            r.label,
            r.n,
            r.median,
            r.iqm,
            r.iqm_ci.0,
            r.iqm_ci.1,
            match (r.p_improve_over_qmix, r.p_improve_ci) {
                (Some(p), Some((lo, hi))) => format!("{p:.2} [{lo:.2}, {hi:.2}]"),
                (Some(p), None) => format!("{p:.2}"),
                _ => "-".into(),
            },
            r.attention_entropy
                .map_or("-".into(), |h| format!("{h:.3}"))
        );
    }
    out
}

/// Every run on its own line: its final evaluation, its test-win AUC and, for APS, its
/// teacher's attention entropy, so a run whose teacher selects partners (or collapses) is not
/// hidden behind its arm's median. `finals` are the runs scored by [`Scoring::Final`], `aucs`
/// the same runs by [`Scoring::Auc`] (matched by directory; `-` where a run has none). Sorted
/// by map, label and run directory.
pub fn runs_markdown(finals: &[RunScore], aucs: &[RunScore]) -> String {
    let mut sorted: Vec<&RunScore> = finals.iter().collect();
    sorted.sort_by(|a, b| (&a.map, &a.label, &a.dir).cmp(&(&b.map, &b.label, &b.dir)));
    let mut out = String::from(
        "| map | algorithm | run | final win | test-win AUC | attention entropy |\n|---|---|---|---|---|---|\n",
    );
    for r in sorted {
        let auc = aucs.iter().find(|a| a.dir == r.dir).map(|a| a.score);
        let run = r.dir.file_name().and_then(|n| n.to_str()).unwrap_or("");
        out += &format!(
            "| {} | {} | {} | {:.3} | {} | {} |\n",
            r.map,
            r.label,
            run,
            r.score,
            auc.map_or("-".into(), |a| format!("{a:.3}")),
            r.attention_entropy
                .map_or("-".into(), |h| format!("{h:.3}"))
        );
    }
    out
}

/// The figures of `--out DIR`, per map: `curves_<map>.svg` (test win, median and 25–75 %
/// band per algorithm: Fig. 2), `bars_<map>.svg` (IQM with 95 % CI per algorithm: Fig. 4) and,
/// when APS ran with several λ_i or λ_c, `sensitivity_<map>.svg` (Fig. 5: λ_i varied at the
/// default λ_c, λ_c varied at the default λ_i). Returns the files written.
pub fn figures(
    scores: &[RunScore],
    rows: &[ReportRow],
    out: &Path,
    reps: usize,
) -> Result<Vec<PathBuf>, PlotError> {
    let maps: BTreeSet<&str> = scores.iter().map(|s| s.map.as_str()).collect();
    let mut written = Vec::new();
    for map in maps {
        let on_map: Vec<&RunScore> = scores.iter().filter(|s| s.map == map).collect();
        let mut runs = Vec::new();
        for s in &on_map {
            let mut curve = curves::read_run(&s.dir, "test_battle_won_mean")?;
            curve.algo = s.label.clone();
            runs.push(curve);
        }
        let t_end = runs
            .iter()
            .filter_map(|r| r.points.last().map(|p| p.0))
            .fold(0.0, f64::max);
        let step = ((t_end / 50.0 / 10_000.0).round() * 10_000.0).max(1.0);
        let path = out.join(format!("curves_{map}.svg"));
        let title = format!("{map}: test win rate, median and 25-75 % of runs");
        curves::draw(&curves::bands(&runs, step), "test win rate", &title, &path)?;
        written.push(path);

        let bars: Vec<ScorePoint> = rows
            .iter()
            .filter(|r| r.map == map)
            .map(|r| ScorePoint {
                label: r.label.clone(),
                x: 0.0,
                n: r.n,
                iqm: r.iqm,
                ci: r.iqm_ci,
            })
            .collect();
        let path = out.join(format!("bars_{map}.svg"));
        scores::draw_bars(&bars, &format!("{map}: final win rate"), &path)?;
        written.push(path);

        let (info, contra) = sensitivity(&on_map, reps);
        if info.len() >= 2 || contra.len() >= 2 {
            let path = out.join(format!("sensitivity_{map}.svg"));
            let title = format!("{map}: APS final win rate against λ_i and λ_c");
            scores::draw_sensitivity(&info, &contra, &title, &path)?;
            written.push(path);
        }
    }
    Ok(written)
}

/// APS (not its ablations) grouped by (λ_i, λ_c): the λ_i series at the default λ_c and the
/// λ_c series at the default λ_i, each point the group's IQM with its interval.
fn sensitivity(scores: &[&RunScore], reps: usize) -> (Vec<ScorePoint>, Vec<ScorePoint>) {
    let defaults = Config::default();
    let (li0, lc0) = (
        f64::from(defaults.lambda_info),
        f64::from(defaults.lambda_contra),
    );
    let mut groups: BTreeMap<(u64, u64), Vec<f64>> = BTreeMap::new();
    for s in scores
        .iter()
        .filter(|s| s.label == "aps" || s.label.starts_with("aps/"))
    {
        groups
            .entry((s.lambdas.0.to_bits(), s.lambdas.1.to_bits()))
            .or_default()
            .push(s.score);
    }
    let point = |x: f64, v: &Vec<f64>| {
        let tasks = vec![v.clone()];
        ScorePoint {
            label: format!("{x}"),
            x,
            n: v.len(),
            iqm: iqm(&tasks),
            ci: stratified_bootstrap_ci(&tasks, iqm, reps, 0.95, 0),
        }
    };
    let near = |a: f64, b: f64| (a - b).abs() <= 1e-6 * b.abs().max(1e-12);
    let mut info = Vec::new();
    let mut contra = Vec::new();
    for ((li, lc), v) in &groups {
        let (li, lc) = (f64::from_bits(*li), f64::from_bits(*lc));
        if near(lc, lc0) {
            info.push(point(li, v));
        }
        if near(li, li0) {
            contra.push(point(lc, v));
        }
    }
    (info, contra)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A metrics file with tests every 100 steps (wins `tests`) and, when given, a final
    /// evaluation.
    fn metrics_dir(tests: &[f64], final_win: Option<f64>) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let mut lines: Vec<String> = tests
            .iter()
            .enumerate()
            .map(|(k, w)| format!(r#"{{"t_env": {}, "test_battle_won_mean": {w}}}"#, 100 * k))
            .collect();
        lines.insert(1, r#"{"t_env": 50, "loss": 1.0}"#.into());
        if let Some(w) = final_win {
            lines.push(format!(
                r#"{{"t_env": {}, "final_test_battle_won_mean": {w}}}"#,
                100 * tests.len()
            ));
        }
        std::fs::write(dir.path().join("metrics.jsonl"), lines.join("\n")).unwrap();
        dir
    }

    /// The test-win AUC is the mean of the tests (up to `until` when given), needs a finished
    /// run or one that reached `until`, and ranks a run that learns sooner above one that
    /// ends level later.
    #[test]
    fn auc_scores_learning_speed() {
        let fast = metrics_dir(&[0.0, 1.0, 1.0, 1.0], Some(1.0));
        let slow = metrics_dir(&[0.0, 0.0, 0.0, 1.0], Some(1.0));
        let score = |d: &tempfile::TempDir, s: Scoring| score_of(d.path(), s).map(|x| x.0);
        let auc = Scoring::Auc { until: None };
        assert_eq!(score(&fast, auc), Ok(0.75));
        assert_eq!(score(&slow, auc), Ok(0.25));
        assert_eq!(score(&fast, Scoring::Final), score(&slow, Scoring::Final));
        assert_eq!(score(&slow, Scoring::Auc { until: Some(200) }), Ok(0.0));
        assert_eq!(
            score(&fast, Scoring::Auc { until: Some(250) }),
            Ok(2.0 / 3.0)
        );
        assert_eq!(score(&fast, Scoring::At(250)), Ok(1.0));
        let unfinished = metrics_dir(&[0.0, 0.5], None);
        assert!(score(&unfinished, auc)
            .unwrap_err()
            .contains("no final evaluation"));
        assert_eq!(
            score(&unfinished, Scoring::Auc { until: Some(100) }),
            Ok(0.25)
        );
        let short = score(&unfinished, Scoring::Auc { until: Some(300) }).unwrap_err();
        assert!(short.contains("reached t_env 100, not 300"), "{short}");
        assert_eq!(
            Scoring::Auc { until: Some(5) }.describe(),
            "test-win AUC to 5"
        );
    }

    #[test]
    fn labels_follow_sweep_names() {
        let mut cfg = Config::default();
        assert_eq!(
            label_of(Path::new("x/3m__qmix__rs10__seed0"), &cfg),
            "qmix/rs10"
        );
        assert_eq!(label_of(Path::new("x/3m__qmix__base__seed0"), &cfg), "qmix");
        cfg.set("algo=aps").unwrap();
        assert_eq!(
            label_of(Path::new("x/3m__aps__seed0__20261216-1"), &cfg),
            "aps"
        );
    }

    #[test]
    fn rows_group_and_compare_with_qmix() {
        let run = |map: &str, label: &str, score: f64| RunScore {
            dir: PathBuf::new(),
            map: map.into(),
            label: label.into(),
            score,
            attention_entropy: (label == "aps").then_some(0.9),
            lambdas: (0.1, 0.01),
            seed: 0,
        };
        let scores = [
            run("3m", "qmix", 0.5),
            run("3m", "qmix", 0.6),
            run("3m", "aps", 0.7),
            run("3m", "aps", 0.8),
            run("2s3z", "aps", 0.1),
        ];
        let r = rows(&scores, 500);
        assert_eq!(r.len(), 3);
        let aps3m = r
            .iter()
            .find(|x| x.map == "3m" && x.label == "aps")
            .unwrap();
        assert_eq!((aps3m.n, aps3m.median), (2, 0.75));
        assert_eq!(aps3m.p_improve_over_qmix, Some(1.0));
        // Resamples of {0.7, 0.8} against {0.5, 0.6} are always above.
        assert_eq!(aps3m.p_improve_ci, Some((1.0, 1.0)));
        assert!(markdown(&r, "final win").contains("| 1.00 [1.00, 1.00] |"));
        assert!(r
            .iter()
            .all(|x| x.label != "qmix" || (x.p_improve_over_qmix, x.p_improve_ci) == (None, None)));
        assert!(r
            .iter()
            .find(|x| x.map == "2s3z")
            .unwrap()
            .p_improve_over_qmix
            .is_none());
        assert_eq!(aps3m.attention_entropy, Some(0.9));
        // A set is compared with QMIX of the same set when there is one.
        let sets = [
            run("3m", "qmix", 0.9),
            run("3m", "qmix/ck", 0.1),
            run("3m", "aps/ck", 0.2),
            run("3m", "aps/other", 0.2),
        ];
        let by_set = rows(&sets, 500);
        let p = |label: &str| {
            by_set
                .iter()
                .find(|x| x.label == label)
                .unwrap()
                .p_improve_over_qmix
        };
        assert_eq!(p("aps/ck"), Some(1.0));
        assert_eq!(p("aps/other"), Some(0.0));
        assert_eq!(p("qmix/ck"), None);
        assert_eq!(p("qmix"), None);
        assert!(markdown(&r, "final win").contains("| 3m | aps | 2 | 0.750 |"));
        assert!(markdown(&r, "final win").contains("| 0.900 |"));
    }

    #[test]
    fn paired_rows_pair_by_seed_and_leave_unmatched_seeds_out() {
        let run = |label: &str, seed: u64, score: f64| RunScore {
            dir: PathBuf::new(),
            map: "3m".into(),
            label: label.into(),
            score,
            attention_entropy: None,
            lambdas: (0.1, 0.01),
            seed,
        };
        let scores = [
            run("qmix", 0, 0.50),
            run("qmix", 1, 0.70),
            run("qmix", 2, 0.60),
            run("qmix", 9, 0.10), // no APS seed 9
            run("aps", 0, 0.55),
            run("aps", 1, 0.70),
            run("aps", 2, 0.68),
            run("aps", 3, 0.99), // no QMIX seed 3
        ];
        let rows = paired_rows(&scores, 1000, None);
        assert_eq!(rows.len(), 1, "QMIX is nobody's pair of itself");
        let r = &rows[0];
        assert_eq!((r.label.as_str(), r.baseline.as_str()), ("aps", "qmix"));
        assert_eq!(r.seeds, [0, 1, 2]);
        assert!((r.mean_diff - (0.05 + 0.0 + 0.08) / 3.0).abs() < 1e-12);
        assert_eq!((r.better, r.level, r.worse), (2, 1, 0));
        // Differences 0.05, 0.08 (the 0 dropped): both positive, p = 2 · 1/4.
        assert_eq!(r.wilcoxon_p, Some(0.5));
        assert!(r.diff_ci.0 >= 0.0 && r.diff_ci.1 <= 0.08 + 1e-12);
        let table = paired_markdown(&rows, "final win");
        assert!(
            table.contains("| 3m | aps | qmix | 3 | +0.043 |"),
            "{table}"
        );
        assert!(table.contains("| 2 / 1 / 0 | 0.5000 |"), "{table}");
        // Against another arm: APS's pairs with the control, the control against nothing.
        let mut with_control = scores.to_vec();
        with_control.push(run("aps/ctl", 0, 0.60));
        with_control.push(run("aps/ctl", 1, 0.60));
        let vs = paired_rows(&with_control, 100, Some("aps/ctl"));
        let labels: Vec<_> = vs
            .iter()
            .map(|r| (r.label.as_str(), r.seeds.len()))
            .collect();
        assert_eq!(labels, [("aps", 2), ("qmix", 2)]);
        assert!((vs[0].mean_diff - (-0.05 + 0.10) / 2.0).abs() < 1e-12);
        let unpaired = rows_against(&with_control, 100, Some("aps/ctl"));
        assert!(unpaired
            .iter()
            .all(|r| (r.label == "aps/ctl") == r.p_improve_over_qmix.is_none()));
        assert!(markdown_against(&unpaired, "final win", "aps/ctl").contains("| P(> aps/ctl) ["));
        // A seed run twice in one arm is ambiguous: left out.
        let twice = [run("qmix", 0, 0.5), run("aps", 0, 0.6), run("aps", 0, 0.7)];
        assert!(paired_rows(&twice, 100, None).is_empty());
    }

    /// The per-run table shows each run's own entropy (the arm's median would hide an outlier),
    /// its AUC matched by directory, and `-` where a run has neither.
    #[test]
    fn runs_table_lists_every_run_with_its_own_entropy() {
        let run = |dir: &str, label: &str, score: f64, h: Option<f64>| RunScore {
            dir: PathBuf::from("fam").join(dir),
            map: "3s_vs_5z".into(),
            label: label.into(),
            score,
            attention_entropy: h,
            lambdas: (0.1, 0.01),
            seed: 0,
        };
        let finals = [
            run("b__aps__base__seed1", "aps", 0.9, Some(0.843)),
            run("a__qmix__base__seed0", "qmix", 0.5, None),
            run("b__aps__base__seed0", "aps", 1.0, Some(0.999)),
        ];
        let aucs = [
            run("b__aps__base__seed0", "aps", 0.8, Some(0.999)),
            run("a__qmix__base__seed0", "qmix", 0.4, None),
        ];
        let table = runs_markdown(&finals, &aucs);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 5, "{table}");
        assert_eq!(
            lines[2],
            "| 3s_vs_5z | aps | b__aps__base__seed0 | 1.000 | 0.800 | 0.999 |"
        );
        assert_eq!(
            lines[3],
            "| 3s_vs_5z | aps | b__aps__base__seed1 | 0.900 | - | 0.843 |"
        );
        assert_eq!(
            lines[4],
            "| 3s_vs_5z | qmix | a__qmix__base__seed0 | 0.500 | 0.400 | - |"
        );
    }
}
