//! Statistics computed directly from run reports, in one pass and a sort: the reference the
//! statistics index agrees with (`n`, order statistics exactly; moments to rounding), and what
//! small run sets use. `FleetStats::from_reports(..)` and `GroupedStats::from_reports(..)` with
//! [`FleetStatsOf`] and [`GroupedStatsOf`] in scope. Reports are deduplicated on
//! `(robot, run_id)`, the first kept.

use std::collections::{BTreeMap, HashSet};

use fleet_proto::groups::{GroupField, GroupStats, GroupedStats};
use fleet_proto::metrics::{AnyMetric, ExtraMetric, Metric};
use fleet_proto::report::RunReport;
use fleet_proto::stats::{FleetStats, MetricSummaries, OutcomeCounts, PlannerStats, StatsFilter};
use fleet_proto::summary::MetricSummary;

use super::summary::{success_rate, Summarize};

/// Per-planner statistics from reports.
pub trait FleetStatsOf {
    /// The statistics of `reports` under `filter`, computed directly from the reports: the
    /// reference that an aggregator's index agrees with. Reports are deduplicated on
    /// `(robot, run_id)`, the first kept. Cost: O(n log n) in the number of reports.
    fn from_reports<'a>(
        filter: &StatsFilter,
        reports: impl IntoIterator<Item = &'a RunReport>,
    ) -> Self;
}

/// Grouped statistics from reports.
pub trait GroupedStatsOf {
    /// The statistics of `reports` under `filter`, grouped by `fields`; reports deduplicated
    /// on `(robot, run_id)`, the first kept. O(n log n).
    fn from_reports<'a>(
        filter: &StatsFilter,
        fields: &[GroupField],
        reports: impl IntoIterator<Item = &'a RunReport>,
    ) -> Self;
}

impl FleetStatsOf for FleetStats {
    fn from_reports<'a>(
        filter: &StatsFilter,
        reports: impl IntoIterator<Item = &'a RunReport>,
    ) -> FleetStats {
        let mut seen: HashSet<(&str, &str)> = HashSet::new();
        let mut selected: Vec<&RunReport> = reports
            .into_iter()
            .filter(|r| seen.insert((r.robot.as_str(), r.run_id.as_str())) && filter.matches(r))
            .collect();
        selected.sort_by(|a, b| a.planner.cmp(&b.planner));
        let mut planners = Vec::new();
        for group in selected.chunk_by(|a, b| a.planner == b.planner) {
            let mut outcomes = OutcomeCounts::default();
            let mut robots: HashSet<&str> = HashSet::new();
            for r in group {
                outcomes.add(r.outcome, 1);
                robots.insert(&r.robot);
            }
            let (success_rate, success_rate_ci95) = success_rate(&outcomes);
            planners.push(PlannerStats {
                planner: group[0].planner.clone(),
                runs: group.len() as u64,
                robots: robots.len() as u64,
                outcomes,
                success_rate,
                success_rate_ci95,
                metrics: MetricSummaries::from_fn(|m| {
                    MetricSummary::from_values(
                        group
                            .iter()
                            .filter_map(|r| filter.runs.value(AnyMetric::Mrpb(m), r)),
                    )
                }),
            });
        }
        FleetStats {
            filters: filter.clone(),
            runs: selected.len() as u64,
            planners,
        }
    }
}

impl GroupedStatsOf for GroupedStats {
    fn from_reports<'a>(
        filter: &StatsFilter,
        fields: &[GroupField],
        reports: impl IntoIterator<Item = &'a RunReport>,
    ) -> GroupedStats {
        let mut seen: HashSet<(&str, &str)> = HashSet::new();
        let mut groups: BTreeMap<Vec<&str>, Vec<&RunReport>> = BTreeMap::new();
        for r in reports {
            if !(seen.insert((r.robot.as_str(), r.run_id.as_str())) && filter.matches(r)) {
                continue;
            }
            let key: Vec<&str> = fields.iter().map(|f| f.value_of(r)).collect();
            groups.entry(key).or_default().push(r);
        }
        let groups = groups
            .into_iter()
            .map(|(key, group)| {
                let mut outcomes = OutcomeCounts::default();
                let mut robots: HashSet<&str> = HashSet::new();
                for r in &group {
                    outcomes.add(r.outcome, 1);
                    robots.insert(&r.robot);
                }
                group_stats(
                    fields
                        .iter()
                        .zip(key)
                        .map(|(f, v)| (f.name(), v.to_owned())),
                    outcomes,
                    robots.len(),
                    |m| {
                        MetricSummary::from_values(
                            group
                                .iter()
                                .filter_map(|r| filter.runs.value(AnyMetric::Mrpb(m), r)),
                        )
                    },
                    |m| {
                        MetricSummary::from_values(
                            group
                                .iter()
                                .filter_map(|r| filter.runs.value(AnyMetric::Extra(m), r)),
                        )
                    },
                )
            })
            .collect();
        grouped_stats(filter, fields, groups)
    }
}

