//! A simulated robot as nav2 shows it, seen from outside over real Zenoh sessions on loopback
//! (multicast scouting off, a port of its own per recording), every message decoded with the
//! agent's decoders (`fleet_core::topics`, the TF buffer of `fleet_core::tf`). The
//! simulator's truth comes from running the same episodes again offline: with the same seed
//! they are the same episodes (the compute time the edge measures does not steer them).
//!
//! What must hold: the robot's map pose through TF equals the truth within float error; the
//! odometry alone is off by the spawn pose plus the drift; the clock starts from zero at each
//! episode; the scan's ranges are those of a reference ray cast (a 1 mm march over the grid
//! the robot publishes as `/map`, and the people); the costmap holds the people near the
//! robot, and nothing of `/map` beyond its 6 m window; the same seed gives the same
//! trajectories, people included, at any speedup.

use std::sync::Arc;
use std::time::Duration;

use fleet_core::geometry::{Point2, Pose2, Vector2};
use fleet_core::map::OccupancyGrid;
use fleet_core::tf::{self, TfBuffer};
use fleet_core::topics::{decode, CmdVelType, Input, Topic, TopicNames};
use fleet_edge::ZenohArgs;
use fleet_proto::ros;
use fleet_sim::episode::{Episode, EpisodeConfig, DEFAULT_ODOM_DRIFT};
use fleet_sim::fleet::{self, EpisodeClock, FleetPlan, SimRobot, TaskSource};
use fleet_sim::maps::SimMap;
use fleet_sim::planners::PlannerKind;
use fleet_sim::robot::RobotLimits;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

const PEOPLE: usize = 6;

fn robot(speedup: f64) -> SimRobot {
    let plan = FleetPlan {
        robots: 1,
        planners: vec![PlannerKind::Dwa],
        maps: vec![Arc::new(SimMap::builtin("room02").expect("built-in map"))],
        tasks: TaskSource::Mrpb,
        runs: Some(2),
        passes: 1,
        seed: 5,
        limits: RobotLimits::default(),
        episode: EpisodeConfig::nav2(PEOPLE),
        people: vec![PEOPLE],
        speedup,
        clock: EpisodeClock::Reset,
        epoch: 0.0,
    };
    let (mut robots, skipped) = fleet::assemble(&plan).expect("a fleet");
    assert!(skipped.is_empty());
    let mut r = robots.remove(0);
    r.map_lead = Duration::from_millis(200);
    r.match_wait = Duration::from_secs(5);
    r
}

/// One message: its topic, the raw payload, and the agent's decoding of it.
struct Message {
    topic: Topic,
    raw: Vec<u8>,
    input: Input,
}

/// Every message the robot publishes, in order.
async fn record(speedup: f64) -> Vec<Message> {
    let port = free_port();
    let listener = ZenohArgs::loopback(Some(port), &[])
        .open()
        .await
        .expect("listener");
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
            let Some(topic) = topics.iter().find(|(k, _)| *k == key).map(|(_, t)| *t) else {
                panic!("unexpected key {key}");
            };
            let raw = s.payload().to_bytes().into_owned();
            let input = decode(topic, &raw, &s.encoding().to_string(), CmdVelType::Auto)
                .unwrap_or_else(|e| panic!("{key} decodes: {e}"));
            tx.send(Message { topic, raw, input }).expect("queue");
        })
        .await
        .expect("subscriber");
    let session = ZenohArgs::loopback(None, &[port])
        .open()
        .await
        .expect("session");
    let (dtx, drx) = flume::unbounded();
    fleet::drive(session.clone(), robot(speedup), dtx)
        .await
        .expect("the robot drives");
    assert_eq!(drx.drain().count(), 2);
    tokio::time::sleep(Duration::from_millis(300)).await;
    session.close().await.expect("close");
    rx.drain().collect()
}

/// What the simulator knew at one tick: the robot's true pose and the people.
struct Truth {
    pose: Pose2,
    people: Vec<Point2<f64>>,
}

/// The robot's two episodes run again offline, tick by tick.
fn truth() -> Vec<Vec<Truth>> {
    let r = robot(1.0);
    r.tasks
        .iter()
        .enumerate()
        .map(|(k, task)| {
            let mut e =
                Episode::with_planner(r.map.clone(), task, r.planner, r.limits, r.episode_of(k))
                    .expect("episode");
            let mut ticks = Vec::new();
            loop {
                let people = e.crowd().people().iter().map(|p| p.position).collect();
                let Some(t) = e.step() else { break };
                ticks.push(Truth {
                    pose: t.truth.pose,
                    people,
                });
            }
            ticks
        })
        .collect()
}

