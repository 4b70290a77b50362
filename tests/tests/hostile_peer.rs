//! A hostile or careless peer against a real `fleet-aggregator` process over Zenoh on
//! loopback: a report too large, finite but absurd values, a message larger than the
//! aggregator takes, a query of a hundred thousand items, heavy queries in a loop. None of
//! them costs an honest run, an answer to another client, or the aggregator's stop.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use fleet_proto::report::RunReport;
use fleet_proto::stats::FleetStats;
use fleet_tests::{
    acknowledgements, bin, free_port, put, put_report, run_report, show_logs, wait_alive,
    wait_status, Proc,
};
use nix::sys::signal::Signal;

fn aggregator(dir: &Path, port: u16) -> Proc {
    Proc::spawn(
        "aggregator",
        Command::new(bin("fleet-aggregator"))
            .args(["run", "--name", "agg"])
            .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
            .args(["--no-multicast-scouting", "--resync", "3600"])
            .arg("--archive")
            .arg(dir.join("archive"))
            .env("RUST_LOG", "info"),
        &dir.join("aggregator.log"),
    )
}

async fn client(port: u16) -> zenoh::Session {
    fleet_edge::ZenohArgs::loopback(None, &[port])
        .open()
        .await
        .expect("session")
}

/// `fleet-aggregator stats --format json` against `port`.
fn stats_command(port: u16) -> Result<FleetStats, String> {
    let out = Command::new(bin("fleet-aggregator"))
        .args(["stats", "--format", "json", "--timeout", "3"])
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .arg("--no-multicast-scouting")
        .output()
        .expect("fleet-aggregator stats runs");
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).into_owned());
    }
    serde_json::from_slice(&out.stdout).map_err(|e| e.to_string())
}

/// Waits until the acknowledgements of `runs` (of robot `bot1`) have all come.
fn wait_acks(acks: &flume::Receiver<String>, runs: &[&str], dir: &Path) {
    let mut want: std::collections::BTreeSet<String> = runs
        .iter()
        .map(|r| format!("fleet/robots/bot1/runs/{r}/ack"))
        .collect();
    let deadline = Instant::now() + Duration::from_secs(20);
    while !want.is_empty() && Instant::now() < deadline {
        if let Ok(key) = acks.recv_timeout(Duration::from_millis(200)) {
            want.remove(&key);
        }
    }
    assert!(
        want.is_empty(),
        "never acknowledged: {want:?}\n{}",
        show_logs(dir)
    );
}

/// A report too large, reports with finite but absurd values, and a message larger than
/// the aggregator takes in come between honest reports. The bad ones are refused and
/// counted; every honest one is archived and acknowledged, the statistics are those of the
/// honest runs alone, and they read back after a restart.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_reports_are_refused_and_never_cost_the_honest_ones() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut agg = aggregator(dir.path(), port);
    let honest = client(port).await;
    wait_alive(&honest, "fleet/aggregators/agg/alive").await;
    let (_sub, acks) = acknowledgements(&honest).await;

    put_report(&honest, &run_report("bot1", "h1", "dwa", 10.0)).await;
    // 300 KiB of valid JSON: beyond the report's bound, within what Zenoh carries.
    let mut huge = run_report("bot1", "huge", "dwa", 10.0);
    huge.reason = "x".repeat(300 * 1024);
    put_report(&honest, &huge).await;
    // Finite values that would overflow the sums of squares or mean nothing.
    let mut overflow = run_report("bot1", "overflow", "dwa", 10.0);
    overflow.metrics.travel_time = Some(1e200);
    put_report(&honest, &overflow).await;
    let mut danger = run_report("bot1", "danger", "dwa", 10.0);
    danger.metrics.time_in_danger = Some(5000.0);
    put_report(&honest, &danger).await;
    let mut escape = run_report("bot1", "escape", "dwa\u{1b}]0;pwned\u{7}", 10.0);
    escape.reason = "reached".into();
    put_report(&honest, &escape).await;
    put_report(&honest, &run_report("bot1", "h2", "dwa", 14.0)).await;
    wait_acks(&acks, &["h1", "h2"], dir.path());
    let s = wait_status(&honest, "agg", Duration::from_secs(10), |s| {
        s["rejected"]["report"] == 4
    })
    .await;
    assert_eq!(s["rejected"]["report"], 4, "{s}");
    assert_eq!(s["runs"], 2, "{s}");

    // A message larger than the aggregator takes in (8 MiB), from a session of its own; an
    // honest report after it still arrives.
    let hostile = client(port).await;
    put(
        &hostile,
        "fleet/robots/bot1/runs/giant/report",
        vec![b' '; 8 << 20],
    )
    .await;
    put_report(&honest, &run_report("bot1", "h3", "rpp", 12.0)).await;
    wait_acks(&acks, &["h3"], dir.path());

    // The statistics are the honest runs': dwa 10 s and 14 s, rpp 12 s.
    let stats = stats_command(port).unwrap_or_else(|e| panic!("{e}\n{}", show_logs(dir.path())));
    assert_eq!(stats.runs, 3);
    let dwa = stats
        .planners
        .iter()
        .find(|p| p.planner == "dwa")
        .expect("dwa");
    assert_eq!(dwa.metrics.travel_time.mean, Some(12.0));
    // Two values 10 and 14: std = sqrt(8) = 2.828..., never null.
    let std = dwa.metrics.travel_time.std.expect("a std");
    assert!((std - 8f64.sqrt()).abs() < 1e-12, "{std}");

    // After a restart the same three runs, no more.
    let status = agg.signal_and_wait(Signal::SIGTERM);
    assert!(status.success(), "{status}\n{}", show_logs(dir.path()));
    let mut agg = aggregator(dir.path(), port);
    wait_alive(&honest, "fleet/aggregators/agg/alive").await;
    let stats = stats_command(port).unwrap_or_else(|e| panic!("{e}\n{}", show_logs(dir.path())));
    assert_eq!(stats.runs, 3, "{}", show_logs(dir.path()));
    assert!(agg.signal_and_wait(Signal::SIGTERM).success());
    let export = dir.path().join("runs.csv");
    let out = Command::new(bin("fleet-aggregator"))
        .arg("export")
        .arg(dir.path().join("archive"))
        .arg("--runs")
        .arg(&export)
        .output()
        .expect("export runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows = std::fs::read_to_string(&export).expect("runs.csv");
    assert_eq!(rows.lines().count(), 1 + 3, "{rows}");
}

