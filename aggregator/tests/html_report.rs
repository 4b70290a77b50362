//! The HTML report in a real browser: a real MCAP archive of four runs of two planners on a
//! small map (a map_server YAML + PGM), `fleet-aggregator report --html` as a process, then
//! headless Chromium's screenshot of the page, decoded: not blank, the planners' colours on
//! it, and one trajectory in the SVG per archived run.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use fleet_aggregator::archive::{Archive, ArchiveConfig};
use fleet_proto::metrics::{ExtraMetrics, Metrics};
use fleet_proto::report::{Outcome, Record, RunReport, SampleBatch};

/// A 10 m x 6 m room of 0.05 m cells, walled, with a pillar in its middle
/// (x 4.5..5.5, y 2.5..3.5), as map_server files.
fn write_map(dir: &Path) {
    let (w, h) = (200usize, 120usize);
    let mut pgm = format!("P5\n{w} {h}\n255\n").into_bytes();
    for row in 0..h {
        // Image row 0 is the map's top.
        let j = h - 1 - row;
        for i in 0..w {
            let (x, y) = (i as f64 * 0.05, j as f64 * 0.05);
            let wall = i < 2 || j < 2 || i >= w - 2 || j >= h - 2;
            let pillar = (4.5..5.5).contains(&x) && (2.5..3.5).contains(&y);
            pgm.push(if wall || pillar { 0 } else { 254 });
        }
    }
    let map_dir = dir.join("room");
    std::fs::create_dir_all(&map_dir).unwrap();
    std::fs::write(map_dir.join("map.pgm"), pgm).unwrap();
    std::fs::write(
        map_dir.join("map.yaml"),
        "image: map.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
    )
    .unwrap();
}

/// A run from (1, 3) to (9, 3) around the pillar, above it (`up`) or below.
fn records(up: bool, wobble: f64) -> Vec<Record> {
    (0..=80)
        .map(|k| {
            let s = k as f64 / 80.0;
            let x = 1.0 + 8.0 * s;
            let bump = (std::f64::consts::PI * s).sin() * (0.85 + 0.3 * wobble);
            let y = if up { 3.0 + bump } else { 3.0 - bump };
            // Closest to the pillar in the middle: within d_safe 0.5 there.
            let d = ((x - 5.0).abs() - 0.5)
                .max(0.0)
                .hypot(((y - 3.0).abs() - 0.5).max(0.0));
            Record {
                t: 100.0 + k as f64 * 0.25,
                x,
                y,
                theta: 0.0,
                v: 0.5,
                omega: 0.0,
                d: Some(d.min(y - 0.1).min(5.9 - y)),
                c: Some(0.001),
            }
        })
        .collect()
}

fn chromium() -> PathBuf {
    for name in ["chromium", "chromium-browser", "google-chrome"] {
        for dir in std::env::var_os("PATH")
            .map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
            .unwrap_or_default()
        {
            let candidate = dir.join(name);
            if candidate.is_file() {
                return candidate;
            }
        }
    }
    panic!("no Chromium on PATH: install the Debian package `chromium` (.ci/run does)");
}

