//! Global paths: 8-connected A* on the grid inflated by the robot's radius, from a task's
//! start to its goal, and the polyline type the local planners follow.
//!
//! A cell is traversable when its distance-field value (from its centre to the closest
//! obstacle cell's centre) is at least `radius + margin`; cells outside the grid are not.
//! Unknown cells count as the map says ([`UnknownCells::Free`](fleet_core::map::UnknownCells)
//! by default): the distance field already holds that choice. A diagonal step needs both
//! cells beside it traversable, so paths never squeeze between two cells that touch at a
//! corner.
//!
//! Stepping into a cell costs its length (1 or √2 cells) times `1 + w e^{-k (d - radius -
//! margin)}`, where `d` is the cell's clearance: a costmap-like inflation that keeps paths
//! in the middle of corridors and away from corners instead of grazing the inflated walls,
//! which is what the local planners need to follow them (`w` = [`AStarConfig::inflation_weight`],
//! `k` = [`AStarConfig::inflation_decay`]). The octile distance stays an admissible heuristic
//! since every step costs at least its length. The open set is a binary heap over flat
//! arrays that are reused from one search to the next.
//!
//! The path is the start point, the centres of the cells between, and the goal point. With
//! [`AStarConfig::shortcut`] (the default) it is then shortened by line of sight: a run of
//! points is replaced by a straight segment when every point of the segment (sampled every
//! half cell) is at least as far from obstacles as the run was (up to 0.5 m beyond the
//! traversable threshold, less a quarter cell), so shortcuts straighten the staircase of
//! grid moves without moving the path closer to walls.
//!
//! ```
//! use fleet_core::geometry::Point2;
//! use fleet_sim::global_path::{AStarConfig, PathPlanner};
//! use fleet_sim::maps::SimMap;
//!
//! let map = SimMap::builtin("room02")?;
//! let mut astar = PathPlanner::new(map.field(), 0.25, AStarConfig::default())?;
//! let path = astar.plan(Point2::new(3.395, 6.140), Point2::new(-4.187, -3.091))?;
//! assert!(path.length() > 9.0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::fmt;

use fleet_core::distance::DistanceField;
use fleet_core::geometry::Point2;

use crate::maps::clearance;

/// Settings of the A* search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AStarConfig {
    /// Clearance beyond the robot's radius a cell needs to be traversable, m. Default 0.05 m
    /// (one cell): room for tracking errors of the local planner.
    pub margin: f64,
    /// Extra cost factor `w` of a cell right at the traversable threshold. Default 3.
    pub inflation_weight: f64,
    /// How fast the extra cost falls off with clearance, `k` in 1/m. Default 5 / m (the
    /// extra cost falls to 1/e in 0.2 m).
    pub inflation_decay: f64,
    /// Whether to shorten the grid path by line of sight. Default true.
    pub shortcut: bool,
}

impl Default for AStarConfig {
    fn default() -> AStarConfig {
        AStarConfig {
            margin: 0.05,
            inflation_weight: 3.0,
            inflation_decay: 5.0,
            shortcut: true,
        }
    }
}

/// Which end of a path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endpoint {
    /// The start.
    Start,
    /// The goal.
    Goal,
}

impl fmt::Display for Endpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Endpoint::Start => "start",
            Endpoint::Goal => "goal",
        })
    }
}

