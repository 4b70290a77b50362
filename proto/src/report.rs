//! What an agent publishes about a robot's runs, and what the aggregator answers: run reports,
//! live records in batches, acknowledgements, run events and the agent's status.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::metrics::{ExtraMetrics, Metrics};

/// How a run ended.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    /// The robot came within the goal tolerance of the goal.
    Reached,
    /// The distance to the closest obstacle fell below the robot's radius.
    Collided,
    /// The run lasted longer than the run timeout.
    Timeout,
    /// The run was cut short: a run event, a new goal, or the agent shutting down.
    Aborted,
}

impl Outcome {
    /// The four outcomes, in report order.
    pub const ALL: [Outcome; 4] = [
        Outcome::Reached,
        Outcome::Collided,
        Outcome::Timeout,
        Outcome::Aborted,
    ];

    /// The name in reports and query parameters.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Reached => "reached",
            Outcome::Collided => "collided",
            Outcome::Timeout => "timeout",
            Outcome::Aborted => "aborted",
        }
    }

    /// The outcome called `name`, if any.
    pub fn from_name(name: &str) -> Option<Outcome> {
        Outcome::ALL.into_iter().find(|o| o.name() == name)
    }
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A pose in the map frame: metres and radians.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Pose2D {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

/// Records rejected by the metrics engine, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RejectionCounts {
    /// A field was NaN or infinite.
    pub non_finite: u64,
    /// A distance or compute time was negative: counted by earlier agents; a negative
    /// `d` is now a signed distance, kept, and this stays 0.
    #[serde(default)]
    pub negative: u64,
    /// The time was not after the previous accepted record's.
    pub time_not_increasing: u64,
    /// The command came before any map, costmap or scan (live agent): there was no distance
    /// to evaluate.
    #[serde(default)]
    pub no_map: u64,
    /// The command came before any odometry (live agent): there was no pose.
    #[serde(default)]
    pub no_odometry: u64,
    /// The pose in the map frame (or in the costmap's frame) could not be looked up through
    /// TF at the pose's stamp: a frame missing, or the stamp outside the transforms received.
    #[serde(default)]
    pub no_transform: u64,
    /// The pose was older than the maximum pose age at the command's time.
    #[serde(default)]
    pub stale_pose: u64,
}

impl RejectionCounts {
    /// All rejected records.
    pub fn total(&self) -> u64 {
        self.non_finite
            + self.negative
            + self.time_not_increasing
            + self.no_map
            + self.no_odometry
            + self.no_transform
            + self.stale_pose
    }
}

/// Where a run's poses come from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum PoseSource {
    /// The odometry as it is when its frame is the map frame, else through TF (a setting
    /// only: reports say which of the two a run used).
    #[default]
    Auto,
    /// The odometry's pose as it is.
    Odom,
    /// The odometry's child frame looked up in the map frame through TF.
    Tf,
    /// A localization's pose topic (`geometry_msgs/PoseWithCovarianceStamped`).
    Topic,
}

/// Where a run's distances to the closest obstacle come from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum DistanceSource {
    /// The static map (`<ns>/map` or `--map`).
    #[default]
    Map,
    /// nav2's rolling local costmap: lethal cells are obstacles.
    LocalCostmap,
    /// The laser scan: the nearest valid beam's end, from the robot's base.
    Scan,
}

impl PoseSource {
    pub fn name(self) -> &'static str {
        match self {
            PoseSource::Auto => "auto",
            PoseSource::Odom => "odom",
            PoseSource::Tf => "tf",
            PoseSource::Topic => "topic",
        }
    }
}

impl DistanceSource {
    pub fn name(self) -> &'static str {
        match self {
            DistanceSource::Map => "map",
            DistanceSource::LocalCostmap => "local-costmap",
            DistanceSource::Scan => "scan",
        }
    }
}

impl std::fmt::Display for PoseSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::fmt::Display for DistanceSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for PoseSource {
    type Err = String;

    fn from_str(s: &str) -> Result<PoseSource, String> {
        [
            PoseSource::Auto,
            PoseSource::Odom,
            PoseSource::Tf,
            PoseSource::Topic,
        ]
        .into_iter()
        .find(|p| p.name() == s)
        .ok_or_else(|| format!("unknown pose source {s:?}: expected auto, odom, tf or topic"))
    }
}

