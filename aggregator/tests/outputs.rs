//! What one bad report, name or byte does to the offline programs, on real archive files
//! written by the archive writer and the real `fleet-aggregator` run as a process: values the
//! plots cannot draw, a run that cannot be re-evaluated, control characters in names, text
//! that a spreadsheet would run as a formula, seeds beyond 2^53, and flipped bits in
//! compressed chunks.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use fleet_aggregator::archive::{read_archive, Archive, ArchiveConfig};
use fleet_proto::metrics::Metrics;
use fleet_proto::report::{Outcome, Pose2D, Record, RunReport, SampleBatch};

fn report(robot: &str, run: &str, planner: &str, ended_at: f64) -> RunReport {
    RunReport::builder(robot, run, planner)
        .map("office02")
        .outcome(Outcome::Reached)
        .start(Pose2D {
            x: -1.5,
            y: 2.0,
            theta: 0.0,
        })
        .goal(Pose2D {
            x: 3.0,
            y: -4.25,
            theta: 0.5,
        })
        .reason("within 0.3 m of the goal")
        .times(ended_at - 10.0, ended_at)
        .records(11)
        .metrics(Metrics {
            travel_time: Some(10.0),
            min_obstacle_distance: Some(0.4),
            time_in_danger: Some(99.0),
            path_smoothness: Some(1.0),
            ..Metrics::default()
        })
        .build()
}

