//! Query latency of the statistics index with 1M runs collected (`STATS_RUNS=<n>` for
//! another count): per-planner queries (filters on planner, map, outcome, robot, since, task
//! and labels, served by the index under the intake's lock), the snapshot a grouped query or
//! a comparison takes under that lock, and grouped statistics (`group_by=planner,map`, `map`,
//! `planner,map&since=`, `robot,task`) computed from the snapshot after the lock is released;
//! the index's resident memory, and an insert right after a snapshot (whose blocks it then
//! copies on write).
//!
//! `STATS_TASKS=<n>` tasks per map (default 10, and two label values; 0: neither).
//!
//! Prints the 50th/99th percentiles and the maximum of 1 000 timed queries of each kind (100
//! of each grouped kind), then runs the criterion benchmarks (`cargo bench -p fleet-core --bench stats`).
//! `STATS_ONLY=<text>` times only the kinds whose name holds the text, 20 rounds of 1 000, and
//! skips criterion: for a profiler.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::Criterion;
use fleet_core::stats::{StatsIndex, Summarize};
use fleet_proto::groups::GroupField;
use fleet_proto::metrics::{ExtraMetrics, Metrics};
use fleet_proto::report::{Outcome, RunReport};
use fleet_proto::stats::StatsFilter;
use fleet_proto::summary::MetricSummary;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Runs collected unless `STATS_RUNS` says otherwise.
const RUNS: usize = 1_000_000;
const PLANNERS: [&str; 4] = ["apf", "dwa", "mpc", "teb"];
/// 2026-12-01T00:00:00Z; runs start over the following 30 days.
const T0: f64 = 1_796_083_200.0;

/// A random run; with `tasks` tasks per map (0: no task, no label, as runs of agents that
/// say neither).
fn random_report(rng: &mut StdRng, i: usize, tasks: u32) -> RunReport {
    let planner = PLANNERS[rng.gen_range(0..PLANNERS.len())];
    let outcome = match rng.gen_range(0..100) {
        0..=79 => Outcome::Reached,
        80..=89 => Outcome::Collided,
        90..=96 => Outcome::Timeout,
        _ => Outcome::Aborted,
    };
    let started_at = T0 + rng.gen_range(0.0..30.0 * 86_400.0);
    let travel = rng.gen_range(20.0..90.0);
    let d_o = rng.gen_range(0.1..2.0);
    let c = rng.gen_range(0.001..0.05);
    let robot = format!("robot{:02}", rng.gen_range(0..50));
    let map_k = rng.gen_range(0..10);
    let map = format!("map{map_k}");
    let metrics = Metrics {
        min_obstacle_distance: rng.gen_bool(0.95).then_some(d_o),
        time_in_danger: Some(rng.gen_range(0.0..40.0)),
        travel_time: Some(travel),
        mean_planning_time: rng.gen_bool(0.9).then_some(c),
        path_smoothness: Some(rng.gen_range(0.0..3.0)),
        velocity_smoothness: Some(rng.gen_range(0.0..1.5)),
    };
    let mut b = RunReport::builder(robot, format!("run-{i:06}"), planner).map(map);
    if tasks > 0 {
        // Tasks per map, two software stacks; drawn after the rest.
        b = b
            .task(format!("map{map_k}/{}", rng.gen_range(0..tasks)))
            .label("stack", ["humble", "jazzy"][rng.gen_range(0..2)]);
    }
    b.outcome(outcome)
        .times(started_at, started_at + travel)
        .records(500)
        .metrics(metrics)
        .extra_metrics(ExtraMetrics {
            path_length: Some(travel * 0.4),
            jerk: Some(c * 10.0),
            ..ExtraMetrics::default()
        })
        .build()
}

fn filter(query: &str) -> StatsFilter {
    let pairs = query.split('&').filter_map(|p| p.split_once('='));
    match StatsFilter::from_query(pairs) {
        Ok(f) => f,
        Err(e) => panic!("bad bench query {query}: {e}"),
    }
}

fn percentiles(index: &StatsIndex, name: &str, f: &StatsFilter) {
    let runs = index.query(f).runs;
    timed(&format!("query {name}"), runs, 1000, || {
        black_box(index.query(black_box(f)));
    });
}

