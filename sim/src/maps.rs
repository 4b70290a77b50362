//! The worlds robots drive in: the ten MRPB maps embedded in the library (so the simulator
//! runs from any directory once installed), any ROS `map_server` map loaded from its YAML, and
//! the distance field that tells every part of the simulator how far the closest obstacle is.
//!
//! The simulator has one map per world and takes it as the ground truth: collisions, planning
//! and the planners' obstacle checks all read the same [`DistanceField`]. How unknown cells
//! (value -1) count is chosen once, when the map is built; [`UnknownCells::Free`] is the
//! default, as in `metrics.md`.
//!
//! ```
//! use fleet_sim::maps::SimMap;
//!
//! let map = SimMap::builtin("room02")?;
//! assert_eq!(map.grid().geometry.resolution, 0.05);
//! assert!(SimMap::builtin("atlantis").unwrap_err().to_string().contains("office02"));
//! # Ok::<(), fleet_sim::maps::MapLoadError>(())
//! ```

use std::path::Path;

use fleet_core::distance::DistanceField;
use fleet_core::geometry::Point2;
use fleet_core::map::{MapError, MapYaml, OccupancyGrid, UnknownCells, MRPB_MAPS};

/// A map compiled into the library: its name, the text of its YAML and the bytes of its image.
struct Embedded {
    name: &'static str,
    yaml: &'static str,
    image: &'static [u8],
}

/// The embedded maps of the names `fleet_core::with_mrpb_maps!` gives.
macro_rules! embedded {
    ($($name:literal),* $(,)?) => {
        [$(Embedded {
            name: $name,
            yaml: include_str!(concat!("../../maps/mrpb/", $name, "/map.yaml")),
            image: include_bytes!(concat!("../../maps/mrpb/", $name, "/map.pgm")),
        }),*]
    };
}

/// The MRPB maps (Wen et al., "MRPB 1.0: A Unified Benchmark for the Evaluation of Mobile
/// Robot Local Planning Approaches", ICRA 2021), 0.05 m per cell, as shipped in `maps/mrpb`:
/// the names of [`MRPB_MAPS`], in its order.
static EMBEDDED: [Embedded; MRPB_MAPS.len()] = fleet_core::with_mrpb_maps!(embedded);

/// The names of the built-in maps, in alphabetical order.
pub fn builtin_names() -> impl Iterator<Item = &'static str> {
    EMBEDDED.iter().map(|m| m.name)
}

/// Why a map could not be had.
#[derive(Debug, thiserror::Error)]
pub enum MapLoadError {
    /// The name is none of the built-in maps.
    #[error("unknown map `{name}`: the built-in maps are {known}")]
    UnknownMap {
        /// The name asked for.
        name: String,
        /// The built-in maps' names, comma-separated.
        known: String,
    },
    /// A built-in map's embedded image did not decode (a corrupt build).
    #[error("built-in map `{name}`: cannot decode its embedded image: {source}")]
    Decode {
        /// The map.
        name: String,
        /// What the decoder said.
        source: image::ImageError,
    },
    /// The map's YAML or image is wrong, or a file could not be read.
    #[error(transparent)]
    Map(#[from] MapError),
}

/// A map ready for simulation: the occupancy grid and its distance field.
#[derive(Debug, Clone)]
pub struct SimMap {
    name: String,
    grid: OccupancyGrid,
    field: DistanceField,
    /// Which cells are obstacles (row-major from the bottom row), as the field counts them.
    obstacles: Vec<bool>,
}

/// Writes the built-in map called `name` as `map_server` files, `<dir>/<name>/map.yaml` and
/// its image, as `maps/mrpb/` holds them (for tools that read map files, as the HTML report).
pub fn write_builtin(name: &str, dir: &Path) -> std::io::Result<()> {
    let Some(map) = EMBEDDED.iter().find(|m| m.name == name) else {
        return Err(std::io::Error::new(
            std::io::ErrorKind::NotFound,
            format!("no built-in map {name}"),
        ));
    };
    let folder = dir.join(name);
    std::fs::create_dir_all(&folder)?;
    std::fs::write(folder.join("map.yaml"), map.yaml)?;
    std::fs::write(folder.join("map.pgm"), map.image)
}

impl SimMap {
    /// The built-in map called `name` (one of [`builtin_names`]), unknown cells free.
    pub fn builtin(name: &str) -> Result<SimMap, MapLoadError> {
        SimMap::builtin_with(name, UnknownCells::Free)
    }

    /// The built-in map called `name`, with unknown cells counted as `unknown` says.
    pub fn builtin_with(name: &str, unknown: UnknownCells) -> Result<SimMap, MapLoadError> {
        let map =
            EMBEDDED
                .iter()
                .find(|m| m.name == name)
                .ok_or_else(|| MapLoadError::UnknownMap {
                    name: name.to_owned(),
                    known: builtin_names().collect::<Vec<_>>().join(", "),
                })?;
        let yaml_path = format!("<built-in>/{name}/map.yaml");
        let meta = MapYaml::parse(map.yaml, Path::new(&yaml_path))?;
        let image = image::load_from_memory(map.image).map_err(|source| MapLoadError::Decode {
            name: name.to_owned(),
            source,
        })?;
        let grid = OccupancyGrid::from_image(&image, &meta)?;
        Ok(SimMap::from_grid(name, grid, unknown))
    }

