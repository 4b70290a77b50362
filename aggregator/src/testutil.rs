//! Reports and batches of live records for the unit tests of the intake, the client and the archive.

use fleet_proto::metrics::Metrics;
use fleet_proto::report::{Record, RunReport, RunReportBuilder, SampleBatch};

/// A run of `planner` on `robot`, from 100 s to 110 s, of two records; the rest is each test's.
pub fn run(robot: &str, run_id: &str, planner: &str) -> RunReportBuilder {
    RunReport::builder(robot, run_id, planner)
        .times(100.0, 110.0)
        .records(2)
}

/// A dwa run as [`run`] makes it, with the default metrics.
pub fn report(robot: &str, run_id: &str) -> RunReport {
    run(robot, run_id, "dwa").build()
}

/// Metrics that hold only a travel time.
pub fn travel_time(seconds: f64) -> Metrics {
    Metrics {
        travel_time: Some(seconds),
        ..Metrics::default()
    }
}

/// Batch `seq` of a run's live records: `n` records, the k-th at t = 100 + k s, x = k m.
pub fn batch(robot: &str, run_id: &str, seq: u64, n: usize) -> SampleBatch {
    SampleBatch {
        robot: robot.into(),
        run_id: run_id.into(),
        map: None,
        seq,
        records: (0..n)
            .map(|k| Record {
                people: Vec::new(),
                t: 100.0 + k as f64,
                x: k as f64,
                y: 0.0,
                theta: 0.0,
                v: 0.5,
                omega: 0.0,
                d: Some(1.0),
                c: None,
            })
            .collect(),
        dropped: 0,
        wall_offset: None,
    }
}