/// A query of 120 000 task names (1.6 MB), and the heaviest comparison the bounds allow, in a
/// loop from a hostile client: each gets its answer or an error, another client's statistics
/// are answered meanwhile, reports are acknowledged meanwhile, and SIGTERM stops the
/// aggregator while they run.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heavy_queries_never_hold_the_others_or_the_stop() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut agg = aggregator(dir.path(), port);
    let honest = client(port).await;
    wait_alive(&honest, "fleet/aggregators/agg/alive").await;
    let (_sub, acks) = acknowledgements(&honest).await;
    // 70 planners on 30 tasks: a comparison of every planner with the baseline.
    let mut names = Vec::new();
    for p in 0..70 {
        for t in 0..30 {
            let mut r: RunReport = run_report(
                "bot1",
                &format!("p{p}t{t}"),
                &format!("planner{p:02}"),
                10.0 + t as f64,
            );
            r.task = Some(format!("map/{t}"));
            put_report(&honest, &r).await;
            names.push(r.run_id);
        }
    }
    let s = wait_status(&honest, "agg", Duration::from_secs(60), |s| {
        s["runs"] == 2100
    })
    .await;
    assert_eq!(s["runs"], 2100, "{s}");

    // The oversized query: an error that says why.
    let tasks: Vec<String> = (0..120_000).map(|k| format!("map/{k:07}")).collect();
    let selector = format!("fleet/stats?task={}", tasks.join(","));
    assert!(selector.len() > 1_000_000);
    let replies = honest
        .get(selector)
        .timeout(Duration::from_secs(10))
        .await
        .expect("query");
    let reply = replies.recv_async().await.expect("a reply");
    let err = reply.result().expect_err("an error reply");
    let why = String::from_utf8_lossy(&err.payload().to_bytes()).into_owned();
    assert!(why.contains("at most 65536"), "{why}");

    // Heavy queries in a loop beside the honest client.
    let hostile = client(port).await;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stopped = stop.clone();
    let heavy = tokio::spawn(async move {
        while !stopped.load(std::sync::atomic::Ordering::Relaxed) {
            for selector in [
                "fleet/compare?baseline=planner00",
                "fleet/stats?group_by=robot,task",
            ] {
                if let Ok(replies) = hostile.get(selector).timeout(Duration::from_secs(10)).await {
                    while replies.recv_async().await.is_ok() {}
                }
            }
        }
        let _ = hostile.close().await;
    });
    let compare = honest
        .get("fleet/compare?baseline=planner00")
        .timeout(Duration::from_secs(10))
        .await
        .expect("query");
    let reply = compare.recv_async().await.expect("a comparison");
    let c: fleet_proto::compare::Comparison =
        serde_json::from_slice(&reply.result().expect("an answer").payload().to_bytes())
            .expect("a comparison");
    assert_eq!(c.planners_left_out, 69 - 64);
    for k in 0..5 {
        let stats =
            stats_command(port).unwrap_or_else(|e| panic!("{e}\n{}", show_logs(dir.path())));
        assert_eq!(stats.runs, 2100 + k);
        let r = run_report("bot1", &format!("during{k}"), "planner00", 10.0);
        put_report(&honest, &r).await;
        wait_acks(&acks, &[&r.run_id], dir.path());
    }
    let before = Instant::now();
    let status = agg.signal_and_wait(Signal::SIGTERM);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = heavy.await;
    let _ = honest.close().await;
    assert!(status.success(), "{status}\n{}", show_logs(dir.path()));
    // Not a timing assertion: a stop that waited on queries would take their whole loop.
    assert!(
        before.elapsed() < Duration::from_secs(20),
        "{:?}",
        before.elapsed()
    );
    assert_eq!(names.len(), 2100);
}
