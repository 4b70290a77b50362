//! Archived runs and live records for analysis tools, sans IO: one row per run with every
//! metric and label, one row per live record with its run's keys, as CSV or JSON Lines,
//! written to any `io::Write`. The CSV has a header, one value per cell, empty cells where a
//! value is undefined, and nothing else, so that `pandas.read_csv(path)` reads it as it is.
//! Text cells of the CSV have their control characters escaped and a leading `'` where a
//! spreadsheet would take them for a formula ([`fleet_edge::format::csv_text`]); JSON Lines
//! carry text as it is, and counts and seeds as exact integers. The Parquet export
//! ([`crate::parquet`]) writes the same rows, typed.
//!
//! ```
//! use fleet_aggregator::export::{runs_csv, EXPORT_RUN_COLUMNS};
//! use fleet_proto::report::RunReport;
//!
//! let run = RunReport::builder("bot1", "r-1", "dwa").map("office02").build();
//! let mut out = Vec::new();
//! runs_csv(&[run], &mut out)?;
//! let text = String::from_utf8(out)?;
//! assert!(text.starts_with(&EXPORT_RUN_COLUMNS.join(",")));
//! assert_eq!(text.lines().count(), 2);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::BTreeSet;
use std::io::Write;

use fleet_edge::format::{csv_text, machine, visible};
use fleet_proto::archive::LiveRecord;
use fleet_proto::metrics::{ExtraMetric, Metric};
use fleet_proto::report::RunReport;

/// The columns of a run row that every export has, in order; the six metrics, the extra
/// metrics and one `label.<key>` column per label key present follow.
pub const EXPORT_RUN_COLUMNS: [&str; 18] = [
    "robot",
    "run_id",
    "planner",
    "map",
    "task",
    "seed",
    "outcome",
    "reason",
    "started_at",
    "ended_at",
    "records",
    "rejected_records",
    "d_safe",
    "start_x",
    "start_y",
    "start_theta",
    "goal_x",
    "goal_y",
];

/// The columns of a live-record row.
pub const EXPORT_RECORD_COLUMNS: [&str; 11] = [
    "robot", "run_id", "seq", "t", "x", "y", "theta", "v", "omega", "d", "c",
];

/// The columns of the people export: one row per person at a live record.
pub const EXPORT_PEOPLE_COLUMNS: [&str; 9] = [
    "robot", "run_id", "seq", "t", "person", "x", "y", "vx", "vy",
];

