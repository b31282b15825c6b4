//! The three GRF academy scenarios with GRF's starting positions
//! (`gfootball/scenarios/<name>.py`), mirrored into one metre frame.

use super::pitch::{ball_entry_to_metres, dist, left_entry_to_metres, right_entry_to_metres};

/// A player's formation role; decides the built-in AI's behaviour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Role {
    /// Goalkeeper.
    Goalkeeper,
    /// Centre back or full back.
    Defender,
    /// Central or wide midfielder.
    Midfielder,
    /// Centre forward.
    Forward,
}

/// One scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct FootballScenario {
    /// Registry name.
    pub name: &'static str,
    /// Ball start (metres).
    pub ball: [f32; 2],
    /// Left team (the learner's): role and start (metres). Index 0 is the keeper.
    pub left: Vec<(Role, [f32; 2])>,
    /// Right team (opponents): role and start (metres). Index 0 is the keeper.
    pub right: Vec<(Role, [f32; 2])>,
    /// Agents: the left outfield players nearest the ball at the start, by id.
    pub n_agents: usize,
    /// Right-team players that appear in observations and the state (CDS/GoMARL layout).
    pub observed_opponents: Vec<usize>,
    /// Episode limit in steps (the pymarl wrappers' `time_limit`).
    pub episode_limit: usize,
}

/// Names of the football scenarios.
pub const FOOTBALL_MAPS: [&str; 3] = [
    "academy_3_vs_1_with_keeper",
    "academy_counterattack_easy",
    "academy_counterattack_hard",
];

fn left(entries: &[(Role, [f32; 2])]) -> Vec<(Role, [f32; 2])> {
    entries
        .iter()
        .map(|&(r, p)| (r, left_entry_to_metres(p)))
        .collect()
}

fn right(entries: &[(Role, [f32; 2])]) -> Vec<(Role, [f32; 2])> {
    entries
        .iter()
        .map(|&(r, p)| (r, right_entry_to_metres(p)))
        .collect()
}

impl FootballScenario {
    /// The scenario registered under `name`.
    pub fn by_name(name: &str) -> Option<Self> {
        use Role::*;
        let counterattack_left = [
            (Goalkeeper, [-1.0, 0.0]),
            (Defender, [-0.672, -0.19576]),
            (Defender, [-0.75, -0.06356]),
            (Defender, [-0.75, 0.063559]),
            (Defender, [-0.672, 0.19576]),
            (Midfielder, [-0.434, -0.10568]),
            (Midfielder, [-0.434, 0.10568]),
            (Midfielder, [0.5, -0.3161]),
            (Midfielder, [0.25, -0.1]),
            (Midfielder, [0.25, 0.1]),
            (Forward, [0.35, 0.316102]),
        ];
        let counterattack_right = |cb2: [f32; 2]| {
            [
                (Goalkeeper, [-1.0, 0.0]),
                (Defender, [0.128, -0.19576]),
                (Defender, cb2),
                (Defender, [-0.4, 0.063559]),
                (Defender, [0.128, -0.19576]),
                (Midfielder, [0.365, -0.10568]),
                (Midfielder, [0.282, 0.0]),
                (Midfielder, [0.365, 0.10568]),
                (Midfielder, [0.54, -0.3161]),
                (Midfielder, [0.51, 0.0]),
                (Forward, [0.54, 0.316102]),
            ]
        };
        let scenario = match name {
            "academy_3_vs_1_with_keeper" => Self {
                name: "academy_3_vs_1_with_keeper",
                ball: ball_entry_to_metres([0.62, 0.0]),
                left: left(&[
                    (Goalkeeper, [-1.0, 0.0]),
                    (Midfielder, [0.6, 0.0]),
                    (Midfielder, [0.7, 0.2]),
                    (Midfielder, [0.7, -0.2]),
                ]),
                right: right(&[(Goalkeeper, [-1.0, 0.0]), (Defender, [-0.75, 0.0])]),
                n_agents: 3,
                observed_opponents: vec![0, 1],
                episode_limit: 150,
            },
            "academy_counterattack_easy" => Self {
                name: "academy_counterattack_easy",
                ball: ball_entry_to_metres([0.26, -0.11]),
                left: left(&counterattack_left),
                // Right CB 2 starts far upfield, behind the ball: one defender goal-side.
                right: right(&counterattack_right([0.4, -0.06356])),
                n_agents: 4,
                // GoMARL: the keeper and the goal-side centre back.
                observed_opponents: vec![0, 3],
                episode_limit: 150,
            },
            "academy_counterattack_hard" => Self {
                name: "academy_counterattack_hard",
                ball: ball_entry_to_metres([0.26, -0.11]),
                left: left(&counterattack_left),
                // The only change from easy: CB 2 starts goal-side too.
                right: right(&counterattack_right([-0.4, -0.06356])),
                n_agents: 4,
                // The keeper and both goal-side centre backs (obs 34, as CDS's CA-hard).
                observed_opponents: vec![0, 2, 3],
                episode_limit: 150,
            },
            _ => return None,
        };
        Some(scenario)
    }

