//! Distance to the closest obstacle: the exact Euclidean distance transform of an occupancy
//! grid, and bicubic sampling of it at the robot's position.
//!
//! The transform is separable (Felzenszwalb & Huttenlocher, "Distance transforms of sampled
//! functions", 2012): first `g`, the distance from each cell to the nearest obstacle cell of
//! its column, then along each row the exact squared distance `min_p (q - p)² + g(p)²`. For
//! every cell the result is the distance from its centre to the centre of the nearest obstacle
//! cell, times the resolution: what `scipy.ndimage.distance_transform_edt` and OpenCV's
//! `DIST_L2` with `DIST_MASK_PRECISE` compute.
//!
//! How it is fast (see `transform` and `RowSolver`; `benches/distance.rs` measures it):
//! - the grid is solved in bands of rows whose column distances stay in a core's cache: per
//!   band one sweep up (stored, as u16 when they fit) and one sweep down fused into the row
//!   step, so the grid's cells are read twice, a large grid's three times, and no mask is
//!   built;
//! - the row step looks near first: most cells of a map are within a few cells of an obstacle,
//!   and a vectorised pass over the 8 cells on each side settles them exactly; the others go
//!   on outwards, and rows far from everything take the lower envelope of parabolas, linear
//!   in the row whatever the distances;
//! - the loops are written for the compiler to vectorise, and compiled twice: for the
//!   baseline instruction set and for AVX2, chosen at run time (the same values either way);
//! - a large grid's bands are solved in parallel over the cores.
//!
//! A local costmap's field is sampled at a few poses before the next costmap replaces it:
//! [`DistanceField::sampled_from_costmap`] keeps the obstacles column by column and computes
//! a cell's value only when a sample reads it (`ObstacleColumns`), the same value the
//! transform gives that cell, to the bit.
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
use crate::map::{GridGeometry, OccupancyGrid, UnknownCells, OCCUPIED, UNKNOWN};

/// Marks "no obstacle in this column" in the column pass.
const NONE: u32 = u32::MAX;

/// The distance from each cell's centre to the centre of the nearest obstacle cell, in metres,
/// with the grid's geometry so that it can be sampled at map-frame points.
#[derive(Debug, Clone, PartialEq)]
pub struct DistanceField {
    geometry: GridGeometry,
    /// Row-major from the bottom row; empty when the grid has no obstacle, and for a field
    /// computed where it is sampled.
    metres: Vec<f32>,
    /// The obstacles by column, for a field computed where it is sampled
    /// ([`DistanceField::sampled_from_costmap`]).
    sampled: Option<ObstacleColumns>,
    /// 1 / resolution, for sampling.
    inv_res: f64,
}

/// The most cells of a costmap whose field [`DistanceField::local_costmap`] computes where
/// it is sampled: a 256 x 256 local costmap (nav2's are 3 to 10 m at 5 cm: 60 to 200 cells a
/// side).
pub const SAMPLED_MAX_CELLS: usize = 1 << 16;

/// A grid's obstacle cells by column, what a field computed where it is sampled keeps: a
/// cell's squared distance is the least over the columns, taken outwards from the cell's
/// own, of the column's distance squared plus the nearest obstacle row's, found by a binary
/// search, until a column is too far for any of its cells to be nearer. Exactly the
/// transform's value (the same integers, squared and summed).
#[derive(Debug, Clone, PartialEq)]
struct ObstacleColumns {
    /// The columns holding an obstacle, in increasing order.
    columns: Vec<u32>,
    /// Per such column, where its rows start in `rows`; one more entry, their end.
    starts: Vec<u32>,
    /// Each such column's obstacle rows, in increasing order.
    rows: Vec<u32>,
    /// The last block found: a robot's consecutive records (50 a second) mostly sample the
    /// same 16 cells.
    last: LastBlock,
}

/// A block of [`ObstacleColumns::squared_block`] and its cells; a value of the field, never
/// part of what it is (clones start without one, and it takes no part in comparisons).
#[derive(Debug, Default)]
struct LastBlock(std::sync::Mutex<Option<BlockAt>>);

/// A block's columns, its rows and their cells' squared distances.
type BlockAt = ([u32; 4], [u32; 4], Block);

/// Squared distances (cells², `None` without an obstacle) of a block's 4 x 4 cells, by row.
type Block = [[Option<u64>; 4]; 4];

impl Clone for LastBlock {
    fn clone(&self) -> Self {
        LastBlock::default()
    }
}

impl PartialEq for LastBlock {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl ObstacleColumns {
    /// The obstacles of `cells` (row-major from the bottom row, `width` a row), the cells for
    /// which `obstacle` holds: found in one pass over the cells, then sorted by column (a
    /// counting sort over the obstacles alone, which keeps each column's rows in order).
    fn of<T: Copy>(width: usize, cells: &[T], obstacle: impl Fn(T) -> bool) -> ObstacleColumns {
        if width == 0 {
            // No cell (a checked grid has none this narrow): no obstacle.
            return ObstacleColumns {
                columns: Vec::new(),
                starts: vec![0],
                rows: Vec::new(),
                last: LastBlock::default(),
            };
        }
        // The cells 16 at a time: their obstacles as the bits of a word (vector compares),
        // each then taken without a test of the cells around it. Most of a costmap is free.
        const STRETCH: usize = 16;
        let mut counts = vec![0u32; width];
        let mut found: Vec<(u32, u32)> = Vec::new();
        for (j, row) in cells.chunks_exact(width).enumerate() {
            for (k, stretch) in row.chunks(STRETCH).enumerate() {
                // Bit b: cell b of the stretch is an obstacle.
                let mut bits = stretch
                    .iter()
                    .enumerate()
                    .fold(0u32, |bits, (b, &v)| bits | (u32::from(obstacle(v)) << b));
                while bits != 0 {
                    let i = k * STRETCH + bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    counts[i] += 1;
                    found.push((i as u32, j as u32));
                }
            }
        }
        let columns: Vec<u32> = (0..width as u32)
            .filter(|&i| counts[i as usize] > 0)
            .collect();
        let mut next = counts;
        let mut starts = Vec::with_capacity(columns.len() + 1);
        let mut total = 0u32;
        for &i in &columns {
            starts.push(total);
            let n = next[i as usize];
            next[i as usize] = total;
            total += n;
        }
        starts.push(total);
        let mut rows = vec![0u32; found.len()];
        for (i, j) in found {
            rows[next[i as usize] as usize] = j;
            next[i as usize] += 1;
        }
        ObstacleColumns {
            columns,
            starts,
            rows,
            last: LastBlock::default(),
        }
    }

    /// The squared distance, in cells², from cell `(i, j)` to the nearest obstacle cell;
    /// `None` without one.
    fn squared(&self, i: u32, j: u32) -> Option<u64> {
        self.search([i], [j])[0][0]
    }

