//! One robot driving one task in simulated time, closed loop: physics, odometry, the local
//! planner, and the judge of the outcome, one tick at a time.
//!
//! Time advances in physics steps of `physics_dt` (0.02 s: odometry at 50 Hz). Tick `k`
//! happens at `t = k × physics_dt` and, in this order:
//!
//! 1. reads the odometry at `t` (the true state, plus Gaussian noise if asked for);
//! 2. judges the true state: [`EpisodeEnd::Collided`] if the robot's centre is closer to an
//!    obstacle than its radius, else [`EpisodeEnd::Reached`] within `goal_tolerance` of the
//!    goal, else [`EpisodeEnd::Timeout`] at the task's timeout; an ended episode ticks no more;
//! 3. on control ticks, calls the planner with the odometry: the first tick at or after each
//!    multiple of the control period (`1 / control_rate`), so 10 Hz runs every 5th tick and
//!    20 Hz alternates 2 and 3 ticks; the command (plus Gaussian noise if asked for) is held
//!    until the next control tick;
//! 4. integrates the robot over `physics_dt` towards the held command.
//!
//! Each tick comes out as a plain [`Tick`] (what a ROS 2 layer publishes as `/odom` and
//! `/cmd_vel`, with the planner's compute time). The core has no clock: the compute time
//! is measured only when the caller hands [`Episode::step_timed`] one, e.g.
//! `let t0 = Instant::now(); episode.step_timed(&mut || t0.elapsed())`.
//!
//! **Robots as nav2 shows them** ([`EpisodeConfig::nav2`]): with [`Frames::Odom`] the
//! odometry is in the robot's own `odom` frame, which starts at the spawn pose and drifts
//! ([`localization`](crate::localization)), and each tick carries the localization's
//! `map -> odom` fixes due by then. With `sensors`, a laser scans at 10 Hz and the local
//! costmap is rebuilt at 5 Hz (both before the planner call of their tick), and the planners
//! see the world only through them, in the `odom` frame as nav2's controller does: the robot
//! as its odometry has it, the global path brought into `odom` through the latest fix, and
//! the obstacles of the costmap's lethal cells (DWA, RPP) or of the scan points (the
//! potential field). With `people`, a [`Crowd`] walks the map (absent from the map the
//! planners know), moved after the robot at each tick; touching a person, as touching a
//! wall, is [`EpisodeEnd::Collided`]. A people tracker then reports them at
//! [`TRACKER_RATE`] (10 Hz), on the first tick at or after each multiple of its period, as
//! the crowd stands at that tick (before it moves on; see [`Crowd::tracked`] for the
//! velocities): [`Tick::people`], [`Episode::tracked_people`]. An episode without people
//! has no tracker.
//!
//! Noise comes from its own generator seeded from [`NoiseConfig::seed`], so the same seed
//! gives the same trajectory; without noise (the default) the episode is deterministic
//! anyway.

use std::fmt;
use std::sync::Arc;
use std::time::Duration;

use fleet_core::geometry::{Point2, Pose2, UnitComplex};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use fleet_core::distance::DistanceField;

use crate::costmap::{scan_field, CostmapConfig, LocalCostmap};
use crate::global_path::GlobalPath;
use crate::laser::{Laser, LaserConfig, Scan};
use crate::localization::{Fix, Localization};
use crate::maps::SimMap;
use crate::people::{Crowd, PeopleConfig, TrackedPerson, TRACKER_RATE};
use crate::planners::{LocalPlanner, PlannerError, PlannerKind, Senses};
use crate::robot::{position, Command, Robot, RobotError, RobotLimits, RobotState};
use crate::scenario::{PreparedTask, Task};

/// Gaussian noise, all standard deviations 0 (off) by default.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NoiseConfig {
    /// Seed of the noise generator.
    pub seed: u64,
    /// Odometry position noise, m (each axis, each tick).
    pub odom_position: f64,
    /// Odometry heading noise, rad.
    pub odom_yaw: f64,
    /// Odometry velocity noise, m/s for `v` and rad/s for `omega`.
    pub odom_velocity: f64,
    /// Noise on the executed linear command, m/s (drawn at each control tick).
    pub command_v: f64,
    /// Noise on the executed angular command, rad/s.
    pub command_omega: f64,
}

