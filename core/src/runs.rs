//! Run segmentation and record pairing for one robot: the sans-IO heart of the live agent.
//!
//! The [`RunTracker`] is fed the robot's decoded messages in the order they arrived and
//! answers with what to publish. A goal starts a run; each velocity command while a run is
//! active is one record, paired with the latest odometry (measured velocity, and the pose
//! unless another source gives it), the latest distance (`d` at the pose) and the latest
//! compute time (`c`, used once). A run ends `reached` (within the goal tolerance of the
//! goal), `collided` (`d` below the robot radius), `timeout` (longer than the run timeout on
//! the robot's clock) or `aborted` (a run event, a new goal, a clock reset, or
//! [`RunTracker::shutdown`]).
//!
//! **Poses** ([`PoseSource`]): the odometry's pose as it is when its frame is the map frame,
//! else the odometry's child frame looked up in the map frame through the robot's TF at the
//! odometry's stamp (`auto`); or always one of the two (`odom`, `tf`); or a localization's
//! pose topic (`topic`). The map frame is the grid's `header.frame_id` unless set. A goal is
//! brought from its own frame into the map frame the same way. A pose older than the
//! maximum pose age at the command's time is not a record (`stale_pose`); one that TF cannot
//! give is not either (`no_transform`).
//!
//! **Distances** ([`DistanceSource`]): the static map's field at the map pose; or the latest
//! local costmap's field (its lethal cells) at the robot's pose in the costmap's frame; or
//! the nearest valid beam of the latest laser scan, from the robot's base.
//!
//! **Clocks**: time is the robot's clock throughout; the tracker reads no clock of its own.
//! The clock is the latest stamp of the live streams (odometry, stamped commands, goals,
//! scans, costmaps; TF only when it goes back, since localizations post-date their
//! transforms). A stamp more than [`CLOCK_RESET`] seconds before the latest one is a new clock
//! (a simulator starting an episode, a bag played again), whichever of the new episode's
//! messages comes first: the run in progress ends `aborted` if it has records, and the pose,
//! TF history, compute time, costmap and scan from before are forgotten. Smaller steps back
//! are jitter: that odometry is refused.
//!
//! The record's time is the TwistStamped stamp when there is one, else the odometry stamp.

use std::collections::BTreeMap;
use std::sync::Arc;

use fleet_proto::report::{
    ContactCounting, GoalSource, Nav2Run, Outcome, Person, Pose2D, RunEvent, RunEventKind,
    RunReport, RunSources, RunsFrom, SampleBatch,
};
pub use fleet_proto::report::{DistanceSource, PoseSource};
use serde::{Deserialize, Serialize};

use crate::distance::DistanceField;
use crate::geometry::{self, Point2, Pose2};
use crate::metrics::{MetricsEngine, Record, Rejection, SettingsError};
use crate::nav2::{FollowedGoal, GoalChange, GoalEnd, GoalFollower};
use crate::tf::{self, TfBuffer, TfConfig, TfInsertError};
use crate::topics::{Input, PersonSeen, StampedTransform, Topic};

/// How far back a robot's clock must go to be a new clock rather than jitter, seconds.
pub const CLOCK_RESET: f64 = 1.0;

/// The map frame when neither the settings nor a received grid name one.
pub const DEFAULT_MAP_FRAME: &str = "map";

/// The robot's frame when the odometry leaves `child_frame_id` empty.
pub const DEFAULT_BASE_FRAME: &str = "base_link";

/// The settings of a robot's tracker.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerConfig {
    pub robot: String,
    pub planner: String,
    /// The map's name for reports, if known.
    pub map: Option<String>,
    /// Safety distance, metres.
    pub d_safe: f64,
    /// A run is `reached` within this distance of the goal, metres.
    pub goal_tolerance: f64,
    /// A run is `collided` when `d` falls below this, metres.
    pub robot_radius: f64,
    /// A run is `timeout` after this long on the robot's clock, seconds.
    pub run_timeout: f64,
    /// Live records per batch at most; more are sent in the next.
    pub max_batch: usize,
    /// Where poses come from.
    pub pose_source: PoseSource,
    /// Where distances come from.
    pub distance_source: DistanceSource,
    /// The map frame; `None` takes the grid's `header.frame_id` (or `map` before any grid).
    pub map_frame: Option<String>,
    /// The robot's frame; `None` takes the odometry's `child_frame_id`.
    pub base_frame: Option<String>,
    /// A pose older than this at the command's time is not used, seconds.
    pub max_pose_age: f64,
    /// The TF buffer's limits.
    pub tf: TfConfig,
    /// Costmap cells of at least this cost are obstacles (nav2's lethal cost, 100).
    pub lethal_cost: i8,
    /// Labels of every run of this robot (`--label KEY=VALUE`), checked by the caller with
    /// [`fleet_proto::task::check_labels`]; a run event's labels add to them.
    pub labels: BTreeMap<String, String>,
    /// The speed the BARN-style score's optimal time is taken at, m/s.
    pub reference_speed: f64,
    /// What begins and ends runs.
    pub runs_from: RunsFromSetting,
    /// Whether the robot has a contact sensor (the contact topic): then `collisions` counts
    /// its contacts.
    pub contact_sensor: bool,
    /// The people's radius of the social metrics, metres (`--person-radius`).
    pub person_radius: f64,
}

/// What begins and ends runs (`fleet-agent run --runs-from`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum RunsFromSetting {
    /// nav2's actions once their status is seen; until then, the goal topic.
    #[default]
    Auto,
    /// nav2's actions only: a goal on the goal topic gives a run's goal pose, never a run.
    Action,
    /// The goal topic only; the actions are not followed.
    GoalTopic,
}

impl RunsFromSetting {
    pub const NAMES: [&'static str; 3] = ["auto", "action", "goal-topic"];

    pub fn name(self) -> &'static str {
        match self {
            RunsFromSetting::Auto => "auto",
            RunsFromSetting::Action => "action",
            RunsFromSetting::GoalTopic => "goal-topic",
        }
    }
}

impl std::str::FromStr for RunsFromSetting {
    type Err = String;

    fn from_str(s: &str) -> Result<RunsFromSetting, String> {
        [
            RunsFromSetting::Auto,
            RunsFromSetting::Action,
            RunsFromSetting::GoalTopic,
        ]
        .into_iter()
        .find(|r| r.name() == s)
        .ok_or_else(|| format!("unknown run source {s:?}: expected auto, action or goal-topic"))
    }
}

/// A goal on the goal topic and an action goal this close on the robot's clock (seconds) are
/// one goal: bt_navigator turns a `goal_pose` into a `navigate_to_pose` goal.
pub const GOAL_MATCH: f64 = 2.0;

/// The default speed of the BARN-style score's optimal time, m/s: nav2 Regulated Pure
/// Pursuit's `desired_linear_vel` (and the simulator's robots' top speed).
pub const DEFAULT_REFERENCE_SPEED: f64 = 0.5;

/// What a start run event said, for the run it belongs to.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RunTask {
    pub task: Option<String>,
    pub seed: Option<u64>,
    pub labels: BTreeMap<String, String>,
}

impl TrackerConfig {
    /// Defaults for the robot and planner named: d_safe 0.5 m, goal tolerance 0.3 m, robot
    /// radius 0.25 m (a Pioneer 3-DX, which the MRPB maps are sized for), timeout 300 s, poses
    /// `auto`, distances from the map, poses at most 0.5 s old.
    pub fn new(robot: impl Into<String>, planner: impl Into<String>) -> TrackerConfig {
        TrackerConfig {
            robot: robot.into(),
            planner: planner.into(),
            map: None,
            d_safe: 0.5,
            goal_tolerance: 0.3,
            robot_radius: 0.25,
            run_timeout: 300.0,
            max_batch: 256,
            pose_source: PoseSource::Auto,
            distance_source: DistanceSource::Map,
            map_frame: None,
            base_frame: None,
            max_pose_age: 0.5,
            tf: TfConfig::default(),
            lethal_cost: 100,
            labels: BTreeMap::new(),
            reference_speed: DEFAULT_REFERENCE_SPEED,
            runs_from: RunsFromSetting::Auto,
            contact_sensor: false,
            person_radius: crate::social::DEFAULT_PERSON_RADIUS,
        }
    }

    /// The topics these settings read: the odometry, commands, map, goal, compute time, run
    /// events and TF always; the pose topic, the costmap or the scan when a source needs it.
    pub fn topics(&self) -> Vec<Topic> {
        Topic::ALL
            .into_iter()
            .filter(|t| match t {
                Topic::PoseEstimate => self.pose_source == PoseSource::Topic,
                Topic::Costmap => self.distance_source == DistanceSource::LocalCostmap,
                Topic::Scan => self.distance_source == DistanceSource::Scan,
                Topic::NavigateToPoseStatus
                | Topic::NavigateToPoseFeedback
                | Topic::NavigateThroughPosesStatus
                | Topic::NavigateThroughPosesFeedback
                | Topic::Plan => self.runs_from != RunsFromSetting::GoalTopic,
                Topic::Contact => self.contact_sensor,
                _ => true,
            })
            .collect()
    }
}

/// Why a tracker's settings were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackerError {
    #[error(transparent)]
    Settings(#[from] SettingsError),
    #[error("{name} must be a finite number above 0, got {value}")]
    Positive { name: &'static str, value: f64 },
    #[error("bad robot labels: {0}")]
    Labels(#[from] fleet_proto::task::LabelError),
}

/// The latest odometry.
#[derive(Debug, Clone, PartialEq)]
struct Odom {
    stamp: f64,
    frame: String,
    child_frame: String,
    pose: Pose2,
    v: f64,
    omega: f64,
}

/// The latest pose estimate of a localization.
#[derive(Debug, Clone, PartialEq)]
struct Estimate {
    stamp: f64,
    frame: String,
    pose: Pose2,
}

/// A distance field and the frame its grid lies in.
#[derive(Debug, Clone)]
struct Field {
    /// `None` for a map given without a frame (a `map_server` file): the map frame.
    frame: Option<String>,
    field: Arc<DistanceField>,
}

/// The state of a run in progress. It serialises: the agent checkpoints it to disk so that a
/// run interrupted by a crash is still reported (as `aborted`, with its metrics so far).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActiveRun {
    pub run_id: String,
    pub goal: Pose2D,
    pub start: Option<Pose2D>,
    pub started_at: f64,
    pub last_time: f64,
    pub engine: MetricsEngine,
    pub rejected_messages: BTreeMap<String, u64>,
    pub samples_dropped: u64,
    pub seq: u64,
    pub robot: String,
    pub planner: String,
    pub map: Option<String>,
    /// Where the run's records came from, once its first record is in.
    #[serde(default)]
    pub sources: Option<RunSources>,
    /// The run's task, seed and labels (the agent's and the run event's).
    #[serde(default)]
    pub task: RunTask,
    /// The reference path's length, once computed (at the end of the run).
    #[serde(default)]
    pub reference_length: Option<f64>,
    /// The BARN-style score's speed, m/s (`None` in checkpoints of earlier agents: the
    /// default).
    #[serde(default)]
    pub reference_speed: Option<f64>,
    /// What began the run (`None` in checkpoints of earlier agents: the goal topic).
    #[serde(default)]
    pub runs_from: Option<RunsFrom>,
    /// Where `goal` came from (`None` in checkpoints of earlier agents: the goal topic).
    #[serde(default)]
    pub goal_source: Option<GoalSource>,
    /// nav2's side, for a run its action drives.
    #[serde(default)]
    pub nav2: Option<ActionRun>,
    /// The robot's pose at the last record.
    #[serde(default)]
    pub last_pose: Option<Pose2D>,
    /// The caller's wall clock (UTC, Unix seconds) when the run began and at its last
    /// message.
    #[serde(default)]
    pub started_wall: Option<f64>,
    #[serde(default)]
    pub last_wall: Option<f64>,
}

/// What nav2's action said of a run it drives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionRun {
    pub goal: FollowedGoal,
    /// The terminal status, once known.
    pub end: Option<GoalEnd>,
    /// The last feedback's values.
    pub recoveries: Option<u64>,
    pub distance_remaining: Option<f64>,
    pub navigation_time: Option<f64>,
}

impl ActiveRun {
    /// A run `run_id` of `robot` driving with `planner`, begun at `started_at` on the robot's
    /// clock, its metrics in `engine`; nothing else known yet (goal at the origin, no
    /// record, no task).
    pub fn new(
        run_id: impl Into<String>,
        robot: impl Into<String>,
        planner: impl Into<String>,
        engine: MetricsEngine,
        started_at: f64,
    ) -> ActiveRun {
        ActiveRun {
            run_id: run_id.into(),
            goal: Pose2D::default(),
            start: None,
            started_at,
            last_time: started_at,
            engine,
            rejected_messages: BTreeMap::new(),
            samples_dropped: 0,
            seq: 0,
            robot: robot.into(),
            planner: planner.into(),
            map: None,
            sources: None,
            task: RunTask::default(),
            reference_length: None,
            reference_speed: None,
            runs_from: None,
            goal_source: None,
            nav2: None,
            last_pose: None,
            started_wall: None,
            last_wall: None,
        }
    }