impl std::str::FromStr for DistanceSource {
    type Err = String;

    fn from_str(s: &str) -> Result<DistanceSource, String> {
        [
            DistanceSource::Map,
            DistanceSource::LocalCostmap,
            DistanceSource::Scan,
        ]
        .into_iter()
        .find(|d| d.name() == s)
        .ok_or_else(|| {
            format!("unknown distance source {s:?}: expected map, local-costmap or scan")
        })
    }
}

/// Where a run's records came from: the pose and distance sources and their frames.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RunSources {
    /// `odom`, `tf` or `topic` (what `auto` resolved to at the run's first record).
    pub pose: PoseSource,
    pub distance: DistanceSource,
    /// The frame of the poses in the records (the map frame).
    pub map_frame: String,
    /// The robot's frame whose pose the records hold (the odometry's child frame), or the
    /// pose topic's frame.
    pub base_frame: String,
    /// The frame `d` was measured in: the map frame, the costmap's, or the laser's.
    pub distance_frame: String,
    /// The topic whose commands are the records: `cmd_vel`, or `cmd_vel_nav` (nav2's
    /// controller before its velocity smoother, preferred once seen). Absent from earlier
    /// agents.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub commands: Option<String>,
}

/// What began and ended a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunsFrom {
    /// A goal of nav2's `navigate_to_pose` or `navigate_through_poses` action: the run began
    /// when the goal was accepted and ended on its terminal status (see [`Nav2Run`]).
    Action,
    /// A `geometry_msgs/PoseStamped` on the goal topic (`goal_pose`): the agent's own rules
    /// ended the run (goal tolerance, contact, run timeout).
    GoalTopic,
}

impl RunsFrom {
    pub fn name(self) -> &'static str {
        match self {
            RunsFrom::Action => "action",
            RunsFrom::GoalTopic => "goal_topic",
        }
    }
}

/// Where a run's goal pose came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum GoalSource {
    /// The goal topic (`goal_pose`), brought into the map frame.
    GoalTopic,
    /// The last pose of the newest global plan (`plan`) of the run, in the map frame.
    Plan,
    /// None was seen; nav2 said the goal succeeded, so the robot's last pose is taken.
    EndPose,
    /// None was seen: `goal` is the robot's first pose and means nothing; the reference path
    /// and the metrics that need it are undefined.
    Unknown,
}

/// nav2's side of a run that its action drove.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Nav2Run {
    /// `navigate_to_pose` or `navigate_through_poses`.
    pub action: String,
    /// The goal's id (`unique_identifier_msgs/UUID`), as `8-4-4-4-12` hexadecimal digits.
    pub goal_id: String,
    /// The goal's terminal status as nav2 published it (`succeeded`, `aborted`, `canceled`),
    /// or `preempted` when a new goal replaced it; absent when the run ended otherwise (a
    /// clock reset, the silence or run timeout, the agent stopping).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub status: Option<String>,
    /// The last feedback's `number_of_recoveries`, `distance_remaining` (metres) and
    /// `navigation_time` (seconds); absent when no feedback came.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recoveries: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_remaining: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub navigation_time: Option<f64>,
}

/// How a run's contacts (`collisions`) were counted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ContactCounting {
    /// `distance`: records whose `d` is below the robot's radius by more than `tolerance`;
    /// `contact_topic`: the robot's contact sensor (`--contact-topic`).
    pub source: String,
    /// The distance source's own uncertainty, metres: half a cell's diagonal for a grid (the
    /// map's or the costmap's), 0 for a laser. A distance contact is one beyond it.
    pub tolerance: f64,
}

