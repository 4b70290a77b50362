//! The archive as people open it: a demo session (three robots, one per planner, on
//! office01add, people walking) is read by the Python `mcap` reader with the ROS 2 decoder of
//! `mcap-ros2-support` (from a venv the test creates), every report checked against the JSON
//! Schema in its channel. What it decoded is compared with the truth: the map's grid with the
//! map file, each run's path with the simulator's task (its start, its goal when reached) and
//! the map's free space, the paths with the records, message times with the order the runs
//! happened in. The script draws the map and paths from the archive alone (the messages
//! Foxglove's 3D panel reads) into `render.png`. The layout shipped in `docs/foxglove/` names
//! only topics this archive has.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

use fleet_core::map::OccupancyGrid;
use fleet_tests::bin;
use serde_json::Value;

const MAP: &str = "office01add";

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the workspace")
        .to_owned()
}

/// A venv with the Python readers, made once under the target folder.
fn python() -> PathBuf {
    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join("foxglove-venv");
    let py = venv.join("bin/python");
    let ready = |py: &Path| {
        Command::new(py)
            .args(["-c", "import mcap, mcap_ros2, jsonschema"])
            .status()
            .is_ok_and(|s| s.success())
    };
    if !ready(&py) {
        let made = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .status()
            .expect("python3 runs");
        assert!(made.success(), "python3 -m venv {}", venv.display());
        let pip = Command::new(venv.join("bin/pip"))
            .args([
                "install",
                "--quiet",
                "mcap",
                "mcap-ros2-support",
                "jsonschema",
            ])
            .status()
            .expect("pip runs");
        assert!(
            pip.success(),
            "pip install mcap mcap-ros2-support jsonschema"
        );
        assert!(ready(&py));
    }
    py
}

/// The topics a Foxglove layout names: the 3D panel's topic settings, the plots' series and
/// the raw messages' topic (a message path is its topic, then `.field...`).
fn layout_topics(layout: &Value) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let topic_of = |path: &str| path.split('.').next().unwrap_or(path).to_owned();
    for (id, config) in layout["configById"].as_object().expect("configById") {
        if let Some(topics) = config["topics"].as_object() {
            out.extend(topics.keys().cloned());
        }
        if let Some(paths) = config["paths"].as_array() {
            out.extend(paths.iter().map(|p| topic_of(p["value"].as_str().unwrap())));
        }
        if let Some(t) = config["topicPath"].as_str() {
            out.insert(topic_of(t));
        }
        assert!(
            layout["layout"].to_string().contains(id.as_str()),
            "{id} unused"
        );
    }
    out
}

/// Whether the map has an obstacle at (x, y) of its frame.
fn occupied(grid: &OccupancyGrid, x: f64, y: f64) -> bool {
    let g = &grid.geometry;
    let (i, j) = g.to_cell(fleet_core::geometry::Point2::new(x, y));
    let (i, j) = (i.floor(), j.floor());
    if i < 0.0 || j < 0.0 || i >= g.width as f64 || j >= g.height as f64 {
        return true;
    }
    grid.data[j as usize * g.width as usize + i as usize] >= 50
}