    /// [`search`](Self::search) of a bicubic sample's 4 x 4 cells (its clamped indices),
    /// the same values as [`squared`](Self::squared)'s cell by cell, the last block
    /// remembered.
    fn squared_block(&self, cols: [u32; 4], rows: [u32; 4]) -> Block {
        // A poisoned memo is only a memo: found again.
        let mut last = self.last.0.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((c, r, block)) = *last {
            if (c, r) == (cols, rows) {
                return block;
            }
        }
        let block = self.search(cols, rows);
        *last = Some((cols, rows, block));
        block
    }

    /// The squared distances of the cells `cols` x `rows` (each increasing by at most one
    /// from the one before), element `[n][m]` cell `(cols[m], rows[n])`: the columns taken
    /// outwards from the block's, each column's obstacle rows searched once per row of the
    /// block, until a column is too far for any of the cells to be nearer.
    fn search<const C: usize, const R: usize>(
        &self,
        cols: [u32; C],
        rows: [u32; R],
    ) -> [[Option<u64>; C]; R] {
        let (lo, hi) = (cols[0], cols[C - 1]);
        let at = self.columns.partition_point(|&c| c < lo);
        let (mut left, mut right) = (at, at);
        let mut best = [[None::<u64>; C]; R];
        // The largest of the cells' best values: `None` while a cell has none.
        let worst = |best: &[[Option<u64>; C]; R]| {
            best.iter()
                .flatten()
                .try_fold(0u64, |w, b| b.map(|b| w.max(b)))
        };
        loop {
            // The next column on either side and its least distance to the block's columns.
            let dl = left.checked_sub(1).map(|l| u64::from(lo - self.columns[l]));
            let dr = self
                .columns
                .get(right)
                .map(|&c| u64::from(c.saturating_sub(hi)));
            let (k, dx) = match (dl, dr) {
                (Some(a), Some(b)) if a <= b => (left - 1, a),
                (_, Some(b)) => (right, b),
                (Some(a), None) => (left - 1, a),
                (None, None) => break,
            };
            if worst(&best).is_some_and(|w| dx * dx >= w) {
                break;
            }
            if k < left {
                left -= 1;
            } else {
                right += 1;
            }
            let c = self.columns[k];
            let obstacle_rows = &self.rows[self.starts[k] as usize..self.starts[k + 1] as usize];
            for (n, &j) in rows.iter().enumerate() {
                let p = obstacle_rows.partition_point(|&r| r < j);
                let below = p.checked_sub(1).map(|q| j - obstacle_rows[q]);
                let above = obstacle_rows.get(p).map(|&r| r - j);
                let Some(dy) = below.into_iter().chain(above).min() else {
                    continue;
                };
                for (m, &i) in cols.iter().enumerate() {
                    let dx = u64::from(i.abs_diff(c));
                    let d2 = dx * dx + u64::from(dy) * u64::from(dy);
                    let b = &mut best[n][m];
                    *b = Some(b.map_or(d2, |b| b.min(d2)));
                }
            }
        }
        best
    }
}

impl DistanceField {
    /// The field of an occupancy grid: obstacles are cells of value 100, and unknown cells too
    /// if `unknown` says so.
    pub fn from_grid(grid: &OccupancyGrid, unknown: UnknownCells) -> DistanceField {
        // One plain comparison per cell, without a branch, for the loops to vectorise.
        match unknown {
            UnknownCells::Free => {
                DistanceField::from_cells(grid.geometry, &grid.data, |v| v == OCCUPIED)
            }
            UnknownCells::Obstacle => DistanceField::from_cells(grid.geometry, &grid.data, |v| {
                (v == OCCUPIED) | (v == UNKNOWN)
            }),
        }
    }

    /// The field of a costmap: obstacles are cells of cost at least `lethal`.
    pub fn from_costmap(grid: &OccupancyGrid, lethal: i8) -> DistanceField {
        DistanceField::from_cells(grid.geometry, &grid.data, move |v| v >= lethal)
    }

    /// The field of a local costmap for the records: up to [`SAMPLED_MAX_CELLS`] cells
    /// [`sampled_from_costmap`](Self::sampled_from_costmap) (its values computed where the
    /// records sample it), a larger grid's by the whole transform, whose cost does not ride
    /// on each sample (a sample of a computed-where-read field searches columns outwards, up
    /// to the grid's width).
    pub fn local_costmap(grid: &OccupancyGrid, lethal: i8) -> DistanceField {
        if grid.geometry.cells() <= SAMPLED_MAX_CELLS {
            DistanceField::sampled_from_costmap(grid, lethal)
        } else {
            DistanceField::from_costmap(grid, lethal)
        }
    }

    /// The field of a costmap as [`from_costmap`](Self::from_costmap) gives it, computed
    /// only at the cells read: its obstacles kept by column (one pass over the cells), each
    /// cell's value found when a sample or [`cell`](Self::cell) reads it. For a grid read at
    /// a few points before it is replaced, as a local costmap is; [`values`](Self::values)
    /// is empty.
    pub fn sampled_from_costmap(grid: &OccupancyGrid, lethal: i8) -> DistanceField {
        let g = grid.geometry;
        let obstacles = ObstacleColumns::of(g.width as usize, &grid.data, |v| v >= lethal);
        DistanceField {
            geometry: g,
            metres: Vec::new(),
            sampled: Some(obstacles),
            inv_res: 1.0 / g.resolution,
        }
    }

    /// The field of an obstacle mask (row-major from the bottom row, `geometry.cells()` long).
    ///
    /// # Panics
    /// If the mask's length is not the geometry's number of cells (a programming error: grids
    /// are checked when they are built).
    pub fn from_mask(geometry: GridGeometry, obstacle: &[bool]) -> DistanceField {
        DistanceField::from_cells(geometry, obstacle, |o| o)
    }

