//! GRF's 19-action default set (`action_set_v1`) and the sticky controls it drives.

/// Number of actions.
pub const N_ACTIONS: usize = 19;

/// One GRF action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// No-op: sticky state is kept, so the player keeps moving.
    Idle,
    /// Sticky move in one of 8 directions (index 0 = left … 7 = bottom-left).
    Move(usize),
    /// Long (through) pass, one step press.
    LongPass,
    /// High (lofted) pass, one step press.
    HighPass,
    /// Short pass, one step press.
    ShortPass,
    /// Shot at goal, one step press.
    Shot,
    /// Sticky sprint on.
    Sprint,
    /// Direction off (the player stops).
    ReleaseDirection,
    /// Sprint off.
    ReleaseSprint,
    /// Sliding tackle, one step press.
    Sliding,
    /// Sticky dribble on.
    Dribble,
    /// Dribble off.
    ReleaseDribble,
}

/// Unit direction vectors in metres (engine frame, +y = "top") of the 8 move actions in
/// action order: left, top_left, top, top_right, right, bottom_right, bottom, bottom_left.
/// Diagonals are normalised in metres, as the engine does.
pub const DIRECTIONS: [[f32; 2]; 8] = {
    const D: f32 = std::f32::consts::FRAC_1_SQRT_2;
    [
        [-1.0, 0.0],
        [-D, D],
        [0.0, 1.0],
        [D, D],
        [1.0, 0.0],
        [D, -D],
        [0.0, -1.0],
        [-D, -D],
    ]
};

impl Action {
    /// Decodes an action index; `None` if out of range.
    pub fn from_index(i: usize) -> Option<Action> {
        Some(match i {
            0 => Action::Idle,
            1..=8 => Action::Move(i - 1),
            9 => Action::LongPass,
            10 => Action::HighPass,
            11 => Action::ShortPass,
            12 => Action::Shot,
            13 => Action::Sprint,
            14 => Action::ReleaseDirection,
            15 => Action::ReleaseSprint,
            16 => Action::Sliding,
            17 => Action::Dribble,
            18 => Action::ReleaseDribble,
            _ => return None,
        })
    }
}

/// Action index of "shot".
pub const SHOT: usize = 12;
/// Action index of "short pass".
pub const SHORT_PASS: usize = 11;
/// Action index of "release direction" (stop).
pub const RELEASE_DIRECTION: usize = 14;
/// Action index of "sprint".
pub const SPRINT: usize = 13;
/// Action index of "right" (towards the opponent goal).
pub const RIGHT: usize = 5;
/// Action index of "top right".
pub const TOP_RIGHT: usize = 4;
/// Action index of "bottom right".
pub const BOTTOM_RIGHT: usize = 6;

/// Index of the move action whose direction is closest to `v` (engine metres).
pub fn nearest_direction_action(v: [f32; 2]) -> usize {
    let mut best = (f32::NEG_INFINITY, RIGHT);
    for (i, d) in DIRECTIONS.iter().enumerate() {
        let dot = d[0] * v[0] + d[1] * v[1];
        if dot > best.0 {
            best = (dot, i + 1);
        }
    }
    best.1
}
