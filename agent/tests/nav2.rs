//! The agent on a robot that shows itself as nav2 does, over real Zenoh sessions on loopback
//! (multicast scouting off, one port per test). The robot here is written to ROS's
//! conventions, not to our simulator's: its odometry is in its own `bot/odom` frame, which
//! starts where the robot spawned and drifts; a localization publishes `map -> bot/odom` on
//! `bot/tf` at 20 Hz, post-dated by 0.1 s as AMCL does, undoing the drift; `bot/odom ->
//! bot/base_footprint` goes on `bot/tf` at the odometry's rate; the map and the laser's mount
//! are published once, transient-local, before the agent starts, and served from a publication
//! cache as `zenoh-bridge-ros2dds` serves them; an episodic simulator restarts the clock at
//! each episode and respawns the robot.
//!
//! Every expected record is worked out on the robot's side from the ground truth (the
//! robot's pose in the map frame), and each report must equal the offline engine on those
//! records, field by field.

use std::time::Duration;

use fleet_core::distance::DistanceField;
use fleet_core::geometry::{self, pose, Point2, Pose2};
use fleet_core::metrics::Record;
use fleet_core::runs::{DistanceSource, PoseSource, TrackerConfig};
use fleet_proto::report::{AgentStatus, Outcome, Person, RunReport};
use fleet_proto::ros;
use zenoh::Session;

mod common;
use common::{fleet, matched, next_report, offline, session, transform, wait_status, Agent, Fleet};

const MAP: &str = "map";
const ODOM: &str = "bot/odom";
const BASE: &str = "bot/base_footprint";
const LASER: &str = "bot/base_scan";
/// Odometry period, seconds (50 Hz); a command every second odometry (25 Hz).
const DT: f64 = 0.02;

/// The world, in the map frame: a wall below y = 0.1, and a box that the static map lacks.
fn in_wall(x: f64, y: f64) -> bool {
    let _ = x;
    y < 0.1
}

fn in_box(x: f64, y: f64) -> bool {
    (14.0..14.4).contains(&x) && (1.4..1.8).contains(&y)
}

/// The static map: 30 m x 12 m of 0.1 m cells with the wall (the bottom row), not the box.
fn map_msg() -> ros::OccupancyGrid {
    common::map_msg(300, 120, |_, row| row == 0)
}

fn map_field() -> DistanceField {
    common::map_field(&map_msg())
}

/// The laser's mount on the robot: 0.15 m ahead, 0.2 m up, turned 0.1 rad.
fn laser_mount() -> Pose2 {
    pose(0.15, 0.0, 0.1)
}

/// A latched topic as `zenoh-bridge-ros2dds` (1.5.1 and later) serves it to late joiners:
/// the message goes out once to the first subscriber that matches (the bridge's DDS reader is
/// created then, and nav2's transient-local writer replays it), and from then on the
/// publication cache of a Zenoh advanced publisher answers queries on `<key>/@adv/...`
/// with the message on `<key>`, to queries that accept replies on any key.
struct Latched {
    _token: zenoh::liveliness::LivelinessToken,
    _tasks: Vec<tokio::task::JoinHandle<()>>,
}

async fn latch(session: &Session, key: &str, payload: Vec<u8>) -> Latched {
    let cache_key = format!("{key}/@adv/pub/{}/uhlc/_", session.zid());
    let token = session
        .liveliness()
        .declare_token(cache_key.clone())
        .await
        .expect("token");
    let cached = std::sync::Arc::new(std::sync::Mutex::new(None::<Vec<u8>>));
    let publisher = session
        .declare_publisher(key.to_owned())
        .await
        .expect("publisher");
    let replay = {
        let (cached, payload) = (cached.clone(), payload.clone());
        tokio::spawn(async move {
            loop {
                if publisher
                    .matching_status()
                    .await
                    .expect("status")
                    .matching()
                {
                    publisher.put(payload.clone()).await.expect("put");
                    *cached.lock().expect("cache") = Some(payload);
                    return;
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        })
    };
    let queryable = session
        .declare_queryable(cache_key)
        .await
        .expect("queryable");
    let key = key.to_owned();
    let serve = tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            let message = cached.lock().expect("cache").clone();
            if let Some(message) = message {
                // A reply on `key` to a query on `key/@adv/**` needs `_anyke`, as with the
                // bridge: without it the reply is refused.
                let _ = query.reply(key.clone(), message).await;
            }
        }
    });
    Latched {
        _token: token,
        _tasks: vec![replay, serve],
    }
}

/// What the agent measures `d` against, as the robot side works it out.
#[derive(Clone, Copy, PartialEq)]
enum Measure {
    Map,
    Costmap,
    Scan,
}

/// A robot driving straight lines, its odometry drifting, on an episodic simulator's clock.
struct Nav2Robot {
    session: Session,
    measure: Measure,
    map_field: DistanceField,
    t: f64,
    /// The truth: the robot's pose in the map frame.
    truth: Pose2,
    /// Where the odometry frame started (the spawn pose), at time `t0`.
    spawn: Pose2,
    t0: f64,
    /// Odometry drift per second: x, y (metres), heading (radians).
    drift: (f64, f64, f64),
    next_localization: f64,
    steps: u64,
    goal: Option<Point2<f64>>,
    /// Expected records of the active run, and of the runs ended so far.
    expected: Vec<Record>,
    runs: Vec<Vec<Record>>,
    /// The latest costmap's field, in the odometry frame; the latest scan's `d`.
    costmap: Option<DistanceField>,
    scan_d: Option<f64>,
    /// `rmw_zenoh`'s keys in this domain, else the bridge's.
    rmw: Option<u32>,
    /// nav2's `navigate_to_pose` action server, when goals go through it.
    nav: Option<ActionServer>,
    /// People walking at constant velocities, in the map frame: where each was at `t0`, and
    /// its velocity. A people tracker publishes them at 10 Hz in the odometry frame.
    people: Vec<(Point2<f64>, nalgebra::Vector2<f64>)>,
    /// The people of the latest people message, the truth in the map frame, with its stamp.
    people_seen: Option<(f64, Vec<Person>)>,
}

