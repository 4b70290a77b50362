//! A snapshot of the statistics index ([`IndexSnapshot`]), taken in microseconds under the
//! lock that guards the index, and the statistics computed from it after the lock is
//! released: grouped statistics ([`IndexSnapshot::grouped`]), and the reports that
//! comparisons and run listings read ([`IndexSnapshot::reports`]).
//!
//! # The plan of grouped statistics
//!
//! Grouped by planner and/or map, filtered at most on planner, map and `since`, every group is
//! a union of (planner, map) cells, and the answer comes from the cells' value-sorted columns
//! of every metric, shared with the index (`IndexSnapshot::grouped_from_cells`):
//!
//! - per bucket (planner, map, robot, outcome) of a selected cell, its runs (its count, or
//!   with `since` two binary searches in its sorted start times) into its group's outcomes
//!   and robots: O(B log);
//! - per group and metric, in parallel, the summary of its cells' columns
//!   (`summary_of_columns`): cells holding at most [`SORT_MAX`] values copied out in order,
//!   to the last bit; a larger single cell (`group_by=planner,map`) from its blocks' counts
//!   and suffix sums since `since`, O(blocks + 1 024) per order statistic; several cells
//!   (`group_by=map`, `group_by=planner`) by a bisection of the order keys across their
//!   columns, O(64 · cells · log 1 024) per order statistic, or with `since` their selected
//!   values copied out (branch-free) and summarised in any order. Order statistics exactly,
//!   moments to rounding (exactly, when copied out and at most [`SORT_MAX`]).
//!
//! Any other grouping (robot, task, labels) or filter (robot, outcome, task, labels) takes
//! the pass over the rows:
//!
//! 1. Per class (the runs sharing planner, map, robot, outcome, task and labels): whether
//!    the filter's fields select it, by a look-up of each of its ids in the selection of each
//!    dictionary (O(B + names)); and its group, the values of the fields grouped by, every
//!    field being a class's (O(B · fields)).
//! 2. One pass over the runs' rows, in arrival order, split in parallel over consecutive
//!    segments: a run of a selected class that started since `since` is counted in its
//!    group (outcome, robot) and each of its defined values is appended to its group's list
//!    for that metric (O(N · 13), streaming).
//! 3. Per group and metric, in parallel, the summary: up to [`SORT_MAX`] values sorted, and
//!    `MetricSummary::from_sorted` (the very numbers of the direct computation from
//!    reports); more by the index's histogram selection (order statistics exactly, moments to
//!    rounding, in a few linear passes).
//!
//! Groups are listed in the order of their keys, as `GroupedStats::from_reports` lists them.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::sync::Arc;

use fleet_proto::groups::{GroupError, GroupField, GroupStats, GroupedStats, MAX_GROUPS};
use fleet_proto::metrics::{ExtraMetric, Metric};
use fleet_proto::report::{Outcome, RunReport, UNKNOWN_TASK};
use fleet_proto::stats::{FleetStats, OutcomeCounts, RunsRead, StatsFilter};
use fleet_proto::summary::MetricSummary;
use rayon::prelude::*;

use super::direct::{group_stats, grouped_stats, FleetStatsOf, GroupedStatsOf};
use super::index::{
    labels_selected, outcome_index, summary_of_columns, summary_unsorted, BucketKey, Cell,
    CoarseKey, RunRow, SharedTimes, ALL_METRICS,
};
use super::log::Snapshot;
use super::summary::Summarize;

/// Groups of at most this many values of a metric are summarised by sorting them: the
/// numbers of the direct computation, to the last bit.
pub const SORT_MAX: usize = 4096;

/// No group: the bucket is not selected.
const NO_GROUP: u32 = u32::MAX;

