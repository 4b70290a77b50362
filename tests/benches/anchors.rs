//! The anchors of fleet-eval's performance figures: what the parts it is built on do alone,
//! on the same input, on the machine at hand. `scripts/bench-anchors.sh` runs this beside
//! fleet-eval's own benches (and OpenCV and scipy beside the distance field) and prints the
//! ratios. Each figure is one line `anchor <name> <value> <unit>`.
//!
//! - `distance MAP.yaml [REPS]`: fleet-eval's distance field of a `map_server` map, the best of
//!   REPS (default 10) runs, timed as the Python anchors time OpenCV and scipy.
//! - `zenoh [RECORDS]`: Zenoh alone, on loopback: one session puts the ingest bench's batches
//!   of live records (the same keys and JSON, blocking congestion control) and another counts
//!   them in a subscriber callback; the rate at which they all arrive.
//! - `mcap [RECORDS]`: the `mcap` crate alone with its default settings (zstd chunks
//!   compressed by worker threads), writing the ingest bench's batches (one CDR message a
//!   batch) to a file and finishing it. The archive's own anchor, the crate with the archive's
//!   settings, runs in turns with the archive in `aggregator/benches/archive.rs`.
//!
//! `cargo bench -p fleet-tests --bench anchors -- zenoh`

use std::io::BufWriter;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use fleet_core::distance::DistanceField;
use fleet_core::map::{OccupancyGrid, UnknownCells};
use fleet_edge::ZenohArgs;
use fleet_proto::report::SampleBatch;

const ROBOTS: usize = 20;
const BATCH: usize = 64;

fn main() -> anyhow::Result<()> {
    // `cargo bench` adds `--bench`.
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let number = |k: usize, default: usize| -> anyhow::Result<usize> {
        args.get(k)
            .map(|a| a.parse().with_context(|| format!("not a number: {a}")))
            .unwrap_or(Ok(default))
    };
    match args.first().map(String::as_str) {
        Some("distance") => {
            let map = args.get(1).context("distance needs a map YAML")?;
            distance(map, number(2, 10)?)
        }
        Some("zenoh") => zenoh_rate(number(1, 1_000_000)?),
        Some("mcap") => mcap_rate(number(1, 1_000_000)?),
        _ => bail!("usage: anchors distance MAP.yaml [REPS] | zenoh [RECORDS] | mcap [RECORDS]"),
    }
}

/// The best of `reps` distance fields of the map.
fn distance(map: &str, reps: usize) -> anyhow::Result<()> {
    let grid = OccupancyGrid::load_yaml(map).with_context(|| format!("cannot load {map}"))?;
    let best = (0..reps.max(1))
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(DistanceField::from_grid(&grid, UnknownCells::Free));
            t.elapsed()
        })
        .min()
        .unwrap_or_default();
    println!(
        "anchor distance_ms {:.4} ms ({} x {}, {:.1} Mcells/s)",
        best.as_secs_f64() * 1e3,
        grid.geometry.width,
        grid.geometry.height,
        grid.data.len() as f64 / best.as_secs_f64() / 1e6
    );
    Ok(())
}

/// Zenoh alone: the batches from one session to a counting subscriber of another.
fn zenoh_rate(records: usize) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let port = fleet_tests::free_port();
        let subscriber_session = ZenohArgs::loopback(Some(port), &[]).open().await?;
        let batches = fleet_tests::sample_batches(records, ROBOTS, BATCH);
        let total = batches.len();
        let received = Arc::new(AtomicUsize::new(0));
        let (done_tx, done_rx) = flume::bounded::<()>(1);
        let counter = received.clone();
        let _subscriber = subscriber_session
            .declare_subscriber("fleet/robots/*/runs/*/samples")
            .callback(move |_| {
                if counter.fetch_add(1, Ordering::Relaxed) + 1 == total {
                    let _ = done_tx.try_send(());
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscriber: {e}"))?;
        let publisher = ZenohArgs::loopback(None, &[port]).open().await?;
        fleet_tests::wait_for_subscriber(&publisher, "fleet/robots/robot0/runs/run0/samples").await;
        let start = Instant::now();
        for (key, cdr) in batches {
            fleet_tests::put_cdr(&publisher, &key, cdr).await;
        }
        let _ = tokio::time::timeout(Duration::from_secs(120), done_rx.recv_async()).await;
        let elapsed = start.elapsed();
        let got = received.load(Ordering::Relaxed);
        println!(
            "anchor zenoh_records_per_s {:.0} records/s ({got} of {total} batches of {BATCH} \
             received in {:.2} s)",
            (got * BATCH) as f64 / elapsed.as_secs_f64(),
            elapsed.as_secs_f64()
        );
        publisher.close().await.ok();
        subscriber_session.close().await.ok();
        anyhow::Ok(())
    })
}

/// The mcap crate alone, with its default settings: the live records as the archive writes
/// them, one CDR message a batch (the bytes an agent sent), log times from the records.
fn mcap_rate(records: usize) -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("anchor.mcap");
    let batches: Vec<(SampleBatch, Vec<u8>)> = fleet_tests::sample_batches(records, ROBOTS, BATCH)
        .into_iter()
        .map(|(_, cdr)| fleet_proto::record_batch::decode(&cdr).map(|b| (b, cdr)))
        .collect::<Result<_, _>>()?;
    let start = Instant::now();
    let file = std::fs::File::create(&path)?;
    let mut writer = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .create(BufWriter::new(file))?;
    let schema = writer.add_schema(
        fleet_proto::record_batch::TYPE_NAME,
        "ros2msg",
        fleet_proto::record_batch::DEFINITION.as_bytes(),
    )?;
    let mut channels = std::collections::HashMap::new();
    let mut sequence = 0u32;
    let mut written = 0usize;
    for (batch, cdr) in batches {
        let channel = match channels.get(&batch.robot) {
            Some(&c) => c,
            None => {
                let topic = format!("/{}/records", batch.robot);
                let c = writer.add_channel(schema, &topic, "cdr", &Default::default())?;
                channels.insert(batch.robot.clone(), c);
                c
            }
        };
        let ns = batch.records.first().map_or(0, |r| (r.t * 1e9) as u64);
        sequence = sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence,
            log_time: ns,
            publish_time: ns,
        };
        writer.write_to_known_channel(&header, &cdr)?;
        written += batch.records.len();
    }
    writer.finish()?;
    let elapsed = start.elapsed();
    println!(
        "anchor mcap_records_per_s {:.0} records/s ({written} records, {:.1} MB, in {:.2} s)",
        written as f64 / elapsed.as_secs_f64(),
        std::fs::metadata(&path)?.len() as f64 / 1e6,
        elapsed.as_secs_f64()
    );
    Ok(())
}
