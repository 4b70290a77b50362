//! Worlds and paths built in code for unit tests.

use fleet_core::geometry::{pose, Point2};
use fleet_core::map::{GridGeometry, OccupancyGrid, UnknownCells};

use crate::global_path::GlobalPath;
use crate::maps::SimMap;

/// A square room of `side` metres centred on the origin, 0.05 m cells, walled by its border
/// cells.
pub(crate) fn open_room(side: f64) -> SimMap {
    let n = (side / 0.05).round() as u32;
    let geometry = GridGeometry {
        resolution: 0.05,
        width: n,
        height: n,
        origin: pose(-side / 2.0, -side / 2.0, 0.0),
    };
    let mut cells = vec![0_i8; (n * n) as usize];
    for j in 0..n {
        for i in 0..n {
            if i == 0 || j == 0 || i == n - 1 || j == n - 1 {
                cells[(j * n + i) as usize] = 100;
            }
        }
    }
    let grid = OccupancyGrid::new(geometry, cells).expect("a valid grid");
    SimMap::from_grid("open_room", grid, UnknownCells::Free)
}

/// The path through the points `[x, y]`.
pub(crate) fn path_of(points: &[[f64; 2]]) -> GlobalPath {
    GlobalPath::new(points.iter().map(|&p| Point2::from(p)).collect()).expect("a valid path")
}