/// bt_navigator's side of `navigate_to_pose` (or `navigate_through_poses`): every goal it
/// remembers, in its status array.
#[derive(Default)]
struct ActionServer {
    /// `navigate_through_poses` rather than `navigate_to_pose`.
    through_poses: bool,
    goals: Vec<ros::GoalStatus>,
    /// The goal executing, by index.
    current: Option<usize>,
    recoveries: i16,
    next_feedback: f64,
}

/// The ROS type of each of the robot's topics, as `rmw_zenoh` puts it in its keys.
fn type_of(topic: &str) -> &'static str {
    use ros::type_names as t;
    match topic {
        "odom" => t::ODOMETRY,
        "tf" | "tf_static" => t::TF_MESSAGE,
        "cmd_vel" => t::TWIST,
        "local_planner/compute_time" => t::FLOAT64,
        "goal_pose" => t::POSE_STAMPED,
        "map" | "local_costmap/costmap" => t::OCCUPANCY_GRID,
        "scan" => t::LASER_SCAN,
        "plan" => t::PATH,
        "navigate_to_pose/_action/status" => t::GOAL_STATUS_ARRAY,
        "navigate_to_pose/_action/feedback" => t::NAVIGATE_TO_POSE_FEEDBACK,
        "navigate_through_poses/_action/status" => t::GOAL_STATUS_ARRAY,
        "navigate_through_poses/_action/feedback" => t::NAVIGATE_THROUGH_POSES_FEEDBACK,
        "people" => t::PEOPLE,
        other => panic!("no type for {other}"),
    }
}

/// The key of the robot's `topic`: the bridge's, or `rmw_zenoh`'s in `domain`.
fn key_of(rmw: Option<u32>, topic: &str) -> String {
    match rmw {
        None => format!("bot/{topic}"),
        Some(domain) => format!(
            "{domain}/bot/{topic}/{}/RIHS01_{:064x}",
            type_of(topic),
            topic.len()
        ),
    }
}

impl ActionServer {
    /// The action's topic `what` (`status`, `feedback`).
    fn topic(&self, what: &str) -> String {
        let action = if self.through_poses {
            "navigate_through_poses"
        } else {
            "navigate_to_pose"
        };
        format!("{action}/_action/{what}")
    }
}

impl Nav2Robot {
    async fn put(&self, topic: &str, bytes: Vec<u8>) {
        common::put(&self.session, key_of(self.rmw, topic), bytes).await;
    }

    /// bt_navigator's status array: every goal it remembers, finished ones included.
    async fn publish_status(&self) {
        let nav = self.nav.as_ref().expect("an action server");
        let m = ros::GoalStatusArray {
            status_list: nav.goals.clone(),
        };
        self.put(&nav.topic("status"), ros::encode(&m).expect("cdr"))
            .await;
    }

    /// A goal sent through the action (as nav2_simple_commander's goToPose does): accepted
    /// now, executing, its plan published; the goal pose itself goes on no topic. A goal
    /// executing is preempted, as bt_navigator does, and then aborted.
    async fn send_goal(&mut self, target: Point2<f64>) {
        {
            let nav = self.nav.as_mut().expect("an action server");
            let n = nav.goals.len() as u8 + 1;
            let mut id = [n; 16];
            id[0] = 0xa0;
            nav.goals.push(ros::GoalStatus {
                goal_info: ros::GoalInfo {
                    goal_id: id,
                    stamp: ros::Time::from_seconds(self.t),
                },
                status: ros::goal_status::ACCEPTED,
            });
            nav.recoveries = 0;
            nav.next_feedback = self.t;
        }
        if self.goal.is_some() {
            self.runs.push(std::mem::take(&mut self.expected));
        }
        self.goal = Some(target);
        // Accepted beside the one executing; then that one aborted, this one executing.
        self.publish_status().await;
        if let Some(nav) = self.nav.as_mut() {
            let last = nav.goals.len() - 1;
            if let Some(before) = nav.current.replace(last) {
                nav.goals[before].status = ros::goal_status::ABORTED;
            }
            nav.goals[last].status = ros::goal_status::EXECUTING;
        }
        self.publish_status().await;
        self.publish_plan(target).await;
    }

    /// The global plan from here to `target`, in the map frame, 0.05 m apart.
    async fn publish_plan(&self, target: Point2<f64>) {
        let here = Point2::from(self.truth.translation.vector);
        let n = ((target - here).norm() / 0.05).ceil().max(1.0) as usize;
        let poses = (0..=n)
            .map(|k| {
                let p = here + (target - here) * (k as f64 / n as f64);
                ros::PoseStamped {
                    header: ros::Header::at(self.t, MAP),
                    pose: geometry::to_ros(&pose(p.x, p.y, 0.0)),
                }
            })
            .collect();
        let m = ros::Path {
            header: ros::Header::at(self.t, MAP),
            poses,
        };
        self.put("plan", ros::encode(&m).expect("cdr")).await;
    }

    /// nav2 ends the goal executing with `status` (SUCCEEDED, ABORTED, CANCELED).
    async fn finish(&mut self, status: i8) {
        let nav = self.nav.as_mut().expect("an action server");
        let i = nav.current.take().expect("a goal executing");
        nav.goals[i].status = status;
        self.goal = None;
        self.runs.push(std::mem::take(&mut self.expected));
        self.publish_status().await;
    }

