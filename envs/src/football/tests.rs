//! Scenario tests of the football simulator.

use super::actions::{RIGHT, SHORT_PASS, SHOT, SPRINT};
use super::env::{FootballEnv, FootballReward};
use super::game::{ground_pass_speed, Side, RUN_SPEED, SPRINT_SPEED};
use super::pitch::{dist, HALF_LENGTH};
use super::scenario::FootballScenario;
use crate::env::MultiAgentEnv;

const THREE_VS_ONE: &str = "academy_3_vs_1_with_keeper";

fn env(name: &str) -> FootballEnv {
    let mut e = FootballEnv::new(FootballScenario::by_name(name).unwrap());
    e.reset(0);
    e
}

/// Moves every right player (keeper included) to the far corner and keeps them down there.
fn clear_defence(e: &mut FootballEnv) {
    for p in e.game_mut().right.iter_mut() {
        p.pos = [HALF_LENGTH - 1.0, 34.0];
        p.down_steps = u8::MAX;
    }
}

/// Steps with all agents idle until the episode ends; returns (steps, last step).
fn idle_until_done(e: &mut FootballEnv, max: usize) -> (usize, crate::env::Step) {
    let n = e.info().n_agents;
    for t in 1..=max {
        let s = e.step(&vec![0; n]).unwrap();
        if s.done() {
            return (t, s);
        }
    }
    panic!("no ending within {max} steps");
}

#[test]
fn a_pass_reaches_the_intended_receiver_at_the_right_speed() {
    let mut e = env(THREE_VS_ONE);
    clear_defence(&mut e);
    let from = e.game().left[1].pos;
    let to = e.game().left[2].pos;
    // Press pass (default facing +x; receiver 2 is the best-rated teammate to the right).
    e.step(&[SHORT_PASS, 0, 0]).unwrap();
    e.step(&[0, 0, 0]).unwrap();
    let g = e.game();
    assert_eq!(g.owner, None);
    assert_eq!(
        g.pass_receiver.map(|(_, i)| i).map(|i| i == 2 || i == 3),
        Some(true)
    );
    let receiver = g.pass_receiver.unwrap().1;
    let target = if receiver == 2 {
        to
    } else {
        e.game().left[3].pos
    };
    // GRF's speed for the distance: 36·((d/60)^1.4·1.8 + 0.3), e.g. ≈ 22 m/s for 17 m,
    // less the friction of one step.
    let expected = ground_pass_speed(dist(from, target));
    let speed = g.ball.speed();
    assert!(
        speed < expected && speed > expected - 3.0,
        "{speed} vs {expected}"
    );
    assert!((16.0..=25.0).contains(&expected));
    for _ in 0..30 {
        if e.game().owner.is_some() {
            break;
        }
        e.step(&[0, 0, 0]).unwrap();
    }
    assert_eq!(e.game().owner, Some((Side::Left, receiver)));
}

#[test]
fn ground_pass_speeds_follow_grf() {
    assert!((ground_pass_speed(10.0) - 16.07).abs() < 0.1);
    assert!((ground_pass_speed(20.0) - 24.7).abs() < 0.2);
    assert_eq!(ground_pass_speed(40.0), 30.0);
}

#[test]
fn a_shot_from_the_edge_of_the_box_with_no_defender_scores() {
    let mut goals = 0;
    for seed in 0..20 {
        let mut e = env(THREE_VS_ONE);
        e.reset(seed);
        clear_defence(&mut e);
        let g = e.game_mut();
        g.left[1].pos = [HALF_LENGTH - 16.5, 0.0];
        g.ball.pos = [HALF_LENGTH - 16.1, 0.0];
        e.step(&[SHOT, 0, 0]).unwrap();
        let (_, s) = idle_until_done(&mut e, 30);
        if s.info.battle_won {
            assert_eq!(s.reward, 100.0);
            assert!(s.terminated);
            goals += 1;
        }
    }
    assert!(goals >= 19, "{goals}/20 scored");
}

#[test]
fn a_tackle_ends_the_episode_with_minus_one() {
    let mut e = env(THREE_VS_ONE);
    // Put the defender on the ball.
    let ball = e.game().ball.pos;
    e.game_mut().right[1].pos = [ball[0] + 0.3, ball[1]];
    let (_, s) = idle_until_done(&mut e, 50);
    assert!(s.terminated && !s.truncated && !s.info.battle_won);
    assert_eq!(s.reward, -1.0);
    assert_eq!(e.game().owner.map(|(side, _)| side), Some(Side::Right));
}

