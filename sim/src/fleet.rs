//! The simulator's Zenoh edge: each simulated robot in its own Zenoh session and namespace,
//! publishing its local topics exactly as a ROS 2 robot behind `zenoh-bridge-ros2dds` would
//! (key = topic name without the leading `/`, CDR payload with its encapsulation header).
//!
//! Per robot: `<ns>/odom` (`nav_msgs/Odometry`, every physics tick, 50 Hz),
//! `<ns>/local_planner/compute_time` (`std_msgs/Float64`) then `<ns>/cmd_vel`
//! (`geometry_msgs/Twist`) at each planner call, `<ns>/map` (`nav_msgs/OccupancyGrid`) at start,
//! with each run and every `map_period`, and `<ns>/fleet/run_event` (JSON) with the
//! simulator's outcome when a run ends (`collided` when the robot touched a wall or a person).
//! Each run's goal goes, by default ([`Goals::Action`]), through nav2's `navigate_to_pose`
//! action as bt_navigator shows it: `<ns>/navigate_to_pose/_action/status`
//! (`action_msgs/GoalStatusArray`: the goal ACCEPTED, then EXECUTING, then SUCCEEDED on
//! reaching or ABORTED on a collision or a timeout, the last goals repeated),
//! `<ns>/navigate_to_pose/_action/feedback` at 10 Hz, `<ns>/plan` (`nav_msgs/Path`, the global
//! path, at the start and every second) and `<ns>/bumper` (`std_msgs/Bool`, the physics'
//! contact); or ([`Goals::Topic`]) as a `geometry_msgs/PoseStamped` on `<ns>/goal_pose`.
//!
//! A robot as nav2 shows it ([`Frames::Odom`]) also publishes, on `<ns>/tf`
//! (`tf2_msgs/TFMessage`), the localization's `map -> odom` at 20 Hz (post-dated by 0.1 s)
//! and `odom -> base_footprint` at each odometry (which is then in `odom`, child
//! `base_footprint`), and `base_footprint -> base_scan` on `<ns>/tf_static`, latched; with
//! sensors, `<ns>/scan` (`sensor_msgs/LaserScan`, 10 Hz, frame `base_scan`) and
//! `<ns>/local_costmap/costmap` (`nav_msgs/OccupancyGrid`, 5 Hz, frame `odom`). With people
//! (whatever the frames), `<ns>/people` (`people_msgs/People`, 10 Hz of the simulated clock,
//! frame `map`): the people tracker's report of the tick (the true positions, and the
//! velocities by the rule of [`Crowd::tracked`](crate::people::Crowd::tracked)), stamped
//! with that tick's time, after its scan and costmap and before its planner call; an episode
//! without people publishes nothing there. The latched topics (`map`, `tf_static`) are also
//! served to late subscribers from a publication cache, as `zenoh-bridge-ros2dds` serves
//! them: a queryable on `<key>/@adv/pub/<zid>/_` answers with the latest message on `<key>`.
//!
//! Header stamps are the simulation clock, which runs `speedup` times faster than the wall
//! clock: with [`EpisodeClock::Reset`] it starts again from zero at each episode, as an
//! episodic simulator's; with [`EpisodeClock::Continuous`] it starts at `epoch` and runs on.

use std::sync::Arc;
use std::time::{Duration, Instant};

use fleet_core::geometry::{self, yaw};
use fleet_proto::report::{Outcome, RunEvent};
use fleet_proto::ros;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::Session;

use crate::episode::{Episode, EpisodeConfig, EpisodeEnd, Frames, Tick};
use crate::maps::SimMap;
use crate::people::people_message;
use crate::planners::PlannerKind;
use crate::robot::RobotLimits;
use crate::scenario::{PreparedTask, ScenarioError, TaskPlanner};

