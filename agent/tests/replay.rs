//! `fleet-agent replay` on ROS 2 bags written here with the `mcap` crate in the layout that
//! `ros2 bag record -s mcap` produces: profile `ros2`, one schema per type (encoding
//! `ros2msg`, the `.msg` text), one channel per topic (message encoding `cdr`).

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;
use std::process::Command;

use fleet_core::distance::DistanceField;
use fleet_core::geometry::{self, Point2, Pose2};
use fleet_core::metrics::{MetricsEngine, Record};
use fleet_proto::report::Person;
use fleet_proto::ros;
use mcap::records::MessageHeader;

mod common;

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
            (
                "/bot/tf",
                "tf2_msgs/msg/TFMessage",
                "geometry_msgs/TransformStamped[] transforms\n",
            ),
            (
                "/bot/local_costmap/costmap",
                "nav_msgs/msg/OccupancyGrid",
                GRID_MSG,
            ),
            (
                "/bot/people",
                "people_msgs/msg/People",
                "std_msgs/Header header\npeople_msgs/Person[] people\n",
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
    common::map_msg(100, 100, |column, _| column == 0)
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
    let field = common::map_field(&g);
    let mut bag = Bag::create(path);
    bag.write("/bot/map", 99.0, &ros::encode(&g).unwrap());
    let mut runs = [Vec::new(), Vec::new()];
    let mut t = 100.0;
    bag.write("/bot/odom", t, &odom(t, 1.0, 1.0, 0.0));
    bag.write("/bot/goal_pose", t, &goal(t, 1.0, 4.0));
    let mut run = 0;
    let mut seen: Option<(f64, Person)> = None;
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
        // A people tracker at 10 Hz: one person walking down x = 1.8 at 0.4 m/s.
        if k % 5 == 0 {
            let person = Person {
                x: 1.8,
                y: 4.0 - 0.4 * (t - 100.0),
                vx: 0.0,
                vy: -0.4,
            };
            let msg = ros::People {
                header: header(t),
                people: vec![ros::Person {
                    name: "walker".into(),
                    position: ros::Point {
                        x: person.x,
                        y: person.y,
                        z: 0.0,
                    },
                    velocity: ros::Point {
                        x: person.vx,
                        y: person.vy,
                        z: 0.0,
                    },
                    reliability: 1.0,
                    ..Default::default()
                }],
            };
            bag.write("/bot/people", t, &ros::encode(&msg).unwrap());
            seen = Some((ros::Time::from_seconds(t).seconds(), person));
        }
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
                    people: seen
                        .filter(|(at, _)| (st - at).abs() <= 0.5)
                        .map(|(_, p)| vec![p])
                        .unwrap_or_default(),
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

/// The offline engine's metrics on `records`, as the JSON output carries them.
fn metrics(records: &[Record]) -> serde_json::Value {
    serde_json::to_value(common::offline(records)).unwrap()
}

/// `fleet-agent replay` with `args` and `--format json`, run in `dir`: it succeeds, and this
/// is what it printed.
fn replay_json(dir: &Path, args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_fleet-agent"))
        .arg("replay")
        .args(args)
        .args(["--format", "json"])
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn a_ros2_bag_replays_into_the_reports_of_its_runs() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("robot.mcap");
    let runs = write_bag(&path);
    assert!(!runs[0].is_empty() && !runs[1].is_empty());
    let json = replay_json(
        dir.path(),
        &[
            "robot.mcap",
            "--namespace",
            "bot",
            "--robot",
            "bot",
            "--planner",
            "teb",
        ],
    );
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
    // The people of the bag's tracker: the social metrics of the engine on those records.
    for (report, run) in reports.iter().zip(&runs) {
        let mut engine = MetricsEngine::with_robot_radius(0.5, 0.25).unwrap();
        for r in run {
            engine.push(r).unwrap();
        }
        let want = engine.extra_metrics();
        assert!(want.min_person_distance.is_some());
        for metric in fleet_proto::metrics::ExtraMetric::SOCIAL {
            let got = report["extra_metrics"][metric.name()].as_f64();
            let want = want.get(metric);
            let same = match (got, want) {
                (Some(a), Some(b)) => (a - b).abs() <= 1e-9,
                (a, b) => a == b,
            };
            assert!(same, "{}: {got:?} vs {want:?}", metric.name());
        }
    }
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

/// `parent -> child` at `t`: the pose `p` of the child in the parent.
fn tf_msg(parent: &str, child: &str, t: f64, p: &Pose2) -> Vec<u8> {
    ros::encode(&ros::TFMessage {
        transforms: vec![common::transform(parent, child, t, p, 0.0)],
    })
    .unwrap()
}

/// A nav2 robot's bag: odometry in `odom` (which starts at map (2, 3) turned 0.5 rad), TF
/// `map -> odom` at 20 Hz and `odom -> base_footprint` at 50 Hz, and a local costmap in
/// `odom` with an obstacle; replayed with the distances from the costmap, the records hold
/// the map-frame poses and the costmap's distances.
#[test]
fn a_nav2_bag_replays_through_tf_and_the_local_costmap() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nav2.mcap");
    let spawn = geometry::pose(2.0, 3.0, 0.5);
    // The costmap: 8 m x 8 m of 0.1 m cells in odom, from (-2, -2), one lethal cell at odom
    // (2.05, 1.05) and an inflated one beside it (not an obstacle).
    let (n, res) = (80_usize, 0.1_f64);
    let mut cells = vec![0_i8; n * n];
    cells[30 * n + 40] = 100;
    cells[30 * n + 41] = 99;
    let (costmap, geometry) = common::costmap(
        ros::Header::at(100.0, "odom"),
        res,
        n,
        &geometry::pose(-2.0, -2.0, 0.0),
        cells.clone(),
    );
    let mask: Vec<bool> = cells.iter().map(|&v| v == 100).collect();
    let field = DistanceField::from_mask(geometry, &mask);

    let mut bag = Bag::create(&path);
    bag.write(
        "/bot/local_costmap/costmap",
        100.0,
        &ros::encode(&costmap).unwrap(),
    );
    let goal_map = spawn * Point2::new(3.0, 0.0);
    let mut expected = Vec::new();
    let mut reached = false;
    for k in 0..=150 {
        let t = 100.0 + 0.02 * k as f64;
        // Straight along odom's x axis at 1 m/s; odom itself is where the robot spawned.
        let in_odom = geometry::pose(0.02 * k as f64, 0.0, 0.0);
        if k % 5 == 0 || k % 5 == 3 {
            bag.write("/bot/tf", t, &tf_msg("map", "odom", t, &spawn));
        }
        bag.write("/bot/tf", t, &tf_msg("odom", "base_footprint", t, &in_odom));
        let mut odom = ros::Odometry::planar(ros::Header::at(t, "odom"), 0.0, 0.0, 0.0, 1.0, 0.0);
        odom.child_frame_id = "base_footprint".into();
        odom.pose.pose = geometry::to_ros(&in_odom);
        bag.write("/bot/odom", t, &ros::encode(&odom).unwrap());
        if k == 0 {
            bag.write("/bot/goal_pose", t, &goal(t, goal_map.x, goal_map.y));
        }
        let map_pose = spawn * in_odom;
        if (Point2::from(map_pose.translation.vector) - goal_map).norm() <= 0.3 {
            reached = true;
        }
        if k % 2 == 1 {
            let stamp = t + 0.005;
            let cmd = ros::TwistStamped {
                header: header(stamp),
                twist: ros::Twist::default(),
            };
            bag.write("/bot/cmd_vel", stamp, &ros::encode(&cmd).unwrap());
            if !reached {
                expected.push(Record {
                    people: Vec::new(),
                    t: ros::Time::from_seconds(stamp).seconds(),
                    x: map_pose.translation.x,
                    y: map_pose.translation.y,
                    theta: 0.5,
                    v: 1.0,
                    omega: 0.0,
                    d: field.sample(Point2::from(in_odom.translation.vector)),
                    c: None,
                });
            }
        }
    }
    bag.writer.finish().unwrap();

    let json = replay_json(
        dir.path(),
        &[
            "nav2.mcap",
            "--namespace",
            "bot",
            "--distance-from",
            "local-costmap",
        ],
    );
    let reports = json["reports"].as_array().unwrap();
    assert_eq!(reports.len(), 1, "{json:#}");
    let r = &reports[0];
    assert_eq!(r["outcome"], "reached", "{r:#}");
    assert_eq!(r["rejected_records"], 0, "{r:#}");
    assert_eq!(r["records"], expected.len());
    assert_eq!(r["sources"]["pose"], "tf");
    assert_eq!(r["sources"]["distance"], "local-costmap");
    assert_eq!(r["sources"]["distance_frame"], "odom");
    let want = metrics(&expected);
    for (name, value) in want.as_object().unwrap() {
        let (a, b) = (r["metrics"][name].as_f64(), value.as_f64());
        let ok = match (a, b) {
            (Some(a), Some(b)) => (a - b).abs() <= 1e-9 * a.abs().max(1.0),
            (a, b) => a == b,
        };
        assert!(ok, "{name}: {a:?} vs {b:?}");
    }
    // The obstacle is in the costmap only: the closest distance is the costmap's.
    let d_o = r["metrics"]["min_obstacle_distance"].as_f64().unwrap();
    assert!(d_o < 1.2, "{d_o}");
}
