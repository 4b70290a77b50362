//! What the end-to-end tests in `tests/tests/` share: the programs, built once; free loopback
//! ports; child processes that are killed when a test ends, however it ends; and the Zenoh
//! client side of a test (waiting for a liveliness token, asking statistics, putting reports).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::Duration;

use fleet_proto::metrics::Metrics;
use fleet_proto::report::{Pose2D, RunReport};
use fleet_proto::stats::FleetStats;
use zenoh::query::{ConsolidationMode, QueryTarget};

/// The folder the programs are built into, beside the running test (`target/<profile>`).
fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test knows where it is");
    // target/<profile>/deps/<test>
    exe.parent()
        .and_then(Path::parent)
        .expect("tests run from target/<profile>/deps")
        .to_path_buf()
}

/// The path of program `name` (`fleet-agent`, `fleet-aggregator`, `fleet-sim`), building the
/// workspace's programs first, once per test binary, with the profile of the tests.
pub fn bin(name: &str) -> PathBuf {
    static BUILT: OnceLock<()> = OnceLock::new();
    BUILT.get_or_init(|| {
        let dir = target_dir();
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.args([
            "build",
            "--bins",
            "-p",
            "fleet-agent",
            "-p",
            "fleet-aggregator",
            "-p",
            "fleet-sim",
        ]);
        if dir.file_name().is_some_and(|p| p == "release") {
            cmd.arg("--release");
        }
        // What cargo sets for a running test is not the build's business: build scripts that
        // watch these (ring watches CARGO_MANIFEST_DIR) would rebuild zenoh's TLS stack here
        // and again for the next test build.
        for (name, _) in std::env::vars_os() {
            let name = name.to_string_lossy();
            if name.starts_with("CARGO_PKG_")
                || name.starts_with("CARGO_BIN_")
                || [
                    "CARGO_MANIFEST_DIR",
                    "CARGO_MANIFEST_PATH",
                    "CARGO_CRATE_NAME",
                    "CARGO_PRIMARY_PACKAGE",
                    "CARGO_TARGET_TMPDIR",
                ]
                .contains(&name.as_ref())
            {
                cmd.env_remove(name.as_ref());
            }
        }
        let status = cmd
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .status()
            .expect("cargo runs");
        assert!(status.success(), "the programs build");
    });
    let path = target_dir().join(name);
    assert!(path.is_file(), "{} was built", path.display());
    path
}

/// A loopback port nobody listens on now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// A child process, killed (SIGKILL) when dropped if it is still running.
pub struct Proc {
    pub name: String,
    pub child: Child,
}

