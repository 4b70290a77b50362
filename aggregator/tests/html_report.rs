//! The HTML report in a real browser: a real MCAP archive of 30 runs of three planners on a
//! small map (a map_server YAML + PGM), `fleet-aggregator report --html` as a process, then
//! headless Chromium's screenshot of the page at 1280 px wide, decoded. The data are made so
//! that the verdict has something to say: the three planners drive the same ten tasks with the
//! same seed, `rpp` is clearly faster than the baseline `dwa` (by 1.5 s to 2.7 s on every
//! task), `teb` as fast within noise but slower to plan, and one of `teb`'s runs collides with
//! the pillar. The test checks what a person would: the verdict first and naming `rpp` better
//! on travel time, the settings, every chart titled with its direction and a legend, one point
//! per run where the runs are few, one path per run in each planner's panel, a collision mark
//! on the run that collided and nowhere else, and a screenshot that is not blank, shows the
//! planners' colours, the map, the danger halo and the collision mark, and draws nothing past
//! the page's margin; and, as these runs saw nobody, no social section and no person drawn.
//!
//! A second archive holds six runs past people standing by the lanes, their metrics the
//! engine's: the social section with the medians worked out by hand, and on the trajectories
//! a mark where each intrusion into the personal zone began (an entry less than 2 s after the
//! last exit continues the intrusion, unmarked), as many per run as the metric counts.
//!
//! For a person to look at: FLEET_EVAL_REPORT=<file.html> and FLEET_EVAL_SCREENSHOT=<file.png>
//! keep the first test's page and screenshot, and the second's with `-people` added to the
//! files' stems.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use fleet_aggregator::archive::{Archive, ArchiveConfig};
use fleet_core::metrics::MetricsEngine;
use fleet_proto::metrics::{ExtraMetric, ExtraMetrics, Metrics};
use fleet_proto::report::{
    DistanceSource, Outcome, Person, Pose2D, PoseSource, Record, RunReport, RunSources, SampleBatch,
};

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

/// The distance from (x, y) to the nearest obstacle of the room: the pillar or a wall.
fn clearance(x: f64, y: f64) -> f64 {
    let pillar = ((x - 5.0).abs() - 0.5)
        .max(0.0)
        .hypot(((y - 3.0).abs() - 0.5).max(0.0));
    pillar.min(y - 0.1).min(5.9 - y).min(x - 0.1).min(9.9 - x)
}

/// A run's records at 4 Hz along `(x, y)` of `s` in [0, 1].
fn along(n: usize, t0: f64, path: impl Fn(f64) -> (f64, f64)) -> Vec<Record> {
    (0..=n)
        .map(|k| {
            let (x, y) = path(k as f64 / n as f64);
            Record {
                people: Vec::new(),
                t: t0 + k as f64 * 0.25,
                x,
                y,
                theta: 0.0,
                v: 0.5,
                omega: 0.0,
                d: Some(clearance(x, y)),
                c: Some(0.001),
            }
        })
        .collect()
}

/// A run from (1, `y0`) to the goal (9, 3) around the pillar, above it (`up`) or below,
/// passing `clear` metres from its centre line (the pillar is 0.5 m either side of it).
fn around(y0: f64, up: bool, clear: f64, t0: f64) -> Vec<Record> {
    along(80, t0, |s| {
        let (line, mid) = (y0 + (3.0 - y0) * s, y0 + (3.0 - y0) * 0.5);
        let pass = if up { 3.0 + clear } else { 3.0 - clear };
        (
            1.0 + 8.0 * s,
            line + (pass - mid) * (std::f64::consts::PI * s).sin(),
        )
    })
}

/// A run from (1, 3) straight into the pillar, stopping in contact (0.15 m from it, the
/// robot's radius 0.2 m).
fn into_the_pillar(t0: f64) -> Vec<Record> {
    along(40, t0, |s| (1.0 + 3.35 * s, 3.0))
}

const PLANNERS: [&str; 3] = ["dwa", "rpp", "teb"];
const TASKS: usize = 10;
/// 2026-12-13T04:00:00Z.
const WALL: f64 = 1_797_134_400.0;

