//! What the agent's integration tests share: Zenoh sessions on loopback, a client that
//! subscribes to what agents publish, the agent started in-process, the robot side's maps,
//! transforms and costmap windows, and the offline engine's metrics.
#![allow(dead_code)]

use std::time::Duration;

use fleet_agent::live::{self, AgentOptions};
use fleet_core::distance::DistanceField;
use fleet_core::geometry::{self, Pose2};
use fleet_core::map::{GridGeometry, OccupancyGrid, UnknownCells};
use fleet_core::metrics::{MetricsEngine, Record};
use fleet_core::runs::TrackerConfig;
use fleet_edge::ZenohArgs;
use fleet_proto::metrics::Metrics;
use fleet_proto::report::{AgentStatus, RunReport, SampleBatch};
use fleet_proto::ros;
use serde::de::DeserializeOwned;
use tokio::sync::oneshot;
use zenoh::Session;

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

pub async fn session(listen: Option<u16>, connect: &[u16]) -> Session {
    ZenohArgs::loopback(listen, connect)
        .open()
        .await
        .expect("zenoh session")
}

/// A put that waits rather than drops when the network is busy.
pub async fn put(session: &Session, key: String, bytes: Vec<u8>) {
    session
        .put(key, bytes)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .expect("put");
}

/// Whether a subscriber on `key` matches a publisher of `session` within `tries` x 10 ms.
pub async fn matched(session: &Session, key: &str, tries: usize) -> bool {
    let publisher = session
        .declare_publisher(key.to_owned())
        .await
        .expect("publisher");
    for _ in 0..tries {
        if publisher
            .matching_status()
            .await
            .expect("status")
            .matching()
        {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    false
}

/// A client session that listens, with subscribers on what the agents publish.
pub struct Fleet {
    pub port: u16,
    pub reports: flume::Receiver<RunReport>,
    pub samples: flume::Receiver<SampleBatch>,
    pub status: flume::Receiver<AgentStatus>,
    pub client: Session,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

pub async fn fleet() -> Fleet {
    let port = free_port();
    let client = session(Some(port), &[]).await;
    let (reports, r) = subscribe(&client, "fleet/robots/*/runs/*/report").await;
    let (samples, s) = subscribe_with(&client, "fleet/robots/*/runs/*/samples", batch_of).await;
    let (status, q) = subscribe(&client, "fleet/robots/*/status").await;
    Fleet {
        port,
        reports,
        samples,
        status,
        client,
        _subs: vec![r, s, q],
    }
}

/// The JSON messages on `key`, decoded.
async fn subscribe<T: DeserializeOwned + Send + 'static>(
    client: &Session,
    key: &'static str,
) -> (flume::Receiver<T>, zenoh::pubsub::Subscriber<()>) {
    subscribe_with(client, key, move |s| {
        serde_json::from_slice(&s.payload().to_bytes())
            .unwrap_or_else(|e| panic!("JSON on {key}: {e}"))
    })
    .await
}

/// The agent's batches of live records: CDR, its encoding says so and names the type.
fn batch_of(s: &zenoh::sample::Sample) -> SampleBatch {
    assert_eq!(
        s.encoding().to_string(),
        format!("application/cdr;{}", fleet_proto::record_batch::TYPE_NAME)
    );
    fleet_proto::record_batch::decode(&s.payload().to_bytes())
        .unwrap_or_else(|e| panic!("a batch on {}: {e}", s.key_expr()))
}

async fn subscribe_with<T: Send + 'static>(
    client: &Session,
    key: &'static str,
    decode: impl Fn(&zenoh::sample::Sample) -> T + Send + Sync + 'static,
) -> (flume::Receiver<T>, zenoh::pubsub::Subscriber<()>) {
    let (tx, rx) = flume::unbounded();
    let sub = client
        .declare_subscriber(key)
        .callback(move |s| {
            let _ = tx.send(decode(&s));
        })
        .await
        .expect("subscriber");
    (rx, sub)
}

/// Waits for a status of the agent that satisfies `ok`, for 10 s at the most.
pub async fn wait_status(fleet: &Fleet, ok: impl Fn(&AgentStatus) -> bool) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        let status = tokio::time::timeout_at(deadline, fleet.status.recv_async())
            .await
            .expect("the status awaited within 10 s")
            .expect("status");
        if ok(&status) {
            return;
        }
    }
}

