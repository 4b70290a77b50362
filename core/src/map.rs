//! Occupancy grids: ROS `map_server` maps (YAML + image) and `nav_msgs/OccupancyGrid` data, as
//! one plain type, and the geometry that places its cells in the map frame.
//!
//! Pixels are converted exactly as ROS `map_server` does (`image_loader.cpp`): the mean of the
//! colour channels (the alpha channel included in trinary mode), inverted unless `negate`,
//! scaled to `occ = (255 - mean) / 255`, then `occ > occupied_thresh` is 100, `occ <
//! free_thresh` is 0, and in between is -1 (trinary), `1 + 98 (occ - free) / (occ_th - free)`
//! (scale, -1 where fully transparent), or the mean itself (raw). Image row 0 is the top of
//! the map; grid row 0 is the bottom.
//!
//! ```no_run
//! use fleet_core::map::OccupancyGrid;
//!
//! let grid = OccupancyGrid::load_yaml("maps/mrpb/office02/map.yaml")?;
//! println!("{} x {} cells of {} m", grid.geometry.width, grid.geometry.height, grid.geometry.resolution);
//! # Ok::<(), fleet_core::map::MapError>(())
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::geometry::{pose, Point2, Pose2};

/// The most cells a grid may have (a 16384 x 16384 map). A larger size in a header or a
/// message is taken as corrupt rather than allocated.
pub const MAX_CELLS: u64 = 1 << 28;

/// The most cells a grid may have along either side (3.3 km at 0.05 m). The distance
/// transform keeps a few buffers as long as a row per thread, so a grid of one very long row
/// would cost far more than its cells: a longer side is taken as corrupt.
pub const MAX_SIDE: u32 = 1 << 16;

/// Expands `$callback![...]` with the names of the ten MRPB maps (Wen et al., "MRPB 1.0: A
/// Unified Benchmark for the Evaluation of Mobile Robot Local Planning Approaches", ICRA
/// 2021) as string literals, in alphabetical order: the one list of them, for code that
/// needs literals (`include_bytes!` of each map); [`MRPB_MAPS`] is the same list as values.
#[macro_export]
macro_rules! with_mrpb_maps {
    ($callback:ident) => {
        $callback![
            "empty_world",
            "maze",
            "narrow_graph",
            "office01add",
            "office02",
            "office02_partially_unknown",
            "room02",
            "shopping_mall",
            "shopping_mall_partially_unknown",
            "track",
        ]
    };
}

macro_rules! names {
    ($($name:literal),* $(,)?) => {
        [$($name),*]
    };
}

/// The names of the ten MRPB maps, in alphabetical order (see [`with_mrpb_maps`]).
pub const MRPB_MAPS: [&str; 10] = with_mrpb_maps!(names);

/// Cell value of an occupied cell in an `OccupancyGrid`.
pub const OCCUPIED: i8 = 100;
/// The value of an unknown cell in an occupancy grid.
pub const UNKNOWN: i8 = -1;

/// Why a map could not be loaded or built.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    #[error("cannot read map file {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("bad map YAML {path}: {source}")]
    Yaml {
        path: PathBuf,
        source: serde_yaml::Error,
    },
    #[error("bad map YAML {path}: {reason}")]
    Field { path: PathBuf, reason: String },
    #[error("cannot read map image {path}: {source}")]
    Image {
        path: PathBuf,
        source: image::ImageError,
    },
    #[error("grid of {width} x {height} cells has {len} values")]
    SizeMismatch { width: u32, height: u32, len: usize },
    #[error(
        "grid of {width} x {height} cells is beyond the limit of {MAX_CELLS} cells, or of \
         {MAX_SIDE} cells a side"
    )]
    TooLarge { width: u64, height: u64 },
    #[error("grid of {width} x {height} cells has no cell")]
    Empty { width: u32, height: u32 },
    #[error("grid resolution must be a finite number of metres above 0, got {0}")]
    Resolution(f64),
    #[error("grid origin must be finite, got ({x}, {y}, yaw {yaw})")]
    Origin { x: f64, y: f64, yaw: f64 },
}