/// The frame names of a robot as nav2 shows it (each robot has its own `<ns>/tf`).
pub const MAP_FRAME: &str = "map";
pub const ODOM_FRAME: &str = "odom";
pub const BASE_FRAME: &str = "base_footprint";
pub const LASER_FRAME: &str = "base_scan";

/// How the simulation clock runs from one episode to the next.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum EpisodeClock {
    /// Each episode's clock starts from zero, as an episodic simulator's after a reset.
    #[default]
    Reset,
    /// One clock from `epoch`, running on across episodes.
    Continuous,
}

impl EpisodeClock {
    /// The clock called `name` (`reset`, `continuous`).
    pub fn from_name(name: &str) -> Option<EpisodeClock> {
        match name {
            "reset" => Some(EpisodeClock::Reset),
            "continuous" => Some(EpisodeClock::Continuous),
            _ => None,
        }
    }
}

/// One simulated robot of the fleet.
#[derive(Clone)]
pub struct SimRobot {
    /// The robot's name and ROS namespace.
    pub name: String,
    pub planner: PlannerKind,
    pub map: Arc<SimMap>,
    /// The tasks it drives, in order.
    pub tasks: Vec<PreparedTask>,
    /// The seed of each task's run (its people, noise and drift), by the index in `tasks`:
    /// runs of several planners with the same task and seed meet the same people and noise,
    /// and pair up in a comparison. A task without one takes `episode.noise.seed`.
    pub seeds: Vec<u64>,
    pub limits: RobotLimits,
    pub episode: EpisodeConfig,
    /// Simulated seconds per wall second (1 = real time).
    pub speedup: f64,
    /// How the clock runs across episodes.
    pub clock: EpisodeClock,
    /// How often the map goes out again, wall time.
    pub map_period: Duration,
    /// Simulated pause between two runs, s.
    pub pause: f64,
    /// Unix time of the simulation clock's zero.
    pub epoch: f64,
    /// How long to wait, at most, for a subscriber (the robot's agent) before publishing.
    pub match_wait: Duration,
    /// Wall time between the first map and the first goal.
    pub map_lead: Duration,
    /// How goals reach the robot.
    pub goals: Goals,
}

impl SimRobot {
    /// The episode settings of the robot's `k`-th task: its own, with that run's seed.
    pub fn episode_of(&self, k: usize) -> EpisodeConfig {
        let mut config = self.episode;
        if let Some(&seed) = self.seeds.get(k) {
            config.noise.seed = seed;
        }
        config
    }
}

/// How the simulator sends each episode's goal.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Goals {
    /// As nav2's bt_navigator shows a `navigate_to_pose` goal on Zenoh: its status array
    /// (ACCEPTED, EXECUTING, then SUCCEEDED on reaching, ABORTED on a collision or a
    /// timeout), its feedback at 10 Hz, the global plan (at the start and again every
    /// second), and a contact sensor (`bumper`, `std_msgs/Bool`) from the physics. No
    /// `goal_pose`.
    #[default]
    Action,
    /// A `geometry_msgs/PoseStamped` on `goal_pose`.
    Topic,
}

impl Goals {
    pub const NAMES: [&'static str; 2] = ["action", "topic"];

    /// The setting called `name`.
    pub fn from_name(name: &str) -> Option<Goals> {
        match name {
            "action" => Some(Goals::Action),
            "topic" => Some(Goals::Topic),
            _ => None,
        }
    }
}

/// The id of a robot's `k`-th goal: what an action client would draw, here from the robot's
/// name and `k` so that runs are reproducible.
fn goal_id(robot: &str, k: usize) -> [u8; 16] {
    let mut id = [0u8; 16];
    for (i, b) in robot.bytes().enumerate() {
        id[i % 12] ^= b.rotate_left(i as u32 % 8);
    }
    id[12..].copy_from_slice(&(k as u32).to_le_bytes());
    id
}

/// The goals bt_navigator remembers in its status array, at most.
const STATUS_MEMORY: usize = 16;

/// One finished run, as the simulator saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct RunDone {
    pub robot: String,
    pub planner: &'static str,
    pub map: String,
    pub task: String,
    pub outcome: EpisodeEnd,
    /// Simulated duration, s.
    pub duration: f64,
}