/// The run of `planner` on task `k`: its report and its records.
fn run(p: usize, k: usize) -> (RunReport, Vec<Record>) {
    let planner = PLANNERS[p];
    let kf = k as f64;
    let collided = planner == "teb" && k == 3;
    let t0 = 100.0 + 40.0 * (p * TASKS + k) as f64;
    let recs = if collided {
        into_the_pillar(t0)
    } else {
        around(
            2.0 + 0.18 * kf,
            k.is_multiple_of(2),
            0.8 + 0.012 * kf + 0.03 * p as f64,
            t0,
        )
    };
    // Travel times: rpp faster than dwa by 1.5 s to 2.7 s (differences that vary: no ties);
    // teb within ±1 s of dwa, either way.
    let dwa = 20.0 + 0.5 * kf + 0.2 * kf.sin();
    let travel = match planner {
        "rpp" => dwa - (1.5 + 0.13 * kf),
        "teb" => dwa + 0.1 * (kf + 1.0) * if k.is_multiple_of(2) { 1.0 } else { -1.0 },
        _ => dwa,
    };
    let planning = match planner {
        "rpp" => 0.4e-3 * (1.0 + 0.07 * kf),
        "teb" => 8e-3 * (1.0 + 0.05 * (k % 3) as f64),
        _ => 2e-3 * (1.0 + 0.1 * (k % 4) as f64),
    };
    let length: f64 = recs
        .windows(2)
        .map(|w| (w[1].x - w[0].x).hypot(w[1].y - w[0].y))
        .sum();
    let min_d = recs
        .iter()
        .filter_map(|r| r.d)
        .fold(f64::INFINITY, f64::min);
    let danger = recs
        .iter()
        .filter(|r| r.d.is_some_and(|d| d <= 0.5))
        .count() as f64
        * 0.25;
    let first = &recs[0];
    let mut report =
        RunReport::builder(format!("bot-{planner}"), format!("{planner}-{k}"), planner)
            .map("room")
            .task(format!("room/{k}"))
            .seed(1)
            .start(Pose2D {
                x: first.x,
                y: first.y,
                theta: 0.0,
            })
            .goal(Pose2D {
                x: 9.0,
                y: 3.0,
                theta: 0.0,
            })
            .outcome(if collided {
                Outcome::Collided
            } else {
                Outcome::Reached
            })
            .d_safe(0.5)
            .times(t0, t0 + travel)
            .records(recs.len() as u64)
            .sources(RunSources {
                pose: PoseSource::Tf,
                distance: DistanceSource::Map,
                map_frame: "map".into(),
                base_frame: "base_link".into(),
                distance_frame: "map".into(),
                commands: None,
            })
            .metrics(Metrics {
                travel_time: Some(if collided { 8.4 } else { travel }),
                min_obstacle_distance: Some(min_d),
                time_in_danger: Some(danger),
                mean_planning_time: Some(planning),
                path_smoothness: Some(0.02 + 0.003 * kf + 0.01 * p as f64),
                ..Metrics::default()
            })
            .extra_metrics(ExtraMetrics {
                path_length: Some(length),
                collisions: Some(u64::from(collided)),
                ..ExtraMetrics::default()
            })
            .build();
    report.robot_radius = Some(0.2);
    report.started_wall = Some(WALL + 60.0 * (p * TASKS + k) as f64);
    report.ended_wall = report.started_wall.map(|w| w + travel);
    (report, recs)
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

/// The parts of `html` that begin with `start`, each up to the next.
fn parts<'a>(html: &'a str, start: &str) -> Vec<&'a str> {
    html.split(start).skip(1).collect()
}

/// The texts of the SVG `<text>` elements in `html`, trimmed.
fn texts(html: &str) -> Vec<&str> {
    parts(html, "<text")
        .into_iter()
        .filter_map(|t| {
            let t = &t[t.find('>')? + 1..];
            Some(t[..t.find("</text>")?].trim())
        })
        .collect()
}

/// The screenshot's size: 1280 px wide, tall enough for the whole page.
const SHOT: (u32, u32) = (1280, 6000);

