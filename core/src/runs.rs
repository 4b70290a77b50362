//! Run segmentation and record pairing for one robot: the sans-IO heart of the live agent.
//!
//! The [`RunTracker`] is fed the robot's decoded messages in the order they arrived and
//! answers with what to publish. A goal starts a run; each velocity command while a run is
//! active is one record, paired with the latest odometry (pose and measured velocity), the
//! latest distance field (`d` at the pose) and the latest compute time (`c`, used once). A run
//! ends `reached` (within the goal tolerance of the goal), `collided` (`d` below the robot
//! radius), `timeout` (longer than the run timeout on the robot's clock) or `aborted` (a run
//! event, a new goal, or [`RunTracker::shutdown`]).
//!
//! The record's time is the TwistStamped stamp when there is one, else the odometry stamp.
//! Time is the robot's clock throughout: the tracker reads no clock of its own.

use std::collections::BTreeMap;
use std::sync::Arc;

use fleet_proto::report::{Outcome, Pose2D, RunEvent, RunReport, SampleBatch};
use serde::{Deserialize, Serialize};

use crate::distance::DistanceField;
use crate::geometry::{self, Point2, Pose2};
use crate::metrics::{MetricsEngine, Record, Rejection, SettingsError};
use crate::topics::{Input, Topic};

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
}

impl TrackerConfig {
    /// Defaults for the robot and planner named: d_safe 0.5 m, goal tolerance 0.3 m, robot
    /// radius 0.25 m (a Pioneer 3-DX, which the MRPB maps are sized for), timeout 300 s.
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
        }
    }
}

/// Why a tracker's settings were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackerError {
    #[error(transparent)]
    Settings(#[from] SettingsError),
    #[error("{name} must be a finite number above 0, got {value}")]
    Positive { name: &'static str, value: f64 },
}

/// The latest odometry.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Odom {
    stamp: f64,
    pose: Pose2,
    v: f64,
    omega: f64,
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
}

impl ActiveRun {
    /// The report of this run, ended now with `outcome`.
    pub fn into_report(self, outcome: Outcome, reason: impl Into<String>) -> RunReport {
        let rejections = self.engine.rejected();
        RunReport {
            robot: self.robot,
            planner: self.planner,
            run_id: self.run_id,
            map: self.map,
            start: self.start,
            goal: self.goal,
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
            metrics: self.engine.metrics(),
            agent: concat!("fleet-agent ", env!("CARGO_PKG_VERSION")).to_owned(),
        }
    }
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
}

/// Counters of what the tracker saw, for the agent's status.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counters {
    pub messages: BTreeMap<String, u64>,
    pub rejected_messages: BTreeMap<String, u64>,
}

/// Pairs one robot's messages into records and cuts them into runs.
pub struct RunTracker {
    config: TrackerConfig,
    odom: Option<Odom>,
    compute_time: Option<f64>,
    field: Option<Arc<DistanceField>>,
    run: Option<ActiveRun>,
    pending: Vec<Record>,
    counters: Counters,
}