/// Where a grid's cells lie in the map frame.
///
/// Cell `(i, j)` (column `i`, row `j`, row 0 at the bottom) has its centre at
/// `origin + R(yaw) ((i + 0.5) res, (j + 0.5) res)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridGeometry {
    /// Metres per cell.
    pub resolution: f64,
    pub width: u32,
    pub height: u32,
    /// Pose of the lower-left corner of the lower-left cell.
    pub origin: Pose2,
}

impl GridGeometry {
    /// Checks the geometry: a positive resolution, a finite origin, a size with at least one
    /// cell, at most [`MAX_SIDE`] a side and at most [`MAX_CELLS`] in all.
    pub fn validate(&self) -> Result<(), MapError> {
        if !(self.resolution.is_finite() && self.resolution > 0.0) {
            return Err(MapError::Resolution(self.resolution));
        }
        let (o, r) = (self.origin.translation, self.origin.rotation);
        if !(o.x.is_finite() && o.y.is_finite() && r.re.is_finite() && r.im.is_finite()) {
            return Err(MapError::Origin {
                x: o.x,
                y: o.y,
                yaw: r.angle(),
            });
        }
        if self.width == 0 || self.height == 0 {
            return Err(MapError::Empty {
                width: self.width,
                height: self.height,
            });
        }
        if self.width as u64 * self.height as u64 > MAX_CELLS
            || self.width > MAX_SIDE
            || self.height > MAX_SIDE
        {
            return Err(MapError::TooLarge {
                width: self.width as u64,
                height: self.height as u64,
            });
        }
        Ok(())
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The continuous cell coordinates `(u, v)` of the map-frame point `p`: cell `(i, j)`
    /// has its centre at `(u, v) = (i, j)`.
    pub fn to_cell(&self, p: Point2<f64>) -> (f64, f64) {
        let g = self.origin.inverse_transform_point(&p);
        (g.x / self.resolution - 0.5, g.y / self.resolution - 0.5)
    }

    /// The map-frame centre of cell `(i, j)`.
    pub fn cell_centre(&self, i: u32, j: u32) -> Point2<f64> {
        let g = Point2::new(
            (i as f64 + 0.5) * self.resolution,
            (j as f64 + 0.5) * self.resolution,
        );
        self.origin * g
    }
}

/// How unknown cells (value -1) count for the distance to the closest obstacle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum UnknownCells {
    /// Unknown cells are free (the default of `metrics.md`).
    #[default]
    Free,
    /// Unknown cells are obstacles.
    Obstacle,
}

impl UnknownCells {
    /// Whether a cell of value `value` is an obstacle: 100, and -1 too when unknown cells are.
    #[inline]
    pub fn is_obstacle(self, value: i8) -> bool {
        value == OCCUPIED || (self == UnknownCells::Obstacle && value == UNKNOWN)
    }
}

/// An occupancy grid as `nav_msgs/OccupancyGrid` holds it: row-major from the bottom row,
/// values 0 (free) to 100 (occupied), -1 unknown.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    pub geometry: GridGeometry,
    pub data: Vec<i8>,
}

impl OccupancyGrid {
    /// The grid's identity from its content: `grid-` and the first 12 hexadecimal digits of
    /// the SHA3-256 of its resolution, width, height, origin (x, y, yaw as little-endian
    /// `f64`s and `u32`s) and cells. Two robots that load the same map get the same identity,
    /// so their runs group and pair without a map name; map_server publishes none.
    pub fn identity(&self) -> String {
        use sha3::{Digest, Sha3_256};
        let g = &self.geometry;
        let mut h = Sha3_256::new();
        h.update(g.resolution.to_le_bytes());
        h.update(g.width.to_le_bytes());
        h.update(g.height.to_le_bytes());
        h.update(g.origin.translation.x.to_le_bytes());
        h.update(g.origin.translation.y.to_le_bytes());
        h.update(g.origin.rotation.angle().to_le_bytes());
        let mut buf = [0u8; 4096];
        for chunk in self.data.chunks(buf.len()) {
            for (b, &c) in buf.iter_mut().zip(chunk) {
                *b = c as u8;
            }
            h.update(&buf[..chunk.len()]);
        }
        let digest = h.finalize();
        let hex: String = digest[..6].iter().map(|b| format!("{b:02x}")).collect();
        format!("grid-{hex}")
    }

