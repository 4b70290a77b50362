//! A run's end on a 4000 x 4000 map (400 m x 400 m of 0.1 m cells, a pillar every 2 m): the
//! message that ends the run, through the agent's node, which leaves the reference path to a
//! search off the record path (`node_message_ending_a_run`), beside the same message through
//! a tracker that searches where the run ends, as the agent did before
//! (`tracker_message_ending_a_run_with_the_search`).

use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use fleet_agent::node::{Action, Event, Node, NodeConfig};
use fleet_core::distance::DistanceField;
use fleet_core::geometry::Pose2;
use fleet_core::map::{GridGeometry, OccupancyGrid, UnknownCells};
use fleet_core::runs::{RunTracker, TrackerConfig};
use fleet_core::topics::{decode, CmdVelType, Topic};
use fleet_proto::ros;

const SIDE: u32 = 4000;

fn field() -> Arc<DistanceField> {
    let cells = (0..SIDE * SIDE)
        .map(|k| {
            let (i, j) = (k % SIDE, k / SIDE);
            if i % 20 == 10 && j % 20 == 10 {
                100
            } else {
                0
            }
        })
        .collect();
    let geometry = GridGeometry {
        resolution: 0.1,
        width: SIDE,
        height: SIDE,
        origin: Pose2::identity(),
    };
    let grid = OccupancyGrid::new(geometry, cells).expect("grid");
    Arc::new(DistanceField::from_grid(&grid, UnknownCells::Free))
}

/// A run from (2, 2) to (398, 398), each 1.34 m from the nearest pillars: its goal and first
/// record, then the odometry at the goal that ends it (reached).
fn run(t: f64) -> (Vec<(Topic, Vec<u8>)>, Vec<u8>) {
    let goal = ros::PoseStamped {
        header: ros::Header::at(t, "map"),
        pose: ros::Pose {
            position: ros::Point {
                x: 398.0,
                y: 398.0,
                z: 0.0,
            },
            orientation: ros::Quaternion::from_yaw(0.0),
        },
    };
    let odom = |t: f64, x: f64| {
        let msg = ros::Odometry::planar(ros::Header::at(t, "map"), x, x, 0.0, 1.0, 0.0);
        ros::encode(&msg).expect("cdr")
    };
    let cmd = ros::encode(&ros::Twist::default()).expect("cdr");
    let before = vec![
        (Topic::Goal, ros::encode(&goal).expect("cdr")),
        (Topic::Odometry, odom(t, 2.0)),
        (Topic::CmdVel, cmd),
    ];
    (before, odom(t + 1.0, 398.0))
}

fn message(topic: Topic, payload: &[u8]) -> Event<'_> {
    Event::Message {
        topic,
        payload,
        encoding: "application/cdr",
        received: 1.7e9,
    }
}

fn config() -> TrackerConfig {
    let mut config = TrackerConfig::new("bench", "dwa");
    config.run_timeout = 1e12;
    config
}

fn bench(c: &mut Criterion) {
    let field = field();
    let mut g = c.benchmark_group("run_end_4000x4000");
    g.bench_function("node_message_ending_a_run", |b| {
        let mut tracker = RunTracker::new(config()).expect("valid settings");
        tracker.set_field(field.clone());
        let mut n = 0u64;
        let mut node = Node::new(NodeConfig::new("fleet"), tracker, move || {
            n += 1;
            format!("run-{n}")
        });
        // The message ends the run and leaves its search to the edge.
        let (before, end) = run(900.0);
        let now = Instant::now();
        for (topic, payload) in &before {
            node.handle(now, message(*topic, payload));
        }
        let actions = node.handle(now, message(Topic::Odometry, &end));
        let Some(Action::ComputeReference { run_id, .. }) = actions
            .into_iter()
            .find(|a| matches!(a, Action::ComputeReference { .. }))
        else {
            panic!("the run's end asks for its reference path");
        };
        node.handle(
            now,
            Event::ReferenceComputed {
                run_id,
                length: Err(fleet_core::reference::Stopped),
            },
        );
        let mut t = 1000.0;
        let mut longest = Duration::ZERO;
        b.iter_custom(|iters| {
            let mut held = Duration::ZERO;
            for _ in 0..iters {
                t += 10.0;
                let (before, end) = run(t);
                let now = Instant::now();
                for (topic, payload) in &before {
                    node.handle(now, message(*topic, payload));
                }
                let start = Instant::now();
                let actions = black_box(node.handle(now, message(Topic::Odometry, &end)));
                let took = start.elapsed();
                held += took;
                longest = longest.max(took);
                // The search, as the edge would answer it (untimed): stopped at once here.
                for action in actions {
                    if let Action::ComputeReference { run_id, .. } = action {
                        node.handle(
                            now,
                            Event::ReferenceComputed {
                                run_id,
                                length: Err(fleet_core::reference::Stopped),
                            },
                        );
                    }
                }
            }
            held
        });
        // The figure is the longest, not the mean: said beside criterion's.
        eprintln!("node_message_ending_a_run: longest {longest:?} over every iteration");
    });
    g.sample_size(10);
    g.measurement_time(Duration::from_secs(20));
    g.bench_function("tracker_message_ending_a_run_with_the_search", |b| {
        let mut tracker = RunTracker::new(config()).expect("valid settings");
        tracker.set_field(field.clone());
        // The message ends the run with its search: a reference across the map.
        let (before, end) = run(900.0);
        for (topic, payload) in &before {
            let input = decode(*topic, payload, "", CmdVelType::Auto).expect("decodes");
            tracker.handle(input, || "run".to_owned());
        }
        let input = decode(Topic::Odometry, &end, "", CmdVelType::Auto).expect("decodes");
        let reference = tracker
            .handle(input, || "run".to_owned())
            .into_iter()
            .find_map(|o| match o {
                fleet_core::runs::Output::RunEnded(r) => r.reference_length,
                _ => None,
            });
        assert!(reference.is_some_and(|r| r > 500.0), "{reference:?}");
        let mut t = 1000.0;
        b.iter_custom(|iters| {
            let mut held = Duration::ZERO;
            for _ in 0..iters {
                t += 10.0;
                let (before, end) = run(t);
                for (topic, payload) in &before {
                    let input = decode(*topic, payload, "", CmdVelType::Auto).expect("decodes");
                    tracker.handle(input, || "run".to_owned());
                }
                let start = Instant::now();
                let input = decode(Topic::Odometry, &end, "", CmdVelType::Auto).expect("decodes");
                black_box(tracker.handle(input, || "run".to_owned()));
                held += start.elapsed();
            }
            held
        });
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