/// One group's statistics from its key, outcomes, number of robots and the summary of each
/// metric: the one assembly of a [`GroupStats`], whichever way its numbers were computed.
pub(super) fn group_stats(
    key: impl IntoIterator<Item = (String, impl Into<String>)>,
    outcomes: OutcomeCounts,
    robots: usize,
    metric: impl Fn(Metric) -> MetricSummary,
    extra: impl Fn(ExtraMetric) -> MetricSummary,
) -> GroupStats {
    let (success_rate, success_rate_ci95) = success_rate(&outcomes);
    GroupStats {
        key: key.into_iter().map(|(f, v)| (f, v.into())).collect(),
        runs: outcomes.total(),
        robots: robots as u64,
        outcomes,
        success_rate,
        success_rate_ci95,
        metrics: MetricSummaries::from_fn(metric),
        extra_metrics: ExtraMetric::ALL
            .into_iter()
            .map(|m| (m.name().to_owned(), extra(m)))
            .collect(),
    }
}

/// The grouped answer of `groups` (in the order given) under `filter`, grouped by `fields`.
pub(super) fn grouped_stats(
    filter: &StatsFilter,
    fields: &[GroupField],
    groups: Vec<GroupStats>,
) -> GroupedStats {
    GroupedStats {
        filters: filter.clone(),
        group_by: fields.iter().map(GroupField::name).collect(),
        runs: groups.iter().map(|g| g.runs).sum(),
        groups,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fleet_proto::metrics::{ExtraMetrics, Metrics};
    use fleet_proto::report::Outcome;

    fn q(s: &str) -> StatsFilter {
        let pairs = s.split('&').filter_map(|p| p.split_once('='));
        StatsFilter::from_query(pairs).unwrap()
    }

    fn report(robot: &str, run: &str, planner: &str, outcome: Outcome, t: f64) -> RunReport {
        RunReport::builder(robot, run, planner)
            .map("office02")
            .outcome(outcome)
            .times(t, t + 10.0)
            .records(10)
            .metrics(Metrics {
                travel_time: Some(t),
                ..Metrics::default()
            })
            .build()
    }

    fn run(id: &str, planner: &str, map: Option<&str>, task: Option<&str>, tt: f64) -> RunReport {
        let mut b = RunReport::builder("bot", id, planner)
            .metrics(Metrics {
                travel_time: Some(tt),
                ..Metrics::default()
            })
            .extra_metrics(ExtraMetrics {
                path_length: Some(tt * 2.0),
                ..ExtraMetrics::default()
            })
            .label("stack", if tt > 2.0 { "jazzy" } else { "humble" });
        if let Some(m) = map {
            b = b.map(m);
        }
        if let Some(t) = task {
            b = b.task(t);
        }
        b.build()
    }

    #[test]
    fn groups_by_hand() {
        let reports = [
            run("a", "dwa", Some("office02"), Some("office02/1"), 1.0),
            run("b", "dwa", Some("office02"), Some("office02/2"), 3.0),
            run("c", "dwa", Some("maze"), None, 5.0),
            run("d", "rpp", Some("office02"), Some("office02/1"), 2.0),
            run("a", "dwa", Some("office02"), Some("office02/1"), 1.0),
        ];
        let fields = GroupField::parse_list("planner,map").unwrap();
        let g = GroupedStats::from_reports(&StatsFilter::default(), &fields, &reports);
        assert_eq!(g.runs, 4);
        assert_eq!(g.group_by, ["planner", "map"]);
        let keys: Vec<(&str, &str)> = g
            .groups
            .iter()
            .map(|s| (s.key["planner"].as_str(), s.key["map"].as_str()))
            .collect();
        assert_eq!(
            keys,
            [("dwa", "maze"), ("dwa", "office02"), ("rpp", "office02")]
        );
        let dwa_office = &g.groups[1];
        assert_eq!(dwa_office.runs, 2);
        assert_eq!(dwa_office.metrics.travel_time.mean, Some(2.0));
        assert_eq!(dwa_office.extra_metrics["path_length"].mean, Some(4.0));
        // Task: a run without one is `unknown`; a label too.
        let by_task = GroupedStats::from_reports(
            &StatsFilter::default(),
            &GroupField::parse_list("task").unwrap(),
            &reports,
        );
        let tasks: Vec<&str> = by_task
            .groups
            .iter()
            .map(|s| s.key["task"].as_str())
            .collect();
        assert_eq!(tasks, ["office02/1", "office02/2", "unknown"]);
        assert_eq!(by_task.groups[0].runs, 2);
        let by_label = GroupedStats::from_reports(
            &StatsFilter::default(),
            &GroupField::parse_list("label.stack").unwrap(),
            &reports,
        );
        let counts: Vec<(&str, u64)> = by_label
            .groups
            .iter()
            .map(|s| (s.key["label.stack"].as_str(), s.runs))
            .collect();
        assert_eq!(counts, [("humble", 2), ("jazzy", 2)]);
        let json = serde_json::to_value(&by_label).unwrap();
        let back: GroupedStats = serde_json::from_value(json).unwrap();
        assert_eq!(back, by_label);
    }

    #[test]
    fn from_reports_by_hand() {
        // dwa: r1/a reached (tt 1), r2/b collided (tt 3), r1/a again (a duplicate, ignored);
        // teb: r1/c reached (tt 5).
        let reports = [
            report("r1", "a", "dwa", Outcome::Reached, 1.0),
            report("r2", "b", "dwa", Outcome::Collided, 3.0),
            report("r1", "a", "dwa", Outcome::Reached, 1.0),
            report("r1", "c", "teb", Outcome::Reached, 5.0),
        ];
        let s = FleetStats::from_reports(&StatsFilter::default(), &reports);
        assert_eq!(s.runs, 3);
        let dwa = s.planner("dwa").unwrap();
        assert_eq!((dwa.runs, dwa.robots), (2, 2));
        assert_eq!((dwa.outcomes.reached, dwa.outcomes.collided), (1, 1));
        assert_eq!(dwa.success_rate, Some(0.5));
        // Travel time is read on reached runs: r1/a's alone; with runs=all, both.
        assert_eq!(dwa.metrics.travel_time.n, 1);
        assert_eq!(dwa.metrics.travel_time.mean, Some(1.0));
        let all = StatsFilter {
            runs: fleet_proto::stats::RunsRead::All,
            ..StatsFilter::default()
        };
        let every = FleetStats::from_reports(&all, &reports);
        let dwa_all = every.planner("dwa").unwrap();
        assert_eq!(dwa_all.metrics.travel_time.mean, Some(2.0));
        assert_eq!(dwa_all.metrics.travel_time.median, Some(2.0));
        assert_eq!(dwa.metrics.path_smoothness.n, 0);
        assert_eq!(s.planners[1].planner, "teb");
        let json = serde_json::to_value(&s).unwrap();
        let keys: Vec<&String> = json["planners"][0]["metrics"]
            .as_object()
            .unwrap()
            .keys()
            .collect();
        assert_eq!(keys.len(), 6);
        assert_eq!(json["planners"][0]["outcomes"]["collided"], 1);
        let back: FleetStats = serde_json::from_value(json).unwrap();
        assert_eq!(back, s);
        let only_teb = FleetStats::from_reports(&q("since=4"), &reports);
        assert_eq!(only_teb.runs, 1);
        assert_eq!(only_teb.planners.len(), 1);
    }
}
