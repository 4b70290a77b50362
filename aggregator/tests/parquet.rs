//! The Parquet export on real files, read back with the `parquet` crate's reader: the CSV's
//! columns with their Parquet types, the values as given (null where undefined), dictionary
//! pages for the names, the live records joined to their runs, the Hive folder layout with
//! hostile names kept inside the folder, and `fleet-aggregator export` as a process on an
//! archive written by the archive writer.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::mpsc;
use std::time::Duration;

use fleet_aggregator::archive::{Archive, ArchiveConfig};
use fleet_aggregator::export::{run_header, EXPORT_RECORD_COLUMNS, EXPORT_RUN_COLUMNS};
use fleet_aggregator::parquet::{write_hive, write_parquet, Rows, HIVE_DEFAULT_PARTITION};
use fleet_proto::archive::LiveRecord;
use fleet_proto::metrics::{ExtraMetrics, Metrics};
use fleet_proto::report::{Outcome, Person, Pose2D, Record, RunReport, SampleBatch};
use parquet::basic::{Encoding, LogicalType, Repetition, TimeUnit, Type as Physical};
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::Field;

fn run(robot: &str, run_id: &str, planner: &str, map: Option<&str>) -> RunReport {
    let mut b = RunReport::builder(robot, run_id, planner)
        .outcome(Outcome::Reached)
        .start(Pose2D {
            x: 1.0,
            y: 2.0,
            theta: 0.5,
        })
        .goal(Pose2D {
            x: 3.0,
            y: -4.25,
            theta: 0.0,
        })
        .times(1_800_000_000.25, 1_800_000_012.75)
        .records(40)
        .task("office02/1")
        .seed(7)
        .metrics(Metrics {
            travel_time: Some(12.5),
            min_obstacle_distance: Some(0.42),
            ..Metrics::default()
        })
        .extra_metrics(ExtraMetrics {
            min_person_distance: Some(1.25),
            ..ExtraMetrics::default()
        });
    if let Some(map) = map {
        b = b.map(map);
    }
    b.build()
}

fn live(robot: &str, run_id: &str, seq: u64, t: f64, d: Option<f64>) -> LiveRecord {
    LiveRecord {
        robot: robot.into(),
        run_id: run_id.into(),
        seq,
        record: Record {
            people: vec![Person {
                x: 4.0,
                y: 5.0,
                vx: 0.5,
                vy: -0.5,
            }],
            t,
            x: 1.5,
            y: -2.0,
            theta: 0.25,
            v: 0.5,
            omega: -0.125,
            d,
            c: Some(0.01),
        },
    }
}

fn reader(path: &Path) -> SerializedFileReader<std::fs::File> {
    SerializedFileReader::new(std::fs::File::open(path).unwrap()).unwrap()
}

/// Each row of the file, as its fields by column name.
fn rows(path: &Path) -> Vec<BTreeMap<String, Field>> {
    reader(path)
        .get_row_iter(None)
        .unwrap()
        .map(|row| {
            row.unwrap()
                .get_column_iter()
                .map(|(name, field)| (name.clone(), field.clone()))
                .collect()
        })
        .collect()
}

/// The column names of the file, in order.
fn columns(path: &Path) -> Vec<String> {
    let r = reader(path);
    let schema = r.metadata().file_metadata().schema_descr_ptr();
    schema
        .columns()
        .iter()
        .map(|c| c.name().to_owned())
        .collect()
}

/// The physical type, logical type and repetition of column `name`.
fn column_type(path: &Path, name: &str) -> (Physical, Option<LogicalType>, Repetition) {
    let r = reader(path);
    let schema = r.metadata().file_metadata().schema_descr_ptr();
    let c = schema
        .columns()
        .iter()
        .find(|c| c.name() == name)
        .unwrap_or_else(|| panic!("no column {name}"))
        .clone();
    (
        c.physical_type(),
        c.logical_type_ref().cloned(),
        c.self_type().get_basic_info().repetition(),
    )
}