impl NoiseConfig {
    fn is_off(&self) -> bool {
        [
            self.odom_position,
            self.odom_yaw,
            self.odom_velocity,
            self.command_v,
            self.command_omega,
        ]
        .iter()
        .all(|&s| s == 0.0)
    }
}

/// Which frame the odometry reports poses in.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Frames {
    /// Ground truth in the map frame (the odometry frame is the map frame).
    #[default]
    Map,
    /// The robot's own drifting `odom` frame, localized on TF, as nav2 robots.
    Odom,
}

impl Frames {
    /// The mode's name: `map`, `odom`.
    pub fn name(self) -> &'static str {
        match self {
            Frames::Map => "map",
            Frames::Odom => "odom",
        }
    }
}

/// Settings of an episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeConfig {
    /// Physics and odometry step, s. Default 0.02 (50 Hz).
    pub physics_dt: f64,
    /// Planner calls per second, Hz. Default 10 (10 to 20 is usual).
    pub control_rate: f64,
    /// Distance to the goal that counts as reached, m. Default 0.3.
    pub goal_tolerance: f64,
    /// Timeout instead of the task's, s.
    pub timeout: Option<f64>,
    /// Noise on odometry and commands; off by default.
    pub noise: NoiseConfig,
    /// The odometry's frame. Default [`Frames::Map`] (ground truth).
    pub frames: Frames,
    /// With [`Frames::Odom`], the odometry frame's drift, m/s. Default 0.
    pub odom_drift: f64,
    /// With [`Frames::Odom`], the localization's error (standard deviation), m. Default 0.
    pub loc_noise: f64,
    /// A laser and a local costmap, through which the planners see. Default off (the
    /// planners see the static map's distance field).
    pub sensors: bool,
    /// People walking on the map; [`PeopleConfig::count`] 0 (the default) for none. People
    /// need `sensors`: planners see them only through the laser and the costmap.
    pub people: PeopleConfig,
    /// The laser's settings.
    pub laser: LaserConfig,
    /// The local costmap's settings.
    pub costmap: CostmapConfig,
}

impl Default for EpisodeConfig {
    fn default() -> EpisodeConfig {
        EpisodeConfig {
            physics_dt: 0.02,
            control_rate: 10.0,
            goal_tolerance: 0.3,
            timeout: None,
            noise: NoiseConfig::default(),
            frames: Frames::Map,
            odom_drift: 0.0,
            loc_noise: 0.0,
            sensors: false,
            people: PeopleConfig::default(),
            laser: LaserConfig::default(),
            costmap: CostmapConfig::default(),
        }
    }
}

/// The default odometry drift of robots as nav2 shows them, m/s.
pub const DEFAULT_ODOM_DRIFT: f64 = 0.005;

impl EpisodeConfig {
    /// A robot as nav2 in a simulator shows it: odometry in its own drifting `odom` frame
    /// ([`DEFAULT_ODOM_DRIFT`]), a laser and a local costmap the planners see through,
    /// `people` people walking.
    pub fn nav2(people: usize) -> EpisodeConfig {
        EpisodeConfig {
            frames: Frames::Odom,
            odom_drift: DEFAULT_ODOM_DRIFT,
            sensors: true,
            people: PeopleConfig {
                count: people,
                ..PeopleConfig::default()
            },
            ..EpisodeConfig::default()
        }
    }
}

