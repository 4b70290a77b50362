//! Distance to the closest obstacle: the exact Euclidean distance transform of an occupancy
//! grid, and bicubic sampling of it at the robot's position.
//!
//! The transform is Felzenszwalb & Huttenlocher's ("Distance transforms of sampled functions",
//! 2012), separable in two passes. Along columns, the 1-D transform of a binary function is the
//! distance to the nearest obstacle cell of the column, found by one scan up and one scan down
//! (both run along rows of memory, so they vectorise). Along rows, the lower envelope of the
//! parabolas `(q - p)² + g(p)²` gives the exact squared distance. Rows are independent and run
//! in parallel. For every cell the result is the distance from its centre to the centre of
//! the nearest obstacle cell, times the resolution: what `scipy.ndimage.distance_transform_edt`
//! and OpenCV's `DIST_L2` with `DIST_MASK_PRECISE` compute.
//!
//! Sampling is cubic convolution with a = -0.5 (Catmull-Rom, as Ceres' `BiCubicInterpolator`)
//! over the 4 x 4 cells around the point, indices clamped at the border, the result clamped
//! at 0.
//!
//! ```
//! use fleet_core::distance::DistanceField;
//! use fleet_core::geometry::{Point2, Pose2};
//! use fleet_core::map::{GridGeometry, OccupancyGrid, UnknownCells};
//!
//! // A 5 x 1 corridor of 1 m cells with an obstacle in the middle.
//! let geometry = GridGeometry { resolution: 1.0, width: 5, height: 1, origin: Pose2::identity() };
//! let grid = OccupancyGrid::new(geometry, vec![0, 0, 100, 0, 0]).unwrap();
//! let field = DistanceField::from_grid(&grid, UnknownCells::Free);
//! assert_eq!(field.cell(0, 0), Some(2.0));
//! // At the centre of cell 0 (x = 0.5 m) the sample is the cell's value.
//! assert_eq!(field.sample(Point2::new(0.5, 0.5)), Some(2.0));
//! ```

use rayon::prelude::*;

use crate::geometry::Point2;
use crate::map::{GridGeometry, OccupancyGrid, UnknownCells};

/// Marks "no obstacle in this column" in the column pass.
const NONE: u32 = u32::MAX;

/// The distance from each cell's centre to the centre of the nearest obstacle cell, in metres,
/// with the grid's geometry so that it can be sampled at map-frame points.
#[derive(Debug, Clone, PartialEq)]
pub struct DistanceField {
    geometry: GridGeometry,
    /// Row-major from the bottom row; empty when the grid has no obstacle.
    metres: Vec<f32>,
    /// 1 / resolution, for sampling.
    inv_res: f64,
}

impl DistanceField {
    /// The field of an occupancy grid: obstacles are cells of value 100, and unknown cells too
    /// if `unknown` says so.
    pub fn from_grid(grid: &OccupancyGrid, unknown: UnknownCells) -> DistanceField {
        DistanceField::from_mask(grid.geometry, &grid.obstacle_mask(unknown))
    }

    /// The field of a costmap: obstacles are cells of cost at least `lethal`.
    pub fn from_costmap(grid: &OccupancyGrid, lethal: i8) -> DistanceField {
        DistanceField::from_mask(grid.geometry, &grid.cost_mask(lethal))
    }

    /// The field of an obstacle mask (row-major from the bottom row, `geometry.cells()` long).
    ///
    /// # Panics
    /// If the mask's length is not the geometry's number of cells (a programming error: grids
    /// are checked when they are built).
    pub fn from_mask(geometry: GridGeometry, obstacle: &[bool]) -> DistanceField {
        let (w, h) = (geometry.width as usize, geometry.height as usize);
        assert_eq!(obstacle.len(), w * h, "mask does not match the geometry");
        let metres = if obstacle.iter().any(|&o| o) {
            let res = geometry.resolution;
            transform(w, h, obstacle, |d2| (d2.sqrt() * res) as f32)
        } else {
            Vec::new()
        };
        DistanceField {
            geometry,
            metres,
            inv_res: 1.0 / geometry.resolution,
        }
    }

