//! A robot's runs while no aggregator listens, in real processes over Zenoh on loopback: the
//! agent keeps each run's live records in its spool with the report, and when an aggregator
//! comes up it gets both; the archive holds the trajectory, not only the report, and the
//! agent's spool is empty once the report is acknowledged.

use std::process::Command;
use std::time::Duration;

use fleet_proto::report::AgentStatus;
use fleet_proto::ros;
use fleet_tests::{bin, free_port, put, show_logs, wait_alive, Proc};
use nix::sys::signal::Signal;

/// A 6 m x 4 m map of 0.1 m cells from (-1, -2), its bottom row a wall.
fn map() -> ros::OccupancyGrid {
    let (w, h) = (60_u32, 40_u32);
    ros::OccupancyGrid {
        header: ros::Header::at(0.0, "map"),
        info: ros::MapMetaData {
            map_load_time: ros::Time::default(),
            resolution: 0.1,
            width: w,
            height: h,
            origin: ros::Pose {
                position: ros::Point {
                    x: -1.0,
                    y: -2.0,
                    z: 0.0,
                },
                orientation: ros::Quaternion::from_yaw(0.0),
            },
        },
        data: (0..w * h)
            .map(|k| if k / w == 0 { 100 } else { 0 })
            .collect(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn live_records_kept_in_the_spool_reach_a_late_aggregator() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    // The robot's side, where the agent and later the aggregator connect.
    let robot = fleet_edge::ZenohArgs::loopback(Some(port), &[])
        .open()
        .await
        .expect("robot session");
    let (stx, srx) = flume::unbounded::<AgentStatus>();
    let _status = robot
        .declare_subscriber(fleet_proto::keys::robot_status("fleet", "bot1"))
        .callback(move |s| {
            if let Ok(st) = serde_json::from_slice(&s.payload().to_bytes()) {
                let _ = stx.send(st);
            }
        })
        .await
        .unwrap();
    let _agent = Proc::spawn(
        "agent",
        Command::new(bin("fleet-agent"))
            .args(["run", "--robot", "bot1", "--planner", "dwa"])
            .args(["--namespace", "bot1"])
            .arg("--spool")
            .arg(dir.path().join("spool"))
            .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
            .arg("--no-multicast-scouting")
            .env("RUST_LOG", "info"),
        &dir.path().join("agent.log"),
    );
    wait_alive(&robot, "fleet/robots/bot1/alive").await;
    fleet_tests::wait_for_subscriber(&robot, "bot1/map").await;
    put(&robot, "bot1/map", ros::encode(&map()).unwrap()).await;
    assert!(fleet_tests::drive_one_run(&robot, "bot1", 100.0).await);

    // No aggregator: the report and its records wait in the spool.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    let mut spooled = false;
    while tokio::time::Instant::now() < deadline && !spooled {
        if let Ok(Ok(s)) = tokio::time::timeout(Duration::from_secs(1), srx.recv_async()).await {
            spooled = s.spooled_reports == 1 && s.active_run.is_none();
        }
    }
    assert!(spooled, "{}", show_logs(dir.path()));
    let records_files: Vec<_> = std::fs::read_dir(dir.path().join("spool"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().ends_with(".records"))
        .collect();
    assert_eq!(
        records_files.len(),
        1,
        "the run's records beside its report"
    );

    // An aggregator comes up: it gets the records, then the report, and acknowledges it.
    let mut agg = Proc::spawn(
        "aggregator",
        Command::new(bin("fleet-aggregator"))
            .args(["run", "--name", "late", "--resync", "3600"])
            .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
            .arg("--no-multicast-scouting")
            .arg("--archive")
            .arg(dir.path().join("archive"))
            .env("RUST_LOG", "info"),
        &dir.path().join("aggregator.log"),
    );
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    let mut emptied = false;
    while tokio::time::Instant::now() < deadline && !emptied {
        if let Ok(Ok(s)) = tokio::time::timeout(Duration::from_secs(1), srx.recv_async()).await {
            emptied = s.spooled_reports == 0;
        }
    }
    assert!(emptied, "acknowledged: {}", show_logs(dir.path()));
    let left: Vec<_> = std::fs::read_dir(dir.path().join("spool"))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".records") || n.ends_with(".json"))
        .collect();
    assert!(left.is_empty(), "the spool keeps nothing: {left:?}");
    assert!(agg.signal_and_wait(Signal::SIGTERM).success());

    // The archive holds the run's report and every one of its live records, in order.
    let files = fleet_aggregator::archive::files_in(&dir.path().join("archive")).unwrap();
    let mut reports = Vec::new();
    let mut records = Vec::new();
    for f in &files {
        let contents = fleet_aggregator::archive::read_archive(f).unwrap();
        assert_eq!(contents.error, None);
        reports.extend(contents.reports);
        records.extend(contents.records);
    }
    assert_eq!(reports.len(), 1, "{}", show_logs(dir.path()));
    let report = &reports[0];
    assert_eq!(report.records_not_spooled, 0);
    assert!(report.records > 10, "{report:?}");
    assert_eq!(records.len() as u64, report.records);
    let ts: Vec<f64> = records.iter().map(|r| r.record.t).collect();
    assert!(ts.windows(2).all(|w| w[0] < w[1]), "{ts:?}");
    assert!(
        (ts[0] - report.started_at).abs() < 0.05,
        "{} vs {}",
        ts[0],
        report.started_at
    );
}
