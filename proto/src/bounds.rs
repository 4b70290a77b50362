//! What a report and a batch of live records may hold: the bounds that every door checks
//! (the aggregator's intake, its read-back of the archive, the readers of archives) before a
//! value from the network reaches the statistics, the archive or a terminal.
//!
//! A message beyond them is refused whole and counted; nothing of it is kept. The bounds are
//! generous for any robot (a run of 136 years, a planner call per microsecond) and tight
//! enough that no finite value can overflow a sum of squares over a billion runs.

use crate::metrics::{ExtraMetrics, Metrics};
use crate::report::{Person, Pose2D, Record, RunReport, SampleBatch};

/// The largest report accepted, bytes of JSON (a report is about 2 KiB).
pub const MAX_REPORT_BYTES: usize = 256 * 1024;
/// The largest batch of live records accepted, bytes of JSON (an agent's batch of 256
/// records is about 30 KiB).
pub const MAX_BATCH_BYTES: usize = 1024 * 1024;
/// The most records in one batch.
pub const MAX_BATCH_RECORDS: usize = 8192;
/// The longest name (planner, map, agent, frame, topic, nav2 action or status), bytes.
pub const MAX_NAME: usize = 256;
/// The longest reason (`reason`, `reference_unavailable`), bytes.
pub const MAX_REASON: usize = 1024;
/// The most topics in a report's `rejected_messages`.
pub const MAX_REJECTED_TOPICS: usize = 64;
/// The latest time, seconds since the Unix epoch (2106): ROS times, wall-clock times and
/// durations lie in `[0, MAX_TIME]`.
pub const MAX_TIME: f64 = 4_294_967_296.0;
/// The most records one run can hold (a record per microsecond for a quarter of an hour, or
/// 100 Hz for 317 years).
pub const MAX_RECORDS: u64 = 1_000_000_000_000;
/// The most people in one people message the agent reads, and so at one record (a dense
/// crowd around one robot; a tracker sees a few dozen at most).
pub const MAX_PEOPLE: usize = 64;
/// The largest people message the agent reads, bytes of CDR (64 people with names and a few
/// tags each fit in a tenth of it).
pub const MAX_PEOPLE_BYTES: usize = 256 * 1024;
/// The largest coordinate, metres (a map 20 000 km across).
pub const MAX_COORDINATE: f64 = 1e7;
/// The largest distance, speed, compute time or smoothness value accepted.
pub const MAX_MAGNITUDE: f64 = 1e12;

/// Why a report or a batch is out of bounds: the field and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {problem}")]
pub struct OutOfBounds {
    pub field: String,
    pub problem: String,
}

fn fail(field: impl Into<String>, problem: impl Into<String>) -> Result<(), OutOfBounds> {
    Err(OutOfBounds {
        field: field.into(),
        problem: problem.into(),
    })
}

/// A message's size against its bound.
pub fn check_size(what: &str, bytes: usize, max: usize) -> Result<(), OutOfBounds> {
    if bytes > max {
        return fail(what, format!("{bytes} bytes (at most {max})"));
    }
    Ok(())
}

/// A text field: at most `max` bytes, no control character (ESC, CR, NUL, ...).
pub fn check_text(field: &str, text: &str, max: usize) -> Result<(), OutOfBounds> {
    if text.len() > max {
        return fail(field, format!("{} bytes (at most {max})", text.len()));
    }
    if let Some(c) = text.chars().find(|c| c.is_control()) {
        return fail(field, format!("holds the control character {:?}", c));
    }
    Ok(())
}

/// A number within `[lo, hi]` (finite).
fn check_range(field: &str, x: f64, lo: f64, hi: f64) -> Result<(), OutOfBounds> {
    if !x.is_finite() {
        return fail(field, "not a finite number");
    }
    if !(lo..=hi).contains(&x) {
        return fail(field, format!("{x} is outside [{lo}, {hi}]"));
    }
    Ok(())
}

fn check_opt(field: &str, x: Option<f64>, lo: f64, hi: f64) -> Result<(), OutOfBounds> {
    x.map_or(Ok(()), |x| check_range(field, x, lo, hi))
}

fn check_count(field: &str, n: u64, max: u64) -> Result<(), OutOfBounds> {
    if n > max {
        return fail(field, format!("{n} (at most {max})"));
    }
    Ok(())
}