fn timestamp() -> Option<LogicalType> {
    Some(LogicalType::timestamp(true, TimeUnit::MICROS))
}

fn unsigned() -> Option<LogicalType> {
    Some(LogicalType::integer(64, false))
}

fn write_file(rows: Rows, path: &Path) {
    let out = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    write_parquet(&rows, out).unwrap();
}

#[test]
fn runs_have_the_csv_columns_typed_and_their_values() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("runs.parquet");
    let a = run("bot1", "r-1", "dwa", Some("office02"));
    let mut b = run("bot2", "r-2", "rpp", None);
    b.outcome = Outcome::Collided;
    b.seed = Some(u64::MAX - 1);
    b.task = None;
    b.start = None;
    b.metrics.travel_time = None;
    b.labels.insert("stack".into(), "jazzy".into());
    let runs = [a, b];
    write_file(Rows::Runs(&runs), &path);

    // The same columns as the CSV, in its order.
    let header = run_header(&runs);
    assert_eq!(columns(&path), header);
    assert_eq!(header[..EXPORT_RUN_COLUMNS.len()], EXPORT_RUN_COLUMNS);
    assert_eq!(header.last().map(String::as_str), Some("label.stack"));

    const OPTIONAL: Repetition = Repetition::OPTIONAL;
    const REQUIRED: Repetition = Repetition::REQUIRED;
    let string = Some(LogicalType::String);
    for (name, want) in [
        ("robot", (Physical::BYTE_ARRAY, string.clone(), OPTIONAL)),
        ("planner", (Physical::BYTE_ARRAY, string.clone(), OPTIONAL)),
        ("outcome", (Physical::BYTE_ARRAY, string.clone(), OPTIONAL)),
        (
            "label.stack",
            (Physical::BYTE_ARRAY, string.clone(), OPTIONAL),
        ),
        ("seed", (Physical::INT64, unsigned(), OPTIONAL)),
        ("records", (Physical::INT64, unsigned(), REQUIRED)),
        ("started_at", (Physical::INT64, timestamp(), OPTIONAL)),
        ("ended_at", (Physical::INT64, timestamp(), OPTIONAL)),
        ("d_safe", (Physical::DOUBLE, None, REQUIRED)),
        ("start_x", (Physical::DOUBLE, None, OPTIONAL)),
        ("travel_time", (Physical::DOUBLE, None, OPTIONAL)),
        ("min_obstacle_distance", (Physical::DOUBLE, None, OPTIONAL)),
        ("min_person_distance", (Physical::DOUBLE, None, OPTIONAL)),
        ("person_collisions", (Physical::DOUBLE, None, OPTIONAL)),
    ] {
        assert_eq!(column_type(&path, name), want, "{name}");
    }

    let rows = rows(&path);
    assert_eq!(rows.len(), 2);
    let (a, b) = (&rows[0], &rows[1]);
    assert_eq!(a["robot"], Field::Str("bot1".into()));
    assert_eq!(a["planner"], Field::Str("dwa".into()));
    assert_eq!(a["map"], Field::Str("office02".into()));
    assert_eq!(b["map"], Field::Null, "no map: null");
    assert_eq!(a["outcome"], Field::Str("reached".into()));
    assert_eq!(b["outcome"], Field::Str("collided".into()));
    assert_eq!(a["task"], Field::Str("office02/1".into()));
    assert_eq!(b["task"], Field::Null);
    assert_eq!(a["seed"], Field::ULong(7));
    assert_eq!(
        b["seed"],
        Field::ULong(u64::MAX - 1),
        "beyond i64: unsigned"
    );
    assert_eq!(a["records"], Field::ULong(40));
    assert_eq!(
        a["started_at"],
        Field::TimestampMicros(1_800_000_000_250_000)
    );
    assert_eq!(a["ended_at"], Field::TimestampMicros(1_800_000_012_750_000));
    assert_eq!(a["d_safe"], Field::Double(0.5));
    assert_eq!(a["start_theta"], Field::Double(0.5));
    assert_eq!(b["start_theta"], Field::Null, "no start: null");
    assert_eq!(a["goal_y"], Field::Double(-4.25));
    assert_eq!(a["travel_time"], Field::Double(12.5));
    assert_eq!(b["travel_time"], Field::Null);
    assert_eq!(a["min_obstacle_distance"], Field::Double(0.42));
    assert_eq!(a["time_in_danger"], Field::Null, "undefined: null");
    assert_eq!(a["min_person_distance"], Field::Double(1.25));
    assert_eq!(a["path_length"], Field::Null);
    assert_eq!(a["label.stack"], Field::Null);
    assert_eq!(b["label.stack"], Field::Str("jazzy".into()));
}

