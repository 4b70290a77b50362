//! Live records per second through the archive's queue into the MCAP writer.
//!
//! First a sustained run, printed: 1M records from 20 robots in batches of 50, pushed as fast
//! as the archive takes them (a batch the full queue refuses is offered again, so nothing is
//! lost), until the finished file holds them all: read back and counted. Then criterion
//! (`cargo bench -p fleet-aggregator --bench archive`): 100k records a sample, fresh archive
//! each time, timed from the first push to the finished file.
//!
//! With `ARCHIVE_SUSTAINED_SECS=<s>` (600 for ten minutes), the printed run instead pushes the
//! batches as agents send them (CDR) for that many seconds, files rotating at the default
//! 256 MiB; it prints the rate and the process's resident memory (`VmRSS`) every minute, then
//! the rate and the memory at the start, middle and end of the run. A thread streams each
//! rotated file back as soon as it is finished, decodes the batches of its records channels,
//! counts their records and deletes it, so the disk holds about two files at a time; the counts
//! must add up to the records pushed and to the archive's `records_written`. Then the archive
//! and the `mcap` crate alone writing the same messages with the same settings take turns,
//! five rounds of 20M records each, and the medians are printed: on a noisy machine one pair
//! taken minutes apart says little. Criterion does not run then. Figures: docs/benchmarks.md.

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{Criterion, Throughput};
use fleet_aggregator::archive::{files_in, is_finished, read_archive, Archive, ArchiveConfig};
use fleet_proto::report::{Record, SampleBatch};