fn check_pose(field: &str, p: &Pose2D) -> Result<(), OutOfBounds> {
    check_range(&format!("{field}.x"), p.x, -MAX_COORDINATE, MAX_COORDINATE)?;
    check_range(&format!("{field}.y"), p.y, -MAX_COORDINATE, MAX_COORDINATE)?;
    check_range(&format!("{field}.theta"), p.theta, -1e6, 1e6)
}

/// The six metrics within their ranges (`docs/metrics.md`): none is negative, `time_in_danger`
/// is a percentage, `travel_time` at most [`MAX_TIME`], the others at most [`MAX_MAGNITUDE`].
pub fn check_metrics(m: &Metrics) -> Result<(), OutOfBounds> {
    let big = MAX_MAGNITUDE;
    check_opt(
        "metrics.min_obstacle_distance",
        m.min_obstacle_distance,
        0.0,
        big,
    )?;
    check_opt("metrics.time_in_danger", m.time_in_danger, 0.0, 100.0)?;
    check_opt("metrics.travel_time", m.travel_time, 0.0, MAX_TIME)?;
    check_opt("metrics.mean_planning_time", m.mean_planning_time, 0.0, big)?;
    check_opt("metrics.path_smoothness", m.path_smoothness, 0.0, big)?;
    check_opt(
        "metrics.velocity_smoothness",
        m.velocity_smoothness,
        0.0,
        big,
    )
}

/// The extra metrics within their ranges: `barn_score` in `[0, 1]`, times at most
/// [`MAX_TIME`], counts at most [`MAX_RECORDS`], the others not negative and at most
/// [`MAX_MAGNITUDE`].
pub fn check_extra_metrics(m: &ExtraMetrics) -> Result<(), OutOfBounds> {
    let big = MAX_MAGNITUDE;
    check_opt("extra_metrics.path_length", m.path_length, 0.0, big)?;
    check_opt("extra_metrics.path_efficiency", m.path_efficiency, 0.0, big)?;
    check_opt("extra_metrics.barn_score", m.barn_score, 0.0, 1.0)?;
    check_opt("extra_metrics.jerk", m.jerk, 0.0, big)?;
    check_opt(
        "extra_metrics.angle_over_length",
        m.angle_over_length,
        0.0,
        big,
    )?;
    check_opt("extra_metrics.stop_time", m.stop_time, 0.0, MAX_TIME)?;
    if let Some(n) = m.collisions {
        check_count("extra_metrics.collisions", n, MAX_RECORDS)?;
    }
    if let Some(n) = m.recoveries {
        check_count("extra_metrics.recoveries", n, MAX_RECORDS)?;
    }
    check_opt(
        "extra_metrics.min_person_distance",
        m.min_person_distance,
        -MAX_MAGNITUDE,
        big,
    )?;
    for (name, share) in [
        ("intimate_zone_time", m.intimate_zone_time),
        ("personal_zone_time", m.personal_zone_time),
    ] {
        check_opt(&format!("extra_metrics.{name}"), share, 0.0, 100.0)?;
    }
    check_opt(
        "extra_metrics.min_time_to_collision",
        m.min_time_to_collision,
        0.0,
        MAX_TIME,
    )?;
    for (name, count) in [
        ("personal_space_intrusions", m.personal_space_intrusions),
        ("person_collisions", m.person_collisions),
    ] {
        if let Some(n) = count {
            check_count(&format!("extra_metrics.{name}"), n, MAX_RECORDS)?;
        }
    }
    Ok(())
}