impl EpisodeConfig {
    /// Checks the settings: positive step, rate, tolerance and timeout, a control rate no
    /// faster than the physics, non-negative noise.
    pub fn validate(&self) -> Result<(), EpisodeError> {
        let positive = |name, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(EpisodeError::NotPositive { name, value })
            }
        };
        positive("physics_dt", self.physics_dt)?;
        positive("control_rate", self.control_rate)?;
        positive("goal_tolerance", self.goal_tolerance)?;
        if let Some(t) = self.timeout {
            positive("timeout", t)?;
        }
        if self.control_rate * self.physics_dt > 1.0 + 1e-9 {
            return Err(EpisodeError::ControlFasterThanPhysics {
                rate: self.control_rate,
                physics: 1.0 / self.physics_dt,
            });
        }
        let n = self.noise;
        for (name, value) in [
            ("odom_drift", self.odom_drift),
            ("loc_noise", self.loc_noise),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(EpisodeError::Noise { name, value });
            }
        }
        if self.people.count > 0 && !self.sensors {
            return Err(EpisodeError::PeopleWithoutSensors);
        }
        let p = self.people;
        let laser_ok = self.laser.beams > 0
            && self.laser.rate > 0.0
            && self.laser.range_max > self.laser.range_min
            && self.laser.angle_increment.is_finite();
        let costmap_ok = self.costmap.rate > 0.0
            && self.costmap.resolution > 0.0
            && self.costmap.size >= self.costmap.resolution
            && self.costmap.inflation_radius.is_finite();
        let people_ok = p.radius > 0.0
            && p.speed_min > 0.0
            && p.speed_min <= p.speed_max
            && p.pause_min >= 0.0
            && p.pause_min <= p.pause_max;
        if !(laser_ok && costmap_ok && people_ok) {
            return Err(EpisodeError::Sensors);
        }
        for (name, value) in [
            ("odom_position", n.odom_position),
            ("odom_yaw", n.odom_yaw),
            ("odom_velocity", n.odom_velocity),
            ("command_v", n.command_v),
            ("command_omega", n.command_omega),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(EpisodeError::Noise { name, value });
            }
        }
        Ok(())
    }
}

/// Why an episode could not start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EpisodeError {
    /// A setting that must be positive is not.
    #[error("episode {name} must be a finite number above 0, got {value}")]
    NotPositive {
        /// The setting's name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// The planner would run more often than the physics steps.
    #[error("control rate {rate} Hz is faster than the physics ({physics} Hz)")]
    ControlFasterThanPhysics {
        /// Control rate, Hz.
        rate: f64,
        /// Physics rate, Hz.
        physics: f64,
    },
    /// A noise standard deviation is negative or not finite.
    #[error("noise {name} must be a finite standard deviation of at least 0, got {value}")]
    Noise {
        /// The setting's name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// People would be invisible to the planners.
    #[error("people need sensors: the planners see them only through the laser and the costmap")]
    PeopleWithoutSensors,
    /// A setting of the laser, the costmap or the people is out of range.
    #[error("laser, costmap or people settings out of range (positive rates, sizes, radii and speeds; minima below maxima)")]
    Sensors,
    /// The planner could not be built.
    #[error(transparent)]
    Planner(#[from] PlannerError),
    /// The robot could not be placed at the task's start.
    #[error("task {map}/{test}: {source}")]
    Robot {
        /// The task's map.
        map: String,
        /// The task's name.
        test: String,
        /// What was wrong.
        source: RobotError,
    },
}

/// How an episode ended, as the simulator judges it from the true state (the agent judges
/// the run from the robot's topics on its own; the fleet's reports carry that outcome).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EpisodeEnd {
    /// The robot came within the goal tolerance without touching anything.
    Reached,
    /// The robot touched an obstacle.
    Collided,
    /// Time ran out.
    Timeout,
}

impl EpisodeEnd {
    /// The ending's name: `reached`, `collided`, `timeout`.
    pub fn name(self) -> &'static str {
        match self {
            EpisodeEnd::Reached => "reached",
            EpisodeEnd::Collided => "collided",
            EpisodeEnd::Timeout => "timeout",
        }
    }
}

impl fmt::Display for EpisodeEnd {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One odometry reading of the simulated robot: the pose and twist it reports about itself
/// (what goes out as `nav_msgs/Odometry`), the true state plus noise if noise is on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryReading {
    /// Pose in the odometry frame (the map frame with [`Frames::Map`]).
    pub pose: Pose2,
    /// Measured linear velocity, m/s.
    pub v: f64,
    /// Measured angular velocity, rad/s.
    pub omega: f64,
}

/// A planner call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlTick {
    /// The command the planner answered (before command noise).
    pub command: Command,
    /// The planner's compute time, s, when the caller gave a clock.
    pub compute_time: Option<f64>,
}

