//! People: the social navigation metrics of one run, one record at a time.
//!
//! A record carries the people the robot's tracker saw (`Record::people`, map frame; see
//! `docs/metrics.md`, "People"). From them and the robot's pose this module keeps, in O(1)
//! state, the six social metrics of `extra_metrics`:
//!
//! | metric | definition |
//! |---|---|
//! | `min_person_distance` | min over records of e = c − r − r_p (c the centre distance to the nearest person) |
//! | `intimate_zone_time` | Σ over maximal runs a..b of records with c < 0.45 m of (t_b − t_a), / (t_N − t_1) · 100 |
//! | `personal_zone_time` | the same with c < 1.2 m |
//! | `personal_space_intrusions` | entries into c < 1.2 m; an entry less than 2 s after the previous exit continues it |
//! | `min_time_to_collision` | min of e_j / s_j over records and people with e_j > 0, closing speed s_j > 0.05 m/s and e_j / s_j <= 5 s |
//! | `person_collisions` | entries into e <= 0 |
//!
//! The metrics engine ([`crate::metrics::MetricsEngine`]) feeds it every accepted record; it
//! is the only implementation, live and offline.

use fleet_proto::metrics::ExtraMetrics;
use fleet_proto::report::{Person, Record};
use serde::{Deserialize, Serialize};

/// The radius a person counts with when the settings give none, metres (arena-evaluation's).
pub const DEFAULT_PERSON_RADIUS: f64 = 0.3;
/// Hall's intimate zone: centre distances below this, metres.
pub const INTIMATE_ZONE: f64 = 0.45;
/// Hall's personal zone: centre distances below this, metres.
pub const PERSONAL_ZONE: f64 = 1.2;
/// An entry into the personal zone less than this after the previous exit continues the same
/// intrusion, seconds.
pub const INTRUSION_GAP: f64 = 2.0;
/// A person and the robot approach when they close faster than this, m/s.
pub const CLOSING_SPEED: f64 = 0.05;
/// Times to collision beyond this are not counted, seconds.
pub const TTC_HORIZON: f64 = 5.0;

/// What one record says about its people: the nearest centre distance, the smallest
/// edge-to-edge distance and the smallest time to collision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AtRecord {
    /// Centre-to-centre distance to the nearest person, metres.
    pub centre: f64,
    /// Edge-to-edge distance to the nearest person (`centre − r − r_p`), metres.
    pub edge: f64,
    /// The smallest time to collision over the people on a closing course, seconds.
    pub time_to_collision: Option<f64>,
}

/// The centre-to-centre distance from the robot at `r` to person `p`, metres.
pub fn centre_distance(r: &Record, p: &Person) -> f64 {
    let (dx, dy) = (p.x - r.x, p.y - r.y);
    (dx * dx + dy * dy).sqrt()
}

/// The people of `r` seen from the robot of radius `robot_radius`, people of radius
/// `person_radius`; `None` when the record has no person. The robot moves at `r.v` along
/// its heading `r.theta`; every velocity is held constant for the time to collision.
pub fn at_record(r: &Record, robot_radius: f64, person_radius: f64) -> Option<AtRecord> {
    if r.people.is_empty() {
        return None;
    }
    let radii = robot_radius + person_radius;
    let (sin, cos) = r.theta.sin_cos();
    let (rvx, rvy) = (r.v * cos, r.v * sin);
    let mut nearest = f64::INFINITY;
    let mut ttc: Option<f64> = None;
    for p in &r.people {
        let (dx, dy) = (p.x - r.x, p.y - r.y);
        let c = centre_distance(r, p);
        nearest = nearest.min(c);
        let e = c - radii;
        if e > 0.0 {
            // The closing speed: minus the rate of change of c.
            let closing = -(dx * (p.vx - rvx) + dy * (p.vy - rvy)) / c;
            if closing > CLOSING_SPEED {
                let t = e / closing;
                if t <= TTC_HORIZON {
                    ttc = Some(ttc.map_or(t, |m| m.min(t)));
                }
            }
        }
    }
    Some(AtRecord {
        centre: nearest,
        edge: nearest - radii,
        time_to_collision: ttc,
    })
}