/// Every bound of a report: its names and texts, times, counts, poses and metrics, its task
/// and labels ([`crate::task`]).
pub fn check_report(r: &RunReport) -> Result<(), OutOfBounds> {
    check_text("robot", &r.robot, MAX_NAME)?;
    check_text("run_id", &r.run_id, MAX_NAME)?;
    check_text("planner", &r.planner, MAX_NAME)?;
    if let Some(map) = &r.map {
        check_text("map", map, MAX_NAME)?;
    }
    check_text("reason", &r.reason, MAX_REASON)?;
    check_text("agent", &r.agent, MAX_NAME)?;
    if let Some(why) = &r.reference_unavailable {
        check_text("reference_unavailable", why, MAX_REASON)?;
    }
    if let Some(task) = &r.task {
        crate::task::check_task(task).map_err(|e| OutOfBounds {
            field: "task".into(),
            problem: e.to_string(),
        })?;
    }
    crate::task::check_labels(&r.labels).map_err(|e| OutOfBounds {
        field: "labels".into(),
        problem: e.to_string(),
    })?;
    if r.rejected_messages.len() > MAX_REJECTED_TOPICS {
        return fail(
            "rejected_messages",
            format!(
                "{} topics (at most {MAX_REJECTED_TOPICS})",
                r.rejected_messages.len()
            ),
        );
    }
    for (topic, &n) in &r.rejected_messages {
        check_text("rejected_messages", topic, MAX_NAME)?;
        check_count("rejected_messages", n, MAX_RECORDS)?;
    }
    if let Some(s) = &r.sources {
        check_text("sources.map_frame", &s.map_frame, MAX_NAME)?;
        check_text("sources.base_frame", &s.base_frame, MAX_NAME)?;
        check_text("sources.distance_frame", &s.distance_frame, MAX_NAME)?;
        if let Some(c) = &s.commands {
            check_text("sources.commands", c, MAX_NAME)?;
        }
    }
    if let Some(n) = &r.nav2 {
        check_text("nav2.action", &n.action, MAX_NAME)?;
        check_text("nav2.goal_id", &n.goal_id, MAX_NAME)?;
        if let Some(s) = &n.status {
            check_text("nav2.status", s, MAX_NAME)?;
        }
        if let Some(k) = n.recoveries {
            check_count("nav2.recoveries", k, MAX_RECORDS)?;
        }
        check_opt(
            "nav2.distance_remaining",
            n.distance_remaining,
            0.0,
            MAX_MAGNITUDE,
        )?;
        check_opt("nav2.navigation_time", n.navigation_time, 0.0, MAX_TIME)?;
    }
    if let Some(c) = &r.contacts {
        check_text("contacts.source", &c.source, MAX_NAME)?;
        check_range("contacts.tolerance", c.tolerance, 0.0, 1e3)?;
    }
    check_range("started_at", r.started_at, 0.0, MAX_TIME)?;
    check_range("ended_at", r.ended_at, 0.0, MAX_TIME)?;
    if r.ended_at < r.started_at {
        return fail(
            "ended_at",
            format!("{} is before started_at {}", r.ended_at, r.started_at),
        );
    }
    check_opt("started_wall", r.started_wall, 0.0, MAX_TIME)?;
    check_opt("ended_wall", r.ended_wall, 0.0, MAX_TIME)?;
    if let (Some(a), Some(b)) = (r.started_wall, r.ended_wall) {
        if b < a {
            return fail("ended_wall", format!("{b} is before started_wall {a}"));
        }
    }
    check_count("records", r.records, MAX_RECORDS)?;
    check_count("rejected_records", r.rejected_records, MAX_RECORDS)?;
    check_count("samples_dropped", r.samples_dropped, MAX_RECORDS)?;
    check_range("d_safe", r.d_safe, 0.0, 1e3)?;
    check_opt("robot_radius", r.robot_radius, 0.0, 1e3)?;
    check_opt("reference_speed", r.reference_speed, 0.0, 1e3)?;
    check_opt("person_radius", r.person_radius, 0.0, 1e3)?;
    check_opt("reference_length", r.reference_length, 0.0, MAX_MAGNITUDE)?;
    if let Some(start) = &r.start {
        check_pose("start", start)?;
    }
    check_pose("goal", &r.goal)?;
    check_metrics(&r.metrics)?;
    check_extra_metrics(&r.extra_metrics)
}

/// One live record: its time, pose, velocities, distance and compute time within bounds.
pub fn check_record(field: &str, r: &Record) -> Result<(), OutOfBounds> {
    check_named(field, &record_ranges(r))?;
    if r.people.len() > MAX_PEOPLE {
        return fail(
            format!("{field}.people"),
            format!("{} people (at most {MAX_PEOPLE})", r.people.len()),
        );
    }
    for (i, p) in r.people.iter().enumerate() {
        check_person(&format!("{field}.people[{i}]"), p)?;
    }
    Ok(())
}