/// The report of one finished run, published once on
/// `<prefix>/robots/<robot>/runs/<run_id>/report`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunReport {
    pub robot: String,
    pub planner: String,
    /// Unique across robots and restarts of the agent.
    pub run_id: String,
    /// The map the robot drove on, as the agent was told (`--map-name`); `null` if unknown.
    pub map: Option<String>,
    /// The robot's pose at the first record of the run; `null` if the run has no record.
    pub start: Option<Pose2D>,
    pub goal: Pose2D,
    pub outcome: Outcome,
    /// Why the run ended, in words (`"within 0.3 m of the goal"`, `"new goal"`, ...).
    pub reason: String,
    /// Robot clock (ROS time, seconds since the Unix epoch) when the goal arrived.
    pub started_at: f64,
    /// Robot clock when the run ended.
    pub ended_at: f64,
    /// Records used by the metrics (N).
    pub records: u64,
    /// Records the metrics engine refused, in all.
    pub rejected_records: u64,
    /// Records refused, by reason.
    pub rejections: RejectionCounts,
    /// Messages refused during the run (malformed CDR, absurd grids, ...), by topic.
    #[serde(default)]
    pub rejected_messages: BTreeMap<String, u64>,
    /// Live records not published (congestion), counted; the metrics still include them.
    #[serde(default)]
    pub samples_dropped: u64,
    /// The safety distance the metrics were computed with, metres.
    pub d_safe: f64,
    pub metrics: Metrics,
    /// The agent that wrote the report (`fleet-agent <version>`).
    #[serde(default)]
    pub agent: String,
    /// Where the records' poses and distances came from; `null` in reports of agents that
    /// did not say (they took the odometry and the static map).
    #[serde(default)]
    pub sources: Option<RunSources>,
    /// The task the run drove (`office02/1`), from the robot's run event; `null` when the
    /// robot did not say (older reports too): task unknown.
    #[serde(default)]
    pub task: Option<String>,
    /// The seed of the run's scenario, from the robot's run event; `null` if not said.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Labels of the run: the agent's `--label`s and the run event's (which win on a key).
    #[serde(default)]
    pub labels: BTreeMap<String, String>,
    /// The metrics beside the six of MRPB (`docs/metrics.md`); all `null` in older reports.
    #[serde(default)]
    pub extra_metrics: ExtraMetrics,
    /// Length of the shortest collision-free path on the map grid from the run's start to its
    /// goal for the robot's radius, metres; `null` without a map or without such a path.
    #[serde(default)]
    pub reference_length: Option<f64>,
    /// The robot's radius the run was evaluated with (contacts, the reference path), m.
    #[serde(default)]
    pub robot_radius: Option<f64>,
    /// The speed the BARN-style score's optimal time is taken at, m/s.
    #[serde(default)]
    pub reference_speed: Option<f64>,
    /// The people's radius the social metrics were computed with (`--person-radius`), m;
    /// absent from reports of earlier agents.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub person_radius: Option<f64>,
    /// Why `reference_length` (and so `path_efficiency` and `barn_score`) is `null` although
    /// the run had a map and a start: the search did not end in the agent's time bound, or
    /// the agent stopped before it ended. Absent otherwise (and in older reports).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_unavailable: Option<String>,
    /// What began and ended the run (absent in reports of earlier agents: `goal_topic`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub runs_from: Option<RunsFrom>,
    /// Where `goal` came from (absent in reports of earlier agents: `goal_topic`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_source: Option<GoalSource>,
    /// nav2's side of the run, for a run its action drove.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nav2: Option<Nav2Run>,
    /// How `collisions` was counted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contacts: Option<ContactCounting>,
    /// The agent's wall-clock time (UTC, seconds since the Unix epoch) when the run began and
    /// ended; `started_at` and `ended_at` are the robot's clock, which a simulator resets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub started_wall: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ended_wall: Option<f64>,
    /// Live records of the run that the agent did not keep in its spool, beyond its bounds
    /// (100 000 a run, 1 000 000 in all): an aggregator that was not listening during the run
    /// gets the report without them. Absent when it kept them all (and from earlier agents).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub records_not_spooled: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

impl RunReport {
    /// When the run began, for `since` filters and for ordering runs: the agent's wall clock
    /// (`started_wall`) when the report has it, else the robot's clock (`started_at`; reports
    /// of earlier agents). A simulator restarts the robot's clock at each episode; the wall
    /// clock goes on.
    pub fn began(&self) -> f64 {
        self.started_wall.unwrap_or(self.started_at)
    }

