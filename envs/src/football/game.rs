//! One football match: players, ball, possession, kicks and the built-in AI, advanced in
//! 0.1 s env steps of ten 10 ms physics frames.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::actions::{Action, DIRECTIONS};
use super::ball::{Ball, BALL_RADIUS};
use super::pitch::*;
use super::scenario::{FootballScenario, Role};

/// Sprint speed (`sprintVelocity`).
pub const SPRINT_SPEED: f32 = 8.0;
/// Run speed: a direction held with no modifier (`walkVelocity`).
pub const RUN_SPEED: f32 = 5.0;
/// Dribble speed (`dribbleVelocity`).
pub const DRIBBLE_SPEED: f32 = 3.5;
/// Speed factor while on the ball (GRF: ×0.92 while touching the ball).
pub const ON_BALL_FACTOR: f32 = 0.92;
/// Acceleration (`accelPower`, m/s²).
pub const ACCELERATION: f32 = 11.0;
/// Default top speed of a built-in AI player: the engine's cap `8·(0.9 + 0.1·stat)` at a
/// typical stat of 0.5.
pub const AI_TOP_SPEED: f32 = 7.6;
/// A pass or shot pressed without the ball waits this many steps (2000 ms) for it.
pub const KICK_BUFFER_STEPS: u8 = 20;
/// Relative ball speed up to which a player traps the ball (see `update_possession`).
pub const TRAP_RELATIVE_SPEED: f32 = 12.0;
/// Steps between a kick press and the ball leaving the foot (GRF: ≥ 80 ms of animation).
pub const KICK_LATENCY_STEPS: u8 = 1;

/// Which team.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The learner's team, attacking +x.
    Left,
    /// The opponents, defending the goal at +55 m.
    Right,
}

/// A kick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kick {
    /// Ground pass to the best-rated teammate.
    Short,
    /// Ground through-ball: the target is pushed 20% of the distance ahead.
    Long,
    /// Lofted pass that flies over defenders.
    High,
    /// Shot at goal.
    Shot,
}

/// One player.
#[derive(Debug, Clone, PartialEq)]
pub struct Player {
    /// Formation role.
    pub role: Role,
    /// Position (m).
    pub pos: [f32; 2],
    /// Velocity (m/s).
    pub vel: [f32; 2],
    /// Unit facing direction.
    pub facing: [f32; 2],
    /// Sticky direction, if held.
    pub dir: Option<[f32; 2]>,
    /// Sticky sprint.
    pub sprint: bool,
    /// Sticky dribble.
    pub dribble: bool,
    /// A buffered kick and the steps since it was pressed.
    pub pending: Option<(Kick, u8)>,
    /// Steps left on the ground after a slide.
    pub down_steps: u8,
    /// Where the built-in AI wants to go this step, and how fast.
    pub ai_target: Option<([f32; 2], f32)>,
    /// Top speed of a built-in AI player, drawn per episode (see [`Match::new`]).
    pub top_speed: f32,
}

impl Player {
    fn new(role: Role, pos: [f32; 2], facing: [f32; 2]) -> Self {
        Self {
            role,
            pos,
            vel: [0.0; 2],
            facing,
            dir: None,
            sprint: false,
            dribble: false,
            pending: None,
            down_steps: 0,
            ai_target: None,
            top_speed: AI_TOP_SPEED,
        }
    }
}

/// How an env step ended, if it did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// The left team scored.
    LeftGoal,
    /// The right team scored.
    RightGoal,
    /// The ball left the pitch.
    OutOfPlay,
    /// The right team gained possession (tackle, interception, keeper).
    PossessionChange,
    /// The ball or a controlled player crossed into the left half (x < 0; pymarl wrappers).
    OwnHalf,
}

/// What the AI saw one step ago (GRF's ≈ 100 ms reaction delay).
#[derive(Debug, Clone)]
struct Snapshot {
    ball: Ball,
    owner: Option<(Side, usize)>,
    left_pos: Vec<[f32; 2]>,
    left_vel: Vec<[f32; 2]>,
}