/// Where a person asked (the environment variable `var`) to keep a file of the test named
/// `name`: the path given, `name` added to its stem for a test other than the first (`""`).
fn kept(var: &str, name: &str) -> Option<PathBuf> {
    let path = PathBuf::from(std::env::var_os(var)?);
    if name.is_empty() {
        return Some(path);
    }
    let stem = path.file_stem()?.to_string_lossy().into_owned();
    let file = match path.extension() {
        Some(ext) => format!("{stem}-{name}.{}", ext.to_string_lossy()),
        None => format!("{stem}-{name}"),
    };
    Some(path.with_file_name(file))
}

/// `runs` archived (with the room as their map) and `fleet-aggregator report --html` of the
/// archive, as a process: the page's path and its text. FLEET_EVAL_REPORT=<file.html> keeps
/// the page (`name` added to the file's stem, if not empty).
fn archived_report(dir: &Path, runs: &[(RunReport, Vec<Record>)], name: &str) -> (PathBuf, String) {
    let maps = dir.join("maps");
    write_map(&maps);
    let archive_dir = dir.join("archive");
    let mut config = ArchiveConfig::new(&archive_dir, "html");
    config.settings = [("aggregator".to_owned(), "lab-west".to_owned())]
        .into_iter()
        .collect();
    let archive = Archive::start(config).unwrap();
    for (report, recs) in runs {
        assert!(archive.samples(&SampleBatch {
            robot: report.robot.clone(),
            run_id: report.run_id.clone(),
            map: None,
            seq: 0,
            records: recs.clone(),
            dropped: 0,
            wall_offset: None,
        }));
        let (tx, rx) = mpsc::channel();
        archive
            .report(
                report.clone(),
                Box::new(move |r| {
                    let _ = tx.send(r);
                }),
            )
            .unwrap();
        assert_eq!(rx.recv_timeout(Duration::from_secs(10)), Ok(Ok(())));
    }
    archive.finish(None).unwrap();

    let html_path = dir.join("report.html");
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
    // For a person to look at.
    if let Some(keep) = kept("FLEET_EVAL_REPORT", name) {
        std::fs::copy(&html_path, keep).expect("the page copied");
    }
    (html_path, html)
}

/// Headless Chromium's screenshot of the page at `html_path`, `size` pixels (a window as wide
/// and tall), as RGB pixels row by row. FLEET_EVAL_SCREENSHOT=<file.png> keeps it (`name` added to the file's
/// stem, if not empty).
fn screenshot(dir: &Path, html_path: &Path, size: (u32, u32), name: &str) -> Vec<[u8; 3]> {
    let shot = dir.join("shot.png");
    let mut child = Command::new(chromium())
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
        ])
        .arg(format!("--user-data-dir={}", dir.join("profile").display()))
        .arg(format!("--screenshot={}", shot.display()))
        .arg(format!("--window-size={},{}", size.0, size.1))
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
    // For a person to look at.
    if let Some(keep) = kept("FLEET_EVAL_SCREENSHOT", name) {
        std::fs::copy(&shot, keep).expect("the screenshot copied");
    }

    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&shot).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), size);
    let channels = info.color_type.samples();
    assert!(channels >= 3, "{:?}", info.color_type);
    buf[..info.buffer_size()]
        .chunks(channels)
        .map(|c| [c[0], c[1], c[2]])
        .collect()
}

/// How many of `pixels` are within 24 of `c` in each channel.
fn count_near(pixels: &[[u8; 3]], c: [u8; 3]) -> usize {
    pixels
        .iter()
        .filter(|p| (0..3).all(|k| (p[k] as i32 - c[k] as i32).abs() <= 24))
        .count()
}

