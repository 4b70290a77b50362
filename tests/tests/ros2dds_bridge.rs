//! End to end through a real `zenoh-bridge-ros2dds`: a robot that speaks only DDS, as a ROS 2
//! Jazzy node does (`tests/robots/dds_robot.py`, Cyclone DDS from Python, no ROS), is bridged
//! to Zenoh by the bridge's own plugin (`bridge/`), and a `fleet-agent` process with its
//! defaults evaluates it. Nothing of ours is on the robot's side: its topic and type names,
//! QoS, discovery, frames and stamps are ROS's, and what reaches the agent is what the bridge
//! makes of them (its keys, its publication cache of the latched map, `tf_static` and the
//! action's status).
//!
//! The robot drives two episodes of a simulator that restarts its clock, its goals through
//! nav2's `navigate_to_pose` action only; it writes the ground truth (map cells, true poses and
//! velocities at each controller command, nav2's statuses). Each report must equal the offline
//! metrics engine on that truth, with nav2's outcome and recoveries.
//!
//! The bridge is built once by `.ci/run` (`cargo build --release --manifest-path
//! bridge/Cargo.toml`) and the robot needs Python's `cyclonedds`. Without them the test says
//! so and passes, unless `FLEET_EVAL_REQUIRE_BRIDGE` is set (as `.ci/run` sets it): then it fails.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use fleet_core::distance::DistanceField;
use fleet_core::map::UnknownCells;
use fleet_core::metrics::{MetricsEngine, Record};
use fleet_core::topics::{decode, CmdVelType, Input, Topic};
use fleet_proto::report::{AgentStatus, Outcome, RunReport, RunsFrom};
use fleet_proto::ros;
use fleet_tests::{bin, free_port, show_logs, wait_alive, Proc};
use serde::Deserialize;

/// The bridge's binary: `FLEET_EVAL_BRIDGE`, else where `.ci/run` builds it.
fn bridge_binary() -> PathBuf {
    match std::env::var_os("FLEET_EVAL_BRIDGE") {
        Some(path) => PathBuf::from(path),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../bridge/target/release/zenoh-bridge-ros2dds"),
    }
}

