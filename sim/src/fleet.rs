//! The simulator's Zenoh edge: each simulated robot in its own Zenoh session and namespace,
//! publishing its local topics exactly as a ROS 2 robot behind `zenoh-bridge-ros2dds` would
//! (key = topic name without the leading `/`, CDR payload with its encapsulation header).
//!
//! Per robot: `<ns>/odom` (`nav_msgs/Odometry`, every physics tick, 50 Hz),
//! `<ns>/local_planner/compute_time` (`std_msgs/Float64`) then `<ns>/cmd_vel`
//! (`geometry_msgs/Twist`) at each planner call, `<ns>/map` (`nav_msgs/OccupancyGrid`) at start
//! and every `map_period`, `<ns>/goal_pose` (`geometry_msgs/PoseStamped`) when a run starts,
//! and `<ns>/fleet/run_event` (JSON) with the simulator's outcome when it ends. Header stamps
//! are the simulation clock, which starts at the wall clock's Unix time and runs `speedup`
//! times faster than it.

use std::sync::Arc;
use std::time::{Duration, Instant};

use fleet_core::geometry::{self, yaw};
use fleet_proto::report::{Outcome, RunEvent};
use fleet_proto::ros;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::Session;

use crate::episode::{Episode, EpisodeConfig, EpisodeEnd, Tick};
use crate::maps::SimMap;
use crate::planners::PlannerKind;
use crate::robot::RobotLimits;
use crate::scenario::{PreparedTask, ScenarioError, TaskPlanner};

/// One simulated robot of the fleet.
#[derive(Clone)]
pub struct SimRobot {
    /// The robot's name and ROS namespace.
    pub name: String,
    pub planner: PlannerKind,
    pub map: Arc<SimMap>,
    /// The tasks it drives, in order.
    pub tasks: Vec<PreparedTask>,
    pub limits: RobotLimits,
    pub episode: EpisodeConfig,
    /// Simulated seconds per wall second (1 = real time).
    pub speedup: f64,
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
}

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

/// The odometry message of a tick: ground truth in the map frame (noisy if noise is on).
pub fn odometry_message(tick: &Tick, stamp: f64) -> ros::Odometry {
    let o = tick.odometry;
    let mut cov = [0.0; 36];
    for k in [0, 7, 14, 21, 28, 35] {
        cov[k] = 1e-6;
    }
    let mut msg = planar_odometry(stamp, &o.pose, o.v, o.omega);
    msg.pose.covariance = cov;
    msg.twist.covariance = cov;
    msg
}

/// The odometry message of a robot at `pose` driving at `(v, omega)`, stamped `stamp`.
fn planar_odometry(stamp: f64, pose: &geometry::Pose2, v: f64, omega: f64) -> ros::Odometry {
    let header = ros::Header::at(stamp, "map");
    let (x, y) = (pose.translation.x, pose.translation.y);
    ros::Odometry::planar(header, x, y, yaw(pose), v, omega)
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

    async fn cdr<T: serde::Serialize>(&self, topic: &str, msg: &T) -> anyhow::Result<()> {
        self.put(topic, ros::encode(msg)?).await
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
    // The map goes out first, and the agent gets a moment to build its distance field
    // before the first goal, as a robot's map server comes up before its first mission.
    p.put("map", ros::encode(&grid_message(&robot.map, robot.epoch))?)
        .await?;
    tokio::time::sleep(robot.map_lead).await;
    let wall0 = Instant::now();
    // Simulated time since the start of the robot, s.
    let mut sim = 0.0_f64;
    let stamp = |sim: f64| robot.epoch + sim;
    let map_msg = ros::encode(&grid_message(&robot.map, stamp(0.0)))?;
    let mut last_map;
    let pace = |sim: f64| {
        let target = wall0 + Duration::from_secs_f64(sim / robot.speedup);
        tokio::time::sleep_until(target.into())
    };
    for task in &robot.tasks {
        let mut episode = Episode::with_planner(
            robot.map.clone(),
            task,
            robot.planner,
            robot.limits,
            robot.episode,
        )?;
        // The robot is placed at the task's start; odometry says so before the goal goes out.
        let start = task.task.start;
        let goal = ros::PoseStamped {
            header: ros::Header::at(stamp(sim), "map"),
            pose: geometry::to_ros(&task.task.goal),
        };
        let at_start = planar_odometry(stamp(sim), &start, 0.0, 0.0);
        // The map again with each run, then the robot at its start, then the goal.
        p.put("map", map_msg.clone()).await?;
        last_map = Instant::now();
        p.cdr("odom", &at_start).await?;
        // The run's task and seed, before its goal, so that runs of several planners on the
        // same task pair up.
        let start_event = RunEvent {
            event: "start".into(),
            task: Some(format!("{}/{}", task.task.map, task.task.test)),
            seed: Some(robot.episode.noise.seed),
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
        p.cdr("goal_pose", &goal).await?;
        let run_start = sim;
        let clock0 = Instant::now();
        let mut clock = move || clock0.elapsed();
        let mut outcome = None;
        while let Some(tick) = episode.step_timed(&mut clock) {
            let now = run_start + tick.time;
            pace(now).await;
            p.cdr("odom", &odometry_message(&tick, stamp(now))).await?;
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
                p.put("map", map_msg.clone()).await?;
                last_map = Instant::now();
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
    /// Runs per robot; `None`: as many as its map has MRPB tasks (3 for most maps).
    pub runs: Option<usize>,
    pub seed: u64,
    pub limits: RobotLimits,
    pub episode: EpisodeConfig,
    pub speedup: f64,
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
        let map = plan.maps[(i / plan.planners.len()) % plan.maps.len()].clone();
        let name = format!("robot{}", i + 1);
        let mut planner_of_tasks = TaskPlanner::new(&map, plan.limits)?;
        let mut tasks = Vec::new();
        match plan.tasks {
            TaskSource::Mrpb => {
                let all = crate::scenario::mrpb_tasks_for(map.name())?;
                let runs = plan.runs.unwrap_or(all.len());
                for k in 0..runs {
                    let task = &all[k % all.len()];
                    match planner_of_tasks.prepare(task) {
                        Ok(t) => tasks.push(t),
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
                        Ok(t) => tasks.push(t),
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
        episode.noise.seed = plan.seed.wrapping_add(1000 + i as u64);
        robots.push(SimRobot {
            name,
            planner,
            map,
            tasks,
            limits: plan.limits,
            episode,
            speedup: plan.speedup,
            map_period: Duration::from_secs(30),
            pause: 1.0,
            epoch: plan.epoch,
            match_wait: Duration::from_secs(10),
            map_lead: Duration::from_secs(2),
        });
    }
    Ok((robots, skipped))
}
