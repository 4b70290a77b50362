//! The collector with its real archive under load, over Zenoh on loopback in this process: a
//! flood of live records through small queues must not stop reports from being archived and
//! acknowledged, nor the status from answering.

use std::collections::BTreeSet;
use std::sync::Arc;
use std::time::{Duration, Instant};

use fleet_aggregator::archive::{Archive, ArchiveConfig};
use fleet_aggregator::collect::{self, CollectorOptions, Sink};
use fleet_edge::ZenohArgs;
use fleet_proto::report::{Record, RunReport, SampleBatch};
use tokio::sync::oneshot;

/// Runs whose reports are offered during the flood.
const RUNS: u64 = 100;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

fn batch(robot: &str, run_id: &str, seq: u64, n: usize) -> SampleBatch {
    SampleBatch {
        robot: robot.into(),
        run_id: run_id.into(),
        map: None,
        seq,
        records: (0..n)
            .map(|k| Record {
                people: Vec::new(),
                t: 100.0 + k as f64,
                x: k as f64,
                y: 0.0,
                theta: 0.0,
                v: 0.5,
                omega: 0.0,
                d: Some(1.0),
                c: None,
            })
            .collect(),
        dropped: 0,
        wall_offset: None,
    }
}

fn report(robot: &str, run_id: &str) -> RunReport {
    RunReport::builder(robot, run_id, "dwa")
        .times(100.0, 110.0)
        .records(2)
        .build()
}

async fn status(session: &zenoh::Session) -> Option<serde_json::Value> {
    let replies = session
        .get("fleet/aggregators/flood/status")
        .timeout(Duration::from_secs(2))
        .await
        .ok()?;
    let reply = tokio::time::timeout(Duration::from_secs(2), replies.recv_async())
        .await
        .ok()?
        .ok()?;
    serde_json::from_slice(&reply.result().ok()?.payload().to_bytes()).ok()
}

