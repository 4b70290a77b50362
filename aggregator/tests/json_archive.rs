//! Archives of the first format (reports and live records as JSON, `fleet_eval.LiveRecord`
//! channels) stay readable: `fixtures/json-archive.mcap` was written by the aggregator of that
//! format from the runs and batches below, and every reader of today must find them there
//! with the same numbers.

use std::path::{Path, PathBuf};

use fleet_aggregator::archive::{read_archive, Archive, ArchiveConfig};
use fleet_proto::metrics::Metrics;
use fleet_proto::report::{Outcome, Person, Pose2D, Record, RunReport, SampleBatch};

/// The fixture's runs: two robots, two planners, three runs.
pub fn runs() -> Vec<RunReport> {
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
pub fn batches() -> Vec<SampleBatch> {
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

/// Writes the fixture with the aggregator of the first format; run once, when it was made.
#[test]
#[ignore]
fn write_fixture() {
    let dir = tempfile::tempdir().unwrap();
    let archive = Archive::start(ArchiveConfig::new(dir.path(), "json-archive")).unwrap();
    for b in batches() {
        assert!(archive.samples(b));
    }
    for r in runs() {
        let (tx, rx) = std::sync::mpsc::channel();
        archive.report(r, Box::new(move |d| tx.send(d).unwrap())).unwrap();
        rx.recv().unwrap().unwrap();
    }
    let files = archive.finish(None).unwrap();
    std::fs::copy(&files[0], fixture()).unwrap();
    let c = read_archive(&fixture()).unwrap();
    assert_eq!(c.reports, runs());
}
