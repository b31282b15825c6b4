//! `trainer plot curves RUN_DIR…`: a metric (default `test_battle_won_mean`) against env
//! steps, one line per algorithm (per map and algorithm when several maps are given): the
//! median across its runs with the 25–75% band, runs interpolated onto the test grid.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use plotters::prelude::*;
use serde::Serialize;

use super::{draw_err, PlotError};

/// One run's curve.
#[derive(Debug, Clone, PartialEq)]
pub struct RunCurve {
    /// The run directory.
    pub dir: PathBuf,
    /// `map` from its config.
    pub map: String,
    /// `algo` from its config.
    pub algo: String,
    /// `(t_env, value)` in the order logged.
    pub points: Vec<(f64, f64)>,
}

/// Reads `metric` from a run directory's `metrics.jsonl`, and its map and algorithm from
/// `config.toml`.
pub fn read_run(dir: &Path, metric: &str) -> Result<RunCurve, PlotError> {
    let config_path = dir.join("config.toml");
    let bad = |path: &Path, message: String| PlotError::Run {
        path: path.to_path_buf(),
        message,
    };
    let text =
        std::fs::read_to_string(&config_path).map_err(|e| bad(&config_path, e.to_string()))?;
    let config: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| bad(&config_path, e.to_string()))?;
    let key = |k: &str| {
        config
            .get(k)
            .and_then(|v| v.as_str())
            .map(str::to_string)
            .ok_or_else(|| bad(&config_path, format!("no `{k}` key")))
    };
    let (map, algo) = (key("map")?, key("algo")?);
    let metrics_path = dir.join("metrics.jsonl");
    let text =
        std::fs::read_to_string(&metrics_path).map_err(|e| bad(&metrics_path, e.to_string()))?;
    let mut points = Vec::new();
    for (k, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let value: serde_json::Value = serde_json::from_str(line)
            .map_err(|e| bad(&metrics_path, format!("line {}: {e}", k + 1)))?;
        if let (Some(t), Some(v)) = (
            value.get("t_env").and_then(|t| t.as_f64()),
            value.get(metric).and_then(|v| v.as_f64()),
        ) {
            points.push((t, v));
        }
    }
    if points.is_empty() {
        return Err(bad(&metrics_path, format!("no `{metric}` entries")));
    }
    Ok(RunCurve {
        dir: dir.to_path_buf(),
        map,
        algo,
        points,
    })
}

/// The `p`-quantile (0..=1) of `values`, linearly interpolated (NumPy's default).
pub fn quantile(values: &[f64], p: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    let pos = p.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// `points` at `t`, linearly interpolated; `None` past the last point.
fn value_at(points: &[(f64, f64)], t: f64) -> Option<f64> {
    let &(t_last, _) = points.last()?;
    if t > t_last {
        return None;
    }
    if t <= points[0].0 {
        return Some(points[0].1);
    }
    let k = points.iter().position(|&(tk, _)| tk >= t)?;
    let ((t0, v0), (t1, v1)) = (points[k - 1], points[k]);
    Some(if t1 > t0 {
        v0 + (v1 - v0) * (t - t0) / (t1 - t0)
    } else {
        v1
    })
}

/// One line of the figure: a group of runs and its median / quartile band on the grid.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Band {
    /// The legend label (`algo`, or `map algo` when several maps are plotted).
    pub label: String,
    /// How many runs.
    pub runs: usize,
    /// Grid points `(t_env, p25, median, p75)` covered by at least one run.
    #[serde(skip)]
    pub grid: Vec<(f64, f64, f64, f64)>,
    /// Every run's last logged value.
    pub final_values: Vec<f64>,
    /// Median of the runs' last logged values.
    pub final_median: f64,
    /// The smallest last `t_env` over the runs.
    pub final_t_env_min: f64,
}

/// Groups runs by label and computes each group's band on a grid of spacing `step`.
pub fn bands(runs: &[RunCurve], step: f64) -> Vec<Band> {
    let several_maps = runs.windows(2).any(|w| w[0].map != w[1].map);
    let mut groups: BTreeMap<String, Vec<&RunCurve>> = BTreeMap::new();
    for run in runs {
        let label = if several_maps {
            format!("{} {}", run.map, run.algo)
        } else {
            run.algo.clone()
        };
        groups.entry(label).or_default().push(run);
    }
    groups
        .into_iter()
        .map(|(label, group)| {
            let t_end = group
                .iter()
                .filter_map(|r| r.points.last().map(|p| p.0))
                .fold(0.0, f64::max);
            let mut grid = Vec::new();
            let mut k = 0.0;
            while k * step <= t_end {
                let t = k * step;
                let values: Vec<f64> = group
                    .iter()
                    .filter_map(|r| value_at(&r.points, t))
                    .collect();
                if !values.is_empty() {
                    grid.push((
                        t,
                        quantile(&values, 0.25),
                        quantile(&values, 0.5),
                        quantile(&values, 0.75),
                    ));
                }
                k += 1.0;
            }
            let final_values: Vec<f64> = group
                .iter()
                .filter_map(|r| r.points.last().map(|p| p.1))
                .collect();
            Band {
                label,
                runs: group.len(),
                grid,
                final_median: quantile(&final_values, 0.5),
                final_t_env_min: group
                    .iter()
                    .filter_map(|r| r.points.last().map(|p| p.0))
                    .fold(f64::INFINITY, f64::min),
                final_values,
            }
        })
        .collect()
}