    /// The field of any cells (row-major from the bottom row, `geometry.cells()` long), the
    /// obstacles those for which `obstacle` holds; no mask is built on the way.
    fn from_cells<T: Copy + Sync>(
        geometry: GridGeometry,
        cells: &[T],
        obstacle: impl Fn(T) -> bool + Sync,
    ) -> DistanceField {
        let (w, h) = (geometry.width as usize, geometry.height as usize);
        assert_eq!(cells.len(), w * h, "mask does not match the geometry");
        let res = geometry.resolution;
        let metres = transform(Isa::detect(), w, h, cells, obstacle, |d2| {
            (d2.sqrt() * res) as f32
        })
        .unwrap_or_default();
        DistanceField {
            geometry,
            metres,
            sampled: None,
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
        match &self.sampled {
            None => !self.metres.is_empty(),
            Some(o) => !o.columns.is_empty(),
        }
    }

    /// The field's values in metres, row-major from the bottom row; empty without obstacle,
    /// and for a field computed where it is sampled.
    pub fn values(&self) -> &[f32] {
        &self.metres
    }

    /// The value at cell `(i, j)` (inside the grid), in metres; NaN without obstacle.
    #[inline]
    fn metres_at(&self, i: usize, j: usize) -> f32 {
        match &self.sampled {
            None => self.metres[j * self.geometry.width as usize + i],
            Some(o) => self.metres_of(o.squared(i as u32, j as u32)),
        }
    }

    /// A sampled field's squared distance (cells², `None` without an obstacle) in metres, as
    /// the transform turns its squared distances into metres.
    fn metres_of(&self, d2: Option<u64>) -> f32 {
        d2.map_or(f32::NAN, |d2| {
            ((d2 as f64).sqrt() * self.geometry.resolution) as f32
        })
    }

    /// The value at cell `(i, j)` in metres; `None` if the grid has no obstacle.
    ///
    /// # Panics
    /// If the cell is outside the grid.
    pub fn cell(&self, i: u32, j: u32) -> Option<f64> {
        assert!(i < self.geometry.width && j < self.geometry.height);
        self.has_obstacle()
            .then(|| self.metres_at(i as usize, j as usize) as f64)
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
        if !self.has_obstacle() {
            return None;
        }
        let (w, h) = (self.geometry.width as i64, self.geometry.height as i64);
        let (fu, fv) = (u.floor(), v.floor());
        let (tu, tv) = (u - fu, v - fv);
        // `as` saturates, so points far outside clamp to the border instead of overflowing.
        let (iu, iv) = (fu as i64, fv as i64);
        let cols = [-1, 0, 1, 2].map(|k| (iu.saturating_add(k)).clamp(0, w - 1) as usize);
        let js = [-1, 0, 1, 2].map(|k| (iv.saturating_add(k)).clamp(0, h - 1) as usize);
        let mut rows = [0.0; 4];
        match &self.sampled {
            None => {
                for (row, &j) in rows.iter_mut().zip(&js) {
                    let line = &self.metres[j * w as usize..(j + 1) * w as usize];
                    *row = catmull_rom(cols.map(|i| line[i] as f64), tu);
                }
            }
            // The 16 cells found together (they share their columns' searches).
            Some(o) => {
                let block = o.squared_block(cols.map(|i| i as u32), js.map(|j| j as u32));
                for (row, d2) in rows.iter_mut().zip(block) {
                    *row = catmull_rom(d2.map(|d2| self.metres_of(d2) as f64), tu);
                }
            }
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
    transform(Isa::detect(), width, height, mask, |m| m, |d2| d2 as f32)
        .unwrap_or_else(|| vec![f32::INFINITY; width * height])
}

/// The instruction set the transform's loops are compiled for, chosen once per transform
/// from what the processor has: the same code either way, so both give the same values
/// (tests run both against brute force).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Isa {
    /// What every processor of the target runs (SSE2 on x86-64).
    Baseline,
    /// x86-64 with AVX2: twice the lanes.
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Isa {
    fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
        Isa::Baseline
    }
}

/// The distance transform of `cells` (row-major, `width` a row), the obstacles those for
/// which `obstacle` holds, with each cell's squared distance (cells²) mapped through `value`
/// on its way out; `None` if there is no obstacle.
///
/// The grid is cut into bands of rows small enough that a band's column distances stay in a
/// core's cache, each band solved on its own (in parallel on a large grid):
/// 1. *Edges*, per band: each column's lowest and highest obstacle in the band, from which
///    follow, band after band, the distances into each band from the obstacles below and
///    above it.
/// 2. *Column distance*, per band: one sweep up stores the distance from each cell to the
///    nearest obstacle at or below it in its column (u16 when the grid is at most 65 535
///    rows high); one sweep down carries the distance to the nearest obstacle above, and
///    `g`, the distance to the nearest obstacle of the column, is the smaller of the two.
/// 3. *Row*, in the sweep down: the squared distance is `min_p (q - p)² + g(p)²` along the
///    row, by [`RowSolver`].
fn transform<T: Copy + Sync>(
    isa: Isa,
    width: usize,
    height: usize,
    cells: &[T],
    obstacle: impl Fn(T) -> bool + Sync,
    value: impl Fn(f64) -> f32 + Sync,
) -> Option<Vec<f32>> {
    assert_eq!(cells.len(), width * height, "mask does not match the size");
    if width == 0 || height == 0 {
        return None;
    }
    if height <= usize::from(u16::MAX) {
        transform_with::<u16, T>(isa, width, height, cells, &obstacle, &value)
    } else {
        transform_with::<u32, T>(isa, width, height, cells, &obstacle, &value)
    }
}

/// A distance along a column, in rows, as the column step stores it.
trait Below: Copy + Send + Sync + Eq + Ord + std::fmt::Debug {
    /// No obstacle (the largest value).
    const NONE: Self;
    /// At an obstacle.
    const ZERO: Self;
    /// `rows` rows further from the obstacle; `NONE` stays `NONE`.
    fn add(self, rows: usize) -> Self;
    /// A distance of `rows` rows (less than the grid's height).
    fn rows(rows: usize) -> Self;
    /// As a `u32`, `NONE` as [`NONE`].
    fn get(self) -> u32;
    /// The square of the distance clamped at [`CLAMP`], for the vectorised passes.
    fn clamped_square(self) -> i16;
    /// `self` if `keep`, else `NONE`, by a bit mask (a branch would keep loops scalar).
    fn or_none(self, keep: bool) -> Self;
    /// `self` if `keep`, else `ZERO`, by a bit mask.
    fn or_zero(self, keep: bool) -> Self;
}

/// The methods of [`Below`] written alike for each width: the clamped square and the masks.
macro_rules! below_masks {
    ($t:ty) => {
        #[inline(always)]
        fn clamped_square(self) -> i16 {
            let c = self.min(CLAMP as $t) as i16;
            c * c
        }
        #[inline(always)]
        fn or_none(self, keep: bool) -> $t {
            self | !<$t>::from(keep).wrapping_neg()
        }
        #[inline(always)]
        fn or_zero(self, keep: bool) -> $t {
            self & <$t>::from(keep).wrapping_neg()
        }
    };
}

impl Below for u16 {
    const NONE: u16 = u16::MAX;
    const ZERO: u16 = 0;
    #[inline(always)]
    fn add(self, rows: usize) -> u16 {
        // At most 65 535 rows: real distances stay below u16::MAX.
        self.saturating_add(rows.min(usize::from(u16::MAX)) as u16)
    }
    #[inline(always)]
    fn rows(rows: usize) -> u16 {
        rows as u16
    }
    #[inline(always)]
    fn get(self) -> u32 {
        if self == u16::MAX {
            NONE
        } else {
            u32::from(self)
        }
    }
    below_masks!(u16);
}

impl Below for u32 {
    const NONE: u32 = NONE;
    const ZERO: u32 = 0;
    #[inline(always)]
    fn add(self, rows: usize) -> u32 {
        self.saturating_add(rows.min(NONE as usize) as u32)
    }
    #[inline(always)]
    fn rows(rows: usize) -> u32 {
        rows as u32
    }
    #[inline(always)]
    fn get(self) -> u32 {
        self
    }
    below_masks!(u32);
}

/// Grids of fewer cells are transformed on the calling thread alone.
const MIN_PARALLEL_CELLS: usize = 1 << 18;
/// A band of rows holds at most this many bytes of column distances: about half a core's L2
/// cache, so that the sweep down reads what the sweep up wrote from the cache.
const BAND_BYTES: usize = 1 << 18;
/// Bands of rows per thread at least, for balance.
const ROW_BANDS_PER_THREAD: usize = 4;

/// How many rows each band of a `width` x `height` grid holds (the last may hold fewer).
fn band_rows<B: Below>(width: usize, height: usize, threads: usize) -> usize {
    let fit = BAND_BYTES / (width * std::mem::size_of::<B>()).max(1);
    let balance = if threads > 1 {
        height.div_ceil(threads * ROW_BANDS_PER_THREAD)
    } else {
        height
    };
    fit.min(balance).clamp(1, height)
}

fn transform_with<B: Below, T: Copy + Sync>(
    isa: Isa,
    width: usize,
    height: usize,
    cells: &[T],
    obstacle: &(impl Fn(T) -> bool + Sync),
    value: &(impl Fn(f64) -> f32 + Sync),
) -> Option<Vec<f32>> {
    // Small grids (a local costmap) stay on the calling thread: waking the pool would cost
    // more than it saves, and a robot's agent does this several times a second.
    let parallel = width * height >= MIN_PARALLEL_CELLS;
    let threads = if parallel {
        rayon::current_num_threads().max(1)
    } else {
        1
    };
    let band_rows = band_rows::<B>(width, height, threads);
    let bands = height.div_ceil(band_rows);
    let band_cells = band_rows * width;
    // Step 1: the distances into each band from the obstacles below (`from_below`) and above
    // (`from_above`) it, each `width` per band. One band has no neighbour.
    let (from_below, from_above) = if bands == 1 {
        (vec![B::NONE; width], vec![B::NONE; width])
    } else {
        let mut edges = vec![B::NONE; 2 * bands * width];
        let edge = |(band, edges): (usize, &mut [B])| {
            let cells = &cells[band * band_cells..((band + 1) * band_cells).min(cells.len())];
            let (low, high) = edges.split_at_mut(width);
            band_edges_on(isa, width, cells, low, high, obstacle);
        };
        if parallel {
            edges.par_chunks_mut(2 * width).enumerate().for_each(edge);
        } else {
            edges.chunks_mut(2 * width).enumerate().for_each(edge);
        }
        if edges
            .chunks(2 * width)
            .all(|e| e[..width].iter().all(|&l| l == B::NONE))
        {
            return None;
        }
        let rows = |band: usize| ((band + 1) * band_rows).min(height) - band * band_rows;
        let mut from_below = vec![B::NONE; bands * width];
        let mut from_above = vec![B::NONE; bands * width];
        for band in 1..bands {
            let (done, next) = from_below.split_at_mut(band * width);
            let under = &done[(band - 1) * width..];
            let high = &edges[(2 * band - 1) * width..2 * band * width];
            let n = rows(band - 1);
            for ((f, &u), &h) in next[..width].iter_mut().zip(under).zip(high) {
                *f = if h != B::ZERO {
                    B::rows(n + 1 - h.get() as usize)
                } else {
                    u.add(n)
                };
            }
        }
        for band in (0..bands - 1).rev() {
            let (next, done) = from_above.split_at_mut((band + 1) * width);
            let over = &done[..width];
            let low = &edges[2 * (band + 1) * width..(2 * band + 3) * width];
            let n = rows(band + 1);
            for ((f, &o), &l) in next[band * width..].iter_mut().zip(over).zip(low) {
                *f = if l != B::NONE { l.add(1) } else { o.add(n) };
            }
        }
        (from_below, from_above)
    };
    let mut out = field_buffer(width * height);
    let new_scratch = || BandScratch::<B>::new(width, band_rows, value);
    let band = |scratch: &mut BandScratch<B>, (band, out): (usize, &mut [f32])| {
        let cells = &cells[band * band_cells..band * band_cells + out.len()];
        let from_below = &from_below[band * width..(band + 1) * width];
        let from_above = &from_above[band * width..(band + 1) * width];
        solve_band_on(
            isa, width, cells, from_below, from_above, out, scratch, obstacle, value,
        )
    };
    let any = if parallel {
        out.par_chunks_mut(band_cells)
            .enumerate()
            .map_init(new_scratch, band)
            .reduce(|| false, |a, b| a | b)
    } else {
        let mut scratch = new_scratch();
        out.chunks_mut(band_cells)
            .enumerate()
            .fold(false, |any, b| band(&mut scratch, b) | any)
    };
    any.then_some(out)
}

/// Buffers of at least this many bytes ask the system for huge pages.
const HUGE_PAGE_BYTES: usize = 2 << 20;

/// A zeroed buffer of `cells` values for a field. A large one asks Linux for transparent
/// huge pages: a 4000 x 4000 field is 64 MB, 16 000 page faults in pages of 4 KiB, and the
/// kernel spent a third of the transform's time in them; in huge pages it is 32. Only advice:
/// where the system does not give them, the buffer is the same.
fn field_buffer(cells: usize) -> Vec<f32> {
    let buffer = vec![0.0_f32; cells];
    #[cfg(target_os = "linux")]
    {
        let start = buffer.as_ptr() as usize;
        let end = start + std::mem::size_of_val(buffer.as_slice());
        let (from, to) = (
            start.next_multiple_of(HUGE_PAGE_BYTES),
            end & !(HUGE_PAGE_BYTES - 1),
        );
        if to > from {
            // SAFETY: advice on pages of memory this function owns, not yet written (calloc
            // leaves a large buffer's pages untouched); the advice changes no value.
            unsafe {
                libc::madvise(from as *mut libc::c_void, to - from, libc::MADV_HUGEPAGE);
            }
        }
    }
    buffer
}

/// [`band_edges`] compiled for `isa`.
fn band_edges_on<B: Below, T: Copy>(
    isa: Isa,
    width: usize,
    cells: &[T],
    low: &mut [B],
    high: &mut [B],
    obstacle: &impl Fn(T) -> bool,
) {
    #[cfg(target_arch = "x86_64")]
    {
        /// # Safety
        /// Only on a processor with AVX2.
        #[target_feature(enable = "avx2")]
        unsafe fn avx2<B: Below, T: Copy>(
            width: usize,
            cells: &[T],
            low: &mut [B],
            high: &mut [B],
            obstacle: &impl Fn(T) -> bool,
        ) {
            band_edges(width, cells, low, high, obstacle)
        }
        if isa == Isa::Avx2 {
            // SAFETY: `Isa::Avx2` is chosen only where the processor has AVX2.
            return unsafe { avx2(width, cells, low, high, obstacle) };
        }
    }
    band_edges(width, cells, low, high, obstacle)
}

/// [`solve_band`] compiled for `isa`.
#[allow(clippy::too_many_arguments)]
fn solve_band_on<B: Below, T: Copy>(
    isa: Isa,
    width: usize,
    cells: &[T],
    from_below: &[B],
    from_above: &[B],
    out: &mut [f32],
    scratch: &mut BandScratch<B>,
    obstacle: &impl Fn(T) -> bool,
    value: &impl Fn(f64) -> f32,
) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        /// # Safety
        /// Only on a processor with AVX2.
        #[target_feature(enable = "avx2")]
        #[allow(clippy::too_many_arguments)]
        unsafe fn avx2<B: Below, T: Copy>(
            width: usize,
            cells: &[T],
            from_below: &[B],
            from_above: &[B],
            out: &mut [f32],
            scratch: &mut BandScratch<B>,
            obstacle: &impl Fn(T) -> bool,
            value: &impl Fn(f64) -> f32,
        ) -> bool {
            solve_band(
                width, cells, from_below, from_above, out, scratch, obstacle, value,
            )
        }
        if isa == Isa::Avx2 {
            // SAFETY: `Isa::Avx2` is chosen only where the processor has AVX2.
            return unsafe {
                avx2(
                    width, cells, from_below, from_above, out, scratch, obstacle, value,
                )
            };
        }
    }
    solve_band(
        width, cells, from_below, from_above, out, scratch, obstacle, value,
    )
}

/// Step 1 for one band (`cells`, whole rows of `width`): per column, how many rows above the
/// band's bottom row its lowest obstacle is (`low`, `NONE` if none), and one more than that
/// for its highest (`high`, 0 if none): a minimum and a maximum, for the loop to vectorise.
#[inline(always)]
fn band_edges<B: Below, T: Copy>(
    width: usize,
    cells: &[T],
    low: &mut [B],
    high: &mut [B],
    obstacle: &impl Fn(T) -> bool,
) {
    low.fill(B::NONE);
    high.fill(B::ZERO);
    for (r, row) in cells.chunks_exact(width).enumerate() {
        let (r, r1) = (B::rows(r), B::rows(r + 1));
        for ((l, h), &c) in low.iter_mut().zip(high.iter_mut()).zip(row) {
            let o = obstacle(c);
            *l = (*l).min(r.or_none(o));
            *h = (*h).max(r1.or_zero(o));
        }
    }
}

/// What one thread reuses from band to band.
struct BandScratch<B> {
    /// The sweep up's distances to the obstacles below, the band's rows.
    below: Vec<B>,
    /// The sweep down's distance to the obstacles above, for the row below.
    above: Vec<B>,
    /// The column distances of the row being solved.
    g: Vec<B>,
    solver: RowSolver,
}

impl<B: Below> BandScratch<B> {
    fn new(width: usize, band_rows: usize, value: &impl Fn(f64) -> f32) -> BandScratch<B> {
        BandScratch {
            below: vec![B::NONE; width * band_rows],
            above: vec![B::NONE; width],
            g: vec![B::NONE; width],
            solver: RowSolver::new(width, value),
        }
    }
}

/// Steps 2 and 3 for one band (`cells` and `out`, whole rows of `width`), given the distances
/// into it from the obstacles below and above; whether any column has an obstacle at or
/// below the band's top row (for the top band: whether the grid has one).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn solve_band<B: Below, T: Copy>(
    width: usize,
    cells: &[T],
    from_below: &[B],
    from_above: &[B],
    out: &mut [f32],
    scratch: &mut BandScratch<B>,
    obstacle: &impl Fn(T) -> bool,
    value: &impl Fn(f64) -> f32,
) -> bool {
    let rows = out.len() / width;
    let below = &mut scratch.below[..rows * width];
    // The sweep up: an obstacle is at 0, any other cell one further than the cell under it
    // (`from_below` is already one further than the row under the band).
    for (r, row) in cells.chunks_exact(width).enumerate() {
        let (done, rest) = below.split_at_mut(r * width);
        let here = &mut rest[..width];
        if r == 0 {
            for ((b, &u), &c) in here.iter_mut().zip(from_below).zip(row) {
                *b = if obstacle(c) { B::ZERO } else { u };
            }
        } else {
            let under = &done[(r - 1) * width..];
            for ((b, &u), &c) in here.iter_mut().zip(under).zip(row) {
                *b = if obstacle(c) { B::ZERO } else { u.add(1) };
            }
        }
    }
    // Whether a column has an obstacle at or below the band's top row.
    let any = below[(rows - 1) * width..].iter().any(|&b| b != B::NONE);
    // The sweep down: `above` is the distance to the nearest obstacle at or above the row,
    // unless the row's cell is one (`below` is 0 there).
    let (above, g, solver) = (&mut scratch.above, &mut scratch.g, &mut scratch.solver);
    let top = &below[(rows - 1) * width..];
    let columns = top.iter().zip(from_above);
    solver
        .envelope
        .columns(columns.map(|(&b, &a)| b != B::NONE || a != B::NONE));
    above.copy_from_slice(from_above);
    for (here, out) in below
        .chunks_exact(width)
        .zip(out.chunks_exact_mut(width))
        .rev()
    {
        for ((g, a), &b) in g.iter_mut().zip(above.iter_mut()).zip(here) {
            *g = b.min(*a);
            *a = if b == B::ZERO { B::ZERO } else { *a }.add(1);
        }
        solver.row(g, out, value);
    }
    any
}