/// The robot's map as an `OccupancyGrid` message.
pub fn grid_message(map: &SimMap, stamp: f64) -> ros::OccupancyGrid {
    let g = map.grid();
    ros::OccupancyGrid {
        header: ros::Header::at(stamp, "map"),
        info: ros::MapMetaData {
            map_load_time: ros::Time::from_seconds(stamp),
            resolution: g.geometry.resolution as f32,
            width: g.geometry.width,
            height: g.geometry.height,
            origin: geometry::to_ros(&g.geometry.origin),
        },
        data: g.data.clone(),
    }
}

/// The odometry message of a tick: in the map frame (ground truth, noisy if noise is on)
/// with [`Frames::Map`], in `odom` (child `base_footprint`) with [`Frames::Odom`].
pub fn odometry_message(tick: &Tick, stamp: f64, frames: Frames) -> ros::Odometry {
    let o = tick.odometry;
    let mut cov = [0.0; 36];
    for k in [0, 7, 14, 21, 28, 35] {
        cov[k] = 1e-6;
    }
    let mut msg = planar_odometry(stamp, &o.pose, o.v, o.omega, frames);
    msg.pose.covariance = cov;
    msg.twist.covariance = cov;
    msg
}

/// The odometry message of a robot at `pose` driving at `(v, omega)`, stamped `stamp`.
fn planar_odometry(
    stamp: f64,
    pose: &geometry::Pose2,
    v: f64,
    omega: f64,
    frames: Frames,
) -> ros::Odometry {
    let frame = match frames {
        Frames::Map => MAP_FRAME,
        Frames::Odom => ODOM_FRAME,
    };
    let header = ros::Header::at(stamp, frame);
    let (x, y) = (pose.translation.x, pose.translation.y);
    let mut msg = ros::Odometry::planar(header, x, y, yaw(pose), v, omega);
    if frames == Frames::Odom {
        msg.child_frame_id = BASE_FRAME.into();
    }
    msg
}

/// `parent -> child` (the pose of `child` in `parent`) at `stamp`.
pub fn transform(
    parent: &str,
    child: &str,
    stamp: f64,
    pose: &geometry::Pose2,
) -> ros::TransformStamped {
    ros::TransformStamped {
        header: ros::Header::at(stamp, parent),
        child_frame_id: child.into(),
        transform: ros::Transform {
            translation: ros::Vector3 {
                x: pose.translation.x,
                y: pose.translation.y,
                z: 0.0,
            },
            rotation: ros::Quaternion::from_yaw(yaw(pose)),
        },
    }
}

/// The laser scan message of `ranges` stamped `stamp`, in `base_scan`.
pub fn scan_message(
    laser: &crate::laser::LaserConfig,
    ranges: &[f32],
    stamp: f64,
) -> ros::LaserScan {
    ros::LaserScan {
        header: ros::Header::at(stamp, LASER_FRAME),
        angle_min: laser.angle_min as f32,
        angle_max: (laser.angle_min
            + (laser.beams.saturating_sub(1)) as f64 * laser.angle_increment)
            as f32,
        angle_increment: laser.angle_increment as f32,
        time_increment: 0.0,
        scan_time: (1.0 / laser.rate) as f32,
        range_min: laser.range_min as f32,
        range_max: laser.range_max as f32,
        ranges: ranges.to_vec(),
        intensities: Vec::new(),
    }
}