/// Each value of a record with its name and bounds (`None`: undefined, in bounds).
fn record_ranges(r: &Record) -> [(&'static str, Option<f64>, f64, f64); 8] {
    [
        ("t", Some(r.t), 0.0, MAX_TIME),
        ("x", Some(r.x), -MAX_COORDINATE, MAX_COORDINATE),
        ("y", Some(r.y), -MAX_COORDINATE, MAX_COORDINATE),
        ("theta", Some(r.theta), -1e6, 1e6),
        ("v", Some(r.v), -MAX_MAGNITUDE, MAX_MAGNITUDE),
        ("omega", Some(r.omega), -MAX_MAGNITUDE, MAX_MAGNITUDE),
        ("d", r.d, 0.0, MAX_MAGNITUDE),
        ("c", r.c, 0.0, MAX_MAGNITUDE),
    ]
}

/// Whether every value of a record, its people's included, is in bounds, at the cost of
/// comparisons.
fn plain_record_in_bounds(r: &Record) -> bool {
    r.people.len() <= MAX_PEOPLE
        && in_bounds(&record_ranges(r))
        && r.people.iter().all(|p| in_bounds(&person_ranges(p)))
}

/// Whether each value (`None`: undefined) is finite and within its bounds.
fn in_bounds(ranges: &[(&'static str, Option<f64>, f64, f64)]) -> bool {
    ranges
        .iter()
        .all(|&(_, v, lo, hi)| v.is_none_or(|v| v.is_finite() && (lo..=hi).contains(&v)))
}

/// Each value of `ranges` (named, `None`: undefined) within its bounds, as `field.name`. The
/// name is written only for the error: a batch of records in bounds, or a people tracker's
/// every person of every message, costs comparisons, no formatting.
fn check_named(
    field: &str,
    ranges: &[(&'static str, Option<f64>, f64, f64)],
) -> Result<(), OutOfBounds> {
    for &(name, value, lo, hi) in ranges {
        let Some(value) = value else { continue };
        if !(value.is_finite() && (lo..=hi).contains(&value)) {
            return check_range(&format!("{field}.{name}"), value, lo, hi);
        }
    }
    Ok(())
}

/// Each value of a person with its name and bounds.
fn person_ranges(p: &Person) -> [(&'static str, Option<f64>, f64, f64); 4] {
    [
        ("x", Some(p.x), -MAX_COORDINATE, MAX_COORDINATE),
        ("y", Some(p.y), -MAX_COORDINATE, MAX_COORDINATE),
        ("vx", Some(p.vx), -MAX_MAGNITUDE, MAX_MAGNITUDE),
        ("vy", Some(p.vy), -MAX_MAGNITUDE, MAX_MAGNITUDE),
    ]
}

/// A person at a record: its position within [`MAX_COORDINATE`], its velocity within
/// [`MAX_MAGNITUDE`] (the agent refuses a people message with one beyond, the aggregator a
/// record).
pub fn check_person(field: &str, p: &Person) -> Result<(), OutOfBounds> {
    check_named(field, &person_ranges(p))
}

/// Every bound of a batch of live records.
pub fn check_batch(b: &SampleBatch) -> Result<(), OutOfBounds> {
    check_text("robot", &b.robot, MAX_NAME)?;
    check_text("run_id", &b.run_id, MAX_NAME)?;
    if let Some(map) = &b.map {
        check_text("map", map, MAX_NAME)?;
    }
    if b.records.len() > MAX_BATCH_RECORDS {
        return fail(
            "records",
            format!("{} records (at most {MAX_BATCH_RECORDS})", b.records.len()),
        );
    }
    check_count("dropped", b.dropped, MAX_RECORDS)?;
    if let Some(o) = b.wall_offset {
        check_range("wall_offset", o, -MAX_TIME, MAX_TIME)?;
    }
    for (i, r) in b.records.iter().enumerate() {
        if !plain_record_in_bounds(r) {
            check_record(&format!("records[{i}]"), r)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report() -> RunReport {
        RunReport::builder("bot1", "run-1", "dwa")
            .map("office02")
            .times(100.0, 112.5)
            .records(100)
            .metrics(Metrics {
                travel_time: Some(12.5),
                time_in_danger: Some(40.0),
                ..Metrics::default()
            })
            .build()
    }

    #[test]
    fn an_ordinary_report_is_within_bounds() {
        assert_eq!(check_report(&report()), Ok(()));
    }

    #[test]
    fn absurd_values_are_out_of_bounds_and_say_which_field() {
        type Change = Box<dyn Fn(&mut RunReport)>;
        let cases: Vec<(&str, Change)> = vec![
            (
                "metrics.time_in_danger",
                Box::new(|r| r.metrics.time_in_danger = Some(5000.0)),
            ),
            (
                "metrics.travel_time",
                Box::new(|r| r.metrics.travel_time = Some(-1.0)),
            ),
            (
                "metrics.travel_time",
                Box::new(|r| r.metrics.travel_time = Some(1e200)),
            ),
            (
                "metrics.path_smoothness",
                Box::new(|r| r.metrics.path_smoothness = Some(1e39)),
            ),
            ("d_safe", Box::new(|r| r.d_safe = -1e308)),
            ("started_at", Box::new(|r| r.started_at = -1e300)),
            ("ended_at", Box::new(|r| r.ended_at = 1e300)),
            ("ended_at", Box::new(|r| r.ended_at = 99.0)),
            ("records", Box::new(|r| r.records = u64::MAX)),
            (
                "extra_metrics.barn_score",
                Box::new(|r| r.extra_metrics.barn_score = Some(1.5)),
            ),
            (
                "extra_metrics.collisions",
                Box::new(|r| r.extra_metrics.collisions = Some(u64::MAX)),
            ),
            (
                "extra_metrics.personal_zone_time",
                Box::new(|r| r.extra_metrics.personal_zone_time = Some(100.5)),
            ),
            (
                "extra_metrics.min_time_to_collision",
                Box::new(|r| r.extra_metrics.min_time_to_collision = Some(-1.0)),
            ),
            (
                "extra_metrics.person_collisions",
                Box::new(|r| r.extra_metrics.person_collisions = Some(u64::MAX)),
            ),
            ("person_radius", Box::new(|r| r.person_radius = Some(-0.3))),
            (
                "planner",
                Box::new(|r| r.planner = "dwa\u{1b}]0;owned\u{7}".into()),
            ),
            ("map", Box::new(|r| r.map = Some("m\r".into()))),
            (
                "reason",
                Box::new(|r| r.reason = "x".repeat(MAX_REASON + 1)),
            ),
            ("goal.x", Box::new(|r| r.goal.x = 1e300)),
            (
                "labels",
                Box::new(|r| {
                    r.labels.insert("k".into(), "v\u{1b}".into());
                }),
            ),
        ];
        for (field, change) in cases {
            let mut r = report();
            change(&mut r);
            let e = check_report(&r).expect_err(field);
            assert_eq!(e.field, field, "{e}");
        }
    }

    #[test]
    fn a_batch_is_bounded_in_records_and_values() {
        let rec = Record {
            people: Vec::new(),
            t: 10.0,
            x: 1.0,
            y: 2.0,
            theta: 0.1,
            v: 0.5,
            omega: 0.0,
            d: Some(0.4),
            c: Some(0.01),
        };
        let mut b = SampleBatch {
            robot: "bot1".into(),
            run_id: "run-1".into(),
            map: None,
            seq: 0,
            records: vec![rec.clone(); 3],
            dropped: 0,
            wall_offset: Some(1.7e9),
        };
        assert_eq!(check_batch(&b), Ok(()));
        b.records[2].d = Some(-1.0);
        assert_eq!(check_batch(&b).unwrap_err().field, "records[2].d");
        b.records = vec![rec.clone(); MAX_BATCH_RECORDS + 1];
        assert_eq!(check_batch(&b).unwrap_err().field, "records");
        // People: at most MAX_PEOPLE at a record, each within the coordinates' bounds.
        let person = crate::report::Person {
            x: 1.0,
            y: 2.0,
            vx: 0.5,
            vy: 0.0,
        };
        let mut crowded = rec;
        crowded.people = vec![person; MAX_PEOPLE];
        b.records = vec![crowded.clone()];
        assert_eq!(check_batch(&b), Ok(()));
        b.records[0].people.push(person);
        assert_eq!(check_batch(&b).unwrap_err().field, "records[0].people");
        b.records[0].people = vec![crate::report::Person { x: 2e7, ..person }];
        assert_eq!(check_batch(&b).unwrap_err().field, "records[0].people[0].x");
        b.records[0].people = vec![crate::report::Person {
            vy: f64::NAN,
            ..person
        }];
        assert_eq!(
            check_batch(&b).unwrap_err().field,
            "records[0].people[0].vy"
        );
    }

    #[test]
    fn sizes_are_checked_before_parsing() {
        assert!(check_size("report", MAX_REPORT_BYTES, MAX_REPORT_BYTES).is_ok());
        let e = check_size("report", MAX_REPORT_BYTES + 1, MAX_REPORT_BYTES).unwrap_err();
        assert_eq!(e.to_string(), "report: 262145 bytes (at most 262144)");
    }
}