/// Why no path could be had.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathError {
    /// An endpoint is off the grid.
    #[error("{which} ({x:.3}, {y:.3}) is outside the map")]
    OutsideMap {
        /// Which endpoint.
        which: Endpoint,
        /// Its position, m.
        x: f64,
        /// Its position, m.
        y: f64,
    },
    /// An endpoint's cell is not traversable.
    #[error(
        "{which} ({x:.3}, {y:.3}) is inside an obstacle or its inflation: {clearance:.3} m from \
         the closest obstacle where the robot needs {required:.3} m (radius + margin)"
    )]
    Blocked {
        /// Which endpoint.
        which: Endpoint,
        /// Its position, m.
        x: f64,
        /// Its position, m.
        y: f64,
        /// Its cell's clearance, m.
        clearance: f64,
        /// The clearance a cell needs, m.
        required: f64,
    },
    /// No traversable way joins the start to the goal.
    #[error(
        "goal ({:.3}, {:.3}) is unreachable from start ({:.3}, {:.3}): no way through cells at \
         least {required:.3} m from obstacles", goal.x, goal.y, start.x, start.y
    )]
    Unreachable {
        /// The start, m.
        start: Point2<f64>,
        /// The goal, m.
        goal: Point2<f64>,
        /// The clearance a cell needs, m.
        required: f64,
    },
    /// A point given to [`GlobalPath::new`] is not finite.
    #[error("path point {index} is not finite: ({x}, {y})")]
    NotFinite {
        /// Its index.
        index: usize,
        /// Its coordinates.
        x: f64,
        /// Its coordinates.
        y: f64,
    },
    /// [`GlobalPath::new`] was given no point.
    #[error("a path needs at least one point")]
    Empty,
    /// An A* setting is negative or not finite.
    #[error("A* {name} must be a finite number of at least 0, got {value}")]
    Config {
        /// The setting's name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
}

/// The closest point of a path to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Arc length of the closest point from the path's start, m.
    pub s: f64,
    /// The closest point.
    pub point: Point2<f64>,
    /// Distance from the query point to it, m.
    pub distance: f64,
}

/// A path in the map frame: a polyline from the start to the goal, with the arc length of
/// each point.
#[derive(Debug, Clone, PartialEq)]
pub struct GlobalPath {
    points: Vec<Point2<f64>>,
    /// `s[k]`: arc length from the start to point `k`.
    s: Vec<f64>,
}

impl GlobalPath {
    /// A path through `points` (at least one, all finite); repeated points are dropped.
    pub fn new(points: Vec<Point2<f64>>) -> Result<GlobalPath, PathError> {
        if points.is_empty() {
            return Err(PathError::Empty);
        }
        let mut kept: Vec<Point2<f64>> = Vec::with_capacity(points.len());
        for (index, p) in points.into_iter().enumerate() {
            if !(p.x.is_finite() && p.y.is_finite()) {
                return Err(PathError::NotFinite {
                    index,
                    x: p.x,
                    y: p.y,
                });
            }
            if kept.last() != Some(&p) {
                kept.push(p);
            }
        }
        let mut s = Vec::with_capacity(kept.len());
        let mut total = 0.0;
        s.push(0.0);
        for w in kept.windows(2) {
            total += (w[1] - w[0]).norm();
            s.push(total);
        }
        Ok(GlobalPath { points: kept, s })
    }

    /// The path's points, start first.
    pub fn points(&self) -> &[Point2<f64>] {
        &self.points
    }

    /// The arc length from the start to each point, m.
    pub fn arc_lengths(&self) -> &[f64] {
        &self.s
    }

    /// Length of the path, m.
    pub fn length(&self) -> f64 {
        self.s[self.s.len() - 1]
    }

    /// The first point.
    pub fn start(&self) -> Point2<f64> {
        self.points[0]
    }

    /// The last point.
    pub fn goal(&self) -> Point2<f64> {
        self.points[self.points.len() - 1]
    }

    /// Index of the segment `[k, k + 1]` holding arc length `s` (clamped to the path); 0 for
    /// a one-point path.
    fn segment_at(&self, s: f64) -> usize {
        let n = self.points.len();
        if n < 2 {
            return 0;
        }
        // First k with s[k] > s, minus one.
        let k = self.s.partition_point(|&sk| sk <= s);
        k.saturating_sub(1).min(n - 2)
    }

    /// The point at arc length `s` from the start (clamped to the path).
    pub fn point_at(&self, s: f64) -> Point2<f64> {
        if self.points.len() < 2 || s <= 0.0 {
            return self.points[0];
        }
        if s >= self.length() {
            return self.goal();
        }
        let k = self.segment_at(s);
        let (a, b) = (self.points[k], self.points[k + 1]);
        let len = self.s[k + 1] - self.s[k];
        let t = if len > 0.0 {
            (s - self.s[k]) / len
        } else {
            0.0
        };
        a + (b - a) * t
    }

