//! A stand-in robot for measuring the agent: publishes a robot's local topics over Zenoh at a
//! robot's rates, as `zenoh-bridge-ros2dds` would (odometry 50 Hz, commands 20 Hz with their
//! compute time, the 760 x 760 `shopping_mall` grid once a minute, a new goal every 30 s).
//!
//! ```sh
//! cargo run --release -p fleet-agent --example robot_rates -- tcp/127.0.0.1:7447 bot1 120
//! ```
//! (endpoint to listen on, namespace, seconds). Run `fleet-agent run --robot bot1 --planner dwa
//! --namespace bot1 --connect tcp/127.0.0.1:7447` beside it and measure that process (see
//! `scripts/measure-agent.sh`).

use std::time::{Duration, Instant};

use fleet_core::map::OccupancyGrid;
use fleet_edge::ZenohArgs;
use fleet_proto::ros;
use zenoh::qos::CongestionControl;

fn header(t: f64) -> ros::Header {
    ros::Header::at(t, "map")
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let endpoint = args
        .get(1)
        .cloned()
        .unwrap_or_else(|| "tcp/127.0.0.1:7447".into());
    let ns = args.get(2).cloned().unwrap_or_else(|| "bot1".into());
    let seconds: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(60.0);
    let zenoh = ZenohArgs {
        listen: vec![endpoint],
        no_multicast_scouting: true,
        ..ZenohArgs::default()
    };
    let session = zenoh.open().await?;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../maps/mrpb/shopping_mall/map.yaml");
    let grid = OccupancyGrid::load_yaml(&path)?;
    let g = &grid.geometry;
    let map = ros::encode(&ros::OccupancyGrid {
        header: header(0.0),
        info: ros::MapMetaData {
            resolution: g.resolution as f32,
            width: g.width,
            height: g.height,
            origin: fleet_core::geometry::to_ros(&g.origin),
            ..Default::default()
        },
        data: grid.data.clone(),
    })?;
    let put = |topic: &str, bytes: Vec<u8>| {
        let key = format!("{ns}/{topic}");
        let session = session.clone();
        async move {
            let _ = session
                .put(key, bytes)
                .congestion_control(CongestionControl::Block)
                .await;
        }
    };
    // Give the agent time to connect before the grid goes out.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let start = Instant::now();
    let t0 = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)?
        .as_secs_f64();
    let mut tick = tokio::time::interval(Duration::from_millis(20));
    let mut k: u64 = 0;
    while start.elapsed().as_secs_f64() < seconds {
        tick.tick().await;
        let t = t0 + k as f64 * 0.02;
        if k % 3000 == 0 {
            put("map", map.clone()).await;
        }
        if k % 1500 == 0 {
            let goal = ros::PoseStamped {
                header: header(t),
                pose: ros::Pose {
                    position: ros::Point {
                        x: 100.0,
                        y: 0.0,
                        z: 0.0,
                    },
                    ..Default::default()
                },
            };
            put("goal_pose", ros::encode(&goal)?).await;
        }
        // A loop around the mall's centre.
        let s = k as f64 * 0.002;
        let (x, y) = (-2.0 + 3.0 * s.cos(), 3.0 * s.sin());
        let odom = ros::Odometry::planar(header(t), x, y, s + 1.57, 0.3, 0.1);
        put("odom", ros::encode(&odom)?).await;
        if k % 5 == 0 || k % 5 == 2 {
            // 20 Hz: two commands every 5 odometry ticks of 20 ms.
            put(
                "local_planner/compute_time",
                ros::encode(&ros::Float64 { data: 0.004 })?,
            )
            .await;
            put("cmd_vel", ros::encode(&ros::Twist::default())?).await;
        }
        k += 1;
    }
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}
