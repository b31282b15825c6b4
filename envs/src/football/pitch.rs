//! Pitch geometry, time, and GRF's anisotropic env coordinates.
//!
//! The simulator works in metres (engine frame: x towards the right goal, y towards the
//! "top" touchline). Observations use GRF's env coordinates: `x_env = x / 54.4`,
//! `y_env = y / −83.6` (one env unit of x is 54.4 m, of y 83.6 m; the y sign flips).

/// Half length of the pitch (goal line at ±55 m).
pub const HALF_LENGTH: f32 = 55.0;
/// Half width of the pitch (touchlines at ±36 m).
pub const HALF_WIDTH: f32 = 36.0;
/// Half width of the goal mouth.
pub const GOAL_HALF_WIDTH: f32 = 3.7;
/// Height of the crossbar.
pub const GOAL_HEIGHT: f32 = 2.5;
/// `X_FIELD_SCALE`.
pub const X_SCALE: f32 = 54.4;
/// `Y_FIELD_SCALE` (negative: env +y is the bottom touchline).
pub const Y_SCALE: f32 = -83.6;
/// Seconds per env step (10 physics frames of 10 ms).
pub const STEP_SECONDS: f32 = 0.1;
/// Physics frames per env step.
pub const FRAMES_PER_STEP: usize = 10;
/// Seconds per physics frame.
pub const FRAME_SECONDS: f32 = STEP_SECONDS / FRAMES_PER_STEP as f32;

/// Metres → env coordinates.
pub fn to_env(p: [f32; 2]) -> [f32; 2] {
    [p[0] / X_SCALE, p[1] / Y_SCALE]
}

/// A velocity in m/s → GRF's observed direction (env units per step).
pub fn velocity_to_env(v: [f32; 2]) -> [f32; 2] {
    [v[0] * STEP_SECONDS / X_SCALE, v[1] * STEP_SECONDS / Y_SCALE]
}

/// Env coordinates of a left-team scenario entry → metres (GRF places left players at about
/// `(1.011·x, 1.016·y)` in env units).
pub fn left_entry_to_metres(p: [f32; 2]) -> [f32; 2] {
    [p[0] * HALF_LENGTH, p[1] * 1.016 * Y_SCALE]
}

/// A right-team scenario entry (given from the right team's own perspective) → metres: it
/// appears at about `(−x, −y)` in env units.
pub fn right_entry_to_metres(p: [f32; 2]) -> [f32; 2] {
    [-p[0] * HALF_LENGTH, -p[1] * 1.016 * Y_SCALE]
}

/// A ball position in env units → metres (`SetBallPosition` scales exactly).
pub fn ball_entry_to_metres(p: [f32; 2]) -> [f32; 2] {
    [p[0] * X_SCALE, p[1] * Y_SCALE]
}

/// Length of a 2-vector.
pub fn norm(v: [f32; 2]) -> f32 {
    (v[0] * v[0] + v[1] * v[1]).sqrt()
}

/// `a − b`.
pub fn sub(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

/// `a + s·b`.
pub fn add_scaled(a: [f32; 2], b: [f32; 2], s: f32) -> [f32; 2] {
    [a[0] + s * b[0], a[1] + s * b[1]]
}

/// `v / |v|`, or zero for a zero vector.
pub fn normalize(v: [f32; 2]) -> [f32; 2] {
    let n = norm(v);
    if n > 1e-9 {
        [v[0] / n, v[1] / n]
    } else {
        [0.0, 0.0]
    }
}

/// Distance between two points.
pub fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    norm(sub(a, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_coordinates_are_anisotropic_and_flip_y() {
        assert_eq!(to_env([54.4, 0.0]), [1.0, 0.0]);
        assert_eq!(to_env([0.0, 83.6]), [0.0, -1.0]);
        // Sprint speed 8 m/s: 0.0147 env-x and 0.0096 env-y per step (spec table).
        let d = velocity_to_env([8.0, 8.0]);
        assert!((d[0] - 0.0147).abs() < 1e-4 && (d[1] + 0.0096).abs() < 1e-4);
        // The sideline is at ≈ ±0.431 env-y, the goal line at ≈ 1.011 env-x.
        assert!((to_env([HALF_LENGTH, HALF_WIDTH])[0] - 1.011).abs() < 1e-3);
        assert!((to_env([0.0, HALF_WIDTH])[1] + 0.431).abs() < 1e-3);
    }
}
