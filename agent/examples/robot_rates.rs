//! A stand-in robot for measuring the agent: publishes a robot's local topics over Zenoh at a
//! robot's rates, as `zenoh-bridge-ros2dds` would (odometry 50 Hz, commands 20 Hz with their
//! compute time, the 760 x 760 `shopping_mall` grid once a minute, a new goal every 30 s).
//! With `nav2`, as a nav2 robot shows itself (goals through the `navigate_to_pose` action: its
//! status, its feedback at 10 Hz, the plan at 1 Hz): odometry in `odom`, `odom -> base_footprint` on
//! `tf` at 50 Hz, `map -> odom` at 20 Hz, the laser's mount on `tf_static`, a 200 x 200 local
//! costmap of the mall around the robot at 5 Hz and a 360-beam scan at 10 Hz; with
//! `nav2+people`, also a people tracker's 20 people at 10 Hz (`people_msgs/People` in `odom`).
//!
//! ```sh
//! cargo run --release -p fleet-agent --example robot_rates -- tcp/127.0.0.1:7447 bot1 120 [nav2|nav2+people]
//! ```
//! (endpoint to listen on, namespace, seconds). Run `fleet-agent run --robot bot1 --planner dwa
//! --namespace bot1 --connect tcp/127.0.0.1:7447` beside it (with `--distance-from
//! local-costmap` for `nav2`) and measure that process (see `scripts/measure-agent.sh`).

use std::time::{Duration, Instant};

use fleet_core::map::OccupancyGrid;
use fleet_edge::ZenohArgs;
use fleet_proto::ros;
use zenoh::qos::CongestionControl;

fn header(t: f64) -> ros::Header {
    ros::Header::at(t, "map")
}

/// `parent -> child` at `t`: at (x, y) heading `yaw`.
fn stamped(parent: &str, child: &str, t: f64, x: f64, y: f64, yaw: f64) -> ros::TransformStamped {
    let p = fleet_core::geometry::to_ros(&fleet_core::geometry::pose(x, y, yaw));
    ros::TransformStamped {
        header: ros::Header::at(t, parent),
        child_frame_id: child.into(),
        transform: ros::Transform {
            translation: ros::Vector3 {
                x: p.position.x,
                y: p.position.y,
                z: 0.0,
            },
            rotation: p.orientation,
        },
    }
}