#[test]
fn names_are_dictionary_encoded() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("runs.parquet");
    let runs: Vec<RunReport> = (0..200)
        .map(|i| {
            let planner = ["dwa", "rpp", "teb"][i % 3];
            run(
                &format!("bot{}", i % 4),
                &format!("r-{i}"),
                planner,
                Some("office02"),
            )
        })
        .collect();
    write_file(Rows::Runs(&runs), &path);
    let r = reader(&path);
    let group = r.metadata().row_group(0);
    for name in ["planner", "map", "robot", "outcome"] {
        let c = group
            .columns()
            .iter()
            .find(|c| c.column_descr().name() == name)
            .unwrap();
        let encodings: Vec<Encoding> = c.encodings().collect();
        assert!(
            encodings
                .iter()
                .any(|e| matches!(e, Encoding::RLE_DICTIONARY | Encoding::PLAIN_DICTIONARY)),
            "{name}: {encodings:?}"
        );
        assert!(c.dictionary_page_offset().is_some(), "{name}");
    }
    let planners: Vec<Field> = rows(&path)
        .into_iter()
        .map(|r| r["planner"].clone())
        .collect();
    assert_eq!(planners[4], Field::Str("rpp".into()));
    assert_eq!(planners.len(), 200);
}

#[test]
fn live_records_and_people_carry_their_runs_planner_and_map() {
    let dir = tempfile::tempdir().unwrap();
    let runs = [run("bot1", "r-1", "dwa", Some("office02"))];
    let records = [
        live("bot1", "r-1", 3, 1_800_000_000.5, None),
        live("bot1", "r-1", 4, 1_800_000_000.625, Some(0.75)),
        // Its run's report is not there.
        live("bot9", "r-9", 0, 12.0, Some(1.0)),
    ];
    let path = dir.path().join("records.parquet");
    write_file(
        Rows::Records {
            records: &records,
            runs: &runs,
        },
        &path,
    );
    let mut want: Vec<&str> = EXPORT_RECORD_COLUMNS.to_vec();
    want.extend(["planner", "map"]);
    assert_eq!(columns(&path), want);
    assert_eq!(
        column_type(&path, "t"),
        (Physical::INT64, timestamp(), Repetition::OPTIONAL)
    );
    assert_eq!(
        column_type(&path, "seq"),
        (Physical::INT64, unsigned(), Repetition::REQUIRED)
    );
    assert_eq!(
        column_type(&path, "x"),
        (Physical::DOUBLE, None, Repetition::REQUIRED)
    );
    assert_eq!(
        column_type(&path, "d"),
        (Physical::DOUBLE, None, Repetition::OPTIONAL)
    );
    let recs = rows(&path);
    assert_eq!(recs.len(), 3);
    assert_eq!(recs[0]["seq"], Field::ULong(3));
    assert_eq!(recs[0]["t"], Field::TimestampMicros(1_800_000_000_500_000));
    assert_eq!(recs[1]["t"], Field::TimestampMicros(1_800_000_000_625_000));
    assert_eq!(
        recs[2]["t"],
        Field::TimestampMicros(12_000_000),
        "a simulator's clock"
    );
    assert_eq!(recs[0]["omega"], Field::Double(-0.125));
    assert_eq!(recs[0]["d"], Field::Null);
    assert_eq!(recs[1]["d"], Field::Double(0.75));
    assert_eq!(recs[0]["c"], Field::Double(0.01));
    assert_eq!(recs[0]["planner"], Field::Str("dwa".into()));
    assert_eq!(recs[1]["map"], Field::Str("office02".into()));
    assert_eq!(recs[2]["planner"], Field::Null, "no report: null");
    assert_eq!(recs[2]["map"], Field::Null);

    let path = dir.path().join("people.parquet");
    write_file(
        Rows::People {
            records: &records,
            runs: &runs,
        },
        &path,
    );
    let people = rows(&path);
    assert_eq!(people.len(), 3, "one person at each record");
    assert_eq!(people[1]["person"], Field::ULong(0));
    assert_eq!(people[1]["vy"], Field::Double(-0.5));
    assert_eq!(people[1]["planner"], Field::Str("dwa".into()));
    assert_eq!(
        people[1]["t"],
        Field::TimestampMicros(1_800_000_000_625_000)
    );
}