    /// A grid from its geometry and cell values; the number of values must match the size.
    pub fn new(geometry: GridGeometry, data: Vec<i8>) -> Result<OccupancyGrid, MapError> {
        geometry.validate()?;
        if data.len() != geometry.cells() {
            return Err(MapError::SizeMismatch {
                width: geometry.width,
                height: geometry.height,
                len: data.len(),
            });
        }
        Ok(OccupancyGrid { geometry, data })
    }

    /// Whether each cell is an obstacle: value 100, and -1 too when `unknown` says so.
    pub fn obstacle_mask(&self, unknown: UnknownCells) -> Vec<bool> {
        self.data.iter().map(|&v| unknown.is_obstacle(v)).collect()
    }

    /// Whether each cell is an obstacle in a costmap: a cost of at least `lethal` (nav2's
    /// lethal cost is 100; the inflated costs below it are not obstacles, unknown cells -1
    /// are not either).
    pub fn cost_mask(&self, lethal: i8) -> Vec<bool> {
        self.data.iter().map(|&v| v >= lethal).collect()
    }

    /// Loads a `map_server` map from its YAML file; the image path is relative to the YAML's
    /// folder unless absolute. The one function here that opens files: it reads the two and
    /// hands their bytes to [`OccupancyGrid::from_files`].
    pub fn load_yaml(path: impl AsRef<Path>) -> Result<OccupancyGrid, MapError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| MapError::Io {
            path: path.to_owned(),
            source,
        })?;
        let meta = MapYaml::parse(&text, path)?;
        let image_path = match path.parent() {
            Some(dir) if meta.image.is_relative() => dir.join(&meta.image),
            _ => meta.image.clone(),
        };
        let image = std::fs::read(&image_path).map_err(|source| MapError::Io {
            path: image_path.clone(),
            source,
        })?;
        OccupancyGrid::from_image_bytes(&image, &image_path, &meta)
    }

    /// A `map_server` map from the text of its YAML and the bytes of its image, as they were
    /// read (from files, an archive, or embedded in a program); `yaml_path` names the YAML in
    /// errors and the image's folder is not looked at.
    pub fn from_files(
        yaml: &str,
        yaml_path: &Path,
        image: &[u8],
    ) -> Result<OccupancyGrid, MapError> {
        let meta = MapYaml::parse(yaml, yaml_path)?;
        OccupancyGrid::from_image_bytes(image, &meta.image, &meta)
    }

    /// Decodes a map image (PGM, PNG; the format told by its bytes) and converts it with the
    /// settings of its YAML; `name` names the image in errors. A binary 8-bit PGM, the format
    /// `map_saver` writes, is converted straight from its bytes, without a decoded copy.
    pub fn from_image_bytes(
        image: &[u8],
        name: &Path,
        meta: &MapYaml,
    ) -> Result<OccupancyGrid, MapError> {
        let image_error = |source| MapError::Image {
            path: name.to_owned(),
            source,
        };
        if image.starts_with(b"P5") {
            let decoder = image::codecs::pnm::PnmDecoder::new(std::io::Cursor::new(image))
                .map_err(image_error)?;
            let (cursor, header) = decoder.into_inner();
            let (w, h) = (header.width() as usize, header.height() as usize);
            let start = usize::try_from(cursor.position()).unwrap_or(usize::MAX);
            let pixels = image.get(start..).unwrap_or_default();
            if header.maximal_sample() == 255 && pixels.len() >= w * h {
                let geometry =
                    OccupancyGrid::image_geometry(header.width(), header.height(), meta)?;
                return OccupancyGrid::new(
                    geometry,
                    convert_pixels(&pixels[..w * h], w, h, 1, false, meta),
                );
            }
        }
        let image = image::ImageReader::new(std::io::Cursor::new(image))
            .with_guessed_format()
            .map_err(|source| MapError::Io {
                path: name.to_owned(),
                source,
            })?
            .decode()
            .map_err(image_error)?;
        OccupancyGrid::from_image(&image, meta)
    }

    /// The geometry of a `width` x `height` map image with the settings of its YAML, checked.
    fn image_geometry(width: u32, height: u32, meta: &MapYaml) -> Result<GridGeometry, MapError> {
        let geometry = GridGeometry {
            resolution: meta.resolution,
            width,
            height,
            origin: pose(meta.origin[0], meta.origin[1], meta.origin[2]),
        };
        geometry.validate()?;
        Ok(geometry)
    }

    /// Converts a decoded map image as `map_server` does, with the settings of its YAML.
    pub fn from_image(
        image: &image::DynamicImage,
        meta: &MapYaml,
    ) -> Result<OccupancyGrid, MapError> {
        use image::DynamicImage as D;
        let geometry = OccupancyGrid::image_geometry(image.width(), image.height(), meta)?;
        // The pixel bytes, their number of channels and whether the last one is alpha, as
        // SDL hands them to map_server. Deeper images are reduced to 8 bits first.
        let (bytes, channels, alpha): (std::borrow::Cow<[u8]>, usize, bool) = match image {
            D::ImageLuma8(i) => (i.as_raw().into(), 1, false),
            D::ImageLumaA8(i) => (i.as_raw().into(), 2, true),
            D::ImageRgb8(i) => (i.as_raw().into(), 3, false),
            D::ImageRgba8(i) => (i.as_raw().into(), 4, true),
            other if other.color().has_alpha() => (other.to_rgba8().into_raw().into(), 4, true),
            other if other.color().channel_count() >= 3 => {
                (other.to_rgb8().into_raw().into(), 3, false)
            }
            other => (other.to_luma8().into_raw().into(), 1, false),
        };
        let (w, h) = (geometry.width as usize, geometry.height as usize);
        OccupancyGrid::new(
            geometry,
            convert_pixels(&bytes, w, h, channels, alpha, meta),
        )
    }
}