/// A fixed colour per algorithm so figures compare at a glance (the algorithm is the label's
/// last word, before any `/set`).
pub(crate) fn colour_of(label: &str, k: usize) -> RGBColor {
    let algo = label.rsplit(' ').next().unwrap_or(label);
    let algo = if algo.contains('/') { "" } else { algo };
    match algo {
        "aps" => RGBColor(202, 0, 32),
        "qmix" => RGBColor(33, 102, 172),
        "aps-no-contra" => RGBColor(77, 172, 38),
        "aps-no-info" => RGBColor(230, 145, 0),
        "vdn" => RGBColor(118, 42, 131),
        _ => {
            let p = Palette99::pick(k).to_rgba();
            RGBColor(p.0, p.1, p.2)
        }
    }
}

/// Draws the bands as an SVG file.
pub fn draw(bands: &[Band], metric: &str, title: &str, path: &Path) -> Result<(), PlotError> {
    let err = draw_err(path);
    let t_max = bands
        .iter()
        .flat_map(|b| b.grid.iter().map(|g| g.0))
        .fold(0.0, f64::max)
        .max(1.0);
    let y_max = bands
        .iter()
        .flat_map(|b| b.grid.iter().map(|g| g.3))
        .fold(0.0, f64::max);
    let y_max = if y_max <= 1.0 { 1.0 } else { y_max * 1.05 };
    let root = SVGBackend::new(path, (820, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(&err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(16)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..t_max, 0.0..y_max)
        .map_err(&err)?;
    chart
        .configure_mesh()
        .x_desc("env steps")
        .y_desc(metric)
        .x_label_formatter(&|t| format!("{:.0}k", t / 1000.0))
        .draw()
        .map_err(&err)?;
    for (k, band) in bands.iter().enumerate() {
        let c = colour_of(&band.label, k);
        let upper = band.grid.iter().map(|g| (g.0, g.3));
        let lower = band.grid.iter().rev().map(|g| (g.0, g.1));
        chart
            .draw_series(std::iter::once(Polygon::new(
                upper.chain(lower).collect::<Vec<_>>(),
                c.mix(0.18).filled(),
            )))
            .map_err(&err)?;
        chart
            .draw_series(LineSeries::new(
                band.grid.iter().map(|g| (g.0, g.2)),
                c.stroke_width(2),
            ))
            .map_err(&err)?
            .label(format!("{} (n={})", band.label, band.runs))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(&err)?;
    root.present().map_err(&err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(algo: &str, points: &[(f64, f64)]) -> RunCurve {
        RunCurve {
            dir: PathBuf::from(algo),
            map: "3m".into(),
            algo: algo.into(),
            points: points.to_vec(),
        }
    }

    #[test]
    fn quantiles_interpolate_like_numpy() {
        let v = [3.0, 1.0, 2.0];
        assert_eq!(quantile(&v, 0.5), 2.0);
        assert_eq!(quantile(&v, 0.25), 1.5);
        assert_eq!(quantile(&v, 0.75), 2.5);
        assert_eq!(quantile(&[4.0], 0.25), 4.0);
    }

    #[test]
    fn runs_are_interpolated_onto_the_grid_and_grouped() {
        let runs = vec![
            run("qmix", &[(0.0, 0.0), (100.0, 1.0)]),
            run("qmix", &[(10.0, 0.0), (110.0, 0.5)]),
            run("qmix", &[(0.0, 0.2), (50.0, 0.2)]),
            run("aps", &[(0.0, 0.0), (100.0, 0.4)]),
        ];
        let bands = bands(&runs, 50.0);
        assert_eq!(bands.len(), 2);
        let qmix = bands.iter().find(|b| b.label == "qmix").unwrap();
        assert_eq!(qmix.runs, 3);
        // t = 50: 0.5, 0.2, 0.2 → median 0.2; t = 100: only two runs cover it (1.0, 0.45).
        assert_eq!(qmix.grid[1], (50.0, 0.2, 0.2, 0.35));
        let (t, _, med, _) = qmix.grid[2];
        assert_eq!(t, 100.0);
        assert!((med - 0.725).abs() < 1e-12, "{med}");
        assert_eq!(qmix.final_values, vec![1.0, 0.5, 0.2]);
        assert_eq!(qmix.final_median, 0.5);
        assert_eq!(qmix.final_t_env_min, 50.0);
    }

    #[test]
    fn run_directories_are_read_and_drawn() {
        let dir = tempfile::tempdir().unwrap();
        let run_dir = dir.path().join("3m__aps__seed0");
        std::fs::create_dir(&run_dir).unwrap();
        std::fs::write(
            run_dir.join("config.toml"),
            "map = \"3m\"\nalgo = \"aps\"\n",
        )
        .unwrap();
        std::fs::write(
            run_dir.join("metrics.jsonl"),
            "{\"t_env\":0,\"test_battle_won_mean\":0.0}\n{\"t_env\":5,\"loss_td\":1.0}\n{\"t_env\":10,\"test_battle_won_mean\":0.5}\n",
        )
        .unwrap();
        let curve = read_run(&run_dir, "test_battle_won_mean").unwrap();
        assert_eq!(curve.points, vec![(0.0, 0.0), (10.0, 0.5)]);
        let out = dir.path().join("curves.svg");
        draw(&bands(&[curve], 5.0), "test_battle_won_mean", "3m", &out).unwrap();
        let svg = std::fs::read_to_string(&out).unwrap();
        assert!(svg.contains("aps (n=1)"), "{svg}");
        let err = read_run(&run_dir, "no_such_metric")
            .unwrap_err()
            .to_string();
        assert!(err.contains("no `no_such_metric` entries"), "{err}");
        assert!(read_run(dir.path(), "x").is_err());
    }
}