/// Every file under `dir`, relative to it, sorted.
fn files_under(dir: &Path) -> Vec<String> {
    fn walk(dir: &Path, root: &Path, out: &mut Vec<String>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(&path, root, out);
            } else {
                let rel = path.strip_prefix(root).unwrap();
                out.push(rel.to_string_lossy().into_owned());
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

#[test]
fn hive_folders_hold_one_file_per_partition_without_its_columns() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("runs");
    let runs = [
        run("bot1", "r-1", "dwa", Some("office02")),
        run("bot2", "r-2", "dwa", Some("office02")),
        run("bot1", "r-3", "dwa", Some("warehouse")),
        run("bot3", "r-4", "rpp", None),
    ];
    let by = ["planner".to_owned(), "map".to_owned()];
    let files = write_hive(&Rows::Runs(&runs), &out, &by).unwrap();
    let want = [
        "planner=dwa/map=office02/part-0.parquet".to_owned(),
        "planner=dwa/map=warehouse/part-0.parquet".to_owned(),
        format!("planner=rpp/map={HIVE_DEFAULT_PARTITION}/part-0.parquet"),
    ];
    assert_eq!(files_under(&out), want);
    assert_eq!(
        files,
        want.iter().map(|f| out.join(f)).collect::<Vec<PathBuf>>()
    );
    let cols = columns(&files[0]);
    assert!(
        !cols.iter().any(|c| c == "planner" || c == "map"),
        "{cols:?}"
    );
    assert_eq!(cols.len(), run_header(&runs).len() - 2);
    let first = rows(&files[0]);
    assert_eq!(first.len(), 2);
    assert_eq!(first[0]["run_id"], Field::Str("r-1".into()));
    assert_eq!(first[1]["run_id"], Field::Str("r-2".into()));
    assert_eq!(rows(&files[2])[0]["robot"], Field::Str("bot3".into()));

    // The records, by robot.
    let records = [
        live("bot1", "r-1", 0, 1.0, None),
        live("bot2", "r-2", 0, 2.0, None),
    ];
    let out = dir.path().join("records");
    let rows_of = Rows::Records {
        records: &records,
        runs: &runs,
    };
    write_hive(&rows_of, &out, &["robot".to_owned()]).unwrap();
    assert_eq!(
        files_under(&out),
        ["robot=bot1/part-0.parquet", "robot=bot2/part-0.parquet"]
    );
    let part = rows(&out.join("robot=bot2/part-0.parquet"));
    assert_eq!(part.len(), 1);
    assert!(!part[0].contains_key("robot"));
    assert_eq!(part[0]["planner"], Field::Str("dwa".into()));
    // A field the rows do not have: refused, the valid ones said.
    let err = write_hive(&rows_of, &dir.path().join("x"), &["task".to_owned()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("planner, map, robot"), "{err}");
    assert!(!dir.path().join("x").exists(), "nothing written");
}

#[test]
fn hostile_names_stay_inside_the_folder() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("nested").join("runs");
    let names = ["../../etc", "a/b", "x=y", "", "..", "50%", "c:\\d", "t\n1"];
    let runs: Vec<RunReport> = names
        .iter()
        .enumerate()
        .map(|(i, p)| run("bot1", &format!("r-{i}"), p, Some("office02")))
        .collect();
    let files = write_hive(&Rows::Runs(&runs), &out, &["planner".to_owned()]).unwrap();
    assert_eq!(files.len(), names.len());
    let root = out.canonicalize().unwrap();
    for f in &files {
        let f = f.canonicalize().unwrap();
        assert!(f.starts_with(&root), "{f:?} outside {root:?}");
        assert_eq!(
            f.parent().unwrap().parent().unwrap(),
            root,
            "one level: {f:?}"
        );
    }
    let mut want: Vec<String> = [
        "..%2F..%2Fetc",
        "a%2Fb",
        "x%3Dy",
        HIVE_DEFAULT_PARTITION,
        // `planner=..` is one name, not the parent folder.
        "..",
        "50%25",
        "c%3A%5Cd",
        "t%0A1",
    ]
    .iter()
    .map(|v| format!("planner={v}/part-0.parquet"))
    .collect();
    want.sort();
    assert_eq!(files_under(&out), want);
    // Nothing beside the folder.
    assert_eq!(files_under(dir.path()).len(), names.len());
    // Each file holds the run of its name.
    for (i, name) in names.iter().enumerate() {
        let hits = files
            .iter()
            .filter(|f| rows(f)[0]["run_id"] == Field::Str(format!("r-{i}")))
            .count();
        assert_eq!(hits, 1, "{name:?}");
    }
}

#[test]
fn a_folder_that_is_not_empty_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let runs = [run("bot1", "r-1", "dwa", None)];
    std::fs::write(dir.path().join("keep.txt"), "mine").unwrap();
    let err = write_hive(&Rows::Runs(&runs), dir.path(), &["planner".to_owned()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("not an empty folder"), "{err}");
    assert_eq!(files_under(dir.path()), ["keep.txt"]);
    // Nor is a file.
    let err = write_hive(
        &Rows::Runs(&runs),
        &dir.path().join("keep.txt"),
        &["planner".to_owned()],
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("not an empty folder"), "{err}");
    assert_eq!(
        std::fs::read_to_string(dir.path().join("keep.txt")).unwrap(),
        "mine"
    );
    // An empty folder that exists is fine.
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    write_hive(&Rows::Runs(&runs), &empty, &["planner".to_owned()]).unwrap();
    assert_eq!(files_under(&empty), ["planner=dwa/part-0.parquet"]);
}

#[test]
fn an_export_of_nothing_is_a_valid_file_with_every_column() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("runs.parquet");
    write_file(Rows::Runs(&[]), &path);
    assert_eq!(columns(&path), run_header(&[]));
    assert_eq!(
        column_type(&path, "started_at"),
        (Physical::INT64, timestamp(), Repetition::OPTIONAL)
    );
    assert!(rows(&path).is_empty());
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
                t: 1_800_000_000.0 + seq as f64 * 10.0 + k as f64 * 0.5,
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
    assert_eq!(rx.recv_timeout(Duration::from_secs(10)), Ok(Ok(())));
}

