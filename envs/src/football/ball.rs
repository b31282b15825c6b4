//! Ball physics (GRF `onthepitch/ball.cpp`, integrated per 10 ms frame): gravity, air drag
//! `v −= 0.015·|v|·v·dt`, ground friction `|v| −= (0.04·|v|² + 1.6)·dt` while rolling, and
//! bounces with coefficient 0.62 and a linear loss of 0.06.

use super::pitch::FRAME_SECONDS;

/// Ball radius (a ball at rest has z = radius).
pub const BALL_RADIUS: f32 = 0.11;
const GRAVITY: f32 = 9.81;
const AIR_DRAG: f32 = 0.015;
const GROUND_QUADRATIC: f32 = 0.04;
const GROUND_LINEAR: f32 = 1.6;
const BOUNCE: f32 = 0.62;
const BOUNCE_LOSS: f32 = 0.06;

/// The ball: position (metres, z up) and velocity (m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ball {
    /// Position x, y (pitch plane).
    pub pos: [f32; 2],
    /// Height of the centre.
    pub z: f32,
    /// Velocity in the plane.
    pub vel: [f32; 2],
    /// Vertical velocity.
    pub vz: f32,
}

impl Ball {
    /// A ball at rest on the grass.
    pub fn at_rest(pos: [f32; 2]) -> Self {
        Self {
            pos,
            z: BALL_RADIUS,
            vel: [0.0; 2],
            vz: 0.0,
        }
    }

    /// True while the ball is on (or bouncing within a centimetre of) the grass.
    pub fn on_ground(&self) -> bool {
        self.z <= BALL_RADIUS + 0.01 && self.vz.abs() < 0.5
    }

    /// Planar speed.
    pub fn speed(&self) -> f32 {
        (self.vel[0] * self.vel[0] + self.vel[1] * self.vel[1]).sqrt()
    }

    /// Advances a free ball by one physics frame.
    pub fn integrate_frame(&mut self) {
        let dt = FRAME_SECONDS;
        let speed3 = (self.vel[0].powi(2) + self.vel[1].powi(2) + self.vz.powi(2)).sqrt();
        // Air drag on all components.
        let drag = (1.0 - AIR_DRAG * speed3 * dt).max(0.0);
        self.vel = [self.vel[0] * drag, self.vel[1] * drag];
        self.vz *= drag;
        if self.on_ground() {
            self.z = BALL_RADIUS;
            self.vz = 0.0;
            let speed = self.speed();
            if speed > 0.0 {
                let new_speed =
                    (speed - (GROUND_QUADRATIC * speed * speed + GROUND_LINEAR) * dt).max(0.0);
                let k = new_speed / speed;
                self.vel = [self.vel[0] * k, self.vel[1] * k];
            }
        } else {
            self.vz -= GRAVITY * dt;
            self.z += self.vz * dt;
            if self.z < BALL_RADIUS {
                self.z = BALL_RADIUS;
                self.vz = (-self.vz * BOUNCE - BOUNCE_LOSS).max(0.0);
            }
        }
        self.pos = [
            self.pos[0] + self.vel[0] * dt,
            self.pos[1] + self.vel[1] * dt,
        ];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn roll(speed: f32) -> (f32, f32) {
        let mut b = Ball::at_rest([0.0, 0.0]);
        b.vel = [speed, 0.0];
        let mut frames = 0;
        while b.speed() > 0.0 && frames < 100_000 {
            b.integrate_frame();
            frames += 1;
        }
        (b.pos[0], frames as f32 * FRAME_SECONDS)
    }

    #[test]
    fn rolling_distances_match_the_spec_table() {
        // Spec (derived from ball.cpp): 10 m/s → ≈13.5 m in ≈3.6 s; 20 → ≈24 m, ≈4.4 s;
        // 30 → ≈31 m, ≈4.7 s.
        for (v, d, t) in [(10.0, 13.5, 3.6), (20.0, 24.0, 4.4), (30.0, 31.0, 4.7)] {
            let (dist, time) = roll(v);
            assert!((dist - d).abs() < 1.5, "{v} m/s rolled {dist} m");
            assert!((time - t).abs() < 0.4, "{v} m/s stopped after {time} s");
        }
    }

    #[test]
    fn a_lofted_ball_lands_and_bounces_lower() {
        let mut b = Ball::at_rest([0.0, 0.0]);
        b.vel = [15.0, 0.0];
        b.vz = 8.0;
        let mut peak = 0.0f32;
        for _ in 0..300 {
            b.integrate_frame();
            peak = peak.max(b.z);
        }
        assert!(peak > 2.5 && peak < 3.5, "peak {peak}");
        assert!(b.z < 1.0);
    }
}
