//! Replays a person can look at: ASCII frames for the terminal and an SVG strip of frames.
//!
//! Renderers are generic over [`Frame`]s, which any simulator can produce through [`Render`].

use std::fmt::Write;

/// The static playing field.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Arena {
    /// Width in world units.
    pub width: f32,
    /// Height in world units.
    pub height: f32,
    /// Blocked 1×1 cells, by lower-left corner (terrain maps only).
    pub blocked: Vec<(usize, usize)>,
}

/// One unit, player or ball at one instant.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sprite {
    /// Position x.
    pub x: f32,
    /// Position y.
    pub y: f32,
    /// Drawing radius.
    pub radius: f32,
    /// 0 = learner's team, 1 = opponents, 2 = neutral (a ball).
    pub team: u8,
    /// Health as a fraction of the maximum (1 for things without health); 0 means dead.
    pub health: f32,
    /// One-letter label (unit type).
    pub label: char,
}

/// Everything visible at one step.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Frame {
    /// Env step index.
    pub step: usize,
    /// Team reward received on the step that led here.
    pub reward: f32,
    /// Sprites.
    pub sprites: Vec<Sprite>,
}

/// A simulator that can be drawn.
pub trait Render {
    /// The playing field.
    fn arena(&self) -> Arena;
    /// The current state as a frame (the caller fills `step` and `reward`).
    fn frame(&self) -> Frame;
}

/// Renders one frame as text, `cols` characters wide: allies in upper case, enemies in lower
/// case (by label), dead units as `x`, terrain as `#`.
pub fn render_ascii(arena: &Arena, frame: &Frame, cols: usize) -> String {
    let cols = cols.max(8);
    let rows = ((cols as f32) * arena.height / arena.width / 2.0)
        .ceil()
        .max(4.0) as usize;
    let mut grid = vec![vec!['.'; cols]; rows];
    let to_cell = |x: f32, y: f32| {
        let c = ((x / arena.width) * cols as f32).floor();
        let r = ((1.0 - y / arena.height) * rows as f32).floor();
        (c >= 0.0 && r >= 0.0 && (c as usize) < cols && (r as usize) < rows)
            .then_some((r as usize, c as usize))
    };
    for &(bx, by) in &arena.blocked {
        if let Some((r, c)) = to_cell(bx as f32 + 0.5, by as f32 + 0.5) {
            grid[r][c] = '#';
        }
    }
    // Dead first so that the living are drawn on top.
    let mut order: Vec<&Sprite> = frame.sprites.iter().collect();
    order.sort_by_key(|s| s.health > 0.0);
    for s in order {
        if let Some((r, c)) = to_cell(s.x, s.y) {
            grid[r][c] = if s.health <= 0.0 {
                'x'
            } else if s.team == 0 {
                s.label.to_ascii_uppercase()
            } else if s.team == 1 {
                s.label.to_ascii_lowercase()
            } else {
                'o'
            };
        }
    }
    let mut out = String::new();
    let _ = writeln!(out, "step {:>3}  reward {:+.3}", frame.step, frame.reward);
    for row in grid {
        out.extend(row);
        out.push('\n');
    }
    out
}