/// What the statistics index held when the snapshot was taken, shared with it (see
/// [`super::log`]): each run counted once, in arrival order.
#[derive(Debug, Clone, Default)]
pub struct IndexSnapshot {
    pub(crate) reports: Snapshot<RunReport>,
    pub(crate) rows: Snapshot<RunRow>,
    pub(crate) buckets: Snapshot<BucketKey>,
    pub(crate) planners: Snapshot<String>,
    pub(crate) maps: Snapshot<Option<String>>,
    pub(crate) robots: Snapshot<String>,
    pub(crate) tasks: Snapshot<String>,
    pub(crate) labelsets: Snapshot<BTreeMap<String, String>>,
    /// The index's buckets (planner, map, robot, outcome), by id: keys, run counts, cells
    /// and sorted start times (shared blocks).
    pub(crate) coarse: Snapshot<CoarseKey>,
    pub(crate) coarse_runs: Vec<u32>,
    pub(crate) coarse_cell: Snapshot<u32>,
    pub(crate) coarse_times: SharedTimes,
    /// The (planner, map) cells and their value-sorted columns of every metric (shared
    /// blocks).
    pub(crate) cells: Vec<Arc<Cell>>,
}

/// One part of the pass over the rows: per group, its counts and its values by metric.
#[derive(Debug, Default)]
struct Part {
    outcomes: Vec<OutcomeCounts>,
    values: Vec<Vec<Vec<f64>>>,
    /// Buckets with a selected run, as bits.
    hit: Vec<u64>,
}

impl IndexSnapshot {
    /// Number of runs.
    pub fn len(&self) -> usize {
        self.reports.len()
    }

    /// Whether there is no run.
    pub fn is_empty(&self) -> bool {
        self.reports.is_empty()
    }