/// The messages split into episodes: a new one at each odometry whose stamp goes back.
fn episodes(got: &[Message]) -> Vec<Vec<&Message>> {
    let mut out: Vec<Vec<&Message>> = vec![Vec::new()];
    let mut last = f64::NEG_INFINITY;
    for m in got {
        if let Input::Odometry { stamp, .. } = m.input {
            if stamp < last - 1.0 {
                out.push(Vec::new());
            }
            last = stamp;
        }
        out.last_mut().expect("an episode").push(m);
    }
    out
}

/// The reference ray cast: a 1 mm march from `origin` along `angle` over the published grid
/// (obstacles: cells of value 100) and the people's discs.
fn marched(grid: &OccupancyGrid, people: &[Point2<f64>], origin: Point2<f64>, angle: f64) -> f64 {
    let dir = Vector2::new(angle.cos(), angle.sin());
    let g = &grid.geometry;
    let occupied = |p: Point2<f64>| {
        let q = g.origin.inverse_transform_point(&p);
        let (i, j) = ((q.x / g.resolution).floor(), (q.y / g.resolution).floor());
        if i < 0.0 || j < 0.0 || i >= f64::from(g.width) || j >= f64::from(g.height) {
            return false;
        }
        grid.data[j as usize * g.width as usize + i as usize] == 100
    };
    let mut t = 0.0;
    while t <= 12.0 {
        let p = origin + dir * t;
        if occupied(p) || people.iter().any(|c| (p - c).norm() <= 0.25) {
            return t;
        }
        t += 0.001;
    }
    f64::INFINITY
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_nav2_robot_seen_from_outside() {
    let got = record(20.0).await;
    let truth = truth();
    let grid = got
        .iter()
        .find_map(|m| match &m.input {
            Input::Map { grid, .. } => Some(grid.clone()),
            _ => None,
        })
        .expect("the map");
    let episodes = episodes(&got);
    assert_eq!(episodes.len(), 2, "two episodes");
    let mut mount = None;
    let mut costmaps_with_people = 0;
    for (e, messages) in episodes.iter().enumerate() {
        let truth = &truth[e];
        let spawn = truth[0].pose;
        let mut buffer = TfBuffer::default();
        let mut tick = 0_usize;
        let mut scans_checked = 0;
        // The first odometry is the robot placed at its start, before the goal; then one per
        // tick.
        let mut placed = false;
        for m in messages {
            match &m.input {
                Input::Transforms {
                    is_static,
                    transforms,
                } => {
                    for t in transforms {
                        if *is_static {
                            mount = Some(tf::planar(&t.transform));
                        }
                        buffer
                            .insert(&t.parent, &t.child, t.stamp, t.transform, *is_static)
                            .expect("a transform the buffer takes");
                    }
                }
                Input::Odometry {
                    stamp,
                    frame,
                    child_frame,
                    pose,
                    ..
                } => {
                    assert_eq!(
                        (frame.as_str(), child_frame.as_str()),
                        ("odom", "base_footprint")
                    );
                    if !placed {
                        placed = true;
                        // The clock starts from zero, and the odometry where its frame starts.
                        assert_eq!(*stamp, 0.0, "episode {e} starts at zero");
                        assert!(pose.translation.vector.norm() < 1e-12);
                        continue;
                    }
                    let want = &truth[tick];
                    assert!(
                        (stamp - 0.02 * tick as f64).abs() < 1e-6,
                        "{stamp} at tick {tick}"
                    );
                    let through_tf = buffer
                        .lookup_planar("map", "base_footprint", *stamp)
                        .expect("the map pose through TF");
                    let off = (through_tf.translation.vector - want.pose.translation.vector).norm();
                    let yaw_off = (through_tf.rotation.angle_to(&want.pose.rotation)).abs();
                    assert!(
                        off < 1e-6 && yaw_off < 1e-6,
                        "tick {tick}: {off} m, {yaw_off} rad"
                    );
                    // The odometry alone: off by the spawn pose plus the drift, which grows
                    // at the default rate.
                    let map_to_odom = buffer
                        .lookup_planar("map", "odom", *stamp)
                        .expect("map -> odom");
                    let drift = (map_to_odom.translation.vector - spawn.translation.vector).norm();
                    assert!(
                        (drift - DEFAULT_ODOM_DRIFT * stamp).abs() < 1e-6,
                        "drift {drift} at {stamp}"
                    );
                    // Undoing the spawn pose alone leaves the drift: the truth is that pose
                    // moved by map -> odom's drift, not the spawn pose's view of the odometry.
                    let alone = spawn * pose;
                    let drifted = map_to_odom * pose;
                    assert!(
                        (drifted.translation.vector - want.pose.translation.vector).norm() < 1e-6
                    );
                    if *stamp > 10.0 {
                        let gap = (alone.translation.vector - want.pose.translation.vector).norm();
                        assert!(gap > 1e-3, "the odometry does not drift: {gap} at {stamp}");
                    }
                    tick += 1;
                }
                Input::Scan { stamp, points, .. } => {
                    let scan: ros::LaserScan = ros::decode(&m.raw).expect("a LaserScan");
                    assert_eq!(scan.ranges.len(), 360);
                    assert_eq!((scan.range_min, scan.range_max), (0.1, 12.0));
                    let valid = scan
                        .ranges
                        .iter()
                        .filter(|r| r.is_finite() && **r >= 0.1)
                        .count();
                    assert_eq!(points.len(), valid);
                    // A scan goes out at the tick of its stamp, after that tick's odometry.
                    let k = (stamp / 0.02).round() as usize;
                    assert_eq!(k + 1, tick);
                    if scans_checked < 3 || k.is_multiple_of(400) {
                        scans_checked += 1;
                        let mount = mount.expect("the laser's mount on tf_static");
                        let laser = truth[k].pose * mount;
                        let o = Point2::from(laser.translation.vector);
                        for (b, &r) in scan.ranges.iter().enumerate() {
                            let a = laser.rotation.angle()
                                + f64::from(scan.angle_min)
                                + b as f64 * f64::from(scan.angle_increment);
                            let want = marched(&grid, &truth[k].people, o, a);
                            if want.is_infinite() {
                                assert!(r.is_infinite(), "beam {b}: {r} for nothing");
                            } else {
                                assert!(
                                    (f64::from(r) - want).abs() < 0.002,
                                    "tick {k} beam {b}: {r} vs {want}"
                                );
                            }
                        }
                    }
                }
                Input::Costmap {
                    stamp,
                    frame,
                    grid: costmap,
                } => {
                    assert_eq!(frame, "odom");
                    let g = costmap.geometry;
                    assert_eq!((g.width, g.height), (120, 120));
                    // 0.05 m as the message's float32 carries it.
                    assert!((g.resolution - 0.05).abs() < 1e-7);
                    let k = (stamp / 0.02).round() as usize;
                    let map_to_odom = buffer
                        .lookup_planar("map", "odom", *stamp)
                        .expect("map -> odom");
                    let robot = map_to_odom.inverse() * truth[k].pose;
                    // The window: 6 m around the robot, nothing beyond.
                    let centre = g.origin * Point2::new(60.0 * g.resolution, 60.0 * g.resolution);
                    let c = (centre - Point2::from(robot.translation.vector)).abs();
                    assert!(c.x <= 0.05 + 1e-9 && c.y <= 0.05 + 1e-9, "{c:?}");
                    // A person near the robot, in sight, is in the costmap as lethal cells.
                    let laser = truth[k].pose * mount.expect("the laser's mount");
                    let o = Point2::from(laser.translation.vector);
                    for (n, person) in truth[k].people.iter().enumerate() {
                        let in_odom = map_to_odom.inverse() * person;
                        let d = (in_odom - Point2::from(robot.translation.vector)).norm();
                        // In sight: the beam towards its centre meets this person first.
                        let to = person - o;
                        let a = to.y.atan2(to.x);
                        let others: Vec<Point2<f64>> = truth[k]
                            .people
                            .iter()
                            .enumerate()
                            .filter(|(m, _)| *m != n)
                            .map(|(_, p)| *p)
                            .collect();
                        let seen = marched(&grid, &others, o, a) > to.norm() - 0.25;
                        if d < 1.5 && seen {
                            costmaps_with_people += 1;
                            let lethal_near = (0..g.cells()).any(|n| {
                                let (i, j) = ((n % 120) as u32, (n / 120) as u32);
                                costmap.data[n] == 100
                                    && (g.cell_centre(i, j) - in_odom).norm() <= 0.25 + 0.05
                            });
                            assert!(lethal_near, "person at {d:.2} m not in the costmap");
                            // People are not in /map.
                            let (u, v) = grid.geometry.to_cell(*person);
                            let cell = (v + 0.5).floor() as usize * grid.geometry.width as usize
                                + (u + 0.5).floor() as usize;
                            assert_ne!(grid.data[cell], 100);
                        }
                    }
                }
                _ => {}
            }
        }
        assert_eq!(tick, truth.len(), "one odometry per tick in episode {e}");
        assert!(scans_checked >= 3);
    }
    assert!(
        costmaps_with_people > 0,
        "no person ever came near the robot"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn same_seed_same_trajectories_with_people_at_any_speedup() {
    let poses = |got: Vec<Message>| -> Vec<(Topic, Vec<u8>)> {
        got.into_iter()
            .filter(|m| {
                matches!(
                    m.topic,
                    Topic::Odometry | Topic::Tf | Topic::Scan | Topic::Costmap
                )
            })
            .map(|m| (m.topic, m.raw))
            .collect()
    };
    let a = poses(record(10.0).await);
    let b = poses(record(30.0).await);
    assert!(a.len() > 1000);
    assert!(a == b, "the robots' messages differ between speedups");
}