    /// The grid geometry the field lies on.
    pub fn geometry(&self) -> &GridGeometry {
        &self.geometry
    }

    /// Whether the grid has at least one obstacle cell; without one every distance is
    /// unbounded and [`sample`](Self::sample) gives `None`.
    pub fn has_obstacle(&self) -> bool {
        !self.metres.is_empty()
    }

    /// The field's values in metres, row-major from the bottom row; empty without obstacle.
    pub fn values(&self) -> &[f32] {
        &self.metres
    }

    /// The value at cell `(i, j)` in metres; `None` if the grid has no obstacle.
    ///
    /// # Panics
    /// If the cell is outside the grid.
    pub fn cell(&self, i: u32, j: u32) -> Option<f64> {
        assert!(i < self.geometry.width && j < self.geometry.height);
        self.metres
            .get(j as usize * self.geometry.width as usize + i as usize)
            .map(|&d| d as f64)
    }

    /// The distance to the closest obstacle at the map-frame point `p`, in metres, by
    /// bicubic interpolation; `None` if the grid has no obstacle. Points outside the grid take
    /// the border cells' values (clamped indices). Coordinates must be finite.
    #[inline]
    pub fn sample(&self, p: Point2<f64>) -> Option<f64> {
        // Into the grid's frame (the origin's rotation is a unit complex: no trigonometry).
        let g = self.geometry.origin.inverse_transform_point(&p);
        self.sample_cell(g.x * self.inv_res - 0.5, g.y * self.inv_res - 0.5)
    }

    /// The bicubic sample at continuous cell coordinates `(u, v)`: cell `(i, j)` has its
    /// centre at `(i, j)`.
    #[inline]
    pub fn sample_cell(&self, u: f64, v: f64) -> Option<f64> {
        if self.metres.is_empty() {
            return None;
        }
        let (w, h) = (self.geometry.width as i64, self.geometry.height as i64);
        let (fu, fv) = (u.floor(), v.floor());
        let (tu, tv) = (u - fu, v - fv);
        // `as` saturates, so points far outside clamp to the border instead of overflowing.
        let (iu, iv) = (fu as i64, fv as i64);
        let cols = [-1, 0, 1, 2].map(|k| (iu.saturating_add(k)).clamp(0, w - 1) as usize);
        let mut rows = [0.0; 4];
        for (m, row) in rows.iter_mut().enumerate() {
            let j = (iv.saturating_add(m as i64 - 1)).clamp(0, h - 1) as usize;
            let line = &self.metres[j * w as usize..(j + 1) * w as usize];
            *row = catmull_rom(cols.map(|i| line[i] as f64), tu);
        }
        Some(catmull_rom(rows, tv).max(0.0))
    }
}

/// Cubic convolution (a = -0.5) through `p[0..4]` at offsets -1, 0, 1, 2, evaluated at
/// `t` in [0, 1) past `p[1]`.
#[inline]
fn catmull_rom(p: [f64; 4], t: f64) -> f64 {
    let a = 0.5 * (-p[0] + 3.0 * p[1] - 3.0 * p[2] + p[3]);
    let b = 0.5 * (2.0 * p[0] - 5.0 * p[1] + 4.0 * p[2] - p[3]);
    let c = 0.5 * (p[2] - p[0]);
    p[1] + t * (c + t * (b + t * a))
}

/// The exact squared Euclidean distance transform of an obstacle mask, in cells²: for each
/// cell the squared distance from its centre to the nearest obstacle cell's centre;
/// `f32::INFINITY` everywhere if there is no obstacle. `mask` is row-major, `width` a row.
pub fn squared_edt(width: usize, height: usize, mask: &[bool]) -> Vec<f32> {
    transform(width, height, mask, |d2| d2 as f32)
}

