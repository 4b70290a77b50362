//! `fleet-agent evaluate` as a user runs it: the real program on real files.

use std::path::Path;
use std::process::{Command, Output};

fn agent(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fleet-agent"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("fleet-agent runs")
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

fn approx(v: &serde_json::Value, want: f64) -> bool {
    v.as_f64().is_some_and(|x| (x - want).abs() < 1e-9)
}

/// Five calls, the metrics worked out by hand below.
const LOG: &str = "\
0.0 0 0 0 0.0 0 1.0 0.1
0.5 1 0 0 1.0 0 0.4 0.2
1.5 2 0 0 1.0 0 0.6 0.3
2.0 2 1 0 0.5 0 0.5 0.1
3.0 2 3 0 0.0 0 0.2 0.3
";

#[test]
fn mrpb_log_gives_the_hand_computed_metrics() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("run.log"), LOG).unwrap();
    let out = json(&agent(
        &["evaluate", "run.log", "--format", "json"],
        dir.path(),
    ));
    let r = &out["results"][0];
    assert_eq!(r["log"], "run.log");
    assert_eq!(r["format"], "mrpb");
    assert_eq!(r["d_source"], "log");
    assert_eq!(r["d_safe"], 0.5);
    assert_eq!(r["records"], 5);
    assert_eq!(r["rejected_records"], 0);
    let m = &r["metrics"];
    // d_o = min(1.0, 0.4, 0.6, 0.5, 0.2)
    assert!(approx(&m["min_obstacle_distance"], 0.2));
    // danger (d <= 0.5): record 2 alone adds 0; records 4-5 add 3.0 - 2.0; 1 / 3 * 100
    assert!(approx(&m["time_in_danger"], 100.0 / 3.0));
    assert!(approx(&m["travel_time"], 3.0));
    // (0.1 + 0.2 + 0.3 + 0.1 + 0.3) / 5
    assert!(approx(&m["mean_planning_time"], 0.2));
    // second differences (0,0), (-1,1), (0,1): 0 + 2 + 1
    assert!(approx(&m["path_smoothness"], 3.0));
    // (1/0.5 + 0/1 + 0.5/0.5 + 0.5/1) / 4
    assert!(approx(&m["velocity_smoothness"], 0.875));

    // With d_safe = 0.45 only the two single records (0.4, 0.2) are in danger: 0 %.
    let out = json(&agent(
        &[
            "evaluate", "run.log", "--format", "json", "--d-safe", "0.45",
        ],
        dir.path(),
    ));
    assert_eq!(out["results"][0]["d_safe"], 0.45);
    assert!(approx(&out["results"][0]["metrics"]["time_in_danger"], 0.0));
}

#[test]
fn rejected_records_are_counted_and_the_rest_evaluated() {
    let dir = tempfile::tempdir().unwrap();
    let mut log = LOG.to_owned();
    log.push_str("2.5 9 9 0 9 0 0.1 0.1\n"); // time going backwards
    log.push_str("4.0 9 9 0 9 0 nan 0.1\n"); // not a number
    std::fs::write(dir.path().join("run.log"), log).unwrap();
    let out = json(&agent(
        &["evaluate", "run.log", "--format", "json"],
        dir.path(),
    ));
    let r = &out["results"][0];
    assert_eq!(r["records"], 5);
    assert_eq!(r["rejected_records"], 2);
    assert_eq!(r["rejections"]["time_not_increasing"], 1);
    assert_eq!(r["rejections"]["non_finite"], 1);
    assert!(approx(&r["metrics"]["travel_time"], 3.0));
}

#[test]
fn single_record_log_has_absent_metrics_as_null() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("one.log"), "1.0 0 0 0 0.3 0 0.7 0.01\n").unwrap();
    let out = json(&agent(
        &["evaluate", "one.log", "--format", "json"],
        dir.path(),
    ));
    let m = &out["results"][0]["metrics"];
    assert!(m["time_in_danger"].is_null());
    assert!(m["velocity_smoothness"].is_null());
    assert_eq!(m["travel_time"], 0.0);
    assert_eq!(m["path_smoothness"], 0.0);
}

/// A 20 x 10 map of 0.1 m cells whose left column is a wall, as a map_server YAML + PGM.
fn write_wall_map(dir: &Path) {
    let (w, h) = (20, 10);
    let mut pgm = format!("P5\n{w} {h}\n255\n").into_bytes();
    for _row in 0..h {
        for col in 0..w {
            pgm.push(if col == 0 { 0 } else { 254 });
        }
    }
    std::fs::write(dir.join("wall.pgm"), pgm).unwrap();
    std::fs::write(
        dir.join("wall.yaml"),
        "image: wall.pgm\nresolution: 0.1\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n\
         occupied_thresh: 0.65\nfree_thresh: 0.196\n",
    )
    .unwrap();
}

