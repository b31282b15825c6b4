//! `trainer report --out DIR`'s score figures: the IQM of each algorithm with its 95 %
//! bootstrap interval as bars (paper Fig. 4, the ablations), and APS's IQM against λ_i and
//! λ_c on log axes (paper Fig. 5, the sensitivity). The learning curves (Fig. 2) are
//! [`super::curves`].

use std::path::Path;

use plotters::prelude::*;

use super::{draw_err, PlotError};

/// One bar or point: a label, its IQM and the interval.
#[derive(Debug, Clone, PartialEq)]
pub struct ScorePoint {
    /// Legend / axis label (algorithm, or the λ value).
    pub label: String,
    /// Where it goes on a λ axis (sensitivity only).
    pub x: f64,
    /// Runs behind it.
    pub n: usize,
    /// Interquartile mean.
    pub iqm: f64,
    /// 95 % interval of the IQM.
    pub ci: (f64, f64),
}

/// Bars of the IQM with whiskers for the interval, one per label (Fig. 4).
pub fn draw_bars(points: &[ScorePoint], title: &str, path: &Path) -> Result<(), PlotError> {
    if points.is_empty() {
        return Err(PlotError::Empty(format!("no scores for {title}")));
    }
    let err = draw_err(path);
    let n = points.len();
    let root = SVGBackend::new(path, (160 + 110 * n as u32, 460)).into_drawing_area();
    root.fill(&WHITE).map_err(&err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(56)
        .build_cartesian_2d(-0.5..(n as f64 - 0.5), 0.0..1.0)
        .map_err(&err)?;
    let labels: Vec<String> = points
        .iter()
        .map(|p| format!("{} (n={})", p.label, p.n))
        .collect();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n)
        .x_label_formatter(&|x| {
            let k = x.round();
            if (x - k).abs() < 1e-6 && k >= 0.0 && (k as usize) < labels.len() {
                labels[k as usize].clone()
            } else {
                String::new()
            }
        })
        .y_desc("win rate, IQM with 95 % CI")
        .draw()
        .map_err(&err)?;
    for (k, p) in points.iter().enumerate() {
        let x = k as f64;
        let c = super::curves::colour_of(&p.label, k);
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(x - 0.35, 0.0), (x + 0.35, p.iqm)],
                c.mix(0.75).filled(),
            )))
            .map_err(&err)?;
        chart
            .draw_series([
                PathElement::new(vec![(x, p.ci.0), (x, p.ci.1)], BLACK.stroke_width(2)),
                PathElement::new(vec![(x - 0.1, p.ci.0), (x + 0.1, p.ci.0)], BLACK),
                PathElement::new(vec![(x - 0.1, p.ci.1), (x + 0.1, p.ci.1)], BLACK),
            ])
            .map_err(&err)?;
    }
    root.present().map_err(&err)?;
    Ok(())
}

/// Two panels, IQM against λ_i and against λ_c on log axes, whiskers for the interval
/// (Fig. 5). A panel with fewer than two points is left empty with a note.
pub fn draw_sensitivity(
    lambda_info: &[ScorePoint],
    lambda_contra: &[ScorePoint],
    title: &str,
    path: &Path,
) -> Result<(), PlotError> {
    let err = draw_err(path);
    let root = SVGBackend::new(path, (980, 440)).into_drawing_area();
    root.fill(&WHITE).map_err(&err)?;
    let root = root.titled(title, ("sans-serif", 18)).map_err(&err)?;
    let panels = root.split_evenly((1, 2));
    for (area, (points, name)) in panels
        .iter()
        .zip([(lambda_info, "λ_i"), (lambda_contra, "λ_c")])
    {
        let xs: Vec<f64> = points.iter().map(|p| p.x).filter(|&x| x > 0.0).collect();
        let (lo, hi) = xs.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        });
        let (lo, hi) = if xs.len() >= 2 {
            (lo / 2.0, hi * 2.0)
        } else {
            (1e-3, 1.0)
        };
        let mut chart = ChartBuilder::on(area)
            .margin(16)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d((lo..hi).log_scale(), 0.0..1.0)
            .map_err(&err)?;
        chart
            .configure_mesh()
            .x_desc(name)
            .y_desc("win rate, IQM with 95 % CI")
            .draw()
            .map_err(&err)?;
        let mut sorted: Vec<&ScorePoint> = points.iter().filter(|p| p.x > 0.0).collect();
        sorted.sort_by(|a, b| a.x.total_cmp(&b.x));
        if sorted.len() < 2 {
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("fewer than two {name} values"),
                    (lo * 1.5, 0.5),
                    ("sans-serif", 14),
                )))
                .map_err(&err)?;
            continue;
        }
        let c = RGBColor(202, 0, 32);
        chart
            .draw_series(LineSeries::new(
                sorted.iter().map(|p| (p.x, p.iqm)),
                c.stroke_width(2),
            ))
            .map_err(&err)?;
        chart
            .draw_series(
                sorted
                    .iter()
                    .map(|p| Circle::new((p.x, p.iqm), 4, c.filled())),
            )
            .map_err(&err)?;
        chart
            .draw_series(
                sorted.iter().map(|p| {
                    PathElement::new(vec![(p.x, p.ci.0), (p.x, p.ci.1)], c.stroke_width(1))
                }),
            )
            .map_err(&err)?;
    }
    root.present().map_err(&err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(label: &str, x: f64, iqm: f64) -> ScorePoint {
        ScorePoint {
            label: label.into(),
            x,
            n: 3,
            iqm,
            ci: (iqm - 0.1, iqm + 0.1),
        }
    }

    #[test]
    fn bars_and_sensitivity_panels_are_drawn() {
        let tmp = tempfile::tempdir().unwrap();
        let bars = tmp.path().join("bars.svg");
        draw_bars(
            &[point("qmix", 0.0, 0.4), point("aps-no-info", 0.0, 0.6)],
            "3m",
            &bars,
        )
        .unwrap();
        let svg = std::fs::read_to_string(&bars).unwrap();
        assert!(svg.contains("aps-no-info (n=3)") && svg.contains("<rect"));
        let sens = tmp.path().join("sens.svg");
        draw_sensitivity(
            &[
                point("0.01", 0.01, 0.2),
                point("0.1", 0.1, 0.5),
                point("1", 1.0, 0.3),
            ],
            &[point("0.01", 0.01, 0.5)],
            "λ sensitivity",
            &sens,
        )
        .unwrap();
        let svg = std::fs::read_to_string(&sens).unwrap();
        assert!(svg.contains("fewer than two λ_c values"));
        assert!(svg.contains("<circle"));
        assert!(matches!(
            draw_bars(&[], "empty", &bars),
            Err(PlotError::Empty(_))
        ));
    }
}
