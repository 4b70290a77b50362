//! The demo end to end, small: `fleet-sim demo` on one map, three planners, every task with
//! three seeds (the same for every planner), real agents and aggregator. Its verdict is
//! checked against the runs it archived by a second method: a sign test over the pairs,
//! computed here from the reports with the rule of `docs/metrics.md` written out by hand. A
//! difference the planners really have is named; none is named where the pairs' signs show
//! none.

use std::collections::BTreeMap;
use std::process::Command;

use fleet_aggregator::archive::{files_in, read_archive};
use fleet_proto::compare::{Better, Comparison};
use fleet_proto::metrics::AnyMetric;
use fleet_proto::report::{Outcome, RunReport};
use fleet_tests::bin;

/// Metrics read on reached runs only (`docs/metrics.md`), written out again.
const REACHED_ONLY: [&str; 8] = [
    "travel_time",
    "path_length",
    "path_efficiency",
    "stop_time",
    "path_smoothness",
    "velocity_smoothness",
    "jerk",
    "angle_over_length",
];

/// The two-sided sign test of `plus` positive and `minus` negative differences.
fn sign_test(plus: u64, minus: u64) -> f64 {
    let n = plus + minus;
    if n == 0 {
        return 1.0;
    }
    let k = plus.min(minus);
    let mut tail = 0.0;
    let mut choose = 1.0_f64;
    for i in 0..=k {
        if i > 0 {
            choose *= (n - i + 1) as f64 / i as f64;
        }
        tail += choose;
    }
    (2.0 * tail / 2f64.powi(n as i32)).min(1.0)
}

#[test]
fn the_demos_verdict_names_the_differences_the_pairs_show_and_only_those() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(bin("fleet-sim"))
        .args(["demo", "--maps", "room02", "--people", "0", "--robots", "3"])
        .args(["--seeds", "3", "--speedup", "8", "--dir"])
        .arg(dir.path())
        .output()
        .expect("fleet-sim demo runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let verdict_at = stdout
        .find("Verdict against the baseline")
        .unwrap_or_else(|| panic!("no verdict:\n{stdout}"));
    let verdict = &stdout[verdict_at..];
    for line in stdout.lines() {
        assert!(line.chars().count() <= 100, "wider than 100: {line}");
    }

    // The archived runs, and the comparison the demo printed as JSON.
    let mut reports: Vec<RunReport> = Vec::new();
    for file in files_in(&dir.path().join("archive")).unwrap() {
        let contents = read_archive(&file).unwrap();
        assert!(contents.error.is_none(), "{:?}", contents.error);
        reports.extend(contents.reports);
    }
    assert_eq!(reports.len(), 27, "3 planners x 3 tasks x 3 seeds");
    let json = Command::new(bin("fleet-aggregator"))
        .args(["compare", "--format", "json", "--archive"])
        .arg(dir.path().join("archive"))
        .output()
        .unwrap();
    assert!(json.status.success());
    let c: Comparison = serde_json::from_slice(&json.stdout).unwrap();
    let baseline = c.baseline.clone().unwrap();

    // Pairs by (task, seed), per planner against the baseline; signs of the differences.
    let by_key: BTreeMap<(&str, &str, Option<u64>), &RunReport> = reports
        .iter()
        .map(|r| ((r.planner.as_str(), r.task_or_unknown(), r.seed), r))
        .collect();
    let mut found = 0;
    for m in &c.metrics {
        let metric = AnyMetric::from_name(&m.metric).unwrap();
        let (mut plus, mut minus) = (0u64, 0u64);
        for (&(planner, task, seed), r) in &by_key {
            if planner != m.planner {
                continue;
            }
            let Some(b) = by_key.get(&(baseline.as_str(), task, seed)) else {
                continue;
            };
            let both_reached = r.outcome == Outcome::Reached && b.outcome == Outcome::Reached;
            if REACHED_ONLY.contains(&m.metric.as_str()) && !both_reached {
                continue;
            }
            let (Some(x), Some(y)) = (
                metric.get(&r.metrics, &r.extra_metrics),
                metric.get(&b.metrics, &b.extra_metrics),
            ) else {
                continue;
            };
            match (x - y).partial_cmp(&0.0) {
                Some(std::cmp::Ordering::Greater) => plus += 1,
                Some(std::cmp::Ordering::Less) => minus += 1,
                _ => {}
            }
        }
        let p = sign_test(plus, minus);
        let what = format!(
            "{} {}: {plus} up, {minus} down, sign p {p:.4}",
            m.planner, m.metric
        );
        match m.better {
            Some(better) => {
                found += 1;
                // A named difference goes the way most pairs go, and the printed verdict
                // names it.
                let planner_lower = minus > plus;
                let planner_better = planner_lower == m.lower_is_better;
                assert_eq!(
                    better == Better::Planner,
                    planner_better,
                    "{what}: {better:?}"
                );
                assert!(p < 0.2, "{what}: named, but the signs barely lean");
                assert!(verdict.contains(&m.metric), "{what}: not in\n{verdict}");
            }
            None => {
                // Where the signs are balanced, nothing may be named.
                if p > 0.5 {
                    assert_eq!(m.better, None, "{what}");
                }
            }
        }
    }
    assert!(
        found > 0,
        "the planners differ, and no difference was named:\n{verdict}"
    );
    assert!(
        verdict.contains("better:") || verdict.contains("worse:"),
        "{verdict}"
    );
}