    /// The action's feedback, at 10 Hz while a goal executes.
    async fn feedback(&mut self) {
        let Some(nav) = self.nav.as_mut() else { return };
        let Some(i) = nav.current else { return };
        if self.t + 1e-9 < nav.next_feedback {
            return;
        }
        nav.next_feedback += 0.1;
        let goal_id = nav.goals[i].goal_info.goal_id;
        let started = nav.goals[i].goal_info.stamp.seconds();
        let here = Point2::from(self.truth.translation.vector);
        let remaining = self.goal.map_or(0.0, |g| (g - here).norm());
        let m = ros::NavigationFeedbackMessage {
            goal_id,
            feedback: ros::NavigationFeedback {
                current_pose: ros::PoseStamped {
                    header: ros::Header::at(self.t, MAP),
                    pose: geometry::to_ros(&self.truth),
                },
                navigation_time: ros::Duration {
                    sec: (self.t - started).floor() as i32,
                    nanosec: (((self.t - started).fract()) * 1e9) as u32,
                },
                estimated_time_remaining: ros::Duration::default(),
                number_of_recoveries: nav.recoveries,
                distance_remaining: remaining as f32,
            },
        };
        let mut bytes = ros::encode(&m).expect("cdr");
        let topic = nav.topic("feedback");
        if nav.through_poses {
            // NavigateThroughPoses' feedback ends with `int16 number_of_poses_remaining`.
            bytes.extend_from_slice(&1_i16.to_le_bytes());
        }
        self.put(&topic, bytes).await;
    }

    /// `map -> odom` at `t`: the spawn pose, then the drift accumulated since.
    fn map_to_odom(&self, t: f64) -> Pose2 {
        let s = t - self.t0;
        self.spawn * pose(self.drift.0 * s, self.drift.1 * s, self.drift.2 * s)
    }

    /// The odometry's pose: the truth seen from the drifted odometry frame.
    fn odom_pose(&self) -> Pose2 {
        self.map_to_odom(self.t).inverse() * self.truth
    }

    /// A new episode: the clock restarts at `t0`, the robot respawns at `spawn`.
    fn respawn(&mut self, t0: f64, spawn: Pose2) {
        self.t = t0;
        self.t0 = t0;
        self.spawn = spawn;
        self.truth = spawn;
        self.next_localization = t0;
        self.costmap = None;
        self.scan_d = None;
        self.people_seen = None;
    }

    async fn goal(&mut self, target: Point2<f64>) {
        self.goal = Some(target);
        let msg = ros::PoseStamped {
            header: ros::Header::at(self.t, MAP),
            pose: geometry::to_ros(&pose(target.x, target.y, 0.0)),
        };
        self.put("goal_pose", ros::encode(&msg).expect("cdr")).await;
    }

    /// One odometry period: localization when due, TF, odometry, and every second period a
    /// planner call; then the clock moves on.
    async fn step(&mut self, v: f64) {
        let t = self.t;
        while self.next_localization <= t + 1e-9 {
            // Post-dated by 0.1 s (AMCL's transform tolerance); the first one of an episode
            // is stamped at its start, so that every odometry stamp lies between two.
            let stamp = if self.next_localization == self.t0 {
                self.t0
            } else {
                self.next_localization + 0.1
            };
            let m = ros::TFMessage {
                transforms: vec![transform(MAP, ODOM, stamp, &self.map_to_odom(stamp), 0.0)],
            };
            self.put("tf", ros::encode(&m).expect("cdr")).await;
            if self.next_localization == self.t0 {
                let m = ros::TFMessage {
                    transforms: vec![transform(
                        MAP,
                        ODOM,
                        t + 0.1,
                        &self.map_to_odom(t + 0.1),
                        0.0,
                    )],
                };
                self.put("tf", ros::encode(&m).expect("cdr")).await;
            }
            self.next_localization += 0.05;
        }
        let o = self.odom_pose();
        let m = ros::TFMessage {
            transforms: vec![transform(ODOM, BASE, t, &o, 0.0)],
        };
        self.put("tf", ros::encode(&m).expect("cdr")).await;
        let mut odom = ros::Odometry::planar(ros::Header::at(t, ODOM), 0.0, 0.0, 0.0, v, 0.0);
        odom.child_frame_id = BASE.into();
        odom.pose.pose = geometry::to_ros(&o);
        self.put("odom", ros::encode(&odom).expect("cdr")).await;
        if self.measure == Measure::Costmap && self.steps.is_multiple_of(10) {
            self.publish_costmap().await;
        }
        if self.measure == Measure::Scan && self.steps.is_multiple_of(5) {
            self.publish_scan().await;
        }
        if !self.people.is_empty() && self.steps.is_multiple_of(5) {
            self.publish_people().await;
        }
        // Without the action, the agent ends the run at the first pose within 0.3 m of the
        // goal; with it, only nav2's status ends it.
        let here = Point2::from(self.truth.translation.vector);
        self.feedback().await;
        if self.nav.is_none() && self.goal.is_some_and(|g| (here - g).norm() <= 0.3) {
            self.goal = None;
            self.runs.push(std::mem::take(&mut self.expected));
        }
        if self.steps % 2 == 1 {
            let c = 0.002 + 0.0005 * (self.steps % 5) as f64;
            self.put(
                "local_planner/compute_time",
                ros::encode(&ros::Float64 { data: c }).expect("cdr"),
            )
            .await;
            self.put("cmd_vel", ros::encode(&ros::Twist::default()).expect("cdr"))
                .await;
            if self.goal.is_some() {
                let d = match self.measure {
                    Measure::Map => self.map_field.sample(here),
                    Measure::Costmap => self
                        .costmap
                        .as_ref()
                        .and_then(|f| f.sample(Point2::from(o.translation.vector))),
                    Measure::Scan => self.scan_d,
                };
                // The people of the latest message, if it is at most 0.5 s old.
                let people = match &self.people_seen {
                    Some((stamp, people)) if t - stamp <= 0.5 => people.clone(),
                    _ => Vec::new(),
                };
                self.expected.push(Record {
                    people,
                    // The stamp as the wire carries it, in whole nanoseconds.
                    t: ros::Time::from_seconds(t).seconds(),
                    x: here.x,
                    y: here.y,
                    theta: geometry::yaw(&self.truth),
                    v,
                    omega: 0.0,
                    d,
                    c: Some(c),
                });
            }
        }
        self.steps += 1;
        self.truth *= pose(v * DT, 0.0, 0.0);
        self.t += DT;
    }