#[test]
fn the_html_report_renders_in_chromium_with_the_verdict_first_and_one_path_per_run() {
    let dir = tempfile::tempdir().unwrap();
    let mut runs = Vec::new();
    for p in 0..PLANNERS.len() {
        for k in 0..TASKS {
            runs.push(run(p, k));
        }
    }
    let (html_path, html) = archived_report(dir.path(), &runs, "");
    // Self-contained: nothing fetched from elsewhere.
    assert!(!html.contains("<script"), "no script");
    assert!(!html.contains("src=\"http"), "nothing from the network");
    assert!(!html.contains("href=\"http"), "nothing from the network");

    // The verdict first, right after the title: rpp better than the baseline dwa on travel
    // time (ten pairs, every difference negative: Wilcoxon's exact p = 2/2^10, Holm within
    // the metric over rpp's and teb's tests: 0.0039), teb no faster and no slower but slower
    // to plan.
    let verdict_at = html.find("<section id=\"verdict\">").expect("the verdict");
    let title_at = html.find("</h1>").unwrap();
    assert!(title_at < verdict_at);
    for later in [
        "id=\"settings\"",
        "Paired comparison",
        "<h2>Per planner",
        "<h2>Trajectories",
    ] {
        assert!(verdict_at < html.find(later).expect(later), "{later}");
    }
    let verdict = &html[verdict_at..html[verdict_at..].find("</section>").unwrap() + verdict_at];
    assert!(verdict.contains("Against the baseline"), "{verdict}");
    assert!(verdict.contains("<b>dwa</b>"), "{verdict}");
    let planner = |name: &str| {
        parts(verdict, "<li class=\"planner-verdict\"")
            .into_iter()
            .find(|p| p.contains(&format!("data-planner=\"{name}\"")))
            .unwrap_or_else(|| panic!("{name} in {verdict}"))
    };
    let rpp = planner("rpp");
    assert!(
        rpp.contains("<li class=\"better\">better on <b>travel_time</b>: median Δ -")
            && rpp.contains("p 0.0039"),
        "{rpp}"
    );
    assert!(!rpp.contains("worse on <b>travel_time"), "{rpp}");
    let teb = planner("teb");
    assert!(!teb.contains("on <b>travel_time</b>"), "{teb}");
    assert!(
        teb.contains("<li class=\"worse\">worse on <b>mean_planning_time</b>: median Δ ")
            && teb.contains(" ms ("),
        "planning times in ms: {teb}"
    );
    assert!(teb.contains("no difference shown on"), "{teb}");

    // The settings.
    let settings = &html[html.find("id=\"settings\"").unwrap()..];
    let settings = &settings[..settings.find("</section>").unwrap()];
    for (name, value) in [
        ("safety distance d_safe", "0.500 m"),
        ("robot radius", "0.200 m"),
        ("pose source", "tf"),
        ("distance source", "map"),
        ("date (UTC)", "2026-12-13"),
        ("fleet-eval version", env!("CARGO_PKG_VERSION")),
        ("aggregator", "lab-west"),
        ("metrics read on", "safety, planning time, BARN score and counts on every run; efficiency and smoothness on runs that reached their goal"),
        ("baseline of the comparison", "dwa"),
        ("correction family", "Holm within each metric"),
    ] {
        let row = format!("<tr><td>{name}</td><td>{value}");
        assert!(settings.contains(&row), "{row} in {settings}");
    }

    // Every chart has a title with its direction, a legend with a planner and axis titles.
    let charts = parts(&html, "<figure><figcaption data-chart=");
    assert!(charts.len() >= 6, "{} charts", charts.len());
    for chart in &charts {
        let chart = &chart[..chart.find("</figure>").unwrap()];
        let title = &chart[chart.find("class=\"title\">").expect("a title")..];
        let title = &title[..title.find("</span>").unwrap()];
        assert!(
            title.contains("lower is better") || title.contains("higher is better"),
            "{title}"
        );
        assert!(
            chart.contains("<div class=\"legend\"><span class=\"key\">"),
            "a legend: {title}"
        );
        assert!(chart.contains("<svg"), "{title}");
    }
    let chart = |name: &str| -> &str {
        let c = charts
            .iter()
            .find(|c| c.starts_with(&format!("\"{name}\"")))
            .unwrap_or_else(|| panic!("a chart of {name}"));
        &c[..c.find("</figure>").unwrap()]
    };
    // Axis titles with units that fit: planning times of 0.4 ms to 8.8 ms in ms.
    for (name, x, y) in [
        ("travel_time", "map", "travel_time [s]"),
        ("mean_planning_time", "map", "mean_planning_time [ms]"),
        (
            "success_rate",
            "success rate [%] (reached / runs)",
            "planner",
        ),
    ] {
        let t = texts(chart(name));
        assert!(t.contains(&x) && t.contains(&y), "{name}: {t:?}");
    }
    // Ten runs a planner: every run a point. Travel time is read on the 29 runs that reached
    // their goal (the page says so), the planning time on all 30.
    assert_eq!(chart("travel_time").matches("<circle").count(), 29);
    assert!(chart("travel_time").contains("read on runs that reached their goal"));
    assert!(chart("travel_time").contains("1 run that did not reach its goal left out"));
    assert_eq!(chart("mean_planning_time").matches("<circle").count(), 30);
    assert!(chart("mean_planning_time").contains("read on every run"));

    // One trajectory per archived run, each named.
    assert_eq!(html.matches("class=\"trajectory\"").count(), runs.len());
    for (report, _) in &runs {
        assert!(
            html.contains(&format!("data-run=\"{}/{}\"", report.robot, report.run_id)),
            "{}/{}",
            report.robot,
            report.run_id
        );
    }
    // Small multiples: one panel per planner on the map, each with its ten paths, the map,
    // a scale bar, starts and the goal; the collision marked in teb's panel only.
    let panels = parts(&html, "<figure class=\"panel\"");
    assert_eq!(panels.len(), PLANNERS.len());
    for (panel, planner) in panels.iter().zip(PLANNERS) {
        let panel = &panel[..panel.find("</figure>").unwrap()];
        assert!(
            panel.contains(&format!("data-planner=\"{planner}\"")),
            "{planner}"
        );
        assert_eq!(
            panel.matches("class=\"trajectory\"").count(),
            TASKS,
            "{planner}"
        );
        assert_eq!(
            panel
                .matches(&format!("data-planner=\"{planner}\" points="))
                .count(),
            TASKS,
            "{planner}: its own runs only"
        );
        assert!(
            panel.contains("<use href=\"#map-0\"/>"),
            "{planner}: the map"
        );
        assert!(
            panel.contains("class=\"scale\"") && panel.contains(">2 m</text>"),
            "{planner}"
        );
        assert!(panel.contains("class=\"start\"") && panel.contains("class=\"goal\""));
        // Stretches within d_safe near the pillar: halos drawn before (under) the paths.
        let (halo, path) = (
            panel.find("class=\"danger\"").expect("danger stretches"),
            panel.find("class=\"trajectory\"").unwrap(),
        );
        assert!(halo < path, "{planner}: the halos under the paths");
        let collisions = panel.matches("class=\"collision\"").count();
        if planner == "teb" {
            assert_eq!(collisions, 1, "teb's collided run");
            assert!(panel.contains("<g class=\"collision\" data-run=\"bot-teb/teb-3\">"));
        } else {
            assert_eq!(collisions, 0, "{planner} did not collide");
        }
    }
    assert_eq!(
        html.matches("data:image/png;base64,").count(),
        1,
        "the map once"
    );
    assert!(html.contains("Paired comparison"));

    // No person in these runs: no social section, no person radius, no entry marks.
    assert!(!html.contains("id=\"social\""));
    assert!(!html.contains("<td>person radius</td>"));
    assert!(!html.contains("zone-entry") && !html.contains("class=\"person\""));
    assert!(!html.contains("personal zone"));

    // The browser.
    let pixels = screenshot(dir.path(), &html_path, SHOT, "");
    // Not blank: the brightness varies.
    let lum: Vec<f64> = pixels
        .iter()
        .map(|p| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64)
        .collect();
    let mean = lum.iter().sum::<f64>() / lum.len() as f64;
    let var = lum.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / lum.len() as f64;
    assert!(var > 100.0, "a blank page? variance {var}");
    let near = |c: [u8; 3]| count_near(&pixels, c);
    // The planners' colours (dwa, rpp, teb in name order), the halos within d_safe and the
    // collision's red are drawn.
    let (dwa, rpp, teb) = (
        near([31, 119, 180]),
        near([255, 127, 14]),
        near([44, 160, 44]),
    );
    assert!(
        dwa > 500 && rpp > 500 && teb > 500,
        "dwa {dwa}, rpp {rpp}, teb {teb}"
    );
    let (halo, collision) = (near([245, 163, 163]), near([214, 39, 40]));
    assert!(
        halo > 200 && collision > 20,
        "halo {halo}, collision {collision}"
    );
    // Dark pixels of the map's walls.
    assert!(near([40, 40, 40]) > 1000, "the map image");
    // Nothing drawn past the page's margin at 1280 px: the rightmost columns are background.
    let width = SHOT.0 as usize;
    let spilled = pixels
        .iter()
        .enumerate()
        .filter(|(i, p)| i % width >= width - 12 && p.iter().any(|c| *c < 235))
        .count();
    assert_eq!(spilled, 0, "something drawn past the right margin");
}

