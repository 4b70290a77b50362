//! The local costmap, as nav2's rolling-window costmap publishes it: a square window around
//! the robot in the odometry frame, lethal cells from the static map and from the laser's
//! returns, and the inflation layer's costs around them.
//!
//! The window (6 m x 6 m of 0.05 m cells by default) is axis-aligned in `odom`, its origin
//! on the resolution's grid, the robot in its middle cell. A cell is lethal when its centre,
//! brought into the map frame through the localization's `map -> odom`, lies in an obstacle
//! cell of the static map, or when a scan point (brought into `odom` through the odometry)
//! falls in it. Every other cell gets the cost of nav2's inflation layer from its distance
//! `d` to the nearest lethal cell (centre to centre): `INSCRIBED` (253) within the inscribed
//! radius, `252 exp(-cost_scaling_factor (d - inscribed_radius))` (rounded down) within the
//! inflation radius, free (0) beyond. Costs go out on the 0..100 scale of nav2's
//! `Costmap2DPublisher`: 254 (lethal) is 100, 253 is 99, `1 + 97 (c - 1) / 251` for costs 1
//! to 252 and 0 for free.
//!
//! ```
//! use fleet_core::geometry::{pose, Point2};
//! use fleet_sim::costmap::{CostmapConfig, LocalCostmap};
//! use fleet_sim::maps::SimMap;
//!
//! let map = SimMap::builtin("office02")?;
//! let mut costmap = LocalCostmap::new(CostmapConfig::default());
//! // The robot at its spawn pose, where its odometry frame starts: map and odom agree.
//! let spawn = pose(-12.547, 8.542, 0.0);
//! costmap.update(&map, &spawn, Point2::origin(), &[Point2::new(1.0, 0.0)]);
//! let grid = costmap.grid();
//! assert_eq!((grid.geometry.width, grid.geometry.height), (120, 120));
//! // The scan point is lethal, and the cells next to it are inflated.
//! assert_eq!(costmap.cost_at(Point2::new(1.0, 0.0)), Some(100));
//! assert_eq!(costmap.cost_at(Point2::new(1.2, 0.0)), Some(99));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use fleet_core::distance::DistanceField;
use fleet_core::geometry::{Point2, Pose2};
use fleet_core::map::{GridGeometry, OccupancyGrid};

use crate::maps::SimMap;

/// nav2's costs: lethal, and within the inscribed radius.
pub const LETHAL: u8 = 254;
pub const INSCRIBED: u8 = 253;

/// The costmap's settings; the defaults are nav2_bringup's local costmap for a robot of
/// radius 0.25 m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostmapConfig {
    /// Side of the square window, m.
    pub size: f64,
    /// Metres per cell.
    pub resolution: f64,
    /// The robot's inscribed radius, m.
    pub inscribed_radius: f64,
    /// The inflation layer's `inflation_radius`, m.
    pub inflation_radius: f64,
    /// The inflation layer's `cost_scaling_factor`, 1/m.
    pub cost_scaling_factor: f64,
    /// Updates per second, Hz.
    pub rate: f64,
}

impl Default for CostmapConfig {
    fn default() -> CostmapConfig {
        CostmapConfig {
            size: 6.0,
            resolution: 0.05,
            inscribed_radius: 0.25,
            inflation_radius: 0.55,
            cost_scaling_factor: 3.0,
            rate: 5.0,
        }
    }
}

/// nav2's inflation cost (0..=254) of a cell `d` metres from the nearest lethal cell.
pub fn inflation_cost(config: &CostmapConfig, d: f64) -> u8 {
    if d <= 0.0 {
        LETHAL
    } else if d <= config.inscribed_radius {
        INSCRIBED
    } else if d <= config.inflation_radius {
        let factor = (-config.cost_scaling_factor * (d - config.inscribed_radius)).exp();
        (f64::from(INSCRIBED - 1) * factor) as u8
    } else {
        0
    }
}

