//! Ingest with archiving, through Zenoh: agents-like publishers put live-record batches (and a
//! report per run) on loopback; the aggregator's collector, in this process with its MCAP
//! archive, takes them; the clock stops when the archive has written every record. Reports
//! records per second and what was dropped (the target: nothing).
//!
//! `cargo bench -p fleet-tests --bench ingest`

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use fleet_aggregator::archive::{Archive, ArchiveConfig};
use fleet_aggregator::collect::{self, CollectorOptions, Sink};
use fleet_edge::ZenohArgs;

/// The allocator of `fleet-aggregator` (`aggregator/src/main.rs`), so that the collector and
/// its archive are measured as the program runs them.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

const ROBOTS: usize = 20;
const BATCH: usize = 64;
const RECORDS: usize = 1_000_000;

fn main() {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    runtime.block_on(async {
        let dir = tempfile::tempdir().expect("temp dir");
        let port = fleet_tests::free_port();
        let archive = Arc::new(Archive::start(ArchiveConfig::new(dir.path(), "bench")).expect("archive"));
        let session = ZenohArgs::loopback(Some(port), &[]).open().await.expect("session");
        let (stop, rx) = tokio::sync::oneshot::channel::<()>();
        let sink = archive.clone() as Arc<dyn Sink>;
        let collector = tokio::spawn(collect::run(session, CollectorOptions::new("bench"), Some(sink), async {
            let _ = rx.await;
        }));
        let publisher = ZenohArgs::loopback(None, &[port]).open().await.expect("session");
        fleet_tests::wait_for_subscriber(&publisher, "fleet/robots/robot0/runs/run0/samples").await;
        let batches = fleet_tests::sample_batches(RECORDS, ROBOTS, BATCH);
        let total = (RECORDS / BATCH * BATCH) as u64;
        let start = Instant::now();
        for (key, cdr) in batches {
            fleet_tests::put_cdr(&publisher, &key, cdr).await;
        }
        let put_done = start.elapsed();
        let c = archive.counters();
        let deadline = Instant::now() + Duration::from_secs(120);
        while c.records_written.load(Ordering::Relaxed) + c.records_dropped.load(Ordering::Relaxed) < total
            && Instant::now() < deadline
        {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let elapsed = start.elapsed();
        let written = c.records_written.load(Ordering::Relaxed);
        println!(
            "ingest: {written} of {total} live records from {ROBOTS} robots (batches of {BATCH}) through Zenoh into MCAP in {:.2} s: {:.0} records/s (puts done after {:.2} s); dropped by the archive {}, sender waits {}",
            elapsed.as_secs_f64(),
            written as f64 / elapsed.as_secs_f64(),
            put_done.as_secs_f64(),
            c.records_dropped.load(Ordering::Relaxed),
            c.waits.load(Ordering::Relaxed),
        );
        let _ = stop.send(());
        if let Ok(Ok(shared)) = collector.await {
            let s = shared.status();
            println!(
                "collector: {} batches, {} records, {} batches lost on the way, {} queue overflows",
                s.sample_batches, s.samples, s.sample_batches_lost, s.queue_overflows
            );
        }
        let _ = tokio::task::block_in_place(|| archive.finish(None));
        publisher.close().await.ok();
    });
}
