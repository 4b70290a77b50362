//! The metrics engine: the six MRPB metrics of one run, one record at a time.
//!
//! This is the only implementation of the metrics in fleet-eval: the live agent feeds it
//! records as commands arrive, `fleet-agent evaluate` feeds it the lines of a log, and the
//! aggregator re-evaluates archived records with it. Its state is O(1) per run (running
//! minimum, the open danger interval, the last two positions, the last velocity and time,
//! sums); no record is kept.
//!
//! The definitions are those of `metrics.md`:
//!
//! | metric | definition |
//! |---|---|
//! | `min_obstacle_distance` | min d_i |
//! | `time_in_danger` | Σ over maximal runs a..b with d_k <= d_safe of (t_b - t_a), / (t_N - t_1) · 100 |
//! | `travel_time` | t_N - t_1 |
//! | `mean_planning_time` | mean of c_i over the records that carry a planner timing |
//! | `path_smoothness` | Σ_{i=2}^{N-1} ‖x_{i+1} - 2 x_i + x_{i-1}‖² |
//! | `velocity_smoothness` | (1/(N-1)) Σ_{i=1}^{N-1} \|v_{i+1} - v_i\| / (t_{i+1} - t_i) |
//!
//! A metric whose value lies beyond the range of an `f64` (a sum that overflows on huge but
//! finite input, such as `path_smoothness` on positions of 1e200 m) is `None`, like an
//! undefined one: it cannot be represented, and JSON cannot carry an infinity. The engine's
//! own state stays finite too (an overflowed sum is marked and reset), so that a checkpoint
//! of it always reads back.
//!
//! ```
//! use fleet_core::metrics::{MetricsEngine, Record};
//!
//! let mut engine = MetricsEngine::new(0.5).unwrap();
//! for (t, x, d) in [(0.0, 0.0, 1.0), (1.0, 1.0, 0.4), (2.0, 2.0, 0.3), (3.0, 3.0, 1.0)] {
//!     let record = Record { people: Vec::new(), t, x, y: 0.0, theta: 0.0, v: 1.0, omega: 0.0, d: Some(d), c: Some(0.01) };
//!     engine.push(&record).unwrap();
//! }
//! let m = engine.metrics();
//! assert_eq!(m.travel_time, Some(3.0));
//! assert_eq!(m.min_obstacle_distance, Some(0.3));
//! // One danger run, from t = 1 to t = 2: 1 s of 3 s.
//! assert!((m.time_in_danger.unwrap() - 100.0 / 3.0).abs() < 1e-12);
//! ```

use fleet_proto::metrics::{ExtraMetrics, Metrics};

use crate::social::SocialState;
/// One local-planning call: the robot's state when a velocity command was issued, the fields
/// of an MRPB log line. The wire's type: what the engine takes is what the agent publishes
/// live and what the archive keeps.
pub use fleet_proto::report::Record;
pub use fleet_proto::report::RejectionCounts;
use serde::{Deserialize, Serialize};

/// The first field that makes a record unusable on its own (not counting the order of time,
/// which needs the run): a non-finite number. A negative `d` is a signed distance (a robot
/// overlapping an obstacle, as laser-based tools write it) and is kept: refusing it would
/// make a run's safety look better than it was.
pub fn check(record: &Record) -> Result<(), Rejection> {
    let r = record;
    let fields = [
        ("t", Some(r.t)),
        ("x", Some(r.x)),
        ("y", Some(r.y)),
        ("theta", Some(r.theta)),
        ("v", Some(r.v)),
        ("omega", Some(r.omega)),
        ("d", r.d),
        ("c", r.c),
    ];
    for (name, value) in fields {
        if let Some(value) = value {
            if !value.is_finite() {
                return Err(Rejection::NonFinite { field: name });
            }
        }
    }
    let people_finite = r
        .people
        .iter()
        .all(|p| p.x.is_finite() && p.y.is_finite() && p.vx.is_finite() && p.vy.is_finite());
    if !people_finite {
        return Err(Rejection::NonFinite { field: "people" });
    }
    Ok(())
}

/// Why a record was not used.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Rejection {
    #[error("field `{field}` is not a finite number")]
    NonFinite { field: &'static str },
    #[error("time {t} is not after the previous record's time {previous}")]
    TimeNotIncreasing { t: f64, previous: f64 },
    /// Live agent: a command came before any map (costmap, scan), so there is no distance
    /// to evaluate.
    #[error("no map has arrived yet")]
    NoMap,
    /// Live agent: a command came before any odometry, so there is no pose.
    #[error("no odometry has arrived yet")]
    NoOdometry,
    /// Live agent: TF could not give the pose in the map frame (or in the costmap's).
    #[error("no transform to the map frame at the pose's stamp")]
    NoTransform,
    /// Live agent: the pose was older than the maximum pose age at the command's time.
    #[error("the pose is older than the maximum pose age")]
    StalePose,
}

impl Rejection {
    /// Adds this rejection to `counts`.
    pub fn count_in(&self, counts: &mut RejectionCounts) {
        match self {
            Rejection::NonFinite { .. } => counts.non_finite += 1,
            Rejection::TimeNotIncreasing { .. } => counts.time_not_increasing += 1,
            Rejection::NoMap => counts.no_map += 1,
            Rejection::NoOdometry => counts.no_odometry += 1,
            Rejection::NoTransform => counts.no_transform += 1,
            Rejection::StalePose => counts.stale_pose += 1,
        }
    }
}