/// The next report, within `secs` seconds.
pub async fn next_report(fleet: &Fleet, secs: u64) -> RunReport {
    tokio::time::timeout(Duration::from_secs(secs), fleet.reports.recv_async())
        .await
        .unwrap_or_else(|_| panic!("a report within {secs} s"))
        .expect("report")
}

/// The agent's options for tests: the robot's topics under `namespace`, a status every
/// 100 ms and live records every 50 ms.
pub fn options(tracker: TrackerConfig, spool: &std::path::Path, namespace: &str) -> AgentOptions {
    let mut o = AgentOptions::new(tracker, spool);
    o.namespace = namespace.to_owned();
    o.status_period = Duration::from_millis(100);
    o.batch_period = Duration::from_millis(50);
    o
}

/// An agent running in this process, on its own session.
pub struct Agent {
    stop: Option<oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl Agent {
    /// Starts the agent on a session that connects to the fleet's.
    pub async fn spawn(fleet: &Fleet, o: AgentOptions) -> Agent {
        let s = session(None, &[fleet.port]).await;
        let (stop, rx) = oneshot::channel();
        let task = tokio::spawn(async move {
            let result = live::run(s.clone(), o, async {
                let _ = rx.await;
            })
            .await;
            let _ = s.close().await;
            result
        });
        Agent {
            stop: Some(stop),
            task,
        }
    }

    /// Stops the agent; it must have run cleanly.
    pub async fn stop(mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        self.task
            .await
            .expect("agent task")
            .expect("agent ran cleanly");
    }
}

/// The metrics the engine gives offline on the records the robot side worked out.
pub fn offline(records: &[Record]) -> Metrics {
    let mut e = MetricsEngine::new(0.5).expect("d_safe");
    for r in records {
        e.push(r).expect("a valid record");
    }
    e.metrics()
}

/// A static map in the `map` frame: `w` x `h` cells of 0.1 m, occupied (100) where `wall`
/// says of a cell's column and row, free (0) elsewhere.
pub fn map_msg(w: u32, h: u32, wall: impl Fn(u32, u32) -> bool) -> ros::OccupancyGrid {
    ros::OccupancyGrid {
        header: ros::Header::at(0.0, "map"),
        info: ros::MapMetaData {
            resolution: 0.1,
            width: w,
            height: h,
            ..Default::default()
        },
        data: (0..w * h)
            .map(|k| if wall(k % w, k / w) { 100 } else { 0 })
            .collect(),
    }
}

/// The distance field of a static map (at the origin) as the agent builds it.
pub fn map_field(g: &ros::OccupancyGrid) -> DistanceField {
    let geometry = GridGeometry {
        // The resolution as the wire carries it (an f32).
        resolution: g.info.resolution as f64,
        width: g.info.width,
        height: g.info.height,
        origin: Pose2::identity(),
    };
    DistanceField::from_grid(
        &OccupancyGrid::new(geometry, g.data.clone()).expect("grid"),
        UnknownCells::Free,
    )
}

/// A costmap window of `n` x `n` cells of `res` m whose corner is at `origin`, and its
/// geometry as the agent reads it off the wire.
pub fn costmap(
    header: ros::Header,
    res: f64,
    n: usize,
    origin: &Pose2,
    data: Vec<i8>,
) -> (ros::OccupancyGrid, GridGeometry) {
    let msg = ros::OccupancyGrid {
        header,
        info: ros::MapMetaData {
            resolution: res as f32,
            width: n as u32,
            height: n as u32,
            origin: geometry::to_ros(origin),
            ..Default::default()
        },
        data,
    };
    let geometry = GridGeometry {
        resolution: res as f32 as f64,
        width: n as u32,
        height: n as u32,
        origin: geometry::planar(&msg.info.origin),
    };
    (msg, geometry)
}

/// `parent -> child` at `stamp`: the pose `p` of the child in the parent, `z` up.
pub fn transform(
    parent: &str,
    child: &str,
    stamp: f64,
    p: &Pose2,
    z: f64,
) -> ros::TransformStamped {
    let mut t = geometry::to_ros(p);
    t.position.z = z;
    ros::TransformStamped {
        header: ros::Header::at(stamp, parent),
        child_frame_id: child.into(),
        transform: ros::Transform {
            translation: ros::Vector3 {
                x: t.position.x,
                y: t.position.y,
                z: t.position.z,
            },
            rotation: t.orientation,
        },
    }
}