    /// The report of this run, ended now with `outcome`.
    pub fn into_report(self, outcome: Outcome, reason: impl Into<String>) -> RunReport {
        let rejections = self.engine.rejected();
        let metrics = self.engine.metrics();
        let extra = self.engine.extra_metrics();
        let reference_speed = self.reference_speed.unwrap_or(DEFAULT_REFERENCE_SPEED);
        let reference_length = self.reference_length;
        let mut extra = extra;
        extra.recoveries = self.nav2.as_ref().and_then(|n| n.recoveries);
        let (goal, goal_source) = (self.goal, self.goal_source);
        let contacts = self.engine.robot_radius().map(|_| ContactCounting {
            source: if self.engine.uses_contact_sensor() {
                "contact_topic".into()
            } else {
                "distance".into()
            },
            tolerance: self.engine.contact_tolerance(),
        });
        let nav2 = self.nav2.map(|n| Nav2Run {
            action: n.goal.action.name().to_owned(),
            goal_id: n.goal.id.to_string(),
            status: n.end.map(|e| e.name().to_owned()),
            recoveries: n.recoveries,
            distance_remaining: n.distance_remaining,
            navigation_time: n.navigation_time,
        });
        let report = RunReport {
            robot: self.robot,
            planner: self.planner,
            run_id: self.run_id,
            map: self.map,
            start: self.start,
            goal,
            outcome,
            reason: reason.into(),
            started_at: self.started_at,
            ended_at: self.last_time,
            records: self.engine.records(),
            rejected_records: rejections.total(),
            rejections,
            rejected_messages: self.rejected_messages,
            samples_dropped: self.samples_dropped,
            d_safe: self.engine.d_safe(),
            metrics,
            agent: concat!("fleet-agent ", env!("CARGO_PKG_VERSION")).to_owned(),
            sources: self.sources,
            task: self.task.task,
            seed: self.task.seed,
            labels: self.task.labels,
            extra_metrics: extra,
            reference_length: self.reference_length,
            robot_radius: self.engine.robot_radius(),
            reference_speed: Some(reference_speed),
            person_radius: Some(self.engine.person_radius()),
            reference_unavailable: None,
            runs_from: self.runs_from,
            goal_source,
            nav2,
            contacts,
            started_wall: self.started_wall,
            ended_wall: self.last_wall,
            records_not_spooled: 0,
        };
        with_reference(report, reference_length)
    }
}

/// What a run's reference path needs, for a caller that computes it off the record path
/// (see [`RunTracker::defer_references`]): the static map's field, the run's start and goal
/// in the map frame, the robot's radius and the goal tolerance.
#[derive(Debug, Clone)]
pub struct ReferenceJob {
    pub field: Arc<DistanceField>,
    pub start: Point2<f64>,
    pub goal: Point2<f64>,
    pub radius: f64,
    pub goal_tolerance: f64,
}

impl PartialEq for ReferenceJob {
    fn eq(&self, other: &ReferenceJob) -> bool {
        Arc::ptr_eq(&self.field, &other.field)
            && (self.start, self.goal, self.radius, self.goal_tolerance)
                == (other.start, other.goal, other.radius, other.goal_tolerance)
    }
}

impl ReferenceJob {
    /// The reference length: the shortest grid path's, less the goal tolerance (the run ends
    /// on that disk); `None` when no free path joins start and goal.
    pub fn compute(&self) -> Option<f64> {
        self.compute_until(|| false).unwrap_or(None)
    }

    /// [`compute`](Self::compute), giving up when `stop` says so (asked every
    /// [`crate::reference::STOP_CHECK_CELLS`] settled cells).
    pub fn compute_until(
        &self,
        stop: impl FnMut() -> bool,
    ) -> Result<Option<f64>, crate::reference::Stopped> {
        let length = crate::reference::shortest_path_length_until(
            &self.field,
            self.start,
            self.goal,
            self.radius,
            stop,
        )?;
        Ok(length.map(|l| (l - self.goal_tolerance).max(0.0)))
    }
}

/// A run that ended and whose report waits for its reference path (a tracker that defers
/// them, [`RunTracker::defer_references`]).
#[derive(Debug, Clone, PartialEq)]
pub struct AwaitingReference {
    /// The report, complete but for `reference_length`, `path_efficiency` and `barn_score`.
    pub report: RunReport,
    pub job: ReferenceJob,
}

impl AwaitingReference {
    /// The report with its reference length (`None`: no free path) and the metrics that
    /// need it, exactly as if the tracker had computed it when the run ended.
    pub fn complete(self, length: Option<f64>) -> RunReport {
        with_reference(self.report, length)
    }

    /// The report without a reference, saying why it has none.
    pub fn unavailable(self, why: impl Into<String>) -> RunReport {
        let mut report = self.report;
        report.reference_unavailable = Some(why.into());
        report
    }
}

/// `report` with `length` as its reference length and the extra metrics that need it.
fn with_reference(mut report: RunReport, length: Option<f64>) -> RunReport {
    report.reference_length = length;
    crate::metrics::complete_extra(
        &mut report.extra_metrics,
        length,
        report.reference_speed.unwrap_or(DEFAULT_REFERENCE_SPEED),
        report.outcome == Outcome::Reached,
        report.metrics.travel_time,
    );
    report
}

/// What the tracker asks its caller to do.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// A run started.
    RunStarted { run_id: String, goal: Pose2D },
    /// Live records to publish.
    Samples(SampleBatch),
    /// A run ended: store the report, then publish it. Its last live records come just
    /// before, as [`Output::Samples`].
    RunEnded(Box<RunReport>),
    /// A run ended and its report waits for its reference path, which the caller computes
    /// off the record path (only from a tracker that defers them); its last live records
    /// come just before, as [`Output::Samples`].
    RunAwaitsReference(Box<AwaitingReference>),
    /// The robot's clock went back from `from` to `to` (seconds): a new clock.
    ClockReset { from: f64, to: f64 },
}

/// Counters of what the tracker saw, for the agent's status.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counters {
    /// Messages that arrived, by [`Topic::index`]: see [`Counters::messages`].
    arrived: [u64; Topic::ALL.len()],
    pub rejected_messages: BTreeMap<String, u64>,
    /// Clock resets seen.
    pub clock_resets: u64,
}

impl Counters {
    /// Messages that arrived, by topic name (topics without any left out).
    pub fn messages(&self) -> BTreeMap<String, u64> {
        Topic::ALL
            .iter()
            .zip(self.arrived)
            .filter(|&(_, n)| n > 0)
            .map(|(t, n)| (t.name().to_owned(), n))
            .collect()
    }
}

/// Pairs one robot's messages into records and cuts them into runs.
pub struct RunTracker {
    config: TrackerConfig,
    odom: Option<Odom>,
    estimate: Option<Estimate>,
    compute_time: Option<f64>,
    map: Option<Field>,
    costmap: Option<Field>,
    /// The latest scan's distance (`None` inside: no valid beam), its stamp and frame.
    scan: Option<(f64, String, Option<f64>)>,
    /// The latest people message, in the map frame, with its stamp.
    people: Option<(f64, Vec<Person>)>,
    tf: TfBuffer,
    /// The latest stamp of the robot's clock seen since the last reset.
    clock: Option<f64>,
    run: Option<ActiveRun>,
    pending: Vec<Record>,
    counters: Counters,
    /// The task of a start run event that came before its goal, for the next run.
    next_task: Option<RunTask>,
    /// Whether a run's end leaves its reference path to the caller.
    defer_references: bool,
    /// nav2's action goals, followed one at a time.
    follower: GoalFollower,
    /// Whether an action's status was seen (in `auto`, from then on runs come from it).
    action_seen: bool,
    /// The latest goal on the goal topic, in the map frame, with the clock when it came, for
    /// the action goal it becomes.
    pending_goal: Option<(f64, Pose2D)>,
    /// The caller's wall clock at the message being handled (UTC, Unix seconds).
    wall: Option<f64>,
    /// Whether the controller's own commands (`cmd_vel_nav`) were seen: then they are the
    /// records.
    controller_commands: bool,
    /// The received map's identity ([`crate::map::OccupancyGrid::identity`]), the runs' map
    /// when the settings name none.
    map_identity: Option<String>,
}

/// An estimate of a record's size in JSON at most, bytes: its own fields in at most 200, each
/// person in at most 120 (four numbers of at most 24 characters, and their keys).
pub fn record_bytes(r: &Record) -> usize {
    200 + 120 * r.people.len()
}

/// Which kind of input [`RunTracker::handle`] is given, where its fields alone do not say.
enum InputKind {
    ControllerCommand,
    Other,
}

/// A pose of the robot for a record: where in the map, since when, from what.
struct Located<'a> {
    stamp: f64,
    map_pose: Pose2,
    source: PoseSource,
    base_frame: &'a str,
}

