//! Scripted baselines for the football scenarios: a sanity scale for learned policies.

use super::actions::{nearest_direction_action, RELEASE_DIRECTION, SHORT_PASS, SHOT, SPRINT};
use super::env::FootballEnv;
use super::game::Side;
use super::pitch::{dist, sub, HALF_LENGTH};

/// Distance to the goal centre from which the carrier shoots (about the edge of the box).
pub const SHOOTING_DISTANCE: f32 = 18.0;

/// What a scripted team does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FootballScript {
    /// Everyone sprints at goal; the carrier shoots from the edge of the box.
    RunAndShoot,
    /// The carrier first passes to a teammate, then as `RunAndShoot`.
    PassThenShoot,
}

/// Writes one action per agent. `passed` tracks whether the first pass was made.
pub fn scripted_actions(
    env: &FootballEnv,
    script: FootballScript,
    passed: &mut bool,
    out: &mut [usize],
) {
    let g = env.game();
    let goal = [HALF_LENGTH, 0.0];
    for (agent, action) in out.iter_mut().enumerate() {
        let idx = g.agents[agent];
        let p = &g.left[idx];
        let has_ball = g.owner == Some((Side::Left, idx));
        *action = if !p.sprint {
            SPRINT
        } else if has_ball && script == FootballScript::PassThenShoot && !*passed {
            *passed = true;
            SHORT_PASS
        } else if has_ball && dist(p.pos, goal) < SHOOTING_DISTANCE {
            SHOT
        } else if has_ball {
            nearest_direction_action(sub(goal, p.pos))
        } else {
            // Without the ball: the intended receiver (or, for a loose ball, the nearest
            // agent) goes to the ball; everyone else makes a run at goal.
            let loose = g.owner.is_none() && g.pass_receiver.is_none();
            let nearest = g.agents.iter().copied().min_by(|&a, &b| {
                dist(g.left[a].pos, g.ball.pos).total_cmp(&dist(g.left[b].pos, g.ball.pos))
            });
            let chase =
                g.pass_receiver == Some((Side::Left, idx)) || (loose && nearest == Some(idx));
            let target = if chase {
                g.ball.pos
            } else {
                [goal[0] - 10.0, p.pos[1] * 0.7]
            };
            if !chase && dist(target, p.pos) < 2.0 {
                RELEASE_DIRECTION
            } else {
                nearest_direction_action(sub(target, p.pos))
            }
        };
    }
}