/// The local costmap message, stamped `stamp`, in `odom` (in `map` with [`Frames::Map`],
/// whose odometry frame is the map frame).
pub fn costmap_message(
    grid: &fleet_core::map::OccupancyGrid,
    stamp: f64,
    frames: Frames,
) -> ros::OccupancyGrid {
    let frame = match frames {
        Frames::Map => MAP_FRAME,
        Frames::Odom => ODOM_FRAME,
    };
    ros::OccupancyGrid {
        header: ros::Header::at(stamp, frame),
        info: ros::MapMetaData {
            map_load_time: ros::Time::from_seconds(stamp),
            resolution: grid.geometry.resolution as f32,
            width: grid.geometry.width,
            height: grid.geometry.height,
            origin: geometry::to_ros(&grid.geometry.origin),
        },
        data: grid.data.clone(),
    }
}

/// The global plan (`nav_msgs/Path`) along `path`, in the map frame, stamped `stamp`: its
/// last pose is the goal.
pub fn plan_message(path: &crate::global_path::GlobalPath, stamp: f64) -> ros::Path {
    let points = path.points();
    let poses = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let next = points
                .get(i + 1)
                .or(i.checked_sub(1).and_then(|j| points.get(j)));
            let heading = match next {
                Some(n) if i + 1 < points.len() => (n.y - p.y).atan2(n.x - p.x),
                Some(prev) => (p.y - prev.y).atan2(p.x - prev.x),
                None => 0.0,
            };
            ros::PoseStamped {
                header: ros::Header::at(stamp, MAP_FRAME),
                pose: geometry::to_ros(&geometry::pose(p.x, p.y, heading)),
            }
        })
        .collect();
    ros::Path {
        header: ros::Header::at(stamp, MAP_FRAME),
        poses,
    }
}

impl From<EpisodeEnd> for Outcome {
    fn from(end: EpisodeEnd) -> Outcome {
        match end {
            EpisodeEnd::Reached => Outcome::Reached,
            EpisodeEnd::Collided => Outcome::Collided,
            EpisodeEnd::Timeout => Outcome::Timeout,
        }
    }
}

struct Publisher {
    session: Session,
    ns: String,
}

impl Publisher {
    async fn put(&self, topic: &str, bytes: Vec<u8>) -> anyhow::Result<()> {
        self.session
            .put(format!("{}/{topic}", self.ns), bytes)
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| anyhow::anyhow!("cannot publish {}/{topic}: {e}", self.ns))
    }

    /// bt_navigator's status array of `navigate_to_pose`.
    async fn status(&self, statuses: &[ros::GoalStatus]) -> anyhow::Result<()> {
        let msg = ros::GoalStatusArray {
            status_list: statuses.to_vec(),
        };
        self.cdr("navigate_to_pose/_action/status", &msg).await
    }

    async fn cdr<T: serde::Serialize>(&self, topic: &str, msg: &T) -> anyhow::Result<()> {
        let bytes = ros::encode(msg)
            .map_err(|e| anyhow::anyhow!("cannot encode {}/{topic}: {e}", self.ns))?;
        self.put(topic, bytes).await
    }

    /// Publishes a latched topic's message and keeps it in the topic's publication cache.
    async fn latched(&self, cache: &Latched, bytes: Vec<u8>) -> anyhow::Result<()> {
        if let Ok(mut c) = cache.message.lock() {
            *c = Some(bytes.clone());
        }
        self.put(&cache.topic, bytes).await
    }
}

/// The publication cache of a latched topic, as a Zenoh advanced publisher keeps it: a
/// queryable on `<key>/@adv/pub/<zid>/_` that answers with the latest message on `<key>`.
struct Latched {
    topic: String,
    message: Arc<std::sync::Mutex<Option<Vec<u8>>>>,
    _serve: tokio::task::JoinHandle<()>,
}