impl RunTracker {
    /// A tracker with `config`, checked.
    pub fn new(config: TrackerConfig) -> Result<RunTracker, TrackerError> {
        MetricsEngine::new(config.d_safe)?;
        for (name, value) in [
            ("goal tolerance", config.goal_tolerance),
            ("robot radius", config.robot_radius),
            ("run timeout", config.run_timeout),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(TrackerError::Positive { name, value });
            }
        }
        Ok(RunTracker {
            config,
            odom: None,
            compute_time: None,
            field: None,
            run: None,
            pending: Vec::new(),
            counters: Counters::default(),
        })
    }

    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// The run in progress, if any.
    pub fn active(&self) -> Option<&ActiveRun> {
        self.run.as_ref()
    }

    /// What the tracker has seen so far.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Installs the distance field of the latest grid; records from now on use it.
    pub fn set_field(&mut self, field: Arc<DistanceField>) {
        self.field = Some(field);
    }

    /// Whether a distance field is installed.
    pub fn has_field(&self) -> bool {
        self.field.is_some()
    }

    /// Counts a message of `topic` that arrived.
    pub fn count_message(&mut self, topic: Topic) {
        *self
            .counters
            .messages
            .entry(topic.name().to_owned())
            .or_default() += 1;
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

    /// Feeds one decoded message (a [`Input::Map`] is the caller's: it builds the field off the
    /// record path and calls [`set_field`](Self::set_field)). `run_id` names the run that a
    /// goal would start. Returns what to publish, in order.
    pub fn handle(&mut self, input: Input, run_id: impl FnOnce() -> String) -> Vec<Output> {
        let mut out = Vec::new();
        match input {
            Input::Odometry {
                stamp,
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
                if self.odom.is_some_and(|o| stamp < o.stamp) {
                    // Odometry going back in time is not a pose to trust.
                    self.reject_message(Topic::Odometry);
                    return out;
                }
                self.odom = Some(Odom {
                    stamp,
                    pose,
                    v,
                    omega,
                });
                if let Some(run) = &mut self.run {
                    run.last_time = run.last_time.max(stamp);
                }
                let p = Point2::from(pose.translation.vector);
                let d = self.distance_at(p);
                self.check_end(stamp, p, d, &mut out);
            }
            Input::Command { stamp } => self.command(stamp, &mut out),
            Input::ComputeTime(c) => {
                if c.is_finite() && c >= 0.0 {
                    self.compute_time = Some(c);
                } else {
                    self.reject_message(Topic::ComputeTime);
                }
            }
            Input::Goal { stamp, pose } => {
                self.end(Outcome::Aborted, "a new goal arrived", &mut out);
                let now = self.odom.map_or(stamp, |o| o.stamp);
                let run_id = run_id();
                let pose = geometry::to_wire(&pose);
                self.run = Some(ActiveRun {
                    run_id: run_id.clone(),
                    goal: pose,
                    start: None,
                    started_at: now,
                    last_time: now,
                    engine: MetricsEngine::new(self.config.d_safe)
                        .unwrap_or_else(|_| unreachable!("checked in new")),
                    rejected_messages: BTreeMap::new(),
                    samples_dropped: 0,
                    seq: 0,
                    robot: self.config.robot.clone(),
                    planner: self.config.planner.clone(),
                    map: self.config.map.clone(),
                });
                self.pending.clear();
                out.push(Output::RunStarted { run_id, goal: pose });
            }
            Input::RunEvent(RunEvent { event, outcome }) => {
                if event == "end" {
                    let outcome = outcome.unwrap_or(Outcome::Aborted);
                    self.end(outcome, "the robot's run event", &mut out);
                } else {
                    self.reject_message(Topic::RunEvent);
                }
            }
            Input::Map(_) => {}
        }
        out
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
        let n = self.pending.len().min(self.config.max_batch);
        let records: Vec<Record> = self.pending.drain(..n).collect();
        let batch = SampleBatch {
            robot: run.robot.clone(),
            run_id: run.run_id.clone(),
            seq: run.seq,
            records,
            dropped: run.samples_dropped,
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

    fn distance_at(&self, p: Point2<f64>) -> Option<f64> {
        self.field.as_ref().and_then(|f| f.sample(p))
    }

    fn command(&mut self, stamp: Option<f64>, out: &mut Vec<Output>) {
        // The latest compute time belongs to this call, run or no run.
        let c = self.compute_time.take();
        let Some(run) = &mut self.run else {
            return;
        };
        let Some(odom) = self.odom else {
            run.engine.count_rejection(&Rejection::NoOdometry);
            return;
        };
        let Some(field) = &self.field else {
            run.engine.count_rejection(&Rejection::NoMap);
            return;
        };
        let t = stamp.unwrap_or(odom.stamp);
        let p = Point2::from(odom.pose.translation.vector);
        let d = field.sample(p);
        let record = Record {
            t,
            x: p.x,
            y: p.y,
            theta: geometry::yaw(&odom.pose),
            v: odom.v,
            omega: odom.omega,
            d,
            c,
        };
        if run.engine.push(&record).is_err() {
            return;
        }
        run.start.get_or_insert(Pose2D {
            x: record.x,
            y: record.y,
            theta: record.theta,
        });
        run.last_time = run.last_time.max(t);
        self.pending.push(record);
        self.check_end(t, p, d, out);
    }

    fn check_end(&mut self, t: f64, p: Point2<f64>, d: Option<f64>, out: &mut Vec<Output>) {
        let Some(run) = &self.run else {
            return;
        };
        let to_goal = (p - geometry::position(&run.goal)).norm();
        if d.is_some_and(|d| d < self.config.robot_radius) {
            let reason = format!(
                "{:.3} m from an obstacle, below the robot radius {} m",
                d.unwrap_or_default(),
                self.config.robot_radius
            );
            self.end(Outcome::Collided, reason, out);
        } else if to_goal <= self.config.goal_tolerance {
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

    fn end(&mut self, outcome: Outcome, reason: impl Into<String>, out: &mut Vec<Output>) {
        while let Some(batch) = self.take_batch() {
            out.push(Output::Samples(batch));
        }
        let Some(run) = self.run.take() else {
            return;
        };
        out.push(Output::RunEnded(Box::new(run.into_report(outcome, reason))));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::pose;
    use crate::map::GridGeometry;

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

    fn odom(stamp: f64, x: f64, y: f64, v: f64) -> Input {
        Input::Odometry {
            stamp,
            pose: pose(x, y, 0.0),
            v,
            omega: 0.0,
        }
    }

    fn goal(x: f64, y: f64) -> Input {
        Input::Goal {
            stamp: 0.0,
            pose: pose(x, y, 0.0),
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

    #[test]
    fn run_event_ends_the_run_with_its_outcome() {
        let mut t = tracker();
        let ev = Input::RunEvent(RunEvent {
            event: "end".into(),
            outcome: Some(Outcome::Reached),
        });
        let out = feed(
            &mut t,
            vec![odom(0.0, 5.0, 5.0, 0.0), goal(15.0, 5.0), cmd(), ev],
        );
        assert_eq!(reports(&out)[0].outcome, Outcome::Reached);
        let unknown = Input::RunEvent(RunEvent {
            event: "pause".into(),
            outcome: None,
        });
        feed(&mut t, vec![unknown]);
        assert_eq!(t.counters().rejected_messages["run_event"], 1);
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