#[test]
fn out_of_play_ends_the_episode_with_minus_one() {
    let mut e = env(THREE_VS_ONE);
    clear_defence(&mut e);
    let g = e.game_mut();
    g.owner = None;
    g.ball.pos = [40.0, -33.0];
    g.ball.vel = [0.0, -20.0];
    let (t, s) = idle_until_done(&mut e, 10);
    assert!(t <= 2 && s.terminated && s.reward == -1.0);
}

#[test]
fn crossing_into_the_own_half_ends_the_episode() {
    let mut e = env("academy_counterattack_easy");
    let agent = e.game().agents[0];
    e.game_mut().left[agent].pos = [0.2, -10.0];
    e.game_mut().left[agent].vel = [-5.0, 0.0];
    let (t, s) = idle_until_done(&mut e, 5);
    assert_eq!(t, 1);
    assert!(s.terminated && s.reward == -1.0);
}

#[test]
fn the_time_limit_is_150_steps() {
    let mut e = env(THREE_VS_ONE);
    clear_defence(&mut e);
    let (t, s) = idle_until_done(&mut e, 200);
    assert_eq!(t, 150);
    assert!(s.truncated && !s.terminated && s.reward == -1.0);
}

#[test]
fn sprint_and_run_speeds_per_step_match_grf() {
    for (sprint, speed) in [(true, SPRINT_SPEED), (false, RUN_SPEED)] {
        let mut e = env(THREE_VS_ONE);
        clear_defence(&mut e);
        if sprint {
            e.step(&[0, SPRINT, 0]).unwrap();
        }
        let mut last = e.game().left[2].pos;
        let mut moved = 0.0;
        for _ in 0..20 {
            e.step(&[0, RIGHT, 0]).unwrap();
            let now = e.game().left[2].pos;
            moved = dist(now, last);
            last = now;
        }
        // 8 m/s and 5 m/s: 0.8 m and 0.5 m per 0.1 s step once at speed.
        assert!(
            (moved - speed * 0.1).abs() < 1e-3,
            "sprint={sprint}: {moved} m/step"
        );
    }
}

#[test]
fn observations_follow_the_cds_layout() {
    let e = env(THREE_VS_ONE);
    let mut obs = vec![0.0; 26];
    e.obs_agent(0, &mut obs).unwrap();
    // Ego (left 1) at env (0.607, 0); teammate 2 relative at (+0.101, +0.203).
    assert!((obs[0] - 0.607).abs() < 0.01 && obs[1].abs() < 1e-6);
    assert!((obs[2] - 0.101).abs() < 0.01 && (obs[3] - 0.203).abs() < 0.01);
    // Ball relative (indices 2+4+2+4+4+4 = 20, 21), then z = 0.11.
    assert!((obs[20] - (0.62 - 0.607)).abs() < 0.01);
    assert!((obs[22] - 0.11).abs() < 1e-6);
    let mut state = vec![0.0; 26];
    e.state(&mut state).unwrap();
    assert!((state[0] - 0.607).abs() < 0.01);
    assert!((state[20] - 0.62).abs() < 1e-3);
}

#[test]
fn scoring_checkpoints_pay_seven_on_the_first_possessed_step() {
    let s = FootballScenario::by_name(THREE_VS_ONE).unwrap();
    let mut e = FootballEnv::with_reward(s, FootballReward::ScoringCheckpoints);
    e.reset(0);
    clear_defence(&mut e);
    let r = e.step(&[0, 0, 0]).unwrap().reward;
    // The ball starts at env distance 0.38 from goal: 7 checkpoints for the carrier.
    assert!((r - 0.7).abs() < 1e-5, "{r}");
    assert_eq!(e.step(&[0, 0, 0]).unwrap().reward, 0.0);
}

#[test]
fn replay_frames_list_the_controlled_players_first_in_agent_order() {
    use crate::replay::Render;
    for name in super::scenario::FOOTBALL_MAPS {
        let e = env(name);
        let frame = e.frame();
        let agents = e.game().agents.clone();
        let allies: Vec<_> = frame.sprites.iter().filter(|s| s.team == 0).collect();
        for (k, &player) in agents.iter().enumerate() {
            let p = e.game().left[player].pos;
            let s = allies[k];
            assert_eq!(
                s.label, 'a',
                "{name}: sprite {k} is not a controlled player"
            );
            assert_eq!(
                (s.x, s.y),
                (p[0] + HALF_LENGTH, p[1] + super::pitch::HALF_WIDTH),
                "{name}: sprite {k} is not agent {k}"
            );
        }
        assert_eq!(
            frame.sprites.len(),
            e.game().left.len() + e.game().right.len() + 1
        );
    }
}
