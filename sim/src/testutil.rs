//! Worlds and paths built in code for unit tests.

use fleet_core::geometry::{pose, Point2, Pose2};
use fleet_core::map::{GridGeometry, OccupancyGrid, UnknownCells};

use crate::global_path::GlobalPath;
use crate::maps::SimMap;

/// A world of `width` x `height` cells of 0.05 m, its lower-left corner at `origin`, the
/// cells `(i, j)` for which `wall` holds occupied and the others free.
pub(crate) fn walled(
    name: &str,
    (width, height): (u32, u32),
    origin: Pose2,
    wall: impl Fn(u32, u32) -> bool,
) -> SimMap {
    let geometry = GridGeometry {
        resolution: 0.05,
        width,
        height,
        origin,
    };
    let cells = (0..height)
        .flat_map(|j| (0..width).map(move |i| (i, j)))
        .map(|(i, j)| if wall(i, j) { 100 } else { 0 })
        .collect();
    let grid = OccupancyGrid::new(geometry, cells).expect("a valid grid");
    SimMap::from_grid(name, grid, UnknownCells::Free)
}

/// A square room of `side` metres centred on the origin, 0.05 m cells, walled by its border
/// cells.
pub(crate) fn open_room(side: f64) -> SimMap {
    let n = (side / 0.05).round() as u32;
    let origin = pose(-side / 2.0, -side / 2.0, 0.0);
    walled("open_room", (n, n), origin, |i, j| {
        i == 0 || j == 0 || i == n - 1 || j == n - 1
    })
}

/// The path through the points `[x, y]`.
pub(crate) fn path_of(points: &[[f64; 2]]) -> GlobalPath {
    GlobalPath::new(points.iter().map(|&p| Point2::from(p)).collect()).expect("a valid path")
}
