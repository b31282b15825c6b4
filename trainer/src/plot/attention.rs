//! `trainer plot attention`: for chosen steps of one recorded episode, the unit positions
//! (allies numbered, each joined to the partner it attends to most) beside the intention
//! matrix `e` as a heat map (rows: agents, columns: attended partners).

use std::path::Path;

use envs::replay::Sprite;
use plotters::coord::ranged1d::SegmentValue;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{draw_err, PlotError};
use crate::recording::AttentionStep;

/// Pixel size of one panel.
const PANEL: (u32, u32) = (420, 380);

/// The steps of `episode` to draw: `wanted`, or four evenly spaced ones when empty.
pub fn pick_steps<'a>(
    steps: &'a [AttentionStep],
    episode: u64,
    wanted: &[u64],
) -> Result<Vec<&'a AttentionStep>, PlotError> {
    let ep: Vec<&AttentionStep> = steps.iter().filter(|s| s.episode == episode).collect();
    let last = ep
        .iter()
        .map(|s| s.t)
        .max()
        .ok_or_else(|| PlotError::Empty(format!("the recording has no episode {episode}")))?;
    let wanted: Vec<u64> = if wanted.is_empty() {
        let k = 4.min(last + 1);
        (0..k).map(|i| i * last / (k - 1).max(1)).collect()
    } else {
        wanted.to_vec()
    };
    wanted
        .iter()
        .map(|&t| {
            ep.iter()
                .find(|s| s.t == t)
                .copied()
                .ok_or(PlotError::NoSuchStep { episode, t, last })
        })
        .collect()
}

/// White (0) → dark blue (1).
fn heat(v: f32) -> RGBColor {
    let v = v.clamp(0.0, 1.0);
    let lerp = |a: f32, b: f32| (a + (b - a) * v).round() as u8;
    RGBColor(lerp(255.0, 8.0), lerp(255.0, 48.0), lerp(255.0, 107.0))
}

/// The x/y bounds of every unit of the drawn steps, with a margin (zooms in on the action).
fn bounds(steps: &[&AttentionStep]) -> ((f32, f32), (f32, f32)) {
    let sprites = steps.iter().flat_map(|s| s.sprites.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for s in sprites {
        x0 = x0.min(s.x);
        x1 = x1.max(s.x);
        y0 = y0.min(s.y);
        y1 = y1.max(s.y);
    }
    if x0 > x1 {
        return ((0.0, 1.0), (0.0, 1.0));
    }
    let half = ((x1 - x0).max(y1 - y0) / 2.0 + 2.0).max(3.0);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    ((cx - half, cx + half), (cy - half, cy + half))
}

/// Draws the chosen steps as rows of (positions, heat map) panels into an SVG file.
pub fn draw(steps: &[&AttentionStep], title: &str, path: &Path) -> Result<(), PlotError> {
    let err = draw_err(path);
    let rows = steps.len().max(1);
    let size = (2 * PANEL.0, rows as u32 * PANEL.1 + 40);
    let root = SVGBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(&err)?;
    let (header, body) = root.split_vertically(40);
    header.titled(title, ("sans-serif", 20)).map_err(&err)?;
    let ((x0, x1), (y0, y1)) = bounds(steps);
    for (panel_row, step) in body.split_evenly((rows, 1)).iter().zip(steps) {
        let (left, right) = panel_row.split_horizontally(PANEL.0);
        draw_positions(&left, step, (x0..x1, y0..y1)).map_err(&err)?;
        draw_heat_map(&right, step).map_err(&err)?;
    }
    root.present().map_err(&err)?;
    Ok(())
}

type Area<'a> = DrawingArea<SVGBackend<'a>, plotters::coord::Shift>;
type DrawResult =
    Result<(), DrawingAreaErrorKind<<SVGBackend<'static> as DrawingBackend>::ErrorType>>;

fn alive(s: &Sprite) -> bool {
    s.health > 0.0
}

fn draw_positions(
    area: &Area<'_>,
    step: &AttentionStep,
    (xs, ys): (std::ops::Range<f32>, std::ops::Range<f32>),
) -> DrawResult {
    let mut chart = ChartBuilder::on(area)
        .caption(format!("t = {}: units", step.t), ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(28)
        .y_label_area_size(36)
        .build_cartesian_2d(xs, ys)?;
    chart.configure_mesh().disable_mesh().draw()?;
    let n = step.attention.len();
    let allies: Vec<&Sprite> = step
        .sprites
        .iter()
        .filter(|s| s.team == 0)
        .take(n)
        .collect();
    // Each living agent's strongest partner: a line whose width grows with e_ij.
    for (i, a) in allies.iter().enumerate().filter(|(_, a)| alive(a)) {
        let best = step.attention[i]
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != i && allies.get(j).is_some_and(|b| alive(b)))
            .max_by(|x, y| x.1.total_cmp(y.1));
        if let Some((j, &w)) = best {
            let b = allies[j];
            let style = ShapeStyle::from(&RGBColor(33, 102, 172).mix(0.7))
                .stroke_width((1.0 + 5.0 * w).round() as u32);
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(a.x, a.y), (b.x, b.y)],
                style,
            )))?;
        }
    }
    for s in &step.sprites {
        let color = match s.team {
            0 => RGBColor(33, 102, 172),
            1 => RGBColor(202, 0, 32),
            _ => RGBColor(90, 90, 90),
        };
        if alive(s) {
            chart.draw_series(std::iter::once(Circle::new((s.x, s.y), 7, color.filled())))?;
        } else {
            chart.draw_series(std::iter::once(Cross::new(
                (s.x, s.y),
                5,
                RGBColor(150, 150, 150).stroke_width(2),
            )))?;
        }
    }
    let label = ("sans-serif", 13)
        .into_font()
        .color(&BLACK)
        .pos(Pos::new(HPos::Left, VPos::Bottom));
    for (i, a) in allies.iter().enumerate() {
        chart.draw_series(std::iter::once(Text::new(
            format!("{i}"),
            (a.x + 0.35, a.y + 0.35),
            label.clone(),
        )))?;
    }
    Ok(())
}