/// Small queues on both sides (the collector's and the archive's), 10k batches of live records
/// flooding in, and reports offered meanwhile (again and again, as an agent's spool would):
/// the archive's durability results never wait on the collector's full queue while the
/// collector waits on the archive's, so every report is acknowledged within 10 s and the
/// status answers throughout.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_live_records_through_small_queues_does_not_stop_acknowledgements() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = ArchiveConfig::new(dir.path(), "flood");
    config.capacity = 2;
    config.flush_interval = Duration::from_millis(100);
    let archive = Arc::new(Archive::start(config).unwrap());
    let port = free_port();
    let session = ZenohArgs::loopback(Some(port), &[]).open().await.unwrap();
    let mut options = CollectorOptions::new("flood");
    options.queue_capacity = 2;
    options.resync_period = Duration::from_secs(3600);
    let (stop, stopped) = oneshot::channel::<()>();
    let sink = archive.clone() as Arc<dyn Sink>;
    let task = tokio::spawn(collect::run(session, options, Some(sink), async {
        let _ = stopped.await;
    }));

    let client = ZenohArgs::loopback(None, &[port]).open().await.unwrap();
    for _ in 0..600 {
        let alive = client
            .liveliness()
            .get("fleet/aggregators/flood/alive")
            .await
            .unwrap();
        if alive.recv_async().await.is_ok() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let (ack_tx, acks) = flume::unbounded::<String>();
    let _acks = client
        .declare_subscriber("fleet/robots/*/runs/*/ack")
        .callback(move |s| {
            let _ = ack_tx.send(s.key_expr().to_string());
        })
        .await
        .unwrap();

    // The flood, from two publishers at once.
    let mut flood = Vec::new();
    for p in 0..2 {
        let client = client.clone();
        flood.push(tokio::spawn(async move {
            let key = format!("fleet/robots/flooder/runs/f{p}/samples");
            for seq in 0..5_000u64 {
                let payload = serde_json::to_vec(&batch("flooder", &format!("f{p}"), seq, 50))
                    .unwrap_or_default();
                let _ = client.put(&key, payload).await;
                if seq % 64 == 0 {
                    tokio::task::yield_now().await;
                }
            }
        }));
    }

    // Reports offered meanwhile until acknowledged, as a spool offers them.
    let wanted: BTreeSet<String> = (0..RUNS)
        .map(|k| format!("fleet/robots/bot{k}/runs/r{k}/ack"))
        .collect();
    let mut acked = BTreeSet::new();
    let start = Instant::now();
    while acked != wanted && start.elapsed() < Duration::from_secs(10) {
        for k in 0..RUNS {
            let key = format!("fleet/robots/bot{k}/runs/r{k}/ack");
            if acked.contains(&key) {
                continue;
            }
            let r = report(&format!("bot{k}"), &format!("r{k}"));
            let _ = client
                .put(
                    format!("fleet/robots/bot{k}/runs/r{k}/report"),
                    serde_json::to_vec(&r).unwrap(),
                )
                .await;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
        acked.extend(acks.try_iter());
    }
    let took = start.elapsed();
    let answer = status(&client).await;
    assert_eq!(
        acked, wanted,
        "acknowledged within {took:?}; status {answer:?}"
    );
    assert!(answer.is_some(), "the status answers");
    for f in flood {
        let _ = f.await;
    }
    let answer = status(&client).await.expect("the status answers");
    assert_eq!(answer["runs"], RUNS, "{answer}");
    let _ = stop.send(());
    let shared = tokio::time::timeout(Duration::from_secs(20), task)
        .await
        .expect("the collector stops")
        .unwrap()
        .unwrap();
    assert_eq!(shared.index().len(), RUNS as usize);
    tokio::task::block_in_place(|| archive.finish(None)).unwrap();
}

/// Robots' liveliness tokens churning (500 robots up and down within a second, as a restart
/// of a fleet or an intruder's churn would make them) cost a few queries of the spools, not
/// one each: at most one resync in flight and one start every `resync::MIN_GAP`. A spool
/// that is there still answers, and its report is collected.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_token_churn_costs_a_few_resyncs_not_one_each() {
    let port = free_port();
    let session = ZenohArgs::loopback(Some(port), &[]).open().await.unwrap();
    let mut options = CollectorOptions::new("churn");
    options.resync_period = Duration::from_secs(3600);
    options.query_timeout = Duration::from_millis(500);
    let (stop, stopped) = oneshot::channel::<()>();
    let task = tokio::spawn(collect::run(session, options, None, async {
        let _ = stopped.await;
    }));

    let client = ZenohArgs::loopback(None, &[port]).open().await.unwrap();
    // A spool that counts the queries it gets, and answers with one report.
    let queries = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let spooled = serde_json::to_vec(&report("keeper", "k-1")).unwrap();
    let _spool = {
        let queries = queries.clone();
        client
            .declare_queryable("fleet/robots/keeper/runs/**")
            .callback(move |q| {
                queries.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let payload = spooled.clone();
                tokio::spawn(async move {
                    let _ = q
                        .reply("fleet/robots/keeper/runs/k-1/report", payload)
                        .await;
                });
            })
            .await
            .unwrap()
    };
    for _ in 0..600 {
        let alive = client
            .liveliness()
            .get("fleet/aggregators/churn/alive")
            .await
            .unwrap();
        if alive.recv_async().await.is_ok() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let start = Instant::now();
    let mut tokens = Vec::new();
    for k in 0..500 {
        let token = client
            .liveliness()
            .declare_token(format!("fleet/robots/churn{k}/alive"))
            .await
            .unwrap();
        tokens.push(token);
        if k % 2 == 1 {
            // Every other robot leaves again at once.
            if let Some(t) = tokens.pop() {
                t.undeclare().await.unwrap();
            }
        }
    }
    // Let the last due resync happen.
    tokio::time::sleep(fleet_aggregator::resync::MIN_GAP * 2).await;
    let elapsed = start.elapsed().as_secs_f64();
    let n = queries.load(std::sync::atomic::Ordering::Relaxed);
    // The one at start, then one per gap at most while the churn lasted, plus the last due.
    let most = 2 + (elapsed / fleet_aggregator::resync::MIN_GAP.as_secs_f64()).ceil() as u64;
    eprintln!("{n} resyncs in {elapsed:.1} s");
    assert!(n >= 1, "the spool is asked");
    assert!(n <= most, "{n} resyncs in {elapsed:.1} s (at most {most})");
    let collected = status_of(&client, "churn").await;
    assert_eq!(
        collected["runs"], 1,
        "the spooled report is collected: {collected}"
    );
    let _ = stop.send(());
    task.await.unwrap().unwrap();
}

async fn status_of(session: &zenoh::Session, name: &str) -> serde_json::Value {
    let replies = session
        .get(format!("fleet/aggregators/{name}/status"))
        .timeout(Duration::from_secs(2))
        .await
        .unwrap();
    let reply = replies.recv_async().await.expect("a status");
    serde_json::from_slice(&reply.result().expect("status").payload().to_bytes()).unwrap()
}
