//! Property test: the streaming metrics engine equals the batch formulas of `metrics.md`,
//! written out here a second time over the whole list of records.

use fleet_core::metrics::{MetricsEngine, Record};
use fleet_proto::metrics::Metrics;
use proptest::prelude::*;

/// The six metrics by their batch definitions, over records already known to be valid.
fn batch(records: &[Record], d_safe: f64) -> Metrics {
    let n = records.len();
    if n == 0 {
        return Metrics::default();
    }
    let t: Vec<f64> = records.iter().map(|r| r.t).collect();
    let travel = t[n - 1] - t[0];
    let ds: Vec<f64> = records.iter().filter_map(|r| r.d).collect();
    let d_o = ds.iter().cloned().reduce(f64::min);

    // Maximal runs a..b of consecutive records in danger.
    let danger: Vec<bool> = records
        .iter()
        .map(|r| r.d.is_some_and(|d| d <= d_safe))
        .collect();
    let mut in_danger = 0.0;
    let mut i = 0;
    while i < n {
        if danger[i] {
            let a = i;
            while i + 1 < n && danger[i + 1] {
                i += 1;
            }
            in_danger += t[i] - t[a];
        }
        i += 1;
    }
    let p_o = (travel > 0.0).then(|| in_danger / travel * 100.0);

    let cs: Vec<f64> = records.iter().filter_map(|r| r.c).collect();
    let c = (!cs.is_empty()).then(|| cs.iter().sum::<f64>() / cs.len() as f64);

    let f_ps: f64 = (1..n.saturating_sub(1))
        .map(|i| {
            let ax = records[i + 1].x - 2.0 * records[i].x + records[i - 1].x;
            let ay = records[i + 1].y - 2.0 * records[i].y + records[i - 1].y;
            ax * ax + ay * ay
        })
        .sum();
    let f_vs = (n >= 2).then(|| {
        (0..n - 1)
            .map(|i| (records[i + 1].v - records[i].v).abs() / (t[i + 1] - t[i]))
            .sum::<f64>()
            / (n - 1) as f64
    });
    Metrics {
        min_obstacle_distance: d_o,
        time_in_danger: p_o,
        travel_time: Some(travel),
        mean_planning_time: c,
        path_smoothness: Some(f_ps),
        velocity_smoothness: f_vs,
    }
}

fn close(a: Option<f64>, b: Option<f64>) -> bool {
    match (a, b) {
        (None, None) => true,
        (Some(a), Some(b)) => (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0),
        _ => false,
    }
}

/// A raw record: a time step (which may be zero or negative, making the record invalid), the
/// state, and whether to spoil it with a NaN.
fn raw_record() -> impl Strategy<Value = (f64, Record, bool)> {
    (
        prop_oneof![8 => 0.001f64..2.0, 1 => Just(0.0), 1 => -1.0f64..0.0],
        -50.0f64..50.0,
        -50.0f64..50.0,
        -3.2f64..3.2,
        -1.0f64..2.0,
        // d may be negative: a signed distance, kept.
        prop_oneof![3 => (-0.5f64..2.0).prop_map(Some), 1 => Just(None)],
        prop_oneof![3 => (0.0f64..0.1).prop_map(Some), 1 => Just(None)],
        prop::bool::weighted(0.05),
    )
        .prop_map(|(dt, x, y, theta, v, d, c, spoil)| {
            let r = Record {
                people: Vec::new(),
                t: 0.0,
                x,
                y,
                theta,
                v,
                omega: 0.1,
                d,
                c,
            };
            (dt, r, spoil)
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn streaming_equals_batch(raw in prop::collection::vec(raw_record(), 0..60), d_safe in 0.0f64..1.5) {
        let mut engine = MetricsEngine::new(d_safe).unwrap();
        let mut accepted = Vec::new();
        let mut rejected = 0_u64;
        let mut t = 100.0;
        let mut last_accepted_t = f64::NEG_INFINITY;
        for (dt, mut r, spoil) in raw {
            t += dt;
            r.t = t;
            if spoil {
                r.y = f64::NAN;
            }
            // What the rules of metrics.md say about this record, decided independently.
            let valid = !spoil && r.t > last_accepted_t;
            let pushed = engine.push(&r).is_ok();
            prop_assert_eq!(pushed, valid);
            if valid {
                last_accepted_t = r.t;
                accepted.push(r);
            } else {
                rejected += 1;
            }
        }
        prop_assert_eq!(engine.records(), accepted.len() as u64);
        prop_assert_eq!(engine.rejected().total(), rejected);
        let (s, b) = (engine.metrics(), batch(&accepted, d_safe));
        prop_assert!(close(s.min_obstacle_distance, b.min_obstacle_distance), "d_o {:?} {:?}", s, b);
        prop_assert!(close(s.time_in_danger, b.time_in_danger), "p_o {:?} {:?}", s, b);
        prop_assert!(close(s.travel_time, b.travel_time), "T {:?} {:?}", s, b);
        prop_assert!(close(s.mean_planning_time, b.mean_planning_time), "C {:?} {:?}", s, b);
        prop_assert!(close(s.path_smoothness, b.path_smoothness), "f_ps {:?} {:?}", s, b);
        prop_assert!(close(s.velocity_smoothness, b.velocity_smoothness), "f_vs {:?} {:?}", s, b);
    }
}