fn draw_heat_map(area: &Area<'_>, step: &AttentionStep) -> DrawResult {
    let n = step.attention.len() as i32;
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("t = {}: intention matrix e", step.t),
            ("sans-serif", 16),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(40)
        // `(0..k).into_segmented()` has the k + 1 segments 0..=k.
        .build_cartesian_2d((0..n - 1).into_segmented(), (0..n - 1).into_segmented())?;
    // Row i is drawn at y = n-1-i so that agent 0 is the top row.
    let center = |v: &SegmentValue<i32>| match v {
        SegmentValue::CenterOf(k) | SegmentValue::Exact(k) => *k,
        SegmentValue::Last => n,
    };
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("attended partner j")
        .y_desc("agent i")
        .x_labels(n as usize)
        .y_labels(n as usize)
        .x_label_formatter(&|v| format!("{}", center(v)))
        .y_label_formatter(&|v| format!("{}", n - 1 - center(v)))
        .draw()?;
    let cells = step.attention.iter().enumerate().flat_map(|(i, row)| {
        row.iter()
            .enumerate()
            .map(move |(j, &v)| (i as i32, j as i32, v))
    });
    chart.draw_series(cells.clone().map(|(i, j, v)| {
        let y = n - 1 - i;
        Rectangle::new(
            [
                (SegmentValue::Exact(j), SegmentValue::Exact(y)),
                (SegmentValue::Exact(j + 1), SegmentValue::Exact(y + 1)),
            ],
            heat(v).filled(),
        )
    }))?;
    if n <= 12 {
        let centered = Pos::new(HPos::Center, VPos::Center);
        chart.draw_series(cells.map(|(i, j, v)| {
            let ink = if v > 0.5 { &WHITE } else { &BLACK };
            Text::new(
                format!("{v:.2}"),
                (SegmentValue::CenterOf(j), SegmentValue::CenterOf(n - 1 - i)),
                ("sans-serif", 12).into_font().color(ink).pos(centered),
            )
        }))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sprite(x: f32, team: u8, health: f32) -> Sprite {
        Sprite {
            x,
            y: 10.0,
            radius: 0.5,
            team,
            health,
            label: 'm',
        }
    }

    fn episode(len: u64) -> Vec<AttentionStep> {
        (0..len)
            .map(|t| AttentionStep {
                episode: 0,
                t,
                attention: vec![
                    vec![0.0, 0.8, 0.2],
                    vec![0.5, 0.0, 0.5],
                    vec![0.1, 0.9, 0.0],
                ],
                actions: vec![0, 1, 2],
                sprites: vec![
                    sprite(10.0, 0, 1.0),
                    sprite(11.0, 0, 1.0),
                    sprite(12.0, 0, 0.0),
                    sprite(20.0, 1, 0.5),
                ],
                arena: None,
            })
            .collect()
    }

    #[test]
    fn default_steps_are_spread_over_the_episode() {
        let steps = episode(10);
        let picked: Vec<u64> = pick_steps(&steps, 0, &[])
            .unwrap()
            .iter()
            .map(|s| s.t)
            .collect();
        assert_eq!(picked, vec![0, 3, 6, 9]);
        let err = pick_steps(&steps, 0, &[42]).unwrap_err();
        assert!(
            matches!(err, PlotError::NoSuchStep { t: 42, last: 9, .. }),
            "{err}"
        );
        assert!(matches!(
            pick_steps(&steps, 3, &[]),
            Err(PlotError::Empty(_))
        ));
    }

    #[test]
    fn heat_maps_have_one_cell_and_label_per_entry() {
        let steps = episode(3);
        let picked = pick_steps(&steps, 0, &[0, 2]).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("attention.svg");
        draw(&picked, "test", &path).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        // Two panels × 9 cells: every entry printed with two decimals (one text per line).
        let texts = |v: &str| svg.lines().filter(|l| l.trim() == v).count();
        assert_eq!(texts("0.80"), 2, "{svg}");
        assert_eq!(texts("0.90"), 2);
        assert_eq!(texts("0.50"), 4);
        assert!(svg.contains("intention matrix e"));
        // The strongest cell is the darkest colour.
        let dark = format!("#{:02X}{:02X}{:02X}", heat(0.9).0, heat(0.9).1, heat(0.9).2);
        assert!(svg.contains(&dark), "missing {dark}");
    }

    #[test]
    fn colours_run_from_white_to_dark_blue() {
        assert_eq!(heat(0.0), RGBColor(255, 255, 255));
        assert_eq!(heat(1.0), RGBColor(8, 48, 107));
        assert_eq!(heat(7.0), heat(1.0));
    }
}