impl RunTracker {
    /// A tracker with `config`, checked.
    pub fn new(config: TrackerConfig) -> Result<RunTracker, TrackerError> {
        MetricsEngine::with_robot_radius(config.d_safe, config.robot_radius)?
            .set_person_radius(config.person_radius)?;
        fleet_proto::task::check_labels(&config.labels)?;
        for (name, value) in [
            ("reference speed", config.reference_speed),
            ("goal tolerance", config.goal_tolerance),
            ("robot radius", config.robot_radius),
            ("run timeout", config.run_timeout),
            ("maximum pose age", config.max_pose_age),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(TrackerError::Positive { name, value });
            }
        }
        Ok(RunTracker {
            tf: TfBuffer::new(config.tf),
            config,
            odom: None,
            estimate: None,
            compute_time: None,
            map: None,
            costmap: None,
            scan: None,
            people: None,
            clock: None,
            run: None,
            pending: Vec::new(),
            counters: Counters::default(),
            next_task: None,
            defer_references: false,
            follower: GoalFollower::new(),
            action_seen: false,
            pending_goal: None,
            wall: None,
            controller_commands: false,
            map_identity: None,
        })
    }

    /// From now on a run that needs a reference path ends with
    /// [`Output::RunAwaitsReference`] and the caller computes it (a search over the whole
    /// map, seconds on a large one), instead of the tracker computing it where the run ends.
    pub fn defer_references(&mut self) {
        self.defer_references = true;
    }

    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// The caller's wall-clock time (UTC, Unix seconds) at the message about to be handled:
    /// reports carry it for their runs' start and end. The tracker reads no clock.
    pub fn set_wall_time(&mut self, unix_seconds: f64) {
        if unix_seconds.is_finite() {
            self.wall = Some(unix_seconds);
            if let Some(run) = &mut self.run {
                run.last_wall = Some(unix_seconds);
            }
        }
    }

    /// Whether runs come from nav2's action now (rather than from the goal topic).
    pub fn runs_from_action(&self) -> bool {
        match self.config.runs_from {
            RunsFromSetting::Action => true,
            RunsFromSetting::GoalTopic => false,
            RunsFromSetting::Auto => self.action_seen,
        }
    }

    /// Status entries of nav2's actions not read (arrays beyond their bound).
    pub fn ignored_statuses(&self) -> u64 {
        self.follower.ignored()
    }

    /// The run in progress, if any.
    pub fn active(&self) -> Option<&ActiveRun> {
        self.run.as_ref()
    }

    /// What the tracker has seen so far.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The robot's TF as received so far.
    pub fn tf(&self) -> &TfBuffer {
        &self.tf
    }

    /// Installs the distance field of a static map given without a frame (a `map_server`
    /// file): it lies in the map frame. Records from now on use it.
    pub fn set_field(&mut self, field: Arc<DistanceField>) {
        self.map = Some(Field { frame: None, field });
    }

    /// Installs the distance field of the latest grid received on the map topic, in `frame`
    /// (which becomes the map frame unless the settings name one).
    pub fn set_map_field(&mut self, frame: &str, field: Arc<DistanceField>) {
        let frame = tf::frame_name(frame);
        self.map = Some(Field {
            frame: (!frame.is_empty()).then(|| frame.to_owned()),
            field,
        });
    }

    /// Installs the distance field of the local costmap stamped `stamp` in `frame` (its lethal
    /// cells as obstacles). A costmap from before the latest clock reset is dropped.
    pub fn set_costmap_field(&mut self, frame: &str, stamp: f64, field: Arc<DistanceField>) {
        if self.clock.is_some_and(|c| stamp > c + CLOCK_RESET) {
            return;
        }
        let frame = tf::frame_name(frame);
        self.costmap = Some(Field {
            frame: (!frame.is_empty()).then(|| frame.to_owned()),
            field,
        });
    }

    /// The identity of the map received (its content's, see
    /// [`crate::map::OccupancyGrid::identity`]): the map of the runs that begin from now on,
    /// unless the settings name one.
    pub fn set_map_identity(&mut self, identity: String) {
        self.map_identity = Some(identity);
    }

    /// Whether the distance source has what it needs (a field, or a scan).
    pub fn has_field(&self) -> bool {
        match self.config.distance_source {
            DistanceSource::Map => self.map.is_some(),
            DistanceSource::LocalCostmap => self.costmap.is_some(),
            DistanceSource::Scan => self.scan.is_some(),
        }
    }

    /// The map frame: as set, else the latest grid's, else `map`.
    pub fn map_frame(&self) -> &str {
        self.config
            .map_frame
            .as_deref()
            .map(tf::frame_name)
            .or_else(|| self.map.as_ref().and_then(|m| m.frame.as_deref()))
            .unwrap_or(DEFAULT_MAP_FRAME)
    }

    /// What the records would come from now: the sources and the frames resolved so far.
    pub fn sources(&self) -> RunSources {
        let base_frame = self.base_frame().to_owned();
        let pose = match (self.config.pose_source, &self.odom) {
            (PoseSource::Auto, Some(o)) if tf::frame_name(&o.frame) == self.map_frame() => {
                PoseSource::Odom
            }
            (PoseSource::Auto, _) => PoseSource::Tf,
            (source, _) => source,
        };
        RunSources {
            pose,
            distance: self.config.distance_source,
            map_frame: self.map_frame().to_owned(),
            base_frame,
            distance_frame: self.distance_frame(),
            commands: Some(
                if self.controller_commands {
                    Topic::ControllerCmdVel
                } else {
                    Topic::CmdVel
                }
                .name()
                .to_owned(),
            ),
        }
    }

    fn base_frame(&self) -> &str {
        if let Some(base) = &self.config.base_frame {
            return tf::frame_name(base);
        }
        match &self.odom {
            Some(o) if !o.child_frame.is_empty() => tf::frame_name(&o.child_frame),
            _ => DEFAULT_BASE_FRAME,
        }
    }

    fn distance_frame(&self) -> String {
        match self.config.distance_source {
            DistanceSource::Map => self.map_frame().to_owned(),
            DistanceSource::LocalCostmap => self
                .costmap
                .as_ref()
                .and_then(|c| c.frame.clone())
                .unwrap_or_default(),
            DistanceSource::Scan => self
                .scan
                .as_ref()
                .map(|s| tf::frame_name(&s.1).to_owned())
                .unwrap_or_default(),
        }
    }

    /// Counts a message of `topic` that arrived.
    pub fn count_message(&mut self, topic: Topic) {
        self.counters.arrived[topic.index()] += 1;
    }

    /// Counts a message of `topic` that was refused (malformed, bad encoding, absurd grid...),
    /// in the status and in the active run's report.
    pub fn reject_message(&mut self, topic: Topic) {
        let name = topic.name().to_owned();
        *self
            .counters
            .rejected_messages
            .entry(name.clone())
            .or_default() += 1;
        if let Some(run) = &mut self.run {
            *run.rejected_messages.entry(name).or_default() += 1;
        }
    }

    /// Takes a stamp of the robot's clock from a live stream (odometry, commands, goals,
    /// scans, costmaps: not TF, whose stamps localizations post-date, nor latched topics). A
    /// stamp far behind the latest is a new clock.
    fn clock(&mut self, stamp: f64, out: &mut Vec<Output>) {
        match self.clock {
            Some(latest) if stamp < latest - CLOCK_RESET => self.reset(latest, stamp, out),
            Some(latest) if stamp <= latest => return,
            _ => {}
        }
        self.clock = Some(stamp);
    }

    /// The robot's clock went back from `from` to `to`: forget what belongs to the old one.
    fn reset(&mut self, from: f64, to: f64, out: &mut Vec<Output>) {
        self.counters.clock_resets += 1;
        out.push(Output::ClockReset { from, to });
        match &mut self.run {
            Some(run) if run.engine.records() > 0 => {
                let reason = format!(
                    "the robot's clock went back from {from:.3} s to {to:.3} s (a simulator reset or a replayed bag)"
                );
                self.end(Outcome::Aborted, reason, out);
            }
            // A run that has no record yet goes on, on the new clock.
            Some(run) => {
                run.started_at = to;
                run.last_time = to;
            }
            None => {}
        }
        self.odom = None;
        self.estimate = None;
        self.compute_time = None;
        self.costmap = None;
        self.scan = None;
        self.people = None;
        self.tf.clear_dynamic();
        self.clock = Some(to);
    }

    /// Feeds one decoded message. A [`Input::Map`] or [`Input::Costmap`] is the caller's too:
    /// it builds the field off the record path and calls [`set_map_field`](Self::set_map_field)
    /// or [`set_costmap_field`](Self::set_costmap_field); here it only moves the clock.
    /// `run_id` names the run that a goal would start. Returns what to publish, in order.
    pub fn handle(&mut self, input: Input, run_id: impl FnOnce() -> String) -> Vec<Output> {
        let mut out = Vec::new();
        let input_kind = if matches!(input, Input::ControllerCommand { .. }) {
            InputKind::ControllerCommand
        } else {
            InputKind::Other
        };
        match input {
            Input::Odometry {
                stamp,
                frame,
                child_frame,
                pose,
                v,
                omega,
            } => {
                if !(stamp.is_finite()
                    && geometry::is_finite(&pose)
                    && v.is_finite()
                    && omega.is_finite())
                {
                    self.reject_message(Topic::Odometry);
                    return out;
                }
                self.clock(stamp, &mut out);
                if self.odom.as_ref().is_some_and(|o| stamp < o.stamp) {
                    // Odometry going back in time (by less than a reset) is not a pose to trust.
                    self.reject_message(Topic::Odometry);
                    return out;
                }
                self.odom = Some(Odom {
                    stamp,
                    frame,
                    child_frame,
                    pose,
                    v,
                    omega,
                });
                if let Some(run) = &mut self.run {
                    run.last_time = run.last_time.max(stamp);
                }
                // The goal and the obstacles are checked at each pose, record or not.
                if let Ok(located) = self.locate() {
                    let p = Point2::from(located.map_pose.translation.vector);
                    let d = self.distance_at(&located).unwrap_or(None);
                    self.check_end(stamp, p, d, &mut out);
                }
            }
            Input::Command { stamp } | Input::ControllerCommand { stamp } => {
                let controller = matches!(input_kind, InputKind::ControllerCommand);
                let topic = if controller {
                    Topic::ControllerCmdVel
                } else {
                    Topic::CmdVel
                };
                if let Some(stamp) = stamp {
                    if !stamp.is_finite() {
                        self.reject_message(topic);
                        return out;
                    }
                    self.clock(stamp, &mut out);
                }
                if controller {
                    self.controller_commands = true;
                } else if self.controller_commands {
                    // The velocity smoother's output, once the controller's own is seen.
                    return out;
                }
                self.command(stamp, &mut out)
            }
            Input::ComputeTime(c) => {
                if c.is_finite() && c >= 0.0 {
                    self.compute_time = Some(c);
                } else {
                    self.reject_message(Topic::ComputeTime);
                }
            }
            Input::Goal { stamp, frame, pose } => {
                // A goal that JSON could not carry (a NaN orientation, an infinite position)
                // would make a report no aggregator takes.
                if !(stamp.is_finite() && geometry::is_finite(&pose)) {
                    self.reject_message(Topic::Goal);
                    return out;
                }
                // A goal stamped zero (as `ros2 topic pub` sends it) is not a clock reading.
                if stamp != 0.0 {
                    self.clock(stamp, &mut out);
                }
                let at = if stamp != 0.0 {
                    stamp
                } else {
                    self.odom.as_ref().map_or(0.0, |o| o.stamp)
                };
                let Some(goal) = self
                    .to_map_frame(&frame, at, &pose)
                    .filter(|g| geometry::is_finite(g) && geometry::yaw(g).is_finite())
                else {
                    self.reject_message(Topic::Goal);
                    return out;
                };
                let goal = geometry::to_wire(&goal);
                if self.runs_from_action() {
                    self.goal_of_action(goal);
                    return out;
                }
                self.end(Outcome::Aborted, "a new goal arrived", &mut out);
                let now = match &self.odom {
                    Some(o) => o.stamp,
                    None => at,
                };
                self.begin(
                    run_id(),
                    goal,
                    GoalSource::GoalTopic,
                    RunsFrom::GoalTopic,
                    now,
                    None,
                    &mut out,
                );
            }
            Input::GoalStatuses { action, statuses } => {
                if self.config.runs_from == RunsFromSetting::GoalTopic {
                    return out;
                }
                self.action_seen = true;
                let changes = self.follower.status(action, &statuses);
                let mut run_id = Some(run_id);
                for change in changes {
                    match change {
                        GoalChange::Ended(goal, end) => self.action_ended(goal, end, &mut out),
                        GoalChange::Began(goal) => {
                            if let Some(id) = run_id.take() {
                                self.action_began(goal, id(), &mut out);
                            }
                        }
                    }
                }
            }
            Input::Feedback {
                action,
                goal,
                recoveries,
                distance_remaining,
                navigation_time,
            } => {
                let Some(n) = self.run.as_mut().and_then(|r| r.nav2.as_mut()) else {
                    return out;
                };
                if n.goal.action == action && n.goal.id == goal {
                    n.recoveries = Some(recoveries.max(0) as u64);
                    n.distance_remaining = (distance_remaining.is_finite()
                        && distance_remaining >= 0.0)
                        .then_some(distance_remaining as f64);
                    n.navigation_time = navigation_time.is_finite().then_some(navigation_time);
                }
            }
            Input::Plan { stamp, frame, goal } => {
                if !stamp.is_finite() || goal.is_some_and(|g| !geometry::is_finite(&g)) {
                    self.reject_message(Topic::Plan);
                    return out;
                }
                if stamp != 0.0 {
                    self.clock(stamp, &mut out);
                }
                let Some(goal) = goal else { return out };
                let at = if stamp != 0.0 {
                    stamp
                } else {
                    self.clock.unwrap_or(0.0)
                };
                let Some(goal) = self
                    .to_map_frame(&frame, at, &goal)
                    .filter(|g| geometry::is_finite(g) && geometry::yaw(g).is_finite())
                else {
                    return out;
                };
                if let Some(run) = &mut self.run {
                    if run.nav2.is_some() && run.goal_source != Some(GoalSource::GoalTopic) {
                        run.goal = geometry::to_wire(&goal);
                        run.goal_source = Some(GoalSource::Plan);
                    }
                }
            }
            Input::Contact { stamp, touching } => {
                if let Some(stamp) = stamp {
                    if !stamp.is_finite() {
                        self.reject_message(Topic::Contact);
                        return out;
                    }
                    self.clock(stamp, &mut out);
                }
                let Some(run) = &mut self.run else { return out };
                let begins = run.engine.contact_sensed(touching);
                if begins && run.nav2.is_none() {
                    self.end(
                        Outcome::Collided,
                        "the robot's contact sensor reports a contact",
                        &mut out,
                    );
                }
            }
            Input::RunEvent(event) => match event.event {
                RunEventKind::End => {
                    let outcome = event.outcome.unwrap_or(Outcome::Aborted);
                    self.end(outcome, "the robot's run event", &mut out);
                }
                RunEventKind::Start => self.start_event(event),
                // An event built in code without a kind (the wire refuses unknown kinds).
                RunEventKind::Unknown => self.reject_message(Topic::RunEvent),
            },
            Input::Transforms {
                is_static,
                transforms,
            } => self.transforms(is_static, transforms, &mut out),
            Input::PoseEstimate { stamp, frame, pose } => {
                if !(stamp.is_finite() && geometry::is_finite(&pose)) {
                    self.reject_message(Topic::PoseEstimate);
                    return out;
                }
                self.clock(stamp, &mut out);
                self.estimate = Some(Estimate { stamp, frame, pose });
            }
            Input::Scan {
                stamp,
                frame,
                points,
            } => {
                if !stamp.is_finite() {
                    self.reject_message(Topic::Scan);
                    return out;
                }
                self.clock(stamp, &mut out);
                self.scan(stamp, frame, &points);
            }
            Input::People {
                stamp,
                frame,
                people,
            } => self.people(stamp, &frame, &people),
            Input::Costmap { stamp, .. } => out = self.costmap_arrived(stamp),
            Input::Map { .. } => {}
        }
        out
    }

    /// A people message: its people brought into the map frame through TF at its stamp
    /// (positions as points, velocities as vectors: rotated, as tf2 transforms a vector), kept
    /// as the latest. Its stamp is not a reading of the robot's clock (a tracker may stamp
    /// with its own); a stamp of zero is taken as the clock's latest reading. A message TF
    /// cannot place is refused and counted.
    fn people(&mut self, stamp: f64, frame: &str, people: &[PersonSeen]) {
        let stamp = if stamp == 0.0 {
            self.clock.unwrap_or(0.0)
        } else {
            stamp
        };
        if !stamp.is_finite() || people.len() > fleet_proto::bounds::MAX_PEOPLE {
            self.reject_message(Topic::People);
            return;
        }
        let Some(to_map) = self.frame_to_map(frame, stamp) else {
            self.reject_message(Topic::People);
            return;
        };
        let in_map: Vec<Person> = people
            .iter()
            .map(|p| {
                let q = to_map * nalgebra::Point3::new(p.position.x, p.position.y, 0.0);
                let v = to_map * nalgebra::Vector3::new(p.velocity.x, p.velocity.y, 0.0);
                Person {
                    x: q.x,
                    y: q.y,
                    vx: v.x,
                    vy: v.y,
                }
            })
            .collect();
        // What the aggregator would refuse in a record is refused here, before it is copied
        // into every record of the next `max_pose_age`.
        if in_map
            .iter()
            .any(|p| fleet_proto::bounds::check_person("people", p).is_err())
        {
            self.reject_message(Topic::People);
            return;
        }
        self.people = Some((stamp, in_map));
    }

    /// A costmap stamped `stamp` arrived (its field is being built): its stamp is a reading of
    /// the robot's clock. What [`handle`](Self::handle) does with an [`Input::Costmap`], for a
    /// caller that keeps the grid to build its field.
    pub fn costmap_arrived(&mut self, stamp: f64) -> Vec<Output> {
        let mut out = Vec::new();
        if stamp.is_finite() {
            self.clock(stamp, &mut out);
        } else {
            self.reject_message(Topic::Costmap);
        }
        out
    }

    /// [`handle`](Self::handle), with the distance field of a map or a costmap built on the
    /// spot (offline, where there is no record path to keep moving): `unknown` says how the
    /// map's unknown cells count.
    pub fn handle_building_fields(
        &mut self,
        input: Input,
        unknown: crate::map::UnknownCells,
        run_id: impl FnOnce() -> String,
    ) -> Vec<Output> {
        match input {
            Input::Map { frame, grid } => {
                self.set_map_field(&frame, Arc::new(DistanceField::from_grid(&grid, unknown)));
                Vec::new()
            }
            Input::Costmap { stamp, frame, grid } => {
                let field = Arc::new(DistanceField::local_costmap(&grid, self.config.lethal_cost));
                let out = self.costmap_arrived(stamp);
                if stamp.is_finite() {
                    self.set_costmap_field(&frame, stamp, field);
                }
                out
            }
            input => self.handle(input, run_id),
        }
    }

    fn transforms(
        &mut self,
        is_static: bool,
        transforms: Vec<StampedTransform>,
        out: &mut Vec<Output>,
    ) {
        let mut refused = false;
        for t in transforms {
            // A moving frame's stamp far behind the clock is a new clock (TF of a new episode
            // may come before its odometry); one ahead does not move the clock: localizations
            // post-date their transforms. A stamp of zero is no reading at all.
            if !is_static && t.stamp != 0.0 && t.stamp.is_finite() {
                if let Some(latest) = self.clock {
                    if t.stamp < latest - CLOCK_RESET {
                        self.reset(latest, t.stamp, out);
                    }
                }
            }
            let mut result = self
                .tf
                .insert(&t.parent, &t.child, t.stamp, t.transform, is_static);
            if let Err(TfInsertError::TooOld { stamp, .. }) = result {
                // Older than what the buffer holds, yet on the robot's current clock: what
                // the buffer holds is from before a clock reset it had not seen.
                if self.clock.is_some_and(|c| (stamp - c).abs() <= CLOCK_RESET) {
                    self.tf.clear_dynamic();
                    result = self
                        .tf
                        .insert(&t.parent, &t.child, t.stamp, t.transform, is_static);
                }
            }
            refused |= result.is_err();
        }
        if refused {
            self.reject_message(if is_static {
                Topic::TfStatic
            } else {
                Topic::Tf
            });
        }
    }

    /// The nearest valid beam of a scan, from the robot's base.
    fn scan(&mut self, stamp: f64, frame: String, points: &[Point2<f64>]) {
        let base = self.base_frame().to_owned();
        let laser = tf::frame_name(&frame);
        let to_base = if laser.is_empty() || laser == base {
            Ok(tf::Transform3::identity())
        } else {
            self.tf.lookup(&base, laser, stamp)
        };
        let Ok(to_base) = to_base else {
            // Without the laser's place on the robot its ranges mean nothing here.
            self.reject_message(Topic::Scan);
            return;
        };
        let d = points
            .iter()
            .map(|p| {
                let q = to_base * nalgebra::Point3::new(p.x, p.y, 0.0);
                q.x.hypot(q.y)
            })
            .min_by(f64::total_cmp);
        self.scan = Some((stamp, frame, d));
    }

    /// Ends the run in progress as `aborted` because the agent is stopping.
    pub fn shutdown(&mut self) -> Vec<Output> {
        self.abort("the agent shut down")
    }

    /// Ends the run in progress as `aborted`, for `reason`.
    pub fn abort(&mut self, reason: &str) -> Vec<Output> {
        let mut out = Vec::new();
        self.end(Outcome::Aborted, reason, &mut out);
        out
    }

    /// The live records collected since the last call, as a batch to publish; `None` when
    /// there is nothing to send.
    pub fn take_batch(&mut self) -> Option<SampleBatch> {
        let run = self.run.as_mut()?;
        if self.pending.is_empty() {
            return None;
        }
        // At most `max_batch` records, and about half the bytes a batch may have (records
        // with many people are large).
        let mut n = 0;
        let mut bytes = 0;
        for r in self.pending.iter().take(self.config.max_batch) {
            bytes += record_bytes(r);
            if n > 0 && bytes > fleet_proto::bounds::MAX_BATCH_BYTES / 2 {
                break;
            }
            n += 1;
        }
        let records: Vec<Record> = self.pending.drain(..n).collect();
        // The wall clock of the last message handled, against the newest record's time.
        let wall_offset = match (run.last_wall, records.last()) {
            (Some(wall), Some(newest)) => Some(wall - newest.t).filter(|o| o.is_finite()),
            _ => None,
        };
        let batch = SampleBatch {
            robot: run.robot.clone(),
            run_id: run.run_id.clone(),
            map: run.map.clone(),
            seq: run.seq,
            records,
            dropped: run.samples_dropped,
            wall_offset,
        };
        run.seq += 1;
        Some(batch)
    }

    /// Counts live records that the caller could not publish (congestion). The metrics keep
    /// them; the report says how many were not sent.
    pub fn count_dropped_samples(&mut self, n: u64) {
        if let Some(run) = &mut self.run {
            run.samples_dropped += n;
        }
    }

    /// The transform from `frame` to the map frame at `stamp` (the identity for the map frame
    /// itself, or no frame); `None` when TF cannot say.
    fn frame_to_map(&self, frame: &str, stamp: f64) -> Option<tf::Transform3> {
        let frame = tf::frame_name(frame);
        let map = self.map_frame();
        if frame.is_empty() || frame == map {
            return Some(tf::Transform3::identity());
        }
        self.tf.lookup(map, frame, stamp).ok()
    }

    /// `pose` given in `frame` at `stamp`, in the map frame; `None` when TF cannot say.
    fn to_map_frame(&self, frame: &str, stamp: f64, pose: &Pose2) -> Option<Pose2> {
        let to_map = self.frame_to_map(frame, stamp)?;
        Some(tf::planar(&to_map) * pose)
    }

    /// The robot's pose in the map frame for a record, from the configured source.
    fn locate(&self) -> Result<Located<'_>, Rejection> {
        let map = self.map_frame();
        if self.config.pose_source == PoseSource::Topic {
            let e = self.estimate.as_ref().ok_or(Rejection::NoOdometry)?;
            let frame = tf::frame_name(&e.frame);
            let map_pose = self
                .to_map_frame(frame, e.stamp, &e.pose)
                .ok_or(Rejection::NoTransform)?;
            return Ok(Located {
                stamp: e.stamp,
                map_pose,
                source: PoseSource::Topic,
                base_frame: frame,
            });
        }
        let o = self.odom.as_ref().ok_or(Rejection::NoOdometry)?;
        let base = self.base_frame();
        let as_is = match self.config.pose_source {
            PoseSource::Odom => true,
            PoseSource::Auto => tf::frame_name(&o.frame) == map,
            _ => false,
        };
        if as_is {
            return Ok(Located {
                stamp: o.stamp,
                map_pose: o.pose,
                source: PoseSource::Odom,
                base_frame: base,
            });
        }
        let map_pose = self
            .tf
            .lookup_planar(map, base, o.stamp)
            .map_err(|_| Rejection::NoTransform)?;
        Ok(Located {
            stamp: o.stamp,
            map_pose,
            source: PoseSource::Tf,
            base_frame: base,
        })
    }

    /// `d` at a located pose, from the configured source: `Err` when the source has nothing
    /// yet (or TF cannot place the robot in the costmap's frame), `Ok(None)` when it sees no
    /// obstacle.
    fn distance_at(&self, located: &Located) -> Result<Option<f64>, Rejection> {
        match self.config.distance_source {
            DistanceSource::Map => {
                let map = self.map.as_ref().ok_or(Rejection::NoMap)?;
                Ok(map
                    .field
                    .sample(Point2::from(located.map_pose.translation.vector)))
            }
            DistanceSource::LocalCostmap => {
                let costmap = self.costmap.as_ref().ok_or(Rejection::NoMap)?;
                let frame = costmap.frame.as_deref().unwrap_or("");
                let p = self.position_in(frame, located)?;
                Ok(costmap.field.sample(p))
            }
            DistanceSource::Scan => Ok(self.scan.as_ref().ok_or(Rejection::NoMap)?.2),
        }
    }

    /// Where the robot is in `frame` at the located pose's stamp.
    fn position_in(&self, frame: &str, located: &Located) -> Result<Point2<f64>, Rejection> {
        let map = self.map_frame();
        if frame.is_empty() || frame == map {
            return Ok(Point2::from(located.map_pose.translation.vector));
        }
        // The odometry's own frame needs no TF: its pose is there already.
        if let Some(o) = &self.odom {
            if located.source != PoseSource::Topic && tf::frame_name(&o.frame) == frame {
                return Ok(Point2::from(o.pose.translation.vector));
            }
        }
        let t = self
            .tf
            .lookup(frame, located.base_frame, located.stamp)
            .map_err(|_| Rejection::NoTransform)?;
        Ok(Point2::new(t.translation.x, t.translation.y))
    }

    fn command(&mut self, stamp: Option<f64>, out: &mut Vec<Output>) {
        // The latest compute time belongs to this call, run or no run.
        let c = self.compute_time.take();
        if self.run.is_none() {
            return;
        }
        let found = self.locate().and_then(|located| {
            let now = stamp.or(self.clock).unwrap_or(located.stamp);
            if now - located.stamp > self.config.max_pose_age {
                return Err(Rejection::StalePose);
            }
            let d = self.distance_at(&located)?;
            Ok((located, d))
        });
        // Where the run's records come from, once, at its first record.
        let sources = match (&found, &self.run) {
            (Ok((located, _)), Some(run)) if run.sources.is_none() => Some(RunSources {
                pose: located.source,
                base_frame: located.base_frame.to_owned(),
                ..self.sources()
            }),
            _ => None,
        };
        let found = found.map(|(l, d)| ((l.stamp, l.map_pose), d));
        let tolerance = self.contact_tolerance();
        let Some(run) = &mut self.run else {
            return;
        };
        run.engine.set_contact_tolerance(tolerance);
        let ((stamp_of_pose, map_pose), d) = match found {
            Ok(found) => found,
            Err(rejection) => {
                run.engine.count_rejection(&rejection);
                return;
            }
        };
        let Some(odom) = &self.odom else {
            run.engine.count_rejection(&Rejection::NoOdometry);
            return;
        };
        let t = stamp.unwrap_or(stamp_of_pose);
        let p = Point2::from(map_pose.translation.vector);
        // The people of the latest people message, unless it is older (or newer) than the
        // maximum pose age.
        let people = match &self.people {
            Some((seen, people)) if (t - seen).abs() <= self.config.max_pose_age => people.clone(),
            _ => Vec::new(),
        };
        let record = Record {
            people,
            t,
            x: p.x,
            y: p.y,
            theta: geometry::yaw(&map_pose),
            v: odom.v,
            omega: odom.omega,
            d,
            c,
        };
        if run.engine.push(&record).is_err() {
            return;
        }
        let here = Pose2D {
            x: record.x,
            y: record.y,
            theta: record.theta,
        };
        run.start.get_or_insert(here);
        run.last_pose = Some(here);
        if run.sources.is_none() {
            run.sources = sources;
        }
        run.last_time = run.last_time.max(t);
        self.pending.push(record);
        self.check_end(t, p, d, out);
    }

    /// Begins a run (the one in progress, if any, ended before by the caller).
    #[allow(clippy::too_many_arguments)]
    fn begin(
        &mut self,
        run_id: String,
        goal: Pose2D,
        goal_source: GoalSource,
        runs_from: RunsFrom,
        started_at: f64,
        nav2: Option<ActionRun>,
        out: &mut Vec<Output>,
    ) {
        let next_task = self.next_task.take().unwrap_or_default();
        let task = self.run_task(next_task);
        let mut engine =
            MetricsEngine::with_robot_radius(self.config.d_safe, self.config.robot_radius)
                .and_then(|mut e| e.set_person_radius(self.config.person_radius).map(|()| e))
                .unwrap_or_else(|_| unreachable!("checked in new"));
        if self.config.contact_sensor {
            engine.use_contact_sensor();
        }
        engine.set_contact_tolerance(self.contact_tolerance());
        self.run = Some(ActiveRun {
            goal,
            map: self
                .config
                .map
                .clone()
                .or_else(|| self.map_identity.clone()),
            task,
            reference_speed: Some(self.config.reference_speed),
            runs_from: Some(runs_from),
            goal_source: Some(goal_source),
            nav2,
            started_wall: self.wall,
            last_wall: self.wall,
            ..ActiveRun::new(
                run_id.clone(),
                self.config.robot.clone(),
                self.config.planner.clone(),
                engine,
                started_at,
            )
        });
        self.pending.clear();
        out.push(Output::RunStarted { run_id, goal });
    }

    /// The distance source's own uncertainty, metres: half a cell's diagonal of the grid
    /// that gives `d` (the map's or the costmap's), 0 for a laser.
    fn contact_tolerance(&self) -> f64 {
        let grid = match self.config.distance_source {
            DistanceSource::Map => self.map.as_ref(),
            DistanceSource::LocalCostmap => self.costmap.as_ref(),
            DistanceSource::Scan => None,
        };
        grid.map_or(0.0, |g| {
            g.field.geometry().resolution * std::f64::consts::FRAC_1_SQRT_2
        })
    }

    /// A goal on the goal topic while runs come from the action: the goal pose of the action
    /// goal it becomes (the one begun just before, or the next).
    fn goal_of_action(&mut self, goal: Pose2D) {
        let now = self.clock.unwrap_or(0.0);
        if let Some(run) = &mut self.run {
            if run.nav2.is_some()
                && run.goal_source != Some(GoalSource::GoalTopic)
                && (now - run.started_at).abs() <= GOAL_MATCH
            {
                run.goal = goal;
                run.goal_source = Some(GoalSource::GoalTopic);
                return;
            }
        }
        self.pending_goal = Some((now, goal));
    }

    /// nav2 began following `goal`: a run begins (or the goal-topic run that became this
    /// goal is adopted).
    fn action_began(&mut self, goal: FollowedGoal, run_id: String, out: &mut Vec<Output>) {
        let accepted = (goal.accepted_at != 0.0).then_some(goal.accepted_at);
        let now = self.clock.or(accepted).unwrap_or(0.0);
        let action = ActionRun {
            goal,
            end: None,
            recoveries: None,
            distance_remaining: None,
            navigation_time: None,
        };
        // A goal-topic run begun just before is this goal, sent through bt_navigator.
        if let Some(run) = &mut self.run {
            if run.nav2.is_none() && (now - run.started_at).abs() <= GOAL_MATCH {
                run.nav2 = Some(action);
                run.runs_from = Some(RunsFrom::Action);
                return;
            }
        }
        self.end(Outcome::Aborted, "nav2 began a new goal", out);
        let (goal_pose, source) = match self.pending_goal.take() {
            Some((at, pose)) if (now - at).abs() <= GOAL_MATCH => (pose, GoalSource::GoalTopic),
            _ => {
                let here = self
                    .locate()
                    .ok()
                    .map(|l| geometry::to_wire(&l.map_pose))
                    .unwrap_or(Pose2D {
                        x: 0.0,
                        y: 0.0,
                        theta: 0.0,
                    });
                (here, GoalSource::Unknown)
            }
        };
        let started_at = match accepted {
            Some(a) if self.clock.is_none_or(|c| (c - a).abs() <= GOAL_MATCH) => a,
            _ => now,
        };
        self.begin(
            run_id,
            goal_pose,
            source,
            RunsFrom::Action,
            started_at,
            Some(action),
            out,
        );
    }

    /// nav2 ended `goal` with `end`: so ends its run.
    fn action_ended(&mut self, goal: FollowedGoal, end: GoalEnd, out: &mut Vec<Output>) {
        let Some(run) = &mut self.run else { return };
        let Some(n) = &mut run.nav2 else { return };
        if n.goal.id != goal.id || n.goal.action != goal.action {
            return;
        }
        n.end = Some(end);
        let outcome = match end {
            GoalEnd::Succeeded => Outcome::Reached,
            GoalEnd::Aborted | GoalEnd::Canceled | GoalEnd::Preempted => Outcome::Aborted,
        };
        self.end(outcome, end.reason(goal.action), out);
    }

    fn check_end(&mut self, t: f64, p: Point2<f64>, d: Option<f64>, out: &mut Vec<Output>) {
        let Some(run) = &self.run else {
            return;
        };
        let to_goal = (p - geometry::position(&run.goal)).norm();
        let tolerance = run.engine.contact_tolerance();
        // While nav2 drives the run, only its status (or the run timeout) ends it.
        let owned = run.nav2.is_some();
        if !owned && d.is_some_and(|d| d < self.config.robot_radius - tolerance) {
            let reason = format!(
                "{:.3} m from an obstacle, below the robot radius {} m by more than the distance source's tolerance {:.3} m",
                d.unwrap_or_default(),
                self.config.robot_radius,
                tolerance
            );
            self.end(Outcome::Collided, reason, out);
        } else if !owned && to_goal <= self.config.goal_tolerance {
            let reason = format!("within {} m of the goal", self.config.goal_tolerance);
            self.end(Outcome::Reached, reason, out);
        } else if t - run.started_at > self.config.run_timeout {
            let reason = format!(
                "longer than the run timeout of {} s",
                self.config.run_timeout
            );
            self.end(Outcome::Timeout, reason, out);
        }
    }

    /// A start run event: its task, seed and labels (checked; an event out of bounds is
    /// refused whole and counted) go to the active run if it has no record yet (the event
    /// came just after its goal), else to the next run.
    fn start_event(&mut self, event: RunEvent) {
        let checked = event
            .task
            .as_deref()
            .map_or(Ok(()), fleet_proto::task::check_task)
            .and_then(|()| fleet_proto::task::check_labels(&event.labels));
        if checked.is_err() {
            self.reject_message(Topic::RunEvent);
            return;
        }
        let task = RunTask {
            task: event.task,
            seed: event.seed,
            labels: event.labels,
        };
        let merged = self.run_task(task.clone());
        if merged.labels.len() > fleet_proto::task::MAX_LABELS {
            self.reject_message(Topic::RunEvent);
            return;
        }
        match &mut self.run {
            Some(run) if run.engine.records() == 0 => {
                run.task = merged;
                self.next_task = None;
            }
            _ => self.next_task = Some(task),
        }
    }

    /// A run's task with the robot's labels under the event's (the event's win on a key),
    /// at most [`fleet_proto::task::MAX_LABELS`] in all (the robot's first).
    fn run_task(&self, mut task: RunTask) -> RunTask {
        let mut labels = self.config.labels.clone();
        labels.append(&mut task.labels);
        task.labels = labels;
        task
    }

    /// What the reference path of `run` needs: the static map's field and the run's start.
    fn reference_job(&self, run: &ActiveRun) -> Option<ReferenceJob> {
        let field = self.map.as_ref()?.field.clone();
        let start = run.start?;
        Some(ReferenceJob {
            field,
            start: Point2::new(start.x, start.y),
            goal: Point2::new(run.goal.x, run.goal.y),
            radius: self.config.robot_radius,
            goal_tolerance: self.config.goal_tolerance,
        })
    }

    fn end(&mut self, outcome: Outcome, reason: impl Into<String>, out: &mut Vec<Output>) {
        while let Some(batch) = self.take_batch() {
            out.push(Output::Samples(batch));
        }
        let Some(mut run) = self.run.take() else {
            return;
        };
        if run.nav2.as_ref().is_some_and(|n| n.end.is_none()) {
            self.follower.forget_current();
        }
        if self.wall.is_some() {
            run.last_wall = self.wall;
        }
        // nav2 succeeded without the agent seeing the goal: the robot is at it.
        let succeeded = run
            .nav2
            .as_ref()
            .is_some_and(|n| n.end == Some(GoalEnd::Succeeded));
        if let (Some(GoalSource::Unknown), true, Some(last)) =
            (run.goal_source, succeeded, run.last_pose)
        {
            run.goal = last;
            run.goal_source = Some(GoalSource::EndPose);
        }
        let goal_known = run.goal_source != Some(GoalSource::Unknown);
        if run.reference_length.is_none() && goal_known {
            if let Some(job) = self.reference_job(&run) {
                if self.defer_references {
                    let report = run.into_report(outcome, reason);
                    out.push(Output::RunAwaitsReference(Box::new(AwaitingReference {
                        report,
                        job,
                    })));
                    return;
                }
                run.reference_length = job.compute();
            }
        }
        out.push(Output::RunEnded(Box::new(run.into_report(outcome, reason))));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::pose;
    use crate::map::{GridGeometry, OccupancyGrid};

    /// A 20 m x 20 m map of 0.1 m cells, walled along its left edge (x = 0).
    fn field() -> Arc<DistanceField> {
        let (w, h) = (200_u32, 200_u32);
        let mask: Vec<bool> = (0..w * h).map(|k| k % w == 0).collect();
        let geometry = GridGeometry {
            resolution: 0.1,
            width: w,
            height: h,
            origin: Pose2::identity(),
        };
        Arc::new(DistanceField::from_mask(geometry, &mask))
    }

    fn tracker() -> RunTracker {
        let mut t = RunTracker::new(TrackerConfig::new("bot", "dwa")).unwrap();
        t.set_field(field());
        t
    }

    /// Odometry in the map frame, as a simulator's ground truth gives it.
    fn odom(stamp: f64, x: f64, y: f64, v: f64) -> Input {
        odom_in("map", stamp, x, y, v)
    }

    fn odom_in(frame: &str, stamp: f64, x: f64, y: f64, v: f64) -> Input {
        Input::Odometry {
            stamp,
            frame: frame.into(),
            child_frame: "base_footprint".into(),
            pose: pose(x, y, 0.0),
            v,
            omega: 0.0,
        }
    }

    /// A goal stamped zero, without a frame, as `ros2 topic pub` sends it.
    fn goal(x: f64, y: f64) -> Input {
        goal_at(0.0, "", x, y)
    }

    fn goal_at(stamp: f64, frame: &str, x: f64, y: f64) -> Input {
        Input::Goal {
            stamp,
            frame: frame.into(),
            pose: pose(x, y, 0.0),
        }
    }

    /// `parent -> child` at `stamp`: translated by (x, y), turned by `yaw`.
    fn tf_at(parent: &str, child: &str, stamp: f64, x: f64, y: f64, yaw: f64) -> Input {
        Input::Transforms {
            is_static: false,
            transforms: vec![StampedTransform {
                parent: parent.into(),
                child: child.into(),
                stamp,
                transform: crate::tf::Transform3::from_parts(
                    nalgebra::Translation3::new(x, y, 0.0),
                    crate::tf::yaw_rotation(yaw),
                ),
            }],
        }
    }

    fn cmd() -> Input {
        Input::Command { stamp: None }
    }

    fn feed(t: &mut RunTracker, inputs: Vec<Input>) -> Vec<Output> {
        let mut n = 0;
        inputs
            .into_iter()
            .flat_map(|i| {
                n += 1;
                t.handle(i, || format!("run{n}"))
            })
            .collect()
    }

    fn reports(out: &[Output]) -> Vec<&RunReport> {
        out.iter()
            .filter_map(|o| match o {
                Output::RunEnded(r) => Some(&**r),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn commands_pair_with_the_latest_odometry_and_the_run_reaches_its_goal() {
        let mut t = tracker();
        t.handle(Input::ComputeTime(0.01), String::new);
        let out = feed(
            &mut t,
            vec![
                odom(10.0, 2.0, 5.0, 0.0),
                goal(4.0, 5.0),
                cmd(),                     // record at t 10, x 2, d = 2 - 0.05
                odom(10.5, 2.5, 5.0, 1.0), // not a record
                odom(11.0, 3.0, 5.0, 1.0),
                Input::ComputeTime(0.03),
                cmd(), // record at t 11, x 3
                odom(12.0, 3.8, 5.0, 0.5),
            ],
        );
        let r = reports(&out);
        assert_eq!(r.len(), 1);
        let r = r[0];
        assert_eq!(r.outcome, Outcome::Reached);
        assert_eq!(r.records, 2);
        assert_eq!(r.started_at, 10.0);
        assert_eq!(r.ended_at, 12.0);
        assert_eq!(
            r.start,
            Some(Pose2D {
                x: 2.0,
                y: 5.0,
                theta: 0.0
            })
        );
        let m = r.metrics;
        assert_eq!(m.travel_time, Some(1.0));
        assert!((m.min_obstacle_distance.unwrap() - 1.95).abs() < 1e-6);
        // c: the first record used 0.01 (set before the goal), the second 0.03.
        assert!((m.mean_planning_time.unwrap() - 0.02).abs() < 1e-12);
        // v: 0 then 1 over 1 s.
        assert!((m.velocity_smoothness.unwrap() - 1.0).abs() < 1e-12);
        // The live records went out in a batch before the report.
        let batch_at = out
            .iter()
            .position(|o| matches!(o, Output::Samples(_)))
            .unwrap();
        let report_at = out
            .iter()
            .position(|o| matches!(o, Output::RunEnded(_)))
            .unwrap();
        assert!(batch_at < report_at);
    }

    #[test]
    fn a_compute_time_is_used_once() {
        let mut t = tracker();
        feed(
            &mut t,
            vec![
                odom(0.0, 5.0, 5.0, 0.0),
                goal(15.0, 5.0),
                Input::ComputeTime(0.2),
            ],
        );
        feed(&mut t, vec![cmd(), odom(1.0, 5.1, 5.0, 0.0), cmd()]);
        let out = t.shutdown();
        let r = reports(&out)[0];
        assert_eq!(r.outcome, Outcome::Aborted);
        assert_eq!(r.records, 2);
        // Only the first record had a timing.
        assert_eq!(r.metrics.mean_planning_time, Some(0.2));
    }

    #[test]
    fn a_new_goal_aborts_the_run_and_starts_another() {
        let mut t = tracker();
        let out = feed(
            &mut t,
            vec![
                odom(0.0, 5.0, 5.0, 0.0),
                goal(15.0, 5.0),
                cmd(),
                odom(1.0, 5.5, 5.0, 0.0),
                cmd(),
                goal(15.0, 15.0),
                odom(2.0, 6.0, 5.0, 0.0),
                cmd(),
            ],
        );
        let r = reports(&out);
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].outcome, Outcome::Aborted);
        assert_eq!(r[0].reason, "a new goal arrived");
        assert_eq!(r[0].records, 2);
        assert_eq!(r[0].run_id, "run2");
        let active = t.active().unwrap();
        assert_eq!(active.run_id, "run6");
        assert_eq!(active.engine.records(), 1);
    }

    #[test]
    fn collision_and_timeout_end_runs() {
        let mut t = tracker();
        // x = 0.2 is 0.15 m from the wall's cell centres: below the 0.25 m radius.
        let out = feed(
            &mut t,
            vec![
                odom(0.0, 5.0, 5.0, 0.0),
                goal(15.0, 5.0),
                cmd(),
                odom(1.0, 0.2, 5.0, 0.0),
            ],
        );
        let r = reports(&out);
        assert_eq!(r[0].outcome, Outcome::Collided);

        let mut t = RunTracker::new(TrackerConfig {
            run_timeout: 5.0,
            ..TrackerConfig::new("bot", "dwa")
        })
        .unwrap();
        t.set_field(field());
        let out = feed(
            &mut t,
            vec![
                odom(100.0, 5.0, 5.0, 0.0),
                goal(15.0, 5.0),
                cmd(),
                odom(104.0, 5.0, 5.0, 0.0),
                cmd(),
            ],
        );
        assert!(reports(&out).is_empty());
        let out = feed(&mut t, vec![odom(105.5, 5.0, 5.0, 0.0)]);
        let r = reports(&out);
        assert_eq!(r[0].outcome, Outcome::Timeout);
        assert_eq!(r[0].ended_at, 105.5);
    }

    fn status(entries: &[(u8, f64, i8)]) -> Input {
        Input::GoalStatuses {
            action: Nav2Action::NavigateToPose,
            statuses: entries
                .iter()
                .map(|&(id, at, status)| fleet_proto::ros::GoalStatus {
                    goal_info: fleet_proto::ros::GoalInfo {
                        goal_id: [id; 16],
                        stamp: fleet_proto::ros::Time::from_seconds(at),
                    },
                    status,
                })
                .collect(),
        }
    }

    fn plan_to(stamp: f64, x: f64, y: f64) -> Input {
        Input::Plan {
            stamp,
            frame: "map".into(),
            goal: Some(pose(x, y, 0.0)),
        }
    }

    fn feedback(id: u8, recoveries: i16) -> Input {
        Input::Feedback {
            action: Nav2Action::NavigateToPose,
            goal: GoalId([id; 16]),
            recoveries,
            distance_remaining: 1.5,
            navigation_time: 3.0,
        }
    }

    use crate::nav2::{GoalId, Nav2Action};
    use fleet_proto::ros::goal_status::{ABORTED, ACCEPTED, EXECUTING, SUCCEEDED};

    #[test]
    fn an_action_goal_is_a_run_that_only_nav2_ends() {
        let mut t = tracker();
        t.set_wall_time(1_700_000_000.0);
        let mut out = feed(
            &mut t,
            vec![odom(9.5, 5.0, 5.0, 0.0), status(&[(1, 10.0, ACCEPTED)])],
        );
        assert!(matches!(out[0], Output::RunStarted { .. }));
        assert!(t.runs_from_action());
        out.extend(feed(
            &mut t,
            vec![
                plan_to(10.2, 0.3, 5.0),
                status(&[(1, 10.0, EXECUTING)]),
                odom(11.0, 5.0, 5.0, 0.3),
                cmd(),
                // 0.05 m from the wall's cell centres: a contact, yet the run goes on.
                odom(12.0, 0.1, 5.0, 0.3),
                cmd(),
                // Within the goal tolerance of the plan's end: nav2 has not said so yet.
                odom(13.0, 0.3, 5.0, 0.0),
                cmd(),
                feedback(1, 2),
                feedback(9, 7),
            ],
        ));
        assert!(reports(&out).is_empty(), "{out:?}");
        // The live records carry the wall clock against the robot's: t + offset is when.
        t.set_wall_time(1_700_000_003.0);
        let b = t.take_batch().expect("the run's records");
        assert_eq!(b.records.last().map(|r| r.t), Some(13.0));
        assert_eq!(b.wall_offset, Some(1_700_000_003.0 - 13.0));
        t.set_wall_time(1_700_000_004.5);
        let end = feed(&mut t, vec![status(&[(1, 10.0, SUCCEEDED)])]);
        let r = reports(&end);
        assert_eq!(r.len(), 1);
        let r = r[0];
        assert_eq!(r.outcome, Outcome::Reached);
        assert_eq!(r.reason, "nav2's navigate_to_pose goal SUCCEEDED");
        assert_eq!(r.runs_from, Some(RunsFrom::Action));
        assert_eq!(r.goal_source, Some(GoalSource::Plan));
        assert_eq!((r.goal.x, r.goal.y), (0.3, 5.0));
        assert_eq!(r.started_at, 10.0);
        assert_eq!(r.records, 3);
        let n = r.nav2.as_ref().unwrap();
        assert_eq!(n.goal_id, "01010101-0101-0101-0101-010101010101");
        assert_eq!(n.status.as_deref(), Some("succeeded"));
        assert_eq!((n.recoveries, n.navigation_time), (Some(2), Some(3.0)));
        assert_eq!(r.extra_metrics.recoveries, Some(2));
        // The contact was counted (d 0.05 m, below 0.25 - 0.0707).
        assert_eq!(r.extra_metrics.collisions, Some(1));
        let c = r.contacts.as_ref().unwrap();
        assert_eq!(c.source, "distance");
        assert!((c.tolerance - 0.1 * std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
        assert_eq!(
            (r.started_wall, r.ended_wall),
            (Some(1_700_000_000.0), Some(1_700_000_004.5))
        );
        // The goal is repeated, terminal, in later arrays: no run.
        let later = feed(
            &mut t,
            vec![
                status(&[(1, 10.0, SUCCEEDED)]),
                odom(14.0, 0.3, 5.0, 0.0),
                status(&[(1, 10.0, SUCCEEDED), (2, 5.0, ABORTED)]),
            ],
        );
        assert!(later.is_empty(), "{later:?}");
        assert!(t.active().is_none());
        // A goal on the goal topic no longer begins a run.
        assert!(feed(&mut t, vec![goal(8.0, 8.0)]).is_empty());
        assert!(t.active().is_none());
    }

    #[test]
    fn a_preempted_goal_ends_and_the_new_one_runs_until_nav2_aborts_it() {
        let mut t = tracker();
        feed(
            &mut t,
            vec![
                odom(1.0, 5.0, 5.0, 0.0),
                status(&[(1, 1.0, EXECUTING)]),
                cmd(),
                odom(2.0, 5.5, 5.0, 0.5),
                cmd(),
            ],
        );
        let out = feed(
            &mut t,
            vec![status(&[(1, 1.0, EXECUTING), (2, 2.5, ACCEPTED)])],
        );
        let r = reports(&out);
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].outcome, Outcome::Aborted);
        assert_eq!(
            r[0].nav2.as_ref().unwrap().status.as_deref(),
            Some("preempted")
        );
        // Nothing told the goal: unknown, so no reference path.
        assert_eq!(r[0].goal_source, Some(GoalSource::Unknown));
        assert_eq!(r[0].reference_length, None);
        assert!(matches!(out.last(), Some(Output::RunStarted { .. })));
        let out = feed(
            &mut t,
            vec![
                cmd(),
                odom(3.0, 6.0, 5.0, 0.5),
                cmd(),
                status(&[(1, 1.0, ABORTED), (2, 2.5, ABORTED)]),
            ],
        );
        let r = reports(&out);
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].outcome, Outcome::Aborted);
        assert_eq!(r[0].reason, "nav2's navigate_to_pose goal was ABORTED");
        assert_eq!(
            r[0].nav2.as_ref().unwrap().status.as_deref(),
            Some("aborted")
        );
        assert_eq!(r[0].started_at, 2.5);
    }

    #[test]
    fn a_goal_pose_that_bt_navigator_turns_into_an_action_goal_is_one_run() {
        // Before any status: the goal topic begins the run; the action goal is that goal.
        let mut t = tracker();
        let out = feed(
            &mut t,
            vec![
                odom(1.0, 5.0, 5.0, 0.0),
                goal_at(1.0, "map", 9.0, 5.0),
                status(&[(3, 1.2, ACCEPTED)]),
                cmd(),
                odom(2.0, 9.0, 5.0, 0.0),
                cmd(),
            ],
        );
        let started = out
            .iter()
            .filter(|o| matches!(o, Output::RunStarted { .. }))
            .count();
        assert_eq!(started, 1);
        assert!(
            reports(&out).is_empty(),
            "within the tolerance, nav2 decides"
        );
        let r = feed(&mut t, vec![status(&[(3, 1.2, SUCCEEDED)])]);
        let r = reports(&r);
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].runs_from, Some(RunsFrom::Action));
        assert_eq!(r[0].goal_source, Some(GoalSource::GoalTopic));
        assert_eq!((r[0].goal.x, r[0].goal.y), (9.0, 5.0));
        assert!(r[0].reference_length.is_some());

        // Once the action is known, a goal_pose gives the next action goal its pose,
        // whichever comes first.
        let out = feed(
            &mut t,
            vec![
                odom(5.0, 9.0, 5.0, 0.0),
                goal_at(5.0, "map", 12.0, 5.0),
                status(&[(4, 5.1, ACCEPTED)]),
                plan_to(5.3, 12.0, 5.2),
                status(&[(4, 5.1, SUCCEEDED)]),
                odom(7.9, 12.0, 5.2, 0.0),
                status(&[(5, 8.0, ACCEPTED)]),
                goal_at(8.1, "map", 3.0, 5.0),
                status(&[(5, 8.0, SUCCEEDED)]),
            ],
        );
        let r = reports(&out);
        assert_eq!(r.len(), 2);
        assert_eq!((r[0].goal.x, r[0].goal.y), (12.0, 5.0));
        assert_eq!(r[0].goal_source, Some(GoalSource::GoalTopic));
        assert_eq!((r[1].goal.x, r[1].goal.y), (3.0, 5.0));
        // Succeeded with no record: the goal is what the topic said.
        assert_eq!(r[1].goal_source, Some(GoalSource::GoalTopic));
    }

    #[test]
    fn a_clock_reset_ends_an_action_run_and_its_goal_never_runs_again() {
        let mut t = tracker();
        feed(
            &mut t,
            vec![
                odom(50.0, 5.0, 5.0, 0.0),
                status(&[(1, 50.0, EXECUTING)]),
                cmd(),
            ],
        );
        let out = feed(&mut t, vec![odom(0.5, 5.0, 5.0, 0.0)]);
        let r = reports(&out);
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].outcome, Outcome::Aborted);
        assert_eq!(r[0].nav2.as_ref().unwrap().status, None);
        // The old goal, still in the array after the reset: no new run. A new goal: one.
        assert!(feed(&mut t, vec![status(&[(1, 50.0, EXECUTING)])]).is_empty());
        let out = feed(
            &mut t,
            vec![status(&[(1, 50.0, ABORTED), (2, 1.0, ACCEPTED)])],
        );
        assert!(matches!(out[..], [Output::RunStarted { .. }]), "{out:?}");
        assert_eq!(t.active().unwrap().started_at, 1.0);
    }

    #[test]
    fn without_the_action_a_contact_ends_a_run_only_beyond_the_tolerance_or_from_a_sensor() {
        let config = TrackerConfig {
            runs_from: RunsFromSetting::GoalTopic,
            ..TrackerConfig::new("bot", "dwa")
        };
        let mut t = RunTracker::new(config.clone()).unwrap();
        t.set_field(field());
        // x = 0.25: 0.2 m from the cell centres, below 0.25 by 0.05 < 0.0707: no contact.
        let out = feed(
            &mut t,
            vec![
                odom(0.0, 5.0, 5.0, 0.0),
                goal(15.0, 5.0),
                cmd(),
                odom(1.0, 0.25, 5.0, 0.0),
                cmd(),
                status(&[(1, 1.0, ACCEPTED)]),
            ],
        );
        assert!(reports(&out).is_empty());
        assert!(
            !t.runs_from_action(),
            "goal-topic: the action is not followed"
        );
        let out = feed(&mut t, vec![odom(2.0, 0.2, 5.0, 0.0), cmd()]);
        let r = reports(&out);
        assert_eq!(r[0].outcome, Outcome::Collided);
        assert_eq!(r[0].runs_from, Some(RunsFrom::GoalTopic));
        // It ended at the odometry's pose, before a command made it a record.
        assert_eq!(r[0].records, 2);

        // With a contact sensor, the sensor's contact ends it, and counts.
        let mut t = RunTracker::new(TrackerConfig {
            contact_sensor: true,
            ..config
        })
        .unwrap();
        t.set_field(field());
        let out = feed(
            &mut t,
            vec![
                odom(0.0, 5.0, 5.0, 0.0),
                goal(15.0, 5.0),
                cmd(),
                Input::Contact {
                    stamp: Some(0.5),
                    touching: false,
                },
                cmd(),
                Input::Contact {
                    stamp: None,
                    touching: true,
                },
            ],
        );
        let r = reports(&out);
        assert_eq!(r[0].outcome, Outcome::Collided);
        assert_eq!(r[0].extra_metrics.collisions, Some(1));
        assert_eq!(r[0].contacts.as_ref().unwrap().source, "contact_topic");
    }

    #[test]
    fn the_controllers_own_commands_are_the_records_once_seen() {
        let mut t = tracker();
        let out = feed(
            &mut t,
            vec![
                odom(0.0, 5.0, 5.0, 0.0),
                goal(15.0, 5.0),
                cmd(),
                odom(0.1, 5.1, 5.0, 1.0),
                Input::ControllerCommand { stamp: None },
                cmd(),
                odom(0.2, 5.2, 5.0, 1.0),
                cmd(),
                Input::ControllerCommand { stamp: None },
            ],
        );
        assert!(reports(&out).is_empty());
        // One from cmd_vel before cmd_vel_nav was seen, then the two of cmd_vel_nav.
        assert_eq!(t.active().unwrap().engine.records(), 3);
        let r = t.shutdown();
        let r = reports(&r);
        assert_eq!(
            r[0].sources.as_ref().unwrap().commands.as_deref(),
            Some("cmd_vel")
        );
        assert_eq!(t.sources().commands.as_deref(), Some("cmd_vel_nav"));
    }

    #[test]
    fn run_event_ends_the_run_with_its_outcome() {
        let mut t = tracker();
        let ev = Input::RunEvent(RunEvent {
            event: "end".into(),
            outcome: Some(Outcome::Reached),
            ..RunEvent::default()
        });
        let out = feed(
            &mut t,
            vec![odom(0.0, 5.0, 5.0, 0.0), goal(15.0, 5.0), cmd(), ev],
        );
        assert_eq!(reports(&out)[0].outcome, Outcome::Reached);
        let unknown = Input::RunEvent(RunEvent {
            event: "pause".into(),
            outcome: None,
            ..RunEvent::default()
        });
        feed(&mut t, vec![unknown]);
        assert_eq!(t.counters().rejected_messages["run_event"], 1);
    }

    #[test]
    fn a_start_event_names_the_task_of_its_run_and_is_bounded() {
        let start = |task: &str, seed: u64, labels: &[(&str, &str)]| {
            Input::RunEvent(RunEvent {
                event: "start".into(),
                task: Some(task.into()),
                seed: Some(seed),
                labels: labels
                    .iter()
                    .map(|(k, v)| (k.to_string(), v.to_string()))
                    .collect(),
                ..RunEvent::default()
            })
        };
        let mut config = TrackerConfig::new("bot1", "dwa");
        config.labels.insert("stack".into(), "humble".into());
        config.labels.insert("ctrl".into(), "a".into());
        let mut t = RunTracker::new(config).unwrap();
        t.set_field(field());
        // Before the goal: for the next run.
        feed(&mut t, vec![start("office02/1", 7, &[("ctrl", "b")])]);
        feed(&mut t, vec![odom(1.0, 1.0, 1.0, 0.0), goal(4.0, 1.0)]);
        let run = t.active().unwrap();
        assert_eq!(run.task.task.as_deref(), Some("office02/1"));
        assert_eq!(run.task.seed, Some(7));
        // The event's label wins over the robot's on its key.
        assert_eq!(run.task.labels["ctrl"], "b");
        assert_eq!(run.task.labels["stack"], "humble");
        // Just after the goal (no record yet): for this run.
        feed(&mut t, vec![goal(4.0, 2.0), start("office02/2", 8, &[])]);
        assert_eq!(t.active().unwrap().task.task.as_deref(), Some("office02/2"));
        assert_eq!(t.active().unwrap().task.labels["ctrl"], "a");
        // Out of bounds: refused whole and counted; the run keeps its task.
        let long = "x".repeat(fleet_proto::task::MAX_TASK + 1);
        let too_many: Vec<(String, String)> =
            (0..20).map(|i| (format!("k{i}"), "v".into())).collect();
        let too_many: Vec<(&str, &str)> = too_many
            .iter()
            .map(|(k, v)| (k.as_str(), v.as_str()))
            .collect();
        feed(
            &mut t,
            vec![
                start(&long, 1, &[]),
                start("t", 1, &too_many),
                start("t", 1, &[("bad key", "v")]),
            ],
        );
        assert_eq!(t.counters().rejected_messages["run_event"], 3);
        assert_eq!(t.active().unwrap().task.task.as_deref(), Some("office02/2"));
        // The report carries them, and its reference path and extra metrics.
        let out = feed(&mut t, vec![cmd(), odom(2.0, 4.0, 2.0, 0.0), cmd()]);
        let r = reports(&out);
        assert_eq!(r.len(), 1, "{out:?}");
        assert_eq!(r[0].task.as_deref(), Some("office02/2"));
        assert_eq!(r[0].seed, Some(8));
        assert_eq!(r[0].labels.len(), 2);
        assert!(r[0].reference_length.is_some(), "{:?}", r[0]);
        assert_eq!(r[0].robot_radius, Some(0.25));
        assert!(r[0].extra_metrics.path_length.is_some());
    }

    #[test]
    fn commands_without_a_pose_or_a_map_are_counted_not_used() {
        let mut t = RunTracker::new(TrackerConfig::new("bot", "dwa")).unwrap();
        feed(&mut t, vec![goal(15.0, 5.0), cmd()]);
        feed(&mut t, vec![odom(1.0, 5.0, 5.0, 0.0), cmd()]);
        t.set_field(field());
        feed(&mut t, vec![cmd()]);
        let out = t.shutdown();
        let r = reports(&out)[0];
        assert_eq!(r.records, 1);
        assert_eq!(r.rejections.no_odometry, 1);
        assert_eq!(r.rejections.no_map, 1);
        assert_eq!(r.rejected_records, 2);
    }

    #[test]
    fn bad_odometry_is_refused_and_the_run_goes_on() {
        let mut t = tracker();
        feed(
            &mut t,
            vec![odom(1.0, 5.0, 5.0, 0.0), goal(15.0, 5.0), cmd()],
        );
        t.reject_message(Topic::CmdVel); // as the edge does for a malformed payload
        feed(
            &mut t,
            vec![
                odom(2.0, f64::NAN, 5.0, 0.0),
                odom(0.5, 6.0, 5.0, 0.0),
                cmd(),
            ],
        );
        let r = t.active().unwrap();
        assert_eq!(r.rejected_messages["odom"], 2);
        assert_eq!(r.rejected_messages["cmd_vel"], 1);
        // The second command reused the pose at t = 1: same time, so the engine refused it.
        assert_eq!(r.engine.records(), 1);
        assert_eq!(r.engine.rejected().time_not_increasing, 1);
    }

    #[test]
    fn batches_are_numbered_and_bounded() {
        let mut t = RunTracker::new(TrackerConfig {
            max_batch: 2,
            ..TrackerConfig::new("bot", "dwa")
        })
        .unwrap();
        t.set_field(field());
        feed(&mut t, vec![odom(0.0, 5.0, 5.0, 0.0), goal(15.0, 5.0)]);
        for k in 1..=5 {
            feed(
                &mut t,
                vec![odom(k as f64, 5.0 + 0.1 * k as f64, 5.0, 0.1), cmd()],
            );
        }
        let b0 = t.take_batch().unwrap();
        let b1 = t.take_batch().unwrap();
        let b2 = t.take_batch().unwrap();
        assert_eq!((b0.seq, b1.seq, b2.seq), (0, 1, 2));
        assert_eq!(
            (b0.records.len(), b1.records.len(), b2.records.len()),
            (2, 2, 1)
        );
        assert_eq!(b0.records[0].t, 1.0);
        assert!(t.take_batch().is_none());
        t.count_dropped_samples(2);
        let out = t.shutdown();
        assert_eq!(reports(&out)[0].samples_dropped, 2);
    }

    #[test]
    fn an_active_run_round_trips_through_json() {
        let mut t = tracker();
        feed(
            &mut t,
            vec![
                odom(0.0, 5.0, 5.0, 0.0),
                goal(15.0, 5.0),
                cmd(),
                odom(1.0, 5.5, 5.0, 0.2),
                cmd(),
            ],
        );
        let run = t.active().unwrap().clone();
        let back: ActiveRun = serde_json::from_str(&serde_json::to_string(&run).unwrap()).unwrap();
        assert_eq!(back, run);
        let report = back.into_report(Outcome::Aborted, "restarted");
        assert_eq!(report.metrics, run.engine.metrics());
    }

    /// A nav2-like robot: odometry in `odom`, spawned at map (3, 2) heading 0.5 rad, and
    /// `map -> odom` on TF; odometry `odom -> base_footprint` on TF too.
    fn nav2_step(t: &mut RunTracker, stamp: f64, ox: f64, oy: f64) -> Vec<Output> {
        feed(
            t,
            vec![
                tf_at("map", "odom", stamp, 3.0, 2.0, 0.5),
                tf_at("odom", "base_footprint", stamp, ox, oy, 0.0),
                odom_in("odom", stamp, ox, oy, 0.4),
                cmd(),
            ],
        )
    }

    /// Where odometry pose (x, y) in `odom` is in the map, by hand: rotate by 0.5, add (3, 2).
    fn map_of(x: f64, y: f64) -> (f64, f64) {
        let (s, c) = 0.5_f64.sin_cos();
        (3.0 + c * x - s * y, 2.0 + s * x + c * y)
    }

    fn records_of(out: &[Output]) -> Vec<Record> {
        out.iter()
            .filter_map(|o| match o {
                Output::Samples(b) => Some(b.records.clone()),
                _ => None,
            })
            .flatten()
            .collect()
    }

    #[test]
    fn through_tf_records_hold_map_poses_and_a_map_goal_is_reached() {
        let mut t = tracker();
        let (gx, gy) = map_of(2.0, 0.0);
        let mut out = feed(&mut t, vec![goal_at(10.0, "map", gx, gy)]);
        for k in 0..=10 {
            out.extend(nav2_step(
                &mut t,
                10.0 + 0.1 * k as f64,
                0.2 * k as f64,
                0.0,
            ));
        }
        let r = reports(&out);
        assert_eq!(r.len(), 1, "{out:?}");
        assert_eq!(r[0].outcome, Outcome::Reached);
        let sources = r[0].sources.clone().unwrap();
        assert_eq!(sources.pose, PoseSource::Tf);
        assert_eq!(sources.map_frame, "map");
        assert_eq!(sources.base_frame, "base_footprint");
        let records = records_of(&out);
        // The run ends at the pose within 0.3 m of the goal (x = 1.8 in odom), at its record.
        assert_eq!(records.len(), r[0].records as usize);
        for (k, rec) in records.iter().enumerate() {
            let (x, y) = map_of(0.2 * k as f64, 0.0);
            assert!(
                (rec.x - x).abs() < 1e-9 && (rec.y - y).abs() < 1e-9,
                "{k}: {rec:?}"
            );
            assert!((rec.theta - 0.5).abs() < 1e-9);
            // d from the map field at the map pose (the wall at x = 0.05).
            assert!((rec.d.unwrap() - (x - 0.05)).abs() < 1e-4, "{rec:?}");
        }
    }

    #[test]
    fn the_odometry_alone_is_not_taken_for_a_map_pose() {
        let mut t = RunTracker::new(TrackerConfig {
            pose_source: PoseSource::Odom,
            ..TrackerConfig::new("bot", "dwa")
        })
        .unwrap();
        t.set_field(field());
        let mut out = feed(&mut t, vec![goal_at(10.0, "map", 5.0, 5.0)]);
        out.extend(nav2_step(&mut t, 10.0, 1.0, 0.0));
        out.extend(t.shutdown());
        let rec = records_of(&out)[0].clone();
        // As it is: (1, 0), not the map pose.
        assert_eq!((rec.x, rec.y), (1.0, 0.0));
        assert_eq!(
            reports(&out)[0].sources.clone().unwrap().pose,
            PoseSource::Odom
        );
    }

    #[test]
    fn a_goal_in_another_frame_is_brought_into_the_map_frame() {
        let mut t = tracker();
        feed(&mut t, vec![tf_at("map", "odom", 5.0, 3.0, 2.0, 0.5)]);
        // A goal 1 m ahead along odom's x axis, given in odom.
        feed(&mut t, vec![goal_at(5.0, "/odom", 1.0, 0.0)]);
        let goal = t.active().unwrap().goal;
        let (x, y) = map_of(1.0, 0.0);
        assert!(
            (goal.x - x).abs() < 1e-9 && (goal.y - y).abs() < 1e-9,
            "{goal:?}"
        );
        assert!((goal.theta - 0.5).abs() < 1e-9);
        // A goal in a frame TF does not know is refused.
        feed(&mut t, vec![goal_at(5.0, "elsewhere", 1.0, 0.0)]);
        assert_eq!(t.counters().rejected_messages["goal_pose"], 1);
    }

    #[test]
    fn without_the_transform_a_command_is_not_a_record() {
        let mut t = tracker();
        feed(
            &mut t,
            vec![
                goal_at(10.0, "map", 50.0, 50.0),
                odom_in("odom", 10.0, 1.0, 0.0, 0.1),
                cmd(),
            ],
        );
        // map -> odom came, but only up to 10 s: at 11 s it would be extrapolation.
        feed(
            &mut t,
            vec![
                tf_at("map", "odom", 10.0, 3.0, 2.0, 0.5),
                tf_at("odom", "base_footprint", 11.0, 1.0, 0.0, 0.0),
                odom_in("odom", 11.0, 1.0, 0.0, 0.1),
                cmd(),
            ],
        );
        let r = t.active().unwrap();
        assert_eq!(r.engine.rejected().no_transform, 2);
        assert_eq!(r.engine.records(), 0);
    }

    #[test]
    fn a_stale_pose_is_not_a_record() {
        let mut t = tracker();
        let stamped = |s: f64| Input::Command { stamp: Some(s) };
        feed(
            &mut t,
            vec![
                odom(10.0, 5.0, 5.0, 0.0),
                goal(15.0, 5.0),
                stamped(10.2),
                stamped(10.7),
            ],
        );
        let r = t.active().unwrap();
        assert_eq!(r.engine.records(), 1);
        assert_eq!(r.engine.rejected().stale_pose, 1);
    }

    /// Two episodes of an episodic simulator: the clock restarts and the robot respawns.
    fn episode(t: &mut RunTracker, t0: f64, goal_first: bool) -> Vec<Output> {
        let mut out = Vec::new();
        let g = goal_at(t0, "map", 7.0, 5.0);
        if goal_first {
            out.extend(feed(t, vec![g.clone()]));
        }
        out.extend(feed(t, vec![odom(t0, 5.0, 5.0, 0.0)]));
        if !goal_first {
            out.extend(feed(t, vec![g]));
        }
        for k in 1..=10 {
            let s = t0 + 0.1 * k as f64;
            out.extend(feed(
                t,
                vec![odom(s, 5.0 + 0.2 * k as f64, 5.0, 2.0), cmd()],
            ));
        }
        out
    }

    #[test]
    fn a_clock_reset_ends_the_run_and_the_next_episode_is_evaluated() {
        for goal_first in [true, false] {
            let mut t = tracker();
            // Episode 1 stops short of its goal (the simulator resets it at 100.5 s).
            let mut out = feed(
                &mut t,
                vec![goal_at(100.0, "map", 9.0, 5.0), odom(100.0, 5.0, 5.0, 0.0)],
            );
            for k in 1..=5 {
                out.extend(feed(
                    &mut t,
                    vec![
                        odom(100.0 + 0.1 * k as f64, 5.0 + 0.1 * k as f64, 5.0, 1.0),
                        cmd(),
                    ],
                ));
            }
            t.handle(Input::ComputeTime(0.5), String::new);
            // Episode 2 on a clock from 0 (its first messages at 0.05 s).
            out.extend(episode(&mut t, 0.05, goal_first));
            let r = reports(&out);
            assert_eq!(r.len(), 2, "goal first {goal_first}: {out:?}");
            assert_eq!(r[0].outcome, Outcome::Aborted);
            assert!(
                r[0].reason
                    .contains("clock went back from 100.500 s to 0.050 s"),
                "{}",
                r[0].reason
            );
            assert_eq!(r[0].records, 5);
            assert_eq!(r[1].outcome, Outcome::Reached, "goal first {goal_first}");
            assert_eq!(r[1].started_at, 0.05);
            // Poses of episode 2 only: records at x = 5.2 to 6.6 (the odometry at 6.8 is within
            // 0.3 m of the goal at 7), 0.7 s, v constant.
            assert_eq!(r[1].records, 8);
            assert!((r[1].metrics.travel_time.unwrap() - 0.7).abs() < 1e-9);
            assert_eq!(r[1].metrics.velocity_smoothness, Some(0.0));
            assert!(r[1].metrics.path_smoothness.unwrap() < 1e-12);
            // The compute time of the old clock was forgotten.
            assert_eq!(r[1].metrics.mean_planning_time, None);
            assert!(out.iter().any(|o| matches!(o, Output::ClockReset { .. })));
            assert_eq!(t.counters().clock_resets, 1);
        }
    }

    #[test]
    fn transforms_of_a_new_episode_that_come_first_start_its_clock() {
        let mut t = tracker();
        feed(&mut t, vec![goal_at(100.0, "map", 50.0, 50.0)]);
        for k in 0..5 {
            nav2_step(&mut t, 100.0 + 0.1 * k as f64, 0.1 * k as f64, 0.0);
        }
        assert_eq!(t.active().unwrap().engine.records(), 5);
        // The new episode's TF comes before its odometry: the run ends at its first transform,
        // and the new episode's transforms are kept, not taken for the old clock's.
        let out = nav2_step(&mut t, 0.2, 0.0, 0.0);
        assert!(reports(&out)[0].reason.contains("clock went back"));
        let pose = t.tf().lookup_planar("map", "base_footprint", 0.2).unwrap();
        assert!((pose.translation.x - 3.0).abs() < 1e-9, "{pose:?}");
        // Post-dated transforms do not move the clock: odometry 0.8 s behind them is fine.
        feed(
            &mut t,
            vec![
                tf_at("map", "odom", 1.0, 3.0, 2.0, 0.5),
                odom_in("odom", 0.25, 0.0, 0.0, 0.0),
            ],
        );
        assert_eq!(t.counters().clock_resets, 1);
    }

    #[test]
    fn messages_are_counted_by_topic_name() {
        let mut t = tracker();
        assert!(t.counters().messages().is_empty());
        for topic in [Topic::Odometry, Topic::Tf, Topic::Odometry, Topic::People] {
            t.count_message(topic);
        }
        t.count_message(Topic::Odometry);
        let expected: BTreeMap<String, u64> = [("odom", 3), ("people", 1), ("tf", 1)]
            .into_iter()
            .map(|(k, n)| (k.to_owned(), n))
            .collect();
        assert_eq!(t.counters().messages(), expected);
    }

    #[test]
    fn jitter_and_zero_stamped_goals_are_not_resets() {
        let mut t = tracker();
        feed(
            &mut t,
            vec![odom(100.0, 5.0, 5.0, 0.0), goal(15.0, 5.0), cmd()],
        );
        // 0.5 s back: jitter, refused as today.
        feed(&mut t, vec![odom(99.5, 5.0, 5.0, 0.0)]);
        assert_eq!(t.counters().rejected_messages["odom"], 1);
        // A goal stamped zero takes the odometry's time.
        let out = feed(&mut t, vec![goal(20.0, 5.0)]);
        assert!(!out.iter().any(|o| matches!(o, Output::ClockReset { .. })));
        assert_eq!(t.active().unwrap().started_at, 100.0);
        assert_eq!(t.counters().clock_resets, 0);
    }

    #[test]
    fn the_local_costmap_gives_d_at_the_pose_in_its_frame() {
        let mut t = RunTracker::new(TrackerConfig {
            distance_source: DistanceSource::LocalCostmap,
            ..TrackerConfig::new("bot", "dwa")
        })
        .unwrap();
        // A 4 m x 4 m window in odom around (1, 0), an obstacle cell whose centre is at
        // odom (2.05, 0.05): the robot at odom (1, 0) is sqrt(1.05² + 0.05²) from it.
        let geometry = GridGeometry {
            resolution: 0.1,
            width: 40,
            height: 40,
            origin: pose(-1.0, -2.0, 0.0),
        };
        let mut mask = vec![false; 1600];
        mask[20 * 40 + 30] = true;
        let field = Arc::new(DistanceField::from_mask(geometry, &mask));
        let mut out = feed(&mut t, vec![goal_at(10.0, "map", 50.0, 50.0)]);
        out.extend(nav2_step(&mut t, 10.0, 1.0, 0.0));
        assert_eq!(t.active().unwrap().engine.rejected().no_map, 1);
        t.handle(
            Input::Costmap {
                stamp: 10.0,
                frame: "odom".into(),
                grid: OccupancyGrid::new(geometry, vec![0; 1600]).unwrap(),
            },
            String::new,
        );
        t.set_costmap_field("odom", 10.0, field.clone());
        out.extend(nav2_step(&mut t, 10.1, 1.0, 0.0));
        out.extend(t.shutdown());
        let rec = records_of(&out)[0].clone();
        let want = field.sample(Point2::new(1.0, 0.0)).unwrap();
        assert!((want - 1.05_f64.hypot(0.05)).abs() < 0.02);
        assert_eq!(rec.d, Some(want));
        let sources = reports(&out)[0].sources.clone().unwrap();
        assert_eq!(sources.distance, DistanceSource::LocalCostmap);
        assert_eq!(sources.distance_frame, "odom");
    }

    /// A person of a test's people message: position, velocity.
    type Seen = ((f64, f64), (f64, f64));

    fn people_in(frame: &str, stamp: f64, people: &[Seen]) -> Input {
        Input::People {
            stamp,
            frame: frame.into(),
            people: people
                .iter()
                .map(|&((x, y), (vx, vy))| PersonSeen {
                    position: Point2::new(x, y),
                    velocity: nalgebra::Vector2::new(vx, vy),
                })
                .collect(),
        }
    }

    #[test]
    fn people_seen_through_a_rotated_frame_come_in_the_map_frame() {
        let mut t = tracker();
        // The tracker's frame: turned 90° left of the map's and moved by (3, 2).
        let half_pi = std::f64::consts::FRAC_PI_2;
        let mut out = feed(
            &mut t,
            vec![
                tf_at("map", "tracker", 9.5, 3.0, 2.0, half_pi),
                tf_at("map", "tracker", 10.5, 3.0, 2.0, half_pi),
                odom(10.0, 5.0, 5.0, 0.0),
                goal(15.0, 5.0),
                // Tracker (1, 0), walking at (0.5, 0): in the map (3, 3), walking at (0, 0.5).
                people_in(
                    "/tracker",
                    10.0,
                    &[((1.0, 0.0), (0.5, 0.0)), ((0.0, -2.0), (0.0, 0.0))],
                ),
                cmd(),
            ],
        );
        out.extend(t.shutdown());
        let rec = &records_of(&out)[0];
        assert_eq!(rec.people.len(), 2);
        let p = rec.people[0];
        for (got, want) in [(p.x, 3.0), (p.y, 3.0), (p.vx, 0.0), (p.vy, 0.5)] {
            assert!((got - want).abs() < 1e-12, "{p:?}");
        }
        // (0, -2) turned 90° left is (2, 0), moved: (5, 2).
        assert!((rec.people[1].x - 5.0).abs() < 1e-12 && (rec.people[1].y - 2.0).abs() < 1e-12);
        // The robot at (5, 5): the nearest centre is (3, 3), √8 m away; edge to edge
        // √8 - 0.25 - 0.3.
        let report = reports(&out)[0];
        let e = report.extra_metrics.min_person_distance.unwrap();
        assert!((e - (8f64.sqrt() - 0.55)).abs() < 1e-12, "{e}");
        assert_eq!(report.person_radius, Some(0.3));
    }

    #[test]
    fn people_older_than_the_pose_age_are_not_at_a_record_and_bad_ones_are_counted() {
        let mut t = tracker();
        let mut out = feed(
            &mut t,
            vec![
                odom(10.0, 5.0, 5.0, 0.0),
                goal(15.0, 5.0),
                people_in("map", 10.0, &[((6.0, 5.0), (0.0, 0.0))]),
                cmd(),
                // 0.4 s later: still fresh (the maximum pose age is 0.5 s).
                odom(10.4, 5.1, 5.0, 0.0),
                cmd(),
                // 0.6 s later: too old.
                odom(10.6, 5.2, 5.0, 0.0),
                cmd(),
                // A frame TF does not know, and more people than a message may hold: refused,
                // the latest people stay those of t = 10.
                people_in("elsewhere", 10.7, &[((6.0, 5.0), (0.0, 0.0))]),
                people_in(
                    "map",
                    10.7,
                    &vec![((6.0, 5.0), (0.0, 0.0)); fleet_proto::bounds::MAX_PEOPLE + 1],
                ),
                // A stamp of zero is the clock's latest reading: fresh.
                people_in("map", 0.0, &[((5.3, 6.0), (0.0, 0.0))]),
                odom(10.8, 5.3, 5.0, 0.0),
                cmd(),
            ],
        );
        out.extend(t.shutdown());
        let people: Vec<usize> = records_of(&out).iter().map(|r| r.people.len()).collect();
        assert_eq!(people, [1, 1, 0, 1]);
        let report = reports(&out)[0];
        assert_eq!(report.rejected_messages.get("people"), Some(&2));
        // Seen at three records, centres 1, 0.9 and 1 m away: the nearest edge at t = 10.4,
        // 0.9 - 0.55 (at t = 10.6, 0.8 m away, the people were too old to count).
        let e = report.extra_metrics.min_person_distance.unwrap();
        assert!((e - 0.35).abs() < 1e-12, "{e}");
    }

    #[test]
    fn a_clock_reset_forgets_the_people_and_far_people_are_refused() {
        let mut t = tracker();
        let mut out = feed(
            &mut t,
            vec![
                odom(10.0, 5.0, 5.0, 0.0),
                goal(15.0, 5.0),
                people_in("map", 10.0, &[((6.0, 5.0), (0.0, 0.0))]),
                cmd(),
                // A person beyond the coordinates a record may hold: the message is refused.
                people_in("map", 10.1, &[((2e7, 5.0), (0.0, 0.0))]),
                odom(10.2, 5.1, 5.0, 0.0),
                cmd(),
                // The clock restarts at 9 s: a new episode. At 9.8 s of the new clock, the
                // people of the old one (stamped 10 s) would be 0.2 s away by coincidence:
                // they are forgotten.
                odom(9.0, 5.0, 5.0, 0.0),
                goal(15.0, 5.0),
                odom(9.8, 5.0, 5.0, 0.0),
                cmd(),
            ],
        );
        out.extend(t.shutdown());
        let people: Vec<usize> = records_of(&out).iter().map(|r| r.people.len()).collect();
        assert_eq!(people, [1, 1, 0]);
        let report = reports(&out)[0];
        assert_eq!(report.rejected_messages.get("people"), Some(&1));
    }

    #[test]
    fn batches_of_records_with_many_people_stay_within_the_batch_bound() {
        let mut t = tracker();
        let crowd: Vec<Seen> = (0..fleet_proto::bounds::MAX_PEOPLE)
            .map(|k| {
                (
                    (1.0 / 3.0 + k as f64 / 7.0, -1.0 / 7.0),
                    (-1.0 / 3.0, 2.0 / 3.0),
                )
            })
            .collect();
        let mut inputs = vec![odom(10.0, 5.0, 5.0, 0.0), goal(15.0, 5.0)];
        for k in 0..256 {
            let at = 10.0 + k as f64 * 0.01;
            inputs.push(odom(
                at,
                5.0 + 1.0 / 3.0 + k as f64 * 1e-3,
                5.0 - 1.0 / 7.0,
                0.1,
            ));
            inputs.push(people_in("map", at, &crowd));
            inputs.push(cmd());
        }
        let out = feed(&mut t, inputs);
        assert!(!out.iter().any(|o| matches!(o, Output::Samples(_))));
        let batch = t.take_batch().expect("a batch");
        let bytes = serde_json::to_vec(&batch).unwrap().len();
        assert!(batch.records.len() < 256, "{}", batch.records.len());
        assert!(
            bytes <= fleet_proto::bounds::MAX_BATCH_BYTES,
            "{bytes} bytes"
        );
        // Each record's estimate is at least what it takes.
        for r in &batch.records {
            assert!(serde_json::to_vec(r).unwrap().len() <= record_bytes(r));
        }
        assert_eq!(fleet_proto::bounds::check_batch(&batch), Ok(()));
    }

    #[test]
    fn the_scan_gives_the_nearest_beam_from_the_base() {
        let mut t = RunTracker::new(TrackerConfig {
            distance_source: DistanceSource::Scan,
            ..TrackerConfig::new("bot", "dwa")
        })
        .unwrap();
        // The laser 0.2 m ahead of the base, turned 90° left.
        feed(
            &mut t,
            vec![Input::Transforms {
                is_static: true,
                transforms: vec![StampedTransform {
                    parent: "base_footprint".into(),
                    child: "base_scan".into(),
                    stamp: 0.0,
                    transform: crate::tf::Transform3::from_parts(
                        nalgebra::Translation3::new(0.2, 0.0, 0.0),
                        crate::tf::yaw_rotation(std::f64::consts::FRAC_PI_2),
                    ),
                }],
            }],
        );
        let mut out = feed(&mut t, vec![odom(10.0, 5.0, 5.0, 0.0), goal(15.0, 5.0)]);
        // Beams at laser (1, 0) -> base (0.2, 1): 1.0198 m; laser (0, 1.5) -> base (-1.3, 0).
        let scan = Input::Scan {
            stamp: 10.0,
            frame: "base_scan".into(),
            points: vec![Point2::new(1.0, 0.0), Point2::new(0.0, 1.5)],
        };
        out.extend(feed(&mut t, vec![scan, cmd()]));
        out.extend(t.shutdown());
        let rec = records_of(&out)[0].clone();
        assert!(
            (rec.d.unwrap() - 0.2_f64.hypot(1.0)).abs() < 1e-12,
            "{rec:?}"
        );
        assert_eq!(
            reports(&out)[0].sources.clone().unwrap().distance_frame,
            "base_scan"
        );
    }

    #[test]
    fn a_pose_topic_gives_the_pose() {
        let mut t = RunTracker::new(TrackerConfig {
            pose_source: PoseSource::Topic,
            ..TrackerConfig::new("bot", "dwa")
        })
        .unwrap();
        t.set_field(field());
        let estimate = Input::PoseEstimate {
            stamp: 10.0,
            frame: "map".into(),
            pose: pose(4.0, 6.0, 1.0),
        };
        let mut out = feed(
            &mut t,
            vec![
                odom_in("odom", 10.0, 0.0, 0.0, 0.3),
                estimate,
                goal(15.0, 5.0),
                cmd(),
            ],
        );
        out.extend(t.shutdown());
        let rec = records_of(&out)[0].clone();
        assert_eq!((rec.x, rec.y, rec.v), (4.0, 6.0, 0.3));
        assert!((rec.theta - 1.0).abs() < 1e-12);
    }

    #[test]
    fn transforms_of_a_new_clock_replace_those_of_the_old_one() {
        let mut t = tracker();
        for k in 0..20 {
            feed(
                &mut t,
                vec![tf_at("map", "odom", 100.0 + k as f64, 3.0, 2.0, 0.5)],
            );
        }
        // The clock restarts (odometry at 1 s), then TF of the new clock arrives.
        feed(
            &mut t,
            vec![odom(119.0, 0.0, 0.0, 0.0), odom(1.0, 0.0, 0.0, 0.0)],
        );
        feed(&mut t, vec![tf_at("map", "odom", 1.0, 1.0, 0.0, 0.0)]);
        assert!(t.tf().lookup("map", "odom", 1.0).is_ok());
    }

    #[test]
    fn settings_are_checked() {
        let bad = TrackerConfig {
            goal_tolerance: 0.0,
            ..TrackerConfig::new("bot", "dwa")
        };
        assert!(RunTracker::new(bad).is_err());
        let bad = TrackerConfig {
            d_safe: f64::NAN,
            ..TrackerConfig::new("bot", "dwa")
        };
        assert!(RunTracker::new(bad).is_err());
    }
}