/// The match state.
#[derive(Debug, Clone)]
pub struct Match {
    /// Left team; agents are the indices in `agents`.
    pub left: Vec<Player>,
    /// Right team.
    pub right: Vec<Player>,
    /// The ball.
    pub ball: Ball,
    /// Current owner, if any.
    pub owner: Option<(Side, usize)>,
    /// The team that owned the ball last (persists while the ball is free).
    pub last_owner_side: Option<Side>,
    /// Left-team indices of the agent-controlled players.
    pub agents: Vec<usize>,
    /// Intended receiver of the ball in flight (gets GRF's auto-trap).
    pub pass_receiver: Option<(Side, usize)>,
    /// The player who kicked the ball last and the frames since (no instant re-trap).
    last_kick: Option<((Side, usize), u32)>,
    /// The keeper has had its one save attempt on the current shot.
    keeper_tried: bool,
    seen: Snapshot,
}

/// Presses a kick button: holding the same button again keeps the wind-up already done.
fn press(p: &mut Player, kick: Kick) {
    if p.pending.map(|(k, _)| k) != Some(kick) {
        p.pending = Some((kick, 0));
    }
}

/// Ground-pass power → speed (GRF `AI_GetPass`): `36·((min(d/60, 1))^1.4·1.8 + 0.3)`,
/// capped at 30 m/s.
pub fn ground_pass_speed(distance: f32) -> f32 {
    let power = (distance / 60.0).min(1.0).powf(1.4) * 1.8;
    (36.0 * (power + 0.3)).min(30.0)
}

impl Match {
    /// Kick-off positions of `scenario`. GRF is not deterministic (`deterministic = False`:
    /// a fresh engine seed per episode); our stand-in is a per-episode top speed for each
    /// built-in AI player, uniform over the engine's cap `8·(0.9 + 0.1·stat)` for stats in
    /// [0, 1], i.e. 7.2–8.0 m/s.
    pub fn new(scenario: &FootballScenario, rng: &mut ChaCha8Rng) -> Self {
        let left: Vec<Player> = scenario
            .left
            .iter()
            .map(|&(role, pos)| Player::new(role, pos, [1.0, 0.0]))
            .collect();
        let mut right: Vec<Player> = scenario
            .right
            .iter()
            .map(|&(role, pos)| Player::new(role, pos, [-1.0, 0.0]))
            .collect();
        for p in right.iter_mut() {
            p.top_speed = rng.random_range(7.2..8.0);
        }
        let ball = Ball::at_rest(scenario.ball);
        let seen = Snapshot {
            ball,
            owner: None,
            left_pos: left.iter().map(|p| p.pos).collect(),
            left_vel: left.iter().map(|p| p.vel).collect(),
        };
        let mut m = Self {
            left,
            right,
            ball,
            owner: None,
            last_owner_side: None,
            agents: scenario.agent_players(),
            pass_receiver: None,
            last_kick: None,
            keeper_tried: false,
            seen,
        };
        m.update_possession();
        m.seen.owner = m.owner;
        m
    }

    fn player(&self, side: Side, i: usize) -> &Player {
        match side {
            Side::Left => &self.left[i],
            Side::Right => &self.right[i],
        }
    }

    fn player_mut(&mut self, side: Side, i: usize) -> &mut Player {
        match side {
            Side::Left => &mut self.left[i],
            Side::Right => &mut self.right[i],
        }
    }

    /// Applies agent `agent`'s action to its sticky controls.
    pub fn apply_action(&mut self, agent: usize, action: Action) {
        let idx = self.agents[agent];
        let p = &mut self.left[idx];
        match action {
            Action::Idle => {}
            Action::Move(d) => p.dir = Some(DIRECTIONS[d]),
            Action::ReleaseDirection => p.dir = None,
            Action::Sprint => p.sprint = true,
            Action::ReleaseSprint => p.sprint = false,
            Action::Dribble => p.dribble = true,
            Action::ReleaseDribble => p.dribble = false,
            Action::ShortPass => press(p, Kick::Short),
            Action::LongPass => press(p, Kick::Long),
            Action::HighPass => press(p, Kick::High),
            Action::Shot => press(p, Kick::Shot),
            Action::Sliding => {
                if p.down_steps == 0 {
                    // A lunge along the facing direction; the player is down for 0.5 s.
                    p.vel = [p.facing[0] * 6.0, p.facing[1] * 6.0];
                    p.down_steps = 5;
                }
            }
        }
    }

