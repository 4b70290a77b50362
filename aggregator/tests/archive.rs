//! The MCAP archive with real files: what a reader (Foxglove, the `mcap` crate) sees, the
//! fleet statistics at the end, recovery after truncation at every kind of offset (exactly
//! the messages of the complete chunks), and damaged input that must never panic.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::mpsc;
use std::time::Duration;

use fleet_aggregator::archive::{
    is_finished, read_archive, read_metadata, recover, Archive, ArchiveConfig,
};
use fleet_core::stats::FleetStatsOf;
use fleet_proto::metrics::Metrics;
use fleet_proto::report::{Pose2D, Record, RejectionCounts, RunReport, SampleBatch};
use fleet_proto::ros;
use fleet_proto::stats::{FleetStats, StatsFilter};

/// Now on the wall clock, ns since the Unix epoch.
fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

fn report(robot: &str, run: &str, ended_at: f64) -> RunReport {
    RunReport::builder(robot, run, "dwa")
        .map("office02")
        .start(Pose2D::default())
        .goal(Pose2D {
            x: 3.0,
            y: 4.0,
            theta: 0.5,
        })
        .reason("within 0.3 m of the goal")
        .times(ended_at - 30.0, ended_at)
        .records(600)
        .rejections(RejectionCounts {
            non_finite: 1,
            ..RejectionCounts::default()
        })
        .rejected_messages("/odom", 2)
        .metrics(Metrics {
            travel_time: Some(30.0),
            min_obstacle_distance: Some(0.4),
            ..Metrics::default()
        })
        .agent("fleet-agent test")
        .build()
}

fn batch(robot: &str, run: &str, seq: u64, n: usize) -> SampleBatch {
    SampleBatch {
        robot: robot.into(),
        run_id: run.into(),
        map: None,
        seq,
        records: (0..n)
            .map(|k| Record {
                people: Vec::new(),
                t: 1_800_000_000.0 + seq as f64 * 10.0 + k as f64 * 0.1,
                x: k as f64,
                y: -(k as f64),
                theta: 0.1,
                v: 0.5,
                omega: 0.0,
                d: (k % 3 != 0).then_some(1.0),
                c: Some(0.01),
            })
            .collect(),
        dropped: 0,
        wall_offset: None,
    }
}

/// Queues a report and waits until the archive says it is on disk.
fn report_durably(archive: &Archive, r: RunReport) {
    let (tx, rx) = mpsc::channel();
    let sent = archive.report(
        r,
        Box::new(move |result| {
            let _ = tx.send(result);
        }),
    );
    assert!(sent.is_ok(), "{sent:?}");
    let durable = rx.recv_timeout(Duration::from_secs(10));
    assert_eq!(durable, Ok(Ok(())));
}