/// The planners of the runs with people: `dwa` passes them 0.6 m off (centre to centre),
/// `sfm` gives them room.
const SOCIAL_PLANNERS: [&str; 2] = ["dwa", "sfm"];

/// The people standing by the lane of `planner`'s task `k`, as (x, metres beside the lane):
/// dwa's task 0 passes one person, its tasks 1 and 2 two; sfm's task 2 sees nobody.
fn people_of(planner: &str, k: usize) -> Vec<(f64, f64)> {
    match (planner, k) {
        ("dwa", 0) => vec![(5.0, 0.6)],
        ("dwa", 1) => vec![(3.0, 0.6), (7.0, 0.6)],
        ("dwa", 2) => vec![(3.0, 0.6), (8.0, 0.6)],
        ("sfm", 0) => vec![(5.0, 1.3)],
        ("sfm", 1) => vec![(6.0, 1.1)],
        _ => vec![],
    }
}

/// The lane of task `k`: y = 0.8, 1.05, 1.3 (clear of the walls and the pillar by more than
/// d_safe).
fn lane(k: usize) -> f64 {
    0.8 + 0.25 * k as f64
}

/// The run of `SOCIAL_PLANNERS[p]` on task `k`: along its lane from x = 1 to x = 9 at 1 m/s,
/// a record every 0.5 s (x = 1 + 0.5 i, i = 0 .. 16), the standing people of [`people_of`]
/// in every record. The report's metrics are the engine's on those records.
fn social_run(p: usize, k: usize) -> (RunReport, Vec<Record>) {
    let planner = SOCIAL_PLANNERS[p];
    let y = lane(k);
    let t0 = 100.0 + 40.0 * (p * 3 + k) as f64;
    let people: Vec<Person> = people_of(planner, k)
        .into_iter()
        .map(|(x, beside)| Person {
            x,
            y: y + beside,
            vx: 0.0,
            vy: 0.0,
        })
        .collect();
    let recs: Vec<Record> = (0..=16)
        .map(|i| {
            let x = 1.0 + 0.5 * i as f64;
            Record {
                people: people.clone(),
                t: t0 + 0.5 * i as f64,
                x,
                y,
                theta: 0.0,
                v: 1.0,
                omega: 0.0,
                d: Some(clearance(x, y)),
                c: Some(0.002),
            }
        })
        .collect();
    let mut engine = MetricsEngine::with_robot_radius(0.5, 0.2).unwrap();
    for r in &recs {
        engine.push(r).unwrap();
    }
    let mut report =
        RunReport::builder(format!("bot-{planner}"), format!("{planner}-{k}"), planner)
            .map("room")
            .task(format!("room/{k}"))
            .seed(1)
            .start(Pose2D {
                x: 1.0,
                y,
                theta: 0.0,
            })
            .goal(Pose2D {
                x: 9.0,
                y,
                theta: 0.0,
            })
            .outcome(Outcome::Reached)
            .d_safe(0.5)
            .times(t0, t0 + 8.0)
            .records(recs.len() as u64)
            .metrics(engine.metrics())
            .extra_metrics(engine.extra_metrics())
            .build();
    report.robot_radius = Some(0.2);
    report.person_radius = Some(engine.person_radius());
    report.started_wall = Some(WALL + 60.0 * (p * 3 + k) as f64);
    report.ended_wall = report.started_wall.map(|w| w + 8.0);
    (report, recs)
}