/// Offsets the row solver's first pass looks at on each side.
const NEAR: usize = 8;
/// Offsets its second pass reaches, when the first leaves too many cells.
const MID: usize = 32;
/// Column distances above this are clamped in the vectorised passes (178² + 32² fits an i16).
const CLAMP: u32 = 178;
/// Offsets the exact pass looks at before it leaves a cell to the envelope.
const FAR: usize = 64;

/// `best[q] = min(best[q], d² + near[MID + q ± d])` for the offsets `d`: the vectorised
/// passes of [`RowSolver`], in as many i16 lanes as the instruction set has.
#[inline(always)]
fn near_pass(near: &[i16], best: &mut [i16], offsets: std::ops::RangeInclusive<usize>) {
    let n = best.len();
    for d in offsets {
        let dd = (d * d) as i16;
        let (left, right) = (&near[MID - d..MID - d + n], &near[MID + d..MID + d + n]);
        for ((b, &l), &r) in best.iter_mut().zip(left).zip(right) {
            *b = (*b).min(l.min(r) + dd);
        }
    }
}

/// The row step: for each cell `q` of a row, `min_p (q - p)² + g(p)²`, exactly.
///
/// Most cells of a map are near an obstacle, so the solver looks near first:
/// 1. `min` over the 17 cells within 8 of `q` of `d² + g²`, in i16 lanes that vectorise
///    (column distances above 178 clamped). A result of at most 81 is exact, since a cell
///    farther than 8 adds at least 81. If more than an eighth of the row is left, the same
///    goes on to 32 (a result of at most 33² exact).
/// 2. The cells left go on outwards one offset `d` at a time, exactly, until `d²` reaches the
///    best sum (exact) or `d` passes 64.
/// 3. The cells still left take the lower envelope of the row's parabolas (Felzenszwalb &
///    Huttenlocher), which is linear in the row whatever the distances. A row with more than
///    an eighth of its cells left after the passes to 32 goes to the envelope whole, and so do
///    the next seven rows (the eighth tries again): open areas cost about the envelope alone.
struct RowSolver {
    /// `value(d²)` for the squared distances the vectorised passes settle, 0 to 33².
    values: Vec<f32>,
    near: Vec<i16>,
    best: Vec<i16>,
    exact: Vec<u64>,
    pending: Vec<u32>,
    envelope_row: Vec<f32>,
    envelope: RowScratch,
    envelope_rows_left: u32,
}