    /// Advances one env step. Returns how the episode ended, if it did.
    pub fn step(&mut self, rng: &mut ChaCha8Rng) -> Option<Ending> {
        self.execute_kicks(rng);
        self.plan_ai();
        let view = Snapshot {
            ball: self.ball,
            owner: self.owner,
            left_pos: self.left.iter().map(|p| p.pos).collect(),
            left_vel: self.left.iter().map(|p| p.vel).collect(),
        };
        self.seen = view;
        for _ in 0..FRAMES_PER_STEP {
            self.move_players();
            if let Some(end) = self.move_ball(rng) {
                return Some(end);
            }
        }
        for p in self.left.iter_mut().chain(self.right.iter_mut()) {
            p.down_steps = p.down_steps.saturating_sub(1);
            if let Some((_, age)) = &mut p.pending {
                *age += 1;
                if *age > KICK_BUFFER_STEPS {
                    p.pending = None;
                }
            }
        }
        if let Some(end) = self.tackles(rng) {
            return Some(end);
        }
        if self.ball.pos[0] < 0.0 || self.agents.iter().any(|&i| self.left[i].pos[0] < 0.0) {
            return Some(Ending::OwnHalf);
        }
        None
    }

    fn execute_kicks(&mut self, rng: &mut ChaCha8Rng) {
        let Some((Side::Left, owner)) = self.owner else {
            return;
        };
        let Some((kick, age)) = self.left[owner].pending else {
            return;
        };
        if age < KICK_LATENCY_STEPS {
            return;
        }
        self.left[owner].pending = None;
        let p = self.left[owner].clone();
        let input = p.dir.unwrap_or(p.facing);
        match kick {
            Kick::Shot => self.shoot(&p, input, rng),
            _ => self.pass(owner, kick, input),
        }
        self.owner = None;
        self.last_kick = Some(((Side::Left, owner), 0));
        self.keeper_tried = false;
    }

    /// GRF's auto-pass: the receiver minimises `0.8·(|pred − manual|/70)^0.8 + |angle|/π`
    /// with the manual target 9 m along the input direction (a one-step press).
    fn pass(&mut self, owner: usize, kick: Kick, input: [f32; 2]) {
        let p = &self.left[owner];
        let manual = add_scaled(p.pos, input, 9.0);
        let mut best: Option<(f32, usize, [f32; 2])> = None;
        for &mate in &self.agents {
            if mate == owner {
                continue;
            }
            let q = &self.left[mate];
            let pred = add_scaled(q.pos, q.vel, 0.5);
            let to = sub(pred, p.pos);
            let cos = (to[0] * input[0] + to[1] * input[1]) / (norm(to) * norm(input)).max(1e-6);
            let angle = cos.clamp(-1.0, 1.0).acos();
            let rating = 0.8 * (dist(pred, manual) / 70.0).powf(0.8) + angle / std::f32::consts::PI;
            if best.is_none_or(|(r, _, _)| rating < r) {
                best = Some((rating, mate, pred));
            }
        }
        let Some((_, receiver, pred)) = best else {
            // Nobody to pass to: a kick along the input direction.
            self.ball.vel = [input[0] * 15.0, input[1] * 15.0];
            self.ball.vz = 0.0;
            return;
        };
        let from = p.pos;
        let mut aim = pred;
        if kick == Kick::Long {
            let d = dist(pred, from);
            aim = add_scaled(pred, normalize(sub(pred, from)), 0.2 * d);
        }
        let d = dist(aim, from);
        let dir = normalize(sub(aim, from));
        if kick == Kick::High {
            // Our choice: a ballistic lob at tan θ = 0.4 that lands at the target (GRF's power
            // curve depends on animation factors the spec does not give).
            let sin2 = 2.0 * 0.4 / (1.0 + 0.16);
            let speed = (d * 9.81 / sin2).sqrt() * 1.05;
            let horizontal = speed / (1.16f32).sqrt();
            self.ball.vel = [dir[0] * horizontal, dir[1] * horizontal];
            self.ball.vz = 0.4 * horizontal;
        } else {
            let speed = ground_pass_speed(d);
            self.ball.vel = [dir[0] * speed, dir[1] * speed];
            self.ball.vz = 0.0;
        }
        self.ball.z = BALL_RADIUS;
        self.pass_receiver = Some((Side::Left, receiver));
    }