    /// The path's heading (radians) at arc length `s`: the direction of the segment there; 0
    /// for a one-point path.
    pub fn heading_at(&self, s: f64) -> f64 {
        if self.points.len() < 2 {
            return 0.0;
        }
        let k = self.segment_at(s);
        let d = self.points[k + 1] - self.points[k];
        d.y.atan2(d.x)
    }

    /// How far the goal is from a point projected on the path at `here`: back to the path,
    /// then along it to its end, m.
    pub fn remaining(&self, here: &Projection) -> f64 {
        (self.length() - here.s).max(0.0) + here.distance
    }

    /// The closest point to `q` among the points of arc length in `[s_min, s_max]`.
    pub fn project(&self, q: Point2<f64>, s_min: f64, s_max: f64) -> Projection {
        let n = self.points.len();
        let s_min = s_min.clamp(0.0, self.length());
        let s_max = s_max.clamp(s_min, self.length());
        if n < 2 {
            return Projection {
                s: 0.0,
                point: self.points[0],
                distance: (q - self.points[0]).norm(),
            };
        }
        let (k0, k1) = (self.segment_at(s_min), self.segment_at(s_max));
        let mut best = Projection {
            s: s_min,
            point: self.point_at(s_min),
            distance: f64::INFINITY,
        };
        for k in k0..=k1 {
            let a = self.points[k];
            let d = self.points[k + 1] - a;
            let len = self.s[k + 1] - self.s[k];
            let t = if len > 0.0 {
                (q - a).dot(&d) / (len * len)
            } else {
                0.0
            };
            // Keep the point inside [s_min, s_max].
            let s = (self.s[k] + t.clamp(0.0, 1.0) * len).clamp(s_min, s_max);
            let tt = if len > 0.0 {
                (s - self.s[k]) / len
            } else {
                0.0
            };
            let p = a + d * tt;
            let distance = (q - p).norm();
            if distance < best.distance {
                best = Projection {
                    s,
                    point: p,
                    distance,
                };
            }
        }
        best
    }
}

/// 8-connected A* over one distance field, with its buffers kept between searches.
#[derive(Debug, Clone)]
pub struct PathPlanner<'a> {
    field: &'a DistanceField,
    width: usize,
    height: usize,
    /// Clearance a cell needs, m.
    required: f64,
    config: AStarConfig,
    /// Cost factor of stepping into each cell; infinite where not traversable.
    cost: Vec<f32>,
    /// Per cell: best cost so far (valid where `seen == generation`).
    g: Vec<f32>,
    parent: Vec<u32>,
    seen: Vec<u32>,
    closed: Vec<u32>,
    generation: u32,
    heap: BinaryHeap<Reverse<(u32, u32)>>,
}

/// The 8 neighbour offsets and their lengths in cells.
const MOVES: [(i32, i32, f32); 8] = [
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, std::f32::consts::SQRT_2),
    (1, -1, std::f32::consts::SQRT_2),
    (-1, 1, std::f32::consts::SQRT_2),
    (-1, -1, std::f32::consts::SQRT_2),
];

