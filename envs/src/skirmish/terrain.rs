//! Impassable terrain on a unit grid, and grid path-finding for the heuristic policy.
//!
//! SMAX has no terrain; this module exists for the `corridor` extension map. Terrain is a grid
//! of 1×1 cells. A unit is a point for terrain purposes (its radius is ignored): a move or a
//! push that would end in a blocked cell is not made. Sight is not occluded by terrain.

use std::collections::HashMap;

/// A grid of blocked / open cells covering the map.
#[derive(Debug, Clone, PartialEq)]
pub struct Terrain {
    width: usize,
    height: usize,
    blocked: Vec<bool>,
}

/// Unit vectors of the four discrete moves, in action order: north, east, south, west.
pub const MOVE_DIRECTIONS: [[f32; 2]; 4] = [[0.0, 1.0], [1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]];

impl Terrain {
    /// An open grid of `width × height` cells.
    pub fn open(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            blocked: vec![false; width * height],
        }
    }

    /// Blocks every cell whose lower-left corner lies in `[x0, x1) × [y0, y1)`.
    pub fn block_rect(&mut self, x0: usize, x1: usize, y0: usize, y1: usize) {
        for y in y0..y1.min(self.height) {
            for x in x0..x1.min(self.width) {
                self.blocked[y * self.width + x] = true;
            }
        }
    }

    /// Opens every cell in `[x0, x1) × [y0, y1)`.
    pub fn open_rect(&mut self, x0: usize, x1: usize, y0: usize, y1: usize) {
        for y in y0..y1.min(self.height) {
            for x in x0..x1.min(self.width) {
                self.blocked[y * self.width + x] = false;
            }
        }
    }

    /// Grid width in cells.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Grid height in cells.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The cell containing a point, if the point is on the map.
    pub fn cell(&self, p: [f32; 2]) -> Option<usize> {
        if p[0] < 0.0 || p[1] < 0.0 {
            return None;
        }
        let (x, y) = (p[0] as usize, p[1] as usize);
        (x < self.width && y < self.height).then_some(y * self.width + x)
    }

    /// True if the point lies in a blocked cell. Points off the map are not blocked: the map
    /// edge is handled by the wall rule.
    pub fn is_blocked(&self, p: [f32; 2]) -> bool {
        self.cell(p).is_some_and(|c| self.blocked[c])
    }

    /// True if the cell at grid coordinates `(x, y)` is blocked.
    pub fn is_blocked_cell(&self, x: usize, y: usize) -> bool {
        self.blocked[y * self.width + x]
    }

    /// Breadth-first 4-connected distances (in cells) from `target` to every cell;
    /// `u16::MAX` where unreachable or blocked.
    pub fn distance_field(&self, target: usize) -> Vec<u16> {
        let mut dist = vec![u16::MAX; self.blocked.len()];
        if self.blocked[target] {
            return dist;
        }
        let mut queue = std::collections::VecDeque::with_capacity(self.blocked.len());
        dist[target] = 0;
        queue.push_back(target);
        while let Some(c) = queue.pop_front() {
            let (x, y) = (c % self.width, c / self.width);
            let d = dist[c] + 1;
            let mut visit = |n: usize| {
                if !self.blocked[n] && dist[n] == u16::MAX {
                    dist[n] = d;
                    queue.push_back(n);
                }
            };
            if y + 1 < self.height {
                visit(c + self.width);
            }
            if x + 1 < self.width {
                visit(c + 1);
            }
            if y > 0 {
                visit(c - self.width);
            }
            if x > 0 {
                visit(c - 1);
            }
        }
        dist
    }
}

/// Index of the move (0 = N, 1 = E, 2 = S, 3 = W) whose direction has the largest dot product
/// with `delta`; ties go to the first, as in SMAX's heuristic.
pub fn greedy_direction(delta: [f32; 2]) -> usize {
    let mut best = 0;
    let mut best_dot = f32::NEG_INFINITY;
    for (i, d) in MOVE_DIRECTIONS.iter().enumerate() {
        let dot = d[0] * delta[0] + d[1] * delta[1];
        if dot > best_dot {
            best_dot = dot;
            best = i;
        }
    }
    best
}

/// Caches distance fields by target cell and answers "which way to walk".
#[derive(Debug, Clone, Default)]
pub struct PathFinder {
    fields: HashMap<usize, Vec<u16>>,
}

/// Cached fields beyond this many are dropped wholesale (targets move, old ones go stale).
const MAX_CACHED_FIELDS: usize = 128;

impl PathFinder {
    /// The move index that walks from `from` towards `to` around blocked terrain: the
    /// neighbouring open cell with the smallest path distance, ties broken by the straight-line
    /// rule. Falls back to the straight-line rule inside the target cell or when the target is
    /// unreachable.
    pub fn direction(&mut self, terrain: &Terrain, from: [f32; 2], to: [f32; 2]) -> usize {
        let delta = [to[0] - from[0], to[1] - from[1]];
        let (Some(from_cell), Some(to_cell)) = (terrain.cell(from), terrain.cell(to)) else {
            return greedy_direction(delta);
        };
        if from_cell == to_cell {
            return greedy_direction(delta);
        }
        if self.fields.len() >= MAX_CACHED_FIELDS && !self.fields.contains_key(&to_cell) {
            self.fields.clear();
        }
        let field = self
            .fields
            .entry(to_cell)
            .or_insert_with(|| terrain.distance_field(to_cell));
        let (w, h) = (terrain.width(), terrain.height());
        let (x, y) = (from_cell % w, from_cell / w);
        let neighbours = [
            (y + 1 < h).then(|| from_cell + w),
            (x + 1 < w).then(|| from_cell + 1),
            (y > 0).then(|| from_cell - w),
            (x > 0).then(|| from_cell - 1),
        ];
        let mut best: Option<(u16, f32, usize)> = None;
        for (i, n) in neighbours.iter().enumerate() {
            let Some(n) = *n else { continue };
            let d = field[n];
            if d == u16::MAX {
                continue;
            }
            let dir = MOVE_DIRECTIONS[i];
            let dot = dir[0] * delta[0] + dir[1] * delta[1];
            let better = match best {
                None => true,
                Some((bd, bdot, _)) => d < bd || (d == bd && dot > bdot),
            };
            if better {
                best = Some((d, dot, i));
            }
        }
        match best {
            Some((_, _, i)) => i,
            None => greedy_direction(delta),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn greedy_direction_follows_the_dot_product() {
        assert_eq!(greedy_direction([0.0, 1.0]), 0);
        assert_eq!(greedy_direction([3.0, 1.0]), 1);
        assert_eq!(greedy_direction([0.1, -5.0]), 2);
        assert_eq!(greedy_direction([-2.0, 1.0]), 3);
        // A tie (north-east diagonal) goes to the first, north.
        assert_eq!(greedy_direction([1.0, 1.0]), 0);
    }

    #[test]
    fn path_goes_around_a_wall() {
        // A wall at x = 5 with a gap only at the top row.
        let mut t = Terrain::open(10, 10);
        t.block_rect(5, 6, 0, 9);
        let mut pf = PathFinder::default();
        // Next to the wall, target straight to the right: must go north to the gap.
        assert_eq!(pf.direction(&t, [4.5, 2.5], [8.5, 2.5]), 0);
        // Once at the gap row, walk east.
        assert_eq!(pf.direction(&t, [3.5, 9.5], [8.5, 2.5]), 1);
        let field = t.distance_field(t.cell([8.5, 2.5]).unwrap());
        assert_eq!(field[t.cell([5.5, 4.5]).unwrap()], u16::MAX);
    }
}