/// What happened at one tick, all at its `time`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// Tick number, from 0.
    pub index: u64,
    /// Simulated time, s.
    pub time: f64,
    /// The odometry sample (noisy if noise is on).
    pub odometry: OdometryReading,
    /// The true state.
    pub truth: RobotState,
    /// True distance from the robot's centre to the closest obstacle, m (infinite on a map
    /// without obstacle).
    pub clearance: f64,
    /// The true pose of the odometry frame in the map (identity with [`Frames::Map`]).
    pub map_to_odom: Pose2,
    /// The localization's `map -> odom` fixes due by this tick, in order ([`Frames::Odom`]).
    pub fixes: [Option<Fix>; 2],
    /// A new scan at this tick ([`Episode::scan`]).
    pub scan: bool,
    /// A new local costmap at this tick ([`Episode::costmap`]).
    pub costmap: bool,
    /// A new report of the people tracker at this tick ([`Episode::tracked_people`]): the
    /// people as they stand at this tick's `time`.
    pub people: bool,
    /// The planner call, on control ticks.
    pub control: Option<ControlTick>,
    /// How the episode ended, on its last tick.
    pub outcome: Option<EpisodeEnd>,
}

/// Totals of an episode so far.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeSummary {
    /// How it ended, once it has.
    pub outcome: Option<EpisodeEnd>,
    /// Simulated time of the last tick, s.
    pub time: f64,
    /// Distance driven, m.
    pub distance: f64,
    /// Smallest clearance met, m.
    pub min_clearance: f64,
    /// Planner calls.
    pub planner_calls: u64,
    /// Sum of the measured compute times, s (0 without clock).
    pub compute_time: f64,
}

/// One robot on one task (see the module docs).
pub struct Episode {
    map: Arc<SimMap>,
    task: Task,
    path: GlobalPath,
    timeout: f64,
    planner: Box<dyn LocalPlanner>,
    robot: Robot,
    config: EpisodeConfig,
    period: f64,
    noise: Option<StdRng>,
    /// Next tick's number.
    index: u64,
    /// Control ticks so far.
    controls: u64,
    /// The command being executed (after noise).
    held: Command,
    summary: EpisodeSummary,
    last_position: Point2<f64>,
    localization: Option<Localization>,
    crowd: Crowd,
    /// The people tracker's latest report, and how many it made.
    tracked: Vec<TrackedPerson>,
    trackings: u64,
    sensors: Option<Sensors>,
}

/// What a robot with sensors has: the laser and its latest scan, the costmap, the field of
/// the latest scan's points, and the path in `odom`.
struct Sensors {
    laser: Laser,
    scan: Scan,
    scans: u64,
    /// The latest scan's points in `odom`.
    points: Vec<Point2<f64>>,
    costmap: LocalCostmap,
    costmaps: u64,
    scan_field: DistanceField,
    /// The global path in `odom`, and the fix it was brought there with.
    path: GlobalPath,
    path_fix: Option<Pose2>,
}

/// A seed of its own for each part of the world, from the episode's seed, a part's tag and
/// the task's name.
fn sub_seed(seed: u64, tag: u64, task: &str) -> u64 {
    // FNV-1a over the task's name, mixed with the seed and the tag.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ tag;
    for b in task.bytes().chain(seed.to_le_bytes()) {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

impl fmt::Debug for Episode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Episode")
            .field("map", &self.map.name())
            .field("task", &self.task)
            .field("planner", &self.planner.name())
            .field("state", &self.robot.state())
            .field("summary", &self.summary)
            .finish_non_exhaustive()
    }
}