    /// GRF's shot: aimed at y = sideFactor·0.9·3.7 on the goal line, sideFactor from the
    /// angle between the input direction and the goal (clipped to ±90°); power
    /// `45·(0.7 + 0.3·√0.15)` ≈ 36.7 m/s times a body-direction factor; noise in direction,
    /// height and power grows with pressure from nearby defenders.
    fn shoot(&mut self, p: &Player, input: [f32; 2], rng: &mut ChaCha8Rng) {
        let to_goal = normalize(sub([HALF_LENGTH, 0.0], p.pos));
        let cross = to_goal[0] * input[1] - to_goal[1] * input[0];
        let dot = to_goal[0] * input[0] + to_goal[1] * input[1];
        let angle = cross
            .atan2(dot)
            .clamp(-std::f32::consts::FRAC_PI_2, std::f32::consts::FRAC_PI_2);
        let side = angle / std::f32::consts::FRAC_PI_2;
        let aim = [HALF_LENGTH, side * 0.9 * GOAL_HALF_WIDTH];
        let mut dir = normalize(sub(aim, p.pos));
        let facing_cos = p.facing[0] * dir[0] + p.facing[1] * dir[1];
        let body = (0.7 + 0.3 * facing_cos).clamp(0.4, 1.0);
        let pressure = self
            .right
            .iter()
            .filter(|d| d.role != Role::Goalkeeper)
            .map(|d| dist(d.pos, p.pos))
            .fold(f32::INFINITY, f32::min);
        // GRF's "difficulty factor": the error grows with the mismatch between the input
        // and the goal direction, with the body facing away, and under pressure.
        let distance = dist(p.pos, aim);
        let sigma = 0.02
            + 0.003 * (distance - 11.0).max(0.0)
            + 0.05 * side.abs()
            + 0.08 * (1.0 - facing_cos) / 2.0
            + if pressure < 3.0 { 0.03 } else { 0.0 };
        let (s, c) = (gaussian(rng) * sigma).sin_cos();
        dir = [dir[0] * c - dir[1] * s, dir[0] * s + dir[1] * c];
        let speed = 45.0 * (0.7 + 0.3 * 0.15f32.sqrt()) * body * rng.random_range(0.85..1.0);
        self.ball.vel = [dir[0] * speed, dir[1] * speed];
        self.ball.vz = rng.random_range(0.5..2.0) + 20.0 * sigma * rng.random::<f32>();
        self.ball.z = BALL_RADIUS + 0.01;
        self.pass_receiver = None;
    }

    /// Built-in AI targets, computed from what the AI saw one step ago.
    fn plan_ai(&mut self) {
        let seen = self.seen.clone();
        let ball = seen.ball.pos;
        let own_goal = [HALF_LENGTH, 0.0];
        // Where the carrier will be a moment from now (what a defender reads from the run).
        let carrier = match seen.owner {
            Some((Side::Left, i)) => Some(add_scaled(seen.left_pos[i], seen.left_vel[i], 0.3)),
            _ => None,
        };
        // The two right defenders nearest the carrier press it (hunt distance 20 m × 0.72
        // for difficulty 0.6).
        let mut pressers: Vec<(f32, usize)> = match carrier {
            Some(c) => (0..self.right.len())
                .filter(|&i| self.right[i].role == Role::Defender)
                .map(|i| (dist(self.right[i].pos, c), i))
                .filter(|&(d, _)| d < 14.4)
                .collect(),
            None => vec![],
        };
        pressers.sort_by(|a, b| a.0.total_cmp(&b.0));
        pressers.truncate(2);
        // A loose ball: the nearest right player (keeper included) goes for it.
        let chaser = if seen.owner.is_none() {
            (0..self.right.len()).min_by(|&a, &b| {
                dist(self.right[a].pos, ball).total_cmp(&dist(self.right[b].pos, ball))
            })
        } else {
            None
        };
        for i in 0..self.right.len() {
            let p = &self.right[i];
            if chaser == Some(i) && (p.role != Role::Goalkeeper || dist(p.pos, own_goal) < 20.0) {
                let target = add_scaled(ball, seen.ball.vel, 0.3);
                self.right[i].ai_target = Some((target, p.top_speed));
                continue;
            }
            if p.role == Role::Goalkeeper {
                self.right[i].ai_target =
                    Some(keeper_target(p.pos, &seen.ball, carrier, &self.right));
                continue;
            }
            let pressing = pressers.iter().any(|&(_, j)| j == i);
            let target = if let (Some(c), true) = (carrier, pressing) {
                // Close in on the ball once near; cut the carrier off from goal before that.
                if dist(p.pos, c) < 5.0 {
                    let lead = (dist(p.pos, ball) / p.top_speed).min(1.0);
                    add_scaled(ball, seen.ball.vel, lead)
                } else {
                    intercept_point(p.pos, c, own_goal)
                }
            } else if p.role == Role::Defender {
                // Hold shape: goal-side of the ball, shifted towards it.
                let home = self.right_home(i);
                [
                    home[0].max(ball[0] + 4.0).min(HALF_LENGTH - 6.0),
                    0.6 * home[1] + 0.4 * ball[1],
                ]
            } else {
                // Midfielders and forwards run back towards the ball and their goal.
                add_scaled(ball, sub(own_goal, ball), 0.3)
            };
            // Pressers sprint; everyone else moves at `distance·2.6` m/s, capped at sprint.
            let speed = if pressing {
                p.top_speed
            } else {
                (dist(target, p.pos) * 2.6).min(p.top_speed)
            };
            self.right[i].ai_target = Some((target, speed));
        }
        let agents = self.agents.clone();
        for i in 0..self.left.len() {
            if agents.contains(&i) {
                continue;
            }
            let p = &self.left[i];
            let target = if p.role == Role::Goalkeeper {
                [-HALF_LENGTH + 1.0, 0.0]
            } else {
                // Supporting teammates move up, staying behind the ball.
                [(ball[0] - 12.0).max(p.pos[0].min(ball[0] - 12.0)), p.pos[1]]
            };
            let speed = (dist(target, p.pos) * 2.6).min(RUN_SPEED);
            self.left[i].ai_target = Some((target, speed));
        }
    }

