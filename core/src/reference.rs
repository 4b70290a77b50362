//! The reference path of a run: the shortest collision-free path on the map grid from the
//! run's start to its goal for the robot's radius, whose length `path_efficiency` and the
//! BARN-style score compare the driven path with (`docs/metrics.md`).
//!
//! Cells are free when the distance field at their centre is at least the robot's radius (a
//! map without obstacles is free everywhere). The search is A* over the 8-connected free
//! cells (steps of `res` and `res·√2`; a diagonal step needs both cells beside it free, so no
//! corner is cut), from the start's cell to the goal's, guided by the octile distance to the
//! goal's cell (what the path would cost with no obstacle: a consistent lower bound, so the
//! length is Dijkstra's, found settling the cells towards the goal first); the length adds
//! the straight pieces from the start to its cell's centre and from the goal's cell's centre
//! to the goal.
//! An 8-connected path is at most 8.2 % longer than the true shortest path, so a driven path
//! can be slightly shorter than the reference.
//!
//! Cost: O(C log C) for C cells at most, once per run (a 1000 × 1000 map in a few tenths of a
//! second at most; searches end when the goal's cell is settled, and an open map settles
//! little more than the cells along the path).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::distance::DistanceField;
use crate::geometry::Point2;

/// The length of the shortest collision-free grid path from `start` to `goal` (map-frame
/// points) for a robot of `radius` metres, or `None` when either point lies outside the grid
/// or in a cell that is not free, or no free path joins them.
pub fn shortest_path_length(
    field: &DistanceField,
    start: Point2<f64>,
    goal: Point2<f64>,
    radius: f64,
) -> Option<f64> {
    // Never stopped: `|| false`.
    shortest_path_length_until(field, start, goal, radius, || false).unwrap_or_default()
}

/// The search was stopped before it ended (see [`shortest_path_length_until`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the reference path search was stopped before it ended")]
pub struct Stopped;

/// How many cells the search settles between two calls of its `stop` function.
pub const STOP_CHECK_CELLS: usize = 4096;