    /// Every run's report, in arrival order (each run once).
    pub fn reports(&self) -> impl ExactSizeIterator<Item = &RunReport> + '_ {
        self.reports.iter()
    }

    /// The per-planner statistics of `filter` with `runs=all`, which the index's columns do
    /// not hold (they hold the values the default rule reads): computed from the reports,
    /// O(N log N), once the index's lock is released. The same numbers as
    /// [`StatsIndex::query`](super::StatsIndex::query).
    pub fn stats(&self, filter: &StatsFilter) -> FleetStats {
        FleetStats::from_reports(filter, self.reports())
    }

    /// The statistics of the runs `filter` selects, grouped by `fields`: equal to
    /// `GroupedStats::from_reports` over the reports (see the module doc for the plan and
    /// how exactly). Refused when the selected buckets fall into more than [`MAX_GROUPS`]
    /// groups (an answer, and the memory it takes, bounded whatever names the runs carry).
    pub fn grouped(
        &self,
        filter: &StatsFilter,
        fields: &[GroupField],
    ) -> Result<GroupedStats, GroupError> {
        if filter.runs == RunsRead::All {
            // The rows and cells hold the values the default rule reads: `runs=all` from the
            // reports, by the direct computation (O(N log N)).
            let answer = GroupedStats::from_reports(filter, fields, self.reports());
            if answer.groups.len() > MAX_GROUPS {
                return Err(GroupError::TooManyGroups);
            }
            return Ok(answer);
        }
        if let Some(answer) = self.grouped_from_cells(filter, fields) {
            return answer;
        }
        let Some((group_of, keys)) = self.groups_of_buckets(filter, fields) else {
            return Err(GroupError::TooManyGroups);
        };
        let groups = keys.len();
        let since = filter.since;
        let nb = self.buckets.len();
        let outcome_of: Vec<u8> = self
            .buckets
            .iter()
            .map(|b| outcome_index(b.outcome) as u8)
            .collect();

        // Consecutive segments per part: a few parts per thread.
        let segments: Vec<&[RunRow]> = self.rows.segments().collect();
        let per_part = segments
            .len()
            .div_ceil(4 * rayon::current_num_threads())
            .max(1);
        let parts: Vec<Part> = segments
            .par_chunks(per_part)
            .map(|chunk| {
                let mut part = Part {
                    outcomes: vec![OutcomeCounts::default(); groups],
                    values: vec![vec![Vec::new(); ALL_METRICS]; groups],
                    hit: vec![0; nb.div_ceil(64)],
                };
                for row in chunk.iter().flat_map(|s| s.iter()) {
                    let b = row.bucket as usize;
                    let Some(&g) = group_of.get(b) else { continue };
                    if g == NO_GROUP || !since.is_none_or(|t| row.started >= t) {
                        continue;
                    }
                    let g = g as usize;
                    part.outcomes[g].add(Outcome::ALL[outcome_of[b] as usize], 1);
                    part.hit[b >> 6] |= 1 << (b & 63);
                    for (list, &v) in part.values[g].iter_mut().zip(&row.values) {
                        if v.is_finite() {
                            list.push(v);
                        }
                    }
                }
                part
            })
            .collect();

        // Per group: counts and robots, then the summaries (groups and metrics in parallel).
        let mut outcomes = vec![OutcomeCounts::default(); groups];
        let mut hit = vec![0u64; nb.div_ceil(64)];
        for part in &parts {
            for (total, o) in outcomes.iter_mut().zip(&part.outcomes) {
                for outcome in Outcome::ALL {
                    total.add(outcome, o.get(outcome));
                }
            }
            for (h, p) in hit.iter_mut().zip(&part.hit) {
                *h |= p;
            }
        }
        let mut robots: Vec<HashSet<u32>> = vec![HashSet::new(); groups];
        for (b, key) in self.buckets.iter().enumerate() {
            if (hit[b >> 6] >> (b & 63)) & 1 == 1 {
                if let Some(&g) = group_of.get(b).filter(|&&g| g != NO_GROUP) {
                    robots[g as usize].insert(key.robot);
                }
            }
        }
        let order = ordered(&keys, &outcomes);
        let summaries = summaries_of(&order, |g, m| {
            let mut values: Vec<f64> =
                Vec::with_capacity(parts.iter().map(|p| p.values[g][m].len()).sum());
            for p in &parts {
                values.extend_from_slice(&p.values[g][m]);
            }
            summarise(&mut values)
        });
        Ok(assemble(
            filter, fields, &keys, &order, &outcomes, &robots, summaries,
        ))
    }

    /// Grouped statistics from the cells' value-sorted columns, when the groups are unions of
    /// (planner, map) cells: grouped by planner and/or map, filtered at most on planner, map
    /// and `since`; `None` otherwise. Counts and robots from the buckets (their run counts, or
    /// their sorted start times with `since`); each group's summary of each metric from its
    /// cells' columns ([`summary_of_columns`]), instead of a pass over every run.
    fn grouped_from_cells(
        &self,
        filter: &StatsFilter,
        fields: &[GroupField],
    ) -> Option<Result<GroupedStats, GroupError>> {
        let categorical_only = filter.robot.is_empty()
            && filter.outcome.is_empty()
            && filter.task.is_empty()
            && filter.labels.is_empty();
        if !categorical_only
            || !fields
                .iter()
                .all(|f| matches!(f, GroupField::Planner | GroupField::Map))
        {
            return None;
        }
        let planner_sel = selected(&self.planners, &filter.planner);
        let map_sel = self.map_selection(filter);
        let ok = |sel: &[bool], id: u32| sel.get(id as usize).copied().unwrap_or(false);
        let mut ids: HashMap<Vec<&str>, u32> = HashMap::new();
        let mut keys: Vec<Vec<&str>> = Vec::new();
        let mut cell_group = vec![NO_GROUP; self.cells.len()];
        let mut members: Vec<Vec<usize>> = Vec::new();
        for (c, cell) in self.cells.iter().enumerate() {
            if !(ok(&planner_sel, cell.planner) && ok(&map_sel, cell.map)) {
                continue;
            }
            let key: Vec<&str> = fields
                .iter()
                .map(|f| match f {
                    GroupField::Planner => name(&self.planners, cell.planner),
                    _ => self
                        .maps
                        .get(cell.map as usize)
                        .map(|m| m.as_deref().unwrap_or(UNKNOWN_TASK)),
                })
                .map(|v| v.unwrap_or(UNKNOWN_TASK))
                .collect();
            let next = keys.len() as u32;
            let g = *ids.entry(key).or_insert_with_key(|key| {
                keys.push(key.clone());
                members.push(Vec::new());
                next
            });
            if keys.len() > MAX_GROUPS {
                return Some(Err(GroupError::TooManyGroups));
            }
            cell_group[c] = g;
            members[g as usize].push(c);
        }
        let groups = keys.len();
        let mut outcomes = vec![OutcomeCounts::default(); groups];
        let mut robots: Vec<HashSet<u32>> = vec![HashSet::new(); groups];
        for (b, key) in self.coarse.iter().enumerate() {
            let Some(&g) = self
                .coarse_cell
                .get(b)
                .and_then(|&c| cell_group.get(c as usize))
                .filter(|&&g| g != NO_GROUP)
            else {
                continue;
            };
            let n = match filter.since {
                None => self.coarse_runs.get(b).map_or(0, |&n| u64::from(n)),
                Some(t) => self.coarse_times.count_since(b, t) as u64,
            };
            if n > 0 {
                outcomes[g as usize].add(key.outcome, n);
                robots[g as usize].insert(key.robot);
            }
        }
        let order = ordered(&keys, &outcomes);
        let summaries = summaries_of(&order, |g, m| {
            let columns: Vec<_> = members[g]
                .iter()
                .filter_map(|&c| self.cells[c].columns.get(m))
                .collect();
            summary_of_columns(&columns, filter.since, &mut Vec::new())
        });
        Some(Ok(assemble(
            filter, fields, &keys, &order, &outcomes, &robots, summaries,
        )))
    }

    /// Per map id, whether the filter's maps select it (a run of unknown map only when the
    /// filter names none).
    fn map_selection(&self, filter: &StatsFilter) -> Vec<bool> {
        let wanted_maps: HashSet<&str> = filter.map.iter().map(String::as_str).collect();
        self.maps
            .iter()
            .map(|m| {
                wanted_maps.is_empty() || m.as_deref().is_some_and(|m| wanted_maps.contains(m))
            })
            .collect()
    }

    /// Per bucket, its group ([`NO_GROUP`] when the filter does not select it), and the
    /// groups' keys (the values of `fields`, in order); `None` past [`MAX_GROUPS`] groups.
    fn groups_of_buckets(
        &self,
        filter: &StatsFilter,
        fields: &[GroupField],
    ) -> Option<(Vec<u32>, Vec<Vec<&str>>)> {
        let planner_sel = selected(&self.planners, &filter.planner);
        let robot_sel = selected(&self.robots, &filter.robot);
        let task_sel = selected(&self.tasks, &filter.task);
        let wanted_maps: HashSet<&str> = filter.map.iter().map(String::as_str).collect();
        let map_sel: Vec<bool> = self
            .maps
            .iter()
            .map(|m| {
                wanted_maps.is_empty() || m.as_deref().is_some_and(|m| wanted_maps.contains(m))
            })
            .collect();
        let outcome_sel: [bool; 4] =
            Outcome::ALL.map(|o| filter.outcome.is_empty() || filter.outcome.contains(&o));
        let labels_sel = labels_selected(self.labelsets.iter(), filter);
        let ok = |sel: &[bool], id: u32| sel.get(id as usize).copied().unwrap_or(false);
        let mut ids: HashMap<Vec<&str>, u32> = HashMap::new();
        let mut keys: Vec<Vec<&str>> = Vec::new();
        let mut group_of = Vec::with_capacity(self.buckets.len());
        for b in self.buckets.iter() {
            let chosen = ok(&planner_sel, b.planner)
                && ok(&map_sel, b.map)
                && ok(&robot_sel, b.robot)
                && outcome_sel[outcome_index(b.outcome)]
                && ok(&task_sel, b.task)
                && ok(&labels_sel, b.labels);
            if !chosen {
                group_of.push(NO_GROUP);
                continue;
            }
            let key: Vec<&str> = fields.iter().map(|f| self.value_of(f, b)).collect();
            let next = keys.len() as u32;
            let g = *ids.entry(key).or_insert_with_key(|key| {
                keys.push(key.clone());
                next
            });
            if keys.len() > MAX_GROUPS {
                return None;
            }
            group_of.push(g);
        }
        Some((group_of, keys))
    }

    /// A bucket's value of a field, as `GroupField::value_of` gives a report's.
    fn value_of(&self, field: &GroupField, b: &BucketKey) -> &str {
        let value = match field {
            GroupField::Planner => name(&self.planners, b.planner),
            GroupField::Map => self
                .maps
                .get(b.map as usize)
                .map(|m| m.as_deref().unwrap_or(UNKNOWN_TASK)),
            GroupField::Task => name(&self.tasks, b.task),
            GroupField::Robot => name(&self.robots, b.robot),
            GroupField::Label(k) => self
                .labelsets
                .get(b.labels as usize)
                .map(|set| set.get(k).map_or(UNKNOWN_TASK, String::as_str)),
        };
        value.unwrap_or(UNKNOWN_TASK)
    }
}

