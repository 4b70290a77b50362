//! `fleet-agent replay` on ROS 2 bags written here with the `mcap` crate in the layout that
//! `ros2 bag record -s mcap` produces: profile `ros2`, one schema per type (encoding
//! `ros2msg`, the `.msg` text), one channel per topic (message encoding `cdr`).

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;
use std::process::Command;

use fleet_core::distance::DistanceField;
use fleet_core::geometry::{self, Point2, Pose2};
use fleet_core::map::{GridGeometry, OccupancyGrid, UnknownCells};
use fleet_core::metrics::{MetricsEngine, Record};
use fleet_proto::ros;
use mcap::records::MessageHeader;

const ODOMETRY_MSG: &str = "std_msgs/Header header\nstring child_frame_id\n\
    geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n";
const TWIST_STAMPED_MSG: &str = "std_msgs/Header header\ngeometry_msgs/Twist twist\n";
const GRID_MSG: &str = "std_msgs/Header header\nMapMetaData info\nint8[] data\n";
const POSE_STAMPED_MSG: &str = "std_msgs/Header header\ngeometry_msgs/Pose pose\n";
const FLOAT64_MSG: &str = "float64 data\n";

struct Bag {
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    channels: BTreeMap<&'static str, u16>,
    seq: u32,
}

impl Bag {
    fn create(path: &Path) -> Bag {
        let file = BufWriter::new(std::fs::File::create(path).unwrap());
        let mut writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library("fleet-eval tests")
            .chunk_size(Some(4096))
            .create(file)
            .unwrap();
        let mut channels = BTreeMap::new();
        let qos = BTreeMap::from([(
            "offered_qos_profiles".to_owned(),
            "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n".to_owned(),
        )]);
        for (topic, ty, def) in [
            ("/bot/odom", "nav_msgs/msg/Odometry", ODOMETRY_MSG),
            (
                "/bot/cmd_vel",
                "geometry_msgs/msg/TwistStamped",
                TWIST_STAMPED_MSG,
            ),
            ("/bot/map", "nav_msgs/msg/OccupancyGrid", GRID_MSG),
            (
                "/bot/goal_pose",
                "geometry_msgs/msg/PoseStamped",
                POSE_STAMPED_MSG,
            ),
            (
                "/bot/local_planner/compute_time",
                "std_msgs/msg/Float64",
                FLOAT64_MSG,
            ),
            (
                "/tf",
                "tf2_msgs/msg/TFMessage",
                "geometry_msgs/TransformStamped[] transforms\n",
            ),
        ] {
            let schema = writer.add_schema(ty, "ros2msg", def.as_bytes()).unwrap();
            channels.insert(
                topic,
                writer.add_channel(schema, topic, "cdr", &qos).unwrap(),
            );
        }
        Bag {
            writer,
            channels,
            seq: 0,
        }
    }

    fn write(&mut self, topic: &'static str, t: f64, data: &[u8]) {
        self.seq += 1;
        let ns = (t * 1e9) as u64;
        let header = MessageHeader {
            channel_id: self.channels[topic],
            sequence: self.seq,
            log_time: ns,
            publish_time: ns,
        };
        self.writer.write_to_known_channel(&header, data).unwrap();
    }
}

fn header(t: f64) -> ros::Header {
    ros::Header::at(t, "map")
}

/// 10 m x 10 m of 0.1 m cells, walled along its left column.
fn grid() -> ros::OccupancyGrid {
    let (w, h) = (100_u32, 100_u32);
    ros::OccupancyGrid {
        header: header(0.0),
        info: ros::MapMetaData {
            resolution: 0.1,
            width: w,
            height: h,
            ..Default::default()
        },
        data: (0..w * h)
            .map(|k| if k % w == 0 { 100 } else { 0 })
            .collect(),
    }
}

fn odom(t: f64, x: f64, y: f64, v: f64) -> Vec<u8> {
    ros::encode(&ros::Odometry::planar(header(t), x, y, 1.0, v, 0.2)).unwrap()
}

fn goal(t: f64, x: f64, y: f64) -> Vec<u8> {
    ros::encode(&ros::PoseStamped {
        header: header(t),
        pose: ros::Pose {
            position: ros::Point { x, y, z: 0.0 },
            ..Default::default()
        },
    })
    .unwrap()
}