/// The cells of a `w` x `h` image's pixel bytes (`channels` a pixel, the last one alpha if
/// `alpha`), top row first as images are, converted as `map_server` does into a grid's
/// bottom-row-first cells. One channel goes through a table of the 256 values.
fn convert_pixels(
    bytes: &[u8],
    w: usize,
    h: usize,
    channels: usize,
    alpha: bool,
    meta: &MapYaml,
) -> Vec<i8> {
    let avg_channels = if meta.mode == MapMode::Trinary || !alpha {
        channels
    } else {
        channels - 1
    };
    let mut data = vec![0_i8; w * h];
    let rows = bytes.chunks_exact(w * channels).enumerate().take(h);
    if channels == 1 {
        let table: Vec<i8> = (0..=255_u8)
            .map(|v| meta.convert(f64::from(v), 1))
            .collect();
        for (row, pixels) in rows {
            let out_row = &mut data[(h - 1 - row) * w..(h - row) * w];
            for (cell, &p) in out_row.iter_mut().zip(pixels) {
                *cell = table[usize::from(p)];
            }
        }
        return data;
    }
    for (row, pixels) in rows {
        let out_row = &mut data[(h - 1 - row) * w..(h - row) * w];
        for (cell, p) in out_row.iter_mut().zip(pixels.chunks_exact(channels)) {
            let sum: u32 = p[..avg_channels].iter().map(|&b| b as u32).sum();
            // As map_server: the last channel is read as alpha whenever there are several.
            let alpha_value = p[channels - 1];
            *cell = meta.convert(sum as f64 / avg_channels as f64, alpha_value);
        }
    }
    data
}

/// How `map_server` turns pixel values into occupancy (`mode` in the YAML).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MapMode {
    #[default]
    Trinary,
    Scale,
    Raw,
}