/// The groups with a run, in the order of their keys (as `GroupedStats::from_reports` lists
/// them).
fn ordered(keys: &[Vec<&str>], outcomes: &[OutcomeCounts]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..keys.len())
        .filter(|&g| outcomes[g].total() > 0)
        .collect();
    order.sort_by(|&a, &b| keys[a].cmp(&keys[b]));
    order
}

/// The answer from each group's counts, robots and summaries (`summaries` in `order`).
fn assemble(
    filter: &StatsFilter,
    fields: &[GroupField],
    keys: &[Vec<&str>],
    order: &[usize],
    outcomes: &[OutcomeCounts],
    robots: &[HashSet<u32>],
    summaries: Vec<Vec<MetricSummary>>,
) -> GroupedStats {
    let groups: Vec<GroupStats> = order
        .iter()
        .zip(summaries)
        .map(|(&g, s)| {
            group_stats(
                fields
                    .iter()
                    .map(GroupField::name)
                    .zip(keys[g].iter().copied()),
                outcomes[g],
                robots[g].len(),
                |m| s[metric_position(m)],
                |m| s[6 + extra_position(m)],
            )
        })
        .collect();
    grouped_stats(filter, fields, groups)
}

/// The name of an id.
fn name(names: &Snapshot<String>, id: u32) -> Option<&str> {
    names.get(id as usize).map(String::as_str)
}