/// A zero-mean Gaussian sample of standard deviation `sigma` (Box-Muller).
fn gaussian(rng: &mut StdRng, sigma: f64) -> f64 {
    if sigma == 0.0 {
        return 0.0;
    }
    let u1: f64 = 1.0 - rng.gen::<f64>(); // (0, 1]
    let u2: f64 = rng.gen();
    sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl Episode {
    /// An episode of `planner` driving a robot with `limits` on the prepared task, on
    /// `map` (the map the task was prepared on).
    pub fn new(
        map: Arc<SimMap>,
        task: &PreparedTask,
        mut planner: Box<dyn LocalPlanner>,
        limits: RobotLimits,
        config: EpisodeConfig,
    ) -> Result<Episode, EpisodeError> {
        config.validate()?;
        let robot = Robot::new(limits, task.task.start).map_err(|source| EpisodeError::Robot {
            map: task.task.map.clone(),
            test: task.task.test.clone(),
            source,
        })?;
        planner.reset();
        let start = robot.state().position();
        let seed = config.noise.seed;
        let tag = &task.task.test;
        let localization = (config.frames == Frames::Odom).then(|| {
            Localization::new(
                task.task.start,
                config.odom_drift,
                config.loc_noise,
                sub_seed(seed, 1, tag),
            )
        });
        let crowd = Crowd::new(
            &map,
            config.people,
            sub_seed(seed, 2, tag),
            &[start, position(&task.task.goal)],
        );
        let sensors = config.sensors.then(|| {
            let costmap = LocalCostmap::new(config.costmap);
            Sensors {
                laser: Laser::new(config.laser),
                scan: Scan::default(),
                scans: 0,
                points: Vec::new(),
                scan_field: costmap.lethal_field().clone(),
                costmap,
                costmaps: 0,
                path: task.path.clone(),
                path_fix: None,
            }
        });
        Ok(Episode {
            map,
            task: task.task.clone(),
            path: task.path.clone(),
            timeout: config.timeout.unwrap_or(task.timeout),
            planner,
            robot,
            period: 1.0 / config.control_rate,
            noise: (!config.noise.is_off()).then(|| StdRng::seed_from_u64(config.noise.seed)),
            config,
            index: 0,
            controls: 0,
            held: Command::STOP,
            summary: EpisodeSummary {
                outcome: None,
                time: 0.0,
                distance: 0.0,
                min_clearance: f64::INFINITY,
                planner_calls: 0,
                compute_time: 0.0,
            },
            last_position: start,
            localization,
            crowd,
            tracked: Vec::new(),
            trackings: 0,
            sensors,
        })
    }

    /// An episode of a planner of `kind` with its default settings.
    pub fn with_planner(
        map: Arc<SimMap>,
        task: &PreparedTask,
        kind: PlannerKind,
        limits: RobotLimits,
        config: EpisodeConfig,
    ) -> Result<Episode, EpisodeError> {
        config.validate()?;
        let planner = kind.build(&limits, 1.0 / config.control_rate)?;
        Episode::new(map, task, planner, limits, config)
    }

    /// Runs one tick without measuring the planner's compute time; `None` once the episode
    /// has ended (the tick that ends it carries the outcome).
    pub fn step(&mut self) -> Option<Tick> {
        self.tick(None)
    }

    /// Runs one tick, measuring the planner's compute time as the difference of two calls
    /// of `clock` around it (any monotonic clock: `Instant::elapsed` of a fixed instant).
    pub fn step_timed(&mut self, clock: &mut dyn FnMut() -> Duration) -> Option<Tick> {
        self.tick(Some(clock))
    }

    /// Runs to the end; the summary.
    pub fn run(&mut self) -> EpisodeSummary {
        while self.step().is_some() {}
        self.summary
    }

    fn tick(&mut self, clock: Option<&mut dyn FnMut() -> Duration>) -> Option<Tick> {
        if self.summary.outcome.is_some() {
            return None;
        }
        let index = self.index;
        let time = index as f64 * self.config.physics_dt;
        let truth = self.robot.state();
        let here = truth.position();
        let clearance = self
            .robot
            .clearance(self.map.field())
            .min(self.crowd.clearance(here));
        self.summary.distance += (here - self.last_position).norm();
        self.last_position = here;
        self.summary.time = time;
        self.summary.min_clearance = self.summary.min_clearance.min(clearance);
        let (map_to_odom, fixes) = match self.localization.as_mut() {
            Some(l) => {
                let due = l.due(time);
                let mut fixes = [None; 2];
                for (slot, f) in fixes.iter_mut().zip(due) {
                    *slot = Some(f);
                }
                (l.map_to_odom(time), fixes)
            }
            None => (Pose2::identity(), [None; 2]),
        };
        let in_odom = RobotState {
            pose: map_to_odom.inverse() * truth.pose,
            ..truth
        };
        let odometry = self.odometry(in_odom);
        let goal = position(&self.task.goal);
        let outcome = if clearance < self.robot.limits().radius {
            Some(EpisodeEnd::Collided)
        } else if (goal - here).norm() <= self.config.goal_tolerance {
            Some(EpisodeEnd::Reached)
        } else if time >= self.timeout - 1e-9 {
            Some(EpisodeEnd::Timeout)
        } else {
            None
        };
        let mut tick = Tick {
            index,
            time,
            odometry,
            truth,
            clearance,
            map_to_odom,
            fixes,
            scan: false,
            costmap: false,
            people: false,
            control: None,
            outcome,
        };
        if outcome.is_some() {
            self.summary.outcome = outcome;
            return Some(tick);
        }
        let latest_fix = self
            .localization
            .as_ref()
            .and_then(|l| l.latest())
            .map(|f| f.map_to_odom);
        if let Some(s) = self.sensors.as_mut() {
            let laser = *s.laser.config();
            if time >= s.scans as f64 / laser.rate - 1e-9 {
                s.scans += 1;
                let discs: Vec<(Point2<f64>, f64)> = self.crowd.discs().collect();
                s.scan = Scan {
                    time,
                    ranges: s.laser.cast(&self.map, &discs, &(truth.pose * laser.mount)),
                };
                s.points = s
                    .laser
                    .points(&s.scan.ranges, &(odometry.pose * laser.mount));
                if self.planner.senses() == Senses::Scan {
                    s.scan_field =
                        scan_field(s.costmap.config(), position(&odometry.pose), &s.points);
                }
                tick.scan = true;
            }
            if time >= s.costmaps as f64 / s.costmap.config().rate - 1e-9 {
                s.costmaps += 1;
                let fix = latest_fix.unwrap_or_else(Pose2::identity);
                s.costmap
                    .update(&self.map, &fix, position(&odometry.pose), &s.points);
                tick.costmap = true;
            }
            if let Some(fix) = latest_fix {
                if s.path_fix != Some(fix) {
                    let inverse = fix.inverse();
                    let points = self.path.points().iter().map(|p| inverse * p).collect();
                    if let Ok(path) = GlobalPath::new(points) {
                        s.path = path;
                        s.path_fix = Some(fix);
                    }
                }
            }
        }
        if !self.crowd.people().is_empty() && time >= self.trackings as f64 / TRACKER_RATE - 1e-9 {
            self.trackings += 1;
            self.tracked = self.crowd.tracked();
            tick.people = true;
        }
        if time >= self.controls as f64 * self.period - 1e-9 {
            self.controls += 1;
            // With sensors the planner works in `odom`; without, in the map frame, the
            // odometry brought there through the latest fix.
            let (seen_pose, path, field) = match self.sensors.as_ref() {
                Some(s) => (
                    odometry.pose,
                    &s.path,
                    match self.planner.senses() {
                        Senses::Costmap => s.costmap.lethal_field(),
                        Senses::Scan => &s.scan_field,
                    },
                ),
                None => (
                    latest_fix.unwrap_or_else(Pose2::identity) * odometry.pose,
                    &self.path,
                    self.map.field(),
                ),
            };
            let seen = RobotState {
                pose: seen_pose,
                v: odometry.v,
                omega: odometry.omega,
            };
            let (command, compute_time) = match clock {
                Some(clock) => {
                    let t0 = clock();
                    let cmd = self.planner.plan(&seen, path, field);
                    let t1 = clock();
                    (cmd, Some(t1.saturating_sub(t0).as_secs_f64()))
                }
                None => (self.planner.plan(&seen, path, field), None),
            };
            self.summary.planner_calls += 1;
            self.summary.compute_time += compute_time.unwrap_or(0.0);
            self.held = match self.noise.as_mut() {
                Some(rng) => Command {
                    v: command.v + gaussian(rng, self.config.noise.command_v),
                    omega: command.omega + gaussian(rng, self.config.noise.command_omega),
                },
                None => command,
            };
            tick.control = Some(ControlTick {
                command,
                compute_time,
            });
        }
        self.robot.step(self.held, self.config.physics_dt);
        if !self.crowd.people().is_empty() {
            let robot = (self.robot.state().position(), self.robot.limits().radius);
            self.crowd
                .step(&self.map, self.config.physics_dt, Some(robot));
        }
        self.index += 1;
        Some(tick)
    }

    /// The odometry of the true state, with noise if on.
    fn odometry(&mut self, truth: RobotState) -> OdometryReading {
        let clean = OdometryReading {
            pose: truth.pose,
            v: truth.v,
            omega: truth.omega,
        };
        let (Some(rng), n) = (self.noise.as_mut(), self.config.noise) else {
            return clean;
        };
        let x = truth.pose.translation.x + gaussian(rng, n.odom_position);
        let y = truth.pose.translation.y + gaussian(rng, n.odom_position);
        let rotation = truth.pose.rotation * UnitComplex::new(gaussian(rng, n.odom_yaw));
        OdometryReading {
            pose: Pose2::from_parts(Point2::new(x, y).into(), rotation),
            v: truth.v + gaussian(rng, n.odom_velocity),
            omega: truth.omega + gaussian(rng, n.odom_velocity),
        }
    }

    /// The latest scan (ranges in the laser's frame), on a robot with sensors.
    pub fn scan(&self) -> Option<&Scan> {
        self.sensors.as_ref().map(|s| &s.scan)
    }

    /// The latest local costmap (in `odom`), on a robot with sensors.
    pub fn costmap(&self) -> Option<&LocalCostmap> {
        self.sensors.as_ref().map(|s| &s.costmap)
    }

    /// The people walking on the map (none without people).
    pub fn crowd(&self) -> &Crowd {
        &self.crowd
    }

    /// The people tracker's latest report (empty before the first, and in an episode
    /// without people), as the people stood at the tick that made it ([`Tick::people`]).
    pub fn tracked_people(&self) -> &[TrackedPerson] {
        &self.tracked
    }

    /// The odometry frame's drift and localization, with [`Frames::Odom`].
    pub fn localization(&self) -> Option<&Localization> {
        self.localization.as_ref()
    }

    /// How the episode ended, once it has.
    pub fn outcome(&self) -> Option<EpisodeEnd> {
        self.summary.outcome
    }

    /// The totals so far.
    pub fn summary(&self) -> EpisodeSummary {
        self.summary
    }

    /// The task.
    pub fn task(&self) -> &Task {
        &self.task
    }

    /// The global path followed.
    pub fn path(&self) -> &GlobalPath {
        &self.path
    }

    /// The timeout in force, s.
    pub fn timeout(&self) -> f64 {
        self.timeout
    }

    /// The map.
    pub fn map(&self) -> &Arc<SimMap> {
        &self.map
    }

    /// The robot's true state now (before the next tick).
    pub fn state(&self) -> RobotState {
        self.robot.state()
    }

    /// The settings.
    pub fn config(&self) -> &EpisodeConfig {
        &self.config
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::TaskPlanner;
    use fleet_core::distance::DistanceField;
    use fleet_core::geometry::pose;

    fn open_task(start: Pose2, goal: Pose2) -> (Arc<SimMap>, PreparedTask) {
        let map = crate::testutil::open_room(20.0);
        let task = Task {
            map: map.name().to_owned(),
            test: "t".into(),
            start,
            goal,
        };
        let prepared = TaskPlanner::new(&map, RobotLimits::default())
            .unwrap()
            .prepare(&task)
            .unwrap();
        (Arc::new(map), prepared)
    }

    /// A planner that answers the same command whatever the path and the obstacles.
    struct Fixed(Command);

    impl LocalPlanner for Fixed {
        fn name(&self) -> &'static str {
            "fixed"
        }

        fn reset(&mut self) {}

        fn plan(&mut self, _: &RobotState, _: &GlobalPath, _: &DistanceField) -> Command {
            self.0
        }
    }

    #[test]
    fn every_planner_drives_across_an_open_room() {
        let (map, task) = open_task(pose(-3.0, 0.0, 0.0), pose(3.0, 1.0, 0.0));
        for kind in PlannerKind::ALL {
            let mut ep = Episode::with_planner(
                map.clone(),
                &task,
                kind,
                RobotLimits::default(),
                EpisodeConfig::default(),
            )
            .unwrap();
            let s = ep.run();
            assert_eq!(s.outcome, Some(EpisodeEnd::Reached), "{kind}: {s:?}");
            // 6.08 m less the 0.3 m tolerance at 0.5 m/s is at least 11.6 s.
            assert!(s.time > 11.5 && s.time < 20.0, "{kind}: {s:?}");
            assert!(ep.step().is_none());
        }
    }

    #[test]
    fn ticks_are_50_hz_and_the_planner_10_hz() {
        let (map, task) = open_task(pose(-3.0, 0.0, 0.0), pose(3.0, 0.0, 0.0));
        let mut ep = Episode::with_planner(
            map,
            &task,
            PlannerKind::Rpp,
            RobotLimits::default(),
            EpisodeConfig::default(),
        )
        .unwrap();
        let mut fake_now = Duration::ZERO;
        let mut clock = || {
            fake_now += Duration::from_millis(1);
            fake_now
        };
        let ticks: Vec<Tick> = (0..11).filter_map(|_| ep.step_timed(&mut clock)).collect();
        assert_eq!(ticks.len(), 11);
        for (k, t) in ticks.iter().enumerate() {
            assert_eq!(t.index, k as u64);
            assert!((t.time - 0.02 * k as f64).abs() < 1e-12);
            assert_eq!(t.control.is_some(), k % 5 == 0, "tick {k}");
            if let Some(c) = t.control {
                assert_eq!(c.compute_time, Some(0.001));
            }
        }
        assert_eq!(ticks[0].odometry.pose, pose(-3.0, 0.0, 0.0));
        assert!(ticks[10].odometry.pose.translation.x > -3.0);
    }

    #[test]
    fn twenty_hz_control_averages_twenty_calls_a_second() {
        let (map, task) = open_task(pose(-3.0, 0.0, 0.0), pose(3.0, 0.0, 0.0));
        let config = EpisodeConfig {
            control_rate: 20.0,
            ..EpisodeConfig::default()
        };
        let mut ep =
            Episode::with_planner(map, &task, PlannerKind::Dwa, RobotLimits::default(), config)
                .unwrap();
        let calls = (0..50)
            .filter_map(|_| ep.step())
            .filter(|t| t.control.is_some())
            .count();
        assert_eq!(calls, 20);
    }

    #[test]
    fn driving_into_a_wall_is_a_collision() {
        let (map, task) = open_task(pose(8.0, 0.0, 0.0), pose(0.0, 0.0, 0.0));
        let mut ep = Episode::new(
            map,
            &task,
            Box::new(Fixed(Command { v: 0.5, omega: 0.0 })),
            RobotLimits::default(),
            EpisodeConfig::default(),
        )
        .unwrap();
        let s = ep.run();
        assert_eq!(s.outcome, Some(EpisodeEnd::Collided));
        // The wall's cells are centred at x = 9.975; contact at 9.725.
        assert!(
            ep.state().position().x > 9.7 && ep.state().position().x < 9.74,
            "{:?}",
            ep.state()
        );
    }

    #[test]
    fn standing_still_times_out() {
        let (map, task) = open_task(pose(-3.0, 0.0, 0.0), pose(3.0, 0.0, 0.0));
        let config = EpisodeConfig {
            timeout: Some(2.0),
            ..EpisodeConfig::default()
        };
        let mut ep = Episode::new(
            map,
            &task,
            Box::new(Fixed(Command::STOP)),
            RobotLimits::default(),
            config,
        )
        .unwrap();
        let s = ep.run();
        assert_eq!(s.outcome, Some(EpisodeEnd::Timeout));
        assert!((s.time - 2.0).abs() < 1e-9);
        assert_eq!(s.planner_calls, 20);
        assert_eq!(task.timeout, 60.0);
    }

    #[test]
    fn bad_settings_are_refused() {
        let (map, task) = open_task(pose(-3.0, 0.0, 0.0), pose(3.0, 0.0, 0.0));
        let with = |config: EpisodeConfig| {
            Episode::with_planner(
                map.clone(),
                &task,
                PlannerKind::Apf,
                RobotLimits::default(),
                config,
            )
            .unwrap_err()
            .to_string()
        };
        let d = EpisodeConfig::default();
        assert_eq!(
            with(EpisodeConfig {
                physics_dt: 0.0,
                ..d
            }),
            "episode physics_dt must be a finite number above 0, got 0"
        );
        assert!(with(EpisodeConfig {
            control_rate: 100.0,
            ..d
        })
        .contains("faster than the physics"));
        let noise = NoiseConfig {
            odom_yaw: -1.0,
            ..NoiseConfig::default()
        };
        assert!(with(EpisodeConfig { noise, ..d }).starts_with("noise odom_yaw"));
    }

    #[test]
    fn episodes_can_move_to_another_thread() {
        fn send<T: Send>() {}
        send::<Episode>();
        send::<Tick>();
    }

    #[test]
    fn gaussian_has_the_asked_spread() {
        let mut rng = StdRng::seed_from_u64(3);
        let xs: Vec<f64> = (0..20000).map(|_| gaussian(&mut rng, 0.5)).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(mean.abs() < 0.02, "{mean}");
        assert!((var.sqrt() - 0.5).abs() < 0.02, "{}", var.sqrt());
    }
}