impl Proc {
    /// Starts `cmd` with its standard error in `log` (a file the test can show on failure).
    pub fn spawn(name: &str, cmd: &mut Command, log: &Path) -> Proc {
        let file = std::fs::File::create(log).expect("log file");
        let child = cmd
            .stdout(Stdio::null())
            .stderr(file)
            .spawn()
            .unwrap_or_else(|e| panic!("{name} starts: {e}"));
        Proc {
            name: name.to_owned(),
            child,
        }
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Sends `signal` and waits for the process to end.
    pub fn signal_and_wait(
        &mut self,
        signal: nix::sys::signal::Signal,
    ) -> std::process::ExitStatus {
        let pid = nix::unistd::Pid::from_raw(self.child.id() as i32);
        let _ = nix::sys::signal::kill(pid, signal);
        self.child.wait().expect("the process ends")
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Waits (up to 30 s) until the liveliness token `key` is seen; panics otherwise.
pub async fn wait_alive(session: &zenoh::Session, key: &str) {
    for _ in 0..600 {
        let replies = session
            .liveliness()
            .get(key)
            .await
            .expect("liveliness query");
        if replies.recv_async().await.is_ok() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("{key} never came up");
}

/// Every answer to `fleet/stats`, one per aggregator that answered within 3 s.
pub async fn stats(session: &zenoh::Session) -> Vec<FleetStats> {
    let replies = session
        .get("fleet/stats")
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(Duration::from_secs(3))
        .await
        .expect("stats query");
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(s) = reply.result() {
            out.push(serde_json::from_slice(&s.payload().to_bytes()).expect("statistics JSON"));
        }
    }
    out
}

/// The status of aggregator `name` (`fleet/aggregators/<name>/status`), or `Null` if it did
/// not answer within a second.
pub async fn aggregator_status(session: &zenoh::Session, name: &str) -> serde_json::Value {
    let key = format!("fleet/aggregators/{name}/status");
    let Ok(replies) = session.get(&key).timeout(Duration::from_secs(1)).await else {
        return serde_json::Value::Null;
    };
    match replies.recv_async().await {
        Ok(reply) => match reply.result() {
            Ok(s) => serde_json::from_slice(&s.payload().to_bytes()).unwrap_or_default(),
            Err(_) => serde_json::Value::Null,
        },
        Err(_) => serde_json::Value::Null,
    }
}

/// Polls the status of aggregator `name` until `done` holds (up to `within`); returns the
/// last status seen either way.
pub async fn wait_status(
    session: &zenoh::Session,
    name: &str,
    within: Duration,
    done: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let deadline = std::time::Instant::now() + within;
    loop {
        let status = aggregator_status(session, name).await;
        if done(&status) || std::time::Instant::now() > deadline {
            return status;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Every acknowledgement the aggregators put (`fleet/robots/*/runs/*/ack`), by key, while the
/// returned subscriber lives.
pub async fn acknowledgements(
    session: &zenoh::Session,
) -> (zenoh::pubsub::Subscriber<()>, flume::Receiver<String>) {
    let (tx, rx) = flume::unbounded::<String>();
    let sub = session
        .declare_subscriber("fleet/robots/*/runs/*/ack")
        .callback(move |s| {
            let _ = tx.send(s.key_expr().to_string());
        })
        .await
        .expect("ack subscriber");
    (sub, rx)
}

/// Waits until `session` sees a subscriber matching `key`, so that what it puts next arrives.
pub async fn wait_for_subscriber(session: &zenoh::Session, key: &str) {
    let probe = session
        .declare_publisher(key.to_owned())
        .await
        .expect("probe publisher");
    while !probe
        .matching_status()
        .await
        .map(|m| m.matching())
        .unwrap_or(false)
    {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// Puts `payload` on `key` with blocking congestion control, as agents put reports.
pub async fn put(session: &zenoh::Session, key: &str, payload: Vec<u8>) {
    session
        .put(key, payload)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .expect("put");
}

/// Puts a batch of live records in CDR on `key`, with the encoding agents give it.
pub async fn put_cdr(session: &zenoh::Session, key: &str, payload: Vec<u8>) {
    session
        .put(key, payload)
        .encoding(
            zenoh::bytes::Encoding::APPLICATION_CDR
                .with_schema(fleet_proto::record_batch::TYPE_NAME),
        )
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .expect("put");
}

/// Puts `report` on its robot's report key, as its agent would.
pub async fn put_report(session: &zenoh::Session, report: &RunReport) {
    let key = format!(
        "fleet/robots/{}/runs/{}/report",
        report.robot, report.run_id
    );
    put(
        session,
        &key,
        serde_json::to_vec(report).expect("report JSON"),
    )
    .await;
}

/// A finished run of `robot` with `planner` on `room02` that reached its goal in `travel_time`.
pub fn run_report(robot: &str, run_id: &str, planner: &str, travel_time: f64) -> RunReport {
    RunReport::builder(robot, run_id, planner)
        .map("room02")
        .start(Pose2D::default())
        .goal(Pose2D {
            x: 1.0,
            y: 2.0,
            theta: 0.0,
        })
        .reason("within 0.3 m of the goal")
        .times(1000.0, 1000.0 + travel_time)
        .records(100)
        .metrics(Metrics {
            travel_time: Some(travel_time),
            ..Metrics::default()
        })
        .build()
}

/// Asserts that two values are equal as JSON, numbers to 1e-9 relative: the index sums in
/// another order than a direct computation, so the last bits of a mean or a std may differ.
pub fn assert_close<T: serde::Serialize + std::fmt::Debug>(a: &T, b: &T) {
    fn close(a: &serde_json::Value, b: &serde_json::Value) -> bool {
        use serde_json::Value as V;
        match (a, b) {
            (V::Number(x), V::Number(y)) => {
                let (x, y) = (
                    x.as_f64().unwrap_or(f64::NAN),
                    y.as_f64().unwrap_or(f64::NAN),
                );
                (x - y).abs() <= 1e-9 * x.abs().max(y.abs()).max(1e-12)
            }
            (V::Array(x), V::Array(y)) => {
                x.len() == y.len() && x.iter().zip(y).all(|(x, y)| close(x, y))
            }
            (V::Object(x), V::Object(y)) => {
                x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| close(v, w)))
            }
            _ => a == b,
        }
    }
    let (ja, jb) = (
        serde_json::to_value(a).expect("JSON"),
        serde_json::to_value(b).expect("JSON"),
    );
    assert!(close(&ja, &jb), "the statistics differ:\n{a:?}\n{b:?}");
}

/// The last lines of every `*.log` in `dir`, to show when a test fails.
pub fn show_logs(dir: &Path) -> String {
    let mut out = String::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        if entry.path().extension().is_some_and(|e| e == "log") {
            let text = std::fs::read_to_string(entry.path()).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(8).collect();
            out.push_str(&format!("== {}\n", entry.path().display()));
            for l in tail.into_iter().rev() {
                out.push_str(l);
                out.push('\n');
            }
        }
    }
    out
}

/// A run of robot `ns` as its ROS 2 bridge shows it: a goal 2 m ahead, then odometry in the
/// map frame at 50 Hz and a velocity command each tick until the goal is reached; the robot's
/// clock starts at `t0` seconds.
/// False if the agent never subscribed to the odometry.
pub async fn drive_one_run(bridge: &zenoh::Session, ns: &str, t0: f64) -> bool {
    use fleet_proto::ros;
    let odom_key = format!("{ns}/odom");
    let probe = bridge.declare_publisher(odom_key.clone()).await.unwrap();
    for _ in 0..500 {
        if probe.matching_status().await.unwrap().matching() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    if !probe.matching_status().await.unwrap().matching() {
        return false;
    }
    let goal = ros::PoseStamped {
        header: ros::Header::at(t0, "map"),
        pose: ros::Pose {
            position: ros::Point {
                x: 2.0,
                y: 0.0,
                z: 0.0,
            },
            orientation: ros::Quaternion::from_yaw(0.0),
        },
    };
    put(
        bridge,
        &format!("{ns}/goal_pose"),
        ros::encode(&goal).unwrap(),
    )
    .await;
    for k in 0..=60 {
        let t = t0 + 0.02 * f64::from(k);
        let x = (0.04 * f64::from(k)).min(2.0);
        let odom = ros::Odometry::planar(ros::Header::at(t, "map"), x, 0.0, 0.0, 2.0, 0.0);
        put(bridge, &odom_key, ros::encode(&odom).unwrap()).await;
        let cmd = ros::Twist {
            linear: ros::Vector3 {
                x: 2.0,
                y: 0.0,
                z: 0.0,
            },
            angular: ros::Vector3::default(),
        };
        put(bridge, &format!("{ns}/cmd_vel"), ros::encode(&cmd).unwrap()).await;
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    true
}

/// The `(robot, run_id)` of every run the aggregators answer on `fleet/runs/**`, one
/// entry per answer (a run two aggregators hold comes twice).
pub async fn collected_runs(session: &zenoh::Session) -> Vec<(String, String)> {
    let replies = session
        .get("fleet/runs/**")
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(Duration::from_secs(3))
        .await
        .unwrap();
    let mut runs = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            let r: RunReport = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
            runs.push((r.robot, r.run_id));
        }
    }
    runs
}

/// `records` live records as agents publish them, in batches of `batch` (whole batches only),
/// robots `robot0..robotN` taking turns: each batch's sample key and CDR payload
/// ([`fleet_proto::record_batch`], to be put with [`put_cdr`]). What the ingest bench puts
/// through the aggregator and the anchors bench through Zenoh alone.
pub fn sample_batches(records: usize, robots: usize, batch: usize) -> Vec<(String, Vec<u8>)> {
    use fleet_proto::report::{Record, SampleBatch};
    (0..records / batch)
        .map(|k| {
            let robot = format!("robot{}", k % robots);
            let run_id = "run0".to_owned();
            let seq = (k / robots) as u64;
            let records = (0..batch)
                .map(|i| Record {
                    people: Vec::new(),
                    t: 1000.0 + (seq as usize * batch + i) as f64 * 0.05,
                    x: i as f64 * 0.01,
                    y: 2.0,
                    theta: 0.1,
                    v: 0.4,
                    omega: 0.0,
                    d: Some(0.8),
                    c: Some(0.002),
                })
                .collect();
            let key = format!("fleet/robots/{robot}/runs/{run_id}/samples");
            let b = SampleBatch {
                robot,
                run_id,
                map: None,
                seq,
                records,
                dropped: 0,
                wall_offset: None,
            };
            (
                key,
                fleet_proto::record_batch::encode(&b).expect("a batch encodes"),
            )
        })
        .collect()
}

/// Asserts that an agent's metrics equal the offline engine's within float error: its poses
/// come through TF (a quaternion and a composition of transforms away from the truth), 1e-12 m
/// off, so numbers agree to 1e-6 relative (1e-9 absolute near 0).
pub fn assert_metrics_close(
    got: &fleet_proto::metrics::Metrics,
    want: &fleet_proto::metrics::Metrics,
) {
    let (a, b) = (
        serde_json::to_value(got).expect("JSON"),
        serde_json::to_value(want).expect("JSON"),
    );
    let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else {
        panic!("metrics are JSON objects");
    };
    assert_eq!(a.len(), b.len());
    for (k, x) in a {
        let y = &b[k];
        match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => assert!(
                (x - y).abs() <= 1e-6 * x.abs().max(y.abs()).max(1e-3),
                "{k}: {x} vs {y}"
            ),
            _ => assert_eq!(x, y, "{k}"),
        }
    }
}

/// The first `n` distinct reports (by run id) that `reports` delivers within `within`: an
/// agent's report can come twice (published, then offered from its spool).
pub async fn distinct_reports(
    reports: &flume::Receiver<RunReport>,
    n: usize,
    within: Duration,
) -> Vec<RunReport> {
    let mut out: Vec<RunReport> = Vec::new();
    let deadline = tokio::time::Instant::now() + within;
    while out.len() < n && tokio::time::Instant::now() < deadline {
        if let Ok(Ok(r)) = tokio::time::timeout(Duration::from_secs(1), reports.recv_async()).await
        {
            if !out.iter().any(|k| k.run_id == r.run_id) {
                out.push(r);
            }
        }
    }
    out
}