#[test]
fn readers_see_per_robot_channels_with_their_schemas_and_the_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = ArchiveConfig::new(dir.path(), "readers");
    config.settings = BTreeMap::from([("prefix".to_owned(), "fleet".to_owned())]);
    let started_ns = now_ns();
    let archive = Archive::start(config).unwrap();
    for robot in ["alpha", "beta", "gamma"] {
        assert!(archive.samples(&batch(robot, "run1", 0, 25)));
        report_durably(&archive, report(robot, "run1", 1_800_000_100.0));
    }
    let stats = FleetStats::from_reports(
        &StatsFilter::default(),
        &[report("alpha", "run1", 1.0), report("beta", "run1", 1.0)],
    );
    let files = archive.finish(Some(stats.clone())).unwrap();
    assert_eq!(files.len(), 1);
    let path = &files[0];
    assert!(is_finished(path).unwrap());

    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let mut topics: Vec<&str> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .collect();
    topics.sort();
    let mut want = vec!["/tf_static".to_owned()];
    for robot in ["alpha", "beta", "gamma"] {
        for t in ["path", "pose", "records", "report"] {
            want.push(format!("/{robot}/{t}"));
        }
    }
    want.sort();
    assert_eq!(topics, want);
    for c in summary.channels.values() {
        let schema = c.schema.as_ref().expect("a schema");
        if c.topic.ends_with("/report") {
            assert_eq!(c.message_encoding, "json", "{}", c.topic);
            assert_eq!(schema.encoding, "jsonschema", "{}", c.topic);
            // The schema is the JSON Schema of the message type, valid JSON naming its fields.
            let s: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
            let props = s["properties"].as_object().expect("properties");
            assert_eq!(schema.name, "fleet_eval.RunReport");
            assert!(props.contains_key("run_id") && props.contains_key("metrics"));
            continue;
        }
        assert_eq!(c.message_encoding, "cdr", "{}", c.topic);
        assert_eq!(schema.encoding, "ros2msg", "{}", c.topic);
        let name = match c.topic.rsplit('/').next().unwrap() {
            "records" => "fleet_eval_msgs/msg/RecordBatch",
            "pose" => "geometry_msgs/msg/PoseStamped",
            "path" => "nav_msgs/msg/Path",
            "tf_static" => "tf2_msgs/msg/TFMessage",
            other => panic!("unexpected topic {other}"),
        };
        assert_eq!(schema.name, name);
        let definition = std::str::from_utf8(&schema.data).unwrap();
        if name.ends_with("RecordBatch") {
            assert_eq!(definition, fleet_proto::record_batch::DEFINITION);
        }
    }
    // Every message decodes as its channel's type; log times are the wall clock of receipt.
    let mut messages = 0;
    let (before, after) = (started_ns, now_ns());
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let topic = m.channel.topic.as_str();
        assert!((before..=after).contains(&m.log_time), "{topic}");
        if topic.ends_with("/report") {
            let r: RunReport = serde_json::from_slice(&m.data).unwrap();
            assert_eq!(r.run_id, "run1");
        } else if topic.ends_with("/records") {
            let b = fleet_proto::record_batch::decode(&m.data).unwrap();
            assert_eq!(b.records.len(), 25);
            assert!(b.records[0].t >= 1.8e9);
        } else if topic.ends_with("/pose") {
            let p: ros::PoseStamped = ros::decode(&m.data).unwrap();
            assert_eq!(p.pose.position.x, 24.0);
        } else if topic.ends_with("/path") {
            let p: ros::Path = ros::decode(&m.data).unwrap();
            assert_eq!(p.poses.len(), 25);
        } else {
            let tf: ros::TFMessage = ros::decode(&m.data).unwrap();
            assert_eq!(tf.transforms.len(), 1);
        }
        messages += 1;
    }
    // The batches name no map, the reports office02: two placements.
    assert_eq!(messages, 3 * 4 + 2);

    let meta = read_metadata(path).unwrap();
    // The reader agrees with the file's own metadata index.
    let indexed: BTreeMap<String, BTreeMap<String, String>> = summary
        .metadata_indexes
        .iter()
        .map(|i| {
            let m = mcap::read::metadata(&bytes, i).unwrap();
            (m.name, m.metadata)
        })
        .collect();
    assert_eq!(meta, indexed);
    assert_eq!(meta["session"]["prefix"], "fleet");
    let back: FleetStats = serde_json::from_str(&meta["fleet_stats"]["json"]).unwrap();
    assert_eq!(back, stats);

    let contents = read_archive(path).unwrap();
    assert_eq!(contents.error, None);
    assert_eq!(contents.reports.len(), 3);
    assert_eq!(
        contents.reports[0],
        report("alpha", "run1", 1_800_000_100.0)
    );
    assert_eq!(contents.records.len(), 75);
}

/// Under a simulator that restarts its clock, two runs of one robot both start near 0 s of
/// robot time. The archive's message times are the aggregator's wall clock when each message
/// came: the second run's messages all come after the first's, never interleaved, while the
/// records keep their robot times.
#[test]
fn message_times_are_the_wall_clock_of_receipt_across_clock_resets() {
    let dir = tempfile::tempdir().unwrap();
    let archive = Archive::start(ArchiveConfig::new(dir.path(), "walls")).unwrap();
    let before = now_ns();
    // Run 1: robot times 40.0 .. 41.9; run 2: robot times 0.0 .. 1.9, after it.
    for (run, t0) in [("run1", 40.0), ("run2", 0.0)] {
        for half in 0..2 {
            let mut b = batch("alpha", run, half, 10);
            for (k, r) in b.records.iter_mut().enumerate() {
                r.t = t0 + (half as usize * 10 + k) as f64 * 0.1;
            }
            assert!(archive.samples(&b));
            std::thread::sleep(Duration::from_millis(20));
        }
        report_durably(&archive, report("alpha", run, t0 + 1.9));
    }
    let files = archive.finish(None).unwrap();
    let after = now_ns();
    let bytes = std::fs::read(&files[0]).unwrap();
    // (run, log time, the records' robot times) of each records and report message.
    let mut seen: Vec<(String, u64, Vec<f64>)> = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic.ends_with("/records") {
            let b = fleet_proto::record_batch::decode(&m.data).unwrap();
            let ts = b.records.iter().map(|r| r.t).collect();
            seen.push((b.run_id, m.log_time, ts));
        } else if m.channel.topic.ends_with("/report") {
            let r: RunReport = serde_json::from_slice(&m.data).unwrap();
            seen.push((r.run_id, m.log_time, Vec::new()));
        }
    }
    assert_eq!(seen.len(), 6);
    // In file order and in time order alike, run 1 then run 2; batches 20 ms apart.
    let runs: Vec<&str> = seen.iter().map(|s| s.0.as_str()).collect();
    assert_eq!(runs, ["run1", "run1", "run1", "run2", "run2", "run2"]);
    assert!(seen.windows(2).all(|w| w[0].1 <= w[1].1), "{seen:?}");
    assert!(seen[1].1 - seen[0].1 >= 15_000_000, "{seen:?}");
    assert!(seen[0].1 >= before && seen[5].1 <= after);
    // The records keep the robot's own times.
    let ts: Vec<f64> = seen[3].2.iter().chain(&seen[4].2).copied().collect();
    assert_eq!(ts.len(), 20);
    assert!(
        (ts[0] - 0.0).abs() < 1e-12 && (ts[19] - 1.9).abs() < 1e-9,
        "{ts:?}"
    );
}