/// A nav2 cost (0..=255) on the `OccupancyGrid` scale (-1..=100), as nav2's publisher
/// translates it.
pub fn to_occupancy(cost: u8) -> i8 {
    match cost {
        0 => 0,
        253 => 99,
        254 => 100,
        255 => -1,
        c => (1 + (97 * (i32::from(c) - 1)) / 251) as i8,
    }
}

/// The rolling local costmap (see the module docs).
#[derive(Debug, Clone)]
pub struct LocalCostmap {
    config: CostmapConfig,
    cells: u32,
    grid: OccupancyGrid,
    lethal: DistanceField,
}

impl LocalCostmap {
    /// An empty costmap around the origin of `odom`.
    pub fn new(config: CostmapConfig) -> LocalCostmap {
        let cells = (config.size / config.resolution).round().max(1.0) as u32;
        let geometry = GridGeometry {
            resolution: config.resolution,
            width: cells,
            height: cells,
            origin: Pose2::identity(),
        };
        let n = geometry.cells();
        LocalCostmap {
            config,
            cells,
            grid: OccupancyGrid {
                geometry,
                data: vec![0; n],
            },
            lethal: DistanceField::from_mask(geometry, &vec![false; n]),
        }
    }

    /// The settings.
    pub fn config(&self) -> &CostmapConfig {
        &self.config
    }

    /// Rebuilds the window around the robot at `robot` (its position in `odom`), from the
    /// static map seen through `map_to_odom` and the scan points `scan` (in `odom`).
    pub fn update(
        &mut self,
        map: &SimMap,
        map_to_odom: &Pose2,
        robot: Point2<f64>,
        scan: &[Point2<f64>],
    ) {
        let res = self.config.resolution;
        let n = self.cells;
        let geometry = window(res, n, robot);
        let (ox, oy) = (geometry.origin.translation.x, geometry.origin.translation.y);
        let mut mask = vec![false; geometry.cells()];
        for j in 0..n {
            for i in 0..n {
                let centre = Point2::new(
                    ox + (f64::from(i) + 0.5) * res,
                    oy + (f64::from(j) + 0.5) * res,
                );
                if map.is_obstacle_at(map_to_odom * centre) {
                    mask[(j * n + i) as usize] = true;
                }
            }
        }
        for p in scan {
            let (u, v) = ((p.x - ox) / res, (p.y - oy) / res);
            if u >= 0.0 && v >= 0.0 && u < f64::from(n) && v < f64::from(n) {
                mask[v as usize * n as usize + u as usize] = true;
            }
        }
        self.lethal = DistanceField::from_mask(geometry, &mask);
        let data = if self.lethal.has_obstacle() {
            self.lethal
                .values()
                .iter()
                .map(|&d| to_occupancy(inflation_cost(&self.config, f64::from(d))))
                .collect()
        } else {
            vec![0; geometry.cells()]
        };
        self.grid = OccupancyGrid { geometry, data };
    }

    /// The costmap as it goes out (`OccupancyGrid` costs, geometry in `odom`).
    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    /// The distance field of the lethal cells, in `odom`: what the planners check against.
    pub fn lethal_field(&self) -> &DistanceField {
        &self.lethal
    }

    /// The published cost of the cell holding the `odom` point `p`, if in the window.
    pub fn cost_at(&self, p: Point2<f64>) -> Option<i8> {
        let g = &self.grid.geometry;
        let (u, v) = g.to_cell(p);
        let (i, j) = ((u + 0.5).floor(), (v + 0.5).floor());
        if i < 0.0 || j < 0.0 || i >= f64::from(g.width) || j >= f64::from(g.height) {
            return None;
        }
        Some(self.grid.data[j as usize * g.width as usize + i as usize])
    }
}