    fn right_home(&self, i: usize) -> [f32; 2] {
        // Defensive line depth for the goal-side defenders.
        let y = self.right[i].pos[1];
        [HALF_LENGTH - 22.0, y.clamp(-20.0, 20.0)]
    }

    fn move_players(&mut self) {
        let dt = FRAME_SECONDS;
        let owner = self.owner;
        let agents = &self.agents;
        for (side, team) in [(Side::Left, &mut self.left), (Side::Right, &mut self.right)] {
            for (i, p) in team.iter_mut().enumerate() {
                let on_ball = owner == Some((side, i));
                let desired = if p.down_steps > 0 {
                    // Sliding or getting up: decelerate only.
                    [0.0, 0.0]
                } else if side == Side::Left && agents.contains(&i) {
                    let speed = if p.sprint {
                        SPRINT_SPEED
                    } else if p.dribble {
                        DRIBBLE_SPEED
                    } else {
                        RUN_SPEED
                    } * if on_ball { ON_BALL_FACTOR } else { 1.0 };
                    p.dir.map_or([0.0, 0.0], |d| [d[0] * speed, d[1] * speed])
                } else {
                    match p.ai_target {
                        Some((t, speed)) if dist(t, p.pos) > 0.2 => {
                            let d = normalize(sub(t, p.pos));
                            let s = speed * if on_ball { ON_BALL_FACTOR } else { 1.0 };
                            [d[0] * s, d[1] * s]
                        }
                        _ => [0.0, 0.0],
                    }
                };
                let dv = sub(desired, p.vel);
                let max_dv = ACCELERATION * dt;
                let n = norm(dv);
                p.vel = if n > max_dv {
                    add_scaled(p.vel, dv, max_dv / n)
                } else {
                    desired
                };
                p.pos = add_scaled(p.pos, p.vel, dt);
                p.pos[0] = p.pos[0].clamp(-HALF_LENGTH - 3.0, HALF_LENGTH + 3.0);
                p.pos[1] = p.pos[1].clamp(-HALF_WIDTH - 3.0, HALF_WIDTH + 3.0);
                if norm(p.vel) > 0.5 {
                    p.facing = normalize(p.vel);
                } else if let (Some(d), true) = (p.dir, p.down_steps == 0) {
                    p.facing = d;
                }
            }
        }
    }