/// The allocator of `fleet-aggregator` (`aggregator/src/main.rs`), so that the archive is
/// measured as the program runs it.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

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
                map: None,
                seq,
                records: (0..BATCH)
                    .map(|k| {
                        let t = 1_800_000_000.0 + (seq as f64 * BATCH as f64 + k as f64) * 0.05;
                        Record {
                            people: Vec::new(),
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
                wall_offset: None,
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
        while !archive.samples(b) {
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

/// The process's resident memory, MB (`VmRSS` in `/proc/self/status`); 0 if unknown.
fn rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

/// The live records in an archive file, streamed (every batch of its records channels decoded
/// and its records counted), and its size.
fn count_records(path: &Path) -> (u64, u64) {
    let file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) => panic!("cannot open {}: {e}", path.display()),
    };
    let bytes = file.metadata().map_or(0, |m| m.len());
    let mut records = 0;
    for message in mcap::io::MessageReader::new(std::io::BufReader::new(file)) {
        match message {
            Ok(m)
                if m.channel
                    .topic
                    .ends_with(fleet_proto::archive::RECORDS_SUFFIX) =>
            {
                match fleet_proto::record_batch::count(&m.data) {
                    Ok(n) => records += n as u64,
                    Err(e) => panic!("a batch of {} does not read: {e}", path.display()),
                }
            }
            Ok(_) => {}
            Err(e) => panic!("cannot read {} back: {e}", path.display()),
        }
    }
    (records, bytes)
}

/// What the checker counted of the files it read back and deleted.
#[derive(Default)]
struct Checked {
    records: AtomicU64,
    bytes: AtomicU64,
    files: AtomicU64,
    /// Time spent counting, microseconds.
    busy_micros: AtomicU64,
}

/// Every two seconds (and once more when `done`), counts and deletes the finished files of
/// `dir` that a newer file follows, all of them once `done`.
fn check_files(dir: &Path, done: &AtomicBool, checked: &Checked) {
    let mut seen: std::collections::BTreeSet<PathBuf> = Default::default();
    loop {
        let last_round = done.load(Ordering::Acquire);
        let files = match files_in(dir) {
            Ok(f) => f,
            Err(e) => panic!("cannot list {}: {e}", dir.display()),
        };
        let keep = if last_round { 0 } else { 1 };
        for f in &files[..files.len().saturating_sub(keep)] {
            if seen.contains(f) || !is_finished(f).unwrap_or(false) {
                continue;
            }
            let t = Instant::now();
            let (records, bytes) = count_records(f);
            checked.records.fetch_add(records, Ordering::Relaxed);
            checked.bytes.fetch_add(bytes, Ordering::Relaxed);
            checked.files.fetch_add(1, Ordering::Relaxed);
            checked
                .busy_micros
                .fetch_add(t.elapsed().as_micros() as u64, Ordering::Relaxed);
            if let Err(e) = std::fs::remove_file(f) {
                panic!("cannot delete {}: {e}", f.display());
            }
            seen.insert(f.clone());
        }
        if last_round {
            return;
        }
        std::thread::sleep(Duration::from_secs(2));
    }
}

/// Pushes live records for `secs` seconds, rotating files at the default size, sampling the
/// resident memory; every rotated file is counted back and deleted as it is finished.
fn sustained_for(dir: &Path, secs: u64) {
    let config = ArchiveConfig::new(dir, "sustained");
    let max_bytes = config.max_bytes;
    let archive = match Archive::start(config) {
        Ok(a) => a,
        Err(e) => panic!("cannot start the archive in {}: {e}", dir.display()),
    };
    let done = Arc::new(AtomicBool::new(false));
    let checked = Arc::new(Checked::default());
    let checker = {
        let (dir, done, checked) = (dir.to_owned(), done.clone(), checked.clone());
        std::thread::spawn(move || check_files(&dir, &done, &checked))
    };
    let stream = Stream::new();
    let duration = Duration::from_secs(secs);
    let mut samples: Vec<(f64, f64)> = vec![(0.0, rss_mb())];
    let (mut pushed, mut refused, mut seq) = (0u64, 0u64, 0u64);
    let (mut last_print, mut pushed_at_print) = (Duration::ZERO, 0u64);
    let t = Instant::now();
    'push: loop {
        refused += push_round(&archive, &stream, seq);
        pushed += (ROBOTS * BATCH) as u64;
        seq += 1;
        if seq % 64 == 0 {
            let elapsed = t.elapsed();
            let last = samples.last().map_or(0.0, |s| s.0);
            if elapsed.as_secs_f64() - last >= 5.0 {
                samples.push((elapsed.as_secs_f64(), rss_mb()));
            }
            if elapsed - last_print >= Duration::from_secs(60) {
                let rate = (pushed - pushed_at_print) as f64 / (elapsed - last_print).as_secs_f64();
                println!(
                    "  {:>5.0} s: {pushed} records, {rate:.0} records/s over the last minute, \
                     RSS {:.1} MB, {} files counted back and deleted",
                    elapsed.as_secs_f64(),
                    rss_mb(),
                    checked.files.load(Ordering::Relaxed)
                );
                (last_print, pushed_at_print) = (elapsed, pushed);
            }
            if elapsed >= duration {
                break 'push;
            }
        }
    }
    let pushing = t.elapsed();
    let files = match archive.finish(None) {
        Ok(f) => f,
        Err(e) => panic!("cannot finish the archive: {e}"),
    };
    let elapsed = t.elapsed();
    samples.push((elapsed.as_secs_f64(), rss_mb()));
    done.store(true, Ordering::Release);
    if checker.join().is_err() {
        panic!("the checker failed");
    }
    let written = archive.counters().records_written.load(Ordering::Relaxed);
    let counted = checked.records.load(Ordering::Relaxed);
    let rss: Vec<f64> = samples.iter().map(|s| s.1).collect();
    let at = |f: f64| {
        let want = elapsed.as_secs_f64() * f;
        samples
            .iter()
            .min_by(|a, b| (a.0 - want).abs().total_cmp(&(b.0 - want).abs()))
            .map_or((0.0, 0.0), |s| *s)
    };
    let (first, middle, end) = (
        samples.get(1).copied().unwrap_or_default(),
        at(0.5),
        at(1.0),
    );
    let max = rss.iter().copied().fold(0.0, f64::max);
    let min_after_start = rss[1..].iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "sustained {secs} s: {pushed} live records pushed in {:.1} s, finished after {:.1} s = \
         {:.0} records/s; {refused} batches refused by the full queue and offered again",
        pushing.as_secs_f64(),
        elapsed.as_secs_f64(),
        pushed as f64 / elapsed.as_secs_f64()
    );
    println!(
        "  RSS: {:.1} MB before the first push, {:.1} MB at {:.0} s, {:.1} MB at {:.0} s \
         (middle), {:.1} MB at {:.0} s (end); {:.1} to {:.1} MB over {} samples after the start",
        rss[0],
        first.1,
        first.0,
        middle.1,
        middle.0,
        end.1,
        end.0,
        min_after_start,
        max,
        rss.len() - 1
    );
    println!(
        "  files: {} rotated at {} MiB, {:.1} GB in all ({:.1} bytes/record), each streamed back \
         and deleted once finished ({:.1} s spent counting): {counted} records counted in the \
         files, {written} written by the archive, {pushed} pushed",
        files.len(),
        max_bytes >> 20,
        checked.bytes.load(Ordering::Relaxed) as f64 / 1e9,
        checked.bytes.load(Ordering::Relaxed) as f64 / pushed.max(1) as f64,
        checked.busy_micros.load(Ordering::Relaxed) as f64 / 1e6
    );
    assert_eq!(
        checked.files.load(Ordering::Relaxed),
        files.len() as u64,
        "files not counted"
    );
    assert_eq!(written, pushed, "records not written");
    assert_eq!(counted, pushed, "records lost on the way to the files");
    side_by_side(dir, &stream);
}