    /// nav2's rolling window: 6 m x 6 m of 0.05 m cells in the odometry frame around the
    /// robot, aligned to the 0.05 m grid; lethal (100) where a cell's centre is in the wall or
    /// the box, inflated (50) within 0.3 m of a lethal cell.
    async fn publish_costmap(&mut self) {
        let (res, n) = (0.05, 120_usize);
        let o = self.odom_pose();
        let ox = ((o.translation.x / res).floor() - 60.0) * res;
        let oy = ((o.translation.y / res).floor() - 60.0) * res;
        let to_map = self.map_to_odom(self.t);
        let mut data = vec![0_i8; n * n];
        for j in 0..n {
            for i in 0..n {
                let c =
                    to_map * Point2::new(ox + (i as f64 + 0.5) * res, oy + (j as f64 + 0.5) * res);
                if in_wall(c.x, c.y) || in_box(c.x, c.y) {
                    data[j * n + i] = 100;
                }
            }
        }
        let lethal: Vec<usize> = (0..n * n).filter(|&k| data[k] == 100).collect();
        for &k in &lethal {
            let (i, j) = ((k % n) as i64, (k / n) as i64);
            for dj in -6_i64..=6 {
                for di in -6_i64..=6 {
                    let (a, b) = (i + di, j + dj);
                    if di * di + dj * dj <= 36
                        && (0..n as i64).contains(&a)
                        && (0..n as i64).contains(&b)
                    {
                        let cell = &mut data[b as usize * n + a as usize];
                        if *cell == 0 {
                            *cell = 50;
                        }
                    }
                }
            }
        }
        let header = ros::Header::at(self.t, ODOM);
        let (msg, geometry) = common::costmap(header, res, n, &pose(ox, oy, 0.0), data.clone());
        // Only the lethal cells are obstacles: the engine's field on the published window.
        let mask: Vec<bool> = data.iter().map(|&v| v >= 100).collect();
        self.costmap = Some(DistanceField::from_mask(geometry, &mask));
        self.put("local_costmap/costmap", ros::encode(&msg).expect("cdr"))
            .await;
    }

    /// A people tracker's `people_msgs/People`, in the drifting odometry frame (as a tracker
    /// on the robot publishes them): positions through `map -> odom` at the stamp, velocities
    /// turned by its rotation. The truth, in the map frame, is what the records must carry.
    async fn publish_people(&mut self) {
        let s = self.t - self.t0;
        let to_odom = self.map_to_odom(self.t).inverse();
        let mut truth = Vec::new();
        let mut people = Vec::new();
        for (k, (start, velocity)) in self.people.iter().enumerate() {
            let p = start + velocity * s;
            truth.push(Person {
                x: p.x,
                y: p.y,
                vx: velocity.x,
                vy: velocity.y,
            });
            let q = to_odom * p;
            let v = to_odom.rotation * velocity;
            people.push(ros::Person {
                name: format!("person_{k}"),
                position: ros::Point {
                    x: q.x,
                    y: q.y,
                    z: 0.0,
                },
                velocity: ros::Point {
                    x: v.x,
                    y: v.y,
                    z: 0.0,
                },
                reliability: 0.9,
                tagnames: vec!["track".into()],
                tags: vec![k.to_string()],
            });
        }
        let msg = ros::People {
            header: ros::Header::at(self.t, ODOM),
            people,
        };
        self.people_seen = Some((ros::Time::from_seconds(self.t).seconds(), truth));
        self.put("people", ros::encode(&msg).expect("cdr")).await;
    }

    /// 360 beams of 1° from the laser, ray-cast on the wall and the box, 0.1 to 12 m.
    async fn publish_scan(&mut self) {
        let laser = self.truth * laser_mount();
        let (lx, ly) = (laser.translation.x, laser.translation.y);
        let a0 = -std::f32::consts::PI;
        let inc = std::f32::consts::PI / 180.0;
        let mut ranges = Vec::with_capacity(360);
        let mut nearest = f64::INFINITY;
        for i in 0..360 {
            let a = a0 as f64 + i as f64 * inc as f64;
            let (s, c) = (geometry::yaw(&laser) + a).sin_cos();
            let mut r = f64::INFINITY;
            if s < 0.0 {
                r = r.min((ly - 0.1) / -s);
            }
            // The box by its four sides (slabs).
            let (tx0, tx1) = ((14.0 - lx) / c, (14.4 - lx) / c);
            let (ty0, ty1) = ((1.4 - ly) / s, (1.8 - ly) / s);
            let t_in = tx0.min(tx1).max(ty0.min(ty1));
            let t_out = tx0.max(tx1).min(ty0.max(ty1));
            if t_in <= t_out && t_in > 0.0 {
                r = r.min(t_in);
            }
            let r32 = if r <= 12.0 { r as f32 } else { f32::INFINITY };
            ranges.push(r32);
            if r32.is_finite() && r32 >= 0.1 {
                // The beam's end in the base frame: the mount, then the beam in the laser.
                let (sa, ca) = a.sin_cos();
                let p = laser_mount() * Point2::new(r32 as f64 * ca, r32 as f64 * sa);
                nearest = nearest.min(p.x.hypot(p.y));
            }
        }
        self.scan_d = nearest.is_finite().then_some(nearest);
        let msg = ros::LaserScan {
            header: ros::Header::at(self.t, LASER),
            angle_min: a0,
            angle_max: a0 + 359.0 * inc,
            angle_increment: inc,
            time_increment: 0.0,
            scan_time: 0.1,
            range_min: 0.1,
            range_max: 12.0,
            ranges,
            intensities: Vec::new(),
        };
        self.put("scan", ros::encode(&msg).expect("cdr")).await;
    }