#[test]
fn map_distances_replace_the_log_column() {
    let dir = tempfile::tempdir().unwrap();
    write_wall_map(dir.path());
    // The wall's cells have their centres at x = 0.05, so d = x - 0.05 along a row (the
    // field is linear in x there, which Catmull-Rom reproduces exactly). The log's own d
    // column (9.9) must be ignored.
    let csv = "t,x,y,theta,v,omega,d,c\n\
               0.0,0.35,0.55,0,0.1,0,9.9,0.01\n\
               1.0,0.55,0.55,0,0.1,0,9.9,0.01\n\
               2.0,0.95,0.55,0,0.1,0,9.9,\n\
               3.0,1.40,0.55,0,0.1,0,9.9,0.03\n";
    std::fs::write(dir.path().join("run.csv"), csv).unwrap();
    let args = [
        "evaluate",
        "run.csv",
        "--map",
        "wall.yaml",
        "--format",
        "json",
    ];
    let out = json(&agent(&args, dir.path()));
    let r = &out["results"][0];
    assert_eq!(r["format"], "csv");
    assert_eq!(r["d_source"], "map");
    let m = &r["metrics"];
    // d = 0.30, 0.50, 0.90, 1.35: minimum 0.30 (to f32 precision of the field).
    assert!((m["min_obstacle_distance"].as_f64().unwrap() - 0.30).abs() < 1e-6);
    // In danger (<= 0.5) at t = 0 and t = 1: (1 - 0) / 3 * 100. d = 0.5 sits on the limit;
    // the field is computed in f32, so leave the limit a hair of room with d_safe 0.5001.
    let args = [
        "evaluate",
        "run.csv",
        "--map",
        "wall.yaml",
        "--format",
        "json",
        "--d-safe",
        "0.5001",
    ];
    let out = json(&agent(&args, dir.path()));
    assert!(approx(
        &out["results"][0]["metrics"]["time_in_danger"],
        100.0 / 3.0
    ));
    // c is empty on one line: mean over the three that have it.
    assert!(approx(&m["mean_planning_time"], (0.01 + 0.01 + 0.03) / 3.0));
}

#[test]
fn csv_without_distance_needs_a_map() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("run.csv"),
        "t,x,y,theta,v,omega\n0,1,1,0,0,0\n",
    )
    .unwrap();
    let out = agent(&["evaluate", "run.csv"], dir.path());
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("run.csv") && err.contains("no `d` column"),
        "{err}"
    );
}

#[test]
fn several_logs_give_a_summary() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("a.log"), LOG).unwrap();
    // The same run twice as slow: T = 6.
    let slow: String = LOG
        .lines()
        .map(|l| {
            let mut f: Vec<String> = l.split(' ').map(str::to_owned).collect();
            f[0] = (f[0].parse::<f64>().unwrap() * 2.0).to_string();
            f.join(" ") + "\n"
        })
        .collect();
    std::fs::write(dir.path().join("b.log"), slow).unwrap();
    let out = json(&agent(
        &["evaluate", "a.log", "b.log", "--format", "json"],
        dir.path(),
    ));
    assert_eq!(out["results"].as_array().unwrap().len(), 2);
    let tt = &out["summary"]["travel_time"];
    assert_eq!(tt["n"], 2);
    assert!(approx(&tt["mean"], 4.5));
    assert!(approx(&tt["min"], 3.0) && approx(&tt["max"], 6.0));
    // sample std of (3, 6) = sqrt(((-1.5)^2 + 1.5^2) / 1)
    assert!(approx(&tt["std"], 4.5_f64.sqrt()));

    let table = agent(&["evaluate", "a.log", "b.log"], dir.path());
    assert!(table.status.success());
    let text = String::from_utf8_lossy(&table.stdout);
    for name in [
        "min_obstacle_distance",
        "time_in_danger",
        "travel_time",
        "Summary over 2 logs",
        "d_safe = 0.5 m",
    ] {
        assert!(text.contains(name), "{name} missing from\n{text}");
    }

    let csv = agent(
        &["evaluate", "a.log", "b.log", "--format", "csv"],
        dir.path(),
    );
    let text = String::from_utf8_lossy(&csv.stdout);
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "log,format,d_source,d_safe,records,rejected_records,min_obstacle_distance,\
         time_in_danger,travel_time,mean_planning_time,path_smoothness,velocity_smoothness"
    );
    assert!(lines
        .next()
        .unwrap()
        .starts_with("a.log,mrpb,log,0.5,5,0,0.2,"));
}

#[test]
fn malformed_logs_name_file_and_line_and_fail() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("good.log"), LOG).unwrap();
    std::fs::write(
        dir.path().join("bad.log"),
        "0 0 0 0 0 0 1 0\n1 0 0 0 0 0 1\n",
    )
    .unwrap();
    std::fs::write(dir.path().join("word.log"), "0 0 0 0 zero 0 1 0\n").unwrap();
    std::fs::write(dir.path().join("empty.log"), "").unwrap();
    let out = agent(
        &[
            "evaluate",
            "good.log",
            "bad.log",
            "word.log",
            "empty.log",
            "missing.log",
        ],
        dir.path(),
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.log:2: expected 8 numbers"), "{err}");
    assert!(
        err.contains("word.log:1: field `v` is not a number"),
        "{err}"
    );
    assert!(err.contains("empty.log: empty log"), "{err}");
    assert!(err.contains("missing.log"), "{err}");
    assert!(err.contains("4 of 5 logs could not be evaluated"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // The good log is still evaluated.
    assert!(String::from_utf8_lossy(&out.stdout).contains("good.log"));
}

#[test]
fn bad_settings_and_maps_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("run.log"), LOG).unwrap();
    let out = agent(&["evaluate", "run.log", "--d-safe=-1"], dir.path());
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--d-safe"));
    let out = agent(
        &["evaluate", "run.log", "--map", "nowhere.yaml"],
        dir.path(),
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("nowhere.yaml") && err.lines().count() == 1,
        "{err}"
    );
}