/// nav2's rolling window of `n` x `n` cells of `res` metres around `robot`, aligned to the
/// grid of `res`: its origin `floor(robot / res) - n / 2` cells.
fn window(res: f64, n: u32, robot: Point2<f64>) -> GridGeometry {
    let half = f64::from(n / 2);
    GridGeometry {
        resolution: res,
        width: n,
        height: n,
        origin: Pose2::translation(
            ((robot.x / res).floor() - half) * res,
            ((robot.y / res).floor() - half) * res,
        ),
    }
}

/// The distance field of scan points alone, on a window of the costmap's size around
/// `robot` (in the points' frame): what the potential field is repelled by.
pub fn scan_field(
    config: &CostmapConfig,
    robot: Point2<f64>,
    scan: &[Point2<f64>],
) -> DistanceField {
    let res = config.resolution;
    let n = (config.size / res).round().max(1.0) as u32;
    let geometry = window(res, n, robot);
    let (ox, oy) = (geometry.origin.translation.x, geometry.origin.translation.y);
    let mut mask = vec![false; geometry.cells()];
    for p in scan {
        let (u, v) = ((p.x - ox) / res, (p.y - oy) / res);
        if u >= 0.0 && v >= 0.0 && u < f64::from(n) && v < f64::from(n) {
            mask[v as usize * n as usize + u as usize] = true;
        }
    }
    DistanceField::from_mask(geometry, &mask)
}

#[cfg(test)]
mod tests {
    use super::*;
    use fleet_core::geometry::pose;

    #[test]
    fn costs_follow_nav2s_inflation_and_publisher() {
        let c = CostmapConfig::default();
        // Worked by hand: 0.4 m is 0.15 m past the inscribed radius.
        let want = (252.0 * (-3.0_f64 * 0.15).exp()) as u8;
        assert_eq!(want, 160);
        assert_eq!(inflation_cost(&c, 0.4), 160);
        assert_eq!(to_occupancy(160), (1 + 97 * 159 / 251) as i8);
        assert_eq!(to_occupancy(160), 62);
        assert_eq!(inflation_cost(&c, 0.0), 254);
        assert_eq!(inflation_cost(&c, 0.25), 253);
        assert_eq!(inflation_cost(&c, 0.56), 0);
        assert_eq!(to_occupancy(1), 1);
        assert_eq!(to_occupancy(252), 98);
        // Costs fall with distance.
        let mut last = 255;
        for k in 0..=60 {
            let cost = inflation_cost(&c, k as f64 * 0.01);
            assert!(cost <= last);
            last = cost;
        }
    }

    #[test]
    fn the_window_rolls_with_the_robot_in_odom() {
        // A wall along x = 2 in the map (cells x in [1.95, 2.0)), odom turned by 90°.
        let map =
            crate::testutil::walled("wall", (200, 200), pose(-5.0, -5.0, 0.0), |i, _| i == 139);
        let map_to_odom = pose(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let mut cm = LocalCostmap::new(CostmapConfig::default());
        // The robot at the map's origin: in odom the wall is along y = -2.
        cm.update(&map, &map_to_odom, Point2::origin(), &[]);
        let g = cm.grid().geometry;
        assert_eq!(
            g.origin.translation.vector,
            fleet_core::geometry::Vector2::new(-3.0, -3.0)
        );
        assert_eq!(cm.cost_at(Point2::new(0.5, -1.975)), Some(100));
        assert_eq!(cm.cost_at(Point2::new(0.5, 1.975)), Some(0));
        // Inflated on the robot's side, decaying.
        let a = cm.cost_at(Point2::new(0.5, -1.975 + 0.3)).unwrap();
        let b = cm.cost_at(Point2::new(0.5, -1.975 + 0.45)).unwrap();
        assert!(a > b && b > 0 && a < 99, "{a} {b}");
        // Moved 2.5 m away from the wall: the wall is outside the window.
        cm.update(&map, &map_to_odom, Point2::new(0.0, 2.5), &[]);
        assert!(cm.grid().data.iter().all(|&c| c == 0));
        assert!(!cm.lethal_field().has_obstacle());
    }
}