/// A 200 x 200 window of the map's cells around map point (x, y), in the odometry frame (1 m
/// off the map's), as a local costmap.
fn costmap(grid: &OccupancyGrid, t: f64, x: f64, y: f64) -> anyhow::Result<Vec<u8>> {
    let g = &grid.geometry;
    let (w, n) = (g.width as i64, 200_i64);
    let (u, v) = g.to_cell(fleet_core::geometry::Point2::new(x, y));
    let (i0, j0) = (u as i64 - n / 2, v as i64 - n / 2);
    let mut data = vec![-1_i8; (n * n) as usize];
    for j in 0..n {
        for i in 0..n {
            let (a, b) = (i0 + i, j0 + j);
            if (0..w).contains(&a) && (0..g.height as i64).contains(&b) {
                data[(j * n + i) as usize] = grid.data[(b * w + a) as usize];
            }
        }
    }
    let origin = g.origin
        * fleet_core::geometry::Point2::new(i0 as f64 * g.resolution, j0 as f64 * g.resolution);
    Ok(ros::encode(&ros::OccupancyGrid {
        header: ros::Header::at(t, "odom"),
        info: ros::MapMetaData {
            resolution: g.resolution as f32,
            width: n as u32,
            height: n as u32,
            origin: fleet_core::geometry::to_ros(&fleet_core::geometry::pose(
                origin.x - 1.0,
                origin.y,
                0.0,
            )),
            ..Default::default()
        },
        data,
    })?)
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
    let nav2 = args.get(4).is_some_and(|a| a.starts_with("nav2"));
    // `nav2+people`: also a people tracker's 20 people at 10 Hz, in `odom`.
    let people = args.get(4).is_some_and(|a| a == "nav2+people");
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
        if k.is_multiple_of(3000) {
            put("map", map.clone()).await;
        }
        if k.is_multiple_of(1500) {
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
            if nav2 {
                // As nav2_simple_commander's goToPose: the goal through the action, the one
                // before it succeeded; every goal repeated in the status array.
                let n = (k / 1500) as u8;
                let status = ros::GoalStatusArray {
                    status_list: (0..=n)
                        .map(|i| ros::GoalStatus {
                            goal_info: ros::GoalInfo {
                                goal_id: [i; 16],
                                stamp: ros::Time::from_seconds(t0 + i as f64 * 30.0),
                            },
                            status: if i == n {
                                ros::goal_status::EXECUTING
                            } else {
                                ros::goal_status::SUCCEEDED
                            },
                        })
                        .collect(),
                };
                put("navigate_to_pose/_action/status", ros::encode(&status)?).await;
            } else {
                put("goal_pose", ros::encode(&goal)?).await;
            }
        }
        if nav2 && k.is_multiple_of(50) {
            // The global plan again every second: 200 poses.
            let plan = ros::Path {
                header: header(t),
                poses: (0..200)
                    .map(|i| ros::PoseStamped {
                        header: header(t),
                        pose: ros::Pose {
                            position: ros::Point {
                                x: i as f64 * 0.05,
                                y: 0.0,
                                z: 0.0,
                            },
                            ..Default::default()
                        },
                    })
                    .collect(),
            };
            put("plan", ros::encode(&plan)?).await;
        }
        if nav2 && k.is_multiple_of(5) {
            // The action's feedback at 10 Hz.
            let feedback = ros::NavigationFeedbackMessage {
                goal_id: [(k / 1500) as u8; 16],
                feedback: ros::NavigationFeedback {
                    current_pose: ros::PoseStamped {
                        header: header(t),
                        ..Default::default()
                    },
                    distance_remaining: 5.0,
                    ..Default::default()
                },
            };
            put("navigate_to_pose/_action/feedback", ros::encode(&feedback)?).await;
        }
        // A loop around the mall's centre.
        let s = k as f64 * 0.002;
        let (x, y) = (-2.0 + 3.0 * s.cos(), 3.0 * s.sin());
        if nav2 {
            // The odometry frame starts 1 m off the map's origin; localization says so.
            if k == 0 {
                let mount = stamped("base_footprint", "base_scan", t, 0.1, 0.0, 0.0);
                put(
                    "tf_static",
                    ros::encode(&ros::TFMessage {
                        transforms: vec![mount],
                    })?,
                )
                .await;
            }
            if k.is_multiple_of(5) || k % 5 == 2 {
                let loc = stamped("map", "odom", t + 0.1, 1.0, 0.0, 0.0);
                put(
                    "tf",
                    ros::encode(&ros::TFMessage {
                        transforms: vec![loc],
                    })?,
                )
                .await;
            }
            let base = stamped("odom", "base_footprint", t, x - 1.0, y, s + 1.57);
            put(
                "tf",
                ros::encode(&ros::TFMessage {
                    transforms: vec![base],
                })?,
            )
            .await;
            let mut odom =
                ros::Odometry::planar(ros::Header::at(t, "odom"), x - 1.0, y, s + 1.57, 0.3, 0.1);
            odom.child_frame_id = "base_footprint".into();
            put("odom", ros::encode(&odom)?).await;
            if k.is_multiple_of(10) {
                put("local_costmap/costmap", costmap(&grid, t, x, y)?).await;
            }
            if k.is_multiple_of(5) {
                let scan = ros::LaserScan {
                    header: ros::Header::at(t, "base_scan"),
                    angle_min: -std::f32::consts::PI,
                    angle_max: std::f32::consts::PI,
                    angle_increment: std::f32::consts::PI / 180.0,
                    range_min: 0.1,
                    range_max: 12.0,
                    ranges: (0..360).map(|i| 1.0 + (i % 37) as f32 * 0.1).collect(),
                    ..Default::default()
                };
                put("scan", ros::encode(&scan)?).await;
            }
            if people && k % 5 == 1 {
                let crowd = ros::People {
                    header: ros::Header::at(t, "odom"),
                    people: (0..20)
                        .map(|i| {
                            let a = i as f64 * 0.3 + s;
                            ros::Person {
                                name: format!("person_{i}"),
                                position: ros::Point {
                                    x: x - 1.0 + 4.0 * a.cos(),
                                    y: y + 4.0 * a.sin(),
                                    z: 0.0,
                                },
                                velocity: ros::Point {
                                    x: -0.5 * a.sin(),
                                    y: 0.5 * a.cos(),
                                    z: 0.0,
                                },
                                reliability: 0.9,
                                ..Default::default()
                            }
                        })
                        .collect(),
                };
                put("people", ros::encode(&crowd)?).await;
            }
        } else {
            let odom = ros::Odometry::planar(header(t), x, y, s + 1.57, 0.3, 0.1);
            put("odom", ros::encode(&odom)?).await;
        }
        if k.is_multiple_of(5) || k % 5 == 2 {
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