/// Why an export could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("cannot write the export: {0}")]
    Io(#[from] std::io::Error),
    #[error("cannot write the CSV: {0}")]
    Csv(#[from] csv::Error),
    #[error("cannot write a JSON line: {0}")]
    Json(#[from] serde_json::Error),
    #[error("cannot write the Parquet {what}: {source}")]
    Parquet {
        /// What was being written: the file's schema, a column, a row group.
        what: String,
        #[source]
        source: ::parquet::errors::ParquetError,
    },
    #[error("cannot partition {rows} by {field:?}: the fields there are {valid}")]
    PartitionField {
        rows: &'static str,
        field: String,
        valid: String,
    },
    #[error("{0} exists and is not an empty folder: a partitioned export writes a new one")]
    FolderNotEmpty(std::path::PathBuf),
}

/// The label keys of `runs`, sorted.
pub(crate) fn label_keys(runs: &[RunReport]) -> Vec<String> {
    let keys: BTreeSet<&String> = runs.iter().flat_map(|r| r.labels.keys()).collect();
    keys.into_iter().cloned().collect()
}

/// The header of a run row, for `runs`.
pub fn run_header(runs: &[RunReport]) -> Vec<String> {
    let mut header: Vec<String> = EXPORT_RUN_COLUMNS.iter().map(|c| c.to_string()).collect();
    header.extend(Metric::ALL.iter().map(|m| m.name().to_owned()));
    header.extend(ExtraMetric::ALL.iter().map(|m| m.name().to_owned()));
    header.extend(label_keys(runs).iter().map(|k| format!("label.{k}")));
    header
}

/// One cell of a row, typed: text, an integer, a measured value or a time. Each column has
/// one kind of cell, whatever the row (the Parquet export takes its schema from them).
pub(crate) enum Cell {
    /// Text from the report (names, the task, the reason, label values); empty when absent.
    Text(String),
    /// A count every row has: an integer, exact in every export.
    Count(u64),
    /// A seed: an integer, exact in every export, absent when not said.
    Int(Option<u64>),
    /// A measured value: a floating-point number, absent when undefined.
    Num(Option<f64>),
    /// A value every row has (a pose, the safety distance).
    Real(f64),
    /// A time, seconds on the robot's clock (since the Unix epoch, or a simulator's start).
    Time(f64),
}

impl Cell {
    /// The cell as CSV text: text cells [`csv_text`] (control characters escaped, a leading
    /// `'` before what a spreadsheet would run as a formula), numbers as they read back.
    fn csv(&self) -> String {
        match self {
            Cell::Text(t) => csv_text(t),
            Cell::Count(v) => v.to_string(),
            Cell::Int(v) => v.map(|v| v.to_string()).unwrap_or_default(),
            Cell::Num(v) => machine(*v),
            Cell::Real(v) | Cell::Time(v) => machine(Some(*v)),
        }
    }

    /// The cell as JSON: empty or absent is `null`, integers JSON integers, measured values
    /// JSON numbers, text as it is (JSON escapes control characters itself).
    fn json(self) -> serde_json::Value {
        use serde_json::Value;
        match self {
            Cell::Text(t) if t.is_empty() => Value::Null,
            Cell::Text(t) => Value::String(t),
            Cell::Count(v) => Value::from(v),
            Cell::Int(v) => v.map_or(Value::Null, Value::from),
            Cell::Num(v) => v
                .and_then(serde_json::Number::from_f64)
                .map_or(Value::Null, Value::Number),
            Cell::Real(v) | Cell::Time(v) => {
                serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
            }
        }
    }
}

/// One run as the cells of [`run_header`] (with the label keys `keys`).
pub(crate) fn run_row(r: &RunReport, keys: &[String]) -> Vec<Cell> {
    let text = |t: &str| Cell::Text(t.to_owned());
    let mut row = vec![
        text(&r.robot),
        text(&r.run_id),
        text(&r.planner),
        text(r.map.as_deref().unwrap_or_default()),
        text(r.task.as_deref().unwrap_or_default()),
        Cell::Int(r.seed),
        Cell::Text(r.outcome.to_string()),
        text(&r.reason),
        Cell::Time(r.started_at),
        Cell::Time(r.ended_at),
        Cell::Count(r.records),
        Cell::Count(r.rejected_records),
        Cell::Real(r.d_safe),
        Cell::Num(r.start.map(|s| s.x)),
        Cell::Num(r.start.map(|s| s.y)),
        Cell::Num(r.start.map(|s| s.theta)),
        Cell::Real(r.goal.x),
        Cell::Real(r.goal.y),
    ];
    row.extend(Metric::ALL.iter().map(|&m| Cell::Num(r.metrics.get(m))));
    row.extend(
        ExtraMetric::ALL
            .iter()
            .map(|&m| Cell::Num(r.extra_metrics.get(m))),
    );
    row.extend(
        keys.iter()
            .map(|k| text(r.labels.get(k).map(String::as_str).unwrap_or_default())),
    );
    row
}

/// Writes one CSV row per run, with a header. Text cells are [`csv_text`]s.
pub fn runs_csv(runs: &[RunReport], out: impl Write) -> Result<(), ExportError> {
    let keys = label_keys(runs);
    let mut w = csv::Writer::from_writer(out);
    w.write_record(run_header(runs).iter().map(|h| visible(h).into_owned()))?;
    for r in runs {
        w.write_record(run_row(r, &keys).iter().map(Cell::csv))?;
    }
    w.flush()?;
    Ok(())
}

/// One live record as the cells of [`EXPORT_RECORD_COLUMNS`].
pub(crate) fn record_row(l: &LiveRecord) -> Vec<Cell> {
    let r = &l.record;
    vec![
        Cell::Text(l.robot.clone()),
        Cell::Text(l.run_id.clone()),
        Cell::Count(l.seq),
        Cell::Time(r.t),
        Cell::Real(r.x),
        Cell::Real(r.y),
        Cell::Real(r.theta),
        Cell::Real(r.v),
        Cell::Real(r.omega),
        Cell::Num(r.d),
        Cell::Num(r.c),
    ]
}

/// Writes one CSV row per live record, with a header. Text cells are [`csv_text`]s.
pub fn records_csv(records: &[LiveRecord], out: impl Write) -> Result<(), ExportError> {
    let mut w = csv::Writer::from_writer(out);
    w.write_record(EXPORT_RECORD_COLUMNS)?;
    for l in records {
        w.write_record(record_row(l).iter().map(Cell::csv))?;
    }
    w.flush()?;
    Ok(())
}

/// The people of the live records, one row per person at a record (`person` its index in
/// the record's list), map frame, in the columns of [`EXPORT_PEOPLE_COLUMNS`].
pub(crate) fn people_rows(records: &[LiveRecord]) -> impl Iterator<Item = (&LiveRecord, usize)> {
    records
        .iter()
        .flat_map(|l| (0..l.record.people.len()).map(move |k| (l, k)))
}

/// Person `k` of live record `l` as the cells of [`EXPORT_PEOPLE_COLUMNS`].
pub(crate) fn person_row(l: &LiveRecord, k: usize) -> Vec<Cell> {
    let p = &l.record.people[k];
    vec![
        Cell::Text(l.robot.clone()),
        Cell::Text(l.run_id.clone()),
        Cell::Count(l.seq),
        Cell::Time(l.record.t),
        Cell::Count(k as u64),
        Cell::Real(p.x),
        Cell::Real(p.y),
        Cell::Real(p.vx),
        Cell::Real(p.vy),
    ]
}

/// Writes one CSV row per person at a live record, with a header ([`EXPORT_PEOPLE_COLUMNS`]).
pub fn people_csv(records: &[LiveRecord], out: impl Write) -> Result<(), ExportError> {
    let mut w = csv::Writer::from_writer(out);
    w.write_record(EXPORT_PEOPLE_COLUMNS)?;
    for (l, k) in people_rows(records) {
        w.write_record(person_row(l, k).iter().map(Cell::csv))?;
    }
    w.flush()?;
    Ok(())
}

/// Writes one JSON object per line and person at a live record, keyed as
/// [`EXPORT_PEOPLE_COLUMNS`].
pub fn people_jsonl(records: &[LiveRecord], mut out: impl Write) -> Result<(), ExportError> {
    for (l, k) in people_rows(records) {
        let p = &l.record.people[k];
        let row = serde_json::json!({
            "robot": l.robot, "run_id": l.run_id, "seq": l.seq, "t": l.record.t,
            "person": k, "x": p.x, "y": p.y, "vx": p.vx, "vy": p.vy,
        });
        serde_json::to_writer(&mut out, &row)?;
        out.write_all(b"\n")?;
    }
    out.flush()?;
    Ok(())
}

/// Writes one JSON object per line and run: the columns of [`run_header`] as keys, undefined
/// values `null`, counts and seeds as JSON integers (exact up to 2^64 - 1), measured values
/// as numbers, text as it is.
pub fn runs_jsonl(runs: &[RunReport], mut out: impl Write) -> Result<(), ExportError> {
    let keys = label_keys(runs);
    let header = run_header(runs);
    for r in runs {
        let row = run_row(r, &keys);
        let object: serde_json::Map<String, serde_json::Value> = header
            .iter()
            .zip(row)
            .map(|(k, v)| (k.clone(), v.json()))
            .collect();
        serde_json::to_writer(&mut out, &object)?;
        out.write_all(b"\n")?;
    }
    out.flush()?;
    Ok(())
}

/// Writes one JSON object per line and live record.
pub fn records_jsonl(records: &[LiveRecord], mut out: impl Write) -> Result<(), ExportError> {
    for l in records {
        serde_json::to_writer(&mut out, l)?;
        out.write_all(b"\n")?;
    }
    out.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use fleet_proto::metrics::Metrics;
    use fleet_proto::report::{Pose2D, Record};

    fn runs() -> Vec<RunReport> {
        let mut a = RunReport::builder("bot1", "r-1", "dwa")
            .map("office02")
            .start(Pose2D {
                x: 1.0,
                y: 2.0,
                theta: 0.5,
            })
            .times(10.0, 22.5)
            .records(3)
            .metrics(Metrics {
                travel_time: Some(12.5),
                ..Metrics::default()
            })
            .build();
        a.task = Some("office02/1".into());
        a.seed = Some(7);
        a.labels.insert("stack".into(), "humble, \"jazzy\"".into());
        let mut b = RunReport::builder("bot2", "r-2", "rpp").build();
        b.labels.insert("controller".into(), "v2".into());
        vec![a, b]
    }

    #[test]
    fn run_rows_hold_every_column_and_quote_what_needs_it() {
        let mut out = Vec::new();
        runs_csv(&runs(), &mut out).unwrap();
        let mut reader = csv::Reader::from_reader(out.as_slice());
        let header: Vec<String> = reader.headers().unwrap().iter().map(String::from).collect();
        assert_eq!(
            header.len(),
            EXPORT_RUN_COLUMNS.len() + 6 + 14 + 2,
            "{header:?}"
        );
        assert_eq!(
            &header[header.len() - 2..],
            ["label.controller", "label.stack"]
        );
        let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 2);
        let col = |name: &str| header.iter().position(|h| h == name).unwrap();
        assert_eq!(&rows[0][col("task")], "office02/1");
        assert_eq!(&rows[0][col("seed")], "7");
        assert_eq!(&rows[0][col("start_theta")], "0.5");
        assert_eq!(&rows[0][col("travel_time")], "12.5");
        assert_eq!(
            &rows[0][col("min_obstacle_distance")],
            "",
            "undefined is empty"
        );
        assert_eq!(&rows[0][col("label.stack")], "humble, \"jazzy\"");
        assert_eq!(&rows[0][col("label.controller")], "");
        assert_eq!(&rows[1][col("label.controller")], "v2");
        assert_eq!(&rows[1][col("task")], "");
    }

    #[test]
    fn json_lines_carry_numbers_as_numbers_and_undefined_as_null() {
        let mut out = Vec::new();
        runs_jsonl(&runs(), &mut out).unwrap();
        let lines: Vec<serde_json::Value> = String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0]["travel_time"], 12.5);
        assert_eq!(lines[0]["seed"].as_u64(), Some(7));
        assert!(lines[0]["min_obstacle_distance"].is_null());
        assert_eq!(lines[0]["run_id"], "r-1");
        assert_eq!(lines[1]["label.controller"], "v2");
    }

    #[test]
    fn record_rows_have_their_runs_keys() {
        let records = vec![LiveRecord {
            robot: "bot1".into(),
            run_id: "r-1".into(),
            seq: 3,
            record: Record {
                people: Vec::new(),
                t: 1.5,
                x: 2.0,
                y: -1.0,
                theta: 0.1,
                v: 0.4,
                omega: 0.0,
                d: None,
                c: Some(0.002),
            },
        }];
        let mut out = Vec::new();
        records_csv(&records, &mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        assert_eq!(
            text,
            "robot,run_id,seq,t,x,y,theta,v,omega,d,c\nbot1,r-1,3,1.5,2,-1,0.1,0.4,0,,0.002\n"
        );
        let mut out = Vec::new();
        records_jsonl(&records, &mut out).unwrap();
        let back: LiveRecord = serde_json::from_slice(out.trim_ascii_end()).unwrap();
        assert_eq!(back, records[0]);
    }

    #[test]
    fn people_rows_are_one_per_person_at_a_record() {
        let person = |x: f64| fleet_proto::report::Person {
            x,
            y: 1.0,
            vx: -0.5,
            vy: 0.0,
        };
        let live = |seq: u64, t: f64, people| LiveRecord {
            robot: "bot1".into(),
            run_id: "r-1".into(),
            seq,
            record: Record {
                people,
                t,
                ..Record::default()
            },
        };
        let records = vec![
            live(0, 1.0, vec![person(2.0), person(3.5)]),
            live(0, 1.1, Vec::new()),
            live(1, 1.2, vec![person(2.25)]),
        ];
        let mut out = Vec::new();
        people_csv(&records, &mut out).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "robot,run_id,seq,t,person,x,y,vx,vy\n\
             bot1,r-1,0,1,0,2,1,-0.5,0\n\
             bot1,r-1,0,1,1,3.5,1,-0.5,0\n\
             bot1,r-1,1,1.2,0,2.25,1,-0.5,0\n"
        );
        let mut out = Vec::new();
        people_jsonl(&records, &mut out).unwrap();
        let rows: Vec<serde_json::Value> = out
            .split(|&b| b == b'\n')
            .filter(|l| !l.is_empty())
            .map(|l| serde_json::from_slice(l).unwrap())
            .collect();
        assert_eq!(rows.len(), 3);
        assert_eq!(rows[1]["x"], 3.5);
        assert_eq!(rows[1]["person"], 1);
        assert_eq!(rows[2]["t"], 1.2);
    }
}
