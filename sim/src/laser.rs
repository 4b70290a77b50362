//! The simulated laser: a planar scanner ray-cast on the map's obstacle cells and on the
//! moving obstacles (discs), as `sensor_msgs/LaserScan` holds it.
//!
//! Beam `k` leaves the laser at `angle_min + k × angle_increment` (counter-clockwise from
//! the laser's x axis) and stops at the first obstacle cell it enters (a grid traversal,
//! Amanatides & Woo, "A fast voxel traversal algorithm", 1987) or at the first disc it
//! meets, whichever is closer. A beam that meets nothing within `range_max` reads `+inf`
//! (REP 117's "no return"); a beam that leaves the map meets nothing beyond it.
//!
//! ```
//! use fleet_core::geometry::{pose, Point2};
//! use fleet_sim::laser::{Laser, LaserConfig};
//! use fleet_core::map::{GridGeometry, OccupancyGrid, UnknownCells};
//! use fleet_sim::maps::SimMap;
//!
//! // 10 m x 10 m of free 0.05 m cells around the origin.
//! let geometry = GridGeometry { resolution: 0.05, width: 200, height: 200, origin: pose(-5.0, -5.0, 0.0) };
//! let map = SimMap::from_grid("free", OccupancyGrid::new(geometry, vec![0; 40_000])?, UnknownCells::Free);
//! let laser = Laser::new(LaserConfig::default());
//! // A person of radius 0.25 m, 2 m ahead of a laser at the map's centre.
//! let ranges = laser.cast(&map, &[(Point2::new(2.0, 0.0), 0.25)], &pose(0.0, 0.0, 0.0));
//! assert_eq!(ranges.len(), 360);
//! assert!((ranges[180] - 1.75).abs() < 1e-5);
//! assert!(ranges[0].is_infinite());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use fleet_core::geometry::{Point2, Pose2, Vector2};

use crate::maps::SimMap;

/// The laser's settings; the defaults are a 360° scanner of 1° beams, 0.1 to 12 m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaserConfig {
    /// Number of beams.
    pub beams: usize,
    /// Angle of the first beam, rad.
    pub angle_min: f64,
    /// Angle between two beams, rad.
    pub angle_increment: f64,
    /// Shortest valid range, m.
    pub range_min: f64,
    /// Longest valid range, m.
    pub range_max: f64,
    /// Scans per second, Hz.
    pub rate: f64,
    /// The laser's pose on the robot (`base_footprint -> base_scan`).
    pub mount: Pose2,
}

impl Default for LaserConfig {
    fn default() -> LaserConfig {
        LaserConfig {
            beams: 360,
            angle_min: -std::f64::consts::PI,
            angle_increment: std::f64::consts::TAU / 360.0,
            range_min: 0.1,
            range_max: 12.0,
            rate: 10.0,
            mount: fleet_core::geometry::pose(0.1, 0.0, 0.0),
        }
    }
}

/// A scan: the ranges of one sweep, in the laser's frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scan {
    /// Stamp on the episode's clock, s.
    pub time: f64,
    /// One range per beam, m (`+inf`: no return).
    pub ranges: Vec<f32>,
}

/// The laser (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Laser {
    config: LaserConfig,
}

impl Laser {
    /// A laser with these settings.
    pub fn new(config: LaserConfig) -> Laser {
        Laser { config }
    }

    /// The settings.
    pub fn config(&self) -> &LaserConfig {
        &self.config
    }

    /// The ranges seen by a laser at `laser` (its pose in the map frame) among the map's
    /// obstacle cells and the `discs` (centre, radius) in the map frame.
    pub fn cast(&self, map: &SimMap, discs: &[(Point2<f64>, f64)], laser: &Pose2) -> Vec<f32> {
        let c = &self.config;
        let origin = Point2::from(laser.translation.vector);
        let yaw = laser.rotation.angle();
        (0..c.beams)
            .map(|k| {
                let a = yaw + c.angle_min + k as f64 * c.angle_increment;
                let dir = Vector2::new(a.cos(), a.sin());
                let mut r = grid_hit(map, origin, dir, c.range_max);
                for &(centre, radius) in discs {
                    if let Some(t) = disc_hit(origin, dir, centre, radius) {
                        r = r.min(t);
                    }
                }
                if r <= c.range_max {
                    r as f32
                } else {
                    f32::INFINITY
                }
            })
            .collect()
    }

    /// The scan's points in the frame the laser's pose `laser` is given in, for the beams
    /// with a valid range.
    pub fn points(&self, ranges: &[f32], laser: &Pose2) -> Vec<Point2<f64>> {
        let c = &self.config;
        ranges
            .iter()
            .enumerate()
            .filter(|(_, r)| {
                let r = f64::from(**r);
                r.is_finite() && r >= c.range_min && r <= c.range_max
            })
            .map(|(k, &r)| {
                let a = c.angle_min + k as f64 * c.angle_increment;
                laser * Point2::new(f64::from(r) * a.cos(), f64::from(r) * a.sin())
            })
            .collect()
    }
}

