//! Peak memory of what a grid from the network costs, measured by a counting allocator: a
//! grid's message decoded and its distance field built take memory in proportion to the
//! grid's cells (about 11 bytes a cell: the cells, the obstacle mask, the column pass and the
//! field), whatever the grid's shape; a grid beyond the limits costs no more than its own
//! message before it is refused.
//!
//! One test only, so that nothing else allocates in this process while it measures.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use fleet_core::distance::DistanceField;
use fleet_core::topics::{self, CmdVelType, Input, Topic};
use fleet_proto::ros;

struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            let now = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, p: *mut u8, layout: Layout) {
        unsafe { System.dealloc(p, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The bytes allocated at the peak of `f`, above what was live before it.
fn peak_of<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = LIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let out = f();
    (out, PEAK.load(Ordering::Relaxed) - before)
}

/// A costmap message of `w` x `h` cells with a lethal cell every 97.
fn costmap(w: u32, h: u32) -> Vec<u8> {
    let grid = ros::OccupancyGrid {
        header: ros::Header::at(1.0, "odom"),
        info: ros::MapMetaData {
            resolution: 0.05,
            width: w,
            height: h,
            ..Default::default()
        },
        data: (0..u64::from(w) * u64::from(h))
            .map(|k| if k % 97 == 0 { 100 } else { 0 })
            .collect(),
    };
    ros::encode(&grid).expect("a costmap encodes")
}

/// Decodes a costmap message and builds its field, as the agent does with each one.
fn decode_and_build(payload: &[u8]) -> Result<DistanceField, topics::InputError> {
    match topics::decode(Topic::Costmap, payload, "", CmdVelType::Auto)? {
        Input::Costmap { grid, .. } => Ok(DistanceField::from_costmap(&grid, 100)),
        other => panic!("a costmap decodes as a costmap, not {other:?}"),
    }
}

#[test]
fn a_grid_costs_memory_in_proportion_to_its_cells_and_a_refused_one_no_more_than_its_message() {
    // Threads' scratch rows: a few row-long buffers per thread of the pool, at most.
    let threads = rayon::current_num_threads();
    let mut per_cell = Vec::new();
    for (w, h) in [(1000, 1000), (4000, 250), (250, 4000), (2000, 2000)] {
        let payload = costmap(w, h);
        let cells = (w * h) as usize;
        let (field, peak) = peak_of(|| decode_and_build(&payload).expect("accepted"));
        // What stays: the field, 4 bytes a cell.
        assert_eq!(field.values().len(), cells);
        drop(field);
        let scratch = threads * 24 * (w.max(h) as usize + 1) + (1 << 16);
        let bytes_per_cell = (peak.saturating_sub(scratch)) as f64 / cells as f64;
        // cells (1) + mask (1) + column pass (4) + field (4) = 10 bytes a cell.
        assert!(
            bytes_per_cell <= 12.0,
            "{w} x {h}: {peak} bytes at the peak, {bytes_per_cell:.1} a cell"
        );
        eprintln!("{w} x {h}: {peak} bytes at the peak, {bytes_per_cell:.2} a cell");
        per_cell.push(bytes_per_cell);
    }
    // Proportional: the same cost a cell at 1M and 4M cells, within 10%.
    let (small, large) = (per_cell[0], per_cell[3]);
    assert!(
        (large - small).abs() <= 0.1 * small,
        "{per_cell:?} bytes a cell"
    );

    // One row of 2^26 cells: refused for its side, after no more than the copy of its cells.
    let payload = costmap(1 << 26, 1);
    let (refused, peak) = peak_of(|| decode_and_build(&payload).map(|_| ()));
    let err = refused.expect_err("2^26 cells a side are refused");
    assert!(err.to_string().contains("a side"), "{err}");
    assert!(
        peak <= payload.len() + (1 << 20),
        "a refused grid cost {peak} bytes for its {} bytes",
        payload.len()
    );
}