/// The cells of the row named `name` of the first table in `html` that has one, their
/// markup taken off.
fn row_cells(html: &str, name: &str) -> Vec<String> {
    let row = parts(html, &format!("<tr><td>{name}</td>"))
        .into_iter()
        .next()
        .unwrap_or_else(|| panic!("a row {name}"));
    let row = &row[..row.find("</tr>").unwrap()];
    parts(row, "<td>")
        .into_iter()
        .map(|c| {
            let c = &c[..c.find("</td>").unwrap()];
            let mut text = String::new();
            let mut in_tag = false;
            for ch in c.chars() {
                match ch {
                    '<' => in_tag = true,
                    '>' => in_tag = false,
                    _ if !in_tag => text.push(ch),
                    _ => {}
                }
            }
            text
        })
        .collect()
}

#[test]
fn runs_with_people_have_a_social_section_and_their_personal_zone_entries_marked() {
    let dir = tempfile::tempdir().unwrap();
    let mut runs = Vec::new();
    for p in 0..SOCIAL_PLANNERS.len() {
        for k in 0..3 {
            runs.push(social_run(p, k));
        }
    }
    let (html_path, html) = archived_report(dir.path(), &runs, "people");

    // The section, after the per-planner table, before the success rates.
    let at = html
        .find("<section id=\"social\">")
        .expect("the social section");
    assert!(html.find("<h2>Per planner").unwrap() < at);
    assert!(at < html.find("<h2>Success rates").unwrap());
    let section = &html[at..at + html[at..].find("</section>").unwrap()];
    assert!(section.contains("<th>planner</th>"), "{section}");
    let header = parts(section, "<th>");
    assert!(
        header[1].contains("dwa") && header[2].contains("sfm"),
        "{section}"
    );

    // By hand. The robot's radius 0.2 m and the people's 0.3 m: 0.5 m between centres is a
    // contact. A person standing b metres beside the lane is in the personal zone (a centre
    // distance below 1.2 m) while the robot is within sqrt(1.44 - b^2) of it along the lane;
    // the records are 0.5 m (0.5 s) apart, the travel time 8 s.
    // - dwa, b = 0.6, within 1.039 m: the records from 1 m before a person to 1 m after, 2 s
    //   a person. Task 0: 2 s of 8 (25%), one intrusion; tasks 1 and 2: 4 s of 8 (50%), one
    //   and two intrusions (see the entries below). Medians: 50%, 1. Edge to edge at the
    //   nearest: 0.6 - 0.5 = 0.1 m on every run.
    // - sfm, b = 1.3: never in the zone, 0.8 m at the nearest; b = 1.1: within 0.48 m, the one
    //   record at x = 6 (a stretch of one record, no time: 0%), one intrusion, 0.6 m at the
    //   nearest. Medians of the two runs that saw a person: 0.7 m, 0%, 0.5 intrusions.
    // - Nobody within 0.45 m (intimate) or 0.5 m (a collision) of anyone.
    let ttc_min = |beside: f64| {
        // A person b beside the lane, the robot dx before it closing at 1 m/s: the closing
        // speed dx / c, the time to collision (c - 0.5) c / dx, on the records' dx = 0.5 j.
        (1..=16)
            .map(|j| {
                let dx = 0.5 * j as f64;
                let c = dx.hypot(beside);
                (c - 0.5) * c / dx
            })
            .filter(|t| *t <= 5.0)
            .fold(f64::INFINITY, f64::min)
    };
    let sfm_ttc = (ttc_min(1.3) + ttc_min(1.1)) / 2.0;
    for (name, cells) in [
        (
            "runs with a person seen",
            ["3 of 3".to_owned(), "2 of 3".into()],
        ),
        (
            "min_person_distance [m], median (higher is better)",
            ["0.100 (3 runs)".into(), "0.700 (2 runs)".into()],
        ),
        (
            "intimate_zone_time [%], median (lower is better)",
            ["0.000 (3 runs)".into(), "0.000 (2 runs)".into()],
        ),
        (
            "personal_zone_time [%], median (lower is better)",
            ["50.000 (3 runs)".into(), "0.000 (2 runs)".into()],
        ),
        (
            "personal_space_intrusions, median (lower is better)",
            ["1.000 (3 runs)".into(), "0.500 (2 runs)".into()],
        ),
        (
            "min_time_to_collision [s], median (higher is better)",
            [
                format!("{:.3} (3 runs)", ttc_min(0.6)),
                format!("{sfm_ttc:.3} (2 runs)"),
            ],
        ),
        (
            "person_collisions, median (lower is better)",
            ["0.000 (3 runs)".into(), "0.000 (2 runs)".into()],
        ),
    ] {
        assert_eq!(row_cells(section, name), cells, "{name}");
    }
    assert_eq!(row_cells(&html, "person radius"), ["0.300 m"]);
    // The social metrics' distributions, as every metric's.
    for m in ExtraMetric::SOCIAL {
        assert!(
            html.contains(&format!("<figcaption data-chart=\"{}\">", m.name())),
            "{}",
            m.name()
        );
    }

    // The entries: dwa's task 0 at x = 4; task 1 at x = 2 only (the zone of the person at 7
    // is entered at x = 6, t = 2.5, 1.5 s after the exit at x = 4.5: the same intrusion);
    // task 2 at x = 2 and x = 7 (2.5 s after the exit at 4.5). sfm's task 1 at x = 6 only
    // (b = 1.1: within 0.48 m), its task 0 never (b = 1.3).
    let panels = parts(&html, "<figure class=\"panel\"");
    assert_eq!(panels.len(), 2);
    let expected: [&[(&str, f64, usize)]; 2] = [
        &[
            ("dwa-0", 4.0, 0),
            ("dwa-1", 2.0, 1),
            ("dwa-2", 2.0, 2),
            ("dwa-2", 7.0, 2),
        ],
        &[("sfm-1", 6.0, 1)],
    ];
    for ((panel, planner), marks) in panels.iter().zip(SOCIAL_PLANNERS).zip(expected) {
        let panel = &panel[..panel.find("</figure>").unwrap()];
        assert!(panel.contains(&format!("data-planner=\"{planner}\"")));
        assert_eq!(
            panel.matches("<g class=\"zone-entry\"").count(),
            marks.len(),
            "{planner}"
        );
        for (run, x, k) in marks {
            let mark = format!(
                "<g class=\"zone-entry\" data-run=\"bot-{planner}/{run}\" transform=\"translate({x:.3} {:.3})\">",
                -lane(*k)
            );
            assert!(panel.contains(&mark), "{mark} in {planner}'s panel");
        }
        // The person in the zone at each entry, drawn faintly.
        assert_eq!(
            panel.matches("<g class=\"person\"").count(),
            marks.len(),
            "{planner}"
        );
        let entries = marks.len();
        assert!(
            panel.contains(&format!(
                ", {entries} personal zone entr{}</figcaption>",
                if entries == 1 { "y" } else { "ies" }
            )),
            "{planner}"
        );
    }
    // As many marks per run as the metric counts.
    for (report, _) in &runs {
        let marks = html
            .matches(&format!(
                "<g class=\"zone-entry\" data-run=\"{}/{}\"",
                report.robot, report.run_id
            ))
            .count();
        assert_eq!(
            Some(marks as u64),
            report.extra_metrics.personal_space_intrusions.or(Some(0)),
            "{}",
            report.run_id
        );
    }
    assert!(
        html.contains("personal zone entered"),
        "the key says what the marks are"
    );

    // In the browser: the marks' yellow is drawn.
    // The page is longer: every metric has a chart.
    let pixels = screenshot(dir.path(), &html_path, (SHOT.0, 9000), "people");
    let yellow = count_near(&pixels, [255, 217, 47]);
    assert!(yellow > 20, "the entry marks: {yellow} pixels");
}