    /// Left-team indices of the agents: the `n_agents` outfield players nearest the ball,
    /// sorted by id (GRF's dynamic player selection at kick-off; the keeper never).
    pub fn agent_players(&self) -> Vec<usize> {
        let mut outfield: Vec<usize> = (1..self.left.len()).collect();
        outfield.sort_by(|&a, &b| {
            dist(self.left[a].1, self.ball).total_cmp(&dist(self.left[b].1, self.ball))
        });
        let mut chosen: Vec<usize> = outfield.into_iter().take(self.n_agents).collect();
        chosen.sort_unstable();
        chosen
    }

    /// Per-agent observation length (CDS/GoMARL): ego position, teammates relative, ego
    /// direction, teammates' directions, opponents relative, their directions, ball relative,
    /// ball z, ball direction.
    pub fn obs_dim(&self) -> usize {
        let (n, m) = (self.n_agents, self.observed_opponents.len());
        2 + 2 * (n - 1) + 2 + 2 * (n - 1) + 4 * m + 2 + 1 + 3
    }

    /// State length: the same fields in absolute coordinates (equal to `obs_dim`).
    pub fn state_dim(&self) -> usize {
        4 * self.n_agents + 4 * self.observed_opponents.len() + 6
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dimensions_and_agents_match_the_wrappers() {
        let s = FootballScenario::by_name("academy_3_vs_1_with_keeper").unwrap();
        assert_eq!((s.obs_dim(), s.state_dim()), (26, 26));
        assert_eq!(s.agent_players(), vec![1, 2, 3]);
        let e = FootballScenario::by_name("academy_counterattack_easy").unwrap();
        assert_eq!((e.obs_dim(), e.state_dim()), (30, 30));
        assert_eq!(e.agent_players(), vec![7, 8, 9, 10]);
        let h = FootballScenario::by_name("academy_counterattack_hard").unwrap();
        assert_eq!(h.obs_dim(), 34);
        assert_eq!(h.agent_players(), vec![7, 8, 9, 10]);
    }

    #[test]
    fn starting_positions_match_the_spec_table() {
        let s = FootballScenario::by_name("academy_3_vs_1_with_keeper").unwrap();
        let env = |p: [f32; 2]| super::super::pitch::to_env(p);
        let close =
            |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).abs() < 0.01 && (a[1] - b[1]).abs() < 0.01;
        assert!(close(env(s.left[1].1), [0.607, 0.0]));
        assert!(close(env(s.left[2].1), [0.708, 0.203]));
        assert!(close(env(s.left[3].1), [0.708, -0.203]));
        assert!(close(env(s.right[0].1), [1.01, 0.0]));
        assert!(close(env(s.right[1].1), [0.758, 0.0]));
        assert!(close(env(s.ball), [0.62, 0.0]));
        let h = FootballScenario::by_name("academy_counterattack_hard").unwrap();
        assert!(close(env(h.right[2].1), [0.404, 0.064]));
        assert!(close(env(h.right[3].1), [0.404, -0.064]));
        let e = FootballScenario::by_name("academy_counterattack_easy").unwrap();
        assert!(close(env(e.right[2].1), [-0.404, 0.064]));
        assert!(close(env(e.ball), [0.26, -0.11]));
    }
}
