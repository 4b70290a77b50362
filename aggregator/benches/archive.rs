//! Live records per second through the archive's queue into the MCAP writer.
//!
//! First a sustained run, printed: 1M records from 20 robots in batches of 50, pushed as fast
//! as the archive takes them (a batch the full queue refuses is offered again, so nothing is
//! lost), until the finished file holds them all: read back and counted. Then criterion
//! (`cargo bench -p fleet-aggregator --bench archive`): 100k records a sample, fresh archive
//! each time, timed from the first push to the finished file.

use std::hint::black_box;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use criterion::{Criterion, Throughput};
use fleet_aggregator::archive::{read_archive, Archive, ArchiveConfig};
use fleet_proto::report::{Record, SampleBatch};

const ROBOTS: usize = 20;
const BATCH: usize = 50;

/// The batches of `records` live records, robots taking turns, times increasing.
fn batches(records: usize) -> Vec<SampleBatch> {
    (0..records / BATCH)
        .map(|b| {
            let robot = b % ROBOTS;
            let seq = (b / ROBOTS) as u64;
            SampleBatch {
                robot: format!("robot{robot:02}"),
                run_id: format!("robot{robot:02}-run-0001"),
                seq,
                records: (0..BATCH)
                    .map(|k| {
                        let t = 1_800_000_000.0 + (seq as f64 * BATCH as f64 + k as f64) * 0.05;
                        Record {
                            t,
                            x: (t * 0.1).sin() * 10.0,
                            y: (t * 0.1).cos() * 10.0,
                            theta: t % std::f64::consts::TAU,
                            v: 0.5 + 0.01 * k as f64,
                            omega: 0.1,
                            d: Some(0.8 + 0.001 * k as f64),
                            c: Some(0.012),
                        }
                    })
                    .collect(),
                dropped: 0,
            }
        })
        .collect()
}

/// Pushes every batch (offering a refused one again), finishes; returns the elapsed time,
/// the refusals and the files.
fn run(
    dir: &std::path::Path,
    session: &str,
    batches: &[SampleBatch],
) -> (Duration, u64, Vec<std::path::PathBuf>) {
    let mut config = ArchiveConfig::new(dir, session);
    config.max_bytes = u64::MAX;
    config.max_duration = Duration::from_secs(24 * 3600);
    let archive = match Archive::start(config) {
        Ok(a) => a,
        Err(e) => panic!("cannot start the archive in {}: {e}", dir.display()),
    };
    let mut refused = 0u64;
    let t = Instant::now();
    for b in batches {
        while !archive.samples(b.clone()) {
            refused += 1;
            std::thread::yield_now();
        }
    }
    let files = match archive.finish(None) {
        Ok(f) => f,
        Err(e) => panic!("cannot finish the archive: {e}"),
    };
    let elapsed = t.elapsed();
    let written = archive.counters().records_written.load(Ordering::Relaxed);
    assert_eq!(
        written as usize,
        batches.len() * BATCH,
        "records not written"
    );
    (elapsed, refused, files)
}

fn main() {
    let dir = match tempfile::tempdir() {
        Ok(d) => d,
        Err(e) => panic!("no temporary folder: {e}"),
    };
    let total = 1_000_000;
    let all = batches(total);
    let (elapsed, refused, files) = run(dir.path(), "sustained", &all);
    let bytes: u64 = files
        .iter()
        .filter_map(|f| std::fs::metadata(f).ok())
        .map(|m| m.len())
        .sum();
    let read: usize = files
        .iter()
        .map(|f| match read_archive(f) {
            Ok(c) => c.records.len(),
            Err(e) => panic!("cannot read {} back: {e}", f.display()),
        })
        .sum();
    assert_eq!(read, total, "records lost on the way to the file");
    println!(
        "sustained: {total} live records in {:.2} s = {:.0} records/s, {} batches refused \
         by the full queue and offered again, {:.1} MB on disk ({:.0} bytes/record), all read \
         back",
        elapsed.as_secs_f64(),
        total as f64 / elapsed.as_secs_f64(),
        refused,
        bytes as f64 / 1e6,
        bytes as f64 / total as f64
    );

    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(10)
        .measurement_time(Duration::from_secs(10))
        .warm_up_time(Duration::from_secs(1));
    let some = batches(100_000);
    let mut g = c.benchmark_group("archive");
    g.throughput(Throughput::Elements(100_000));
    let mut session = 0u64;
    g.bench_function("live_records_100k", |b| {
        b.iter_custom(|iters| {
            let mut spent = Duration::ZERO;
            for _ in 0..iters {
                session += 1;
                let (elapsed, _, files) = run(dir.path(), &format!("bench{session}"), &some);
                spent += elapsed;
                for f in files {
                    let _ = std::fs::remove_file(black_box(f));
                }
            }
            spent
        })
    });
    g.finish();
    c.final_summary();
}