/// The Python that runs the robot: `FLEET_EVAL_PYTHON`, else `python3`.
fn python() -> String {
    std::env::var("FLEET_EVAL_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// Whether the bridge and the robot's DDS can run here; `Err` says what is missing.
fn prerequisites() -> Result<PathBuf, String> {
    let bridge = bridge_binary();
    if !bridge.is_file() {
        return Err(format!(
            "no bridge at {} (build it: cargo build --release --manifest-path bridge/Cargo.toml)",
            bridge.display()
        ));
    }
    let cyclonedds = Command::new(python())
        .args(["-c", "import cyclonedds"])
        .output()
        .map_err(|e| format!("{} does not run: {e}", python()))?;
    if !cyclonedds.status.success() {
        return Err(format!(
            "{} has no cyclonedds (pip install cyclonedds==11.0.1)",
            python()
        ));
    }
    Ok(bridge)
}

/// Cyclone DDS on loopback only: no multicast, unicast discovery of the peers on 127.0.0.1.
const CYCLONE_LOOPBACK: &str = r#"<CycloneDDS><Domain Id="any"><General>
<Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>
<AllowMulticast>false</AllowMulticast></General>
<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>
<Peers><Peer address="127.0.0.1"/></Peers></Discovery></Domain></CycloneDDS>"#;

#[derive(Deserialize)]
struct Truth {
    map: TruthMap,
    runs: Vec<TruthRun>,
}

#[derive(Deserialize)]
struct TruthMap {
    resolution: f32,
    width: u32,
    height: u32,
    origin: [f64; 2],
    data: Vec<i8>,
}

#[derive(Deserialize)]
struct TruthRun {
    goal_id: String,
    started_at: f64,
    status: i8,
    recoveries: u64,
    /// At each controller command: t, x, y, θ (map frame), v, ω (the odometry's).
    records: Vec<[f64; 6]>,
}

/// The map's distance field as the agent builds it from the grid the robot published.
fn field_of(map: &TruthMap) -> DistanceField {
    let msg = ros::OccupancyGrid {
        header: ros::Header::at(0.0, "map"),
        info: ros::MapMetaData {
            map_load_time: ros::Time::default(),
            resolution: map.resolution,
            width: map.width,
            height: map.height,
            origin: fleet_core::geometry::to_ros(&fleet_core::geometry::pose(
                map.origin[0],
                map.origin[1],
                0.0,
            )),
        },
        data: map.data.clone(),
    };
    let bytes = ros::encode(&msg).expect("cdr");
    match decode(Topic::Map, &bytes, "", CmdVelType::Auto).expect("the map decodes") {
        Input::Map { grid, .. } => DistanceField::from_grid(&grid, UnknownCells::Free),
        _ => panic!("a map"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_agent_evaluates_a_dds_robot_through_a_real_bridge() {
    let bridge = match prerequisites() {
        Ok(bridge) => bridge,
        Err(missing) if std::env::var_os("FLEET_EVAL_REQUIRE_BRIDGE").is_some() => {
            panic!("the bridge test cannot run: {missing}")
        }
        Err(missing) => {
            eprintln!("SKIPPED: the bridge test needs {missing}");
            return;
        }
    };
    let dir = tempfile::tempdir().expect("temp dir");
    let cyclone = dir.path().join("cyclonedds.xml");
    std::fs::write(&cyclone, CYCLONE_LOOPBACK).expect("cyclone config");
    let cyclone_uri = format!("file://{}", cyclone.display());
    let port = free_port();
    // A private DDS domain per port, so that two runs of the suite do not see each other.
    let domain = 100 + u32::from(port % 100);
    let endpoint = format!("tcp/127.0.0.1:{port}");

    let _bridge = Proc::spawn(
        "bridge",
        Command::new(&bridge)
            .args(["--listen", &endpoint, "--domain", &domain.to_string()])
            .env("ROS_DISTRO", "jazzy")
            .env("CYCLONEDDS_URI", &cyclone_uri)
            .env("RUST_LOG", "warn"),
        &dir.path().join("bridge.log"),
    );
    let mut session = None;
    for _ in 0..100 {
        if let Ok(s) = fleet_edge::ZenohArgs::loopback(None, &[port]).open().await {
            session = Some(s);
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let session = session.unwrap_or_else(|| panic!("no bridge on {endpoint}"));

    let _agent = Proc::spawn(
        "agent",
        Command::new(bin("fleet-agent"))
            .args([
                "run",
                "--robot",
                "bot",
                "--planner",
                "dwb",
                "--namespace",
                "bot",
            ])
            .arg("--spool")
            .arg(dir.path().join("spool"))
            .args(["--connect", &endpoint, "--no-multicast-scouting"])
            .env("RUST_LOG", "info"),
        &dir.path().join("agent.log"),
    );
    wait_alive(&session, &fleet_proto::keys::robot_alive("fleet", "bot")).await;
    let (rtx, rrx) = flume::unbounded::<RunReport>();
    let _reports = session
        .declare_subscriber(fleet_proto::keys::all_reports("fleet"))
        .callback(move |s| {
            if let Ok(r) = serde_json::from_slice(&s.payload().to_bytes()) {
                let _ = rtx.send(r);
            }
        })
        .await
        .expect("subscriber");
    let (stx, srx) = flume::unbounded::<AgentStatus>();
    let _status = session
        .declare_subscriber(fleet_proto::keys::robot_status("fleet", "bot"))
        .callback(move |s| {
            if let Ok(r) = serde_json::from_slice(&s.payload().to_bytes()) {
                let _ = stx.send(r);
            }
        })
        .await
        .expect("subscriber");

    let truth_path = dir.path().join("truth.json");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("robots/dds_robot.py");
    let mut robot = Proc::spawn(
        "robot",
        Command::new(python())
            .arg(&script)
            .args(["--domain", &domain.to_string(), "--namespace", "bot"])
            .arg("--truth")
            .arg(&truth_path)
            .env("CYCLONEDDS_URI", &cyclone_uri),
        &dir.path().join("robot.log"),
    );
    let started = std::time::Instant::now();
    let exit = loop {
        if let Some(status) = robot.child.try_wait().expect("the robot's state") {
            break status;
        }
        assert!(
            started.elapsed() < Duration::from_secs(180),
            "the robot never finished\n{}",
            show_logs(dir.path())
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert!(
        exit.success(),
        "the robot: {exit}\n{}",
        show_logs(dir.path())
    );
    let truth: Truth =
        serde_json::from_slice(&std::fs::read(&truth_path).expect("the truth")).expect("JSON");
    assert_eq!(truth.runs.len(), 2);

    let reports = fleet_tests::distinct_reports(&rrx, 2, Duration::from_secs(30)).await;
    assert_eq!(
        reports.len(),
        2,
        "reports: {reports:?}\n{}",
        show_logs(dir.path())
    );

    let field = field_of(&truth.map);
    for run in &truth.runs {
        let report = reports
            .iter()
            .find(|r| r.nav2.as_ref().is_some_and(|n| n.goal_id == run.goal_id))
            .unwrap_or_else(|| panic!("a report of goal {}: {reports:?}", run.goal_id));
        let nav2 = report.nav2.as_ref().expect("nav2's part");
        assert_eq!(nav2.action, "navigate_to_pose");
        assert_eq!(report.runs_from, Some(RunsFrom::Action));
        // nav2's outcome: SUCCEEDED is reached (though the robot passed the wall closer than
        // its radius), ABORTED is aborted.
        let want = match run.status {
            ros::goal_status::SUCCEEDED => Outcome::Reached,
            ros::goal_status::ABORTED => Outcome::Aborted,
            other => panic!("status {other}"),
        };
        assert_eq!(report.outcome, want, "{}: {}", report.run_id, report.reason);
        assert!(
            (report.started_at - run.started_at).abs() < 1e-9,
            "started at {} (the goal's stamp {})",
            report.started_at,
            run.started_at
        );
        assert_eq!(
            report.map.as_deref().map(|m| m.starts_with("grid-")),
            Some(true)
        );
        // One record per controller command (`cmd_vel_nav`), not per smoothed one.
        assert_eq!(
            report.sources.as_ref().and_then(|s| s.commands.as_deref()),
            Some("cmd_vel_nav")
        );
        assert_eq!(
            report.records as usize,
            run.records.len(),
            "{}\n{}",
            report.run_id,
            show_logs(dir.path())
        );
        let mut engine = MetricsEngine::new(0.5).expect("d_safe");
        // Contacts: entries into d < r - δ, with r the agent's default radius (0.25 m) and δ
        // half a 0.05 m cell's diagonal (the map's tolerance).
        let contact_below = 0.25 - 0.05 * std::f64::consts::FRAC_1_SQRT_2;
        let (mut contacts, mut touching) = (0_u64, false);
        for &[t, x, y, theta, v, omega] in &run.records {
            let d = field.sample(fleet_core::geometry::Point2::new(x, y));
            let now = d.is_some_and(|d| d < contact_below);
            contacts += u64::from(now && !touching);
            touching = now;
            engine
                .push(&Record {
                    people: Vec::new(),
                    t,
                    x,
                    y,
                    theta,
                    v,
                    omega,
                    d,
                    c: None,
                })
                .expect("a valid record");
        }
        fleet_tests::assert_metrics_close(&report.metrics, &engine.metrics());
        assert_eq!(
            report.extra_metrics.collisions,
            Some(contacts),
            "{}",
            report.run_id
        );
        assert_eq!(
            report.extra_metrics.recoveries,
            Some(run.recoveries),
            "recoveries of {}",
            report.run_id
        );
    }
    let (reached, aborted) = (&truth.runs[0], &truth.runs[1]);
    assert_eq!((reached.status, aborted.status), (4, 6));
    // The first run passed the wall closer than the robot's radius, and nav2 said SUCCEEDED.
    let first = reports
        .iter()
        .find(|r| r.outcome == Outcome::Reached)
        .expect("reached");
    assert!(
        first
            .metrics
            .min_obstacle_distance
            .is_some_and(|d| d < 0.25),
        "{first:?}"
    );
    assert!(
        first.extra_metrics.collisions.is_some_and(|c| c >= 1),
        "{first:?}"
    );

    // The latched map and tf_static, replayed by the bridge and served from its cache, are
    // counted once; the clock's restart between the episodes was seen.
    let mut last = None;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while tokio::time::Instant::now() < deadline {
        if let Ok(Ok(s)) = tokio::time::timeout(Duration::from_secs(1), srx.recv_async()).await {
            let done = s.clock_resets >= 1;
            last = Some(s);
            if done {
                break;
            }
        }
    }
    let status = last.expect("the agent's status");
    assert!(status.clock_resets >= 1, "{status:?}");
    assert!(status.has_map);
    assert_eq!(
        status.messages.get("map"),
        Some(&1),
        "{:?}",
        status.messages
    );
    assert_eq!(
        status.messages.get("tf_static"),
        Some(&1),
        "{:?}",
        status.messages
    );
}