/// One record of the personal zone's intrusions: the record at `t` is `inside` the zone or
/// not, `in_zone` says whether the record before was (and becomes this one's), `last_exit` is
/// the time of the first record outside after the last one inside. Whether this record begins
/// an intrusion: it enters the zone, and not less than [`INTRUSION_GAP`] after the last exit.
fn intrusion_step(inside: bool, t: f64, in_zone: &mut bool, last_exit: &mut Option<f64>) -> bool {
    let begins = inside && !*in_zone && !last_exit.is_some_and(|exit| t - exit < INTRUSION_GAP);
    if !inside && *in_zone {
        *last_exit = Some(t);
    }
    *in_zone = inside;
    begins
}

/// Where a run's intrusions into the personal zone begin: the positions in `records` of the
/// records that begin one, as `personal_space_intrusions` counts them (as many as it counts).
/// The records are taken as the metrics engine takes them: one that is not finite, or not
/// after the last one taken, is left out (its position is never among those returned). The
/// zone is one of centre distances: the radii play no part in it.
pub fn intrusion_entries<'a>(records: impl IntoIterator<Item = &'a Record>) -> Vec<usize> {
    let mut entries = Vec::new();
    let (mut in_zone, mut last_exit, mut last_t) = (false, None, None::<f64>);
    for (i, r) in records.into_iter().enumerate() {
        if crate::metrics::check(r).is_err() || last_t.is_some_and(|t| r.t <= t) {
            continue;
        }
        last_t = Some(r.t);
        let centre = at_record(r, 0.0, 0.0).map_or(f64::INFINITY, |a| a.centre);
        if intrusion_step(centre < PERSONAL_ZONE, r.t, &mut in_zone, &mut last_exit) {
            entries.push(i);
        }
    }
    entries
}

/// A zone's time: maximal runs of records inside it, as `time_in_danger` integrates.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
struct ZoneTime {
    /// Time of the first record of the run inside still open, if any.
    start: Option<f64>,
    /// The closed runs' time, seconds.
    time: f64,
}

impl ZoneTime {
    /// The record at `t` is `inside` or not; `previous` is the time of the record before
    /// (there is one whenever a run inside is open). As `time_in_danger` counts.
    fn push(&mut self, inside: bool, t: f64, previous: Option<f64>, overflowed: &mut bool) {
        let previous = previous.unwrap_or(t);
        crate::metrics::time_inside(
            &mut self.start,
            &mut self.time,
            overflowed,
            inside,
            t,
            previous,
        );
    }

    /// The time so far, a run still open counted up to `t_last`.
    fn total(&self, t_last: f64) -> f64 {
        self.time + self.start.map_or(0.0, |s| t_last - s)
    }
}

/// The social metrics' running state of one run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SocialState {
    /// The people's radius, metres.
    person_radius: f64,
    /// Whether any accepted record had a person.
    seen: bool,
    /// The smallest edge-to-edge distance so far (`None` before any person: the state stays
    /// finite, so that a checkpoint reads back).
    edge_min: Option<f64>,
    intimate: ZoneTime,
    personal: ZoneTime,
    intrusions: u64,
    in_personal: bool,
    /// Time of the first record outside the personal zone after the last time inside.
    last_exit: Option<f64>,
    ttc_min: Option<f64>,
    person_collisions: u64,
    in_person_contact: bool,
    overflowed: bool,
}

impl Default for SocialState {
    fn default() -> SocialState {
        SocialState::new(DEFAULT_PERSON_RADIUS)
    }
}