/// Pushes round `seq` of the stream, as a collector does (a copy of each batch's bytes, as it
/// takes them out of Zenoh's buffer, and the batch decoded from them lent to the archive);
/// a batch the full queue refuses is offered again half a millisecond later (the queue holds
/// seconds of records: waiting a little leaves the cores to the writer instead of spinning).
/// Returns the refusals.
fn push_round(archive: &Archive, stream: &Stream, seq: u64) -> u64 {
    let mut refused = 0;
    for (batch, cdr) in stream.round(seq) {
        while !archive.encoded_samples(batch, cdr.clone()) {
            refused += 1;
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    refused
}

/// Rounds of the archive against the mcap crate alone.
const SIDE_BY_SIDE_ROUNDS: usize = 15;

/// Records of each side in a round.
const SIDE_BY_SIDE_RECORDS: u64 = 8_000_000;

/// The archive alone (a fresh session, pushed as in the sustained run, timed until its file is
/// finished) and the mcap crate alone on the same records, in turns, [`SIDE_BY_SIDE_ROUNDS`]
/// times: this machine's noise moves both alike, and the medians are printed.
fn side_by_side(dir: &Path, stream: &Stream) {
    let (mut ours, mut alone, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for round in 0..SIDE_BY_SIDE_ROUNDS {
        let session = format!("side-by-side-{round}");
        let archive = match Archive::start(ArchiveConfig::new(dir, &session)) {
            Ok(a) => a,
            Err(e) => panic!("cannot start the archive in {}: {e}", dir.display()),
        };
        let t = Instant::now();
        let mut seq = 0;
        while seq * ((ROBOTS * BATCH) as u64) < SIDE_BY_SIDE_RECORDS {
            push_round(&archive, stream, seq);
            seq += 1;
        }
        let files = match archive.finish(None) {
            Ok(f) => f,
            Err(e) => panic!("cannot finish the archive: {e}"),
        };
        let rate = (seq * (ROBOTS * BATCH) as u64) as f64 / t.elapsed().as_secs_f64();
        for f in files {
            let _ = std::fs::remove_file(f);
        }
        let anchor = mcap_alone(dir, stream, SIDE_BY_SIDE_RECORDS);
        println!(
            "  round {}: the archive {rate:.0} records/s, the mcap crate alone {anchor:.0} \
             records/s: {:.2}x",
            round + 1,
            rate / anchor
        );
        ours.push(rate);
        alone.push(anchor);
        ratios.push(rate / anchor);
    }
    println!(
        "side by side, {SIDE_BY_SIDE_ROUNDS} rounds of {SIDE_BY_SIDE_RECORDS} records: the \
         archive {:.0} records/s, the mcap crate alone (the archive's settings, each batch and \
         its pose) {:.0} records/s (medians): the archive at {:.2}x (median of the rounds)",
        median(&mut ours),
        median(&mut alone),
        median(&mut ratios)
    );
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values.get(values.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The batches the sustained run pushes, as agents send them (CDR): a round is one batch a
/// robot, [`ROUNDS`] rounds encoded ahead and pushed in turn, so that the pusher costs a
/// copy, as the collector's does, and leaves the cores to the archive.
struct Stream {
    rounds: Vec<Vec<(SampleBatch, Vec<u8>)>>,
}

/// Distinct rounds of batches the sustained run cycles through.
const ROUNDS: usize = 64;

impl Stream {
    fn new() -> Stream {
        let templates = batches(ROBOTS * BATCH);
        let span = BATCH as f64 * 0.05;
        let rounds = (0..ROUNDS)
            .map(|k| {
                templates
                    .iter()
                    .map(|t| {
                        let mut b = t.clone();
                        b.seq = k as u64;
                        for r in &mut b.records {
                            r.t += k as f64 * span;
                        }
                        match fleet_proto::record_batch::encode(&b) {
                            Ok(cdr) => (b, cdr),
                            Err(e) => panic!("a batch does not encode: {e}"),
                        }
                    })
                    .collect()
            })
            .collect();
        Stream { rounds }
    }

    fn round(&self, seq: u64) -> &[(SampleBatch, Vec<u8>)] {
        &self.rounds[seq as usize % ROUNDS]
    }
}

/// The mcap crate alone, on this thread, with the archive's settings
/// ([`fleet_aggregator::archive::write_options`]), writing the messages the archive writes for
/// `records` records of the stream (each batch's bytes and its pose) into one file (no
/// rotation; `fsync`ed once finished, as the archive's files are): records per second.
fn mcap_alone(dir: &Path, stream: &Stream, records: u64) -> f64 {
    use fleet_proto::ros::{self, Header, Point, Pose, PoseStamped, Quaternion};
    let poses: Vec<Vec<Vec<u8>>> = stream
        .rounds
        .iter()
        .map(|round| {
            round
                .iter()
                .map(|(b, _)| {
                    let r = b.records.last().cloned().unwrap_or_default();
                    let p = PoseStamped {
                        header: Header::at(r.t, "map"),
                        pose: Pose {
                            position: Point {
                                x: r.x,
                                y: r.y,
                                z: 0.0,
                            },
                            orientation: Quaternion::from_yaw(r.theta),
                        },
                    };
                    ros::encode(&p).unwrap_or_default()
                })
                .collect()
        })
        .collect();
    let t = Instant::now();
    let (mut written, mut file, mut sequence, mut log_time) = (0u64, 0, 0u32, 0u64);
    while written < records {
        file += 1;
        let path = dir.join(format!("alone-{file}.mcap"));
        let out = match std::fs::File::create(&path) {
            Ok(f) => std::io::BufWriter::new(f),
            Err(e) => panic!("cannot create {}: {e}", path.display()),
        };
        let mut w = match fleet_aggregator::archive::write_options().create(out) {
            Ok(w) => w,
            Err(e) => panic!("{e}"),
        };
        let mut channels = std::collections::HashMap::new();
        let schema = w
            .add_schema(
                fleet_proto::record_batch::TYPE_NAME,
                "ros2msg",
                fleet_proto::record_batch::DEFINITION.as_bytes(),
            )
            .unwrap_or_default();
        let mut seq = 0u64;
        while written < records {
            let round = stream.round(seq);
            for (k, (b, cdr)) in round.iter().enumerate() {
                let ids = *channels.entry(b.robot.clone()).or_insert_with(|| {
                    let meta = Default::default();
                    let records =
                        w.add_channel(schema, &format!("/{}/records", b.robot), "cdr", &meta);
                    let pose = w.add_channel(schema, &format!("/{}/pose", b.robot), "cdr", &meta);
                    (records.unwrap_or_default(), pose.unwrap_or_default())
                });
                for (channel, data) in [(ids.0, cdr), (ids.1, &poses[seq as usize % ROUNDS][k])] {
                    sequence = sequence.wrapping_add(1);
                    log_time += 1;
                    let header = mcap::records::MessageHeader {
                        channel_id: channel,
                        sequence,
                        log_time,
                        publish_time: log_time,
                    };
                    if let Err(e) = w.write_to_known_channel(&header, data) {
                        panic!("{e}");
                    }
                }
                written += b.records.len() as u64;
            }
            seq += 1;
        }
        if let Err(e) = w.finish() {
            panic!("{e}");
        }
        // On disk at the end, as the archive's files are when it finishes.
        match w.into_inner().into_inner() {
            Ok(f) => {
                if let Err(e) = f.sync_all() {
                    panic!("cannot sync {}: {e}", path.display());
                }
            }
            Err(e) => panic!("cannot write {}: {e}", path.display()),
        }
        let _ = std::fs::remove_file(&path);
    }
    written as f64 / t.elapsed().as_secs_f64()
}

fn main() {
    let dir = match tempfile::tempdir() {
        Ok(d) => d,
        Err(e) => panic!("no temporary folder: {e}"),
    };
    if let Ok(secs) = std::env::var("ARCHIVE_SUSTAINED_SECS") {
        match secs.parse::<u64>() {
            Ok(secs) => sustained_for(dir.path(), secs),
            Err(e) => panic!("ARCHIVE_SUSTAINED_SECS={secs}: {e}"),
        }
        return;
    }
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