/// The messages of each complete chunk of a finished file, by the chunk's end offset.
fn messages_by_chunk_end(bytes: &[u8]) -> Vec<(u64, usize)> {
    let summary = mcap::Summary::read(bytes).unwrap().expect("a summary");
    let mut out: Vec<(u64, usize)> = summary
        .chunk_indexes
        .iter()
        .map(|ci| {
            let n = summary.stream_chunk(bytes, ci).unwrap().count();
            (ci.chunk_start_offset + ci.chunk_length, n)
        })
        .collect();
    out.sort();
    out
}

#[test]
fn truncated_files_recover_exactly_the_messages_of_their_complete_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = ArchiveConfig::new(dir.path(), "cut");
    config.flush_interval = Duration::from_millis(15);
    let archive = Archive::start(config).unwrap();
    for k in 0..8u64 {
        assert!(archive.samples(&batch("bot", &format!("r{k}"), k, 30)));
        report_durably(
            &archive,
            report("bot", &format!("r{k}"), 1_800_000_000.0 + k as f64),
        );
        std::thread::sleep(Duration::from_millis(30));
    }
    let files = archive.finish(None).unwrap();
    let bytes = std::fs::read(&files[0]).unwrap();
    let chunks = messages_by_chunk_end(&bytes);
    assert!(chunks.len() >= 4, "{chunks:?}");
    let data_end = chunks.last().unwrap().0 as usize;

    // Cuts: inside the header, at and around each chunk's end, in the middle of each chunk,
    // and in the summary section.
    let mut cuts = vec![0, 4, 8, 20];
    let mut start = 0;
    for &(end, _) in &chunks {
        let end = end as usize;
        cuts.extend([end - 1, end, end + 1, (start + end) / 2]);
        start = end;
    }
    cuts.extend([data_end + 30, bytes.len() - 9, bytes.len() - 1]);
    for cut in cuts {
        let cut = cut.min(bytes.len());
        let path = dir.path().join(format!("cut-{cut}.mcap"));
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let r = recover(&path).unwrap();
        let expected: usize = chunks
            .iter()
            .filter(|(end, _)| *end as usize <= cut)
            .map(|(_, n)| n)
            .sum();
        assert_eq!(
            r.messages as usize,
            expected,
            "cut at {cut} of {}: {r:?}",
            bytes.len()
        );
        assert!(is_finished(&path).unwrap(), "cut at {cut}");
        let c = read_archive(&path).unwrap();
        assert_eq!(c.error, None, "cut at {cut}");
        let again = std::fs::read(&path).unwrap();
        let kept = mcap::MessageStream::new(&again).unwrap().count();
        assert_eq!(kept, expected, "cut at {cut}");
        // Whole batches only.
        assert!(c.records.len().is_multiple_of(30), "cut at {cut}");
        // The recovered file is itself a valid indexed MCAP.
        let again = std::fs::read(&path).unwrap();
        assert!(
            mcap::Summary::read(&again).unwrap().is_some(),
            "cut at {cut}"
        );
    }
}

