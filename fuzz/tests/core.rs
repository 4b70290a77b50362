//! The core's readers of outside bytes, fuzzed: every topic's payload decoded (and a decoded
//! grid turned into its distance field), run logs, and maps from YAML text and image bytes.
//! Nothing may panic; what is refused is an error. `FLEET_FUZZ_CASES` sets the budget.

use std::io::Cursor;
use std::path::Path;

use fleet_core::distance::DistanceField;
use fleet_core::map::{OccupancyGrid, UnknownCells};
use fleet_core::runlog::LogReader;
use fleet_core::topics::{self, CmdVelType, Input, Topic};
use fleet_fuzz::{config, mutated, mutated_text};
use fleet_proto::ros;
use proptest::prelude::*;

/// A valid message of every topic, as the robot would send it.
fn topic_seeds() -> Vec<Vec<u8>> {
    let header = ros::Header::at(12.5, "map");
    let pose = ros::Pose {
        position: ros::Point {
            x: 1.0,
            y: 2.0,
            z: 0.0,
        },
        orientation: ros::Quaternion::from_yaw(0.3),
    };
    let grid = ros::OccupancyGrid {
        header: header.clone(),
        info: ros::MapMetaData {
            resolution: 0.05,
            width: 8,
            height: 6,
            ..Default::default()
        },
        data: (0..48).map(|k| if k % 7 == 0 { 100 } else { 0 }).collect(),
    };
    let transform = ros::TransformStamped {
        header: header.clone(),
        child_frame_id: "odom".into(),
        ..Default::default()
    };
    let scan = ros::LaserScan {
        header: ros::Header::at(12.5, "base_scan"),
        angle_min: -1.0,
        angle_max: 1.0,
        angle_increment: 0.5,
        range_min: 0.1,
        range_max: 12.0,
        ranges: vec![1.0, 2.0, f32::INFINITY, 0.05, 3.0],
        ..Default::default()
    };
    let encode = |r: Result<Vec<u8>, ros::CdrError>| r.expect("a valid message encodes");
    vec![
        encode(ros::encode(&ros::Odometry::planar(
            header.clone(),
            1.0,
            2.0,
            0.3,
            0.5,
            0.1,
        ))),
        encode(ros::encode(&ros::Twist::default())),
        encode(ros::encode(&ros::TwistStamped {
            header: header.clone(),
            twist: ros::Twist::default(),
        })),
        encode(ros::encode(&grid)),
        encode(ros::encode(&ros::PoseStamped {
            header: header.clone(),
            pose,
        })),
        encode(ros::encode(&ros::Float64 { data: 0.004 })),
        encode(ros::encode(&ros::TFMessage {
            transforms: vec![transform.clone(), transform],
        })),
        encode(ros::encode(&ros::PoseWithCovarianceStamped {
            header,
            pose: ros::PoseWithCovariance {
                pose,
                covariance: [0.0; 36],
            },
        })),
        encode(ros::encode(&scan)),
        encode(ros::encode(&ros::People {
            header: ros::Header::at(3.0, "odom"),
            people: vec![
                ros::Person {
                    name: "a".into(),
                    position: ros::Point {
                        x: 1.0,
                        y: 2.0,
                        z: 0.0,
                    },
                    velocity: ros::Point {
                        x: 0.5,
                        y: 0.0,
                        z: 0.0,
                    },
                    reliability: 0.9,
                    tagnames: vec!["id".into()],
                    tags: vec!["1".into()],
                },
                ros::Person::default(),
            ],
        })),
        br#"{"event": "end", "outcome": "reached"}"#.to_vec(),
    ]
}

/// What the agent does with a decoded message that costs the most: a grid's distance field,
/// a scan's points.
fn use_input(input: Input) {
    match input {
        Input::Map { grid, .. } => {
            let field = DistanceField::from_grid(&grid, UnknownCells::Free);
            let _ = field.sample(fleet_core::geometry::Point2::new(0.1, 0.1));
        }
        Input::Costmap { grid, .. } => {
            let _ = DistanceField::from_costmap(&grid, 100);
            // What the agent builds of a costmap (computed where sampled up to
            // `SAMPLED_MAX_CELLS`), sampled where the robot would be.
            let field = DistanceField::local_costmap(&grid, 100);
            let _ = field.sample(fleet_core::geometry::Point2::new(0.1, 0.1));
        }
        Input::Scan { points, .. } => {
            assert!(points.iter().all(|p| p.x.is_finite() && p.y.is_finite()));
        }
        Input::People { people, .. } => {
            assert!(people.len() <= fleet_proto::bounds::MAX_PEOPLE);
            assert!(people.iter().all(|p| p.position.x.is_finite()
                && p.position.y.is_finite()
                && p.velocity.x.is_finite()
                && p.velocity.y.is_finite()));
        }
        _ => {}
    }
}

proptest! {
    #![proptest_config(config(512))]

    #[test]
    fn topic_payloads(
        bytes in mutated(topic_seeds()),
        topic in proptest::sample::select(Topic::ALL.to_vec()),
        cmd_vel in proptest::sample::select(vec![CmdVelType::Auto, CmdVelType::Twist, CmdVelType::TwistStamped]),
    ) {
        if let Ok(input) = topics::decode(topic, &bytes, "", cmd_vel) {
            use_input(input);
        }
    }

    #[test]
    fn run_logs(text in mutated_text(vec![
        "0.0 0 0 0 0.5 0 1.2 0.002\n0.1 0.05 0 0 0.5 0 1.1 0.003\n0.2 0.1 0 0.01 0.5 0.1 1.0\n".into(),
        "t,x,y,theta,v,omega,d,c\n0,0,0,0,0.5,0,1.2,0.002\n0.1,0.05,0,0,0.5,0,1.1,\n".into(),
        "# comment\n\nv,t,x,y,omega,theta\n1,0,0,0,0,0\n1,0.1,0.1,0,0,0\n".into(),
    ])) {
        if let Ok(reader) = LogReader::new("fuzz.log", Cursor::new(text.into_bytes())) {
            for record in reader.take(10_000) {
                let _ = record;
            }
        }
    }

    #[test]
    fn map_yaml(yaml in mutated_text(vec![
        "image: map.pgm\nresolution: 0.05\norigin: [-1.0, -2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n".into(),
        "image: map.pgm\nmode: scale\nresolution: 0.1\norigin: [0, 0, 0.5]\nnegate: 1\noccupied_thresh: 0.5\nfree_thresh: 0.2\n".into(),
    ])) {
        let _ = OccupancyGrid::from_files(&yaml, Path::new("map.yaml"), &pgm(4, 3));
    }

    #[test]
    fn map_images(image in mutated(vec![pgm(6, 5), pgm(1, 1), b"P2\n3 2\n255\n0 128 255\n255 0 9\n".to_vec()])) {
        let yaml = "image: map.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";
        if let Ok(grid) = OccupancyGrid::from_files(yaml, Path::new("map.yaml"), &image) {
            let _ = DistanceField::from_grid(&grid, UnknownCells::Obstacle);
        }
    }
}

/// A binary PGM of `w` x `h` cells with a few dark ones.
fn pgm(w: usize, h: usize) -> Vec<u8> {
    let mut bytes = format!("P5\n{w} {h}\n255\n").into_bytes();
    bytes.extend((0..w * h).map(|k| if k % 3 == 0 { 0 } else { 254 }));
    bytes
}