impl RowSolver {
    fn new(width: usize, value: &impl Fn(f64) -> f32) -> RowSolver {
        RowSolver {
            values: (0..=(MID + 1) * (MID + 1))
                .map(|d2| value(d2 as f64))
                .collect(),
            near: vec![0; width + 2 * MID],
            best: vec![0; width],
            exact: vec![0; width + 2 * FAR + 2],
            pending: Vec::with_capacity(width),
            envelope_row: vec![0.0; width],
            envelope: RowScratch::new(width),
            envelope_rows_left: 0,
        }
    }

    #[inline(always)]
    fn row<B: Below>(&mut self, g: &[B], out: &mut [f32], value: &impl Fn(f64) -> f32) {
        let n = g.len();
        if self.envelope_rows_left > 0 {
            self.envelope_rows_left -= 1;
            self.envelope.row(g, out, value);
            return;
        }
        // Step 1. The padding adds at most 32² without overflowing.
        const PADDING: i16 = i16::MAX - (MID * MID) as i16;
        let near = &mut self.near[..n + 2 * MID];
        near[..MID].fill(PADDING);
        near[MID + n..].fill(PADDING);
        for (f, &g) in near[MID..MID + n].iter_mut().zip(g) {
            *f = g.clamped_square();
        }
        let best = &mut self.best[..n];
        best.copy_from_slice(&near[MID..MID + n]);
        let near = &*near;
        let pass = |best: &mut [i16], offsets: std::ops::RangeInclusive<usize>| {
            near_pass(near, best, offsets)
        };
        let left_over = |best: &[i16], exact: i16| best.iter().filter(|&&b| b > exact).count();
        pass(best, 1..=NEAR);
        let mut exact_below = ((NEAR + 1) * (NEAR + 1)) as i16;
        let mut left = left_over(best, exact_below);
        if left > n / 8 {
            pass(best, NEAR + 1..=MID);
            exact_below = ((MID + 1) * (MID + 1)) as i16;
            left = left_over(best, exact_below);
            if left > n / 8 {
                self.envelope.row(g, out, value);
                self.envelope_rows_left = 7;
                return;
            }
        }
        // Every cell from the table (those left over are written again below).
        let values = &self.values[..];
        let last = values.len() - 1;
        for (o, &b) in out.iter_mut().zip(best.iter()) {
            *o = values[usize::from(b as u16).min(last)];
        }
        if left == 0 {
            return;
        }
        // The cells left over, found 16 at a time by a bit mask.
        let pending = &mut self.pending;
        pending.clear();
        let mut chunks = best.chunks_exact(16);
        for (c, chunk) in chunks.by_ref().enumerate() {
            let mut mask = 0_u32;
            for (k, &b) in chunk.iter().enumerate() {
                mask |= u32::from(b > exact_below) << k;
            }
            while mask != 0 {
                pending.push((c * 16) as u32 + mask.trailing_zeros());
                mask &= mask - 1;
            }
        }
        let tail = n - chunks.remainder().len();
        pending.extend(
            (tail as u32..n as u32)
                .zip(chunks.remainder())
                .filter(|&(_, &b)| b > exact_below)
                .map(|(q, _)| q),
        );
        // Step 2, exact: u64 sums of squares; no obstacle is a value no sum reaches.
        const PAD: usize = FAR + 1;
        let exact = &mut self.exact[..n + 2 * PAD];
        exact[..PAD].fill(u64::MAX / 4);
        exact[PAD + n..].fill(u64::MAX / 4);
        for (f, &g) in exact[PAD..PAD + n].iter_mut().zip(g) {
            *f = if g == B::NONE {
                u64::MAX / 4
            } else {
                u64::from(g.get()) * u64::from(g.get())
            };
        }
        let mut envelope_done = false;
        for &q in &self.pending {
            let c = q as usize + PAD;
            let mut best = exact[c];
            let mut d = 1;
            while d <= FAR && ((d * d) as u64) < best {
                best = best.min(exact[c - d].min(exact[c + d]) + (d * d) as u64);
                d += 1;
            }
            // Exact once the next offset alone costs at least the best sum.
            out[q as usize] = if ((d * d) as u64) >= best {
                value(best as f64)
            } else {
                // Step 3.
                if !envelope_done {
                    self.envelope.row(g, &mut self.envelope_row[..n], value);
                    envelope_done = true;
                }
                self.envelope_row[q as usize]
            };
        }
    }
}

