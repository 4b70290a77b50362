//! Property test: the engine's social metrics equal their definitions in `docs/metrics.md`
//! ("People"), computed here a second time over the whole list of records, by other means
//! (interval sums instead of open runs, merged intervals for intrusions, nalgebra vectors for
//! the closing speed).

use fleet_core::metrics::{MetricsEngine, Record};
use fleet_proto::metrics::ExtraMetrics;
use fleet_proto::report::Person;
use nalgebra::Vector2;
use proptest::prelude::*;

const ROBOT: f64 = 0.25;

struct Social {
    min_person_distance: Option<f64>,
    intimate_zone_time: Option<f64>,
    personal_zone_time: Option<f64>,
    intrusions: Option<u64>,
    ttc: Option<f64>,
    collisions: Option<u64>,
}

fn batch(records: &[Record], person: f64) -> Social {
    let n = records.len();
    let seen = records.iter().any(|r| !r.people.is_empty());
    if !seen {
        return Social {
            min_person_distance: None,
            intimate_zone_time: None,
            personal_zone_time: None,
            intrusions: None,
            ttc: None,
            collisions: None,
        };
    }
    let t: Vec<f64> = records.iter().map(|r| r.t).collect();
    // The nearest centre at each record (infinite without people).
    let centre: Vec<f64> = records
        .iter()
        .map(|r| {
            r.people
                .iter()
                .map(|p| Vector2::new(p.x - r.x, p.y - r.y).norm())
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let edge: Vec<f64> = centre.iter().map(|c| c - ROBOT - person).collect();
    let min_edge = edge.iter().cloned().fold(f64::INFINITY, f64::min);

    // A zone's time: every interval between two consecutive records both inside.
    let travel = t[n - 1] - t[0];
    let zone = |limit: f64| {
        let inside: f64 = (1..n)
            .filter(|&k| centre[k - 1] < limit && centre[k] < limit)
            .map(|k| t[k] - t[k - 1])
            .sum();
        (travel > 0.0).then(|| inside / travel * 100.0)
    };

    // Intrusions: the intervals inside [entry, first record outside), merged when the gap
    // between one's end and the next's entry is under 2 s.
    let mut intervals: Vec<(f64, Option<f64>)> = Vec::new();
    for k in 0..n {
        let inside = centre[k] < 1.2;
        let before = k > 0 && centre[k - 1] < 1.2;
        if inside && !before {
            intervals.push((t[k], None));
        }
        if !inside && before {
            if let Some(last) = intervals.last_mut() {
                last.1 = Some(t[k]);
            }
        }
    }
    let mut merged = 0u64;
    let mut last_exit: Option<f64> = None;
    for (entry, exit) in intervals {
        if !last_exit.is_some_and(|x| entry - x < 2.0) {
            merged += 1;
        }
        last_exit = exit;
    }

    // Time to collision: every record and person.
    let mut ttc: Option<f64> = None;
    for r in records {
        let robot_v = Vector2::new(r.theta.cos(), r.theta.sin()) * r.v;
        for p in &r.people {
            let rel = Vector2::new(p.x - r.x, p.y - r.y);
            let e = rel.norm() - ROBOT - person;
            if e <= 0.0 {
                continue;
            }
            let closing = -(Vector2::new(p.vx, p.vy) - robot_v).dot(&rel.normalize());
            if closing > 0.05 && e / closing <= 5.0 {
                ttc = Some(ttc.map_or(e / closing, |m: f64| m.min(e / closing)));
            }
        }
    }

    // Overlaps: records with e <= 0 whose record before had none.
    let collisions = (0..n)
        .filter(|&k| edge[k] <= 0.0 && (k == 0 || edge[k - 1] > 0.0))
        .count() as u64;

    Social {
        min_person_distance: Some(min_edge),
        intimate_zone_time: zone(0.45),
        personal_zone_time: zone(1.2),
        intrusions: Some(merged),
        ttc,
        collisions: Some(collisions),
    }
}

fn close(a: Option<f64>, b: Option<f64>) -> bool {
    match (a, b) {
        (None, None) => true,
        (Some(a), Some(b)) => (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0),
        _ => false,
    }
}

fn person() -> impl Strategy<Value = Person> {
    (-4.0..4.0f64, -4.0..4.0f64, -1.5..1.5f64, -1.5..1.5f64).prop_map(|(x, y, vx, vy)| Person {
        x,
        y,
        vx,
        vy,
    })
}

/// Records 0.05 .. 1.5 s apart, the robot in a 4 m square, 0 .. 4 people around it (none at
/// about a third of the records).
fn records() -> impl Strategy<Value = Vec<Record>> {
    prop::collection::vec(
        (
            0.05..1.5f64,
            -2.0..2.0f64,
            -2.0..2.0f64,
            -3.2..3.2f64,
            -0.2..1.0f64,
            prop::collection::vec(person(), 0..5),
            prop::bool::weighted(0.3),
        ),
        1..60,
    )
    .prop_map(|steps| {
        let mut t = 0.0;
        steps
            .into_iter()
            .map(|(dt, x, y, theta, v, people, blind)| {
                t += dt;
                Record {
                    t,
                    x,
                    y,
                    theta,
                    v,
                    people: if blind { Vec::new() } else { people },
                    ..Record::default()
                }
            })
            .collect()
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn the_engine_equals_the_batch_definitions(rs in records(), person in 0.0..0.5f64) {
        let mut engine = MetricsEngine::with_robot_radius(0.5, ROBOT).unwrap();
        engine.set_person_radius(person).unwrap();
        for r in &rs {
            engine.push(r).unwrap();
        }
        let got: ExtraMetrics = engine.extra_metrics();
        let want = batch(&rs, person);
        prop_assert!(close(got.min_person_distance, want.min_person_distance),
            "min_person_distance {:?} {:?}", got.min_person_distance, want.min_person_distance);
        prop_assert!(close(got.intimate_zone_time, want.intimate_zone_time),
            "intimate {:?} {:?}", got.intimate_zone_time, want.intimate_zone_time);
        prop_assert!(close(got.personal_zone_time, want.personal_zone_time),
            "personal {:?} {:?}", got.personal_zone_time, want.personal_zone_time);
        prop_assert_eq!(got.personal_space_intrusions, want.intrusions);
        prop_assert!(close(got.min_time_to_collision, want.ttc),
            "ttc {:?} {:?}", got.min_time_to_collision, want.ttc);
        prop_assert_eq!(got.person_collisions, want.collisions);
        // A checkpoint of the engine reads back with the same social metrics.
        let back: MetricsEngine =
            serde_json::from_str(&serde_json::to_string(&engine).unwrap()).unwrap();
        prop_assert_eq!(back.extra_metrics(), got);
    }
}