    /// An episode: respawn at `spawn` on a clock from `t0`, a goal `length` m ahead, driven
    /// to at 0.5 m/s. The goal goes first or after the first odometry.
    async fn episode(&mut self, t0: f64, spawn: Pose2, length: f64, goal_first: bool) {
        self.respawn(t0, spawn);
        self.drive(length, goal_first).await;
    }

    /// Drives from where the robot is to a goal `length` m ahead.
    async fn drive(&mut self, length: f64, goal_first: bool) {
        let goal = self.truth * Point2::new(length, 0.0);
        if goal_first {
            self.goal(goal).await;
            self.step(0.5).await;
        } else {
            self.step(0.5).await;
            self.goal(goal).await;
        }
        let steps = (length / 0.5 / DT) as usize + 20;
        for _ in 0..steps {
            self.step(0.5).await;
        }
        assert!(self.goal.is_none(), "the robot reached its goal");
    }
}

/// The robot's session, with the map and the laser's mount latched before any agent runs.
async fn robot(fleet: &Fleet, measure: Measure) -> (Nav2Robot, Vec<Latched>) {
    robot_with(fleet, measure, None, false).await
}

/// A robot whose keys are `rmw_zenoh`'s in `rmw` (else the bridge's), and whose goals go
/// through nav2's action when `action`.
async fn robot_with(
    fleet: &Fleet,
    measure: Measure,
    rmw: Option<u32>,
    action: bool,
) -> (Nav2Robot, Vec<Latched>) {
    let s = session(None, &[fleet.port]).await;
    let statics = ros::TFMessage {
        transforms: vec![transform(BASE, LASER, 0.0, &laser_mount(), 0.2)],
    };
    let latched = vec![
        latch(
            &s,
            &key_of(rmw, "map"),
            ros::encode(&map_msg()).expect("cdr"),
        )
        .await,
        latch(
            &s,
            &key_of(rmw, "tf_static"),
            ros::encode(&statics).expect("cdr"),
        )
        .await,
    ];
    let robot = Nav2Robot {
        session: s,
        measure,
        map_field: map_field(),
        t: 0.0,
        truth: Pose2::identity(),
        spawn: Pose2::identity(),
        t0: 0.0,
        drift: (0.02, -0.01, 0.01),
        next_localization: 0.0,
        steps: 0,
        goal: None,
        expected: Vec::new(),
        runs: Vec::new(),
        costmap: None,
        scan_d: None,
        rmw,
        nav: action.then(ActionServer::default),
        people: Vec::new(),
        people_seen: None,
    };
    (robot, latched)
}

/// Starts the agent, after the robot published its latched topics, and waits until its
/// subscriptions match every topic the robot publishes and it has what `ready` asks.
async fn start_agent(
    fleet: &Fleet,
    robot: &Nav2Robot,
    tracker: TrackerConfig,
    spool: &std::path::Path,
    ready: impl Fn(&AgentStatus) -> bool,
) -> Agent {
    let mut options = common::options(tracker, spool, "bot");
    if let Some(domain) = robot.rmw {
        options.key_format = fleet_core::topics::KeyFormat::RmwZenoh { domain };
    }
    let agent = Agent::spawn(fleet, options).await;
    let mut topics = vec![
        "odom",
        "tf",
        "cmd_vel",
        "goal_pose",
        "local_planner/compute_time",
    ];
    let action_topics = robot.nav.as_ref().map(|nav| {
        [
            "plan".to_owned(),
            nav.topic("status"),
            nav.topic("feedback"),
        ]
    });
    if !robot.people.is_empty() {
        topics.push("people");
    }
    match robot.measure {
        Measure::Costmap => topics.push("local_costmap/costmap"),
        Measure::Scan => topics.push("scan"),
        Measure::Map => {}
    }
    let action_topics = action_topics.iter().flatten().map(String::as_str);
    for topic in topics.into_iter().chain(action_topics) {
        let key = key_of(robot.rmw, topic);
        assert!(
            matched(&robot.session, &key, 500).await,
            "the agent subscribes to {key}"
        );
    }
    // The latched topics have come.
    wait_status(fleet, ready).await;
    agent
}

/// Equal up to the rounding of the way there: stamps to whole nanoseconds, quaternions,
/// interpolation between transforms (a few 1e-10 m on poses here).
fn close(a: Option<f64>, b: Option<f64>) -> bool {
    match (a, b) {
        (Some(a), Some(b)) => (a - b).abs() <= 1e-8 * a.abs().max(b.abs()).max(1.0),
        (a, b) => a == b,
    }
}

/// The reports and live records of `n` runs equal the engine on the robot's expected ones.
async fn check_runs(fleet: &Fleet, robot: &Nav2Robot, n: usize) -> Vec<RunReport> {
    check_runs_ending(fleet, robot, &vec![Outcome::Reached; n]).await
}