/// Eleven records at t = 0..10 s; d is 0.2 m at t = 2..5 s and 1 m elsewhere.
fn records(robot: &str, run: &str) -> SampleBatch {
    SampleBatch {
        robot: robot.into(),
        run_id: run.into(),
        map: None,
        seq: 0,
        records: (0..=10)
            .map(|k| Record {
                people: Vec::new(),
                t: k as f64,
                x: k as f64 * 0.5,
                y: 0.0,
                theta: 0.0,
                v: 0.5,
                omega: 0.0,
                d: Some(if (2..=5).contains(&k) { 0.2 } else { 1.0 }),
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

/// An archive folder holding `runs` (with their live records when `with_records`), written by
/// the archive writer; returns its files.
fn archive_of(dir: &Path, runs: Vec<RunReport>, with_records: bool) -> Vec<PathBuf> {
    let mut config = ArchiveConfig::new(dir, "session-1");
    config.flush_interval = Duration::from_millis(10);
    let archive = Archive::start(config).unwrap();
    for r in runs {
        if with_records {
            assert!(archive.samples(&records(&r.robot, &r.run_id)));
        }
        report_durably(&archive, r);
    }
    archive.finish(None).unwrap()
}

/// `fleet-aggregator` with `args`, killed if it has not ended within `deadline`.
fn aggregator(args: &[&std::ffi::OsStr], deadline: Duration) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_fleet-aggregator"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("fleet-aggregator starts");
    // Drain both pipes on threads so that a full pipe never stalls the child.
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let out = std::thread::spawn(move || {
        let mut b = Vec::new();
        let _ = out.read_to_end(&mut b);
        b
    });
    let err = std::thread::spawn(move || {
        let mut b = Vec::new();
        let _ = err.read_to_end(&mut b);
        b
    });
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("fleet-aggregator {args:?} did not finish within {deadline:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    Output {
        status,
        stdout: out.join().unwrap(),
        stderr: err.join().unwrap(),
    }
}

fn os(s: &str) -> &std::ffi::OsStr {
    s.as_ref()
}

const DEADLINE: Duration = Duration::from_secs(120);

/// Finding 4: a value finite in f64 but infinite in the f32 of the box plots (1e39), and one
/// beyond any sane range (1e200): the HTML report finishes, the plot leaves them out and the
/// page says how many.
#[test]
fn the_html_report_finishes_and_counts_values_the_plots_cannot_draw() {
    let dir = tempfile::tempdir().unwrap();
    let smoothness = [1.0, 2.0, 1e39, 1e200, 3.0];
    let runs: Vec<RunReport> = smoothness
        .iter()
        .enumerate()
        .map(|(k, &s)| {
            let mut r = report("bot1", &format!("r{k}"), "dwa", 1000.0 + k as f64);
            r.metrics.path_smoothness = Some(s);
            r
        })
        .collect();
    // Left out: what is not finite as an f32, or beyond 1e12 in magnitude.
    let left_out = smoothness
        .iter()
        .filter(|v| !(**v as f32).is_finite() || v.abs() > 1e12)
        .count();
    archive_of(dir.path(), runs, false);
    let html = dir.path().join("report.html");
    let out = aggregator(
        &[
            os("report"),
            dir.path().as_os_str(),
            os("--html"),
            html.as_os_str(),
        ],
        DEADLINE,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let page = std::fs::read_to_string(&html).unwrap();
    let figure = page
        .split("<figure>")
        .skip(1)
        .find(|f| f.contains("path_smoothness"))
        .expect("a box plot of path_smoothness");
    assert!(
        figure.contains(&format!("{left_out} values left out")),
        "{figure}"
    );
    // The other metrics' plots are there, with nothing left out.
    let travel = page
        .split("<figure>")
        .skip(1)
        .find(|f| f.contains("travel_time"))
        .expect("a box plot of travel_time");
    assert!(!travel.contains("left out"), "{travel}");
}

/// Finding 5: one report with `robot_radius: 0` cannot be re-evaluated: it is skipped and
/// counted, the others' statistics are printed.
#[test]
fn a_run_that_cannot_be_re_evaluated_is_skipped_and_the_others_reported() {
    let dir = tempfile::tempdir().unwrap();
    let mut runs = vec![
        report("bot1", "good-1", "dwa", 1000.0),
        report("bot1", "bad-radius", "dwa", 1001.0),
        report("bot2", "good-2", "dwa", 1002.0),
    ];
    runs[1].robot_radius = Some(0.0);
    archive_of(dir.path(), runs, true);
    let json = aggregator(
        &[
            os("report"),
            dir.path().as_os_str(),
            os("--d-safe"),
            os("0.3"),
            os("--format"),
            os("json"),
        ],
        DEADLINE,
    );
    let stderr = String::from_utf8_lossy(&json.stderr);
    let stats: serde_json::Value = serde_json::from_slice(&json.stdout)
        .unwrap_or_else(|e| panic!("statistics on stdout ({e}); stderr: {stderr}"));
    assert_eq!(stats["runs"], 2, "the two good runs");
    // d <= 0.3 from t = 2 s to 5 s of 0..10 s: 30 % of the time, in both good runs.
    let danger = &stats["planners"][0]["metrics"]["time_in_danger"];
    assert_eq!(danger["n"], 2);
    assert!(
        (danger["mean"].as_f64().unwrap() - 30.0).abs() < 1e-9,
        "{danger}"
    );
    assert!(stderr.contains("bad-radius"), "{stderr}");
    assert!(stderr.contains("robot radius"), "{stderr}");
    assert!(stderr.contains("1 run skipped"), "{stderr}");
    // The table says it too.
    let table = aggregator(
        &[
            os("report"),
            dir.path().as_os_str(),
            os("--d-safe"),
            os("0.3"),
        ],
        DEADLINE,
    );
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(text.contains("2 runs"), "{text}");
    assert!(text.contains("1 run skipped"), "{text}");
    assert!(text.contains("bad-radius"), "{text}");
}

/// The social metrics are recomputed from the archived records' people, with each run's own
/// person radius, when `report --d-safe` re-evaluates a session.
#[test]
fn re_evaluation_recomputes_the_social_metrics_from_the_archived_people() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = ArchiveConfig::new(dir.path(), "session-1");
    config.flush_interval = Duration::from_millis(10);
    let archive = Archive::start(config).unwrap();
    // Two runs; a person stands at (2.5, 1) beside the path x = 0.5 k (k = 0..10, t = k).
    for (run, person_radius) in [("near", 0.5), ("blind", 0.3)] {
        let mut batch = records("bot1", run);
        if run == "near" {
            for r in &mut batch.records {
                r.people.push(fleet_proto::report::Person {
                    x: 2.5,
                    y: 1.0,
                    ..Default::default()
                });
            }
        }
        assert!(archive.samples(&batch));
        let mut r = report("bot1", run, "dwa", 1000.0);
        r.robot_radius = Some(0.25);
        r.person_radius = Some(person_radius);
        report_durably(&archive, r);
    }
    archive.finish(None).unwrap();
    let out = aggregator(
        &[
            os("report"),
            dir.path().as_os_str(),
            os("--d-safe"),
            os("0.3"),
            os("--group-by"),
            os("planner"),
            os("--format"),
            os("json"),
        ],
        DEADLINE,
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stats: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("statistics on stdout ({e}); stderr: {stderr}"));
    let metrics = &stats["groups"][0]["extra_metrics"];
    // Only the run that saw the person has social metrics.
    let distance = &metrics["min_person_distance"];
    assert_eq!(distance["n"], 1, "{metrics}");
    // Nearest at x = 2.5: c = 1, e = 1 - 0.25 - 0.5 (the run's own person radius).
    assert!(
        (distance["mean"].as_f64().unwrap() - 0.25).abs() < 1e-9,
        "{distance}"
    );
    // c < 1.2 at x = 2, 2.5, 3 (c = 1.118, 1, 1.118): t = 4..6, 2 s of 10.
    let zone = &metrics["personal_zone_time"];
    assert!(
        (zone["mean"].as_f64().unwrap() - 20.0).abs() < 1e-9,
        "{zone}"
    );
    assert_eq!(metrics["personal_space_intrusions"]["mean"], 1.0);
    assert_eq!(metrics["person_collisions"]["mean"], 0.0);
    // The table of the social metrics alone.
    let out = aggregator(
        &[
            os("report"),
            dir.path().as_os_str(),
            os("--group-by"),
            os("planner"),
            os("--metrics"),
            os("social"),
        ],
        DEADLINE,
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    for m in fleet_proto::metrics::ExtraMetric::SOCIAL {
        assert!(text.contains(m.name()), "{}: {text}", m.name());
    }
    assert!(!text.contains("travel_time"), "{text}");
    // A metric no one knows is refused, naming the known ones.
    let out = aggregator(
        &[
            os("report"),
            dir.path().as_os_str(),
            os("--group-by"),
            os("planner"),
            os("--metrics"),
            os("social,speed"),
        ],
        DEADLINE,
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("speed") && err.contains("min_person_distance"),
        "{err}"
    );
}

/// Bytes a terminal acts on: C0 controls but the line feed, DEL, and C1 controls.
fn control_chars(text: &str) -> Vec<char> {
    text.chars()
        .filter(|&c| c.is_control() && c != '\n')
        .collect()
}

/// Finding 6: planner, map and label names with ESC/OSC sequences never reach the terminal or
/// a file raw.
#[test]
fn control_characters_in_names_are_escaped_in_every_output() {
    let dir = tempfile::tempdir().unwrap();
    let planner = "dwa\u{1b}]0;owned\u{7}";
    let map = "office\u{1b}[31m\u{9b}2J";
    let mut r = report("bot1", "r1", planner, 1000.0);
    r.map = Some(map.into());
    r.labels.insert("stack".into(), "humble\u{1b}[2J".into());
    r.task = Some("t\r1".into());
    archive_of(dir.path(), vec![r], false);
    for format in ["table", "markdown", "csv"] {
        let out = aggregator(
            &[
                os("report"),
                dir.path().as_os_str(),
                os("--format"),
                os(format),
            ],
            DEADLINE,
        );
        assert!(out.status.success(), "{format}");
        let text = String::from_utf8(out.stdout).unwrap();
        assert_eq!(control_chars(&text), [], "{format}: {text:?}");
        assert!(
            text.contains("dwa\\u{1b}]0;owned\\u{7}"),
            "{format}: {text}"
        );
    }
    // The export's CSV.
    let runs = dir.path().join("runs.csv");
    let out = aggregator(
        &[
            os("export"),
            dir.path().as_os_str(),
            os("--runs"),
            runs.as_os_str(),
        ],
        DEADLINE,
    );
    assert!(out.status.success());
    let text = std::fs::read_to_string(&runs).unwrap();
    assert_eq!(control_chars(&text), [], "{text:?}");
    let mut reader = csv::Reader::from_path(&runs).unwrap();
    let header: Vec<String> = reader.headers().unwrap().iter().map(String::from).collect();
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let row = reader.records().next().unwrap().unwrap();
    assert_eq!(&row[col("planner")], "dwa\\u{1b}]0;owned\\u{7}");
    assert_eq!(&row[col("map")], "office\\u{1b}[31m\\u{9b}2J");
    assert_eq!(&row[col("label.stack")], "humble\\u{1b}[2J");
    assert_eq!(&row[col("task")], "t\\u{d}1");
}

/// Finding 7: text cells that a spreadsheet would run as a formula get a leading `'`; numbers
/// (negative ones too) stay numbers.
#[test]
fn export_csv_text_cells_never_start_a_formula() {
    let dir = tempfile::tempdir().unwrap();
    let texts = [
        ("map", "=HYPERLINK(\"http://x\",\"y\")"),
        ("task", "+1+2"),
        ("reason", "-2+3"),
        ("planner", "@SUM(A1)"),
        ("label.stack", "\tcmd"),
    ];
    let mut r = report("bot1", "r1", texts[3].1, 1000.0);
    r.map = Some(texts[0].1.into());
    r.task = Some(texts[1].1.into());
    r.reason = texts[2].1.into();
    r.labels.insert("stack".into(), texts[4].1.into());
    let mut plain = report("bot2", "r2", "dwa", 1001.0);
    plain.map = Some("office02".into());
    archive_of(dir.path(), vec![r, plain], false);
    let runs = dir.path().join("runs.csv");
    let out = aggregator(
        &[
            os("export"),
            dir.path().as_os_str(),
            os("--runs"),
            runs.as_os_str(),
        ],
        DEADLINE,
    );
    assert!(out.status.success());
    let mut reader = csv::Reader::from_path(&runs).unwrap();
    let header: Vec<String> = reader.headers().unwrap().iter().map(String::from).collect();
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    for (column, text) in texts {
        let cell = &rows[0][col(column)];
        assert!(cell.starts_with('\''), "{column}: {cell:?}");
        assert!(
            !cell[1..].is_empty() && !"=+-@\t\r".contains(&cell[..1]),
            "{column}: {cell:?}"
        );
        if !text.starts_with('\t') {
            assert_eq!(cell, format!("'{text}"), "{column}");
        }
    }
    // Negative numbers stay numbers; plain text stays as it is.
    assert_eq!(&rows[0][col("start_x")], "-1.5");
    assert_eq!(&rows[0][col("goal_y")], "-4.25");
    assert_eq!(&rows[1][col("map")], "office02");
    assert_eq!(&rows[1][col("planner")], "dwa");
}

/// Finding 8: seeds beyond 2^53 come out of the JSON Lines export as the integers they are.
#[test]
fn json_lines_keep_integers_exact() {
    let dir = tempfile::tempdir().unwrap();
    let seeds = [(1u64 << 53) + 1, u64::MAX, 1u64 << 53, 7];
    let runs: Vec<RunReport> = seeds
        .iter()
        .enumerate()
        .map(|(k, &s)| {
            let mut r = report("bot1", &format!("r{k}"), "dwa", 1000.0 + k as f64);
            r.seed = Some(s);
            r
        })
        .collect();
    archive_of(dir.path(), runs, false);
    let jsonl = dir.path().join("runs.jsonl");
    let out = aggregator(
        &[
            os("export"),
            dir.path().as_os_str(),
            os("--runs"),
            jsonl.as_os_str(),
        ],
        DEADLINE,
    );
    assert!(out.status.success());
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&jsonl)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let got: Vec<Option<u64>> = lines.iter().map(|l| l["seed"].as_u64()).collect();
    let want: Vec<Option<u64>> = seeds.iter().map(|&s| Some(s)).collect();
    assert_eq!(got, want);
    for l in &lines {
        assert_eq!(l["records"].as_u64(), Some(11), "{l}");
        assert_eq!(l["rejected_records"].as_u64(), Some(0), "{l}");
        // Measured values stay floating-point numbers.
        assert_eq!(l["travel_time"].as_f64(), Some(10.0), "{l}");
    }
}

/// The chunk records of an MCAP file: where each starts, and the range of its compressed data.
fn chunks(bytes: &[u8]) -> Vec<(usize, std::ops::Range<usize>)> {
    let u64_at = |p: usize| u64::from_le_bytes(bytes[p..p + 8].try_into().unwrap()) as usize;
    let u32_at = |p: usize| u32::from_le_bytes(bytes[p..p + 4].try_into().unwrap()) as usize;
    let mut out = Vec::new();
    let mut pos = 8; // the magic
    while pos + 9 <= bytes.len() {
        let (opcode, len) = (bytes[pos], u64_at(pos + 1));
        if opcode == 0x06 {
            // start and end times, uncompressed size, CRC, then the compression's name.
            let name = pos + 9 + 8 + 8 + 8 + 4;
            let size_at = name + 4 + u32_at(name);
            let data = size_at + 8;
            out.push((pos, data..data + u64_at(size_at)));
        }
        if opcode == 0x0f {
            break; // data end
        }
        pos += 9 + len;
    }
    out
}

/// Finding 9: of single-bit flips inside compressed chunk data, none reads as a clean archive
/// with runs missing. The library's read says each damaged chunk with its offset and reads
/// the rest; `fleet-aggregator export` names the file and the offset on stderr and exits
/// non-zero.
#[test]
fn flipped_bits_in_chunks_are_never_a_clean_read_with_runs_missing() {
    let dir = tempfile::tempdir().unwrap();
    let n = 30;
    let runs: Vec<RunReport> = (0..n)
        .map(|k| report("bot1", &format!("run-{k:02}"), "dwa", 1000.0 + k as f64))
        .collect();
    let files = archive_of(&dir.path().join("archive"), runs, true);
    assert_eq!(files.len(), 1);
    let bytes = std::fs::read(&files[0]).unwrap();
    let chunks = chunks(&bytes);
    assert!(chunks.len() >= 10, "{} chunks", chunks.len());
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut damaged = 0;
    for flip in 0..40 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let (start, data) = &chunks[flip % chunks.len()];
        let at = data.start + (x as usize >> 3) % data.len();
        let mut copy = bytes.clone();
        copy[at] ^= 1 << (x & 7);
        let path = dir.path().join(format!("flip-{flip:02}.mcap"));
        std::fs::write(&path, &copy).unwrap();

        let c = read_archive(&path).unwrap();
        let complete = c.reports.len() == n && c.records.len() == n * 11;
        let offset = format!("byte {start}");
        if !complete {
            damaged += 1;
            assert!(
                c.error.as_deref().is_some_and(|d| d.contains(&offset)),
                "flip at {at} in the chunk at {start}: {} runs read, damage {:?}",
                c.reports.len(),
                c.error
            );
            // What survives is read: every other chunk's runs.
            assert!(c.reports.len() >= n - 2, "{} runs", c.reports.len());
        }

        let out_csv = dir.path().join(format!("flip-{flip:02}.csv"));
        let out = aggregator(
            &[
                os("export"),
                path.as_os_str(),
                os("--runs"),
                out_csv.as_os_str(),
            ],
            DEADLINE,
        );
        let stderr = String::from_utf8_lossy(&out.stderr);
        let rows = csv::Reader::from_path(&out_csv)
            .map(|mut r| r.records().count())
            .unwrap_or(0);
        if out.status.success() {
            assert_eq!(
                rows, n,
                "flip at {at}: a clean exit with runs missing: {stderr}"
            );
            assert!(complete);
        } else {
            // The damaged chunk by its offset; or, when the flip left what the chunk holds
            // intact (a bit of its compressed frame's header that decoding ignores), the data
            // section's CRC, which covers every byte.
            assert!(
                stderr.contains(&path.display().to_string())
                    && (stderr.contains(&offset)
                        || (complete && stderr.contains("data section's CRC does not match"))),
                "flip at {at} in the chunk at {start}: {stderr}"
            );
            assert!(stderr.contains("damaged"), "{stderr}");
        }
    }
    assert!(damaged > 0, "some flips must damage what is read");
}

/// dwa and rpp on four tasks of one seed; dwa's first run aborted early (3 s): travel
/// times dwa 3 (aborted), 11, 12, 13 and rpp 9, 10.1, 11.2, 12.3; closest obstacle dwa 0.2 on
/// the aborted run and 0.5 elsewhere, rpp 0.4.
fn runs_with_a_failure() -> Vec<RunReport> {
    let mut out = Vec::new();
    for k in 0..4u32 {
        let k_f = f64::from(k);
        for (planner, travel, distance, outcome) in [
            (
                "dwa",
                if k == 0 { 3.0 } else { 10.0 + k_f },
                if k == 0 { 0.2 } else { 0.5 },
                if k == 0 {
                    Outcome::Aborted
                } else {
                    Outcome::Reached
                },
            ),
            ("rpp", 9.0 + 1.1 * k_f, 0.4, Outcome::Reached),
        ] {
            out.push(
                RunReport::builder(format!("{planner}-bot"), format!("{planner}-{k}"), planner)
                    .map("office02")
                    .task(format!("office02/{k}"))
                    .seed(1)
                    .outcome(outcome)
                    .times(100.0 * k_f, 100.0 * k_f + travel)
                    .records(10)
                    .metrics(Metrics {
                        travel_time: Some(travel),
                        min_obstacle_distance: Some(distance),
                        ..Metrics::default()
                    })
                    .build(),
            );
        }
    }
    out
}

/// One rule for `stats` (live, from an aggregator that read the archive back), `report` and
/// `compare` (offline and live) on one archive with a failed run: the same numbers, as
/// computed by hand.
#[test]
fn stats_report_and_compare_read_a_failed_run_by_the_same_rule() {
    use fleet_proto::compare::Comparison;
    use fleet_proto::stats::FleetStats;
    let dir = tempfile::tempdir().unwrap();
    let archive = dir.path().join("archive");
    archive_of(&archive, runs_with_a_failure(), false);
    let json = |out: &Output| -> String {
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout.clone()).unwrap()
    };
    let check_stats = |s: &FleetStats, all: bool| {
        let dwa = s.planner("dwa").unwrap();
        let tt = dwa.metrics.travel_time;
        if all {
            // 3 + 11 + 12 + 13 = 39 over 4.
            assert_eq!((tt.n, tt.mean), (4, Some(9.75)));
        } else {
            // The aborted run's 3 s is not read: 11, 12, 13.
            assert_eq!((tt.n, tt.mean, tt.median), (3, Some(12.0), Some(12.0)));
        }
        // The distance on every run either way: 0.2, 0.5, 0.5, 0.5.
        let d = dwa.metrics.min_obstacle_distance;
        assert_eq!((d.n, d.min), (4, Some(0.2)));
        assert!((d.mean.unwrap() - 0.425).abs() < 1e-12);
        assert_eq!(dwa.outcomes.aborted, 1);
    };
    let check_compare = |c: &Comparison, all: bool| {
        let tt = c
            .metrics
            .iter()
            .find(|m| m.planner == "rpp" && m.metric == "travel_time")
            .unwrap();
        if all {
            // Differences 6, -0.9, -0.8, -0.7: median (-0.8 - 0.7) / 2.
            assert_eq!(tt.pairs, 4);
            assert!((tt.median_difference.unwrap() + 0.75).abs() < 1e-9);
        } else {
            // Pairs where both reached: -0.9, -0.8, -0.7; median -0.8 against dwa's median of
            // 12 s: -6.7%; exact Wilcoxon p = 2 / 2^3.
            assert_eq!(tt.pairs, 3);
            assert!((tt.median_difference.unwrap() + 0.8).abs() < 1e-9);
            assert!((tt.relative_change.unwrap() + 0.8 / 12.0).abs() < 1e-9);
            assert_eq!(tt.wilcoxon_p, Some(0.25));
        }
        // The success rates on all four pairs: 3 of 4 against 4 of 4.
        assert_eq!(c.success[0].pairs, 4);
        assert_eq!(c.success[0].planner_only, 1);
    };
    for all in [false, true] {
        let runs: &[&str] = if all { &["--runs", "all"] } else { &[] };
        let run = |head: &[&str], archive_flag: &[&str]| -> String {
            let mut args: Vec<&std::ffi::OsStr> = head.iter().chain(runs).map(|a| os(a)).collect();
            args.extend(archive_flag.iter().map(|a| os(a)));
            args.push(archive.as_os_str());
            json(&aggregator(&args, DEADLINE))
        };
        let s: FleetStats =
            serde_json::from_str(&run(&["report", "--format", "json"], &[])).unwrap();
        check_stats(&s, all);
        let c: Comparison = serde_json::from_str(&run(
            &["compare", "--baseline", "dwa", "--format", "json"],
            &["--archive"],
        ))
        .unwrap();
        check_compare(&c, all);
    }

    // The same archive read back by a running aggregator, asked over Zenoh.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut running = Command::new(env!("CARGO_BIN_EXE_fleet-aggregator"))
        .args([
            "run",
            "--name",
            "rule",
            "--listen",
            &endpoint,
            "--no-multicast-scouting",
        ])
        .arg("--archive")
        .arg(&archive)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let live = ["--connect", endpoint.as_str(), "--no-multicast-scouting"];
    let ask = |head: &[&str]| -> Option<String> {
        let args: Vec<&std::ffi::OsStr> = head.iter().chain(&live).map(|a| os(a)).collect();
        let out = aggregator(&args, DEADLINE);
        out.status
            .success()
            .then(|| String::from_utf8(out.stdout).unwrap())
    };
    let start = Instant::now();
    let stats = loop {
        if let Some(text) = ask(&["stats", "--format", "json"]) {
            let s: FleetStats = serde_json::from_str(&text).unwrap();
            if s.runs == 8 {
                break s;
            }
        }
        assert!(start.elapsed() < DEADLINE, "the aggregator never answered");
        std::thread::sleep(Duration::from_millis(200));
    };
    check_stats(&stats, false);
    let every: FleetStats =
        serde_json::from_str(&ask(&["stats", "--runs", "all", "--format", "json"]).unwrap())
            .unwrap();
    check_stats(&every, true);
    let c: Comparison =
        serde_json::from_str(&ask(&["compare", "--baseline", "dwa", "--format", "json"]).unwrap())
            .unwrap();
    check_compare(&c, false);
    let _ = running.kill();
    let _ = running.wait();
}