/// The settings of a `map_server` YAML file.
#[derive(Debug, Clone, PartialEq)]
pub struct MapYaml {
    pub image: PathBuf,
    pub resolution: f64,
    /// `[x, y, yaw]` of the lower-left corner of the lower-left pixel.
    pub origin: [f64; 3],
    pub negate: bool,
    pub occupied_thresh: f64,
    pub free_thresh: f64,
    pub mode: MapMode,
}

/// The YAML as written; `negate` may be 0/1 or a boolean.
#[derive(Deserialize)]
struct RawMapYaml {
    image: PathBuf,
    resolution: f64,
    origin: Vec<f64>,
    negate: IntOrBool,
    occupied_thresh: f64,
    free_thresh: f64,
    #[serde(default)]
    mode: MapMode,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum IntOrBool {
    Int(i64),
    Bool(bool),
}

impl MapYaml {
    /// Parses the text of a map YAML; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<MapYaml, MapError> {
        let raw: RawMapYaml = serde_yaml::from_str(text).map_err(|source| MapError::Yaml {
            path: path.to_owned(),
            source,
        })?;
        let field = |reason: String| MapError::Field {
            path: path.to_owned(),
            reason,
        };
        let origin: [f64; 3] = raw.origin.as_slice().try_into().map_err(|_| {
            field(format!(
                "`origin` must be [x, y, yaw], got {} numbers",
                raw.origin.len()
            ))
        })?;
        for (name, value) in [
            ("occupied_thresh", raw.occupied_thresh),
            ("free_thresh", raw.free_thresh),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(field(format!("`{name}` must be in [0, 1], got {value}")));
            }
        }
        if raw.free_thresh > raw.occupied_thresh {
            return Err(field(format!(
                "`free_thresh` ({}) is above `occupied_thresh` ({})",
                raw.free_thresh, raw.occupied_thresh
            )));
        }
        let negate = match raw.negate {
            IntOrBool::Int(i) => i != 0,
            IntOrBool::Bool(b) => b,
        };
        Ok(MapYaml {
            image: raw.image,
            resolution: raw.resolution,
            origin,
            negate,
            occupied_thresh: raw.occupied_thresh,
            free_thresh: raw.free_thresh,
            mode: raw.mode,
        })
    }

    /// The occupancy value of a pixel whose channels average `color_avg` (0..=255), with
    /// alpha `alpha` (0..=255; 1 for images without alpha), as `map_server` computes it.
    pub fn convert(&self, color_avg: f64, alpha: u8) -> i8 {
        let color_avg = if self.negate {
            255.0 - color_avg
        } else {
            color_avg
        };
        if self.mode == MapMode::Raw {
            // map_server stores the value as an unsigned char into the int8 grid.
            return color_avg as u8 as i8;
        }
        let occ = (255.0 - color_avg) / 255.0;
        if occ > self.occupied_thresh {
            OCCUPIED
        } else if occ < self.free_thresh {
            0
        } else if self.mode == MapMode::Trinary || alpha == 0 {
            -1
        } else {
            let ratio = (occ - self.free_thresh) / (self.occupied_thresh - self.free_thresh);
            (1.0 + 98.0 * ratio) as u8 as i8
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn yaml(extra: &str) -> MapYaml {
        let text = format!(
            "image: m.pgm\nresolution: 0.05\norigin: [1.0, 2.0, 0.0]\nnegate: 0\n\
             occupied_thresh: 0.65\nfree_thresh: 0.196\n{extra}"
        );
        MapYaml::parse(&text, Path::new("m.yaml")).unwrap()
    }

    #[test]
    fn trinary_pixels_by_hand() {
        let m = yaml("");
        // occ = (255 - p) / 255: 0 -> 1.0 (occupied), 254 -> 0.0039 (free), 205 -> 0.196
        // (not < 0.196: unknown), 89 -> 0.651 (occupied), 90 -> 0.647 (unknown),
        // 206 -> 0.192 (free).
        for (p, want) in [(0, 100), (254, 0), (205, -1), (89, 100), (90, -1), (206, 0)] {
            assert_eq!(m.convert(p as f64, 1), want, "pixel {p}");
        }
    }

    #[test]
    fn negate_swaps_black_and_white() {
        let m = yaml("").with_negate(true);
        assert_eq!(m.convert(255.0, 1), 100);
        assert_eq!(m.convert(0.0, 1), 0);
    }

    #[test]
    fn scale_mode_interpolates_and_respects_transparency() {
        let m = yaml("mode: scale\n");
        // p = 128: occ = 127/255 = 0.498; ratio = (0.498 - 0.196) / (0.65 - 0.196) = 0.6653;
        // 1 + 98 * 0.6653 = 66.2 -> 66.
        assert_eq!(m.convert(128.0, 255), 66);
        assert_eq!(m.convert(128.0, 0), -1);
        assert_eq!(m.convert(0.0, 0), 100);
    }

    #[test]
    fn raw_mode_keeps_the_value() {
        let m = yaml("mode: raw\n");
        assert_eq!(m.convert(42.0, 1), 42);
        assert_eq!(m.convert(100.0, 1), 100);
        // Above 127 the byte wraps into the int8 grid, as in map_server.
        assert_eq!(m.convert(254.0, 1), -2);
    }

    #[test]
    fn image_rows_are_flipped_and_rgba_is_averaged() {
        // 2 x 2 RGBA image: top row black (occupied), white; bottom row white, (205,205,205,255).
        let img = image::RgbaImage::from_raw(
            2,
            2,
            vec![
                0, 0, 0, 255, 255, 255, 255, 255, //
                255, 255, 255, 255, 205, 205, 205, 255,
            ],
        )
        .unwrap();
        let img = image::DynamicImage::ImageRgba8(img);
        // Trinary averages the alpha in: black -> (0+0+0+255)/4 = 63.75, occ = 0.75 -> 100;
        // (205*3+255)/4 = 217.5, occ = 0.147 -> free.
        let g = OccupancyGrid::from_image(&img, &yaml("")).unwrap();
        assert_eq!(g.data, vec![0, 0, 100, 0]);
        // Scale leaves alpha out: 205 -> occ 0.196 -> ratio 0 -> 1.
        let g = OccupancyGrid::from_image(&img, &yaml("mode: scale\n")).unwrap();
        assert_eq!(g.data, vec![0, 1, 100, 0]);
    }

    #[test]
    fn bad_yaml_is_a_clear_error() {
        let p = Path::new("x.yaml");
        let err = MapYaml::parse("image: a.pgm\nresolution: 0.05\n", p).unwrap_err();
        assert!(err.to_string().contains("missing field"), "{err}");
        assert!(err.to_string().contains("x.yaml"), "{err}");
        let text = "image: a.pgm\nresolution: 0.05\norigin: [0, 0]\nnegate: 0\n\
                    occupied_thresh: 0.65\nfree_thresh: 0.196\n";
        let err = MapYaml::parse(text, p).unwrap_err();
        assert!(err.to_string().contains("[x, y, yaw]"), "{err}");
        let err = MapYaml::parse("{{{", p).unwrap_err();
        assert!(matches!(err, MapError::Yaml { .. }), "{err}");
    }

    #[test]
    fn grid_size_must_match_its_data_and_be_sane() {
        let geo = |w, h, res| GridGeometry {
            resolution: res,
            width: w,
            height: h,
            origin: Pose2::identity(),
        };
        let err = OccupancyGrid::new(geo(3, 2, 0.1), vec![0; 5]).unwrap_err();
        assert_eq!(err.to_string(), "grid of 3 x 2 cells has 5 values");
        assert!(matches!(
            OccupancyGrid::new(geo(100_000, 100_000, 0.1), vec![]),
            Err(MapError::TooLarge { .. })
        ));
        assert!(matches!(
            OccupancyGrid::new(geo(0, 5, 0.1), vec![]),
            Err(MapError::Empty { .. })
        ));
        assert!(matches!(
            OccupancyGrid::new(geo(1, 1, 0.0), vec![0]),
            Err(MapError::Resolution(_))
        ));
        assert!(matches!(
            OccupancyGrid::new(geo(1, 1, f64::NAN), vec![0]),
            Err(MapError::Resolution(_))
        ));
    }

    #[test]
    fn rotated_origin_places_cells_by_its_yaw() {
        let g = GridGeometry {
            resolution: 0.5,
            width: 4,
            height: 4,
            origin: pose(1.0, 2.0, std::f64::consts::FRAC_PI_2),
        };
        // The grid's x axis points along the map's +y: cell (1, 0) has its centre at grid
        // (0.75, 0.25), i.e. map (1 - 0.25, 2 + 0.75).
        let c = g.cell_centre(1, 0);
        let (x, y) = (c.x, c.y);
        assert!(
            (x - 0.75).abs() < 1e-12 && (y - 2.75).abs() < 1e-12,
            "{x} {y}"
        );
        let (u, v) = g.to_cell(c);
        assert!((u - 1.0).abs() < 1e-12 && v.abs() < 1e-12, "{u} {v}");
    }

    #[test]
    fn binary_pgm_bytes_convert_as_the_decoded_image_does() {
        // Every grey level, in an image that is not square, under every mode: the straight
        // path from the PGM's bytes gives the grid that decoding the image first gives.
        let (w, h) = (37_u32, 11_u32);
        let pixels: Vec<u8> = (0..w * h).map(|k| (k * 7 % 256) as u8).collect();
        let mut pgm = format!("P5\n# a comment\n{w} {h}\n255\n").into_bytes();
        pgm.extend_from_slice(&pixels);
        let decoded = image::DynamicImage::ImageLuma8(
            image::GrayImage::from_raw(w, h, pixels.clone()).unwrap(),
        );
        for (extra, negate) in [
            ("", false),
            ("", true),
            ("mode: scale\n", false),
            ("mode: raw\n", false),
        ] {
            let meta = yaml(extra).with_negate(negate);
            let straight =
                OccupancyGrid::from_image_bytes(&pgm, Path::new("m.pgm"), &meta).unwrap();
            let slow = OccupancyGrid::from_image(&decoded, &meta).unwrap();
            assert_eq!(straight, slow, "mode {extra:?}");
        }
        // A PGM of another depth goes through the decoder: 16-bit samples, reduced to 8 bits.
        let mut deep = format!("P5\n{w} {h}\n65535\n").into_bytes();
        deep.extend(pixels.iter().flat_map(|&p| [p, p]));
        let g = OccupancyGrid::from_image_bytes(&deep, Path::new("m.pgm"), &yaml("")).unwrap();
        assert_eq!(g, OccupancyGrid::from_image(&decoded, &yaml("")).unwrap());
        // A truncated one is the decoder's clear error, not a short grid.
        let err =
            OccupancyGrid::from_image_bytes(&pgm[..pgm.len() - 5], Path::new("m.pgm"), &yaml(""))
                .unwrap_err();
        assert!(matches!(err, MapError::Image { .. }), "{err}");
    }

    impl MapYaml {
        fn with_negate(mut self, negate: bool) -> MapYaml {
            self.negate = negate;
            self
        }
    }

    #[test]
    fn a_grid_is_known_by_its_content() {
        let geometry = GridGeometry {
            resolution: 0.05,
            width: 3,
            height: 2,
            origin: crate::geometry::pose(-1.0, 2.0, 0.0),
        };
        let grid = |cells: Vec<i8>| OccupancyGrid::new(geometry, cells).unwrap();
        let a = grid(vec![0, 100, -1, 0, 0, 0]);
        assert_eq!(a.identity(), grid(vec![0, 100, -1, 0, 0, 0]).identity());
        assert_eq!(a.identity().len(), "grid-".len() + 12);
        assert!(a.identity().starts_with("grid-"));
        // One cell, or the origin, makes another map.
        assert_ne!(a.identity(), grid(vec![0, 100, -1, 0, 0, 100]).identity());
        let moved = OccupancyGrid::new(
            GridGeometry {
                origin: crate::geometry::pose(-1.0, 2.05, 0.0),
                ..geometry
            },
            vec![0, 100, -1, 0, 0, 0],
        )
        .unwrap();
        assert_ne!(a.identity(), moved.identity());
    }
}
