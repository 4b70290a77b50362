//! Grouped statistics and the paired comparison over Zenoh on loopback: the collector's
//! queryables answer what the sans-IO functions compute, bad queries are error replies, and
//! the `fleet-aggregator` program (a real process) prints the same numbers.

use std::process::Command;
use std::time::Duration;

use fleet_aggregator::collect::{self, CollectorOptions};
use fleet_aggregator::compare::{compare, Better, CompareQuery, Comparison};
use fleet_core::stats::{FleetStatsOf, GroupedStatsOf};
use fleet_edge::ZenohArgs;
use fleet_proto::groups::{GroupField, GroupedStats};
use fleet_proto::metrics::{ExtraMetrics, Metrics};
use fleet_proto::report::{Outcome, RunReport};
use fleet_proto::stats::{FleetStats, StatsFilter};
use tokio::sync::oneshot;

/// 12 tasks on two maps, each driven by dwa and rpp with the same seed: rpp 1 s and more
/// faster on each, dwa with a label `stack=humble`, rpp `stack=jazzy`; one older report
/// without a task.
fn reports() -> Vec<RunReport> {
    let mut out = Vec::new();
    for k in 0..12u64 {
        let map = if k % 2 == 0 { "office02" } else { "maze" };
        for (planner, dt, stack) in [
            ("dwa", 0.0, "humble"),
            ("rpp", -1.0 - 0.05 * k as f64, "jazzy"),
        ] {
            let tt = 20.0 + k as f64 + dt;
            out.push(
                RunReport::builder(format!("{planner}-bot"), format!("{planner}-{k}"), planner)
                    .map(map)
                    .task(format!("{map}/{k}"))
                    .seed(k)
                    .label("stack", stack)
                    .outcome(if planner == "dwa" && k < 3 {
                        Outcome::Collided
                    } else {
                        Outcome::Reached
                    })
                    .times(1000.0 + k as f64 * 100.0, 1000.0 + k as f64 * 100.0 + tt)
                    .records(10)
                    .metrics(Metrics {
                        travel_time: Some(tt),
                        min_obstacle_distance: Some(0.5 + 0.01 * k as f64),
                        ..Metrics::default()
                    })
                    .extra_metrics(ExtraMetrics {
                        path_length: Some(tt * 0.4),
                        ..ExtraMetrics::default()
                    })
                    .build(),
            );
        }
    }
    out.push(
        RunReport::builder("old-bot", "old-1", "dwa")
            .map("maze")
            .build(),
    );
    out
}