/// [`shortest_path_length`], asking `stop` every [`STOP_CHECK_CELLS`] settled cells whether
/// to give up (a caller's time bound: the core reads no clock): `Err(Stopped)` when it did.
pub fn shortest_path_length_until(
    field: &DistanceField,
    start: Point2<f64>,
    goal: Point2<f64>,
    radius: f64,
    mut stop: impl FnMut() -> bool,
) -> Result<Option<f64>, Stopped> {
    let g = field.geometry();
    let (w, h) = (g.width as usize, g.height as usize);
    let cell_of = |p: Point2<f64>| -> Option<usize> {
        let (u, v) = g.to_cell(p);
        let (i, j) = (u.round(), v.round());
        if !(i.is_finite() && j.is_finite()) || i < 0.0 || j < 0.0 {
            return None;
        }
        let (i, j) = (i as usize, j as usize);
        (i < w && j < h).then(|| j * w + i)
    };
    let values = field.values();
    let free = |c: usize| values.is_empty() || f64::from(values[c]) >= radius;
    let (Some(s), Some(t)) = (cell_of(start), cell_of(goal)) else {
        return Ok(None);
    };
    if !(free(s) && free(t)) {
        return Ok(None);
    }
    let centre = |c: usize| g.cell_centre((c % w) as u32, (c / w) as u32);
    if s == t {
        return Ok(Some((goal - start).norm()));
    }
    let ends = (start - centre(s)).norm() + (goal - centre(t)).norm();
    let res = g.resolution;
    let diag = res * std::f64::consts::SQRT_2;
    let (ti, tj) = ((t % w) as i64, (t / w) as i64);
    // The octile distance to the goal's cell, a hair under (rounding never makes it more
    // than a step costs).
    let to_goal = |c: usize| {
        let dx = ((c % w) as i64 - ti).unsigned_abs() as f64;
        let dy = ((c / w) as i64 - tj).unsigned_abs() as f64;
        let (lo, hi) = if dx < dy { (dx, dy) } else { (dy, dx) };
        ((hi - lo) * res + lo * diag) * (1.0 - 1e-9)
    };
    let mut dist = vec![f64::INFINITY; w * h];
    let mut heap = BinaryHeap::new();
    dist[s] = 0.0;
    // By the bound through each cell (non-negative f64 order as their bits' order), with the
    // length it was reached by: an entry longer than its cell's length is stale, the cell
    // reached shorter since (and settled then).
    heap.push(Reverse((to_goal(s).to_bits(), s, 0.0f64.to_bits())));
    let mut settled = 0usize;
    while let Some(Reverse((_, c, d))) = heap.pop() {
        let d = f64::from_bits(d);
        if d > dist[c] {
            continue;
        }
        if c == t {
            return Ok(Some(d + ends));
        }
        settled += 1;
        if settled.is_multiple_of(STOP_CHECK_CELLS) && stop() {
            return Err(Stopped);
        }
        let (i, j) = ((c % w) as i64, (c / w) as i64);
        for (di, dj) in [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ] {
            let (ni, nj) = (i + di, j + dj);
            if ni < 0 || nj < 0 || ni >= w as i64 || nj >= h as i64 {
                continue;
            }
            let n = nj as usize * w + ni as usize;
            if !free(n) {
                continue;
            }
            let step = if di != 0 && dj != 0 {
                let side_a = j as usize * w + ni as usize;
                let side_b = nj as usize * w + i as usize;
                if !(free(side_a) && free(side_b)) {
                    continue;
                }
                diag
            } else {
                res
            };
            let nd = d + step;
            if nd < dist[n] {
                dist[n] = nd;
                heap.push(Reverse(((nd + to_goal(n)).to_bits(), n, nd.to_bits())));
            }
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::pose;
    use crate::map::{GridGeometry, OccupancyGrid, UnknownCells};

    /// A 10 x 10 grid of 1 m cells with a wall in column 5 from row 0 to row 7.
    fn walled() -> DistanceField {
        let geometry = GridGeometry {
            resolution: 1.0,
            width: 10,
            height: 10,
            origin: pose(0.0, 0.0, 0.0),
        };
        let mut cells = vec![0_i8; 100];
        for j in 0..8 {
            cells[j * 10 + 5] = 100;
        }
        DistanceField::from_grid(
            &OccupancyGrid::new(geometry, cells).unwrap(),
            UnknownCells::Free,
        )
    }

    #[test]
    fn straight_and_around_a_wall_by_hand() {
        let f = walled();
        // Row 9, from cell (1, 9) to (8, 9): 7 straight steps, free of the wall (row 7 ends
        // it; cells of row 9 are 2 m from it, radius 0.5).
        let l = shortest_path_length(&f, Point2::new(1.5, 9.5), Point2::new(8.5, 9.5), 0.5);
        assert_eq!(l, Some(7.0));
        // From (2, 2) to (8, 2), radius 0.9: every cell but the wall's is free (distance at
        // least 1). The wall ends at (5, 7) and no diagonal cuts its corner, so the path
        // crosses column 5 at (5, 8), entering from (4, 8) and leaving to (6, 8):
        // (2,2) -> (4,8) is 2 diagonals + 4 straight, (4,8) -> (6,8) 2 straight,
        // (6,8) -> (8,2) 2 diagonals + 4 straight: 10 + 4 √2.
        let l =
            shortest_path_length(&f, Point2::new(2.5, 2.5), Point2::new(8.5, 2.5), 0.9).unwrap();
        assert!((l - (10.0 + 4.0 * 2f64.sqrt())).abs() < 1e-9, "{l}");
        // Radius 2.5: (5, 9) is 2 m from the wall's end, so column 5 is closed: no path.
        assert_eq!(
            shortest_path_length(&f, Point2::new(2.5, 2.5), Point2::new(8.5, 2.5), 2.5),
            None
        );
        // In the wall, or outside the grid: none. The same cell: the straight distance.
        assert_eq!(
            shortest_path_length(&f, Point2::new(5.5, 2.5), Point2::new(8.5, 2.5), 0.5),
            None
        );
        assert_eq!(
            shortest_path_length(&f, Point2::new(-3.0, 2.5), Point2::new(8.5, 2.5), 0.5),
            None
        );
        // Far outside, as a hostile pose may be: none, no overflow.
        for far in [1e300, f64::MAX, -1e300] {
            assert_eq!(
                shortest_path_length(&f, Point2::new(far, far), Point2::new(8.5, 2.5), 0.5),
                None
            );
        }
        let same = shortest_path_length(&f, Point2::new(1.2, 1.5), Point2::new(1.5, 1.9), 0.5);
        assert!((same.unwrap() - 0.5).abs() < 1e-12, "{same:?}");
    }

    /// The same length by a second method: every free cell's 8 steps relaxed over and over
    /// until no length changes (Bellman-Ford), from the start's cell.
    fn relaxed_length(
        f: &DistanceField,
        start: Point2<f64>,
        goal: Point2<f64>,
        radius: f64,
    ) -> Option<f64> {
        let g = f.geometry();
        let (w, h) = (g.width as i64, g.height as i64);
        let cell = |p: Point2<f64>| {
            let (u, v) = g.to_cell(p);
            let (i, j) = (u.round() as i64, v.round() as i64);
            (i >= 0 && j >= 0 && i < w && j < h).then_some((i, j))
        };
        // A map without obstacles keeps no values: free everywhere.
        let free = |i: i64, j: i64| {
            f.values().is_empty() || f64::from(f.values()[(j * w + i) as usize]) >= radius
        };
        let (s, t) = (cell(start)?, cell(goal)?);
        if !(free(s.0, s.1) && free(t.0, t.1)) {
            return None;
        }
        let ends = |c: (i64, i64)| g.cell_centre(c.0 as u32, c.1 as u32);
        let extra = (start - ends(s)).norm() + (goal - ends(t)).norm();
        if s == t {
            return Some((goal - start).norm());
        }
        let mut len = vec![f64::INFINITY; (w * h) as usize];
        len[(s.1 * w + s.0) as usize] = 0.0;
        let mut changed = true;
        while changed {
            changed = false;
            for j in 0..h {
                for i in 0..w {
                    let here = len[(j * w + i) as usize];
                    if !here.is_finite() {
                        continue;
                    }
                    for (di, dj) in [
                        (1, 0),
                        (-1, 0),
                        (0, 1),
                        (0, -1),
                        (1, 1),
                        (1, -1),
                        (-1, 1),
                        (-1, -1),
                    ] {
                        let (ni, nj) = (i + di, j + dj);
                        if ni < 0 || nj < 0 || ni >= w || nj >= h || !free(ni, nj) {
                            continue;
                        }
                        let diagonal = di != 0 && dj != 0;
                        if diagonal && !(free(ni, j) && free(i, nj)) {
                            continue;
                        }
                        let step = g.resolution * if diagonal { 2f64.sqrt() } else { 1.0 };
                        let n = (nj * w + ni) as usize;
                        if here + step < len[n] - 1e-12 {
                            len[n] = here + step;
                            changed = true;
                        }
                    }
                }
            }
        }
        let l = len[(t.1 * w + t.0) as usize];
        l.is_finite().then_some(l + extra)
    }

    #[test]
    fn a_star_finds_the_length_that_relaxing_every_cell_finds() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(26);
        let mut found = 0;
        for case in 0..300 {
            let (w, h) = (rng.gen_range(2..32u32), rng.gen_range(2..32u32));
            let geometry = GridGeometry {
                resolution: [0.05, 0.1, 1.0][case % 3],
                width: w,
                height: h,
                origin: pose(rng.gen_range(-5.0..5.0), rng.gen_range(-5.0..5.0), 0.0),
            };
            let density = rng.gen_range(0.0..0.4);
            let cells = (0..w * h)
                .map(|_| if rng.gen_bool(density) { 100 } else { 0 })
                .collect();
            let f = DistanceField::from_grid(
                &OccupancyGrid::new(geometry, cells).unwrap(),
                UnknownCells::Free,
            );
            let res = geometry.resolution;
            let radius = res * [0.0, 0.5, 1.0, 2.0][rng.gen_range(0..4)];
            let point = |rng: &mut rand::rngs::StdRng| {
                let (u, v) = (rng.gen_range(0.0..w as f64), rng.gen_range(0.0..h as f64));
                geometry.origin.translation * Point2::new(u * res, v * res)
            };
            let (a, b) = (point(&mut rng), point(&mut rng));
            let got = shortest_path_length(&f, a, b, radius);
            let want = relaxed_length(&f, a, b, radius);
            match (got, want) {
                (None, None) => {}
                (Some(x), Some(y)) => {
                    found += 1;
                    assert!(
                        (x - y).abs() <= 1e-9 * y.max(1.0),
                        "case {case}: {x} against {y}"
                    )
                }
                _ => panic!("case {case}: {got:?} against {want:?}"),
            }
        }
        assert!(found > 100, "only {found} cases with a path");
    }
}