    /// The run's task, or `"unknown"` when the report does not say.
    pub fn task_or_unknown(&self) -> &str {
        self.task.as_deref().unwrap_or(UNKNOWN_TASK)
    }

    /// A builder of a report of `robot`'s run `run_id` with `planner`: what tests, examples
    /// and other producers of reports start from. Unset fields are empty: no map, no start,
    /// the goal at the origin, `reached`, no reason, times 0, no record, no metric, no
    /// rejection, `d_safe` 0.5 m, no agent, no sources.
    ///
    /// ```
    /// use fleet_proto::metrics::Metrics;
    /// use fleet_proto::report::{Outcome, RunReport};
    ///
    /// let report = RunReport::builder("bot1", "run-1", "dwa")
    ///     .map("office02")
    ///     .outcome(Outcome::Collided)
    ///     .times(100.0, 112.5)
    ///     .metrics(Metrics { travel_time: Some(12.5), ..Metrics::default() })
    ///     .build();
    /// assert_eq!(report.ended_at - report.started_at, 12.5);
    /// assert_eq!(report.outcome, Outcome::Collided);
    /// ```
    pub fn builder(
        robot: impl Into<String>,
        run_id: impl Into<String>,
        planner: impl Into<String>,
    ) -> RunReportBuilder {
        RunReportBuilder(RunReport {
            robot: robot.into(),
            planner: planner.into(),
            run_id: run_id.into(),
            map: None,
            start: None,
            goal: Pose2D::default(),
            outcome: Outcome::Reached,
            reason: String::new(),
            started_at: 0.0,
            ended_at: 0.0,
            records: 0,
            rejected_records: 0,
            rejections: RejectionCounts::default(),
            rejected_messages: BTreeMap::new(),
            samples_dropped: 0,
            d_safe: 0.5,
            metrics: Metrics::default(),
            agent: String::new(),
            sources: None,
            task: None,
            seed: None,
            labels: BTreeMap::new(),
            extra_metrics: ExtraMetrics::default(),
            reference_length: None,
            robot_radius: None,
            reference_speed: None,
            person_radius: None,
            reference_unavailable: None,
            runs_from: None,
            goal_source: None,
            nav2: None,
            contacts: None,
            started_wall: None,
            ended_wall: None,
            records_not_spooled: 0,
        })
    }
}

/// Builds a [`RunReport`] field by field (see [`RunReport::builder`]).
#[derive(Debug, Clone, PartialEq)]
#[must_use]
pub struct RunReportBuilder(RunReport);

impl RunReportBuilder {
    pub fn map(mut self, map: impl Into<String>) -> Self {
        self.0.map = Some(map.into());
        self
    }

    pub fn start(mut self, start: Pose2D) -> Self {
        self.0.start = Some(start);
        self
    }

    pub fn goal(mut self, goal: Pose2D) -> Self {
        self.0.goal = goal;
        self
    }

    pub fn outcome(mut self, outcome: Outcome) -> Self {
        self.0.outcome = outcome;
        self
    }

    pub fn reason(mut self, reason: impl Into<String>) -> Self {
        self.0.reason = reason.into();
        self
    }

    /// When the run started and ended, on the robot's clock.
    pub fn times(mut self, started_at: f64, ended_at: f64) -> Self {
        self.0.started_at = started_at;
        self.0.ended_at = ended_at;
        self
    }

    pub fn records(mut self, records: u64) -> Self {
        self.0.records = records;
        self
    }

    /// Records refused, by reason; `rejected_records` is their total.
    pub fn rejections(mut self, rejections: RejectionCounts) -> Self {
        self.0.rejected_records = rejections.total();
        self.0.rejections = rejections;
        self
    }

    /// Messages refused during the run, `count` of `topic`.
    pub fn rejected_messages(mut self, topic: impl Into<String>, count: u64) -> Self {
        self.0.rejected_messages.insert(topic.into(), count);
        self
    }

    pub fn samples_dropped(mut self, dropped: u64) -> Self {
        self.0.samples_dropped = dropped;
        self
    }

    pub fn d_safe(mut self, d_safe: f64) -> Self {
        self.0.d_safe = d_safe;
        self
    }

    pub fn metrics(mut self, metrics: Metrics) -> Self {
        self.0.metrics = metrics;
        self
    }