/// The distance along the unit direction `dir` from `p` to the first obstacle cell of the
/// map, or infinity if none is met within `max` metres.
fn grid_hit(map: &SimMap, p: Point2<f64>, dir: Vector2<f64>, max: f64) -> f64 {
    let g = &map.grid().geometry;
    let res = g.resolution;
    // In the grid's own frame, in cells: cell (i, j) spans [i, i + 1) x [j, j + 1).
    let q = g.origin.inverse_transform_point(&p);
    let d = g.origin.inverse_transform_vector(&dir);
    let (x, y) = (q.x / res, q.y / res);
    let (mut i, mut j) = (x.floor() as i64, y.floor() as i64);
    let (w, h) = (i64::from(g.width), i64::from(g.height));
    if map.is_obstacle(i, j) {
        return 0.0;
    }
    let step_i: i64 = if d.x > 0.0 { 1 } else { -1 };
    let step_j: i64 = if d.y > 0.0 { 1 } else { -1 };
    // Distance (in cells) along the ray to the next vertical / horizontal cell boundary,
    // and between two of them.
    let next = |pos: f64, cell: i64, step: i64, comp: f64| {
        if comp == 0.0 {
            f64::INFINITY
        } else {
            let boundary = if step > 0 {
                cell as f64 + 1.0
            } else {
                cell as f64
            };
            (boundary - pos) / comp
        }
    };
    let mut t_i = next(x, i, step_i, d.x);
    let mut t_j = next(y, j, step_j, d.y);
    let dt_i = if d.x == 0.0 {
        f64::INFINITY
    } else {
        1.0 / d.x.abs()
    };
    let dt_j = if d.y == 0.0 {
        f64::INFINITY
    } else {
        1.0 / d.y.abs()
    };
    let max_cells = max / res;
    loop {
        let t = t_i.min(t_j);
        if t > max_cells {
            return f64::INFINITY;
        }
        if t_i < t_j {
            i += step_i;
            t_i += dt_i;
        } else {
            j += step_j;
            t_j += dt_j;
        }
        // Left the grid and heading away from it: nothing more to meet.
        if (i < 0 && step_i < 0)
            || (i >= w && step_i > 0)
            || (j < 0 && step_j < 0)
            || (j >= h && step_j > 0)
        {
            return f64::INFINITY;
        }
        if map.is_obstacle(i, j) {
            return t * res;
        }
    }
}

/// The distance along the unit direction `dir` from `p` to the disc of `centre` and
/// `radius`, if the ray meets it from outside.
fn disc_hit(p: Point2<f64>, dir: Vector2<f64>, centre: Point2<f64>, radius: f64) -> Option<f64> {
    let f = centre - p;
    let b = f.dot(&dir);
    let c = f.norm_squared() - radius * radius;
    if c <= 0.0 {
        // Inside the disc: the laser is in the obstacle.
        return Some(0.0);
    }
    let disc = b * b - c;
    if b <= 0.0 || disc < 0.0 {
        return None;
    }
    Some(b - disc.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use fleet_core::geometry::pose;

    /// The reference: march along the beam in 1 mm steps until a point lies in an obstacle
    /// cell (the map's own lookup) or in a disc.
    fn marched(map: &SimMap, discs: &[(Point2<f64>, f64)], laser: &Pose2, a: f64, max: f64) -> f64 {
        let o = Point2::from(laser.translation.vector);
        let a = laser.rotation.angle() + a;
        let dir = Vector2::new(a.cos(), a.sin());
        let mut t = 0.0;
        while t <= max {
            let p = o + dir * t;
            if map.is_obstacle_at(p) || discs.iter().any(|(c, r)| (p - c).norm() <= *r) {
                return t;
            }
            t += 0.001;
        }
        f64::INFINITY
    }

    #[test]
    fn ranges_match_a_fine_march_on_an_mrpb_map() {
        let map = SimMap::builtin("office02").unwrap();
        let laser = Laser::new(LaserConfig::default());
        let discs = [(Point2::new(-10.5, 8.9), 0.25)];
        for at in [
            pose(-12.547, 8.542, 0.3),
            pose(0.0, 0.0, -2.0),
            pose(13.3, -9.6, 1.57),
        ] {
            let ranges = laser.cast(&map, &discs, &at);
            for (k, &r) in ranges.iter().enumerate() {
                let a = -std::f64::consts::PI + k as f64 * std::f64::consts::TAU / 360.0;
                let want = marched(&map, &discs, &at, a, 12.0);
                if want.is_infinite() {
                    assert!(
                        r.is_infinite() || f64::from(r) > 11.99,
                        "beam {k}: {r} vs none"
                    );
                } else {
                    assert!(
                        (f64::from(r) - want).abs() < 0.0015,
                        "beam {k} at {at:?}: {r} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn points_lie_on_what_the_beams_hit() {
        // Every wall within 12 m.
        let map = crate::testutil::open_room(12.0);
        let laser = Laser::new(LaserConfig::default());
        let at = pose(1.0, -2.0, 0.7);
        let ranges = laser.cast(&map, &[], &at);
        let points = laser.points(&ranges, &at);
        assert_eq!(points.len(), 360);
        // Every point is on the boundary of a wall cell: inside one within a millimetre.
        for p in points {
            let dir = (p - Point2::from(at.translation.vector)).normalize();
            assert!(map.is_obstacle_at(p + dir * 1e-3), "{p:?}");
            assert!(!map.is_obstacle_at(p - dir * 1e-3), "{p:?}");
        }
    }

    #[test]
    fn nothing_in_range_reads_infinity() {
        let map = crate::testutil::open_room(40.0);
        let laser = Laser::new(LaserConfig::default());
        let ranges = laser.cast(&map, &[], &pose(0.0, 0.0, 0.0));
        assert!(ranges.iter().all(|r| r.is_infinite()));
        assert!(laser.points(&ranges, &pose(0.0, 0.0, 0.0)).is_empty());
    }
}