/// Why settings were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SettingsError {
    #[error("d_safe must be a finite distance of at least 0 m, got {0}")]
    DSafe(f64),
    #[error("the robot radius must be a finite distance above 0 m, got {0}")]
    RobotRadius(f64),
    #[error("the person radius must be a finite distance from 0 to 1000 m, got {0}")]
    PersonRadius(f64),
    #[error("the person radius is set before the first record")]
    PersonRadiusAfterRecords,
}

/// The streaming evaluator of one run. Its whole state is a few numbers; it serialises, so a
/// live run's metrics can be checkpointed and survive a restart of the agent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricsEngine {
    d_safe: f64,
    rejected: RejectionCounts,
    n: u64,
    t_first: f64,
    t_last: f64,
    d_min: Option<f64>,
    /// Time of the first record of the danger run still open, if any.
    danger_start: Option<f64>,
    danger_time: f64,
    c_sum: f64,
    c_n: u64,
    /// The last two accepted positions, the latest first.
    pos: [[f64; 2]; 2],
    path_sum: f64,
    v_last: f64,
    velocity_sum: f64,
    /// The sums that went beyond the range of an `f64`: their metrics are `None`.
    #[serde(default)]
    overflowed: Overflowed,
    /// The state of the extra metrics (absent in checkpoints of earlier agents).
    #[serde(default)]
    extra: ExtraState,
    /// The social metrics' state (absent in checkpoints of earlier agents).
    #[serde(default)]
    social: SocialState,
}

/// Speed below which the robot counts as stopped (`stop_time`), m/s.
pub const STOP_SPEED: f64 = 0.01;

/// The BARN-style score's clip: the actual time is clipped to `[OT, BARN_CLIP × OT]`.
pub const BARN_CLIP: f64 = 8.0;

/// The extra metrics' running state: sums, the last heading and acceleration, contacts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
struct ExtraState {
    /// The robot's radius for contacts; `None`: `collisions` is not counted.
    robot_radius: Option<f64>,
    path_length: f64,
    turn: f64,
    theta_last: f64,
    /// The last acceleration and the middle of its interval.
    accel_last: Option<(f64, f64)>,
    jerk_sum: f64,
    jerk_n: u64,
    stop_time: f64,
    contacts: u64,
    in_contact: bool,
    /// How far below the radius `d` must be for a contact: the distance source's own
    /// uncertainty (0: any `d` below the radius).
    #[serde(default)]
    contact_tolerance: f64,
    /// Contacts from a contact sensor, when the run has one: then `collisions` counts these.
    #[serde(default)]
    sensed_contacts: Option<u64>,
    #[serde(default)]
    sensor_touching: bool,
    /// Any extra sum that overflowed: the metric it feeds is `None`.
    overflowed: bool,
}

/// `theta` wrapped to (-π, π].
fn wrap_angle(theta: f64) -> f64 {
    let t = theta.rem_euclid(std::f64::consts::TAU);
    if t > std::f64::consts::PI {
        t - std::f64::consts::TAU
    } else {
        t
    }
}

/// Fills the extra metrics that need the run's reference path: `path_efficiency` (reference
/// length / path length, for a run that reached its goal) and `barn_score` (success ×
/// OT / clip(T, OT, [`BARN_CLIP`] OT), OT = reference length / reference speed). Both stay
/// `None` without a reference, and where `docs/metrics.md` says they are undefined.
pub fn complete_extra(
    extra: &mut ExtraMetrics,
    reference_length: Option<f64>,
    reference_speed: f64,
    reached: bool,
    travel_time: Option<f64>,
) {
    let reference = reference_length.filter(|r| r.is_finite() && *r > 0.0);
    extra.path_efficiency = match (reference, extra.path_length) {
        (Some(r), Some(l)) if reached && l > 0.0 => finite(Some(r / l)),
        _ => None,
    };
    extra.barn_score = match reference {
        Some(r) if reference_speed.is_finite() && reference_speed > 0.0 => {
            let ot = r / reference_speed;
            if !reached {
                Some(0.0)
            } else {
                travel_time.and_then(|t| finite(Some(ot / t.clamp(ot, BARN_CLIP * ot))))
            }
        }
        _ => None,
    };
}

/// Which of the engine's sums overflowed (each is then reset to 0 and its metric is `None`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
struct Overflowed {
    #[serde(default)]
    danger_time: bool,
    #[serde(default)]
    c_sum: bool,
    #[serde(default)]
    path_sum: bool,
    #[serde(default)]
    velocity_sum: bool,
}

/// `sum += x`, unless the result is not finite: then `sum` is reset to 0 and `overflowed`
/// set.
fn add(sum: &mut f64, overflowed: &mut bool, x: f64) {
    let s = *sum + x;
    if s.is_finite() {
        *sum = s;
    } else {
        *sum = 0.0;
        *overflowed = true;
    }
}

/// One record of a time spent inside something (within `d_safe`, a person's zone), summed
/// over maximal runs a..b of records inside as t_b − t_a: the record at `t` is `inside` or
/// not, `previous` is the time of the record before it; `start` is the time of the first
/// record of the run still open, `time` the closed runs' sum (reset to 0 with `overflowed`
/// set if it goes beyond an `f64`). The one rule of `time_in_danger` and the social zones.
pub(crate) fn time_inside(
    start: &mut Option<f64>,
    time: &mut f64,
    overflowed: &mut bool,
    inside: bool,
    t: f64,
    previous: f64,
) {
    match (inside, *start) {
        (true, None) => *start = Some(t),
        (false, Some(s)) => {
            // The run ended at the previous record.
            add(time, overflowed, previous - s);
            *start = None;
        }
        _ => {}
    }
}