/// Per name, whether `wanted` lists it (every name when `wanted` is empty).
fn selected(names: &Snapshot<String>, wanted: &[String]) -> Vec<bool> {
    if wanted.is_empty() {
        return vec![true; names.len()];
    }
    let wanted: HashSet<&str> = wanted.iter().map(String::as_str).collect();
    names.iter().map(|n| wanted.contains(n.as_str())).collect()
}

/// The summary of one group's finite values of one metric (see the module doc).
fn summarise(values: &mut [f64]) -> MetricSummary {
    if values.len() <= SORT_MAX {
        values.sort_by(f64::total_cmp);
        MetricSummary::from_sorted(values)
    } else {
        summary_unsorted(values, &mut Vec::new())
    }
}

/// The position of a metric in a [`RunRow`].
fn metric_position(metric: Metric) -> usize {
    Metric::ALL
        .iter()
        .position(|&m| m == metric)
        .unwrap_or_default()
}

/// The position of an extra metric among the extra ones of a [`RunRow`].
fn extra_position(metric: ExtraMetric) -> usize {
    ExtraMetric::ALL
        .iter()
        .position(|&m| m == metric)
        .unwrap_or_default()
}

/// `summary(g, m)` of each group `g` of `order` and each metric `m` of a [`RunRow`]: the
/// groups and the metrics in parallel.
fn summaries_of(
    order: &[usize],
    summary: impl Fn(usize, usize) -> MetricSummary + Sync,
) -> Vec<Vec<MetricSummary>> {
    order
        .par_iter()
        .map(|&g| {
            (0..ALL_METRICS)
                .into_par_iter()
                .map(|m| summary(g, m))
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::direct::GroupedStatsOf;
    use crate::stats::index::StatsIndex;
    use fleet_proto::metrics::{ExtraMetrics, Metrics};

    /// Knuth's MMIX LCG: a small deterministic generator for the data.
    fn lcg(mut seed: u64) -> impl FnMut(u64) -> u64 {
        move |n| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) % n
        }
    }

    /// Runs over planners, maps (some unknown), tasks (some unknown), robots and labels (some
    /// absent), with undefined and repeated values, start times with repeats; some delivered
    /// twice.
    fn reports(n: usize, seed: u64) -> Vec<RunReport> {
        let mut next = lcg(seed);
        let mut out = Vec::new();
        for i in 0..n {
            let v = |x: u64| (x != 0).then_some(x as f64 * 0.25);
            let mut b = RunReport::builder(
                format!("r{}", next(6)),
                format!("run{i}"),
                ["dwa", "teb", "rpp"][next(3) as usize],
            )
            .outcome(Outcome::ALL[next(4) as usize])
            .times(next(40) as f64, 100.0)
            .metrics(Metrics {
                min_obstacle_distance: v(next(30)),
                time_in_danger: v(next(3)),
                travel_time: Some(next(500) as f64 * 0.1),
                mean_planning_time: v(next(5)),
                path_smoothness: Some(next(1000) as f64 * 1e-3),
                velocity_smoothness: v(next(9)),
            })
            .extra_metrics(ExtraMetrics {
                path_length: v(next(50)),
                jerk: Some(next(7) as f64),
                ..ExtraMetrics::default()
            });
            match next(4) {
                0 => {}
                k => b = b.map(["office02", "maze", "room"][k as usize - 1]),
            }
            match next(5) {
                0 => {}
                k => b = b.task(format!("task{k}")),
            }
            match next(3) {
                0 => {}
                k => b = b.label("stack", ["humble", "jazzy"][k as usize - 1]),
            }
            if next(4) == 0 {
                b = b.label("site", "lab");
            }
            let r = b.build();
            if next(10) == 0 {
                out.push(r.clone());
            }
            out.push(r);
        }
        out
    }

    fn filter(q: &str) -> StatsFilter {
        let pairs = q.split('&').filter_map(|p| p.split_once('='));
        match StatsFilter::from_query(pairs) {
            Ok(f) => f,
            Err(e) => panic!("{q}: {e}"),
        }
    }

    /// The snapshot's grouped statistics are the direct computation's, to the last bit (every
    /// group has fewer than `SORT_MAX` values), for every grouping and filter; runs arriving
    /// after the snapshot do not change it.
    #[test]
    fn grouped_statistics_equal_the_direct_computation() {
        let all = reports(3000, 5);
        let mut index = StatsIndex::new();
        for r in &all {
            index.insert(r.clone());
        }
        let snap = index.snapshot();
        for r in reports(200, 6) {
            let mut r = r;
            r.run_id = format!("late-{}", r.run_id);
            index.insert(r);
        }
        assert_eq!(snap.len(), 3000);
        assert_eq!(index.len(), 3200);
        let groupings = [
            "planner",
            "planner,map",
            "robot,task",
            "label.stack",
            "task,label.site,planner",
            "map,outcome_free_label",
        ];
        let filters = [
            "",
            "planner=dwa,rpp",
            "task=task1,unknown",
            "label.stack=jazzy",
            "since=20&map=maze",
            "robot=r1&outcome=reached,collided&label.site=lab",
            "task=none",
        ];
        for g in groupings {
            let g = g.replace("outcome_free_label", "label.absent");
            let fields = match GroupField::parse_list(&g) {
                Ok(f) => f,
                Err(e) => panic!("{g}: {e}"),
            };
            for q in filters {
                let f = filter(q);
                let got = snap.grouped(&f, &fields).unwrap();
                let want = GroupedStats::from_reports(&f, &fields, &all);
                assert_eq!(got, want, "group_by={g} {q}");
            }
        }
    }

    /// More groups than an answer may hold: refused, whatever the run count.
    #[test]
    fn too_many_groups_are_refused() {
        let mut index = StatsIndex::new();
        for i in 0..=MAX_GROUPS {
            let r = RunReport::builder("bot", format!("run{i}"), "dwa")
                .task(format!("task{i}"))
                .build();
            index.insert(r);
        }
        let snap = index.snapshot();
        let by_task = [GroupField::Task];
        assert_eq!(
            snap.grouped(&StatsFilter::default(), &by_task),
            Err(GroupError::TooManyGroups)
        );
        let some = filter("task=task1,task2");
        assert_eq!(snap.grouped(&some, &by_task).unwrap().groups.len(), 2);
        assert_eq!(
            snap.grouped(&StatsFilter::default(), &[GroupField::Planner])
                .unwrap()
                .runs,
            MAX_GROUPS as u64 + 1
        );
    }

    /// Above `SORT_MAX` values a group's summary comes from the histogram selection: the
    /// order statistics exactly, the moments to rounding.
    #[test]
    fn large_groups_agree_to_rounding() {
        let all = reports(12_000, 11);
        let mut index = StatsIndex::new();
        index.merge_from(all.iter().cloned());
        let fields = [GroupField::Planner];
        let got = index
            .snapshot()
            .grouped(&StatsFilter::default(), &fields)
            .unwrap();
        let want = GroupedStats::from_reports(&StatsFilter::default(), &fields, &all);
        assert_eq!(got.runs, want.runs);
        assert_eq!(got.groups.len(), want.groups.len());
        let close = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) => (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
            (a, b) => a == b,
        };
        for (g, w) in got.groups.iter().zip(&want.groups) {
            assert_eq!(
                (&g.key, g.runs, g.robots, g.outcomes),
                (&w.key, w.runs, w.robots, w.outcomes)
            );
            let pairs = Metric::ALL
                .into_iter()
                .map(|m| (*g.metrics.get(m), *w.metrics.get(m)))
                .chain(
                    g.extra_metrics
                        .values()
                        .copied()
                        .zip(w.extra_metrics.values().copied()),
                );
            for (a, b) in pairs {
                assert!(a.n > SORT_MAX as u64 || a.n == 0 || a == b, "{a:?} {b:?}");
                assert_eq!(
                    (a.n, a.min, a.median, a.p95, a.max),
                    (b.n, b.min, b.median, b.p95, b.max)
                );
                assert!(close(a.mean, b.mean) && close(a.std, b.std), "{a:?} {b:?}");
            }
        }
    }

    /// Grouped by planner and/or map, from the cells' columns: the direct computation's
    /// statistics (exactly up to `COPY_MAX` values a group, order statistics exactly and
    /// moments to rounding beyond) for groups of one cell and of several, with and without
    /// `since`, over columns of many blocks; a snapshot taken before more runs arrive (into
    /// the blocks it shares) keeps answering for the runs it had.
    #[test]
    fn cell_groupings_equal_the_direct_computation() {
        let first = reports(14_000, 21);
        let mut index = StatsIndex::new();
        index.merge_from(first.iter().cloned());
        let snap = index.snapshot();
        let mut all = first.clone();
        for mut r in reports(6_000, 22) {
            r.run_id = format!("late-{}", r.run_id);
            all.push(r.clone());
            index.insert(r);
        }
        let close = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) => (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
            (a, b) => a == b,
        };
        for (snap, runs) in [(snap, &first), (index.snapshot(), &all)] {
            for g in ["planner", "map", "planner,map", "map,planner"] {
                let fields = GroupField::parse_list(g).unwrap();
                for q in [
                    "",
                    "since=20",
                    "since=39&planner=dwa,teb",
                    "map=maze,room",
                    "since=0",
                ] {
                    let f = filter(q);
                    let got = snap.grouped(&f, &fields).unwrap();
                    let want = GroupedStats::from_reports(&f, &fields, runs);
                    let what = format!("group_by={g} {q}");
                    assert_eq!(
                        (got.runs, got.groups.len(), &got.group_by),
                        (want.runs, want.groups.len(), &want.group_by),
                        "{what}"
                    );
                    for (a, b) in got.groups.iter().zip(&want.groups) {
                        assert_eq!(
                            (&a.key, a.runs, a.robots, a.outcomes, a.success_rate),
                            (&b.key, b.runs, b.robots, b.outcomes, b.success_rate),
                            "{what}"
                        );
                        let pairs = Metric::ALL
                            .into_iter()
                            .map(|m| (*a.metrics.get(m), *b.metrics.get(m)))
                            .chain(
                                a.extra_metrics
                                    .values()
                                    .copied()
                                    .zip(b.extra_metrics.values().copied()),
                            );
                        for (x, y) in pairs {
                            assert_eq!(
                                (x.n, x.min, x.median, x.p95, x.max),
                                (y.n, y.min, y.median, y.p95, y.max),
                                "{what}"
                            );
                            if q.is_empty() || q.starts_with("map") {
                                // Every value of the cells: exact up to `SORT_MAX` of them.
                                assert!(x.n > SORT_MAX as u64 || x == y, "{what}: {x:?} {y:?}");
                            }
                            assert!(close(x.mean, y.mean) && close(x.std, y.std), "{what}");
                        }
                    }
                }
            }
        }
    }
}
