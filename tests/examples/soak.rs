//! A soak of the aggregator: a `fleet-aggregator run` process fed for a while (10 minutes by
//! default) with what 50 robots' agents send at robot rates (a batch of 5 live records every
//! 250 ms per robot, a run report every 30 s, each report offered again every 5 s until it is
//! acknowledged, as the agents' spools do), while one hostile peer sends the heaviest queries
//! the bounds allow in a loop (grouped statistics by robot and task filtered on 256 task names,
//! the comparison, a query beyond the size bound). Every 30 s it prints the aggregator's
//! resident memory and its queue figures; at the end the acknowledgements' latency (from a
//! report's first publication to its acknowledgement), whether memory stayed flat and whether
//! anything was lost.
//!
//! ```sh
//! cargo build --release -p fleet-aggregator
//! cargo run --release -p fleet-tests --example soak -- [MINUTES] [ROBOTS]
//! ```

use std::collections::BTreeMap;
use std::process::Command;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use fleet_proto::report::{Record, RunReport, SampleBatch};
use fleet_tests::{aggregator_status, bin, free_port, run_report, wait_alive, Proc};

const BATCH_PERIOD: Duration = Duration::from_millis(250);
const RECORDS_PER_BATCH: usize = 5;
const RUN_LENGTH: Duration = Duration::from_secs(30);
const REOFFER: Duration = Duration::from_secs(5);

fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

fn batch(robot: &str, run_id: &str, seq: u64) -> SampleBatch {
    SampleBatch {
        robot: robot.into(),
        run_id: run_id.into(),
        map: None,
        seq,
        records: (0..RECORDS_PER_BATCH)
            .map(|k| {
                let t = seq as f64 * 0.25 + k as f64 * 0.05;
                Record {
                    people: Vec::new(),
                    t,
                    x: 0.1 * t,
                    y: 0.0,
                    theta: 0.0,
                    v: 0.5,
                    omega: 0.0,
                    d: Some(1.0),
                    c: Some(0.002),
                }
            })
            .collect(),
        dropped: 0,
        wall_offset: None,
    }
}