#[test]
fn the_archive_decodes_with_the_python_tools_and_shows_the_map_and_paths_as_they_were() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(bin("fleet-sim"))
        .args(["demo", "--maps", MAP, "--people", "2", "--robots", "3"])
        .args(["--seeds", "1", "--speedup", "8", "--dir"])
        .arg(dir.path())
        .output()
        .expect("fleet-sim demo runs");
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let archive = dir.path().join("archive");
    let (json, png) = (dir.path().join("read.json"), dir.path().join("render.png"));
    let read = Command::new(python())
        .arg(repo().join("tests/python/read_archive.py"))
        .args([&archive, &json, &png])
        .output()
        .expect("the reader runs");
    assert!(
        read.status.success(),
        "{}",
        String::from_utf8_lossy(&read.stderr)
    );
    let got: Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(got["errors"], serde_json::json!([]), "{}", got["errors"]);

    // Every message of every channel decoded: the Python counts are the file's own.
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    for file in fleet_aggregator::archive::files_in(&archive).unwrap() {
        let bytes = std::fs::read(&file).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        let stats = summary.stats.expect("statistics");
        for (id, n) in stats.channel_message_counts {
            *counts
                .entry(summary.channels[&id].topic.clone())
                .or_default() += n;
        }
    }
    let decoded: BTreeMap<String, u64> = got["channels"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(t, c)| (t.clone(), c["messages"].as_u64().unwrap()))
        .collect();
    assert_eq!(decoded, counts);
    for (topic, c) in got["channels"].as_object().unwrap() {
        let (schema, encoding) = (&c["schema_encoding"], &c["message_encoding"]);
        if topic.ends_with("/report") {
            assert_eq!(
                (schema.as_str(), encoding.as_str()),
                (Some("jsonschema"), Some("json"))
            );
        } else {
            assert_eq!(
                (schema.as_str(), encoding.as_str()),
                (Some("ros2msg"), Some("cdr"))
            );
        }
    }

    // The map: the grid of the map file, in its own frame, placed in the world frame.
    let truth = OccupancyGrid::load_yaml(repo().join(format!("maps/mrpb/{MAP}/map.yaml"))).unwrap();
    let m = &got["maps"][format!("/maps/{MAP}")];
    let g = &truth.geometry;
    assert_eq!(m["frame"], format!("map/{MAP}"));
    assert_eq!(m["width"], g.width);
    assert_eq!(m["height"], g.height);
    assert!((m["resolution"].as_f64().unwrap() - g.resolution).abs() < 1e-6);
    assert!((m["origin"][0].as_f64().unwrap() - g.origin.translation.x).abs() < 1e-9);
    assert!((m["origin"][1].as_f64().unwrap() - g.origin.translation.y).abs() < 1e-9);
    let occupied_cells = truth.data.iter().filter(|&&v| v >= 50).count();
    let unknown_cells = truth.data.iter().filter(|&&v| v < 0).count();
    assert_eq!(m["occupied"], occupied_cells);
    assert_eq!(m["unknown"], unknown_cells);
    assert_eq!(got["placements"][format!("map/{MAP}")]["parent"], "world");

    // The runs: every report has its path, on the map, from the task's start (the
    // simulator's truth) through poses the records hold, to the goal when reached.
    let tasks = fleet_sim::scenario::mrpb_tasks_for(MAP).unwrap();
    let reports = got["reports"].as_array().unwrap();
    assert_eq!(reports.len(), 3 * tasks.len(), "{reports:?}");
    let paths = got["paths"].as_array().unwrap();
    assert_eq!(paths.len(), reports.len());
    let mut stamps: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for (report, path) in reports.iter().zip(paths) {
        let robot = report["robot"].as_str().unwrap();
        let run = report["run_id"].as_str().unwrap();
        assert_eq!(path["topic"], format!("/{robot}/path"));
        assert_eq!(path["frame"], format!("map/{MAP}"));
        let poses: Vec<(f64, f64)> = path["poses"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| (p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
            .collect();
        assert!(poses.len() >= 10, "{robot} {run}: {} poses", poses.len());
        let task_name = report["task"].as_str().unwrap();
        let task = tasks
            .iter()
            .find(|t| format!("{}/{}", t.map, t.test) == task_name)
            .unwrap_or_else(|| panic!("no task {task_name}"));
        let (x0, y0) = poses[0];
        let start = task.start.translation;
        assert!(
            (x0 - start.x).hypot(y0 - start.y) < 0.3,
            "{robot} {run} starts at ({x0}, {y0}), the task at {start:?}"
        );
        if report["outcome"] == "reached" {
            let (x1, y1) = *poses.last().unwrap();
            let goal = task.goal.translation;
            assert!(
                (x1 - goal.x).hypot(y1 - goal.y) < 0.6,
                "{robot} {run} ends at ({x1}, {y1}), the goal at {goal:?}"
            );
        }
        let in_obstacles = poses
            .iter()
            .filter(|&&(x, y)| occupied(&truth, x, y))
            .count();
        assert!(
            in_obstacles * 100 <= poses.len(),
            "{robot} {run}: {in_obstacles} of {} poses in obstacles",
            poses.len()
        );
        let records: BTreeSet<(u64, u64)> = got["records"][robot][run]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                (
                    r[1].as_f64().unwrap().to_bits(),
                    r[2].as_f64().unwrap().to_bits(),
                )
            })
            .collect();
        assert!(
            poses
                .iter()
                .all(|(x, y)| records.contains(&(x.to_bits(), y.to_bits()))),
            "{robot} {run}: a path pose that no record has"
        );
        // Log times of the run's records, in order.
        let times: Vec<u64> = got["records"][robot][run]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r[5].as_u64().unwrap())
            .collect();
        assert!(times.windows(2).all(|w| w[0] <= w[1]));
        let (first, last) = (times[0], *times.last().unwrap());
        assert!(last <= path["stamp"].as_u64().unwrap());
        stamps
            .entry(robot.to_owned())
            .or_default()
            .extend([first, last]);
    }
    // One robot's runs never overlap in time: first and last receipts alternate.
    for (robot, s) in &stamps {
        let mut sorted = s.clone();
        sorted.sort();
        assert_eq!(&sorted, s, "{robot}'s runs overlap in time");
    }
    assert!(got["poses"]["/robot1/pose"]["count"].as_u64().unwrap() > 10);

    // The render: the map and the paths, from the archive alone.
    let render = &got["render"];
    assert!(render["width"].as_u64().unwrap() >= g.width as u64);
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    if let Ok(keep) = std::env::var("FLEET_EVAL_KEEP_RENDER") {
        std::fs::copy(&png, keep).unwrap();
    }

    // The layout shipped for Foxglove parses and names only topics this archive has.
    let layout: Value = serde_json::from_slice(
        &std::fs::read(repo().join("docs/foxglove/fleet-eval.json")).unwrap(),
    )
    .unwrap();
    let named = layout_topics(&layout);
    let have: BTreeSet<String> = counts.keys().cloned().collect();
    let missing: Vec<&String> = named.difference(&have).collect();
    assert!(
        missing.is_empty(),
        "the layout names {missing:?}, not in {have:?}"
    );
    assert!(named.len() >= 9, "{named:?}");
}