    pub fn agent(mut self, agent: impl Into<String>) -> Self {
        self.0.agent = agent.into();
        self
    }

    pub fn sources(mut self, sources: RunSources) -> Self {
        self.0.sources = Some(sources);
        self
    }

    pub fn task(mut self, task: impl Into<String>) -> Self {
        self.0.task = Some(task.into());
        self
    }

    pub fn seed(mut self, seed: u64) -> Self {
        self.0.seed = Some(seed);
        self
    }

    pub fn label(mut self, key: impl Into<String>, value: impl Into<String>) -> Self {
        self.0.labels.insert(key.into(), value.into());
        self
    }

    pub fn extra_metrics(mut self, extra: ExtraMetrics) -> Self {
        self.0.extra_metrics = extra;
        self
    }

    pub fn reference_length(mut self, length: f64) -> Self {
        self.0.reference_length = Some(length);
        self
    }

    pub fn build(self) -> RunReport {
        self.0
    }
}

/// One local-planning call of a run: the robot's state when a velocity command was issued,
/// the fields of an MRPB log line. The metrics engine takes it, the agent publishes it live
/// (in a [`SampleBatch`]) and the archive keeps it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Record {
    /// Time of the call, seconds; strictly increasing within a run.
    pub t: f64,
    /// Position in the map frame, metres.
    pub x: f64,
    pub y: f64,
    /// Heading in the map frame, radians.
    pub theta: f64,
    /// Measured linear velocity, m/s.
    pub v: f64,
    /// Measured angular velocity, rad/s.
    pub omega: f64,
    /// Distance to the closest obstacle, metres; `null` when the map has no obstacle at all
    /// (the distance is unbounded).
    pub d: Option<f64>,
    /// Planner compute time of this call, seconds; `null` when there is no planner timing.
    pub c: Option<f64>,
    /// The people around the robot at this call, in the map frame: those of the latest
    /// people message, if its stamp is within the maximum pose age of this record's time (see `docs/metrics.md`, "People").
    /// Absent (empty) when no person was seen, and in records of earlier agents.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub people: Vec<Person>,
}

/// A person at a record: position and velocity in the map frame, from the robot's people
/// tracker (`people_msgs/msg/People`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Person {
    /// Position, metres.
    pub x: f64,
    pub y: f64,
    /// Velocity, m/s.
    pub vx: f64,
    pub vy: f64,
}

/// Live records of a run in progress, published a few times a second on
/// `<prefix>/robots/<robot>/runs/<run_id>/samples`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SampleBatch {
    pub robot: String,
    pub run_id: String,
    /// The map the run is on, when the agent knows it (absent from older agents).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<String>,
    /// 0, 1, 2, ... per run: a gap means a batch was lost on the way.
    pub seq: u64,
    pub records: Vec<Record>,
    /// Records of this run not published so far because of congestion.
    pub dropped: u64,
    /// The agent's wall clock (UTC, Unix seconds) minus the robot's clock at the batch's
    /// newest record: a record's wall-clock time is `t + wall_offset`. The archive orders
    /// records by it, so that runs of a simulator that restarts its clock do not overlap.
    /// Absent from older agents.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall_offset: Option<f64>,
}

/// An aggregator's acknowledgement of a report, put on
/// `<prefix>/robots/<robot>/runs/<run_id>/ack` once the report is safely archived. The agent
/// then removes the report from its spool.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Ack {
    pub robot: String,
    pub run_id: String,
    /// The acknowledging aggregator's name.
    pub aggregator: String,
}

/// The task of a report that does not say.
pub const UNKNOWN_TASK: &str = "unknown";

/// A run event from the robot's own stack, on `<ns>/fleet/run_event` (JSON):
/// `{"event": "end", "outcome": "reached"}` ends the active run with that outcome;
/// `{"event": "start", "task": "office02/1", "seed": 7, "labels": {"stack": "humble"}}`
/// names the task of the run its goal starts (sent before the goal, or just after it, before
/// the run's first record).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub struct RunEvent {
    pub event: RunEventKind,
    #[serde(default)]
    pub outcome: Option<Outcome>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub labels: BTreeMap<String, String>,
}

