//! The aggregator's intake against bad and foreign input, and its secure deployment: real
//! Zenoh sessions on loopback, the collector in this process.

use std::sync::Arc;
use std::time::Duration;

use fleet_aggregator::collect::{self, CollectorOptions, Shared};
use fleet_edge::ZenohArgs;
use fleet_tests::{free_port, put, run_report, wait_alive};
use tokio::sync::oneshot;

struct Running {
    stop: oneshot::Sender<()>,
    task: tokio::task::JoinHandle<anyhow::Result<Arc<Shared>>>,
}

async fn start(args: ZenohArgs) -> Running {
    let session = args.open().await.expect("aggregator session");
    let (stop, rx) = oneshot::channel();
    let mut options = CollectorOptions::new("test");
    options.resync_period = Duration::from_secs(3600);
    let task = tokio::spawn(async move {
        collect::run(session, options, None, async {
            let _ = rx.await;
        })
        .await
    });
    Running { stop, task }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_and_foreign_messages_are_counted_and_ignored() {
    let port = free_port();
    let agg = start(ZenohArgs::loopback(Some(port), &[])).await;
    let client = ZenohArgs::loopback(None, &[port]).open().await.unwrap();
    wait_alive(&client, "fleet/aggregators/test/alive").await;
    // A publisher that matches before the first put.
    let probe = client
        .declare_publisher("fleet/robots/x/runs/y/report")
        .await
        .unwrap();
    while !probe.matching_status().await.unwrap().matching() {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }

    put(
        &client,
        "fleet/robots/bot1/runs/r1/report",
        b"not json".to_vec(),
    )
    .await;
    put(
        &client,
        "fleet/robots/bot1/runs/r2/report",
        br#"{"robot": "bot1"}"#.to_vec(),
    )
    .await;
    // A valid report whose key names another run.
    let r = run_report("bot1", "r3", "dwa", 10.0);
    put(
        &client,
        "fleet/robots/bot1/runs/other/report",
        serde_json::to_vec(&r).unwrap(),
    )
    .await;
    put(
        &client,
        "fleet/robots/bot1/runs/r4/samples",
        b"\x00\x01".to_vec(),
    )
    .await;
    // A robot and a planner nobody announced: accepted.
    let stranger = run_report("stranger", "r5", "teb", 10.0);
    put(
        &client,
        "fleet/robots/stranger/runs/r5/report",
        serde_json::to_vec(&stranger).unwrap(),
    )
    .await;
    // The same report again: counted once.
    put(
        &client,
        "fleet/robots/stranger/runs/r5/report",
        serde_json::to_vec(&stranger).unwrap(),
    )
    .await;

    let mut status = serde_json::Value::Null;
    for _ in 0..100 {
        let replies = client.get("fleet/aggregators/test/status").await.unwrap();
        if let Ok(reply) = replies.recv_async().await {
            status = serde_json::from_slice(&reply.result().unwrap().payload().to_bytes()).unwrap();
            if status["duplicate_reports"] == 1 {
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(status["runs"], 1, "{status}");
    assert_eq!(status["duplicate_reports"], 1, "{status}");
    assert_eq!(status["rejected"]["report"], 3, "{status}");
    assert_eq!(status["rejected"]["samples"], 1, "{status}");

    let replies = client.get("fleet/stats").await.unwrap();
    let reply = replies.recv_async().await.unwrap();
    let stats: fleet_proto::stats::FleetStats =
        serde_json::from_slice(&reply.result().unwrap().payload().to_bytes()).unwrap();
    assert_eq!(stats.runs, 1);
    assert_eq!(stats.planners[0].planner, "teb");
    // A bad filter is an error reply, not a crash.
    let replies = client.get("fleet/stats?outcome=exploded").await.unwrap();
    let reply = replies.recv_async().await.unwrap();
    assert!(reply.result().is_err());
    let _ = agg.stop.send(());
    let shared = agg.task.await.unwrap().unwrap();
    assert_eq!(shared.index().len(), 1);
}

/// A Zenoh configuration that listens with user/password authentication.
fn secure_config(dir: &std::path::Path, port: u16) -> std::path::PathBuf {
    let credentials = dir.join("credentials.txt");
    std::fs::write(&credentials, "fleet-agent:s3cret\n").unwrap();
    let config = format!(
        r#"{{
  mode: "peer",
  listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},
  scouting: {{ multicast: {{ enabled: false }} }},
  transport: {{ auth: {{ usrpwd: {{ user: "fleet-agent", password: "s3cret",
                                   dictionary_file: "{}" }} }} }},
}}"#,
        credentials.display()
    );
    let path = dir.join("aggregator.json5");
    std::fs::write(&path, config).unwrap();
    path
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_credentials_a_client_neither_publishes_nor_reads() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let agg = start(ZenohArgs {
        config: Some(secure_config(dir.path(), port)),
        ..ZenohArgs::default()
    })
    .await;

    // With the credentials: a report gets in and statistics come out.
    let good_config = dir.path().join("agent.json5");
    std::fs::write(
        &good_config,
        r#"{ mode: "peer", scouting: { multicast: { enabled: false } },
             transport: { auth: { usrpwd: { user: "fleet-agent", password: "s3cret" } } } }"#,
    )
    .unwrap();
    let good = ZenohArgs {
        config: Some(good_config),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohArgs::default()
    }
    .open()
    .await
    .unwrap();
    wait_alive(&good, "fleet/aggregators/test/alive").await;
    let probe = good
        .declare_publisher("fleet/robots/a/runs/b/report")
        .await
        .unwrap();
    while !probe.matching_status().await.unwrap().matching() {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    put(
        &good,
        "fleet/robots/a/runs/b/report",
        serde_json::to_vec(&run_report("a", "b", "dwa", 10.0)).unwrap(),
    )
    .await;

    // Without: the link is refused, nothing it puts arrives, no query is answered.
    let bad = ZenohArgs::loopback(None, &[port]).open().await;
    if let Ok(bad) = bad {
        bad.put(
            "fleet/robots/c/runs/d/report",
            serde_json::to_vec(&run_report("c", "d", "dwa", 10.0)).unwrap(),
        )
        .await
        .unwrap();
        let replies = bad
            .get("fleet/stats")
            .timeout(Duration::from_secs(1))
            .await
            .unwrap();
        assert!(
            replies.recv_async().await.is_err(),
            "no answer without credentials"
        );
        let alive = bad
            .liveliness()
            .get("fleet/aggregators/test/alive")
            .await
            .unwrap();
        assert!(
            alive.recv_async().await.is_err(),
            "nothing seen without credentials"
        );
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let replies = good.get("fleet/stats").await.unwrap();
    let reply = replies.recv_async().await.unwrap();
    let stats: fleet_proto::stats::FleetStats =
        serde_json::from_slice(&reply.result().unwrap().payload().to_bytes()).unwrap();
    assert_eq!(stats.runs, 1, "only the authenticated report counts");
    let _ = agg.stop.send(());
    let _ = agg.task.await;
}