    fn move_ball(&mut self, rng: &mut ChaCha8Rng) -> Option<Ending> {
        if let Some((side, i)) = self.owner {
            let (pos, facing, vel) = {
                let p = self.player(side, i);
                (p.pos, p.facing, p.vel)
            };
            // The magnet: the ball stays at the carrier's feet, just ahead.
            self.ball.pos = add_scaled(pos, facing, 0.4);
            self.ball.vel = vel;
            self.ball.z = BALL_RADIUS;
            self.ball.vz = 0.0;
            return None;
        }
        let before = self.ball.pos;
        self.ball.integrate_frame();
        if let Some((_, frames)) = &mut self.last_kick {
            *frames += 1;
        }
        if let Some(end) = self.goal_or_out(before) {
            return Some(end);
        }
        if self.keeper_save(rng) {
            return Some(Ending::PossessionChange);
        }
        self.update_possession();
        match (self.last_owner_side, self.owner) {
            (Some(Side::Left), Some((Side::Right, _))) => Some(Ending::PossessionChange),
            _ => None,
        }
    }

    fn goal_or_out(&self, before: [f32; 2]) -> Option<Ending> {
        let b = &self.ball;
        for (line, ending) in [
            (HALF_LENGTH, Ending::LeftGoal),
            (-HALF_LENGTH, Ending::RightGoal),
        ] {
            let crossed = (before[0] - line).signum() != (b.pos[0] - line).signum();
            if crossed {
                let t = (line - before[0]) / (b.pos[0] - before[0]);
                let y = before[1] + t * (b.pos[1] - before[1]);
                return Some(if y.abs() < GOAL_HALF_WIDTH && b.z < GOAL_HEIGHT {
                    ending
                } else {
                    Ending::OutOfPlay
                });
            }
        }
        (b.pos[1].abs() > HALF_WIDTH).then_some(Ending::OutOfPlay)
    }

    /// The right keeper's one save attempt per shot: a ball below the bar that comes within
    /// its dive reach is caught with probability 0.95 within 1 m, else 0.75. The reach grows
    /// with the time since the kick, `min(1 + 3·t, 3.2)` m, standing in for GRF's diving
    /// animations: long shots give the keeper time, close ones do not.
    fn keeper_save(&mut self, rng: &mut ChaCha8Rng) -> bool {
        if self.keeper_tried || self.ball.speed() < 8.0 || self.ball.z > GOAL_HEIGHT {
            return false;
        }
        let Some(k) = self
            .right
            .iter()
            .position(|p| p.role == Role::Goalkeeper && p.down_steps == 0)
        else {
            return false;
        };
        let d = dist(self.right[k].pos, self.ball.pos);
        let flight = self
            .last_kick
            .map_or(0.0, |(_, frames)| frames as f32 * FRAME_SECONDS);
        if d > (1.0 + 3.0 * flight).min(3.2) {
            return false;
        }
        self.keeper_tried = true;
        let p = if d < 1.0 { 0.95 } else { 0.75 };
        if rng.random::<f32>() < p {
            self.owner = Some((Side::Right, k));
            return true;
        }
        false
    }

    /// GRF's possession rule: the ball within 1 m of `pos + 0.05·vel + 0.1·facing` and below
    /// 0.5 m. GRF also asks for a relative speed under 6 m/s but then lets controlled players
    /// trap and interfere automatically (animations that slow the player down); a point-mass
    /// model has no such animations, so a player controls the ball when either the relative
    /// speed or the ball's own speed is under 12 m/s (a receiver may run towards the ball).
    fn update_possession(&mut self) {
        if self.owner.is_some() || self.ball.z >= 0.5 {
            return;
        }
        let mut best: Option<(f32, Side, usize)> = None;
        for (side, team) in [(Side::Left, &self.left), (Side::Right, &self.right)] {
            for (i, p) in team.iter().enumerate() {
                if p.down_steps > 0 {
                    continue;
                }
                if let Some((who, frames)) = self.last_kick {
                    if who == (side, i) && frames < 30 {
                        continue;
                    }
                }
                let reach_point = add_scaled(add_scaled(p.pos, p.vel, 0.05), p.facing, 0.1);
                let d = dist(self.ball.pos, reach_point);
                if d >= 1.0 {
                    continue;
                }
                let rel = norm(sub(self.ball.vel, p.vel));
                if (rel < TRAP_RELATIVE_SPEED || self.ball.speed() < TRAP_RELATIVE_SPEED)
                    && best.is_none_or(|(bd, _, _)| d < bd)
                {
                    best = Some((d, side, i));
                }
            }
        }
        if let Some((_, side, i)) = best {
            self.owner = Some((side, i));
            self.pass_receiver = None;
            // The right side is recorded by the possession-change check in `move_ball`.
            if side == Side::Left {
                self.last_owner_side = Some(Side::Left);
            }
            let p = self.player_mut(side, i);
            p.pending = p.pending.filter(|_| side == Side::Left);
        }
    }