impl SocialState {
    /// A run's state with people of radius `person_radius` (checked by the caller).
    pub fn new(person_radius: f64) -> SocialState {
        SocialState {
            person_radius,
            seen: false,
            edge_min: None,
            intimate: ZoneTime::default(),
            personal: ZoneTime::default(),
            intrusions: 0,
            in_personal: false,
            last_exit: None,
            ttc_min: None,
            person_collisions: 0,
            in_person_contact: false,
            overflowed: false,
        }
    }

    /// The people's radius, metres.
    pub fn person_radius(&self) -> f64 {
        self.person_radius
    }

    /// One accepted record; `previous` is the time of the accepted record before it.
    pub fn push(&mut self, r: &Record, previous: Option<f64>, robot_radius: f64) {
        // A record without people outside every zone changes nothing: the common case of a
        // robot without a people tracker costs one test.
        let idle = !self.in_personal
            && !self.in_person_contact
            && self.intimate.start.is_none()
            && self.personal.start.is_none();
        if r.people.is_empty() && idle {
            return;
        }
        let at = at_record(r, robot_radius, self.person_radius);
        let centre = at.map_or(f64::INFINITY, |a| a.centre);
        let o = &mut self.overflowed;
        self.intimate.push(centre < INTIMATE_ZONE, r.t, previous, o);
        self.personal.push(centre < PERSONAL_ZONE, r.t, previous, o);
        if intrusion_step(
            centre < PERSONAL_ZONE,
            r.t,
            &mut self.in_personal,
            &mut self.last_exit,
        ) {
            self.intrusions += 1;
        }
        let contact = at.is_some_and(|a| a.edge <= 0.0);
        if contact && !self.in_person_contact {
            self.person_collisions += 1;
        }
        self.in_person_contact = contact;
        if let Some(a) = at {
            self.seen = true;
            self.edge_min = Some(self.edge_min.map_or(a.edge, |m| m.min(a.edge)));
            if let Some(t) = a.time_to_collision {
                self.ttc_min = Some(self.ttc_min.map_or(t, |m| m.min(t)));
            }
        }
    }