#[test]
fn damaged_files_are_errors_or_partial_reads_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let archive = Archive::start(ArchiveConfig::new(dir.path(), "dmg")).unwrap();
    assert!(archive.samples(&batch("bot", "r", 0, 200)));
    report_durably(&archive, report("bot", "r", 1_800_000_000.0));
    let files = archive.finish(None).unwrap();
    let bytes = std::fs::read(&files[0]).unwrap();
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut rand = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    for case in 0..60 {
        let mut damaged = bytes.clone();
        match case % 3 {
            // Flip a few bytes anywhere.
            0 => {
                for _ in 0..4 {
                    let i = (rand() as usize) % damaged.len();
                    damaged[i] ^= 1 << (rand() % 8);
                }
            }
            // Zero a block, as a power cut may leave.
            1 => {
                let i = (rand() as usize) % damaged.len();
                let end = (i + 4096).min(damaged.len());
                damaged[i..end].fill(0);
            }
            // Cut anywhere, then append garbage.
            _ => {
                damaged.truncate((rand() as usize) % damaged.len());
                damaged.extend((0..64).map(|_| rand() as u8));
            }
        }
        let path = dir.path().join(format!("damaged-{case}.mcap"));
        std::fs::write(&path, &damaged).unwrap();
        let _ = read_archive(&path);
        let _ = is_finished(&path);
        let _ = recover(&path);
        let _ = read_archive(&path);
    }
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let _ = read_archive(&empty);
    let _ = recover(&empty);
    assert!(read_archive(Path::new("/nonexistent/x.mcap")).is_err());
}

#[test]
fn a_new_archive_never_overwrites_an_earlier_file() {
    let dir = tempfile::tempdir().unwrap();
    let first = Archive::start(ArchiveConfig::new(dir.path(), "same")).unwrap();
    report_durably(&first, report("bot", "r1", 1_800_000_000.0));
    let first_files = first.finish(None).unwrap();
    let second = Archive::start(ArchiveConfig::new(dir.path(), "same")).unwrap();
    report_durably(&second, report("bot", "r2", 1_800_000_001.0));
    let second_files = second.finish(None).unwrap();
    let mut reports = Vec::new();
    for f in first_files.iter().chain(&second_files) {
        reports.extend(read_archive(f).unwrap().reports);
    }
    let mut ids: Vec<String> = reports.into_iter().map(|r| r.run_id).collect();
    ids.sort();
    ids.dedup();
    assert_eq!(ids, ["r1", "r2"], "{first_files:?} {second_files:?}");
}

/// `fleet-aggregator export` on a real archive, as a process: one CSV row per run with its
/// metrics and labels, one per live record with its run's keys; JSON Lines for `.jsonl`.
#[test]
fn export_writes_a_row_per_run_and_per_live_record() {
    let dir = tempfile::tempdir().unwrap();
    let archive = Archive::start(ArchiveConfig::new(dir.path(), "export")).unwrap();
    for (k, robot) in ["alpha", "beta"].into_iter().enumerate() {
        assert!(archive.samples(&batch(robot, "run1", 0, 25)));
        assert!(archive.samples(&batch(robot, "run1", 1, 5)));
        let mut r = report(robot, "run1", 1_800_000_100.0 + k as f64);
        r.labels.insert("stack".into(), format!("v{k}"));
        report_durably(&archive, r);
    }
    let files = archive.finish(None).unwrap();
    let (runs, records, jsonl) = (
        dir.path().join("runs.csv"),
        dir.path().join("records.csv"),
        dir.path().join("runs.jsonl"),
    );
    for out in [&runs, &jsonl] {
        let status = std::process::Command::new(env!("CARGO_BIN_EXE_fleet-aggregator"))
            .arg("export")
            .arg(&files[0])
            .arg("--runs")
            .arg(out)
            .arg("--records")
            .arg(&records)
            .status()
            .unwrap();
        assert!(status.success());
    }
    let mut reader = csv::Reader::from_path(&runs).unwrap();
    let header: Vec<String> = reader.headers().unwrap().iter().map(String::from).collect();
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 2);
    assert_eq!(&rows[0][col("robot")], "alpha");
    assert_eq!(&rows[0][col("travel_time")], "30");
    assert_eq!(&rows[0][col("min_obstacle_distance")], "0.4");
    assert_eq!(&rows[1][col("label.stack")], "v1");
    assert_eq!(&rows[0][col("goal_y")], "4");
    let mut reader = csv::Reader::from_path(&records).unwrap();
    let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 2 * (25 + 5), "every live record");
    assert_eq!(&rows[0][0], "alpha");
    assert_eq!(&rows[0][1], "run1");
    // d every third record undefined: an empty cell.
    assert_eq!(&rows[0][9], "");
    assert_eq!(&rows[1][9], "1");
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&jsonl)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    assert_eq!(lines[1]["robot"], "beta");
    assert_eq!(lines[1]["travel_time"], 30.0);
}