/// Times `count` calls of `f` and prints their 50th and 99th percentiles and maximum.
fn timed(name: &str, runs: u64, count: usize, mut f: impl FnMut()) {
    let mut times: Vec<Duration> = (0..count)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed()
        })
        .collect();
    times.sort();
    let at = |q: f64| times[((count as f64 * q) as usize).min(count - 1)];
    println!(
        "{name:<28} runs {runs:>7}  p50 {:>8.3} ms  p99 {:>8.3} ms  max {:>8.3} ms",
        at(0.5).as_secs_f64() * 1e3,
        at(0.99).as_secs_f64() * 1e3,
        times[count - 1].as_secs_f64() * 1e3
    );
}

/// The grouped kinds: a snapshot (what the lock is held for) and the groups from it.
fn grouped_percentiles(index: &StatsIndex, groupings: &[(&str, Vec<GroupField>, StatsFilter)]) {
    timed(
        "snapshot (under the lock)",
        index.len() as u64,
        1000,
        || {
            black_box(index.snapshot());
        },
    );
    for (name, fields, f) in groupings {
        let runs = match index.snapshot().grouped(f, fields) {
            Ok(g) => g.runs,
            Err(e) => panic!("group_by={name}: {e}"),
        };
        timed(&format!("group_by={name}"), runs, 100, || {
            let _ = black_box(index.snapshot().grouped(black_box(f), fields));
        });
    }
}

/// The process's resident memory, from `/proc/self/statm` (Linux; 4 KiB pages).
fn resident_bytes() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096)
}

/// Times inserting one run right after a snapshot (which then shares every block the insert
/// writes to): `count` times, the snapshot dropped after the insert.
fn insert_after_snapshot(index: &mut StatsIndex, rng: &mut StdRng, tasks: u32, count: usize) {
    let mut times: Vec<Duration> = (0..count)
        .map(|k| {
            let r = random_report(rng, 10_000_000 + k, tasks);
            let snap = index.snapshot();
            let t = Instant::now();
            black_box(index.insert(r));
            let elapsed = t.elapsed();
            drop(snap);
            elapsed
        })
        .collect();
    times.sort();
    let at = |q: f64| times[((count as f64 * q) as usize).min(count - 1)];
    println!(
        "{:<28} runs {:>7}  p50 {:>8.3} ms  p99 {:>8.3} ms  max {:>8.3} ms",
        "insert after a snapshot",
        index.len(),
        at(0.5).as_secs_f64() * 1e3,
        at(0.99).as_secs_f64() * 1e3,
        times[count - 1].as_secs_f64() * 1e3
    );
}

/// Mean and sample variance by Welford's update, for comparison.
fn welford(xs: &[f64]) -> (f64, f64) {
    let (mut mean, mut m2) = (0.0_f64, 0.0_f64);
    for (k, &x) in xs.iter().enumerate() {
        let delta = x - mean;
        mean += delta / (k + 1) as f64;
        m2 += delta * (x - mean);
    }
    (mean, m2 / (xs.len().max(2) - 1) as f64)
}