    /// Writes the social metrics of the run so far into `extra`: all absent when no person was
    /// seen; the zone times absent when the travel time `travel_time` (the last record at
    /// `t_last`) is not above 0, as `time_in_danger` is.
    pub fn fill(&self, extra: &mut ExtraMetrics, travel_time: f64, t_last: f64) {
        if !self.seen {
            return;
        }
        let share = |zone: &ZoneTime| {
            (travel_time > 0.0 && !self.overflowed)
                .then(|| zone.total(t_last) / travel_time * 100.0)
                .filter(|s| s.is_finite())
        };
        extra.min_person_distance = self.edge_min.filter(|e| e.is_finite());
        extra.intimate_zone_time = share(&self.intimate);
        extra.personal_zone_time = share(&self.personal);
        extra.personal_space_intrusions = Some(self.intrusions);
        extra.min_time_to_collision = self.ttc_min;
        extra.person_collisions = Some(self.person_collisions);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(t: f64, x: f64, people: &[(f64, f64)]) -> Record {
        Record {
            t,
            x,
            people: people
                .iter()
                .map(|&(x, y)| Person {
                    x,
                    y,
                    ..Person::default()
                })
                .collect(),
            ..Record::default()
        }
    }

    /// A person with a velocity.
    fn moving(x: f64, y: f64, vx: f64, vy: f64) -> Person {
        Person { x, y, vx, vy }
    }

    /// The engine's extra metrics over `records`, robot radius 0.25 m, people 0.3 m.
    fn social(records: &[Record]) -> ExtraMetrics {
        let mut e = crate::metrics::MetricsEngine::with_robot_radius(0.5, 0.25).unwrap();
        for r in records {
            e.push(r).unwrap();
        }
        e.extra_metrics()
    }

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() < 1e-9)
    }

    #[test]
    fn a_run_without_people_has_no_social_metric() {
        let rs: Vec<Record> = (0..5).map(|k| record(k as f64, k as f64, &[])).collect();
        let m = social(&rs);
        for metric in fleet_proto::metrics::ExtraMetric::SOCIAL {
            assert_eq!(m.get(metric), None, "{}", metric.name());
        }
        assert_eq!(m.path_length, Some(4.0));
    }

    #[test]
    fn one_person_standing_as_the_robot_drives_past() {
        // Person at (5, 0.5); the robot along y = 0 at 1 m/s, a record every 0.5 s, t = x.
        // c = sqrt((t - 5)^2 + 0.25); r + r_p = 0.55.
        let rs: Vec<Record> = (0..=20)
            .map(|k| {
                let t = k as f64 * 0.5;
                Record {
                    v: 1.0,
                    people: vec![moving(5.0, 0.5, 0.0, 0.0)],
                    ..record(t, t, &[])
                }
            })
            .collect();
        let m = social(&rs);
        // Nearest at t = 5: c = 0.5, e = -0.05: one overlap (t = 4.5 has c = 0.707).
        assert!(close(m.min_person_distance, -0.05));
        assert_eq!(m.person_collisions, Some(1));
        // Personal zone (c < 1.2: |t - 5| < 1.0909): records t = 4.0 .. 6.0, 2 s of 10.
        assert!(close(m.personal_zone_time, 20.0));
        assert_eq!(m.personal_space_intrusions, Some(1));
        // Intimate zone (c < 0.45): never, c >= 0.5.
        assert_eq!(m.intimate_zone_time, Some(0.0));
        // The robot closes on the person at (5 - t) / c; e / that is least at t = 4.5:
        // (c^2 - 0.55 c) / 0.5 with c^2 = 0.5, = 1 - 1.1 sqrt(0.5). (t = 4: 0.635.)
        assert!(close(m.min_time_to_collision, 1.0 - 1.1 * 0.5f64.sqrt()));
    }

    #[test]
    fn a_person_crossing_in_front_of_a_standing_robot() {
        // The robot stands at the origin; a person walks along y = 1 at 1 m/s, at x = t - 5;
        // a record every 0.1 s for 10 s. c = sqrt((t - 5)^2 + 1).
        let rs: Vec<Record> = (0..=100)
            .map(|k| {
                let t = k as f64 * 0.1;
                Record {
                    people: vec![moving(t - 5.0, 1.0, 1.0, 0.0)],
                    ..record(t, 0.0, &[])
                }
            })
            .collect();
        let m = social(&rs);
        assert!(close(m.min_person_distance, 1.0 - 0.55));
        assert_eq!(m.person_collisions, Some(0));
        // c < 1.2 for |t - 5| < 0.663: records t = 4.4 .. 5.6, 1.2 s of 10 s.
        assert!(close(m.personal_zone_time, 12.0));
        assert_eq!(m.personal_space_intrusions, Some(1));
        assert_eq!(m.intimate_zone_time, Some(0.0));
        // Closing speed s / c with s = 5 - t; TTC = (c - 0.55) c / s, smallest at s = 0.75
        // (7/6), on the grid at s = 0.7 (1.16948) rather than s = 0.8 (1.16957).
        let ttc = |s: f64| {
            let c = (s * s + 1.0).sqrt();
            (c - 0.55) * c / s
        };
        assert!(close(Some(ttc(0.75)), 7.0 / 6.0));
        assert!(ttc(0.7) < ttc(0.8) && ttc(0.7) < ttc(0.6));
        assert!(close(m.min_time_to_collision, ttc(0.7)));
    }

    #[test]
    fn a_person_approaching_head_on() {
        // The robot drives along +x at 0.5 m/s from x = 0; the person walks towards it from
        // x = 10 at 0.5 m/s: c = 10 - t, closing at 1 m/s, TTC = e = 9.45 - t. A record every
        // 0.5 s up to t = 9.5 (e = -0.05: an overlap).
        let rs: Vec<Record> = (0..=19)
            .map(|k| {
                let t = k as f64 * 0.5;
                Record {
                    v: 0.5,
                    people: vec![moving(10.0 - 0.5 * t, 0.0, -0.5, 0.0)],
                    ..record(t, 0.5 * t, &[])
                }
            })
            .collect();
        let m = social(&rs);
        // TTC within 5 s from t = 4.5 on; the least with e > 0 at t = 9: 0.45 s.
        assert!(close(m.min_time_to_collision, 0.45));
        assert!(close(m.min_person_distance, -0.05));
        assert_eq!(m.person_collisions, Some(1));
        // c < 1.2 from t = 9 (c = 1): records 9.0 and 9.5, 0.5 s of 9.5 s.
        assert!(close(m.personal_zone_time, 0.5 / 9.5 * 100.0));
        assert_eq!(m.intimate_zone_time, Some(0.0));
    }

    #[test]
    fn two_people_the_nearest_for_distances_any_for_time_to_collision() {
        // The robot stands at the origin. A stands at (1, 0); B walks from (0, 2) towards the
        // robot at 0.4 m/s. A record a second, t = 0 .. 4: B at y = 2, 1.6, 1.2, 0.8, 0.4.
        let rs: Vec<Record> = (0..=4)
            .map(|k| {
                let t = k as f64;
                Record {
                    people: vec![
                        moving(1.0, 0.0, 0.0, 0.0),
                        moving(0.0, 2.0 - 0.4 * t, 0.0, -0.4),
                    ],
                    ..record(t, 0.0, &[])
                }
            })
            .collect();
        let m = social(&rs);
        // Nearest centre: 1, 1, 1, 0.8, 0.4: always in the personal zone, one intrusion.
        assert!(close(m.personal_zone_time, 100.0));
        assert_eq!(m.personal_space_intrusions, Some(1));
        // The intimate zone at t = 4 only: a run of one record, no time.
        assert_eq!(m.intimate_zone_time, Some(0.0));
        assert!(close(m.min_person_distance, 0.4 - 0.55));
        assert_eq!(m.person_collisions, Some(1));
        // B closes at 0.4 m/s (A not at all): e / 0.4 = 3.625, 2.625, 1.625 (A nearer then),
        // 0.625; at t = 4 B overlaps.
        assert!(close(m.min_time_to_collision, 0.625));
    }

    #[test]
    fn entries_less_than_two_seconds_after_an_exit_continue_the_intrusion() {
        // The robot stands still; a record every 0.1 s. The person is inside (1 m) for
        // t = 0 .. 1.0, outside (3 m) from 1.1, inside again at 3.0 (1.9 s after the exit),
        // outside from 4.0, inside again at 6.1 (2.1 s after): two intrusions.
        let inside = |k: u32| k <= 10 || (30..40).contains(&k) || k >= 61;
        let rs: Vec<Record> = (0..=70)
            .map(|k| {
                let x = if inside(k) { 1.0 } else { 3.0 };
                record(k as f64 * 0.1, 0.0, &[(x, 0.0)])
            })
            .collect();
        let m = social(&rs);
        assert_eq!(m.personal_space_intrusions, Some(2));
        // Inside: 0 .. 1.0, 3.0 .. 3.9, 6.1 .. 7.0: 1.0 + 0.9 + 0.9 of 7 s.
        assert!(close(m.personal_zone_time, 2.8 / 7.0 * 100.0));
        // An exit at 1.1 and a return at 3.2 (2.1 s) would be two.
        let inside = |k: u32| k <= 10 || k >= 32;
        let rs: Vec<Record> = (0..=40)
            .map(|k| {
                let x = if inside(k) { 1.0 } else { 3.0 };
                record(k as f64 * 0.1, 0.0, &[(x, 0.0)])
            })
            .collect();
        assert_eq!(social(&rs).personal_space_intrusions, Some(2));
    }

    #[test]
    fn intrusion_entries_are_where_the_intrusions_begin_as_many_as_counted() {
        // The records of the test above: inside for k <= 10, 30 .. 39 (1.9 s after the exit:
        // the same intrusion) and from 61 on; then inside for k <= 10 and from 32 on.
        let runs = [
            (
                (0..=70u32)
                    .map(|k| k <= 10 || (30..40).contains(&k) || k >= 61)
                    .collect::<Vec<_>>(),
                vec![0, 61],
            ),
            (
                (0..=40u32).map(|k| k <= 10 || k >= 32).collect(),
                vec![0, 32],
            ),
            // Never inside; inside from the second record on.
            (vec![false; 5], vec![]),
            (vec![false, true, true], vec![1]),
        ];
        for (inside, entries) in runs {
            let rs: Vec<Record> = inside
                .iter()
                .enumerate()
                .map(|(k, &i)| record(k as f64 * 0.1, 0.0, &[(if i { 1.0 } else { 3.0 }, 0.0)]))
                .collect();
            assert_eq!(intrusion_entries(&rs), entries);
            assert_eq!(
                social(&rs).personal_space_intrusions,
                Some(entries.len() as u64)
            );
        }
        // Records the engine leaves out are left out here: one not after the one before, one
        // with a person not finite. Outside at t = 0, inside at 5 (the entry at position 2),
        // out again at 6, then (2.5 s after) in at 8.5 (position 6).
        let rs = vec![
            record(0.0, 0.0, &[(3.0, 0.0)]),
            record(0.0, 0.0, &[(1.0, 0.0)]),
            record(5.0, 0.0, &[(1.0, 0.0)]),
            record(6.0, 0.0, &[(3.0, 0.0)]),
            record(7.0, 0.0, &[(f64::NAN, 0.0)]),
            record(7.5, 0.0, &[(3.0, 0.0)]),
            record(8.5, 0.0, &[(0.5, 0.5)]),
        ];
        assert_eq!(intrusion_entries(&rs), [2, 6]);
        let mut e = crate::metrics::MetricsEngine::with_robot_radius(0.5, 0.25).unwrap();
        let rejected = rs.iter().filter(|r| e.push(r).is_err()).count();
        assert_eq!(rejected, 2);
        assert_eq!(e.extra_metrics().personal_space_intrusions, Some(2));
        // A run without people has none.
        let rs: Vec<Record> = (0..5).map(|k| record(k as f64, 0.0, &[])).collect();
        assert!(intrusion_entries(&rs).is_empty());
    }

    #[test]
    fn records_without_people_are_outside_every_zone() {
        // A person at 1 m, then none (a stale tracker), then again: two entries 3 s apart.
        let rs: Vec<Record> = (0..=6)
            .map(|k| {
                let people: &[(f64, f64)] = if k == 3 || k == 4 || k == 5 {
                    &[]
                } else {
                    &[(1.0, 0.0)]
                };
                record(k as f64 * 1.0, 0.0, people)
            })
            .collect();
        let m = social(&rs);
        assert_eq!(m.personal_space_intrusions, Some(2));
        assert_eq!(intrusion_entries(&rs), [0, 6]);
        // Inside 0 .. 2 and 6: 2 s of 6.
        assert!(close(m.personal_zone_time, 2.0 / 6.0 * 100.0));
        assert_eq!(m.min_time_to_collision, None);
    }

    #[test]
    fn the_nearest_person_counts_edge_to_edge() {
        // Robot at the origin, r = 0.25; people at 3 m and 1 m: c = 1, e = 1 - 0.25 - 0.3.
        let a = at_record(&record(0.0, 0.0, &[(3.0, 0.0), (0.0, 1.0)]), 0.25, 0.3).unwrap();
        assert_eq!(a.centre, 1.0);
        assert!((a.edge - 0.45).abs() < 1e-15);
        // Nobody moves: nobody approaches.
        assert_eq!(a.time_to_collision, None);
        assert_eq!(at_record(&record(0.0, 0.0, &[]), 0.25, 0.3), None);
    }
}
