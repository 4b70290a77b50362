//! The whole system as users deploy it, in real processes over Zenoh on loopback: a
//! `fleet-aggregator`, one `fleet-agent` per robot, and `fleet-sim` driving the robots.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use fleet_core::stats::FleetStatsOf;
use fleet_proto::report::RunReport;
use fleet_proto::stats::{FleetStats, StatsFilter};
use fleet_tests::{assert_close, bin, free_port, show_logs, stats, wait_alive, Proc};
use nix::sys::signal::Signal;

fn zenoh_client(port: u16) -> zenoh::Config {
    fleet_edge::ZenohArgs::loopback(None, &[port])
        .to_config()
        .expect("config")
}

fn aggregator(port: u16, dir: &Path, name: &str) -> Proc {
    Proc::spawn(
        "fleet-aggregator",
        Command::new(bin("fleet-aggregator"))
            .args([
                "run",
                "--name",
                name,
                "--listen",
                &format!("tcp/127.0.0.1:{port}"),
            ])
            .args(["--no-multicast-scouting", "--resync", "1"])
            .arg("--archive")
            .arg(dir.join("archive"))
            .env("RUST_LOG", "info"),
        &dir.join(format!("aggregator-{name}.log")),
    )
}

fn agent(port: u16, dir: &Path, robot: &str, planner: &str) -> Proc {
    Proc::spawn(
        robot,
        Command::new(bin("fleet-agent"))
            .args([
                "run",
                "--robot",
                robot,
                "--planner",
                planner,
                "--namespace",
                robot,
            ])
            .args(["--map-name", "room02", "--run-timeout", "100000"])
            .arg("--spool")
            .arg(dir.join("spool").join(robot))
            .args([
                "--connect",
                &format!("tcp/127.0.0.1:{port}"),
                "--no-multicast-scouting",
            ])
            .env("RUST_LOG", "info"),
        &dir.join(format!("{robot}.log")),
    )
}

fn sim(port: u16, dir: &Path, robots: usize, runs: usize) -> Proc {
    Proc::spawn(
        "fleet-sim",
        Command::new(bin("fleet-sim"))
            .args([
                "--robots",
                &robots.to_string(),
                "--planners",
                "rpp,apf",
                "--maps",
                "room02",
            ])
            .args(["--runs", &runs.to_string(), "--speedup", "4", "--seed", "7"])
            .args([
                "--connect",
                &format!("tcp/127.0.0.1:{port}"),
                "--no-multicast-scouting",
            ]),
        &dir.join("sim.log"),
    )
}