/// Buffers of the row pass, reused across the rows one thread handles.
struct RowScratch {
    /// Positions of the parabolas of the lower envelope.
    v: Vec<usize>,
    /// Boundaries between envelope parabolas.
    z: Vec<f64>,
    /// f(q) = g(q)², the parabolas' heights.
    f: Vec<f64>,
    /// The cells that carry a parabola, in order: the columns with an obstacle, the same for
    /// every row of a band (set by [`RowScratch::columns`]). In an open area most columns
    /// have none, and a branch per cell to skip them mispredicted.
    parabolas: Vec<u32>,
}

impl RowScratch {
    fn new(width: usize) -> RowScratch {
        RowScratch {
            v: vec![0; width],
            z: vec![0.0; width + 1],
            f: vec![0.0; width],
            parabolas: Vec::with_capacity(width),
        }
    }

    /// Sets the columns with an obstacle, from whether each has one.
    #[inline(always)]
    fn columns(&mut self, obstacle: impl Iterator<Item = bool>) {
        self.parabolas.clear();
        self.parabolas
            .extend((0..).zip(obstacle).filter(|&(_, o)| o).map(|(i, _)| i));
    }

    /// The 1-D squared distance transform of f(q) = g(q)² along one row (Felzenszwalb &
    /// Huttenlocher, algorithm DT(f)); cells with `g = NONE` carry no parabola.
    ///
    /// Exact in f64: heights and positions are integers below 2^53, and where an envelope
    /// boundary falls within rounding of an integer `q`, the parabolas on either side agree
    /// there. A boundary is compared by a product (`num > z * den`, `den > 0`), so a
    /// parabola dropped costs no division.
    #[inline(always)]
    fn row<B: Below>(&mut self, g: &[B], out: &mut [f32], value: &impl Fn(f64) -> f32) {
        let n = g.len();
        let (v, z, f) = (&mut self.v[..n], &mut self.z[..n + 1], &mut self.f[..n]);
        for (f, &g) in f.iter_mut().zip(g) {
            *f = if g == B::NONE {
                f64::INFINITY
            } else {
                f64::from(g.get()) * f64::from(g.get())
            };
        }
        let Some((&first, rest)) = self.parabolas.split_first() else {
            out.iter_mut().for_each(|d| *d = value(f64::INFINITY));
            return;
        };
        v[0] = first as usize;
        z[0] = f64::NEG_INFINITY;
        z[1] = f64::INFINITY;
        // k is the index of the rightmost parabola of the envelope.
        let mut k: usize = 0;
        for &q in rest {
            let q = q as usize;
            let qf = q as f64;
            let fq = f[q] + qf * qf;
            // Drop the parabolas that the new one hides; z[0] = -inf stops the loop at k = 0.
            let (mut num, mut den);
            loop {
                let p = v[k] as f64;
                num = fq - (f[v[k]] + p * p);
                den = 2.0 * (qf - p);
                if num > z[k] * den {
                    break;
                }
                k -= 1;
            }
            k += 1;
            v[k] = q;
            z[k] = num / den;
            z[k + 1] = f64::INFINITY;
        }
        // Each parabola of the envelope gives the cells up to its right boundary, in a loop
        // that vectorises (with `value`'s square root).
        let mut q0 = 0;
        for j in 0..=k {
            let end = if j == k {
                n
            } else {
                (z[j + 1].floor() + 1.0).clamp(q0 as f64, n as f64) as usize
            };
            let (p, fp) = (v[j] as i32, f[v[j]]);
            for (o, q) in out[q0..end].iter_mut().zip(q0 as i32..) {
                let dq = f64::from(q - p);
                *o = value(dq * dq + fp);
            }
            q0 = end;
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
        assert_equals_brute_force(7, &shapes, &[0.0, 0.01, 0.05, 0.3, 0.9, 1.0]);
    }

    /// Every instruction set this processor runs.
    fn isas() -> Vec<Isa> {
        let mut isas = vec![Isa::Baseline];
        if Isa::detect() != Isa::Baseline {
            isas.push(Isa::detect());
        }
        isas
    }

    /// The transform of random masks of each shape and density equals brute force, with
    /// every instruction set the processor runs.
    fn assert_equals_brute_force(seed: u64, shapes: &[(usize, usize)], densities: &[f64]) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        for &(w, h) in shapes {
            for &density in densities {
                let mask: Vec<bool> = (0..w * h).map(|_| rng.gen_bool(density)).collect();
                let truth = brute_force(w, h, &mask);
                for isa in isas() {
                    let d = transform(isa, w, h, &mask, |m| m, |d2| d2 as f32)
                        .unwrap_or_else(|| vec![f32::INFINITY; w * h]);
                    assert_eq!(d, truth, "{w} x {h} at density {density}, {isa:?}");
                }
            }
        }
    }