/// One robot's agent: live records of its run, then the run's report, offered until it is
/// acknowledged; counts what it sent.
async fn robot(
    session: zenoh::Session,
    name: String,
    until: Instant,
    unacked: Arc<Mutex<BTreeMap<String, RunReport>>>,
    sent_at: Arc<Mutex<BTreeMap<String, Instant>>>,
    sent: Arc<(AtomicU64, AtomicU64, AtomicU64)>,
) {
    let mut run = 0_u64;
    while Instant::now() < until {
        let run_id = format!("{name}-{run}");
        let key = format!("fleet/robots/{name}/runs/{run_id}/samples");
        let started = Instant::now();
        let mut seq = 0;
        let mut tick = tokio::time::interval(BATCH_PERIOD);
        while started.elapsed() < RUN_LENGTH && Instant::now() < until {
            tick.tick().await;
            let payload = serde_json::to_vec(&batch(&name, &run_id, seq)).unwrap_or_default();
            if session.put(&key, payload).await.is_ok() {
                sent.1.fetch_add(1, Ordering::Relaxed);
                sent.2
                    .fetch_add(RECORDS_PER_BATCH as u64, Ordering::Relaxed);
            }
            seq += 1;
        }
        let report = run_report(&name, &run_id, "dwa", started.elapsed().as_secs_f64());
        unacked
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(run_id.clone(), report.clone());
        sent_at
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(run_id, Instant::now());
        fleet_tests::put_report(&session, &report).await;
        sent.0.fetch_add(1, Ordering::Relaxed);
        run += 1;
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let minutes: f64 = args.next().map(|a| a.parse()).transpose()?.unwrap_or(10.0);
    let robots: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(50);
    let dir = tempfile::tempdir()?;
    let port = free_port();
    let mut cmd = Command::new(bin("fleet-aggregator"));
    cmd.args([
        "run",
        "--name",
        "soak",
        "--resync",
        "3600",
        "--no-multicast-scouting",
    ])
    .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
    .arg("--archive")
    .arg(dir.path().join("archive"));
    let agg = Proc::spawn("soak", &mut cmd, &dir.path().join("soak.log"));
    let pid = agg.pid();
    let session = fleet_edge::ZenohArgs::loopback(None, &[port])
        .open()
        .await?;
    wait_alive(&session, "fleet/aggregators/soak/alive").await;

    // Acknowledgements take reports off the robots' spools.
    let unacked: Arc<Mutex<BTreeMap<String, RunReport>>> = Arc::default();
    let sent_at: Arc<Mutex<BTreeMap<String, Instant>>> = Arc::default();
    let latencies: Arc<Mutex<Vec<f64>>> = Arc::default();
    let _acks = {
        let (unacked, sent_at, latencies) = (unacked.clone(), sent_at.clone(), latencies.clone());
        session
            .declare_subscriber("fleet/robots/*/runs/*/ack")
            .callback(move |s| {
                let key = s.key_expr().as_str();
                if let Some(run_id) = key.rsplit('/').nth(1) {
                    unacked
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .remove(run_id);
                    let first = sent_at
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .remove(run_id);
                    if let Some(at) = first {
                        latencies
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .push(at.elapsed().as_secs_f64());
                    }
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?
    };
    let sent: Arc<(AtomicU64, AtomicU64, AtomicU64)> = Arc::default();
    let until = Instant::now() + Duration::from_secs_f64(minutes * 60.0);
    let mut tasks = Vec::new();
    for k in 0..robots {
        tasks.push(tokio::spawn(robot(
            session.clone(),
            format!("soak{k:03}"),
            until,
            unacked.clone(),
            sent_at.clone(),
            sent.clone(),
        )));
    }
    // The hostile peer, on a session of its own: the worst queries allowed, in a loop.
    let hostile_queries = Arc::new(AtomicU64::new(0));
    let hostile = {
        let peer = fleet_edge::ZenohArgs::loopback(None, &[port])
            .open()
            .await?;
        let count = hostile_queries.clone();
        let tasks: Vec<String> = (0..fleet_proto::stats::MAX_QUERY_VALUES)
            .map(|k| format!("{k:064}"))
            .collect();
        let selectors = [
            format!("fleet/stats?group_by=robot,task;task={}", tasks.join(",")),
            "fleet/stats?group_by=robot,task".to_owned(),
            "fleet/compare?baseline=dwa".to_owned(),
            format!("fleet/stats?task={}", "x,".repeat(40_000)),
        ];
        tokio::spawn(async move {
            while Instant::now() < until {
                for selector in &selectors {
                    if let Ok(replies) = peer
                        .get(selector.as_str())
                        .timeout(Duration::from_secs(10))
                        .await
                    {
                        while replies.recv_async().await.is_ok() {}
                    }
                    count.fetch_add(1, Ordering::Relaxed);
                }
            }
            let _ = peer.close().await;
        })
    };
    // The spools' offers again, every 5 s.
    let reoffer = {
        let (session, unacked) = (session.clone(), unacked.clone());
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(REOFFER);
            loop {
                tick.tick().await;
                let waiting: Vec<RunReport> = unacked
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .values()
                    .cloned()
                    .collect();
                for r in &waiting {
                    fleet_tests::put_report(&session, r).await;
                }
            }
        })
    };

    println!("soak: {robots} robots for {minutes} min into fleet-aggregator (pid {pid})");
    println!(
        "{:>6}  {:>9}  {:>7}  {:>8}  {:>10}  {:>6}  {:>9}",
        "t (s)", "RSS (MB)", "runs", "acked", "samples", "lost", "overflows"
    );
    let start = Instant::now();
    let mut rss = Vec::new();
    let mut tick = tokio::time::interval(Duration::from_secs(30));
    loop {
        tick.tick().await;
        let s = aggregator_status(&session, "soak").await;
        let mb = rss_kib(pid).unwrap_or(0) as f64 / 1024.0;
        rss.push(mb);
        println!(
            "{:>6.0}  {:>9.1}  {:>7}  {:>8}  {:>10}  {:>6}  {:>9}",
            start.elapsed().as_secs_f64(),
            mb,
            s["runs"].as_u64().unwrap_or(0),
            s["acknowledged"].as_u64().unwrap_or(0),
            s["samples"].as_u64().unwrap_or(0),
            s["sample_batches_lost"].as_u64().unwrap_or(0),
            s["queue_overflows"].as_u64().unwrap_or(0)
        );
        if Instant::now() > until {
            break;
        }
    }
    for t in tasks {
        t.await?;
    }
    hostile.await?;
    // The last reports' acknowledgements.
    let deadline = Instant::now() + Duration::from_secs(20);
    while !unacked.lock().unwrap_or_else(|e| e.into_inner()).is_empty() && Instant::now() < deadline
    {
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    reoffer.abort();
    let s = aggregator_status(&session, "soak").await;
    let (reports, batches, records) = (
        sent.0.load(Ordering::Relaxed),
        sent.1.load(Ordering::Relaxed),
        sent.2.load(Ordering::Relaxed),
    );
    let waiting = unacked.lock().unwrap_or_else(|e| e.into_inner()).len();
    println!("sent: {reports} reports, {batches} batches, {records} live records");
    let mut lat = latencies.lock().unwrap_or_else(|e| e.into_inner()).clone();
    lat.sort_by(f64::total_cmp);
    let at = |q: f64| {
        lat.get(((lat.len() as f64 - 1.0) * q).round() as usize)
            .copied()
    };
    println!(
        "acknowledgement latency over {} reports: p50 {:.3} s, p99 {:.3} s, max {:.3} s; {} hostile queries",
        lat.len(),
        at(0.5).unwrap_or(f64::NAN),
        at(0.99).unwrap_or(f64::NAN),
        lat.last().copied().unwrap_or(f64::NAN),
        hostile_queries.load(Ordering::Relaxed)
    );
    println!("aggregator: {s}");
    // Flat: the last sample within 20% of the one a minute in (after warm-up).
    let (early, last) = (
        rss.get(2).or(rss.first()).copied().unwrap_or(0.0),
        rss.last().copied().unwrap_or(0.0),
    );
    let flat = last <= early * 1.2 + 2.0;
    let nothing_lost = s["runs"].as_u64() == Some(reports)
        && waiting == 0
        && s["samples"].as_u64() == Some(records)
        && s["sample_batches_lost"].as_u64() == Some(0);
    println!(
        "memory: {early:.1} MB a minute in, {last:.1} MB at the end: {}",
        if flat { "flat" } else { "GROWING" }
    );
    println!(
        "runs: {} of {reports} collected, {waiting} unacknowledged; live records: {} of {records}: {}",
        s["runs"],
        s["samples"],
        if nothing_lost { "nothing lost" } else { "LOSS" }
    );
    if flat && nothing_lost {
        Ok(())
    } else {
        anyhow::bail!("the soak failed")
    }
}