fn aggregator(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_fleet-aggregator"))
        .args(args)
        .output()
        .unwrap()
}

/// `fleet-aggregator export` as a process on an archive the archive writer wrote: Parquet
/// files for `.parquet` names, Hive folders with --partition-by, and the refusals.
#[test]
fn export_writes_parquet_files_and_folders_from_an_archive() {
    let dir = tempfile::tempdir().unwrap();
    let archive = Archive::start(ArchiveConfig::new(dir.path(), "pq")).unwrap();
    for (k, (robot, planner)) in [("alpha", "dwa"), ("beta", "rpp")].into_iter().enumerate() {
        assert!(archive.samples(&batch(robot, "run1", 0, 6)));
        let mut r = run(robot, "run1", planner, Some("office02"));
        r.outcome = [Outcome::Reached, Outcome::Timeout][k];
        r.labels.insert("stack".into(), format!("v{k}"));
        report_durably(&archive, r);
    }
    let files = archive.finish(None).unwrap();
    let (runs, records) = (dir.path().join("x.parquet"), dir.path().join("y.parquet"));
    let os = std::ffi::OsStr::new;
    let out = aggregator(&[
        os("export"),
        files[0].as_os_str(),
        os("--runs"),
        runs.as_os_str(),
        os("--records"),
        records.as_os_str(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(&std::fs::read(&runs).unwrap()[..4], b"PAR1");
    let rows_read = rows(&runs);
    assert_eq!(rows_read.len(), 2);
    assert_eq!(rows_read[0]["robot"], Field::Str("alpha".into()));
    assert_eq!(rows_read[1]["outcome"], Field::Str("timeout".into()));
    assert_eq!(rows_read[1]["label.stack"], Field::Str("v1".into()));
    assert_eq!(rows_read[0]["seed"], Field::ULong(7));
    assert_eq!(
        rows_read[0]["started_at"],
        Field::TimestampMicros(1_800_000_000_250_000)
    );
    assert_eq!(rows_read[0]["time_in_danger"], Field::Null);
    let recs = rows(&records);
    assert_eq!(recs.len(), 12);
    let beta: Vec<_> = recs
        .iter()
        .filter(|r| r["robot"] == Field::Str("beta".into()))
        .collect();
    assert_eq!(beta.len(), 6);
    assert_eq!(beta[0]["planner"], Field::Str("rpp".into()));
    assert_eq!(beta[1]["t"], Field::TimestampMicros(1_800_000_000_500_000));
    assert_eq!(beta[0]["d"], Field::Null);
    assert_eq!(beta[1]["d"], Field::Double(1.0));

    // Partitioned: folders.
    let (runs_dir, records_dir) = (dir.path().join("runs"), dir.path().join("records"));
    let out = aggregator(&[
        os("export"),
        files[0].as_os_str(),
        os("--runs"),
        runs_dir.as_os_str(),
        os("--records"),
        records_dir.as_os_str(),
        os("--partition-by"),
        os("planner,map"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        files_under(&runs_dir),
        [
            "planner=dwa/map=office02/part-0.parquet",
            "planner=rpp/map=office02/part-0.parquet"
        ]
    );
    assert_eq!(files_under(&records_dir), files_under(&runs_dir));
    let part = rows(&records_dir.join("planner=rpp/map=office02/part-0.parquet"));
    assert_eq!(part.len(), 6);
    assert_eq!(part[0]["robot"], Field::Str("beta".into()));

    // The same folder again: refused, not overwritten.
    let out = aggregator(&[
        os("export"),
        files[0].as_os_str(),
        os("--runs"),
        runs_dir.as_os_str(),
        os("--partition-by"),
        os("planner"),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("not an empty folder"), "{err}");

    // CSV with --partition-by, and a field there is not: refused before anything is read.
    let (csv, new) = (dir.path().join("runs.csv"), dir.path().join("new"));
    for (output, by, says) in [
        (&csv, "planner", "name a folder"),
        (&new, "planet", "planner, map, robot, task, outcome"),
    ] {
        let out = aggregator(&[
            os("export"),
            files[0].as_os_str(),
            os("--runs"),
            output.as_os_str(),
            os("--partition-by"),
            os(by),
        ]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{err}");
    }
    assert!(!csv.exists());
    assert!(!dir.path().join("new").exists());
}
