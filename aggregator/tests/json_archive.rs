//! Archives of the first format (reports and live records as JSON, `fleet_eval.LiveRecord`
//! channels) stay readable: `fixtures/json-archive.mcap` was written by the aggregator of that
//! format from the runs and batches below, and every reader of today (`report`, `export`,
//! `compare`, recovery, a running aggregator reading its archive back) must find them there
//! with the same numbers.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use fleet_aggregator::archive::{read_archive, recover, LiveRecord};
use fleet_proto::metrics::Metrics;
use fleet_proto::report::{Outcome, Person, Pose2D, Record, RunReport, SampleBatch};
use serde_json::Value;

/// The fixture's runs: two robots, two planners, three runs.
fn runs() -> Vec<RunReport> {
    let run = |robot: &str, id: &str, planner: &str, ended: f64, travel: f64, clearance: f64| {
        RunReport::builder(robot, id, planner)
            .map("office02")
            .task("office02/1")
            .seed(7)
            .outcome(Outcome::Reached)
            .start(Pose2D::default())
            .goal(Pose2D {
                x: 4.0,
                y: 0.0,
                theta: 0.0,
            })
            .times(ended - travel, ended)
            .records(5)
            .metrics(Metrics {
                travel_time: Some(travel),
                min_obstacle_distance: Some(clearance),
                time_in_danger: Some(0.25),
                ..Metrics::default()
            })
            .agent("fleet-agent 0.1.0")
            .build()
    };
    vec![
        run("alpha", "alpha-1", "dwa", 1_800_000_020.0, 12.0, 0.42),
        run("alpha", "alpha-2", "teb", 1_800_000_060.0, 9.5, 0.61),
        run("beta", "beta-1", "dwa", 1_800_000_030.0, 14.0, 0.35),
    ]
}

/// The fixture's live records: five a run, in two batches, one run with people.
fn batches() -> Vec<SampleBatch> {
    runs()
        .iter()
        .flat_map(|r| {
            let record = |k: usize| Record {
                t: r.started_at + k as f64 * 0.5,
                x: k as f64 * 0.8,
                y: 0.25 * k as f64,
                theta: 0.1 * k as f64,
                v: 0.4 + 0.05 * k as f64,
                omega: -0.02 * k as f64,
                d: (k != 2).then_some(1.5 - 0.1 * k as f64),
                c: (k != 4).then_some(0.004 + 0.001 * k as f64),
                people: if r.run_id == "beta-1" && k >= 3 {
                    vec![Person {
                        x: 3.0,
                        y: 1.0 - k as f64 * 0.1,
                        vx: 0.0,
                        vy: -0.2,
                    }]
                } else {
                    Vec::new()
                },
            };
            [(0, 0..3), (1, 3..5)].map(|(seq, ks)| SampleBatch {
                robot: r.robot.clone(),
                run_id: r.run_id.clone(),
                map: None,
                seq,
                records: ks.map(record).collect(),
                dropped: 0,
                wall_offset: Some(0.0),
            })
        })
        .collect()
}

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/json-archive.mcap")
}

const DEADLINE: Duration = Duration::from_secs(60);

/// Runs `fleet-aggregator` with `args`; its standard output.
fn aggregator(args: &[&OsStr]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_fleet-aggregator"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn os(s: &str) -> &OsStr {
    OsStr::new(s)
}

/// The fixture's numbers, by hand: dwa 2 runs (12 s and 14 s, clearances 0.42 and 0.35 m),
/// teb 1 run (9.5 s, 0.61 m).
fn check_stats(s: &Value) {
    assert_eq!(s["runs"], 3);
    let planner = |name: &str| {
        s["planners"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["planner"] == name)
            .unwrap_or_else(|| panic!("no {name} in {s}"))
            .clone()
    };
    let (dwa, teb) = (planner("dwa"), planner("teb"));
    assert_eq!(
        (dwa["runs"].as_u64(), teb["runs"].as_u64()),
        (Some(2), Some(1))
    );
    let mean = |p: &Value, m: &str| p["metrics"][m]["mean"].as_f64().unwrap();
    assert!((mean(&dwa, "travel_time") - 13.0).abs() < 1e-12);
    assert!((mean(&dwa, "min_obstacle_distance") - 0.385).abs() < 1e-12);
    assert!((mean(&teb, "travel_time") - 9.5).abs() < 1e-12);
    assert!((mean(&teb, "min_obstacle_distance") - 0.61).abs() < 1e-12);
}

