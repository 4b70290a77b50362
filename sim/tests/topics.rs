//! A simulated robot on Zenoh looks like a ROS 2 robot behind `zenoh-bridge-ros2dds`: its CDR
//! topics decode with the agent's decoders, their stamps and rates are the simulator's, and
//! the same seed gives the same trajectory at any speedup.

use std::sync::Arc;
use std::time::Duration;

use fleet_core::topics::{decode, CmdVelType, Input, Topic, TopicNames};
use fleet_edge::ZenohArgs;
use fleet_sim::episode::EpisodeConfig;
use fleet_sim::fleet::{self, EpisodeClock, FleetPlan, SimRobot, TaskSource};
use fleet_sim::maps::SimMap;
use fleet_sim::planners::PlannerKind;
use fleet_sim::robot::RobotLimits;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap()
}

fn robot(speedup: f64) -> SimRobot {
    let plan = FleetPlan {
        robots: 1,
        planners: vec![PlannerKind::Rpp],
        maps: vec![Arc::new(SimMap::builtin("room02").unwrap())],
        tasks: TaskSource::Mrpb,
        runs: Some(1),
        passes: 1,
        seed: 3,
        limits: RobotLimits::default(),
        // Ground truth in the map frame on one clock: what these tests check.
        episode: EpisodeConfig::default(),
        people: Vec::new(),
        speedup,
        clock: EpisodeClock::Continuous,
        epoch: 1_000_000.0,
    };
    let (mut robots, skipped) = fleet::assemble(&plan).unwrap();
    assert!(skipped.is_empty());
    let mut r = robots.remove(0);
    r.map_lead = Duration::from_millis(200);
    r
}

/// Every message the robot publishes, decoded with the agent's decoders, in order.
async fn record(speedup: f64) -> Vec<(Topic, Input)> {
    let port = free_port();
    let listener = ZenohArgs::loopback(Some(port), &[]).open().await.unwrap();
    let (tx, rx) = flume::unbounded();
    let names = TopicNames::default();
    let topics: Vec<(String, Topic)> = Topic::ALL
        .into_iter()
        .map(|t| (names.resolve("robot1", t), t))
        .collect();
    let _sub = listener
        .declare_subscriber("robot1/**")
        .callback(move |s| {
            let key = s.key_expr().to_string();
            let topic = topics.iter().find(|(k, _)| *k == key).map(|(_, t)| *t);
            let topic = topic.unwrap_or_else(|| panic!("unexpected key {key}"));
            let input = decode(
                topic,
                &s.payload().to_bytes(),
                &s.encoding().to_string(),
                CmdVelType::Auto,
            )
            .unwrap_or_else(|e| panic!("{key} decodes: {e}"));
            tx.send((topic, input)).unwrap();
        })
        .await
        .unwrap();
    let session = ZenohArgs::loopback(None, &[port]).open().await.unwrap();
    let (dtx, drx) = flume::unbounded();
    fleet::drive(session.clone(), robot(speedup), dtx)
        .await
        .unwrap();
    let done = drx.recv().unwrap();
    assert_eq!(done.outcome.name(), "reached");
    tokio::time::sleep(Duration::from_millis(300)).await;
    session.close().await.unwrap();
    rx.drain().collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn topics_decode_with_the_agents_decoders_at_the_documented_rates() {
    let got = record(20.0).await;
    let count = |t: Topic| got.iter().filter(|(topic, _)| *topic == t).count();
    assert!(count(Topic::Map) >= 2, "the map at start and with the run");
    // The goal goes through nav2's action, not on goal_pose: accepted, executing, succeeded.
    assert_eq!(count(Topic::Goal), 0);
    // A robot without people has no people tracker.
    assert_eq!(count(Topic::People), 0);
    let statuses: Vec<Vec<i8>> = got
        .iter()
        .filter_map(|(_, i)| match i {
            Input::GoalStatuses { statuses, .. } => {
                Some(statuses.iter().map(|s| s.status).collect())
            }
            _ => None,
        })
        .collect();
    use fleet_proto::ros::goal_status::{ACCEPTED, EXECUTING, SUCCEEDED};
    assert_eq!(statuses, [[ACCEPTED], [EXECUTING], [SUCCEEDED]]);
    // The plan at the start and every simulated second; its last pose is the task's goal.
    assert!(count(Topic::Plan) >= 2);
    let plan_goal = got.iter().find_map(|(_, i)| match i {
        Input::Plan { goal, frame, .. } => Some((frame.clone(), *goal)),
        _ => None,
    });
    let (frame, plan_goal) = plan_goal.expect("a plan");
    assert_eq!(frame, "map");
    assert!(plan_goal.is_some());
    // Feedback at 10 Hz, and the bumper with it, never touching on a reached run.
    let feedback = count(Topic::NavigateToPoseFeedback) as f64;
    assert!(count(Topic::Contact) as f64 >= feedback);
    assert!(got
        .iter()
        .all(|(_, i)| !matches!(i, Input::Contact { touching: true, .. })));
    // The run's start event (its task and seed) and its end event.
    assert_eq!(count(Topic::RunEvent), 2);
    let start = got.iter().find_map(|(_, i)| match i {
        Input::RunEvent(e) if e.event == fleet_proto::report::RunEventKind::Start => {
            Some(e.clone())
        }
        _ => None,
    });
    let start = start.expect("a start event");
    assert!(start.task.is_some() && start.seed.is_some(), "{start:?}");
    let odom: Vec<f64> = got
        .iter()
        .filter_map(|(_, i)| match i {
            Input::Odometry { stamp, .. } => Some(*stamp),
            _ => None,
        })
        .collect();
    // After the pose at the start, one odometry every 0.02 s of simulated time (50 Hz).
    for w in odom[1..].windows(2) {
        assert!(
            (w[1] - w[0] - 0.02).abs() < 1e-6,
            "odometry period {}",
            w[1] - w[0]
        );
    }
    let t = odom[odom.len() - 1] - odom[1];
    let cmds = count(Topic::CmdVel) as f64;
    // 10 planner calls per simulated second, each with its compute time just before.
    assert!((cmds / t - 10.0).abs() < 0.2, "{cmds} commands in {t} s");
    assert!(
        (feedback / t - 10.0).abs() < 0.3,
        "{feedback} feedbacks in {t} s"
    );
    assert_eq!(count(Topic::ComputeTime), count(Topic::CmdVel));
    // The stamps are the simulated clock, from the configured epoch.
    assert!(odom[0] >= 1_000_000.0 && odom[0] < 1_000_001.0);
    // Each command directly follows its compute time.
    for (k, (topic, _)) in got.iter().enumerate() {
        if *topic == Topic::CmdVel {
            assert_eq!(got[k - 1].0, Topic::ComputeTime);
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn same_seed_same_trajectory_at_any_speedup() {
    let poses = |got: Vec<(Topic, Input)>| -> Vec<(f64, f64, f64)> {
        got.into_iter()
            .filter_map(|(_, i)| match i {
                Input::Odometry { stamp, pose, .. } => {
                    Some((stamp, pose.translation.x, pose.translation.y))
                }
                _ => None,
            })
            .collect()
    };
    let a = poses(record(10.0).await);
    let b = poses(record(25.0).await);
    assert_eq!(a, b);
}