fn main() {
    let runs = match std::env::var("STATS_RUNS") {
        Ok(n) => match n.parse::<usize>() {
            Ok(n) => n,
            Err(e) => panic!("STATS_RUNS={n}: {e}"),
        },
        Err(_) => RUNS,
    };
    // `STATS_TASKS=<n>`: tasks per map (default 10; 0: runs without task or label, where the
    // index has a bucket per planner, map, robot and outcome).
    let tasks = match std::env::var("STATS_TASKS") {
        Ok(n) => match n.parse::<u32>() {
            Ok(n) => n,
            Err(e) => panic!("STATS_TASKS={n}: {e}"),
        },
        Err(_) => 10,
    };
    println!("{runs} runs, {tasks} tasks per map");
    let mut rng = StdRng::seed_from_u64(7);
    let reports: Vec<RunReport> = (0..runs)
        .map(|i| random_report(&mut rng, i, tasks))
        .collect();
    let rss_before = resident_bytes();
    let t = Instant::now();
    let mut index = StatsIndex::new();
    for r in reports.iter().cloned() {
        index.insert(r);
    }
    let insert = t.elapsed();
    println!(
        "insert {runs} random reports: {:.1} ms ({:.2} us/report)",
        insert.as_secs_f64() * 1e3,
        insert.as_secs_f64() * 1e6 / runs as f64
    );
    if let (Some(a), Some(b)) = (rss_before, resident_bytes()) {
        println!(
            "resident memory of the index, reports included: {:.0} MB ({:.0} bytes/run)",
            b.saturating_sub(a) as f64 / 1e6,
            b.saturating_sub(a) as f64 / runs.max(1) as f64
        );
    }

    // Why the summaries (fleet_proto::summary) take the two-pass sums, not Welford's update.
    {
        let mut v: Vec<f64> = (0..25_000).map(|_| rng.gen_range(0.0..10.0)).collect();
        v.sort_by(f64::total_cmp);
        let time = |f: &dyn Fn()| {
            let t = Instant::now();
            for _ in 0..100 {
                f();
            }
            t.elapsed().as_secs_f64() * 10.0
        };
        let welford = time(&|| {
            black_box(welford(black_box(&v)));
        });
        let two_pass = time(&|| {
            black_box(MetricSummary::from_sorted(black_box(&v)));
        });
        println!("summary of 25k sorted values: Welford's update {welford:.3} ms, from_sorted (two-pass) {two_pass:.3} ms");
    }
    let since = T0 + 15.0 * 86_400.0;
    let queries = [
        ("no filter", StatsFilter::default()),
        ("planner=dwa", filter("planner=dwa")),
        ("map+outcome", filter("map=map3&outcome=reached")),
        ("robot=robot07", filter("robot=robot07")),
        ("since (half)", filter(&format!("since={since}"))),
        (
            "planner+since",
            filter(&format!("planner=teb&since={since}")),
        ),
        ("task=map3/7", filter("task=map3/7")),
        ("task+planner", filter("task=map3/7,map5/2&planner=dwa")),
        ("label.stack=jazzy", filter("label.stack=jazzy")),
    ];
    let fields = |s: &str| match GroupField::parse_list(s) {
        Ok(f) => f,
        Err(e) => panic!("bad bench group_by {s}: {e}"),
    };
    let groupings = [
        ("planner,map", fields("planner,map"), StatsFilter::default()),
        ("map", fields("map"), StatsFilter::default()),
        (
            "planner,map&since",
            fields("planner,map"),
            filter(&format!("since={since}")),
        ),
        ("robot,task", fields("robot,task"), StatsFilter::default()),
        (
            "planner,map&task=map3/7",
            fields("planner,map"),
            filter("task=map3/7"),
        ),
    ];
    // `STATS_ONLY=<text>`: only the query kinds whose name holds it, 20 times as many times
    // each, and no criterion (for a profiler).
    if let Ok(only) = std::env::var("STATS_ONLY") {
        for (name, f) in queries.iter().filter(|(name, _)| name.contains(&only)) {
            for _ in 0..20 {
                percentiles(&index, name, f);
            }
        }
        let chosen: Vec<_> = groupings
            .iter()
            .filter(|(name, _, _)| format!("group_by={name}").contains(&only))
            .cloned()
            .collect();
        if !chosen.is_empty() {
            grouped_percentiles(&index, &chosen);
        }
        return;
    }
    for (name, f) in &queries {
        percentiles(&index, name, f);
    }
    grouped_percentiles(&index, &groupings);
    insert_after_snapshot(&mut index, &mut rng, tasks, 1000);

    let mut c = Criterion::default()
        .configure_from_args()
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_secs(1));
    {
        let mut g = c.benchmark_group(format!("stats_query_{}k", runs / 1000));
        for (name, f) in &queries {
            g.bench_function(*name, |b| b.iter(|| black_box(index.query(black_box(f)))));
        }
        for (name, fields, f) in &groupings {
            g.bench_function(format!("group_by={name}"), |b| {
                b.iter(|| {
                    let _ = black_box(index.snapshot().grouped(black_box(f), fields));
                })
            });
        }
        g.finish();
    }
    c.bench_function(&format!("stats_insert_one_into_{}k", runs / 1000), |b| {
        let mut i = runs;
        b.iter_batched(
            || {
                i += 1;
                random_report(&mut rng, i, tasks)
            },
            |r| black_box(index.insert(r)),
            criterion::BatchSize::SmallInput,
        )
    });
    c.final_summary();
}