    #[test]
    fn the_baseline_and_vector_instruction_sets_give_the_same_fields() {
        // Bit for bit, through the metres that `value` maps out, on grids of one band and of
        // many (split over the pool), from sparse to dense.
        let mut rng = rand::rngs::StdRng::seed_from_u64(29);
        for (w, h) in [(200, 200), (640, 480), (1000, 700)] {
            for density in [0.0001, 0.002, 0.02, 0.2] {
                let mask: Vec<bool> = (0..w * h).map(|_| rng.gen_bool(density)).collect();
                let metres =
                    |isa| transform(isa, w, h, &mask, |m| m, |d2| (d2.sqrt() * 0.05) as f32);
                let baseline = metres(Isa::Baseline);
                for isa in isas() {
                    assert_eq!(metres(isa), baseline, "{w} x {h} at {density}, {isa:?}");
                }
            }
        }
    }

    #[test]
    fn transform_equals_brute_force_on_every_path_of_the_row_solver() {
        // Wide enough for two bands of columns, high enough for several bands of rows; from
        // sparse (rows go to the envelope whole) to dense (the near pass alone).
        assert_equals_brute_force(
            17,
            &[(600, 70), (130, 160)],
            &[0.0003, 0.002, 0.01, 0.05, 0.5],
        );
    }

    #[test]
    fn grids_split_in_bands_equal_brute_force() {
        // Large enough to be split in bands of columns and rows over the pool's threads:
        // every cell of two rows at each band boundary and a random sample of the others
        // against brute force.
        let (w, h) = (700, 400);
        assert!(w * h >= MIN_PARALLEL_CELLS);
        let mut rng = rand::rngs::StdRng::seed_from_u64(23);
        for density in [0.0002, 0.003, 0.02, 0.3] {
            let mask: Vec<bool> = (0..w * h).map(|_| rng.gen_bool(density)).collect();
            let d = squared_edt(w, h, &mask);
            // By search in growing squares: once the best squared distance found is at most
            // R², no cell outside the square of half-side R can beat it.
            let truth = |k: usize| {
                let (i, j) = ((k % w) as i64, (k / w) as i64);
                let mut r = 1_i64;
                loop {
                    let mut best = f32::INFINITY;
                    for b in (j - r).max(0)..=(j + r).min(h as i64 - 1) {
                        for a in (i - r).max(0)..=(i + r).min(w as i64 - 1) {
                            if mask[b as usize * w + a as usize] {
                                best = best.min(((a - i).pow(2) + (b - j).pow(2)) as f32);
                            }
                        }
                    }
                    if best <= (r * r) as f32 || r > (w + h) as i64 {
                        return best;
                    }
                    r *= 2;
                }
            };
            let band_rows = band_rows::<u16>(w, h, rayon::current_num_threads());
            assert!(band_rows < h);
            let mut cells: Vec<usize> = (0..2000).map(|_| rng.gen_range(0..w * h)).collect();
            for j in (band_rows..h).step_by(band_rows) {
                cells.extend((j - 1) * w..(j + 1) * w);
            }
            for k in cells {
                assert_eq!(d[k], truth(k), "cell {k} at density {density}");
            }
        }
    }