impl Latched {
    async fn declare(session: &Session, ns: &str, topic: &str) -> anyhow::Result<Latched> {
        let key = format!("{ns}/{topic}");
        let cache_key = format!("{key}/@adv/pub/{}/_", session.zid());
        let queryable = session
            .declare_queryable(cache_key.clone())
            .await
            .map_err(|e| anyhow::anyhow!("cannot declare the cache {cache_key}: {e}"))?;
        let message: Arc<std::sync::Mutex<Option<Vec<u8>>>> = Arc::default();
        let cached = message.clone();
        let serve = tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                let m = cached.lock().ok().and_then(|m| m.clone());
                if let Some(m) = m {
                    if let Err(e) = query.reply(key.clone(), m).await {
                        tracing::debug!("cannot answer a query of {key}'s cache: {e}");
                    }
                }
            }
        });
        Ok(Latched {
            topic: topic.to_owned(),
            message,
            _serve: serve,
        })
    }
}

impl Drop for Latched {
    fn drop(&mut self) {
        self._serve.abort();
    }
}

/// `base_footprint -> base_scan`, the laser's mount.
fn laser_mount_message(config: &EpisodeConfig) -> ros::TFMessage {
    ros::TFMessage {
        transforms: vec![transform(BASE_FRAME, LASER_FRAME, 0.0, &config.laser.mount)],
    }
}