async fn get(session: &zenoh::Session, selector: &str) -> Result<Vec<u8>, String> {
    let replies = session
        .get(selector)
        .timeout(Duration::from_secs(5))
        .await
        .map_err(|e| e.to_string())?;
    let reply = replies.recv_async().await.map_err(|e| e.to_string())?;
    match reply.result() {
        Ok(s) => Ok(s.payload().to_bytes().to_vec()),
        Err(e) => Err(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
    }
}

fn run_cli(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_fleet-aggregator"))
        .args(args)
        .output()
        .expect("fleet-aggregator runs");
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("UTF-8")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grouped_stats_and_the_comparison_are_served_and_printed() {
    let port = 27_311;
    let session = ZenohArgs::loopback(Some(port), &[]).open().await.unwrap();
    let mut options = CollectorOptions::new("cmp");
    options.preload = reports();
    options.resync_period = Duration::from_secs(3600);
    let (stop, stopped) = oneshot::channel::<()>();
    let task = tokio::spawn(collect::run(session, options, None, async {
        let _ = stopped.await;
    }));
    let client = ZenohArgs::loopback(None, &[port]).open().await.unwrap();
    // Wait for the queryables.
    let mut answered = false;
    for _ in 0..200 {
        if get(&client, "fleet/stats").await.is_ok() {
            answered = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(answered, "the aggregator answers");
    let all = reports();

    // The default statistics are as before: no group; the filters say which runs the
    // metrics are read on.
    let stats: serde_json::Value =
        serde_json::from_slice(&get(&client, "fleet/stats").await.unwrap()).unwrap();
    let direct = FleetStats::from_reports(&StatsFilter::default(), &all);
    assert_eq!(stats["runs"], 25);
    assert_eq!(
        stats["filters"],
        serde_json::json!({"planner": [], "map": [], "robot": [], "outcome": [], "since": null,
            "runs": "by_metric"})
    );
    let served: FleetStats = serde_json::from_value(stats).unwrap();
    assert_eq!(served.planners.len(), direct.planners.len());
    // dwa's travel time on its 9 reached runs (k = 3..11: 23 + 24 + ... + 31 = 243), and
    // with runs=all on its 12 runs with a travel time (20 + ... + 31 = 306).
    let dwa = served.planner("dwa").unwrap();
    assert_eq!(dwa.metrics.travel_time.n, 9);
    assert!((dwa.metrics.travel_time.mean.unwrap() - 27.0).abs() < 1e-12);
    let every: FleetStats =
        serde_json::from_slice(&get(&client, "fleet/stats?runs=all").await.unwrap()).unwrap();
    let dwa_all = every.planner("dwa").unwrap();
    assert_eq!(dwa_all.metrics.travel_time.n, 12);
    assert!((dwa_all.metrics.travel_time.mean.unwrap() - 25.5).abs() < 1e-12);
    // The distance is read on every run either way (the index and the reports sum it in
    // another order: the same to rounding).
    let (a, b) = (
        dwa_all.metrics.min_obstacle_distance,
        dwa.metrics.min_obstacle_distance,
    );
    assert_eq!((a.n, a.median, a.min), (b.n, b.median, b.min));
    assert_eq!(a.n, 12);
    // `&` separates parameters as `;` does: rpp's 6 runs on office02.
    let amp: FleetStats = serde_json::from_slice(
        &get(&client, "fleet/stats?planner=rpp&map=office02")
            .await
            .unwrap(),
    )
    .unwrap();
    let f = StatsFilter::from_query([("planner", "rpp"), ("map", "office02")]).unwrap();
    assert_eq!(amp.runs, 6);
    assert_eq!(amp, FleetStats::from_reports(&f, &all));

    // Grouped by planner and map, filtered on a label.
    let grouped: GroupedStats = serde_json::from_slice(
        &get(
            &client,
            "fleet/stats?group_by=planner,map;label.stack=jazzy",
        )
        .await
        .unwrap(),
    )
    .unwrap();
    let filter = StatsFilter::from_query([("label.stack", "jazzy")]).unwrap();
    let fields = GroupField::parse_list("planner,map").unwrap();
    assert_eq!(grouped, GroupedStats::from_reports(&filter, &fields, &all));
    assert_eq!(grouped.runs, 12);
    assert_eq!(grouped.groups.len(), 2);
    assert_eq!(grouped.groups[0].key["map"], "maze");
    assert_eq!(grouped.groups[0].runs, 6);

    // The comparison: travel time is read on pairs where both reached (dwa collided on
    // k = 0..2): rpp faster on every one of 9 pairs, exact p = 2 / 512.
    let answer: Comparison = serde_json::from_slice(
        &get(
            &client,
            "fleet/compare?baseline=dwa;metric=travel_time,path_length",
        )
        .await
        .unwrap(),
    )
    .unwrap();
    let query =
        CompareQuery::from_query([("baseline", "dwa"), ("metric", "travel_time,path_length")])
            .unwrap();
    assert_eq!(answer, compare(&query, &all));
    let tt = &answer.metrics[0];
    assert_eq!((tt.metric.as_str(), tt.pairs), ("travel_time", 9));
    assert!((tt.wilcoxon_p.unwrap() - 2.0 / 512.0).abs() < 1e-15);
    assert_eq!(tt.better, Some(Better::Planner));
    // Success: dwa collided on 3 tasks that rpp reached: McNemar b = 0, c = 3, p = 0.25.
    assert_eq!(answer.success[0].planner_only, 3);
    assert_eq!(answer.success[0].mcnemar_p, 0.25);
    assert_eq!(answer.tests, 3);

    // Bad queries are error replies that say why.
    let e = get(&client, "fleet/stats?group_by=colour")
        .await
        .unwrap_err();
    assert!(e.contains("colour"), "{e}");
    let e = get(&client, "fleet/compare?metric=speed")
        .await
        .unwrap_err();
    assert!(e.contains("speed"), "{e}");
    let e = get(&client, "fleet/compare?label.a;b=c").await.unwrap_err();
    assert!(!e.is_empty());

    // The program prints the same: the comparison as JSON, the grouped table within 100
    // columns.
    let out = tokio::task::spawn_blocking(move || {
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let live = ["--connect", endpoint.as_str(), "--no-multicast-scouting"];
        let json = run_cli(
            &[
                &["compare", "--baseline", "dwa", "--metric", "travel_time"],
                &live[..],
                &["--metric", "path_length", "--format", "json"],
            ]
            .concat(),
        );
        let table = run_cli(&[&["stats", "--group-by", "planner,map"], &live[..]].concat());
        let compare_table = run_cli(&[&["compare"], &live[..]].concat());
        let dir = tempfile::tempdir().unwrap();
        let html_path = dir.path().join("live.html");
        let html_arg = html_path.to_string_lossy().into_owned();
        let stats = run_cli(
            &[
                &[
                    "report",
                    "--live",
                    "--html",
                    html_arg.as_str(),
                    "--baseline",
                    "dwa",
                    "--format",
                    "json",
                ],
                &live[..],
            ]
            .concat(),
        );
        let html = std::fs::read_to_string(&html_path).unwrap();
        // Typos answer loudly: a warning naming the known values, and a failure.
        let typo = |args: &[&str]| {
            let out = Command::new(env!("CARGO_BIN_EXE_fleet-aggregator"))
                .args(args)
                .args(live)
                .output()
                .expect("fleet-aggregator runs");
            assert!(!out.status.success(), "{args:?} succeeded");
            String::from_utf8_lossy(&out.stderr).into_owned()
        };
        let warnings = [
            typo(&["stats", "--planner", "DWA"]),
            typo(&["stats", "--map", "office2", "--group-by", "planner"]),
            typo(&["compare", "--baseline", "teb"]),
        ];
        (json, table, compare_table, stats, html, warnings)
    })
    .await
    .unwrap();
    let [planner, map, baseline] = &out.5;
    assert!(
        planner.contains("warning: planner DWA matches no run; known planners: dwa, rpp")
            && planner.contains("no run matches the filter"),
        "{planner}"
    );
    assert!(
        map.contains("warning: map office2 matches no run; known maps: maze, office02"),
        "{map}"
    );
    assert!(
        baseline.contains("warning: baseline teb matches no run; known planners: dwa, rpp"),
        "{baseline}"
    );
    let printed: Comparison = serde_json::from_str(&out.0).unwrap();
    assert_eq!(printed, answer);
    assert!(out.1.contains("dwa / maze"), "{}", out.1);
    for line in out.1.lines() {
        assert!(line.chars().count() <= 100, "{line}");
    }
    // The terminal's comparison: the verdict first, then rpp's table, within 100 columns.
    // Travel time on the 9 pairs where both reached: Δ = -1 - 0.05 k for k = 3..11, median
    // -1.35 s (k = 7) against dwa's median of 27 s: -5%; exact p = 2 / 2^9 = 0.0039.
    assert!(
        out.2.starts_with("Verdict against the baseline dwa"),
        "{}",
        out.2
    );
    assert!(
        out.2
            .contains("    better: travel_time -1.35 s (-5%, p 0.0039)"),
        "{}",
        out.2
    );
    assert!(
        out.2.contains("rpp against dwa:") && out.2.contains("travel_time ↓"),
        "{}",
        out.2
    );
    for line in out.2.lines() {
        assert!(line.chars().count() <= 100, "{line}");
    }

    let _ = stop.send(());
    let _ = tokio::time::timeout(Duration::from_secs(10), task).await;
}

/// Two aggregators (two sites) that collected overlapping runs: the client's grouped
/// statistics, comparison and per-planner statistics with several filters are computed over
/// the distinct runs (each `(robot, run_id)` once), as the direct computation gives them (one
/// aggregator's own answer is served as it is: the test above).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn several_aggregators_merge_their_runs_by_the_one_rule() {
    use fleet_aggregator::client::{self, Served};
    use fleet_proto::stats::StatsQuery;
    let all = reports();
    // Site a: the first 17 runs; site b: runs 8 to the end (9 shared).
    let (a_runs, b_runs) = (all[..17].to_vec(), all[8..].to_vec());
    let ports = [27_331, 27_332];
    let mut stops = Vec::new();
    let mut tasks = Vec::new();
    for (port, (name, runs)) in ports.iter().zip([("site-a", a_runs), ("site-b", b_runs)]) {
        let session = ZenohArgs::loopback(Some(*port), &[]).open().await.unwrap();
        let mut options = CollectorOptions::new(name);
        options.preload = runs;
        options.resync_period = Duration::from_secs(3600);
        let (stop, stopped) = oneshot::channel::<()>();
        stops.push(stop);
        tasks.push(tokio::spawn(collect::run(session, options, None, async {
            let _ = stopped.await;
        })));
    }
    let both = ZenohArgs::loopback(None, &ports).open().await.unwrap();
    let timeout = Duration::from_secs(3);
    let filter =
        StatsFilter::from_query([("label.stack", "jazzy,humble"), ("map", "maze")]).unwrap();
    // Wait until both answer.
    let mut ready = false;
    for _ in 0..200 {
        if let Ok(client::Answer::Merged(_)) =
            client::fleet_stats(&both, "fleet", &filter, timeout).await
        {
            ready = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(ready, "both aggregators answer");

    let mut seen = std::collections::HashSet::new();
    let distinct: Vec<RunReport> = all
        .iter()
        .filter(|r| seen.insert((r.robot.clone(), r.run_id.clone())))
        .cloned()
        .collect();
    // Per planner, two filters at once (the selector separates them as Zenoh does).
    let stats = client::fleet_stats(&both, "fleet", &filter, timeout)
        .await
        .unwrap();
    assert_eq!(stats.stats(), &FleetStats::from_reports(&filter, &distinct));
    assert_eq!(stats.stats().runs, 12);

    // Grouped: merged from both, equal to the direct computation over the distinct runs.
    let query = StatsQuery {
        filter: filter.clone(),
        group_by: Some(GroupField::parse_list("planner,task").unwrap()),
    };
    let grouped = client::fleet_grouped(&both, "fleet", &query, timeout)
        .await
        .unwrap();
    let fields = query.group_by.clone().unwrap();
    let want = GroupedStats::from_reports(&filter, &fields, &distinct);
    match &grouped {
        Served::Merged {
            answer,
            aggregators,
            distinct,
            ..
        } => {
            assert_eq!(answer, &want);
            assert_eq!(aggregators.len(), 2);
            assert_eq!(*distinct as u64, want.runs);
        }
        Served::One { .. } => panic!("two aggregators answered: {}", grouped.how()),
    }
    // The comparison: merged, the same as over the distinct runs.
    let cq = CompareQuery::from_query([("baseline", "dwa"), ("metric", "travel_time")]).unwrap();
    let compared = client::fleet_compare(&both, "fleet", &cq, timeout)
        .await
        .unwrap();
    assert!(
        matches!(compared, Served::Merged { .. }),
        "{}",
        compared.how()
    );
    assert_eq!(compared.answer(), &compare(&cq, &distinct));
    // Travel time on the 9 tasks where both reached (dwa collided on 3).
    assert_eq!(compared.answer().metrics[0].pairs, 9);

    for stop in stops {
        let _ = stop.send(());
    }
    for task in tasks {
        let _ = tokio::time::timeout(Duration::from_secs(10), task).await;
    }
}