    /// A `map_server` map from its YAML file (the image path relative to the YAML's folder);
    /// the map is named after the YAML's folder, or the file stem if it has no folder.
    pub fn from_yaml_path(
        path: impl AsRef<Path>,
        unknown: UnknownCells,
    ) -> Result<SimMap, MapLoadError> {
        let path = path.as_ref();
        let grid = OccupancyGrid::load_yaml(path)?;
        let name = path
            .parent()
            .and_then(|p| p.file_name())
            .or_else(|| path.file_stem())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| path.display().to_string());
        Ok(SimMap::from_grid(name, grid, unknown))
    }

    /// A map from a grid already built (e.g. received as `nav_msgs/OccupancyGrid`).
    pub fn from_grid(
        name: impl Into<String>,
        grid: OccupancyGrid,
        unknown: UnknownCells,
    ) -> SimMap {
        let obstacles = grid.obstacle_mask(unknown);
        let field = DistanceField::from_mask(grid.geometry, &obstacles);
        SimMap {
            name: name.into(),
            grid,
            field,
            obstacles,
        }
    }

    /// The map's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The occupancy grid.
    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    /// Whether cell `(i, j)` is an obstacle; cells outside the grid are not.
    #[inline]
    pub fn is_obstacle(&self, i: i64, j: i64) -> bool {
        let g = &self.grid.geometry;
        if i < 0 || j < 0 || i >= i64::from(g.width) || j >= i64::from(g.height) {
            return false;
        }
        self.obstacles[j as usize * g.width as usize + i as usize]
    }

    /// Whether the map-frame point `p` lies in an obstacle cell.
    #[inline]
    pub fn is_obstacle_at(&self, p: Point2<f64>) -> bool {
        let (u, v) = self.grid.geometry.to_cell(p);
        // Cell (i, j) spans u in [i - 0.5, i + 0.5).
        u.is_finite()
            && v.is_finite()
            && self.is_obstacle((u + 0.5).floor() as i64, (v + 0.5).floor() as i64)
    }

    /// The distance field of the grid's obstacles.
    pub fn field(&self) -> &DistanceField {
        &self.field
    }

    /// The distance from the map-frame point `p` to the closest obstacle in metres; infinite
    /// on a map without obstacle.
    pub fn clearance(&self, p: Point2<f64>) -> f64 {
        clearance(&self.field, p)
    }
}

/// The distance from the map-frame point `p` to the closest obstacle of `field` in metres
/// (bicubic sample); infinite when the field has no obstacle. Non-finite points are
/// infinitely far from nothing: they give 0, so that a robot that lost its pose counts as
/// colliding.
#[inline]
pub fn clearance(field: &DistanceField, p: Point2<f64>) -> f64 {
    if !(p.x.is_finite() && p.y.is_finite()) {
        return 0.0;
    }
    field.sample(p).unwrap_or(f64::INFINITY)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_map_decodes() {
        for name in builtin_names() {
            let map = SimMap::builtin(name).unwrap();
            let g = map.grid().geometry;
            assert_eq!(g.resolution, 0.05, "{name}");
            assert!(g.width >= 50 && g.height >= 50, "{name}");
            assert!(map.field().has_obstacle(), "{name}");
        }
    }

    #[test]
    fn the_builtin_maps_are_the_mrpb_maps() {
        assert!(builtin_names().eq(MRPB_MAPS));
    }

    #[test]
    fn unknown_name_lists_the_known_ones() {
        let err = SimMap::builtin("office03").unwrap_err().to_string();
        assert!(err.contains("unknown map `office03`"), "{err}");
        for name in builtin_names() {
            assert!(err.contains(name), "{err}");
        }
    }

    #[test]
    fn yaml_path_loads_the_same_grid_as_the_embedded_copy() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../maps/mrpb/room02/map.yaml");
        let from_disk = SimMap::from_yaml_path(&path, UnknownCells::Free).unwrap();
        let embedded = SimMap::builtin("room02").unwrap();
        assert_eq!(from_disk.name(), "room02");
        assert_eq!(from_disk.grid(), embedded.grid());
    }

    #[test]
    fn missing_yaml_is_an_error_naming_the_file() {
        let err = SimMap::from_yaml_path("/nonexistent/world.yaml", UnknownCells::Free)
            .unwrap_err()
            .to_string();
        assert!(err.contains("/nonexistent/world.yaml"), "{err}");
    }

    #[test]
    fn clearance_of_a_non_finite_point_is_zero() {
        let map = SimMap::builtin("empty_world").unwrap();
        assert_eq!(map.clearance(Point2::new(f64::NAN, 0.0)), 0.0);
    }
}