#[test]
fn the_html_report_renders_in_chromium_with_one_trajectory_per_run() {
    let dir = tempfile::tempdir().unwrap();
    let maps = dir.path().join("maps");
    write_map(&maps);
    let archive_dir = dir.path().join("archive");
    let archive = Archive::start(ArchiveConfig::new(&archive_dir, "html")).unwrap();
    let runs = [
        ("bot1", "r1", "dwa", true, 0.0),
        ("bot1", "r2", "dwa", false, 0.1),
        ("bot2", "r3", "rpp", true, 0.3),
        ("bot2", "r4", "rpp", false, 0.4),
    ];
    for (k, (robot, run, planner, up, wobble)) in runs.iter().enumerate() {
        let recs = records(*up, *wobble);
        assert!(archive.samples(SampleBatch {
            robot: (*robot).into(),
            run_id: (*run).into(),
            seq: 0,
            records: recs.clone(),
            dropped: 0,
            wall_offset: None,
        }));
        let report = RunReport::builder(*robot, *run, *planner)
            .map("room")
            .task(if *up { "room/up" } else { "room/down" })
            .seed(1)
            .outcome(if k == 3 {
                Outcome::Collided
            } else {
                Outcome::Reached
            })
            .times(100.0, 120.0)
            .records(recs.len() as u64)
            .metrics(Metrics {
                travel_time: Some(20.0 + *wobble),
                min_obstacle_distance: Some(0.3 + *wobble),
                time_in_danger: Some(10.0 + 10.0 * wobble),
                ..Metrics::default()
            })
            .extra_metrics(ExtraMetrics {
                path_length: Some(9.0 + wobble),
                ..ExtraMetrics::default()
            })
            .build();
        let (tx, rx) = mpsc::channel();
        archive
            .report(
                report,
                Box::new(move |r| {
                    let _ = tx.send(r);
                }),
            )
            .unwrap();
        assert_eq!(rx.recv_timeout(Duration::from_secs(10)), Ok(Ok(())));
    }
    archive.finish(None).unwrap();

    let html_path = dir.path().join("report.html");
    let out = Command::new(env!("CARGO_BIN_EXE_fleet-aggregator"))
        .arg("report")
        .arg(&archive_dir)
        .arg("--html")
        .arg(&html_path)
        .arg("--maps")
        .arg(&maps)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let html = std::fs::read_to_string(&html_path).unwrap();
    // Self-contained: nothing fetched from elsewhere.
    assert!(!html.contains("<script"), "no script");
    assert!(!html.contains("src=\"http"), "nothing from the network");
    // One trajectory per archived run, each named.
    assert_eq!(html.matches("class=\"trajectory\"").count(), runs.len());
    for (robot, run, ..) in &runs {
        assert!(
            html.contains(&format!("data-run=\"{robot}/{run}\"")),
            "{robot}/{run}"
        );
    }
    // Stretches within d_safe near the pillar are marked; the map is embedded.
    assert!(html.contains("class=\"danger\""));
    assert!(html.contains("data:image/png;base64,"));
    assert!(html.contains("Paired comparison"));

    // The browser.
    let shot = dir.path().join("shot.png");
    let mut child = Command::new(chromium())
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
        ])
        .arg(format!(
            "--user-data-dir={}",
            dir.path().join("profile").display()
        ))
        .arg(format!("--screenshot={}", shot.display()))
        .arg("--window-size=1200,3200")
        .arg(format!("file://{}", html_path.display()))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // A guard against a browser that never exits, not a timed assertion.
    let deadline = Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("Chromium did not finish");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(status.success(), "Chromium failed: {status}");
    // For a person to look at: FLEET_EVAL_SCREENSHOT=<file.png> keeps the screenshot.
    if let Some(keep) = std::env::var_os("FLEET_EVAL_SCREENSHOT") {
        std::fs::copy(&shot, keep).expect("the screenshot copied");
    }

    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&shot).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (1200, 3200));
    let channels = info.color_type.samples();
    assert!(channels >= 3, "{:?}", info.color_type);
    let pixels: Vec<[u8; 3]> = buf[..info.buffer_size()]
        .chunks(channels)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    // Not blank: the brightness varies.
    let lum: Vec<f64> = pixels
        .iter()
        .map(|p| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64)
        .collect();
    let mean = lum.iter().sum::<f64>() / lum.len() as f64;
    let var = lum.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / lum.len() as f64;
    assert!(var > 100.0, "a blank page? variance {var}");
    // The planners' colours (dwa first, rpp second) and the danger red are drawn.
    let near = |c: [u8; 3]| {
        pixels
            .iter()
            .filter(|p| (0..3).all(|k| (p[k] as i32 - c[k] as i32).abs() <= 24))
            .count()
    };
    let (dwa, rpp, danger) = (
        near([31, 119, 180]),
        near([255, 127, 14]),
        near([218, 60, 60]),
    );
    assert!(
        dwa > 200 && rpp > 200 && danger > 50,
        "dwa {dwa}, rpp {rpp}, danger {danger}"
    );
    // Dark pixels of the map's walls.
    assert!(near([40, 40, 40]) > 1000, "the map image");
    if let Ok(keep) = std::env::var("FLEET_REPORT_SCREENSHOT") {
        let _ = std::fs::copy(&shot, keep);
    }
}
