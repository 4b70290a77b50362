//! The statistics index against a direct computation from the filtered list of reports, over
//! random reports (with duplicates and conflicts) and random filters; and a case by hand.

use std::collections::{BTreeMap, HashSet};

use fleet_aggregator::stats::{Inserted, StatsIndex};
use fleet_core::stats::{wilson_ci95, Summarize};
use fleet_proto::metrics::{Metric, Metrics};
use fleet_proto::report::{Outcome, RunReport};
use fleet_proto::stats::{FleetStats, RunsRead, StatsFilter};
use fleet_proto::summary::MetricSummary;
use proptest::prelude::*;

const PLANNERS: [&str; 3] = ["dwa", "teb", "apf"];
const ROBOTS: [&str; 5] = ["r0", "r1", "r2", "r3", "r4"];
const MAPS: [Option<&str>; 3] = [None, Some("office02"), Some("maze")];

fn report(
    robot: &str,
    run_id: &str,
    planner: &str,
    map: Option<&str>,
    outcome: Outcome,
    started_at: f64,
    metrics: Metrics,
) -> RunReport {
    let mut report = RunReport::builder(robot, run_id, planner)
        .outcome(outcome)
        .times(started_at, started_at + 30.0)
        .records(100)
        .metrics(metrics)
        .build();
    report.map = map.map(str::to_owned);
    report
}

/// A metric value: usually defined, sometimes absent, rarely non-finite; values repeat often
/// (ties in the order statistics) and span several magnitudes.
fn metric_value() -> impl Strategy<Value = Option<f64>> {
    prop_oneof![
        6 => (0u32..40).prop_map(|k| Some(k as f64 * 0.5)),
        3 => (-1e3f64..1e6).prop_map(Some),
        2 => Just(None),
        1 => prop_oneof![Just(Some(f64::NAN)), Just(Some(f64::INFINITY))],
    ]
}

fn metrics() -> impl Strategy<Value = Metrics> {
    proptest::collection::vec(metric_value(), 6).prop_map(|v| Metrics {
        min_obstacle_distance: v[0],
        time_in_danger: v[1],
        travel_time: v[2],
        mean_planning_time: v[3],
        path_smoothness: v[4],
        velocity_smoothness: v[5],
    })
}

/// A report for run `run{k}` of a robot; the same (robot, k) may come up again, then as a
/// duplicate or (if anything differs) a conflict.
fn any_report(max_run: u32) -> impl Strategy<Value = RunReport> {
    (
        0..ROBOTS.len(),
        0..max_run,
        0..PLANNERS.len(),
        0..MAPS.len(),
        0..4usize,
        0u32..20,
        metrics(),
    )
        .prop_map(|(r, k, p, m, o, t, metrics)| {
            report(
                ROBOTS[r],
                &format!("run{k}"),
                PLANNERS[p],
                MAPS[m],
                Outcome::ALL[o],
                1_800_000_000.0 + f64::from(t) * 60.0,
                metrics,
            )
        })
}

fn subset<T: Clone + std::fmt::Debug>(items: &[T]) -> impl Strategy<Value = Vec<T>> {
    let items = items.to_vec();
    proptest::collection::vec(any::<bool>(), items.len()).prop_map(move |keep| {
        items
            .iter()
            .zip(keep)
            .filter(|(_, k)| *k)
            .map(|(x, _)| x.clone())
            .collect()
    })
}

fn any_filter() -> impl Strategy<Value = StatsFilter> {
    let maps: Vec<String> = ["office02", "maze", "elsewhere"].map(String::from).to_vec();
    let planners: Vec<String> = ["dwa", "teb", "apf", "mpc"].map(String::from).to_vec();
    let robots: Vec<String> = ["r0", "r1", "r2", "r3", "r4", "r9"]
        .map(String::from)
        .to_vec();
    (
        prop_oneof![2 => Just(vec![]), 1 => subset(&planners)],
        prop_oneof![2 => Just(vec![]), 1 => subset(&maps)],
        prop_oneof![2 => Just(vec![]), 1 => subset(&robots)],
        prop_oneof![2 => Just(vec![]), 1 => subset(&Outcome::ALL)],
        prop_oneof![
            Just(None),
            (0u32..22).prop_map(|t| Some(1_800_000_000.0 + f64::from(t) * 60.0 - 1.0)),
        ],
        prop_oneof![3 => Just(RunsRead::ByMetric), 1 => Just(RunsRead::All)],
    )
        .prop_map(|(planner, map, robot, outcome, since, runs)| StatsFilter {
            planner,
            map,
            robot,
            outcome,
            since,
            runs,
            ..StatsFilter::default()
        })
}