/// The distance transform, with each cell's squared distance (cells², possibly infinite)
/// mapped through `value` on its way out.
fn transform(
    width: usize,
    height: usize,
    mask: &[bool],
    value: impl Fn(f64) -> f32 + Sync,
) -> Vec<f32> {
    assert_eq!(mask.len(), width * height, "mask does not match the size");
    if width == 0 || height == 0 {
        return Vec::new();
    }
    let column = column_distances(width, height, mask);
    let mut out = vec![0.0_f32; width * height];
    out.par_chunks_mut(width)
        .zip(column.par_chunks(width))
        .for_each_init(
            || RowScratch::new(width),
            |scratch, (out_row, g_row)| scratch.row(g_row, out_row, &value),
        );
    out
}

/// Per cell, the distance in cells to the nearest obstacle cell of its column, or [`NONE`].
fn column_distances(width: usize, height: usize, mask: &[bool]) -> Vec<u32> {
    let mut g = vec![NONE; width * height];
    // Upwards: distance to the nearest obstacle at or below.
    for (cell, &m) in g[..width].iter_mut().zip(&mask[..width]) {
        if m {
            *cell = 0;
        }
    }
    for j in 1..height {
        let (done, rest) = g.split_at_mut(j * width);
        let below = &done[(j - 1) * width..];
        let m = &mask[j * width..(j + 1) * width];
        for ((cell, &b), &m) in rest[..width].iter_mut().zip(below).zip(m) {
            *cell = if m { 0 } else { b.saturating_add(1) };
        }
    }
    // Downwards: the nearest obstacle at or above, if closer.
    for j in (0..height - 1).rev() {
        let (head, tail) = g.split_at_mut((j + 1) * width);
        let above = &tail[..width];
        for (cell, &a) in head[j * width..].iter_mut().zip(above) {
            *cell = (*cell).min(a.saturating_add(1));
        }
    }
    g
}

/// Buffers of the row pass, reused across the rows one thread handles.
struct RowScratch {
    /// Positions of the parabolas of the lower envelope.
    v: Vec<usize>,
    /// Boundaries between envelope parabolas.
    z: Vec<f64>,
    /// f(q) = g(q)², the parabolas' heights.
    f: Vec<f64>,
}

impl RowScratch {
    fn new(width: usize) -> RowScratch {
        RowScratch {
            v: vec![0; width],
            z: vec![0.0; width + 1],
            f: vec![0.0; width],
        }
    }