/// `x` if it is a finite number.
fn finite(x: Option<f64>) -> Option<f64> {
    x.filter(|x| x.is_finite())
}

impl MetricsEngine {
    /// An engine for a run evaluated with safety distance `d_safe` (metres): a record with
    /// `d <= d_safe` is in danger.
    pub fn new(d_safe: f64) -> Result<MetricsEngine, SettingsError> {
        if !(d_safe.is_finite() && d_safe >= 0.0) {
            return Err(SettingsError::DSafe(d_safe));
        }
        Ok(MetricsEngine {
            d_safe,
            rejected: RejectionCounts::default(),
            n: 0,
            t_first: 0.0,
            t_last: 0.0,
            d_min: None,
            danger_start: None,
            danger_time: 0.0,
            c_sum: 0.0,
            c_n: 0,
            pos: [[0.0; 2]; 2],
            path_sum: 0.0,
            v_last: 0.0,
            velocity_sum: 0.0,
            overflowed: Overflowed::default(),
            extra: ExtraState::default(),
            social: SocialState::default(),
        })
    }

    /// The people's radius of the social metrics, metres (finite, at least 0); by default
    /// [`DEFAULT_PERSON_RADIUS`](crate::social::DEFAULT_PERSON_RADIUS). Set before the first
    /// record.
    pub fn set_person_radius(&mut self, person_radius: f64) -> Result<(), SettingsError> {
        if !(person_radius.is_finite() && (0.0..=1e3).contains(&person_radius)) {
            return Err(SettingsError::PersonRadius(person_radius));
        }
        if self.n > 0 {
            return Err(SettingsError::PersonRadiusAfterRecords);
        }
        self.social = SocialState::new(person_radius);
        Ok(())
    }

    /// The people's radius of the social metrics, metres.
    pub fn person_radius(&self) -> f64 {
        self.social.person_radius()
    }

    /// An engine that also counts contacts (`collisions`): records with `d` below
    /// `robot_radius` (metres, finite and above 0).
    pub fn with_robot_radius(
        d_safe: f64,
        robot_radius: f64,
    ) -> Result<MetricsEngine, SettingsError> {
        if !(robot_radius.is_finite() && robot_radius > 0.0) {
            return Err(SettingsError::RobotRadius(robot_radius));
        }
        let mut e = MetricsEngine::new(d_safe)?;
        e.extra.robot_radius = Some(robot_radius);
        Ok(e)
    }

    /// The safety distance this run is evaluated with.
    pub fn d_safe(&self) -> f64 {
        self.d_safe
    }

    /// Records accepted so far (N).
    pub fn records(&self) -> u64 {
        self.n
    }

    /// Records rejected so far, by reason.
    pub fn rejected(&self) -> RejectionCounts {
        self.rejected
    }

    /// Counts a record that could not even be formed (see [`Rejection::NoMap`]) among the
    /// rejected ones.
    pub fn count_rejection(&mut self, rejection: &Rejection) {
        rejection.count_in(&mut self.rejected);
    }

    /// Time of the last accepted record, if any.
    pub fn last_time(&self) -> Option<f64> {
        (self.n > 0).then_some(self.t_last)
    }

    /// Adds one record to the run. A record that is not finite, or whose time is not after
    /// the previous accepted record's is rejected:
    /// it is counted, the error says why, and the metrics are as if it never came.
    pub fn push(&mut self, r: &Record) -> Result<(), Rejection> {
        let checked = check(r).and_then(|()| match self.last_time() {
            Some(previous) if r.t <= previous => {
                Err(Rejection::TimeNotIncreasing { t: r.t, previous })
            }
            _ => Ok(()),
        });
        if let Err(rejection) = checked {
            rejection.count_in(&mut self.rejected);
            return Err(rejection);
        }

        let p = [r.x, r.y];
        self.push_extra(r);
        let radius = self.extra.robot_radius.unwrap_or(0.0);
        self.social.push(r, self.last_time(), radius);
        if self.n == 0 {
            self.t_first = r.t;
        } else {
            let o = &mut self.overflowed;
            let dv = (r.v - self.v_last).abs() / (r.t - self.t_last);
            add(&mut self.velocity_sum, &mut o.velocity_sum, dv);
            if self.n >= 2 {
                let [p1, p0] = self.pos;
                let ax = p[0] - 2.0 * p1[0] + p0[0];
                let ay = p[1] - 2.0 * p1[1] + p0[1];
                add(&mut self.path_sum, &mut o.path_sum, ax * ax + ay * ay);
            }
        }

        if let Some(d) = r.d {
            self.d_min = Some(self.d_min.map_or(d, |m| m.min(d)));
        }
        let in_danger = r.d.is_some_and(|d| d <= self.d_safe);
        time_inside(
            &mut self.danger_start,
            &mut self.danger_time,
            &mut self.overflowed.danger_time,
            in_danger,
            r.t,
            self.t_last,
        );

        if let Some(c) = r.c {
            add(&mut self.c_sum, &mut self.overflowed.c_sum, c);
            self.c_n += 1;
        }

        self.pos = [p, self.pos[0]];
        self.v_last = r.v;
        self.t_last = r.t;
        self.n += 1;
        Ok(())
    }