/// As [`check_runs`], the runs ending with `outcomes`.
async fn check_runs_ending(
    fleet: &Fleet,
    robot: &Nav2Robot,
    outcomes: &[Outcome],
) -> Vec<RunReport> {
    let n = outcomes.len();
    let mut reports = Vec::new();
    for _ in 0..n {
        reports.push(next_report(fleet, 15).await);
    }
    // The live records go out from their own queue: wait for all of them.
    let mut live: std::collections::BTreeMap<String, Vec<Record>> = Default::default();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while reports
        .iter()
        .any(|r| live.get(&r.run_id).map_or(0, Vec::len) < r.records as usize)
    {
        let b = tokio::time::timeout_at(deadline, fleet.samples.recv_async())
            .await
            .expect("every live record within 10 s")
            .expect("samples");
        live.entry(b.run_id).or_default().extend(b.records);
    }
    assert_eq!(robot.runs.len(), n);
    for ((report, want), &outcome) in reports.iter().zip(&robot.runs).zip(outcomes) {
        assert_eq!(report.outcome, outcome, "{report:?}");
        assert_eq!(report.rejected_records, 0, "{:?}", report.rejections);
        assert_eq!(report.records, want.len() as u64, "{}", report.run_id);
        let m = offline(want);
        let pairs = [
            (
                "min_obstacle_distance",
                report.metrics.min_obstacle_distance,
                m.min_obstacle_distance,
            ),
            (
                "time_in_danger",
                report.metrics.time_in_danger,
                m.time_in_danger,
            ),
            ("travel_time", report.metrics.travel_time, m.travel_time),
            (
                "mean_planning_time",
                report.metrics.mean_planning_time,
                m.mean_planning_time,
            ),
            (
                "path_smoothness",
                report.metrics.path_smoothness,
                m.path_smoothness,
            ),
            (
                "velocity_smoothness",
                report.metrics.velocity_smoothness,
                m.velocity_smoothness,
            ),
        ];
        for (name, got, want) in pairs {
            assert!(close(got, want), "{name}: {got:?} vs {want:?}");
        }
        // The social metrics: the engine on the truth, with the agent's radii (0.25 m, 0.3 m).
        let mut engine =
            fleet_core::metrics::MetricsEngine::with_robot_radius(0.5, 0.25).expect("radius");
        for r in want {
            engine.push(r).expect("a valid record");
        }
        let social = engine.extra_metrics();
        for metric in fleet_proto::metrics::ExtraMetric::SOCIAL {
            let (got, want) = (report.extra_metrics.get(metric), social.get(metric));
            assert!(close(got, want), "{}: {got:?} vs {want:?}", metric.name());
        }
        let records = &live[&report.run_id];
        assert_eq!(records.len(), want.len());
        for (got, want) in records.iter().zip(want) {
            assert_eq!(got.people.len(), want.people.len(), "at t = {}", want.t);
            for (a, b) in got.people.iter().zip(&want.people) {
                for (a, b) in [(a.x, b.x), (a.y, b.y), (a.vx, b.vx), (a.vy, b.vy)] {
                    assert!((a - b).abs() < 1e-8, "{got:?} vs {want:?}");
                }
            }
            assert_eq!(got.t, want.t);
            assert_eq!(got.c, want.c);
            for (a, b) in [
                (got.x, want.x),
                (got.y, want.y),
                (got.theta, want.theta),
                (got.v, want.v),
            ] {
                assert!((a - b).abs() < 1e-8, "{got:?} vs {want:?}");
            }
            assert!(close(got.d, want.d), "{got:?} vs {want:?}");
        }
    }
    reports
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drifting_robot_through_tf_across_simulator_resets() {
    let fleet = fleet().await;
    let (mut robot, _latched) = robot(&fleet, Measure::Map).await;
    let spool = tempfile::tempdir().expect("tempdir");
    let mut tracker = TrackerConfig::new("bot", "dwa");
    tracker.run_timeout = 60.0;
    let agent = start_agent(&fleet, &robot, tracker, spool.path(), |s| {
        s.has_map && s.messages.get("tf_static").is_some_and(|&n| n >= 1)
    })
    .await;

    // Three episodes on a clock that starts again at 0.5 s each time: the first, then one
    // whose goal comes before its first odometry, then one whose odometry comes first.
    // (Goals 5 mm off the 1 cm grid of poses: no pose is at exactly the goal tolerance.)
    robot.episode(0.5, pose(3.0, 2.0, 0.4), 4.005, false).await;
    robot.episode(0.5, pose(12.0, 3.0, -0.2), 4.005, true).await;
    robot.episode(0.5, pose(20.0, 6.0, 2.0), 3.005, false).await;
    let reports = check_runs(&fleet, &robot, 3).await;
    for r in &reports {
        let sources = r.sources.clone().expect("sources");
        assert_eq!(sources.pose, PoseSource::Tf);
        assert_eq!(sources.map_frame, MAP);
        assert_eq!(sources.base_frame, BASE);
        assert_eq!(sources.distance, DistanceSource::Map);
        assert_eq!(r.started_at, 0.5);
    }
    // The odometry alone is not the map pose: off by the spawn pose and the drift.
    let first = &robot.runs[0][10];
    assert!((first.x - 3.0).abs() > 0.1);
    agent.stop().await;
}

/// People seen by a tracker that publishes them in the robot's drifting odometry frame: the
/// agent brings them into the map frame through TF at each message's stamp, and its social
/// metrics equal the engine's on the true positions.
async fn people_episode(rmw: Option<u32>) {
    let fleet = fleet().await;
    let (mut robot, _latched) = robot_with(&fleet, Measure::Map, rmw, false).await;
    // The robot drives towards a goal 4 m from (3, 2) heading 0.4 rad at 0.5 m/s (the run
    // ends 0.3 m short of it, 7.4 s in). Person A stands 0.9 m beside the path 0.6 m in;
    // person B walks the other way 0.8 m beside it, level with the robot 6.5 s in.
    let spawn = pose(3.0, 2.0, 0.4);
    let along = |s: f64, side: f64| spawn * Point2::new(s, side);
    let back = spawn.rotation * nalgebra::Vector2::new(-0.5, 0.0);
    robot.people = vec![
        (along(0.6, 0.9), nalgebra::Vector2::zeros()),
        (along(6.5, -0.8), back),
    ];
    let spool = tempfile::tempdir().expect("tempdir");
    let mut tracker = TrackerConfig::new("bot", "dwa");
    tracker.run_timeout = 60.0;
    let agent = start_agent(&fleet, &robot, tracker, spool.path(), |s| {
        s.has_map && s.messages.get("tf_static").is_some_and(|&n| n >= 1)
    })
    .await;
    robot.episode(0.5, spawn, 4.005, false).await;
    let reports = check_runs(&fleet, &robot, 1).await;
    let m = &reports[0].extra_metrics;
    // By the geometry: the nearest centre is B's 0.8 m (A's 0.9 m), edge to edge
    // 0.8 - 0.25 - 0.3, up to the 2 cm between records and B's 5 cm per message.
    let e = m.min_person_distance.expect("people seen");
    assert!((e - 0.25).abs() < 0.01, "{e}");
    // A's zone (within 0.79 m of its abeam point: from the start to 2.8 s in) and B's
    // (within 0.89 m at 1 m/s: 5.6 s in to the end) are 2.8 s apart: two intrusions.
    assert_eq!(m.personal_space_intrusions, Some(2));
    assert_eq!(m.person_collisions, Some(0));
    assert!(m.min_time_to_collision.is_some_and(|t| t > 0.0 && t <= 5.0));
    assert_eq!(reports[0].rejected_messages.get("people"), None);
    agent.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn people_from_a_tracker_in_the_odometry_frame() {
    people_episode(None).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn people_from_a_tracker_in_rmw_zenoh_keys() {
    people_episode(Some(7)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_local_costmap_sees_what_the_map_does_not() {
    let fleet = fleet().await;
    let (mut robot, _latched) = robot(&fleet, Measure::Costmap).await;
    // A costmap in the odometry frame stays put only if the odometry does not drift.
    robot.drift = (0.0, 0.0, 0.0);
    let spool = tempfile::tempdir().expect("tempdir");
    let mut tracker = TrackerConfig::new("bot", "dwa");
    tracker.distance_source = DistanceSource::LocalCostmap;
    let agent = start_agent(&fleet, &robot, tracker, spool.path(), |s| {
        s.messages.get("map").is_some_and(|&n| n >= 1)
    })
    .await;
    // Past the box, 0.75 m above it. The agent has the first window before the run starts.
    robot.respawn(0.5, pose(12.0, 3.0, -0.2));
    robot.publish_costmap().await;
    wait_status(&fleet, |s| s.has_map).await;
    robot.drive(4.005, true).await;
    let reports = check_runs(&fleet, &robot, 1).await;
    let sources = reports[0].sources.clone().expect("sources");
    assert_eq!(sources.distance, DistanceSource::LocalCostmap);
    assert_eq!(sources.distance_frame, ODOM);
    // The box made d smaller than the static map says.
    let map = map_field();
    let closer = robot.runs[0]
        .iter()
        .filter(|r| {
            r.d.unwrap_or(f64::INFINITY) + 0.5 < map.sample(Point2::new(r.x, r.y)).unwrap_or(0.0)
        })
        .count();
    assert!(closer > 10, "{closer} records see the box");
    agent.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_scan_through_the_lasers_mount() {
    let fleet = fleet().await;
    let (mut robot, _latched) = robot(&fleet, Measure::Scan).await;
    let spool = tempfile::tempdir().expect("tempdir");
    let mut tracker = TrackerConfig::new("bot", "dwa");
    tracker.distance_source = DistanceSource::Scan;
    let agent = start_agent(&fleet, &robot, tracker, spool.path(), |s| {
        s.messages.get("tf_static").is_some_and(|&n| n >= 1)
    })
    .await;
    robot
        .episode(0.5, pose(12.0, 3.0, -0.2), 4.005, false)
        .await;
    let reports = check_runs(&fleet, &robot, 1).await;
    let sources = reports[0].sources.clone().expect("sources");
    assert_eq!(sources.distance, DistanceSource::Scan);
    assert_eq!(sources.distance_frame, LASER);
    agent.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_started_late_gets_the_latched_topics_from_the_cache() {
    let fleet = fleet().await;
    let (robot, _latched) = robot(&fleet, Measure::Map).await;
    // Someone else subscribed first: the one live replay went to them, as with a bridge whose
    // DDS reader already exists. The agent can only get the map and the mount from the cache.
    let other = session(None, &[fleet.port]).await;
    let (tx, first) = flume::unbounded();
    let _sub = other
        .declare_subscriber("bot/map")
        .callback(move |_| {
            let _ = tx.send(());
        })
        .await
        .expect("subscriber");
    let (tx2, first_static) = flume::unbounded();
    let _sub2 = other
        .declare_subscriber("bot/tf_static")
        .callback(move |_| {
            let _ = tx2.send(());
        })
        .await
        .expect("subscriber");
    for rx in [&first, &first_static] {
        tokio::time::timeout(Duration::from_secs(10), rx.recv_async())
            .await
            .expect("the live replay to the first subscriber")
            .expect("replay");
    }
    let spool = tempfile::tempdir().expect("tempdir");
    let agent = start_agent(
        &fleet,
        &robot,
        TrackerConfig::new("bot", "dwa"),
        spool.path(),
        |s| {
            s.has_map
                && s.messages.get("map").is_some_and(|&n| n >= 1)
                && s.messages.get("tf_static").is_some_and(|&n| n >= 1)
        },
    )
    .await;
    agent.stop().await;
}

/// Goals only through nav2's action, as nav2_simple_commander sends them: no `goal_pose`.
/// One passes closer to the wall than the robot's radius and nav2 calls it SUCCEEDED; one is
/// ABORTED half way; one is preempted by a new goal; the clock restarts between episodes;
/// every status array repeats the goals finished before. Each report equals the offline
/// engine on the true map-frame poses of every record up to nav2's terminal status.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runs_from_the_navigate_to_pose_action() {
    action_episodes(None).await;
}

/// The same robot in `rmw_zenoh`'s keys (`<domain>/<topic>/<type>/<hash>`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runs_from_the_action_in_rmw_zenoh_keys() {
    action_episodes(Some(3)).await;
}

/// A robot whose goals go through nav2's action (`navigate_through_poses` when
/// `through_poses`), its odometry not drifting, and an agent on it that has the map and the
/// static transforms; the latched topics and the spool live as long as the result.
async fn action_robot(
    fleet: &Fleet,
    rmw: Option<u32>,
    through_poses: bool,
) -> (Nav2Robot, Vec<Latched>, tempfile::TempDir, Agent) {
    let (mut robot, latched) = robot_with(fleet, Measure::Map, rmw, true).await;
    robot.drift = (0.0, 0.0, 0.0);
    if let Some(nav) = robot.nav.as_mut() {
        nav.through_poses = through_poses;
    }
    let spool = tempfile::tempdir().expect("tempdir");
    let mut tracker = TrackerConfig::new("bot", "dwa");
    tracker.run_timeout = 60.0;
    let agent = start_agent(fleet, &robot, tracker, spool.path(), |s| {
        s.has_map && s.messages.get("tf_static").is_some_and(|&n| n >= 1)
    })
    .await;
    (robot, latched, spool, agent)
}

async fn action_episodes(rmw: Option<u32>) {
    let fleet = fleet().await;
    let (mut robot, _latched, _spool, agent) = action_robot(&fleet, rmw, false).await;

    // 1. Along the wall at y = 0.2: 0.15 m from its cells' centres, below the 0.25 m radius
    //    beyond the map's 0.071 m tolerance. nav2 drives on, and says SUCCEEDED.
    robot.respawn(0.5, pose(3.0, 0.2, 0.0));
    robot.step(0.5).await;
    robot.send_goal(Point2::new(6.0, 0.2)).await;
    for k in 0..300 {
        if k == 100 {
            robot.nav.as_mut().expect("nav").recoveries = 1;
        }
        robot.step(0.5).await;
    }
    robot.finish(ros::goal_status::SUCCEEDED).await;
    // Still there, the goal repeated as SUCCEEDED: no run.
    for _ in 0..20 {
        robot.step(0.0).await;
    }
    robot.publish_status().await;

    // 2. A new episode (the clock restarts), a goal ABORTED half way.
    robot.respawn(0.5, pose(10.0, 4.0, 0.5));
    robot.step(0.5).await;
    robot.send_goal(robot.truth * Point2::new(4.0, 0.0)).await;
    for _ in 0..200 {
        robot.step(0.5).await;
    }
    robot.finish(ros::goal_status::ABORTED).await;

    // 3. A goal preempted by a new one, which succeeds.
    robot.step(0.5).await;
    robot.send_goal(robot.truth * Point2::new(3.0, 0.0)).await;
    for _ in 0..100 {
        robot.step(0.5).await;
    }
    robot.send_goal(robot.truth * Point2::new(2.0, 0.0)).await;
    for _ in 0..200 {
        robot.step(0.5).await;
    }
    robot.finish(ros::goal_status::SUCCEEDED).await;

    let reports = check_runs_ending(
        &fleet,
        &robot,
        &[
            Outcome::Reached,
            Outcome::Aborted,
            Outcome::Aborted,
            Outcome::Reached,
        ],
    )
    .await;
    let statuses: Vec<Option<&str>> = reports
        .iter()
        .map(|r| r.nav2.as_ref().and_then(|n| n.status.as_deref()))
        .collect();
    assert_eq!(
        statuses,
        [
            Some("succeeded"),
            Some("aborted"),
            Some("preempted"),
            Some("succeeded")
        ]
    );
    for r in &reports {
        assert_eq!(r.runs_from, Some(fleet_proto::report::RunsFrom::Action));
        assert_eq!(
            r.goal_source,
            Some(fleet_proto::report::GoalSource::Plan),
            "{}",
            r.run_id
        );
        assert!(r.started_wall.is_some() && r.ended_wall >= r.started_wall);
    }
    // The first: nav2's word, though it came within the radius; its contact counted.
    let first = &reports[0];
    assert_eq!((first.goal.x, first.goal.y), (6.0, 0.2));
    assert_eq!(first.extra_metrics.collisions, Some(1));
    assert_eq!(first.extra_metrics.recoveries, Some(1));
    assert_eq!(first.started_at, 0.5 + DT);
    assert!(first.metrics.min_obstacle_distance.is_some_and(|d| d < 0.2));
    let tolerance = first.contacts.as_ref().map(|c| c.tolerance);
    // Half the diagonal of the map's cells, 0.1 m as an f32 on the wire.
    assert!(tolerance.is_some_and(|t| (t - 0.1 * std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-6));
    assert_eq!(reports[1].extra_metrics.recoveries, Some(0));
    agent.stop().await;
}

/// nav2_simple_commander's `goThroughPoses`: the goals go through `navigate_through_poses`,
/// whose feedback carries one field more. One goal through two poses SUCCEEDED, one CANCELED.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runs_from_the_navigate_through_poses_action() {
    let fleet = fleet().await;
    let (mut robot, _latched, _spool, agent) = action_robot(&fleet, None, true).await;

    robot.respawn(0.5, pose(3.0, 2.0, 0.0));
    robot.step(0.5).await;
    // The plan runs through the poses to the last one: the run's goal.
    robot.send_goal(Point2::new(7.0, 2.0)).await;
    for k in 0..200 {
        if k == 50 {
            robot.nav.as_mut().expect("nav").recoveries = 2;
        }
        robot.step(0.5).await;
    }
    robot.finish(ros::goal_status::SUCCEEDED).await;
    robot.step(0.5).await;
    robot.send_goal(robot.truth * Point2::new(3.0, 0.0)).await;
    for _ in 0..80 {
        robot.step(0.5).await;
    }
    robot.finish(ros::goal_status::CANCELED).await;

    let reports = check_runs_ending(&fleet, &robot, &[Outcome::Reached, Outcome::Aborted]).await;
    let nav2: Vec<(&str, Option<&str>)> = reports
        .iter()
        .map(|r| {
            let n = r.nav2.as_ref().expect("nav2's part");
            (n.action.as_str(), n.status.as_deref())
        })
        .collect();
    assert_eq!(
        nav2,
        [
            ("navigate_through_poses", Some("succeeded")),
            ("navigate_through_poses", Some("canceled"))
        ]
    );
    assert_eq!((reports[0].goal.x, reports[0].goal.y), (7.0, 2.0));
    assert_eq!(reports[0].extra_metrics.recoveries, Some(2));
    assert!(
        reports[1].reason.contains("CANCELED"),
        "{}",
        reports[1].reason
    );
    agent.stop().await;
}