    /// The 1-D squared distance transform of f(q) = g(q)² along one row (Felzenszwalb &
    /// Huttenlocher, algorithm DT(f)); cells with `g = NONE` carry no parabola.
    fn row(&mut self, g: &[u32], out: &mut [f32], value: &impl Fn(f64) -> f32) {
        let n = g.len();
        for (f, &g) in self.f.iter_mut().zip(g) {
            *f = if g == NONE {
                f64::INFINITY
            } else {
                (g as f64) * (g as f64)
            };
        }
        let (v, z, f) = (&mut self.v, &mut self.z, &self.f);
        // k is the index of the rightmost parabola of the envelope.
        let mut k: usize = 0;
        let mut empty = true;
        for q in 0..n {
            if f[q].is_infinite() {
                continue;
            }
            if empty {
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
                k = 0;
                empty = false;
                continue;
            }
            let qf = q as f64;
            let fq = f[q] + qf * qf;
            // Drop the parabolas that the new one hides; z[0] = -inf stops the loop at k = 0.
            let mut s;
            loop {
                let p = v[k] as f64;
                s = (fq - (f[v[k]] + p * p)) / (2.0 * (qf - p));
                if s > z[k] {
                    break;
                }
                k -= 1;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
        }
        if empty {
            out.iter_mut().for_each(|d| *d = value(f64::INFINITY));
            return;
        }
        let mut k = 0;
        for (q, d) in out.iter_mut().enumerate() {
            let qf = q as f64;
            while z[k + 1] < qf {
                k += 1;
            }
            let dq = qf - v[k] as f64;
            *d = value(dq * dq + f[v[k]]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{pose, Pose2};
    use rand::{Rng, SeedableRng};

    fn brute_force(width: usize, height: usize, mask: &[bool]) -> Vec<f32> {
        let obstacles: Vec<(i64, i64)> = (0..width * height)
            .filter(|&k| mask[k])
            .map(|k| ((k % width) as i64, (k / width) as i64))
            .collect();
        (0..width * height)
            .map(|k| {
                let (i, j) = ((k % width) as i64, (k / width) as i64);
                obstacles
                    .iter()
                    .map(|&(a, b)| ((a - i).pow(2) + (b - j).pow(2)) as f32)
                    .fold(f32::INFINITY, f32::min)
            })
            .collect()
    }

    #[test]
    fn transform_equals_brute_force_on_random_grids() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let shapes = [
            (1, 1),
            (1, 9),
            (9, 1),
            (2, 3),
            (17, 5),
            (5, 17),
            (32, 32),
            (41, 29),
        ];
        for &(w, h) in &shapes {
            for density in [0.0, 0.01, 0.05, 0.3, 0.9, 1.0] {
                let mask: Vec<bool> = (0..w * h).map(|_| rng.gen_bool(density)).collect();
                assert_eq!(
                    squared_edt(w, h, &mask),
                    brute_force(w, h, &mask),
                    "{w} x {h} at density {density}"
                );
            }
        }
    }

    #[test]
    fn transform_of_a_single_obstacle_is_the_euclidean_distance() {
        let (w, h) = (7, 4);
        let mut mask = vec![false; w * h];
        mask[w + 2] = true; // cell (2, 1)
        let d = squared_edt(w, h, &mask);
        // Cell (6, 3): dx = 4, dy = 2 -> 20.
        assert_eq!(d[3 * w + 6], 20.0);
        assert_eq!(d[w + 2], 0.0);
    }

    fn field(w: u32, h: u32, res: f64, origin: Pose2, mask: &[bool]) -> DistanceField {
        let geometry = GridGeometry {
            resolution: res,
            width: w,
            height: h,
            origin,
        };
        DistanceField::from_mask(geometry, mask)
    }

    fn random_field(seed: u64) -> DistanceField {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let (w, h) = (23, 17);
        let mask: Vec<bool> = (0..w * h).map(|_| rng.gen_bool(0.05)).collect();
        let origin = pose(-1.3, 2.1, 0.0);
        field(w as u32, h as u32, 0.05, origin, &mask)
    }

    #[test]
    fn no_obstacle_gives_no_distance() {
        let f = field(4, 3, 0.1, Pose2::identity(), &[false; 12]);
        assert!(!f.has_obstacle());
        assert_eq!(f.sample(Point2::new(0.2, 0.1)), None);
        assert_eq!(f.cell(1, 1), None);
        assert!(squared_edt(4, 3, &[false; 12])
            .iter()
            .all(|d| d.is_infinite()));
    }

    #[test]
    fn all_obstacle_is_zero_everywhere() {
        let f = field(4, 3, 0.1, Pose2::identity(), &[true; 12]);
        assert!(f.values().iter().all(|&d| d == 0.0));
        assert_eq!(f.sample(Point2::new(0.17, 0.22)), Some(0.0));
    }

    #[test]
    fn field_is_in_metres() {
        let mut mask = vec![false; 20];
        mask[0] = true;
        let f = field(5, 4, 0.05, Pose2::identity(), &mask);
        // Cell (3, 4 - 1 = 3): sqrt(9 + 9) * 0.05.
        let want = (18.0_f64).sqrt() * 0.05;
        assert!((f.cell(3, 3).unwrap() - want).abs() < 1e-7);
    }

    #[test]
    fn sample_at_cell_centres_is_the_cell_value() {
        let f = random_field(3);
        let g = *f.geometry();
        for j in 0..g.height {
            for i in 0..g.width {
                let s = f.sample(g.cell_centre(i, j)).unwrap();
                let c = f.cell(i, j).unwrap();
                assert!((s - c).abs() < 1e-9, "cell ({i}, {j}): {s} vs {c}");
            }
        }
    }

    #[test]
    fn sample_is_continuous() {
        let f = random_field(4);
        let g = *f.geometry();
        // Across cell boundaries (u and v integers +- epsilon), on a fine sweep of the map.
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        for _ in 0..2000 {
            let u = rng.gen_range(-2.0..g.width as f64 + 1.0);
            let v = rng.gen_range(-2.0..g.height as f64 + 1.0);
            let (a, b) = (
                f.sample_cell(u, v).unwrap(),
                f.sample_cell(u + 1e-9, v - 1e-9).unwrap(),
            );
            assert!((a - b).abs() < 1e-6, "jump at ({u}, {v}): {a} vs {b}");
        }
        for k in 0..g.width as i64 {
            let u = k as f64;
            let (a, b) = (
                f.sample_cell(u - 1e-10, 3.3).unwrap(),
                f.sample_cell(u + 1e-10, 3.3).unwrap(),
            );
            assert!((a - b).abs() < 1e-6, "jump at u = {u}: {a} vs {b}");
        }
    }

    #[test]
    fn sample_between_cells_is_catmull_rom() {
        // One row of values 0 1 4 9 16 along a line (d = column index squared would need an
        // obstacle layout; use a 1-D corridor instead): obstacle at column 0, so the field is
        // 0, 1, 2, 3, 4, 5 cells. Catmull-Rom reproduces a linear function exactly.
        let mut mask = vec![false; 6];
        mask[0] = true;
        let f = field(6, 1, 1.0, Pose2::identity(), &mask);
        for u in [1.25, 2.5, 3.75] {
            assert!((f.sample_cell(u, 0.0).unwrap() - u).abs() < 1e-12);
        }
        // Near the border the clamped index bends it: at u = 0.5 the points are
        // p = (0, 0, 1, 2): a = 0.5 (0 + 0 - 3 + 2) = -0.5, b = 0.5 (0 - 0 + 4 - 2) = 1,
        // c = 0.5 (1 - 0) = 0.5: 0 + 0.5 (0.5 + 0.5 (1 + 0.5 (-0.5))) = 0.4375.
        assert!((f.sample_cell(0.5, 0.0).unwrap() - 0.4375).abs() < 1e-12);
    }

    #[test]
    fn sample_is_never_negative() {
        // An obstacle cell between free ones: the cubic undershoots, the clamp keeps 0.
        let mut mask = vec![false; 9];
        mask[4] = true;
        let f = field(9, 1, 1.0, Pose2::identity(), &mask);
        for k in 0..80 {
            assert!(f.sample_cell(k as f64 * 0.1, 0.0).unwrap() >= 0.0);
        }
    }

    #[test]
    fn rotated_origin_samples_the_rotated_grid() {
        // The same mask with the origin rotated by 90 degrees: sampling the map-frame centre of
        // each cell gives the cell's value, and a point rotated with the origin samples what the
        // unrotated grid gives at the unrotated point.
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let (w, h) = (13_u32, 7_u32);
        let mask: Vec<bool> = (0..w * h).map(|_| rng.gen_bool(0.1)).collect();
        let straight = field(w, h, 0.1, Pose2::identity(), &mask);
        let yaw = 0.7_f64;
        let origin = pose(3.0, -2.0, yaw);
        let rotated = field(w, h, 0.1, origin, &mask);
        for _ in 0..500 {
            let (gx, gy) = (rng.gen_range(0.0..1.3), rng.gen_range(0.0..0.7));
            let (s, c) = yaw.sin_cos();
            let (x, y) = (3.0 + c * gx - s * gy, -2.0 + s * gx + c * gy);
            let a = rotated.sample(Point2::new(x, y)).unwrap();
            let b = straight.sample(Point2::new(gx, gy)).unwrap();
            assert!((a - b).abs() < 1e-9, "({gx}, {gy}): {a} vs {b}");
        }
        let c = rotated.geometry().cell_centre(5, 2);
        let got = rotated.sample(c).unwrap();
        assert!((got - rotated.cell(5, 2).unwrap()).abs() < 1e-9);
        // And the rotation matters: without it the point lands elsewhere.
        assert!(c.x > 3.0 && c.y > -2.0);
    }

    #[test]
    fn far_outside_points_clamp_to_the_border() {
        let f = random_field(9);
        let far = f.sample(Point2::new(1e12, -1e12)).unwrap();
        let g = *f.geometry();
        assert_eq!(far, f.cell(g.width - 1, 0).unwrap());
    }
}