    /// The extra metrics' part of [`push`](Self::push), before the record is counted.
    fn push_extra(&mut self, r: &Record) {
        let e = &mut self.extra;
        if self.n > 0 {
            let [p1, _] = self.pos;
            let step = ((r.x - p1[0]).powi(2) + (r.y - p1[1]).powi(2)).sqrt();
            add(&mut e.path_length, &mut e.overflowed, step);
            add(
                &mut e.turn,
                &mut e.overflowed,
                wrap_angle(r.theta - e.theta_last).abs(),
            );
            let dt = r.t - self.t_last;
            if self.v_last.abs() < STOP_SPEED {
                add(&mut e.stop_time, &mut e.overflowed, dt);
            }
            let accel = (r.v - self.v_last) / dt;
            let mid = self.t_last + dt / 2.0;
            if let Some((a0, m0)) = e.accel_last {
                let j = (accel - a0).abs() / (mid - m0);
                add(&mut e.jerk_sum, &mut e.overflowed, j);
                e.jerk_n += 1;
            }
            e.accel_last = accel.is_finite().then_some((accel, mid));
        }
        let contact = e
            .robot_radius
            .is_some_and(|radius| r.d.is_some_and(|d| d < radius - e.contact_tolerance));
        if contact && !e.in_contact {
            e.contacts += 1;
        }
        e.in_contact = contact;
        e.theta_last = r.theta;
    }

    /// The extra metrics of the records so far that need nothing but the records:
    /// `path_length`, `jerk`, `angle_over_length`, `stop_time`, `collisions` (only for an
    /// engine made [`with_robot_radius`](Self::with_robot_radius)) and the social metrics
    /// ([`crate::social`]; without a robot radius the robot counts as a point).
    /// `path_efficiency` and `barn_score` need the reference path: [`complete_extra`].
    pub fn extra_metrics(&self) -> ExtraMetrics {
        if self.n == 0 {
            return ExtraMetrics::default();
        }
        let e = &self.extra;
        let ok = !e.overflowed;
        let mut extra = ExtraMetrics {
            path_length: finite(ok.then_some(e.path_length)),
            path_efficiency: None,
            barn_score: None,
            jerk: finite((ok && e.jerk_n > 0).then(|| e.jerk_sum / e.jerk_n as f64)),
            angle_over_length: finite((ok && e.path_length > 0.0).then(|| e.turn / e.path_length)),
            stop_time: finite(ok.then_some(e.stop_time)),
            collisions: e.sensed_contacts.or(e.robot_radius.map(|_| e.contacts)),
            recoveries: None,
            ..ExtraMetrics::default()
        };
        let travel_time = self.t_last - self.t_first;
        self.social.fill(&mut extra, travel_time, self.t_last);
        extra
    }

    /// From now on a record is a contact only when its `d` is below the robot's radius by
    /// more than `tolerance` metres (a grid's half cell diagonal: the distance source's own
    /// uncertainty). A tolerance that is not a finite number at least 0 is taken as 0.
    pub fn set_contact_tolerance(&mut self, tolerance: f64) {
        self.extra.contact_tolerance = if tolerance.is_finite() && tolerance > 0.0 {
            tolerance
        } else {
            0.0
        };
    }

    /// Whether `collisions` counts a contact sensor's contacts.
    pub fn uses_contact_sensor(&self) -> bool {
        self.extra.sensed_contacts.is_some()
    }

    /// The tolerance of distance contacts, metres.
    pub fn contact_tolerance(&self) -> f64 {
        self.extra.contact_tolerance
    }

    /// The run has a contact sensor: from now on `collisions` counts its contacts (maximal
    /// spans of `touching` readings, see [`contact_sensed`](Self::contact_sensed)), not the
    /// records' distances.
    pub fn use_contact_sensor(&mut self) {
        self.extra.sensed_contacts.get_or_insert(0);
    }

    /// A reading of the contact sensor; returns whether it begins a contact. Ignored unless
    /// [`use_contact_sensor`](Self::use_contact_sensor) was called.
    pub fn contact_sensed(&mut self, touching: bool) -> bool {
        let e = &mut self.extra;
        let Some(count) = &mut e.sensed_contacts else {
            return false;
        };
        let begins = touching && !e.sensor_touching;
        if begins {
            *count += 1;
        }
        e.sensor_touching = touching;
        begins
    }

    /// Whether the last record was a distance contact (below the radius beyond the
    /// tolerance).
    pub fn in_distance_contact(&self) -> bool {
        self.extra.in_contact
    }

    /// The robot's radius contacts are counted with, if any.
    pub fn robot_radius(&self) -> Option<f64> {
        self.extra.robot_radius
    }

