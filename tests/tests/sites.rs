//! Two sites joined by one link: a Zenoh router per site (opened here in-process, as `zenohd`
//! would run), real agents behind one, the aggregator process behind the other, and the link
//! between the routers running through a TCP relay that the test cuts. Runs that finish while
//! the link is down are not lost and not counted twice: they arrive once the link is back.

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use fleet_tests::{bin, drive_one_run, free_port, show_logs, wait_alive, wait_status, Proc};
use tokio::net::{TcpListener, TcpStream};

/// A TCP relay from a local port to `target` that can be cut: while cut, every connection
/// through it is closed and new ones are closed as soon as they come.
struct Relay {
    cut: Arc<AtomicBool>,
    generation: tokio::sync::watch::Sender<u64>,
}

impl Relay {
    async fn start(listen: u16, target: u16) -> Relay {
        let listener = TcpListener::bind(("127.0.0.1", listen)).await.unwrap();
        let cut = Arc::new(AtomicBool::new(false));
        let (generation, _) = tokio::sync::watch::channel(0_u64);
        let (cut2, generation2) = (cut.clone(), generation.clone());
        tokio::spawn(async move {
            while let Ok((inbound, _)) = listener.accept().await {
                if cut2.load(Ordering::SeqCst) {
                    drop(inbound);
                    continue;
                }
                let Ok(outbound) = TcpStream::connect(("127.0.0.1", target)).await else {
                    continue;
                };
                let mut cut_signal = generation2.subscribe();
                tokio::spawn(async move {
                    let (mut a, mut b) = (inbound, outbound);
                    tokio::select! {
                        _ = tokio::io::copy_bidirectional(&mut a, &mut b) => {}
                        _ = cut_signal.changed() => {}
                    }
                });
            }
        });
        Relay { cut, generation }
    }

    /// Closes every connection and refuses new ones until [`Relay::restore`].
    fn cut(&self) {
        self.cut.store(true, Ordering::SeqCst);
        self.generation.send_modify(|g| *g += 1);
    }

    fn restore(&self) {
        self.cut.store(false, Ordering::SeqCst);
    }
}

fn router(listen: u16, connect: Option<u16>) -> zenoh::Config {
    let mut config = fleet_edge::ZenohArgs::loopback(Some(listen), connect.as_slice())
        .to_config()
        .expect("config");
    config.insert_json5("mode", r#""router""#).unwrap();
    config
}

fn agent(dir: &Path, robot: &str, router_port: u16) -> Proc {
    let mut cmd = Command::new(bin("fleet-agent"));
    cmd.args([
        "run",
        "--robot",
        robot,
        "--planner",
        "dwa",
        "--namespace",
        robot,
    ])
    .args(["--mode", "client", "--no-multicast-scouting"])
    .args(["--connect", &format!("tcp/127.0.0.1:{router_port}")])
    .arg("--spool")
    .arg(dir.join(format!("spool-{robot}")));
    Proc::spawn(robot, &mut cmd, &dir.join(format!("{robot}.log")))
}

/// Two robots do three runs each: one with the link up, one while the link between the
/// sites is cut for 30 s, one after it is back. Every run is collected exactly once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runs_finished_while_the_sites_link_is_cut_arrive_once_it_is_back() {
    let dir = tempfile::tempdir().unwrap();
    let (robots_site, central_site, relay_port) = (free_port(), free_port(), free_port());
    let _robots_router = zenoh::open(router(robots_site, None)).await.unwrap();
    let relay = Relay::start(relay_port, robots_site).await;
    let _central_router = zenoh::open(router(central_site, Some(relay_port)))
        .await
        .unwrap();

    let mut cmd = Command::new(bin("fleet-aggregator"));
    cmd.args(["run", "--name", "central", "--resync", "3600"])
        .args(["--mode", "client", "--no-multicast-scouting"])
        .args(["--connect", &format!("tcp/127.0.0.1:{central_site}")])
        .arg("--archive")
        .arg(dir.path().join("archive"));
    let _agg = Proc::spawn("central", &mut cmd, &dir.path().join("central.log"));
    let robots = ["bot1", "bot2"];
    let _agents: Vec<Proc> = robots
        .iter()
        .map(|r| agent(dir.path(), r, robots_site))
        .collect();

    // The robots' side: their ROS topics, and a view of the fleet from the robots' site.
    let mut client = fleet_edge::ZenohArgs::loopback(None, &[robots_site])
        .to_config()
        .unwrap();
    client.insert_json5("mode", r#""client""#).unwrap();
    let bridge = zenoh::open(client).await.unwrap();
    wait_alive(&bridge, "fleet/aggregators/central/alive").await;
    for r in robots {
        wait_alive(&bridge, &format!("fleet/robots/{r}/alive")).await;
    }

    let drive_all = |t0: f64| {
        let bridge = bridge.clone();
        async move {
            for r in robots {
                assert!(
                    drive_one_run(&bridge, r, t0).await,
                    "{r}'s agent subscribes"
                );
            }
        }
    };
    drive_all(0.0).await;
    let s = wait_status(&bridge, "central", Duration::from_secs(20), |s| {
        s["runs"] == 2
    })
    .await;
    assert_eq!(s["runs"], 2, "{s}\n{}", show_logs(dir.path()));

    // The link goes down; the second runs finish on the robots meanwhile.
    relay.cut();
    tokio::time::sleep(Duration::from_secs(2)).await;
    drive_all(10.0).await;
    tokio::time::sleep(Duration::from_secs(3)).await;
    let during = fleet_tests::aggregator_status(&bridge, "central").await;
    assert!(during.is_null(), "the link is cut, yet: {during}");
    tokio::time::sleep(Duration::from_secs(24)).await;
    relay.restore();

    // Back: the runs of the cut arrive, and the third runs too.
    let s = wait_status(&bridge, "central", Duration::from_secs(40), |s| {
        s["runs"] == 4
    })
    .await;
    assert_eq!(
        s["runs"],
        4,
        "the runs of the cut: {s}\n{}",
        show_logs(dir.path())
    );
    drive_all(20.0).await;
    let s = wait_status(&bridge, "central", Duration::from_secs(20), |s| {
        s["runs"] == 6 && s["acknowledged"].as_u64() >= Some(6)
    })
    .await;
    assert_eq!(s["runs"], 6, "{s}\n{}", show_logs(dir.path()));
    let runs = fleet_tests::collected_runs(&bridge).await;
    let distinct: BTreeSet<&(String, String)> = runs.iter().collect();
    assert_eq!(runs.len(), 6, "each run once: {runs:?}");
    assert_eq!(distinct.len(), 6, "{runs:?}");
    for r in robots {
        assert_eq!(
            runs.iter().filter(|(robot, _)| robot == r).count(),
            3,
            "{runs:?}"
        );
    }
}