    /// Standing tackles (within 1 m of the ball, 25% per step, 12.5% against a dribbler),
    /// sliding tackles (ball 0.7–1.6 m away, tried 20% of steps, 50% success, else the slider
    /// is down for 1 s) by right outfield players, and the keeper smothering a ball within 1 m
    /// (40% per step), all on the left carrier.
    fn tackles(&mut self, rng: &mut ChaCha8Rng) -> Option<Ending> {
        let Some((Side::Left, carrier)) = self.owner else {
            return None;
        };
        let dribbling = self.left[carrier].dribble;
        for i in 0..self.right.len() {
            let p = &self.right[i];
            if p.down_steps > 0 {
                continue;
            }
            let d = dist(p.pos, self.ball.pos);
            let won = if p.role == Role::Goalkeeper {
                // The keeper smothers a ball at its feet.
                d < 1.0 && rng.random::<f32>() < 0.4
            } else if d < 1.0 {
                rng.random::<f32>() < if dribbling { 0.125 } else { 0.25 }
            } else if (0.7..1.6).contains(&d) && rng.random::<f32>() < 0.2 {
                let ok = rng.random::<f32>() < if dribbling { 0.35 } else { 0.5 };
                if !ok {
                    self.right[i].down_steps = 10;
                }
                ok
            } else {
                false
            };
            if won {
                self.owner = Some((Side::Right, i));
                return Some(Ending::PossessionChange);
            }
        }
        None
    }
}

/// Keeper positioning (GRF `goalie_default`): ball bound for goal → sprint to where the ball
/// will pass the keeper's own depth (at least 0.4 m off the line); ball in its half → on the line from goal to ball, at
/// `max(0.7, 0.3·distance)` m out (1.0·distance, "come out", when the carrier is nearer the
/// goal than every defender, up to the carrier); otherwise 10 m out.
fn keeper_target(
    keeper: [f32; 2],
    ball: &Ball,
    carrier: Option<[f32; 2]>,
    team: &[Player],
) -> ([f32; 2], f32) {
    let goal = [HALF_LENGTH, 0.0];
    if ball.vel[0] > 5.0 {
        let t_line = (HALF_LENGTH - ball.pos[0]) / ball.vel[0];
        let y_line = ball.pos[1] + ball.vel[1] * t_line;
        if t_line < 2.0 && y_line.abs() < GOAL_HALF_WIDTH + 1.0 {
            let depth = keeper[0].max(ball.pos[0]).min(HALF_LENGTH - 0.4);
            let t = (depth - ball.pos[0]) / ball.vel[0];
            return ([depth, ball.pos[1] + ball.vel[1] * t], SPRINT_SPEED);
        }
    }
    if ball.pos[0] <= 0.0 {
        return ([HALF_LENGTH - 10.0, 0.0], RUN_SPEED);
    }
    let predicted = add_scaled(ball.pos, ball.vel, 0.6);
    let to_ball = sub(predicted, goal);
    let d = norm(to_ball);
    let come_out = carrier.is_some_and(|c| {
        let dc = dist(c, goal);
        team.iter()
            .filter(|p| p.role != Role::Goalkeeper)
            .all(|p| dist(p.pos, goal) > dc)
    }) && d < 20.0;
    let out = if come_out {
        d
    } else {
        (0.3 * d).clamp(0.7, 10.0)
    };
    (add_scaled(goal, normalize(to_ball), out), SPRINT_SPEED)
}

/// The point on the carrier→goal line equidistant from the defender and the carrier
/// (GRF `GetDefendPosition`); the carrier itself when the defender is not goal-side.
fn intercept_point(defender: [f32; 2], carrier: [f32; 2], goal: [f32; 2]) -> [f32; 2] {
    let to_goal = sub(goal, carrier);
    let length = norm(to_goal);
    let u = normalize(to_goal);
    let d = sub(defender, carrier);
    let along = d[0] * u[0] + d[1] * u[1];
    if along <= 0.5 {
        return carrier;
    }
    let t = ((d[0] * d[0] + d[1] * d[1]) / (2.0 * along)).min(length);
    add_scaled(carrier, u, t)
}

/// A standard normal draw (Box–Muller).
fn gaussian(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos()
}