/// Drives `robot` through its tasks on `session`, in (scaled) real time. `done` hears of each
/// finished run. Returns once every task is driven.
pub async fn drive(
    session: Session,
    robot: SimRobot,
    done: flume::Sender<RunDone>,
) -> anyhow::Result<()> {
    let p = Publisher {
        session,
        ns: robot.name.clone(),
    };
    // Puts before a subscriber has matched would be lost: give the robot's agent a moment to
    // be there (a robot without an agent drives anyway, after the wait).
    if let Ok(probe) = p.session.declare_publisher(format!("{}/odom", p.ns)).await {
        let deadline = Instant::now() + robot.match_wait;
        while Instant::now() < deadline {
            if probe
                .matching_status()
                .await
                .map(|m| m.matching())
                .unwrap_or(false)
            {
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
    let frames = robot.episode.frames;
    let reset = robot.clock == EpisodeClock::Reset;
    let map_cache = Latched::declare(&p.session, &p.ns, "map").await?;
    let tf_static_cache = Latched::declare(&p.session, &p.ns, "tf_static").await?;
    let tf_static = ros::encode(&laser_mount_message(&robot.episode))?;
    // The map goes out first, and the agent gets a moment to build its distance field
    // before the first goal, as a robot's map server comes up before its first mission.
    let map_stamp = if reset { 0.0 } else { robot.epoch };
    let map_msg = ros::encode(&grid_message(&robot.map, map_stamp))?;
    p.latched(&map_cache, map_msg.clone()).await?;
    if frames == Frames::Odom {
        p.latched(&tf_static_cache, tf_static.clone()).await?;
    }
    tokio::time::sleep(robot.map_lead).await;
    let wall0 = Instant::now();
    // Simulated time since the start of the robot, s.
    let mut sim = 0.0_f64;
    let mut last_map;
    let pace = |sim: f64| {
        let target = wall0 + Duration::from_secs_f64(sim / robot.speedup);
        tokio::time::sleep_until(target.into())
    };
    let mut statuses: Vec<ros::GoalStatus> = Vec::new();
    for (k, task) in robot.tasks.iter().enumerate() {
        let config = robot.episode_of(k);
        let mut episode =
            Episode::with_planner(robot.map.clone(), task, robot.planner, robot.limits, config)?;
        let run_start = sim;
        // The episode's clock: from zero at each episode, or one clock from the epoch.
        let stamp = |t: f64| {
            if reset {
                t
            } else {
                robot.epoch + run_start + t
            }
        };
        // The robot is placed at the task's start; odometry says so before the goal goes out
        // (in `odom`, the start is where the odometry frame begins).
        let start = match frames {
            Frames::Map => task.task.start,
            Frames::Odom => geometry::Pose2::identity(),
        };
        let goal = ros::PoseStamped {
            header: ros::Header::at(stamp(0.0), MAP_FRAME),
            pose: geometry::to_ros(&task.task.goal),
        };
        let at_start = planar_odometry(stamp(0.0), &start, 0.0, 0.0, frames);
        // The map again with each run, then the robot at its start, then the goal.
        p.latched(&map_cache, map_msg.clone()).await?;
        last_map = Instant::now();
        p.cdr("odom", &at_start).await?;
        if frames == Frames::Odom {
            p.latched(&tf_static_cache, tf_static.clone()).await?;
        }
        // The run's task and seed, before its goal, so that runs of several planners on the
        // same task pair up.
        let start_event = RunEvent {
            event: "start".into(),
            task: Some(format!("{}/{}", task.task.map, task.task.test)),
            seed: Some(config.noise.seed),
            ..RunEvent::default()
        };
        p.session
            .put(
                format!("{}/fleet/run_event", p.ns),
                serde_json::to_vec(&start_event)?,
            )
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| anyhow::anyhow!("cannot publish the run event: {e}"))?;
        let action = robot.goals == Goals::Action;
        if action {
            // nav_msgs/Path of the global plan, in the map frame.
            statuses.push(ros::GoalStatus {
                goal_info: ros::GoalInfo {
                    goal_id: goal_id(&robot.name, k),
                    stamp: ros::Time::from_seconds(stamp(0.0)),
                },
                status: ros::goal_status::ACCEPTED,
            });
            if statuses.len() > STATUS_MEMORY {
                statuses.remove(0);
            }
            p.status(&statuses).await?;
            if let Some(last) = statuses.last_mut() {
                last.status = ros::goal_status::EXECUTING;
            }
            p.status(&statuses).await?;
            p.cdr("plan", &plan_message(episode.path(), stamp(0.0)))
                .await?;
        } else {
            p.cdr("goal_pose", &goal).await?;
        }
        let mut next_plan = 1.0;
        let mut next_feedback = 0.0;
        let clock0 = Instant::now();
        let mut clock = move || clock0.elapsed();
        let mut outcome = None;
        while let Some(tick) = episode.step_timed(&mut clock) {
            let now = run_start + tick.time;
            pace(now).await;
            let t = stamp(tick.time);
            if frames == Frames::Odom {
                let mut transforms: Vec<ros::TransformStamped> = tick
                    .fixes
                    .iter()
                    .flatten()
                    .map(|f| transform(MAP_FRAME, ODOM_FRAME, stamp(f.stamp), &f.map_to_odom))
                    .collect();
                transforms.push(transform(ODOM_FRAME, BASE_FRAME, t, &tick.odometry.pose));
                p.cdr("tf", &ros::TFMessage { transforms }).await?;
            }
            p.cdr("odom", &odometry_message(&tick, t, frames)).await?;
            if tick.scan {
                if let Some(scan) = episode.scan() {
                    let msg = scan_message(&robot.episode.laser, &scan.ranges, t);
                    p.cdr("scan", &msg).await?;
                }
            }
            if tick.costmap {
                if let Some(costmap) = episode.costmap() {
                    let msg = costmap_message(costmap.grid(), t, frames);
                    p.cdr("local_costmap/costmap", &msg).await?;
                }
            }
            if tick.people {
                let msg = people_message(episode.tracked_people(), t);
                p.cdr("people", &msg).await?;
            }
            if let Some(control) = tick.control {
                if let Some(c) = control.compute_time {
                    p.cdr("local_planner/compute_time", &ros::Float64 { data: c })
                        .await?;
                }
                let cmd = ros::Twist {
                    linear: ros::Vector3 {
                        x: control.command.v,
                        y: 0.0,
                        z: 0.0,
                    },
                    angular: ros::Vector3 {
                        x: 0.0,
                        y: 0.0,
                        z: control.command.omega,
                    },
                };
                p.cdr("cmd_vel", &cmd).await?;
            }
            if last_map.elapsed() >= robot.map_period {
                p.latched(&map_cache, map_msg.clone()).await?;
                last_map = Instant::now();
            }
            if action {
                if tick.time + 1e-9 >= next_plan {
                    next_plan += 1.0;
                    p.cdr("plan", &plan_message(episode.path(), t)).await?;
                }
                if tick.time + 1e-9 >= next_feedback {
                    next_feedback += 0.1;
                    let goal_at = task.task.goal.translation.vector;
                    let here = tick.truth.pose.translation.vector;
                    let feedback = ros::NavigationFeedbackMessage {
                        goal_id: goal_id(&robot.name, k),
                        feedback: ros::NavigationFeedback {
                            current_pose: ros::PoseStamped {
                                header: ros::Header::at(t, MAP_FRAME),
                                pose: geometry::to_ros(&tick.truth.pose),
                            },
                            navigation_time: ros::Duration {
                                sec: tick.time.floor() as i32,
                                nanosec: (tick.time.fract() * 1e9) as u32,
                            },
                            estimated_time_remaining: ros::Duration::default(),
                            number_of_recoveries: 0,
                            distance_remaining: (goal_at - here).norm() as f32,
                        },
                    };
                    p.cdr("navigate_to_pose/_action/feedback", &feedback)
                        .await?;
                    // The bumper, from the physics: touching once the judge says so.
                    let touching = tick.outcome == Some(EpisodeEnd::Collided);
                    p.cdr("bumper", &ros::Bool { data: touching }).await?;
                } else if tick.outcome == Some(EpisodeEnd::Collided) {
                    p.cdr("bumper", &ros::Bool { data: true }).await?;
                }
            }
            if tick.outcome.is_some() {
                outcome = tick.outcome;
                sim = now;
            }
        }
        let outcome = outcome.unwrap_or(EpisodeEnd::Timeout);
        let event = RunEvent {
            event: "end".into(),
            outcome: Some(outcome.into()),
            ..RunEvent::default()
        };
        p.session
            .put(
                format!("{}/fleet/run_event", p.ns),
                serde_json::to_vec(&event)?,
            )
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| anyhow::anyhow!("cannot publish the run event: {e}"))?;
        if action {
            if let Some(last) = statuses.last_mut() {
                last.status = if outcome == EpisodeEnd::Reached {
                    ros::goal_status::SUCCEEDED
                } else {
                    ros::goal_status::ABORTED
                };
            }
            p.status(&statuses).await?;
            p.cdr("bumper", &ros::Bool { data: false }).await?;
        }
        let _ = done.send(RunDone {
            robot: robot.name.clone(),
            planner: robot.planner.name(),
            map: robot.map.name().to_owned(),
            task: task.task.test.clone(),
            outcome,
            duration: sim - run_start,
        });
        sim += robot.pause;
        pace(sim).await;
    }
    Ok(())
}

/// Where a fleet's tasks come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskSource {
    /// The MRPB tasks of each robot's map (`tasks.csv`), in order, repeated as needed.
    Mrpb,
    /// Random reachable start/goal pairs, from the seed.
    Random,
}