/// What a [`RunEvent`] says: `start` or `end` on the wire. Any other name is refused when
/// the event is decoded (a malformed message).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum RunEventKind {
    /// Names the task, seed and labels of a run.
    Start,
    /// Ends the active run with its outcome.
    End,
    /// No kind (an event built in code, never one read from the wire: it neither
    /// serialises nor deserialises); what an unknown name becomes in [`RunEventKind::from`].
    #[default]
    #[serde(skip)]
    Unknown,
}

impl RunEventKind {
    /// The name on the wire (`unknown` for [`RunEventKind::Unknown`], which is never sent).
    pub fn as_str(&self) -> &'static str {
        match self {
            RunEventKind::Start => "start",
            RunEventKind::End => "end",
            RunEventKind::Unknown => "unknown",
        }
    }
}

impl From<&str> for RunEventKind {
    /// The kind named `name`; [`RunEventKind::Unknown`] for any other name.
    fn from(name: &str) -> RunEventKind {
        match name {
            "start" => RunEventKind::Start,
            "end" => RunEventKind::End,
            _ => RunEventKind::Unknown,
        }
    }
}

/// The agent's periodic status, on `<prefix>/robots/<robot>/status`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct AgentStatus {
    pub robot: String,
    pub planner: String,
    /// The run in progress, if any.
    pub active_run: Option<String>,
    /// Reports waiting in the spool for an acknowledgement.
    pub spooled_reports: u64,
    /// Whether a distance field is ready (from a received grid or a static map).
    #[serde(default)]
    pub has_map: bool,
    /// Messages received, by topic.
    pub messages: BTreeMap<String, u64>,
    /// Messages refused, by topic.
    pub rejected_messages: BTreeMap<String, u64>,
    /// Live records not published because of congestion, since the agent started.
    pub samples_dropped: u64,
    /// Messages dropped because the agent's input queue was full, since it started.
    pub queue_overflows: u64,
    /// Where the agent takes poses and distances from, with the frames it resolved so far
    /// (`null` from agents that did not say).
    #[serde(default)]
    pub sources: Option<RunSources>,
    /// Robot clock resets seen (a simulator starting a new episode), since it started.
    #[serde(default)]
    pub clock_resets: u64,
    /// What begins runs now: `action` (nav2's) or `goal_topic` (absent from earlier agents).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub runs_from: Option<RunsFrom>,
    /// Seconds since the robot's last message, on the agent's clock (absent before any).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub silent_for: Option<f64>,
    /// Entries of nav2's goal status arrays not read because an array held more than the
    /// agent reads of one (256), since it started.
    #[serde(default)]
    pub ignored_goal_statuses: u64,
}

#[cfg(test)]
mod run_event_tests {
    use super::*;

    #[test]
    fn run_events_keep_their_json_and_unknown_kinds_are_refused() {
        let end: RunEvent = serde_json::from_str(r#"{"event": "end", "outcome": "reached"}"#)
            .expect("an end event");
        assert_eq!(end.event, RunEventKind::End);
        assert_eq!(end.outcome, Some(Outcome::Reached));
        assert_eq!(
            serde_json::to_string(&end).unwrap(),
            r#"{"event":"end","outcome":"reached"}"#
        );
        let start: RunEvent =
            serde_json::from_str(r#"{"event": "start", "task": "office02/1"}"#).unwrap();
        assert_eq!(start.event, RunEventKind::Start);
        assert!(serde_json::from_str::<RunEvent>(r#"{"event": "pause"}"#).is_err());
        assert!(serde_json::from_str::<RunEvent>(r#"{"event": "unknown"}"#).is_err());
        assert!(serde_json::from_str::<RunEvent>(r#"{"outcome": "reached"}"#).is_err());
        assert_eq!(RunEventKind::from("pause"), RunEventKind::Unknown);
        assert_eq!(RunEventKind::from("start").as_str(), "start");
        let schema = serde_json::to_string(&crate::schema::schema_of::<RunEvent>()).unwrap();
        assert!(
            schema.contains("\"start\"") && schema.contains("\"end\""),
            "{schema}"
        );
        assert!(!schema.contains("\"unknown\""), "{schema}");
    }
}