/// Renders frames as one SVG: a grid of panels (at most `max_panels`, evenly sampled, always
/// including the last), each showing units as circles coloured by team with a health bar.
/// Text is drawn only as panel numbers in a generic font family, so the file renders anywhere.
pub fn render_svg(arena: &Arena, frames: &[Frame], max_panels: usize) -> String {
    let picked = sample_frames(frames.len(), max_panels.max(1));
    let per_row = (picked.len() as f32).sqrt().ceil().max(1.0) as usize;
    let scale = 240.0 / arena.width.max(arena.height);
    let (pw, ph) = (arena.width * scale, arena.height * scale);
    let gap = 18.0;
    let n_rows = picked.len().div_ceil(per_row);
    let total_w = per_row as f32 * (pw + gap) + gap;
    let total_h = n_rows as f32 * (ph + gap) + gap;
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{total_w:.0}" height="{total_h:.0}" viewBox="0 0 {total_w:.1} {total_h:.1}">"#
    );
    let _ = writeln!(
        svg,
        r##"<rect width="100%" height="100%" fill="#ffffff"/>"##
    );
    for (panel, &fi) in picked.iter().enumerate() {
        let frame = &frames[fi];
        let ox = gap + (panel % per_row) as f32 * (pw + gap);
        let oy = gap + (panel / per_row) as f32 * (ph + gap);
        let _ = writeln!(
            svg,
            r##"<g transform="translate({ox:.1},{oy:.1})"><rect width="{pw:.1}" height="{ph:.1}" fill="#f4f1e8" stroke="#555"/>"##
        );
        let _ = writeln!(
            svg,
            r##"<text x="2" y="-4" font-family="monospace" font-size="11" fill="#333">t={} r={:+.2}</text>"##,
            frame.step, frame.reward
        );
        for &(bx, by) in &arena.blocked {
            let _ = writeln!(
                svg,
                r##"<rect x="{:.1}" y="{:.1}" width="{scale:.2}" height="{scale:.2}" fill="#6b6257"/>"##,
                bx as f32 * scale,
                (arena.height - by as f32 - 1.0) * scale
            );
        }
        for s in &frame.sprites {
            let (cx, cy) = (s.x * scale, (arena.height - s.y) * scale);
            let r = (s.radius * scale).max(1.5);
            let fill = match (s.team, s.health > 0.0) {
                (_, false) => "#bbbbbb",
                (0, true) => "#1f6fd1",
                (1, true) => "#d1431f",
                _ => "#222222",
            };
            let _ = writeln!(
                svg,
                r#"<circle cx="{cx:.1}" cy="{cy:.1}" r="{r:.1}" fill="{fill}"/>"#
            );
            if s.health > 0.0 && s.team < 2 {
                let bw = 2.0 * r;
                let _ = writeln!(
                    svg,
                    r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="1.6" fill="#2a9d3a"/>"##,
                    cx - r,
                    cy - r - 2.5,
                    bw * s.health.clamp(0.0, 1.0)
                );
            }
        }
        svg.push_str("</g>\n");
    }
    svg.push_str("</svg>\n");
    svg
}

fn sample_frames(n: usize, max: usize) -> Vec<usize> {
    if n <= max {
        return (0..n).collect();
    }
    let mut idx: Vec<usize> = (0..max).map(|i| i * (n - 1) / (max - 1).max(1)).collect();
    idx.dedup();
    idx
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> Frame {
        Frame {
            step: 3,
            reward: 0.5,
            sprites: vec![
                Sprite {
                    x: 1.0,
                    y: 1.0,
                    radius: 0.5,
                    team: 0,
                    health: 1.0,
                    label: 'm',
                },
                Sprite {
                    x: 7.0,
                    y: 7.0,
                    radius: 0.5,
                    team: 1,
                    health: 0.0,
                    label: 'm',
                },
            ],
        }
    }

    #[test]
    fn ascii_places_units_and_marks_the_dead() {
        let arena = Arena {
            width: 8.0,
            height: 8.0,
            blocked: vec![(4, 4)],
        };
        let text = render_ascii(&arena, &frame(), 8);
        let rows: Vec<&str> = text.lines().skip(1).collect();
        assert_eq!(rows.len(), 4);
        assert_eq!(rows[3].chars().nth(1), Some('M'));
        assert_eq!(rows[0].chars().nth(7), Some('x'));
        assert_eq!(rows[1].chars().nth(4), Some('#'));
    }

    #[test]
    fn svg_has_one_panel_per_sampled_frame() {
        let arena = Arena {
            width: 8.0,
            height: 8.0,
            blocked: vec![],
        };
        let frames: Vec<Frame> = (0..30).map(|_| frame()).collect();
        let svg = render_svg(&arena, &frames, 12);
        assert!(svg.starts_with("<svg"));
        assert_eq!(svg.matches("<g transform").count(), 12);
        assert_eq!(svg.matches("<circle").count(), 24);
        assert_eq!(sample_frames(30, 12).last(), Some(&29));
    }
}