/// A fleet to assemble.
#[derive(Debug, Clone)]
pub struct FleetPlan {
    pub robots: usize,
    pub planners: Vec<PlannerKind>,
    pub maps: Vec<Arc<SimMap>>,
    pub tasks: TaskSource,
    /// Runs per robot; `None`: `passes` times as many as its map has MRPB tasks (3 for most
    /// maps).
    pub runs: Option<usize>,
    /// Passes over the map's MRPB tasks when `runs` is `None`, each pass with its own seed
    /// (see [`SimRobot::seeds`]); 0 counts as 1.
    pub passes: usize,
    pub seed: u64,
    pub limits: RobotLimits,
    pub episode: EpisodeConfig,
    /// People on each map (in the order of `maps`); empty: `episode.people.count` on every
    /// map, one value: that many on every map.
    pub people: Vec<usize>,
    pub speedup: f64,
    pub clock: EpisodeClock,
    pub epoch: f64,
}

/// A task left out, and why.
#[derive(Debug, Clone)]
pub struct Skipped {
    pub robot: String,
    pub task: String,
    pub reason: String,
}

/// Assembles the fleet: robot `i` (named `robot<i+1>`) drives planner `i mod P` on map
/// `(i / P) mod M`, so that every planner meets every map as soon as there are `P x M`
/// robots. A task whose start or goal is blocked or unreachable is skipped with a warning and
/// counted, not fatal.
pub fn assemble(plan: &FleetPlan) -> Result<(Vec<SimRobot>, Vec<Skipped>), ScenarioError> {
    let mut robots = Vec::new();
    let mut skipped = Vec::new();
    for i in 0..plan.robots {
        let planner = plan.planners[i % plan.planners.len()];
        let map_index = (i / plan.planners.len()) % plan.maps.len();
        let map = plan.maps[map_index].clone();
        let name = format!("robot{}", i + 1);
        let mut planner_of_tasks = TaskPlanner::new(&map, plan.limits)?;
        let mut tasks = Vec::new();
        let mut seeds = Vec::new();
        match plan.tasks {
            TaskSource::Mrpb => {
                let all = crate::scenario::mrpb_tasks_for(map.name())?;
                let runs = plan.runs.unwrap_or(all.len() * plan.passes.max(1));
                // The robots driving one map with different planners (the same `replica`)
                // share their seeds: the k-th pass over the map's tasks has seed
                // `seed + 1000 + replica * passes + k`, whatever the planner.
                let passes = runs.div_ceil(all.len().max(1)) as u64;
                let replica = (i / (plan.planners.len() * plan.maps.len()).max(1)) as u64;
                for k in 0..runs {
                    let task = &all[k % all.len()];
                    let pass = (k / all.len().max(1)) as u64;
                    match planner_of_tasks.prepare(task) {
                        Ok(t) => {
                            tasks.push(t);
                            seeds.push(
                                plan.seed
                                    .wrapping_add(1000)
                                    .wrapping_add(replica * passes + pass),
                            );
                        }
                        Err(e) => skipped.push(Skipped {
                            robot: name.clone(),
                            task: format!("{}/{}", task.map, task.test),
                            reason: e.to_string(),
                        }),
                    }
                }
            }
            TaskSource::Random => {
                let runs = plan.runs.unwrap_or(3);
                let seed = plan.seed.wrapping_add(i as u64);
                let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(seed);
                for k in 0..runs {
                    match planner_of_tasks.random(&mut rng, 5.0, k + 1) {
                        Ok(t) => {
                            tasks.push(t);
                            seeds.push(plan.seed.wrapping_add(1000 + i as u64));
                        }
                        Err(e) => skipped.push(Skipped {
                            robot: name.clone(),
                            task: format!("{}/random-{}", map.name(), k + 1),
                            reason: e.to_string(),
                        }),
                    }
                }
            }
        }
        let mut episode = plan.episode;
        match plan.people.as_slice() {
            [] => {}
            [n] => episode.people.count = *n,
            many => episode.people.count = many.get(map_index).copied().unwrap_or(0),
        }
        episode.noise.seed = plan.seed.wrapping_add(1000 + i as u64);
        robots.push(SimRobot {
            name,
            planner,
            map,
            tasks,
            seeds,
            limits: plan.limits,
            episode,
            speedup: plan.speedup,
            clock: plan.clock,
            map_period: Duration::from_secs(30),
            pause: 1.0,
            epoch: plan.epoch,
            match_wait: Duration::from_secs(10),
            map_lead: Duration::from_secs(2),
            goals: Goals::Action,
        });
    }
    Ok((robots, skipped))
}