/// The statistics computed directly: first report of each run, the filter applied by hand,
/// runs grouped by planner, `MetricSummary::from_values` and `wilson_ci95`; travel time and
/// the two smoothness metrics read on reached runs only unless the filter says `runs=all`
/// (`docs/metrics.md`), the others on every run.
fn direct(reports: &[RunReport], f: &StatsFilter) -> FleetStats {
    let read = |r: &RunReport, m: Metric| {
        let reached_only = matches!(
            m,
            Metric::TravelTime | Metric::PathSmoothness | Metric::VelocitySmoothness
        );
        if f.runs == RunsRead::All || !reached_only || r.outcome == Outcome::Reached {
            r.metrics.get(m)
        } else {
            None
        }
    };
    let mut seen = HashSet::new();
    let mut by_planner: BTreeMap<&str, Vec<&RunReport>> = BTreeMap::new();
    for r in reports {
        if !seen.insert((r.robot.clone(), r.run_id.clone())) {
            continue;
        }
        let keep = (f.planner.is_empty() || f.planner.contains(&r.planner))
            && (f.map.is_empty() || r.map.as_ref().is_some_and(|m| f.map.contains(m)))
            && (f.robot.is_empty() || f.robot.contains(&r.robot))
            && (f.outcome.is_empty() || f.outcome.contains(&r.outcome))
            && f.since.is_none_or(|t| r.started_at >= t);
        if keep {
            by_planner.entry(&r.planner).or_default().push(r);
        }
    }
    let planners = by_planner
        .into_iter()
        .map(|(planner, runs)| {
            let count = |o: Outcome| runs.iter().filter(|r| r.outcome == o).count() as u64;
            let n = runs.len() as u64;
            let reached = count(Outcome::Reached);
            let robots: HashSet<&str> = runs.iter().map(|r| r.robot.as_str()).collect();
            fleet_proto::stats::PlannerStats {
                planner: planner.to_owned(),
                runs: n,
                robots: robots.len() as u64,
                outcomes: fleet_proto::stats::OutcomeCounts {
                    reached,
                    collided: count(Outcome::Collided),
                    timeout: count(Outcome::Timeout),
                    aborted: count(Outcome::Aborted),
                },
                success_rate: Some(reached as f64 / n as f64),
                success_rate_ci95: wilson_ci95(reached, n),
                metrics: fleet_proto::stats::MetricSummaries::from_fn(|m| {
                    MetricSummary::from_values(runs.iter().filter_map(|r| read(r, m)))
                }),
            }
        })
        .collect::<Vec<_>>();
    FleetStats {
        filters: f.clone(),
        runs: planners.iter().map(|p| p.runs).sum(),
        planners,
    }
}

fn close(a: Option<f64>, b: Option<f64>, scale: f64) -> bool {
    match (a, b) {
        (Some(a), Some(b)) => (a - b).abs() <= 1e-9 * (scale + 1e-300) || a == b,
        (a, b) => a == b,
    }
}