    /// The metrics of the records so far. The engine is not consumed: a live run can be
    /// looked at while it goes on. A danger run still open counts up to the last record. A
    /// metric beyond the range of an `f64` is `None`: every value is finite.
    pub fn metrics(&self) -> Metrics {
        if self.n == 0 {
            return Metrics::default();
        }
        let o = self.overflowed;
        let travel_time = self.t_last - self.t_first;
        let danger_time = self.danger_time + self.danger_start.map_or(0.0, |s| self.t_last - s);
        let time_in_danger =
            (travel_time > 0.0 && !o.danger_time).then(|| danger_time / travel_time * 100.0);
        Metrics {
            min_obstacle_distance: finite(self.d_min),
            time_in_danger: finite(time_in_danger),
            travel_time: finite(Some(travel_time)),
            mean_planning_time: finite(
                (self.c_n > 0 && !o.c_sum).then(|| self.c_sum / self.c_n as f64),
            ),
            path_smoothness: finite((!o.path_sum).then_some(self.path_sum)),
            velocity_smoothness: finite(
                (self.n >= 2 && !o.velocity_sum).then(|| self.velocity_sum / (self.n - 1) as f64),
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(t: f64, x: f64, y: f64, v: f64, d: f64, c: f64) -> Record {
        Record {
            people: Vec::new(),
            t,
            x,
            y,
            theta: 0.0,
            v,
            omega: 0.0,
            d: Some(d),
            c: Some(c),
        }
    }

    fn run(d_safe: f64, records: &[Record]) -> (Metrics, MetricsEngine) {
        let mut e = MetricsEngine::new(d_safe).unwrap();
        for r in records {
            let _ = e.push(r);
        }
        (e.metrics(), e)
    }

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() <= 1e-12 * b.abs().max(1.0))
    }

    #[test]
    fn five_records_by_hand() {
        // t:  0    0.5  1.5  2.0  3.0
        // x:  0    1    2    2    2        y: 0 0 0 1 3
        // v:  0    1    1    0.5  0
        // d:  1.0  0.4  0.6  0.5  0.2      (d_safe 0.5)
        // c:  0.1  0.2  0.3  0.1  0.3
        let rs = [
            rec(0.0, 0.0, 0.0, 0.0, 1.0, 0.1),
            rec(0.5, 1.0, 0.0, 1.0, 0.4, 0.2),
            rec(1.5, 2.0, 0.0, 1.0, 0.6, 0.3),
            rec(2.0, 2.0, 1.0, 0.5, 0.5, 0.1),
            rec(3.0, 2.0, 3.0, 0.0, 0.2, 0.3),
        ];
        let (m, e) = run(0.5, &rs);
        assert_eq!(e.records(), 5);
        // d_o = min(1.0, 0.4, 0.6, 0.5, 0.2) = 0.2
        assert_eq!(m.min_obstacle_distance, Some(0.2));
        // T = 3.0 - 0.0
        assert_eq!(m.travel_time, Some(3.0));
        // danger runs: {record 2} alone adds 0.5 - 0.5 = 0; {records 4, 5} (0.5 <= 0.5, open at
        // the end) adds 3.0 - 2.0 = 1.0. p_o = 1.0 / 3.0 * 100.
        assert!(close(m.time_in_danger, 100.0 / 3.0));
        // C = (0.1 + 0.2 + 0.3 + 0.1 + 0.3) / 5 = 0.2
        assert!(close(m.mean_planning_time, 0.2));
        // second differences x_{i+1} - 2 x_i + x_{i-1}:
        // i=2: (2,0) - 2(1,0) + (0,0) = (0,0)      -> 0
        // i=3: (2,1) - 2(2,0) + (1,0) = (-1,1)     -> 2
        // i=4: (2,3) - 2(2,1) + (2,0) = (0,1)      -> 1
        assert!(close(m.path_smoothness, 3.0));
        // |dv|/dt: 1/0.5 = 2, 0/1 = 0, 0.5/0.5 = 1, 0.5/1 = 0.5; sum 3.5, / (N-1 = 4) = 0.875
        assert!(close(m.velocity_smoothness, 0.875));
    }

    #[test]
    fn no_record_leaves_every_metric_absent() {
        let (m, _) = run(0.5, &[]);
        assert_eq!(m, Metrics::default());
    }

    #[test]
    fn one_record() {
        let (m, _) = run(0.5, &[rec(4.0, 1.0, 2.0, 0.3, 0.2, 0.05)]);
        assert_eq!(m.min_obstacle_distance, Some(0.2));
        assert_eq!(m.travel_time, Some(0.0));
        assert_eq!(m.mean_planning_time, Some(0.05));
        assert_eq!(m.path_smoothness, Some(0.0));
        // T = 0: p_o undefined; N - 1 = 0: f_vs undefined.
        assert_eq!(m.time_in_danger, None);
        assert_eq!(m.velocity_smoothness, None);
    }

    #[test]
    fn two_records() {
        let (m, _) = run(
            0.5,
            &[
                rec(1.0, 0.0, 0.0, 0.2, 0.3, 0.1),
                rec(3.0, 1.0, 0.0, 0.6, 0.8, 0.3),
            ],
        );
        assert_eq!(m.travel_time, Some(2.0));
        // A single record in danger (the first) adds t_1 - t_1 = 0.
        assert_eq!(m.time_in_danger, Some(0.0));
        // No i in 2..=N-1: the sum is empty.
        assert_eq!(m.path_smoothness, Some(0.0));
        // |0.6 - 0.2| / 2 / 1
        assert!(close(m.velocity_smoothness, 0.2));
        assert!(close(m.mean_planning_time, 0.2));
    }

    #[test]
    fn danger_run_open_at_the_end_counts_to_the_last_record() {
        let rs = [
            rec(0.0, 0.0, 0.0, 0.0, 2.0, 0.0),
            rec(1.0, 0.0, 0.0, 0.0, 2.0, 0.0),
            rec(2.0, 0.0, 0.0, 0.0, 0.1, 0.0),
            rec(4.0, 0.0, 0.0, 0.0, 0.1, 0.0),
        ];
        // (4 - 2) / 4 * 100 = 50
        assert_eq!(run(0.5, &rs).0.time_in_danger, Some(50.0));
    }

    #[test]
    fn a_whole_run_in_danger_is_all_of_it() {
        let rs = [
            rec(0.0, 0.0, 0.0, 0.0, 0.1, 0.0),
            rec(2.0, 0.0, 0.0, 0.0, 0.1, 0.0),
        ];
        assert_eq!(run(0.5, &rs).0.time_in_danger, Some(100.0));
    }

    #[test]
    fn single_record_in_danger_between_safe_ones_adds_nothing() {
        let rs = [
            rec(0.0, 0.0, 0.0, 0.0, 1.0, 0.0),
            rec(1.0, 0.0, 0.0, 0.0, 0.1, 0.0),
            rec(2.0, 0.0, 0.0, 0.0, 1.0, 0.0),
        ];
        assert_eq!(run(0.5, &rs).0.time_in_danger, Some(0.0));
    }

    #[test]
    fn distance_equal_to_d_safe_is_in_danger() {
        let rs = [
            rec(0.0, 0.0, 0.0, 0.0, 0.5, 0.0),
            rec(1.0, 0.0, 0.0, 0.0, 0.5, 0.0),
            rec(2.0, 0.0, 0.0, 0.0, 0.500_000_1, 0.0),
        ];
        // Records 1 and 2 are in danger (d <= d_safe), record 3 is not: (1 - 0) / 2 * 100.
        assert_eq!(run(0.5, &rs).0.time_in_danger, Some(50.0));
    }

    #[test]
    fn two_separate_danger_runs_add_up() {
        // danger at t = 1, 2 (adds 1) and t = 4, 6, 7 (adds 3); T = 8 -> 4/8 = 50%.
        let d = [1.0, 0.1, 0.1, 1.0, 0.1, 0.1, 0.1, 1.0];
        let t = [0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 7.0, 8.0];
        let rs: Vec<_> = t
            .iter()
            .zip(d)
            .map(|(&t, d)| rec(t, 0.0, 0.0, 0.0, d, 0.0))
            .collect();
        assert_eq!(run(0.5, &rs).0.time_in_danger, Some(50.0));
    }

    #[test]
    fn no_planner_timing_leaves_mean_planning_time_absent() {
        let rs = [
            Record {
                people: Vec::new(),
                t: 0.0,
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
                d: Some(1.0),
                c: None,
            },
            Record {
                people: Vec::new(),
                t: 1.0,
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
                d: Some(1.0),
                c: None,
            },
        ];
        let (m, _) = run(0.5, &rs);
        assert_eq!(m.mean_planning_time, None);
        assert_eq!(m.travel_time, Some(1.0));
    }

    #[test]
    fn timing_from_some_records_is_averaged_over_those() {
        let rs = [
            Record {
                people: Vec::new(),
                t: 0.0,
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
                d: Some(1.0),
                c: None,
            },
            Record {
                people: Vec::new(),
                t: 1.0,
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
                d: Some(1.0),
                c: Some(0.2),
            },
            Record {
                people: Vec::new(),
                t: 2.0,
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
                d: Some(1.0),
                c: Some(0.4),
            },
        ];
        assert!(close(run(0.5, &rs).0.mean_planning_time, 0.3));
    }

    #[test]
    fn no_obstacle_means_no_minimum_and_no_danger() {
        let rs = [
            Record {
                people: Vec::new(),
                t: 0.0,
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
                d: None,
                c: Some(0.1),
            },
            Record {
                people: Vec::new(),
                t: 1.0,
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
                d: None,
                c: Some(0.1),
            },
        ];
        let (m, _) = run(0.5, &rs);
        assert_eq!(m.min_obstacle_distance, None);
        assert_eq!(m.time_in_danger, Some(0.0));
    }

    #[test]
    fn rejected_records_are_counted_and_leave_the_metrics_alone() {
        let good = [
            rec(0.0, 0.0, 0.0, 0.0, 1.0, 0.1),
            rec(1.0, 1.0, 0.0, 1.0, 0.4, 0.1),
            rec(2.0, 2.0, 0.5, 1.0, 0.3, 0.1),
        ];
        let mut bad = vec![good[0].clone(), good[1].clone()];
        bad.push(rec(f64::NAN, 9.0, 9.0, 9.0, 0.0, 9.0)); // non-finite t
        bad.push(Record {
            people: Vec::new(),
            d: Some(f64::INFINITY),
            ..rec(1.5, 9.0, 9.0, 9.0, 0.0, 9.0)
        }); // non-finite d
        bad.push(rec(1.0, 9.0, 9.0, 9.0, 0.0, 9.0)); // same time as the previous
        bad.push(rec(0.5, 9.0, 9.0, 9.0, 0.0, 9.0)); // time going backwards
        bad.push(good[2].clone());
        let (m_good, _) = run(0.5, &good);
        let (m_bad, e) = run(0.5, &bad);
        assert_eq!(m_bad, m_good);
        assert_eq!(e.records(), 3);
        let r = e.rejected();
        assert_eq!((r.non_finite, r.time_not_increasing, r.negative), (2, 2, 0));
        assert_eq!(r.total(), 4);
    }

    #[test]
    fn a_negative_distance_is_a_signed_distance_and_counts() {
        // The robot overlaps an obstacle by 5 cm at t = 1: the closest distance is -0.05, and
        // the record is in danger (t = 1 to 2 of 2 s, then safe).
        let records = [
            rec(0.0, 0.0, 0.0, 1.0, 0.8, 0.1),
            rec(1.0, 1.0, 0.0, 1.0, -0.05, 0.1),
            rec(2.0, 2.0, 0.0, 1.0, 0.3, 0.1),
            rec(3.0, 3.0, 0.0, 1.0, 0.9, 0.1),
        ];
        let (m, e) = run(0.5, &records);
        assert_eq!(e.records(), 4);
        assert_eq!(e.rejected().total(), 0);
        assert_eq!(m.min_obstacle_distance, Some(-0.05));
        assert!((m.time_in_danger.unwrap() - 100.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn rejection_says_which_field_and_which_times() {
        let mut e = MetricsEngine::new(0.5).unwrap();
        e.push(&rec(2.0, 0.0, 0.0, 0.0, 1.0, 0.1)).unwrap();
        let err = e.push(&rec(1.5, 0.0, 0.0, 0.0, 1.0, 0.1)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "time 1.5 is not after the previous record's time 2"
        );
        let err = e
            .push(&Record {
                people: Vec::new(),
                t: 3.0,
                x: 0.0,
                y: f64::NAN,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
                d: None,
                c: None,
            })
            .unwrap_err();
        assert_eq!(err.to_string(), "field `y` is not a finite number");
    }

    #[test]
    fn a_metric_beyond_the_range_of_f64_is_none_and_the_state_stays_finite() {
        // Positions of 1e200 m: each squared second difference overflows.
        let huge = [
            rec(0.0, 0.0, 0.0, 0.0, 1.0, 1e308),
            rec(1.0, 1e200, 0.0, 1e308, 1.0, 1e308),
            rec(2.0, -1e200, 0.0, -1e308, 1.0, 0.1),
            rec(3.0, 1e200, 0.0, 1e308, 1.0, 0.1),
        ];
        let (m, e) = run(0.5, &huge);
        assert_eq!(e.records(), 4);
        assert_eq!(m.path_smoothness, None);
        assert_eq!(m.velocity_smoothness, None);
        assert_eq!(m.mean_planning_time, None);
        // The others are as usual.
        assert_eq!(m.travel_time, Some(3.0));
        assert_eq!(m.min_obstacle_distance, Some(1.0));
        assert_eq!(m.time_in_danger, Some(0.0));
        // Its checkpoint reads back, equal (a NaN or an infinity would come back `null`).
        let json = serde_json::to_string(&e).unwrap();
        let back: MetricsEngine = serde_json::from_str(&json).unwrap();
        assert_eq!(back, e);
        // Times from -1e308 to 1e308 s: the travel time is beyond f64, so is the danger time.
        let far = [
            rec(-1e308, 0.0, 0.0, 0.0, 0.1, 0.1),
            rec(1e308, 0.0, 0.0, 0.0, 0.1, 0.1),
            rec(1.5e308, 0.0, 0.0, 0.0, 1.0, 0.1),
        ];
        let (m, e) = run(0.5, &far);
        assert_eq!((m.travel_time, m.time_in_danger), (None, None));
        assert!(serde_json::to_string(&m).is_ok_and(|j| !j.contains("inf")));
        let back: MetricsEngine =
            serde_json::from_str(&serde_json::to_string(&e).unwrap()).unwrap();
        assert_eq!(back, e);
    }

    #[test]
    fn d_safe_must_be_a_distance() {
        assert!(MetricsEngine::new(f64::NAN).is_err());
        assert!(MetricsEngine::new(-0.1).is_err());
        assert!(MetricsEngine::new(0.0).is_ok());
    }

    fn rec_full(t: f64, x: f64, y: f64, theta: f64, v: f64, d: f64) -> Record {
        Record {
            people: Vec::new(),
            t,
            x,
            y,
            theta,
            v,
            omega: 0.0,
            d: Some(d),
            c: None,
        }
    }

    #[test]
    fn contacts_beyond_the_tolerance_and_from_a_sensor() {
        // d: 0.24 (below 0.25 by 0.01), 0.2 (by 0.05), 0.3, 0.1 (by 0.15), 0.24.
        let ds = [0.24, 0.2, 0.3, 0.1, 0.24];
        let records: Vec<Record> = ds
            .iter()
            .enumerate()
            .map(|(i, &d)| rec_full(i as f64, i as f64, 0.0, 0.0, 1.0, d))
            .collect();
        let count = |tolerance: f64| {
            let mut e = MetricsEngine::with_robot_radius(0.5, 0.25).unwrap();
            e.set_contact_tolerance(tolerance);
            for r in &records {
                e.push(r).unwrap();
            }
            e.extra_metrics().collisions
        };
        // No tolerance: every record but the third is a contact: spans [0, 1] and [3, 4].
        assert_eq!(count(0.0), Some(2));
        // 0.0354 (a 0.05 m cell's half diagonal): 0.2 and 0.1 only, two spans still.
        assert_eq!(count(0.05 * std::f64::consts::FRAC_1_SQRT_2), Some(2));
        // 0.1: only 0.1 is below 0.15.
        assert_eq!(count(0.1), Some(1));
        // A tolerance that is no distance counts as none.
        assert_eq!(count(f64::NAN), Some(2));

        // With a sensor, its spans are the contacts, whatever the distances.
        let mut e = MetricsEngine::with_robot_radius(0.5, 0.25).unwrap();
        assert!(!e.contact_sensed(true), "no sensor yet: ignored");
        e.use_contact_sensor();
        for r in &records {
            e.push(r).unwrap();
        }
        let begins: Vec<bool> = [false, true, true, false, true, false]
            .into_iter()
            .map(|t| e.contact_sensed(t))
            .collect();
        assert_eq!(begins, [false, true, false, false, true, false]);
        assert_eq!(e.extra_metrics().collisions, Some(2));
        let back: MetricsEngine =
            serde_json::from_str(&serde_json::to_string(&e).unwrap()).unwrap();
        assert_eq!(back, e);
    }

    #[test]
    fn extra_metrics_by_hand() {
        // t    x  y  theta  v      d    (robot radius 0.25)
        // 0    0  0  0      0      1
        // 1    1  0  0      1      0.2  contact 1 begins
        // 2    1  1  π/2    1      0.2  still in contact
        // 4    1  1  -3     0.005  1
        // 5    1  1  3      0      0.1  contact 2
        let pi = std::f64::consts::PI;
        let records = [
            rec_full(0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
            rec_full(1.0, 1.0, 0.0, 0.0, 1.0, 0.2),
            rec_full(2.0, 1.0, 1.0, pi / 2.0, 1.0, 0.2),
            rec_full(4.0, 1.0, 1.0, -3.0, 0.005, 1.0),
            rec_full(5.0, 1.0, 1.0, 3.0, 0.0, 0.1),
        ];
        let mut e = MetricsEngine::with_robot_radius(0.5, 0.25).unwrap();
        for r in &records {
            e.push(r).unwrap();
        }
        let x = e.extra_metrics();
        // Path: 1 + 1 + 0 + 0.
        assert_eq!(x.path_length, Some(2.0));
        // Turns: 0, π/2, |wrap(-3 - π/2)| = 2π - 3 - π/2, |wrap(6)| = 2π - 6: 4π - 9 in all.
        let turn = 4.0 * pi - 9.0;
        assert!(
            (x.angle_over_length.unwrap() - turn / 2.0).abs() < 1e-12,
            "{x:?}"
        );
        // Stopped (|v| < 0.01 at an interval's start): [0, 1] and [4, 5].
        assert_eq!(x.stop_time, Some(2.0));
        // Accelerations 1 (at 0.5), 0 (1.5), -0.4975 (3), -0.005 (4.5); jerks |Δa| / Δτ:
        // 1 / 1, 0.4975 / 1.5, 0.4925 / 1.5; mean (1 + 0.99 / 1.5) / 3 = 0.553333...
        assert!(
            (x.jerk.unwrap() - (1.0 + 0.99 / 1.5) / 3.0).abs() < 1e-12,
            "{x:?}"
        );
        assert_eq!(x.collisions, Some(2));
        assert_eq!((x.path_efficiency, x.barn_score), (None, None));
        // The checkpoint of the state reads back.
        let back: MetricsEngine =
            serde_json::from_str(&serde_json::to_string(&e).unwrap()).unwrap();
        assert_eq!(back.extra_metrics(), x);

        // Reference 1.5 m at 0.5 m/s: OT = 3 s; T = 5 s within [3, 24]: 3 / 5.
        let mut done = x;
        complete_extra(&mut done, Some(1.5), 0.5, true, Some(5.0));
        assert_eq!(done.path_efficiency, Some(0.75));
        assert!((done.barn_score.unwrap() - 0.6).abs() < 1e-12);
        // Faster than OT is clipped to OT (score 1); slower than 8 OT to 8 OT (1/8).
        complete_extra(&mut done, Some(1.5), 0.5, true, Some(2.0));
        assert_eq!(done.barn_score, Some(1.0));
        complete_extra(&mut done, Some(1.5), 0.5, true, Some(100.0));
        assert_eq!(done.barn_score, Some(0.125));
        // A run that failed scores 0 and has no efficiency; no reference, neither.
        complete_extra(&mut done, Some(1.5), 0.5, false, Some(5.0));
        assert_eq!((done.path_efficiency, done.barn_score), (None, Some(0.0)));
        complete_extra(&mut done, None, 0.5, true, Some(5.0));
        assert_eq!((done.path_efficiency, done.barn_score), (None, None));
    }

    #[test]
    fn extra_metrics_undefined_cases() {
        let e = MetricsEngine::with_robot_radius(0.5, 0.25).unwrap();
        assert_eq!(e.extra_metrics(), ExtraMetrics::default());
        // One record: no path, no turn per length, no jerk; stop time 0, no contact.
        let mut e = MetricsEngine::with_robot_radius(0.5, 0.25).unwrap();
        e.push(&rec_full(0.0, 0.0, 0.0, 0.0, 0.0, 1.0)).unwrap();
        let x = e.extra_metrics();
        assert_eq!(x.path_length, Some(0.0));
        assert_eq!((x.angle_over_length, x.jerk), (None, None));
        assert_eq!((x.stop_time, x.collisions), (Some(0.0), Some(0)));
        // Two records: one acceleration, no jerk. Without a radius no contact is counted.
        let mut e = MetricsEngine::new(0.5).unwrap();
        e.push(&rec_full(0.0, 0.0, 0.0, 0.0, 0.0, 0.1)).unwrap();
        e.push(&rec_full(1.0, 3.0, 4.0, 0.0, 1.0, 0.1)).unwrap();
        let x = e.extra_metrics();
        assert_eq!(
            (x.path_length, x.jerk, x.collisions),
            (Some(5.0), None, None)
        );
        assert_eq!(x.angle_over_length, Some(0.0));
        assert!(MetricsEngine::with_robot_radius(0.5, 0.0).is_err());
        assert!(MetricsEngine::with_robot_radius(0.5, f64::NAN).is_err());
    }
}