/// Writes a bag of two runs: one reached, one cut by the end of the bag. Returns the records
/// of each run as the interface defines them, worked out here.
fn write_bag(path: &Path) -> [Vec<Record>; 2] {
    let g = grid();
    let geometry = GridGeometry {
        // The grid carries its resolution as an f32.
        resolution: g.info.resolution as f64,
        width: 100,
        height: 100,
        origin: Pose2::identity(),
    };
    let field = DistanceField::from_grid(
        &OccupancyGrid::new(geometry, g.data.clone()).unwrap(),
        UnknownCells::Free,
    );
    let mut bag = Bag::create(path);
    bag.write("/bot/map", 99.0, &ros::encode(&g).unwrap());
    let mut runs = [Vec::new(), Vec::new()];
    let mut t = 100.0;
    bag.write("/bot/odom", t, &odom(t, 1.0, 1.0, 0.0));
    bag.write("/bot/goal_pose", t, &goal(t, 1.0, 4.0));
    let mut run = 0;
    for k in 1..=120 {
        t = 100.0 + 0.02 * k as f64;
        // Up along x = 1, then back down after the second goal at k = 80.
        let y = if k <= 80 {
            1.0 + 0.035 * k as f64
        } else {
            1.0 + 0.035 * (160 - k) as f64
        };
        let x = 0.4 + 0.01 * k as f64;
        bag.write("/bot/odom", t, &odom(t, x, y, 0.5 + 0.001 * k as f64));
        bag.write("/tf", t, &[0, 1, 0, 0, 0, 0, 0, 0]);
        if k == 80 {
            bag.write("/bot/goal_pose", t, &goal(t, 5.0, 1.0));
            run = 1;
        }
        let reached = run == 0 && (x - 1.0_f64).hypot(y - 4.0) <= 0.3;
        if reached {
            run = 2; // no run until the next goal
        }
        if k % 2 == 0 {
            let c = 0.001 * (k % 5) as f64;
            bag.write(
                "/bot/local_planner/compute_time",
                t,
                &ros::encode(&ros::Float64 { data: c }).unwrap(),
            );
            let stamp = t + 0.005;
            let cmd = ros::TwistStamped {
                header: header(stamp),
                twist: ros::Twist::default(),
            };
            bag.write("/bot/cmd_vel", stamp, &ros::encode(&cmd).unwrap());
            if run < 2 {
                // The heading as it comes back from the wire's quaternion.
                let theta = geometry::yaw(&geometry::planar(&ros::Pose {
                    orientation: ros::Quaternion::from_yaw(1.0),
                    ..Default::default()
                }));
                let v = 0.5 + 0.001 * k as f64;
                let st = ros::Time::from_seconds(stamp).seconds();
                runs[run].push(Record {
                    t: st,
                    x,
                    y,
                    theta,
                    v,
                    omega: 0.2,
                    d: field.sample(Point2::new(x, y)),
                    c: Some(c),
                });
            }
        }
    }
    bag.writer.finish().unwrap();
    runs
}

fn metrics(records: &[Record]) -> serde_json::Value {
    let mut e = MetricsEngine::new(0.5).unwrap();
    for r in records {
        e.push(r).unwrap();
    }
    serde_json::to_value(e.metrics()).unwrap()
}

#[test]
fn a_ros2_bag_replays_into_the_reports_of_its_runs() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("robot.mcap");
    let runs = write_bag(&path);
    assert!(!runs[0].is_empty() && !runs[1].is_empty());
    let out = Command::new(env!("CARGO_BIN_EXE_fleet-agent"))
        .args([
            "replay",
            "robot.mcap",
            "--namespace",
            "bot",
            "--robot",
            "bot",
            "--planner",
            "teb",
        ])
        .args(["--format", "json"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let reports = json["reports"].as_array().unwrap();
    // Run 1 reaches its goal (within 0.3 m of (1, 4)) before the second goal, which starts
    // run 2; the end of the bag cuts run 2.
    assert_eq!(reports.len(), 2, "{json:#}");
    assert_eq!(reports[0]["outcome"], "reached");
    assert_eq!(reports[0]["robot"], "bot");
    assert_eq!(reports[0]["planner"], "teb");
    assert_eq!(reports[0]["records"], runs[0].len());
    assert_eq!(reports[0]["metrics"], metrics(&runs[0]));
    assert_eq!(reports[1]["outcome"], "aborted");
    assert_eq!(reports[1]["reason"], "the bag ended during the run");
    assert_eq!(reports[1]["records"], runs[1].len());
    assert_eq!(reports[1]["metrics"], metrics(&runs[1]));
}

#[test]
fn a_truncated_bag_is_an_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("robot.mcap");
    write_bag(&path);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_fleet-agent"))
        .args(["replay", "robot.mcap", "--namespace", "bot"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("robot.mcap: reading stopped early"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // What was read before the cut is still reported.
    assert!(String::from_utf8_lossy(&out.stdout).contains("aborted"));
}