    #[test]
    fn a_far_cell_among_near_ones_takes_the_envelope_alone() {
        // One row of 1 200 cells, an obstacle every other cell but for a gap of 141: fewer than
        // an eighth of the cells are farther than 8 from an obstacle, so they go on outwards,
        // and the middle of the gap (72 from the obstacles at 498 and 642) is past 64, left
        // to the envelope.
        let w = 1200;
        let mask: Vec<bool> = (0..w)
            .map(|i| i % 2 == 0 && !(500..641).contains(&i))
            .collect();
        let d = squared_edt(w, 1, &mask);
        assert_eq!(d, brute_force(w, 1, &mask));
        assert_eq!(d[570], 72.0 * 72.0);
        // And with rows around it that are all near, and rows far from everything.
        let h = 20;
        let mut grid = vec![false; w * h];
        grid[5 * w..6 * w].copy_from_slice(&mask);
        grid[15 * w + 3] = true;
        assert_eq!(squared_edt(w, h, &grid), brute_force(w, h, &grid));
    }

    #[test]
    fn grids_over_65535_rows_keep_exact_column_distances() {
        // Taller than a u16 counts: the first step stores u32 distances.
        let (w, h) = (2, 70_000);
        let mut mask = vec![false; w * h];
        mask[0] = true; // (0, 0)
        mask[(h - 1) * w + 1] = true; // (1, h - 1)
        let d = squared_edt(w, h, &mask);
        // Cell (0, 69 998): 69 998 above (0, 0), or 1² + 1² from (1, 69 999).
        assert_eq!(d[(h - 2) * w], 2.0);
        // Cell (1, 0): 1 from (0, 0).
        assert_eq!(d[1], 1.0);
        // Cell (0, 30 000): 30 000 from (0, 0); 1 + 39 999² from (1, 69 999).
        assert_eq!(d[30_000 * w], 9.0e8);
        assert_eq!(d, brute_force(w, h, &mask));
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

    /// The field computed where it is sampled gives every cell and every sample the
    /// transform's value, to the bit: grids of every shape from one cell to thin and wide,
    /// obstacle shares from none to all, points inside and outside the grid.
    #[test]
    fn sampled_costmap_field_matches_the_transform() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        for (w, h) in [(1, 1), (1, 9), (9, 1), (7, 5), (40, 3), (3, 40), (61, 47)] {
            for share in [0.0, 0.002, 0.05, 0.3, 1.0] {
                let geometry = GridGeometry {
                    resolution: 0.05,
                    width: w,
                    height: h,
                    origin: pose(-0.7, 1.3, 0.4),
                };
                let data: Vec<i8> = (0..w * h)
                    .map(|_| {
                        if rng.gen_bool(share) {
                            100
                        } else {
                            rng.gen_range(0..99)
                        }
                    })
                    .collect();
                let Ok(grid) = OccupancyGrid::new(geometry, data) else {
                    panic!("bad test grid {w} x {h}");
                };
                let dense = DistanceField::from_costmap(&grid, 99);
                let sampled = DistanceField::sampled_from_costmap(&grid, 99);
                assert_eq!(
                    dense.has_obstacle(),
                    sampled.has_obstacle(),
                    "{w} x {h} {share}"
                );
                for j in 0..h {
                    for i in 0..w {
                        let (a, b) = (dense.cell(i, j), sampled.cell(i, j));
                        assert_eq!(
                            a.map(f64::to_bits),
                            b.map(f64::to_bits),
                            "{w} x {h} {share} ({i}, {j})"
                        );
                    }
                }
                for _ in 0..200 {
                    let p = Point2::new(rng.gen_range(-4.0..4.0), rng.gen_range(-2.0..5.0));
                    let (a, b) = (dense.sample(p), sampled.sample(p));
                    assert_eq!(
                        a.map(f64::to_bits),
                        b.map(f64::to_bits),
                        "{w} x {h} {share} {p:?}"
                    );
                    // Within the grid and across its borders, in cells.
                    let (u, v) = (
                        rng.gen_range(-2.0..w as f64 + 1.0),
                        rng.gen_range(-2.0..h as f64 + 1.0),
                    );
                    let (a, b) = (dense.sample_cell(u, v), sampled.sample_cell(u, v));
                    assert_eq!(
                        a.map(f64::to_bits),
                        b.map(f64::to_bits),
                        "{w} x {h} {share} ({u}, {v})"
                    );
                }
            }
        }
    }

    /// A local costmap's field is computed where read up to [`SAMPLED_MAX_CELLS`] cells,
    /// by the whole transform past them, with the same values either way.
    /// A bicubic sample's 16 cells found together are each cell's own value, at every place
    /// of the block, the borders' clamped blocks included, whether searched or remembered.
    #[test]
    fn a_block_of_cells_has_each_cells_squared_distance() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(12);
        for (w, h) in [(1, 1), (2, 7), (13, 1), (23, 19), (64, 9)] {
            for share in [0.0, 0.01, 0.1, 0.6] {
                let cells: Vec<bool> = (0..w * h).map(|_| rng.gen_bool(share)).collect();
                let o = ObstacleColumns::of(w, &cells, |v| v);
                let clamp = |x: i64, n: usize| x.clamp(0, n as i64 - 1) as u32;
                for iv in -2..h as i64 + 1 {
                    for iu in -2..w as i64 + 1 {
                        let cols = [-1, 0, 1, 2].map(|k| clamp(iu + k, w));
                        let rows = [-1, 0, 1, 2].map(|k| clamp(iv + k, h));
                        let block = o.squared_block(cols, rows);
                        // The memo's answer is the search's.
                        assert_eq!(o.squared_block(cols, rows), block);
                        assert_eq!(o.search(cols, rows), block);
                        for (n, &j) in rows.iter().enumerate() {
                            for (m, &i) in cols.iter().enumerate() {
                                assert_eq!(
                                    block[n][m],
                                    o.squared(i, j),
                                    "{w} x {h} {share}: ({i}, {j}) of ({iu}, {iv})"
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn a_grid_without_cells_has_no_obstacle_columns() {
        let none = ObstacleColumns::of(0, &[] as &[i8], |v| v >= 99);
        assert!(none.columns.is_empty());
        assert_eq!(none.squared(0, 0), None);
    }

    #[test]
    fn local_costmap_fields_are_computed_where_read_up_to_the_bound() {
        for (w, h) in [(256, 256), (257, 256)] {
            let geometry = GridGeometry {
                resolution: 0.05,
                width: w,
                height: h,
                origin: Pose2::identity(),
            };
            let mut data = vec![0i8; (w * h) as usize];
            data[(w * 100 + 30) as usize] = 100;
            let Ok(grid) = OccupancyGrid::new(geometry, data) else {
                panic!("bad test grid {w} x {h}");
            };
            let field = DistanceField::local_costmap(&grid, 99);
            let small = geometry.cells() <= SAMPLED_MAX_CELLS;
            assert_eq!(field.values().is_empty(), small, "{w} x {h}");
            let want = DistanceField::from_costmap(&grid, 99);
            let p = Point2::new(3.3, 7.1);
            assert_eq!(
                field.sample(p).map(f64::to_bits),
                want.sample(p).map(f64::to_bits)
            );
        }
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
