//! `fleet-agent replay` on hostile bags: a recorded ROS 2 bag (MCAP) mutated byte by byte.
//! Nothing may panic; a damaged bag gives the reports up to the damage and says why it
//! stopped. `FLEET_FUZZ_CASES` sets the budget.

use std::io::Cursor;
use std::sync::OnceLock;

use fleet_agent::replay::{replay, ReplayOptions};
use fleet_core::map::UnknownCells;
use fleet_core::runs::TrackerConfig;
use fleet_core::topics::{CmdVelType, TopicNames};
use fleet_fuzz::{config, mutated};
use fleet_proto::ros;
use proptest::prelude::*;

/// A small bag as `ros2 bag record -s mcap` writes it: a goal, odometry and commands.
fn bag_seed() -> &'static Vec<u8> {
    static SEED: OnceLock<Vec<u8>> = OnceLock::new();
    SEED.get_or_init(|| {
        let mut out = Vec::new();
        let mut writer = mcap::WriteOptions::new()
            .profile("ros2")
            .chunk_size(Some(512))
            .create(Cursor::new(&mut out))
            .expect("bag writer");
        let mut channel = |topic: &str, ty: &str| {
            let schema = writer.add_schema(ty, "ros2msg", b"").expect("schema");
            writer
                .add_channel(schema, topic, "cdr", &Default::default())
                .expect("channel")
        };
        let odom = channel("/bot/odom", "nav_msgs/msg/Odometry");
        let cmd = channel("/bot/cmd_vel", "geometry_msgs/msg/Twist");
        let goal = channel("/bot/goal_pose", "geometry_msgs/msg/PoseStamped");
        let mut put = |channel: u16, t: f64, data: Vec<u8>| {
            let ns = (t * 1e9) as u64;
            writer
                .write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: channel,
                        sequence: 0,
                        log_time: ns,
                        publish_time: ns,
                    },
                    &data,
                )
                .expect("message");
        };
        let goal_msg = ros::PoseStamped {
            header: ros::Header::at(0.0, "map"),
            pose: ros::Pose {
                position: ros::Point {
                    x: 1.0,
                    y: 0.0,
                    z: 0.0,
                },
                orientation: ros::Quaternion::from_yaw(0.0),
            },
        };
        put(goal, 0.0, ros::encode(&goal_msg).expect("goal"));
        for k in 0..20 {
            let t = 0.05 * f64::from(k) + 0.01;
            let o = ros::Odometry::planar(
                ros::Header::at(t, "map"),
                0.05 * f64::from(k),
                0.0,
                0.0,
                1.0,
                0.0,
            );
            put(odom, t, ros::encode(&o).expect("odometry"));
            put(
                cmd,
                t + 0.001,
                ros::encode(&ros::Twist::default()).expect("twist"),
            );
        }
        writer.finish().expect("finished");
        drop(writer);
        out
    })
}

fn options() -> ReplayOptions {
    ReplayOptions {
        tracker: TrackerConfig::new("bot", "dwa"),
        namespace: "bot".into(),
        topics: TopicNames::default(),
        cmd_vel_type: CmdVelType::Auto,
        unknown: UnknownCells::Free,
    }
}

#[test]
fn the_seed_bag_replays_to_one_run() {
    let replay = replay(Cursor::new(bag_seed().clone()), &options()).expect("replay");
    assert_eq!(replay.reports.len(), 1, "{replay:?}");
    assert!(replay.error.is_none(), "{replay:?}");
}

proptest! {
    #![proptest_config(config(256))]

    #[test]
    fn bags(bytes in mutated(vec![bag_seed().clone()])) {
        if let Ok(replay) = replay(Cursor::new(bytes), &options()) {
            for report in &replay.reports {
                prop_assert!(serde_json::to_string(report).is_ok());
            }
        }
    }
}