/// Counts, success rates and order statistics exactly; mean, std and intervals to rounding.
fn assert_same(got: &FleetStats, want: &FleetStats) {
    assert_eq!(got.filters, want.filters);
    assert_eq!(got.runs, want.runs);
    let names = |s: &FleetStats| {
        s.planners
            .iter()
            .map(|p| p.planner.clone())
            .collect::<Vec<_>>()
    };
    assert_eq!(names(got), names(want));
    for (g, w) in got.planners.iter().zip(&want.planners) {
        assert_eq!(g.runs, w.runs, "{}", g.planner);
        assert_eq!(g.robots, w.robots, "{}", g.planner);
        assert_eq!(g.outcomes, w.outcomes, "{}", g.planner);
        assert_eq!(g.success_rate, w.success_rate, "{}", g.planner);
        assert_eq!(g.success_rate_ci95, w.success_rate_ci95, "{}", g.planner);
        for m in Metric::ALL {
            let (a, b) = (g.metrics.get(m), w.metrics.get(m));
            let what = format!("{} {m}: got {a:?}, want {b:?}", g.planner);
            assert_eq!(a.n, b.n, "{what}");
            assert_eq!(a.min, b.min, "{what}");
            assert_eq!(a.median, b.median, "{what}");
            assert_eq!(a.p95, b.p95, "{what}");
            assert_eq!(a.max, b.max, "{what}");
            let scale = a.max.unwrap_or(0.0).abs().max(a.min.unwrap_or(0.0).abs());
            assert!(close(a.mean, b.mean, scale), "{what}");
            assert!(close(a.std, b.std, scale), "{what}");
            let ci = |c: Option<[f64; 2]>, k: usize| c.map(|c| c[k]);
            let t = 13.0 * scale; // t(0.975, 1) = 12.7 times the spread
            assert!(close(ci(a.ci95, 0), ci(b.ci95, 0), t), "{what}");
            assert!(close(ci(a.ci95, 1), ci(b.ci95, 1), t), "{what}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn query_equals_the_direct_computation(
        reports in proptest::collection::vec(any_report(60), 0..400),
        filters in proptest::collection::vec(any_filter(), 1..6),
    ) {
        let mut index = StatsIndex::new();
        let mut firsts: Vec<&RunReport> = Vec::new();
        let (mut dups, mut conflicts) = (0, 0);
        for r in &reports {
            let first = firsts.iter().find(|f| f.robot == r.robot && f.run_id == r.run_id);
            let expected = match first {
                None => Inserted::New,
                // Identical content: the same JSON (which is what the wire carries; NaN and
                // null are both null there).
                Some(f) if serde_json::to_value(f).ok() == serde_json::to_value(r).ok() => {
                    Inserted::Duplicate
                }
                Some(_) => Inserted::Conflict,
            };
            match expected {
                Inserted::New => firsts.push(r),
                Inserted::Duplicate => dups += 1,
                _ => conflicts += 1,
            }
            prop_assert_eq!(index.insert(r.clone()), expected);
        }
        prop_assert_eq!(index.len(), firsts.len());
        prop_assert_eq!(index.duplicates(), dups);
        prop_assert_eq!(index.conflicts(), conflicts);
        for f in &filters {
            assert_same(&index.query(f), &direct(&reports, f));
        }
        assert_same(&index.query(&StatsFilter::default()), &direct(&reports, &StatsFilter::default()));
        for first in firsts {
            let got = index.get(&first.robot, &first.run_id);
            prop_assert_eq!(got.map(|r| (&r.robot, &r.run_id, r.started_at)), Some((&first.robot, &first.run_id, first.started_at)));
        }
    }

    /// Larger sets, where a partly selected planner is read either through the run mask or
    /// by gathering its buckets.
    #[test]
    fn larger_sets_and_selective_filters(
        reports in proptest::collection::vec(any_report(1000), 1500..2500),
        filters in proptest::collection::vec(any_filter(), 4..8),
    ) {
        let mut index = StatsIndex::new();
        index.merge_from(reports.iter().cloned());
        for f in &filters {
            assert_same(&index.query(f), &direct(&reports, f));
        }
    }
}

#[test]
fn duplicates_count_once_and_conflicts_keep_the_first() {
    let m = |tt: f64| Metrics {
        travel_time: Some(tt),
        ..Metrics::default()
    };
    let a = report(
        "r1",
        "run-a",
        "dwa",
        Some("office02"),
        Outcome::Reached,
        10.0,
        m(40.0),
    );
    let mut a_changed = a.clone();
    a_changed.metrics.travel_time = Some(99.0);
    let mut index = StatsIndex::new();
    assert_eq!(index.insert(a.clone()), Inserted::New);
    assert_eq!(index.insert(a.clone()), Inserted::Duplicate);
    assert_eq!(index.insert(a_changed), Inserted::Conflict);
    // Same run id on another robot is another run.
    let b = report(
        "r2",
        "run-a",
        "dwa",
        Some("office02"),
        Outcome::Collided,
        20.0,
        m(60.0),
    );
    assert_eq!(index.insert(b.clone()), Inserted::New);
    assert_eq!(
        (index.len(), index.duplicates(), index.conflicts()),
        (2, 1, 1)
    );
    assert_eq!(index.get("r1", "run-a"), Some(&a));
    assert_eq!(index.get("r1", "run-b"), None);
    assert_eq!(index.reports_of("r2").collect::<Vec<_>>(), [&b]);
    // The first run-a (40 s) and b (60 s, collided): 50 s over both with runs=all; the
    // default reads travel time on the reached run alone.
    let all = StatsFilter {
        runs: RunsRead::All,
        ..StatsFilter::default()
    };
    let s = index.query(&all);
    assert_eq!(s.runs, 2);
    assert_eq!(s.planners[0].metrics.travel_time.mean, Some(50.0));
    let by_metric = index.query(&StatsFilter::default());
    assert_eq!(by_metric.planners[0].metrics.travel_time.mean, Some(40.0));
    let counts = index.merge_from([a, b]);
    assert_eq!((counts.new, counts.duplicates, counts.conflicts), (0, 2, 0));
    assert_eq!(index.len(), 2);
}

/// Twelve runs of `dwa` on four robots, like the example in `proto/src/stats.rs`; every
/// number computed by hand.
#[test]
fn a_small_case_by_hand() {
    let mut index = StatsIndex::new();
    // travel times 33, 34, ..., 44 (mean 38.5); outcomes: 10 reached, 1 collided, 1 timeout.
    for k in 0..12u32 {
        let outcome = match k {
            4 => Outcome::Collided,
            9 => Outcome::Timeout,
            _ => Outcome::Reached,
        };
        let metrics = Metrics {
            travel_time: Some(33.0 + f64::from(k)),
            // defined on the even runs only: 0, 2, 4, 6, 8, 10 -> 0.0, 0.2, ..., 1.0
            path_smoothness: (k % 2 == 0).then(|| f64::from(k) / 10.0),
            ..Metrics::default()
        };
        let robot = format!("r{}", k % 4);
        let r = report(
            &robot,
            &format!("run{k}"),
            "dwa",
            Some("office02"),
            outcome,
            f64::from(k),
            metrics,
        );
        assert_eq!(index.insert(r), Inserted::New);
    }
    index.insert(report(
        "r0",
        "other",
        "teb",
        Some("maze"),
        Outcome::Aborted,
        0.0,
        Metrics::default(),
    ));

    // The default rule reads travel time and smoothness on the 10 reached runs: without
    // runs 4 (37 s, smoothness 0.4) and 9 (42 s): 33..=44 but 37 and 42, sum 383, mean 38.3,
    // median (38 + 39) / 2; smoothness 0, 0.2, 0.6, 0.8, 1.0, median 0.6.
    let by_metric = index.query(&StatsFilter {
        planner: vec!["dwa".into()],
        ..StatsFilter::default()
    });
    let tt = by_metric.planners[0].metrics.travel_time;
    assert_eq!(tt.n, 10);
    assert!((tt.mean.unwrap() - 38.3).abs() < 1e-12);
    assert_eq!(
        (tt.min, tt.median, tt.max),
        (Some(33.0), Some(38.5), Some(44.0))
    );
    let ps = by_metric.planners[0].metrics.path_smoothness;
    assert_eq!((ps.n, ps.median), (5, Some(0.6)));
    // Every run with runs=all.
    let s = index.query(&StatsFilter {
        planner: vec!["dwa".into()],
        runs: RunsRead::All,
        ..StatsFilter::default()
    });
    assert_eq!(s.runs, 12);
    let dwa = &s.planners[0];
    assert_eq!((dwa.planner.as_str(), dwa.runs, dwa.robots), ("dwa", 12, 4));
    assert_eq!(
        (
            dwa.outcomes.reached,
            dwa.outcomes.collided,
            dwa.outcomes.timeout,
            dwa.outcomes.aborted
        ),
        (10, 1, 1, 0)
    );
    let rate = dwa.success_rate.unwrap();
    assert!((rate - 10.0 / 12.0).abs() < 1e-15);
    let [lo, hi] = dwa.success_rate_ci95.unwrap();
    assert!(
        (lo - 0.552).abs() < 5e-4 && (hi - 0.953).abs() < 5e-4,
        "{lo} {hi}"
    );

    // 33..=44: mean 38.5; sum of squared deviations 2 (0.5^2 + ... + 5.5^2) = 143,
    // variance 143 / 11 = 13, std sqrt(13) = 3.6055513; median (38 + 39) / 2 = 38.5;
    // p95: h = 11 * 0.95 = 10.45 -> 43 + 0.45 = 43.45; ci95 half = t(0.975, 11) = 2.2009852
    // times 3.6055513 / sqrt(12) = 2.2908580.
    let tt = dwa.metrics.travel_time;
    assert_eq!(tt.n, 12);
    assert_eq!(tt.mean, Some(38.5));
    assert!((tt.std.unwrap() - 13f64.sqrt()).abs() < 1e-12);
    assert_eq!(
        (tt.min, tt.median, tt.max),
        (Some(33.0), Some(38.5), Some(44.0))
    );
    assert!((tt.p95.unwrap() - 43.45).abs() < 1e-12);
    let [lo, hi] = tt.ci95.unwrap();
    assert!((lo - (38.5 - 2.290_858_0)).abs() < 1e-6, "{lo}");
    assert!((hi - (38.5 + 2.290_858_0)).abs() < 1e-6, "{hi}");
    // Undefined on the odd runs: n = 6 of 12. 0, 0.2, ..., 1.0: median 0.5, p95 at h = 4.75.
    let ps = dwa.metrics.path_smoothness;
    assert_eq!(ps.n, 6);
    assert!((ps.median.unwrap() - 0.5).abs() < 1e-12);
    assert!((ps.p95.unwrap() - 0.95).abs() < 1e-12);
    assert_eq!(dwa.metrics.min_obstacle_distance.n, 0);
    assert_eq!(dwa.metrics.min_obstacle_distance.mean, None);

    // Filters: outcome, robot, since, and a map nobody drove.
    let q = |s: &str| {
        let pairs = s.split('&').filter_map(|p| p.split_once('='));
        index.query(&StatsFilter::from_query(pairs).unwrap())
    };
    let collided = q("outcome=collided,timeout");
    assert_eq!(collided.runs, 2);
    assert_eq!(collided.planners[0].success_rate, Some(0.0));
    let r1 = q("robot=r1&planner=dwa");
    assert_eq!(r1.runs, 3); // runs 1, 5, 9
                            // Run 9 timed out: its 42 s is read with runs=all only.
    assert_eq!(r1.planners[0].metrics.travel_time.median, Some(36.0));
    let r1_all = q("robot=r1&planner=dwa&runs=all");
    assert_eq!(r1_all.planners[0].metrics.travel_time.median, Some(38.0));
    let late = q("since=10");
    assert_eq!(late.runs, 2); // runs 10 and 11
    assert_eq!(late.planners[0].metrics.travel_time.mean, Some(43.5));
    assert_eq!(q("map=nowhere").runs, 0);
    assert!(q("map=nowhere").planners.is_empty());
    let all = q("");
    assert_eq!(all.runs, 13);
    assert_eq!(all.planners[1].planner, "teb");
    assert_eq!(all.planners[1].success_rate, Some(0.0));
}