#[test]
fn the_first_format_reads_back_as_it_was_written() {
    let c = read_archive(&fixture()).unwrap();
    assert_eq!(c.error, None);
    assert_eq!(c.reports, runs());
    let want: Vec<LiveRecord> = batches()
        .into_iter()
        .flat_map(|b| {
            b.records.into_iter().map(move |record| LiveRecord {
                robot: b.robot.clone(),
                run_id: b.run_id.clone(),
                seq: b.seq,
                record,
            })
        })
        .collect();
    assert_eq!(c.records, want);
    assert_eq!(c.other_messages, 0);
    // It is the first format indeed: one JSON record a message.
    let bytes = std::fs::read(fixture()).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(summary
        .channels
        .values()
        .any(|ch| ch.topic == "/beta/records" && ch.message_encoding == "json"));
}

#[test]
fn report_export_compare_recovery_and_a_running_aggregator_give_its_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let archive = dir.path().join("archive");
    std::fs::create_dir(&archive).unwrap();
    let file = archive.join("json-archive-001.mcap");
    std::fs::copy(fixture(), &file).unwrap();

    let report: Value = serde_json::from_str(&aggregator(&[
        os("report"),
        file.as_os_str(),
        os("--format"),
        os("json"),
    ]))
    .unwrap();
    check_stats(&report);
    // Re-evaluated from the archived records, the runs are there still.
    let again: Value = serde_json::from_str(&aggregator(&[
        os("report"),
        file.as_os_str(),
        os("--d-safe"),
        os("0.5"),
        os("--format"),
        os("json"),
    ]))
    .unwrap();
    assert_eq!(again["runs"], 3);

    let records = dir.path().join("records.csv");
    aggregator(&[
        os("export"),
        file.as_os_str(),
        os("--records"),
        records.as_os_str(),
    ]);
    let csv = std::fs::read_to_string(&records).unwrap();
    assert_eq!(csv.lines().count(), 1 + 15);
    assert!(csv.lines().nth(1).unwrap().starts_with("alpha,alpha-1,0,"));

    let compared: Value = serde_json::from_str(&aggregator(&[
        os("compare"),
        os("--baseline"),
        os("dwa"),
        os("--format"),
        os("json"),
        os("--archive"),
        file.as_os_str(),
    ]))
    .unwrap();
    assert_eq!(compared["baseline"], "dwa", "{compared}");

    // A copy cut before its summary recovers with every report and record.
    let cut = dir.path().join("cut.mcap");
    let bytes = std::fs::read(fixture()).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let data_end = summary
        .chunk_indexes
        .iter()
        .map(|c| c.chunk_start_offset + c.chunk_length)
        .max()
        .unwrap() as usize;
    std::fs::write(&cut, &bytes[..data_end + 1]).unwrap();
    recover(&cut).unwrap();
    let c = read_archive(&cut).unwrap();
    assert_eq!((c.error, c.reports, c.records.len()), (None, runs(), 15));

    // A running aggregator reads it back at start and answers its numbers over Zenoh.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut running = Command::new(env!("CARGO_BIN_EXE_fleet-aggregator"))
        .args(["run", "--name", "old", "--listen", &endpoint])
        .arg("--no-multicast-scouting")
        .arg("--archive")
        .arg(&archive)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let stats = loop {
        let out = Command::new(env!("CARGO_BIN_EXE_fleet-aggregator"))
            .args(["stats", "--format", "json", "--connect", &endpoint])
            .arg("--no-multicast-scouting")
            .output()
            .unwrap();
        if out.status.success() {
            let s: Value = serde_json::from_slice(&out.stdout).unwrap();
            if s["runs"] == 3 {
                break s;
            }
        }
        assert!(start.elapsed() < DEADLINE, "the aggregator never answered");
        std::thread::sleep(Duration::from_millis(200));
    };
    let _ = running.kill();
    let _ = running.wait();
    check_stats(&stats);
}