/// Waits until the aggregator counts `n` runs.
async fn wait_runs(session: &zenoh::Session, n: u64, within: Duration) -> FleetStats {
    let deadline = Instant::now() + within;
    loop {
        let got = stats(session).await;
        if let Some(s) = got.into_iter().next() {
            if s.runs >= n || Instant::now() > deadline {
                return s;
            }
        } else if Instant::now() > deadline {
            panic!("no aggregator answered");
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn six_robots_two_planners_stats_equal_the_agents_reports() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut agg = aggregator(port, dir.path(), "main");
    let client = zenoh::open(zenoh_client(port)).await.unwrap();
    wait_alive(&client, "fleet/aggregators/main/alive").await;
    let (tx, rx) = flume::unbounded::<RunReport>();
    let _sub = client
        .declare_subscriber("fleet/robots/*/runs/*/report")
        .callback(move |s| {
            let _ = tx.send(serde_json::from_slice(&s.payload().to_bytes()).unwrap());
        })
        .await
        .unwrap();
    let planners = ["rpp", "apf"];
    let mut agents = Vec::new();
    for i in 0..6 {
        let robot = format!("robot{}", i + 1);
        agents.push(agent(port, dir.path(), &robot, planners[i % 2]));
        wait_alive(&client, &format!("fleet/robots/{robot}/alive")).await;
    }
    let mut fleet = sim(port, dir.path(), 6, 1);
    let status = tokio::task::spawn_blocking(move || fleet.child.wait())
        .await
        .unwrap()
        .unwrap();
    assert!(status.success(), "fleet-sim ran: {}", show_logs(dir.path()));

    // Every run's report, straight from the agents.
    let mut reports: Vec<RunReport> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(20);
    while reports.len() < 6 && Instant::now() < deadline {
        if let Ok(r) = tokio::time::timeout(Duration::from_secs(1), rx.recv_async()).await {
            reports.push(r.unwrap());
        }
    }
    assert_eq!(reports.len(), 6, "{}", show_logs(dir.path()));
    let served = wait_runs(&client, 6, Duration::from_secs(20)).await;
    let direct = FleetStats::from_reports(&StatsFilter::default(), &reports);
    assert_eq!(served.runs, 6, "{served:?}\n{}", show_logs(dir.path()));
    assert_close(&served, &direct);
    assert_eq!(served.planners.len(), 2);
    for p in &served.planners {
        assert_eq!(p.runs, 3);
        assert_eq!(p.robots, 3);
    }
    // A filtered query answers the same as the filter applied to the reports.
    let replies = client.get("fleet/stats/rpp").await.unwrap();
    let reply = replies.recv_async().await.unwrap();
    let rpp: FleetStats =
        serde_json::from_slice(&reply.result().unwrap().payload().to_bytes()).unwrap();
    let filter = StatsFilter {
        planner: vec!["rpp".into()],
        ..StatsFilter::default()
    };
    assert_close(
        &rpp.planners,
        &FleetStats::from_reports(&filter, &reports).planners,
    );
    // Every run has its records: no command went unpaired.
    for r in &reports {
        assert!(r.records > 0 && r.rejected_records == 0, "{r:?}");
    }

    // The stats client prints the table.
    let out = Command::new(bin("fleet-aggregator"))
        .args([
            "stats",
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--no-multicast-scouting",
        ])
        .args(["--format", "csv"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = String::from_utf8_lossy(&out.stdout);
    assert!(
        csv.lines().count() == 3 && csv.contains("\napf,3,3,") && csv.contains("\nrpp,3,3,"),
        "{csv}"
    );

    // Every report acknowledged: the agents' spools empty out.
    let spooled = || -> usize {
        (1..=6)
            .map(|i| {
                std::fs::read_dir(dir.path().join("spool").join(format!("robot{i}")))
                    .map(|d| {
                        d.flatten()
                            .filter(|e| e.file_name().to_string_lossy().ends_with(".json"))
                            .count()
                    })
                    .unwrap_or(0)
            })
            .sum()
    };
    for _ in 0..100 {
        if spooled() == 0 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(spooled(), 0, "acknowledged reports leave the spools");

    // The session's archive, finished cleanly on SIGINT, gives the same statistics offline,
    // and so does re-evaluating its live records with the metrics engine at the same d_safe.
    drop(agents);
    assert!(agg.signal_and_wait(Signal::SIGINT).success());
    let report = |extra: &[&str]| -> FleetStats {
        let out = Command::new(bin("fleet-aggregator"))
            .arg("report")
            .arg(dir.path().join("archive"))
            .args(["--format", "json"])
            .args(extra)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    assert_close(&report(&[]), &served);
    assert_close(&report(&["--d-safe", "0.5"]).planners, &served.planners);
    // A larger d_safe re-evaluates to more time in danger.
    let strict = report(&["--d-safe", "1.0"]);
    for (s, l) in strict.planners.iter().zip(&served.planners) {
        let a = s.metrics.time_in_danger.mean.unwrap();
        let b = l.metrics.time_in_danger.mean.unwrap();
        assert!(a > b, "{a} > {b}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_aggregator_killed_and_restarted_counts_every_run_once() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    // The robots' agents listen for each other through the test's own router-like session.
    let client = {
        let args = fleet_edge::ZenohArgs::loopback(Some(port), &[]);
        zenoh::open(args.to_config().unwrap()).await.unwrap()
    };
    let agg_port = free_port();
    let spawn_aggregator = |dir: &Path| {
        Proc::spawn(
            "fleet-aggregator",
            Command::new(bin("fleet-aggregator"))
                .args([
                    "run",
                    "--name",
                    "main",
                    "--listen",
                    &format!("tcp/127.0.0.1:{agg_port}"),
                ])
                .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
                .args(["--no-multicast-scouting", "--resync", "1"])
                .arg("--archive")
                .arg(dir.join("archive"))
                .env("RUST_LOG", "info"),
            &dir.join("aggregator.log"),
        )
    };
    let mut agg = spawn_aggregator(dir.path());
    wait_alive(&client, "fleet/aggregators/main/alive").await;
    let mut agents = Vec::new();
    for i in 0..2 {
        let robot = format!("robot{}", i + 1);
        agents.push(agent(port, dir.path(), &robot, ["rpp", "apf"][i]));
        wait_alive(&client, &format!("fleet/robots/{robot}/alive")).await;
    }
    let mut fleet = sim(port, dir.path(), 2, 3);
    // Kill the aggregator once the first run is in, mid-session.
    wait_runs(&client, 1, Duration::from_secs(120)).await;
    agg.signal_and_wait(Signal::SIGKILL);
    // Restart it a while later; runs finished meanwhile come from the agents' spools.
    tokio::time::sleep(Duration::from_secs(5)).await;
    let _agg = spawn_aggregator(dir.path());
    let status = tokio::task::spawn_blocking(move || fleet.child.wait())
        .await
        .unwrap()
        .unwrap();
    assert!(status.success(), "{}", show_logs(dir.path()));
    let s = wait_runs(&client, 6, Duration::from_secs(30)).await;
    assert_eq!(s.runs, 6, "every run once: {}", show_logs(dir.path()));
    let per_planner: Vec<u64> = s.planners.iter().map(|p| p.runs).collect();
    assert_eq!(per_planner, vec![3, 3]);
    // The file the crash left was recovered at the restart, and every file reads back whole.
    let files = fleet_aggregator::archive::files_in(&dir.path().join("archive")).unwrap();
    assert!(files.len() >= 2, "{files:?}");
    let mut archived = std::collections::BTreeSet::new();
    for f in &files[..files.len() - 1] {
        assert!(
            fleet_aggregator::archive::is_finished(f).unwrap(),
            "{}",
            f.display()
        );
        let c = fleet_aggregator::archive::read_archive(f).unwrap();
        assert_eq!(c.error, None);
        archived.extend(c.reports.into_iter().map(|r| (r.robot, r.run_id)));
    }
    assert!(
        !archived.is_empty(),
        "runs acknowledged before the crash are in its file"
    );
    drop(agents);
}