impl<'a> PathPlanner<'a> {
    /// A planner for a robot of `radius` metres on `field`.
    pub fn new(
        field: &'a DistanceField,
        radius: f64,
        config: AStarConfig,
    ) -> Result<PathPlanner<'a>, PathError> {
        for (name, value) in [
            ("radius", radius),
            ("margin", config.margin),
            ("inflation_weight", config.inflation_weight),
            ("inflation_decay", config.inflation_decay),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(PathError::Config { name, value });
            }
        }
        let g = field.geometry();
        let (width, height) = (g.width as usize, g.height as usize);
        let required = radius + config.margin;
        let (w, k) = (config.inflation_weight, config.inflation_decay);
        let cost_of = |d: f64| -> f32 {
            if d < required {
                f32::INFINITY
            } else {
                (1.0 + w * (-k * (d - required)).exp()) as f32
            }
        };
        let cost = if field.has_obstacle() {
            field.values().iter().map(|&d| cost_of(d as f64)).collect()
        } else {
            vec![1.0; width * height]
        };
        let n = width * height;
        Ok(PathPlanner {
            field,
            width,
            height,
            required,
            config,
            cost,
            g: vec![0.0; n],
            parent: vec![0; n],
            seen: vec![0; n],
            closed: vec![0; n],
            generation: 0,
            heap: BinaryHeap::new(),
        })
    }

    /// The field the planner searches.
    pub fn field(&self) -> &'a DistanceField {
        self.field
    }

    /// The cell holding the map-frame point `p`, if it is on the grid.
    pub fn cell_of(&self, p: Point2<f64>) -> Option<(u32, u32)> {
        let (u, v) = self.field.geometry().to_cell(p);
        let (i, j) = (u.round(), v.round());
        if i >= 0.0 && j >= 0.0 && (i as usize) < self.width && (j as usize) < self.height {
            Some((i as u32, j as u32))
        } else {
            None
        }
    }

    /// Whether cell `(i, j)` is traversable (false outside the grid).
    pub fn traversable(&self, i: u32, j: u32) -> bool {
        (i as usize) < self.width
            && (j as usize) < self.height
            && self.cost[j as usize * self.width + i as usize].is_finite()
    }

    /// The clearance of the cell of index `idx` (`j * width + i`), m (infinite on a map
    /// without obstacle).
    fn cell_clearance(&self, idx: usize) -> f64 {
        self.field
            .values()
            .get(idx)
            .map_or(f64::INFINITY, |&d| d as f64)
    }

    /// Checks that an endpoint is on the grid and traversable; gives its cell index.
    fn endpoint(&self, which: Endpoint, p: Point2<f64>) -> Result<usize, PathError> {
        let (x, y) = (p.x, p.y);
        let (i, j) = self
            .cell_of(p)
            .ok_or(PathError::OutsideMap { which, x, y })?;
        let idx = j as usize * self.width + i as usize;
        if !self.cost[idx].is_finite() {
            return Err(PathError::Blocked {
                which,
                x,
                y,
                clearance: self.cell_clearance(idx),
                required: self.required,
            });
        }
        Ok(idx)
    }

    /// Starts a new search: bumps the generation so that old marks go stale.
    fn next_generation(&mut self) -> u32 {
        if self.generation == u32::MAX {
            self.seen.iter_mut().for_each(|s| *s = 0);
            self.closed.iter_mut().for_each(|s| *s = 0);
            self.generation = 0;
        }
        self.generation += 1;
        self.heap.clear();
        self.generation
    }

    /// The neighbours of cell `idx` one can step to, with the step's length in cells.
    #[inline]
    fn neighbours(&self, idx: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
        let (w, h) = (self.width as i64, self.height as i64);
        let (i, j) = ((idx % self.width) as i64, (idx / self.width) as i64);
        MOVES.iter().filter_map(move |&(di, dj, len)| {
            let (ni, nj) = (i + di as i64, j + dj as i64);
            if ni < 0 || nj < 0 || ni >= w || nj >= h {
                return None;
            }
            let n = (nj * w + ni) as usize;
            if !self.cost[n].is_finite() {
                return None;
            }
            if di != 0 && dj != 0 {
                // No corner cutting: both side cells must be free.
                let a = (j * w + ni) as usize;
                let b = (nj * w + i) as usize;
                if !(self.cost[a].is_finite() && self.cost[b].is_finite()) {
                    return None;
                }
            }
            Some((n, len))
        })
    }

    /// The shortest (inflation-weighted) path from `start` to `goal`, map-frame metres.
    pub fn plan(&mut self, start: Point2<f64>, goal: Point2<f64>) -> Result<GlobalPath, PathError> {
        let s_idx = self.endpoint(Endpoint::Start, start)?;
        let g_idx = self.endpoint(Endpoint::Goal, goal)?;
        let gen = self.next_generation();
        let w = self.width;
        let (gi, gj) = ((g_idx % w) as f32, (g_idx / w) as f32);
        let octile = |idx: usize| -> f32 {
            let (dx, dy) = (((idx % w) as f32 - gi).abs(), ((idx / w) as f32 - gj).abs());
            let (lo, hi) = if dx < dy { (dx, dy) } else { (dy, dx) };
            (hi - lo) + std::f32::consts::SQRT_2 * lo
        };
        self.g[s_idx] = 0.0;
        self.seen[s_idx] = gen;
        self.parent[s_idx] = s_idx as u32;
        self.heap
            .push(Reverse((octile(s_idx).to_bits(), s_idx as u32)));
        let mut found = false;
        while let Some(Reverse((_, idx))) = self.heap.pop() {
            let idx = idx as usize;
            if self.closed[idx] == gen {
                continue;
            }
            self.closed[idx] = gen;
            if idx == g_idx {
                found = true;
                break;
            }
            let g_here = self.g[idx];
            // Collect first: the iterator borrows self.
            let mut next = [(0_usize, 0.0_f32); 8];
            let mut count = 0;
            for (n, len) in self.neighbours(idx) {
                next[count] = (n, g_here + len * self.cost[n]);
                count += 1;
            }
            for &(n, g_new) in &next[..count] {
                if self.closed[n] == gen {
                    continue;
                }
                if self.seen[n] != gen || g_new < self.g[n] {
                    self.seen[n] = gen;
                    self.g[n] = g_new;
                    self.parent[n] = idx as u32;
                    // f >= 0, so the bits of the f32 order as the numbers.
                    let f = g_new + octile(n);
                    self.heap.push(Reverse((f.to_bits(), n as u32)));
                }
            }
        }
        if !found {
            return Err(PathError::Unreachable {
                start,
                goal,
                required: self.required,
            });
        }
        let mut cells = vec![g_idx];
        let mut idx = g_idx;
        while idx != s_idx {
            idx = self.parent[idx] as usize;
            cells.push(idx);
        }
        cells.reverse();
        let geometry = *self.field.geometry();
        let mut points: Vec<Point2<f64>> = cells
            .iter()
            .map(|&c| geometry.cell_centre((c % w) as u32, (c / w) as u32))
            .collect();
        let mut clear: Vec<f64> = cells.iter().map(|&c| self.cell_clearance(c)).collect();
        // The exact endpoints instead of their cells' centres.
        points.insert(0, start);
        clear.insert(0, clearance(self.field, start));
        points.push(goal);
        clear.push(clearance(self.field, goal));
        if self.config.shortcut {
            points = self.shortcut(&points, &clear);
        }
        GlobalPath::new(points)
    }

    /// Line-of-sight shortening (see the module docs).
    fn shortcut(&self, points: &[Point2<f64>], clear: &[f64]) -> Vec<Point2<f64>> {
        let res = self.field.geometry().resolution;
        let cap = self.required + 0.5;
        let tolerance = 0.25 * res;
        let mut out = vec![points[0]];
        let mut anchor = 0;
        while anchor + 1 < points.len() {
            let mut best = anchor + 1;
            let mut run_min = clear[anchor].min(clear[anchor + 1]);
            for k in anchor + 2..points.len() {
                run_min = run_min.min(clear[k]);
                let need = run_min.min(cap) - tolerance;
                if self.segment_clear(points[anchor], points[k], need, 0.5 * res) {
                    best = k;
                } else if (points[k] - points[anchor]).norm()
                    > 3.0 + (points[best] - points[anchor]).norm()
                {
                    // Far past the last visible point: give up on this anchor.
                    break;
                }
            }
            out.push(points[best]);
            anchor = best;
        }
        out
    }

    /// Whether every point of the segment `a`-`b`, sampled every `step` m, is at least `need`
    /// from obstacles.
    fn segment_clear(&self, a: Point2<f64>, b: Point2<f64>, need: f64, step: f64) -> bool {
        let d = b - a;
        let n = (d.norm() / step).ceil().max(1.0) as usize;
        (0..=n).all(|k| {
            let t = k as f64 / n as f64;
            clearance(self.field, a + d * t) >= need
        })
    }

    /// The connected component of every cell: cells reachable from one another through
    /// traversable cells share a label; untraversable cells get `u32::MAX`.
    pub(crate) fn component_labels(&mut self) -> Vec<u32> {
        let mut labels = vec![u32::MAX; self.cost.len()];
        let mut queue = Vec::new();
        let mut next_label = 0_u32;
        for seed in 0..self.cost.len() {
            if labels[seed] != u32::MAX || !self.cost[seed].is_finite() {
                continue;
            }
            labels[seed] = next_label;
            queue.clear();
            queue.push(seed);
            while let Some(idx) = queue.pop() {
                let mut next = [0_usize; 8];
                let mut count = 0;
                for (n, _) in self.neighbours(idx) {
                    next[count] = n;
                    count += 1;
                }
                for &n in &next[..count] {
                    if labels[n] == u32::MAX {
                        labels[n] = next_label;
                        queue.push(n);
                    }
                }
            }
            next_label += 1;
        }
        labels
    }

    /// The indices (`j * width + i`) of all traversable cells.
    pub(crate) fn traversable_cells(&self) -> Vec<usize> {
        (0..self.cost.len())
            .filter(|&k| self.cost[k].is_finite())
            .collect()
    }

    /// Width of the grid in cells.
    pub(crate) fn width(&self) -> usize {
        self.width
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maps::SimMap;
    use crate::testutil::path_of;
    use fleet_core::geometry::Pose2;

    #[test]
    fn arc_length_and_points_by_hand() {
        let p = path_of(&[[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]]);
        assert_eq!(p.length(), 7.0);
        assert_eq!(p.point_at(1.5), Point2::new(1.5, 0.0));
        assert_eq!(p.point_at(5.0), Point2::new(3.0, 2.0));
        assert_eq!(p.point_at(99.0), Point2::new(3.0, 4.0));
        assert_eq!(p.point_at(-1.0), Point2::new(0.0, 0.0));
        assert!((p.heading_at(4.0) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let pr = p.project(Point2::new(4.0, 1.0), 0.0, 7.0);
        assert_eq!(pr.point, Point2::new(3.0, 1.0));
        assert_eq!(pr.s, 4.0);
        assert_eq!(pr.distance, 1.0);
        assert_eq!(p.remaining(&pr), 4.0);
        // Restricted to the first segment, the closest point is its end.
        let pr = p.project(Point2::new(4.0, 1.0), 0.0, 2.0);
        assert_eq!(pr.point, Point2::new(2.0, 0.0));
    }

    #[test]
    fn bad_paths_are_refused() {
        assert_eq!(GlobalPath::new(vec![]), Err(PathError::Empty));
        assert!(matches!(
            GlobalPath::new(vec![Point2::new(0.0, 0.0), Point2::new(f64::NAN, 1.0)]),
            Err(PathError::NotFinite { index: 1, .. })
        ));
        let single = path_of(&[[1.0, 1.0], [1.0, 1.0]]);
        assert_eq!(single.points().len(), 1);
        assert_eq!(single.length(), 0.0);
        assert_eq!(
            single.project(Point2::new(2.0, 1.0), 0.0, 1.0).distance,
            1.0
        );
    }

    /// Every point of the path, sampled every cell, clears the robot.
    fn assert_in_free_space(map: &SimMap, path: &GlobalPath, radius: f64) {
        let mut s = 0.0;
        while s <= path.length() {
            let p = path.point_at(s);
            let c = map.clearance(p);
            assert!(
                c >= radius,
                "{}: ({:.3}, {:.3}) only {c:.3} m clear",
                map.name(),
                p.x,
                p.y
            );
            s += 0.05;
        }
    }

    #[test]
    fn finds_paths_for_the_mrpb_tasks_in_free_space() {
        let tasks = [
            (
                "office02",
                Point2::new(-12.547, 8.542),
                Point2::new(13.059, 1.702),
            ),
            (
                "room02",
                Point2::new(1.843, -5.211),
                Point2::new(-6.867, -0.597),
            ),
            (
                "maze",
                Point2::new(8.671, -12.264),
                Point2::new(2.881, 10.824),
            ),
            ("open_room", Point2::new(0.0, 0.0), Point2::new(5.0, -2.0)),
        ];
        for (name, start, goal) in tasks {
            let map = if name == "open_room" {
                crate::testutil::open_room(20.0)
            } else {
                SimMap::builtin(name).unwrap()
            };
            let mut astar = PathPlanner::new(map.field(), 0.25, AStarConfig::default()).unwrap();
            let path = astar.plan(start, goal).unwrap();
            let straight = (goal - start).norm();
            assert!(path.length() >= straight - 1e-9, "{name}");
            assert_eq!(path.start(), start);
            assert_eq!(path.goal(), goal);
            assert_in_free_space(&map, &path, 0.25);
            // Without shortcuts too, and the shortcut path is no longer.
            let cfg = AStarConfig {
                shortcut: false,
                ..AStarConfig::default()
            };
            let raw = PathPlanner::new(map.field(), 0.25, cfg)
                .unwrap()
                .plan(start, goal)
                .unwrap();
            assert_in_free_space(&map, &raw, 0.25 + 0.05 - 1e-6);
            assert!(path.length() <= raw.length() + 1e-9, "{name}");
        }
    }

    #[test]
    fn the_open_map_path_is_nearly_straight() {
        let map = crate::testutil::open_room(20.0);
        let mut astar = PathPlanner::new(map.field(), 0.25, AStarConfig::default()).unwrap();
        let path = astar
            .plan(Point2::new(0.0, 0.0), Point2::new(5.0, -2.0))
            .unwrap();
        let straight = 5.0_f64.hypot(2.0);
        assert!(path.length() < straight * 1.02, "{}", path.length());
    }

    #[test]
    fn refuses_blocked_and_outside_endpoints() {
        let map = SimMap::builtin("office02").unwrap();
        let mut astar = PathPlanner::new(map.field(), 0.25, AStarConfig::default()).unwrap();
        // A wall cell of office02: find an occupied cell and aim at its centre.
        let g = map.grid().geometry;
        let k = map.grid().data.iter().position(|&c| c == 100).unwrap();
        let wall = g.cell_centre((k % g.width as usize) as u32, (k / g.width as usize) as u32);
        let free = Point2::new(-12.547, 8.542);
        let err = astar.plan(wall, free).unwrap_err();
        assert!(
            matches!(err, PathError::Blocked { which: Endpoint::Start, clearance, .. } if clearance == 0.0),
            "{err}"
        );
        assert!(err.to_string().starts_with("start ("), "{err}");
        let err = astar.plan(free, wall).unwrap_err();
        assert!(
            matches!(
                err,
                PathError::Blocked {
                    which: Endpoint::Goal,
                    ..
                }
            ),
            "{err}"
        );
        let err = astar.plan(free, Point2::new(100.0, 0.0)).unwrap_err();
        assert_eq!(err.to_string(), "goal (100.000, 0.000) is outside the map");
    }

    #[test]
    fn unreachable_goal_is_an_error() {
        // A 3 m x 1 m corridor cut by a wall in the middle.
        let map = crate::testutil::walled("cut", (60, 20), Pose2::identity(), |i, j| {
            i == 0 || i == 59 || j == 0 || j == 19 || i == 30
        });
        let mut astar = PathPlanner::new(map.field(), 0.25, AStarConfig::default()).unwrap();
        let err = astar
            .plan(Point2::new(0.75, 0.5), Point2::new(2.25, 0.5))
            .unwrap_err();
        assert!(matches!(err, PathError::Unreachable { .. }), "{err}");
        assert!(err.to_string().contains("unreachable"), "{err}");
        // The same search twice gives the same answer (buffers are reset).
        assert_eq!(
            astar
                .plan(Point2::new(0.75, 0.5), Point2::new(2.25, 0.5))
                .unwrap_err(),
            err
        );
        let ok = astar
            .plan(Point2::new(0.75, 0.5), Point2::new(0.9, 0.55))
            .unwrap();
        assert!(ok.length() < 0.3);
    }

    #[test]
    fn a_robot_too_wide_for_the_corridor_gets_no_path() {
        let map = SimMap::builtin("maze").unwrap();
        let mut astar = PathPlanner::new(map.field(), 2.0, AStarConfig::default()).unwrap();
        assert!(astar
            .plan(Point2::new(8.671, -12.264), Point2::new(2.881, 10.824))
            .is_err());
    }
}
