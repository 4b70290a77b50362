//! The statistics index: every run report the aggregator has collected, counted once, and
//! the fleet statistics of any [`StatsFilter`] computed from in-memory columns, without
//! rescanning an archive. Sans-IO: plain values in, plain values out.
//!
//! # Counting each run once
//!
//! A run is identified by `(robot, run_id)`. A report delivered again with the same content is
//! a [`Inserted::Duplicate`]; one with different content is a [`Inserted::Conflict`]: the
//! first is kept and the conflict counted. Several aggregators merge by their run sets, never
//! by their summaries: feed the other aggregators' reports to [`StatsIndex::merge_from`] (or
//! compute [`FleetStats::from_reports`] over the union), and each run still counts once.
//!
//! # Data structure
//!
//! - Runs get dense indices in arrival order; per run the index keeps its bucket (a dense id
//!   of `(planner, map, robot, outcome)`) and its `started_at`.
//! - Per planner and metric, a *column*: the defined values of that metric over the planner's
//!   runs, sorted by value, each with its run index. A column is a list of sorted blocks of at
//!   most 1 024 entries, so an insert costs a binary search and a short memmove, and a scan
//!   reads memory in order.
//! - Per bucket, its number of runs.
//!
//! A query first decides, per bucket, whether the categorical filter (planner, map, robot,
//! outcome) selects it. Without `since`, the run counts, outcomes and robots then come from
//! the buckets alone. With `since`, or when a planner's runs are only partly selected, one
//! pass over the runs marks the selected ones in a bitmask (N bits: 12.5 KB for 100k runs).
//! Each selected planner's columns are then read in value order, keeping the values of
//! selected runs (all of them when every run of the planner is selected), which yields the
//! selected values already sorted, and [`summarize_sorted`] summarises them. So `n`, `min`,
//! `median`, `p95` and `max` are exactly those of `MetricSummary::from_values` over the
//! filtered reports (the same order statistics through the same `quantile_sorted`), and the
//! mean, std and `ci95` agree with it to floating-point rounding (see [`summarize_sorted`]
//! for why they are not computed with Welford's update).
//!
//! # Complexity (N runs, B buckets, P planners)
//!
//! - [`StatsIndex::insert`]: O(1) expected for the key, O(log N + 1 024) per defined metric.
//! - [`StatsIndex::query`]: O(B) to select buckets, O(N) for the mask when needed, and
//!   O(n_p) per metric for each selected planner with n_p runs: at most 6 N sequential reads
//!   and 6 N values summarised. Memory: 12 bytes per defined metric value plus the reports.

use std::collections::HashMap;
use std::hash::Hash;

use fleet_proto::metrics::Metric;
use fleet_proto::report::{Outcome, RunReport};
use fleet_proto::stats::{FleetStats, MetricSummaries, OutcomeCounts, PlannerStats, StatsFilter};
use fleet_proto::summary::{quantile_sorted, student_t_975, MetricSummary};

/// What [`StatsIndex::insert`] did with a report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inserted {
    /// A run not seen before: now counted.
    New,
    /// The run was already there with the same content: nothing changed.
    Duplicate,
    /// The run was already there with different content: the first report is kept, the
    /// conflict counted.
    Conflict,
    /// The index already holds `u32::MAX` runs, the most it can: the report was refused.
    Full,
}

/// How a batch of reports merged into an index ([`StatsIndex::merge_from`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MergeCounts {
    pub new: u64,
    pub duplicates: u64,
    pub conflicts: u64,
    pub refused: u64,
}

/// Largest number of entries in one block of a column before it is split in two.
const BLOCK_MAX: usize = 1024;

/// The defined values of one metric over one planner's runs, sorted by value.
#[derive(Debug, Default, Clone)]
struct Column {
    blocks: Vec<Block>,
    len: usize,
}

/// One sorted block of a column: values and the runs they belong to, side by side.
#[derive(Debug, Default, Clone)]
struct Block {
    values: Vec<f64>,
    runs: Vec<u32>,
}

impl Column {
    fn insert(&mut self, value: f64, run: u32) {
        self.len += 1;
        if self.blocks.is_empty() {
            self.blocks.push(Block {
                values: vec![value],
                runs: vec![run],
            });
            return;
        }
        // The first block whose last value is above `value`, or the last block.
        let b = self
            .blocks
            .partition_point(|b| {
                b.values
                    .last()
                    .is_some_and(|&l| l.total_cmp(&value).is_le())
            })
            .min(self.blocks.len() - 1);
        let block = &mut self.blocks[b];
        let at = block
            .values
            .partition_point(|x| x.total_cmp(&value).is_le());
        block.values.insert(at, value);
        block.runs.insert(at, run);
        if block.values.len() > BLOCK_MAX {
            let half = block.values.len() / 2;
            let upper = Block {
                values: block.values.split_off(half),
                runs: block.runs.split_off(half),
            };
            self.blocks.insert(b + 1, upper);
        }
    }

    /// Appends every value, in order, to `out`.
    fn extend_all(&self, out: &mut Vec<f64>) {
        out.reserve(self.len);
        for block in &self.blocks {
            out.extend_from_slice(&block.values);
        }
    }

    /// Writes, in order, the values of the runs whose bit is set in `mask` (which covers
    /// every run) to the start of `out` (at least as long as the column), and returns how
    /// many. Branch-free: about half the runs may be selected, which a branch would
    /// mispredict.
    fn select_into(&self, mask: &[u64], out: &mut [f64]) -> usize {
        let mut k = 0;
        for block in &self.blocks {
            for (&v, &r) in block.values.iter().zip(&block.runs) {
                let r = r as usize;
                let bit = (mask[r >> 6] >> (r & 63)) & 1;
                // k <= entries seen so far < the column's length <= out.len().
                out[k] = v;
                k += bit as usize;
            }
        }
        k
    }
}

/// Dense ids for the distinct values of a field.
#[derive(Debug, Clone)]
struct Dict<K> {
    ids: HashMap<K, u32>,
    names: Vec<K>,
}

impl<K> Default for Dict<K> {
    fn default() -> Self {
        Dict {
            ids: HashMap::new(),
            names: Vec::new(),
        }
    }
}

impl<K: Hash + Eq + Clone> Dict<K> {
    fn id(&mut self, key: &K) -> u32 {
        if let Some(&id) = self.ids.get(key) {
            return id;
        }
        let id = self.names.len() as u32;
        self.ids.insert(key.clone(), id);
        self.names.push(key.clone());
        id
    }

    /// Per id, whether the key is among `wanted` (everything when `wanted` is empty).
    fn selected<'a>(&self, wanted: impl ExactSizeIterator<Item = &'a K>) -> Vec<bool>
    where
        K: 'a,
    {
        if wanted.len() == 0 {
            return vec![true; self.names.len()];
        }
        let mut sel = vec![false; self.names.len()];
        for key in wanted {
            if let Some(&id) = self.ids.get(key) {
                sel[id as usize] = true;
            }
        }
        sel
    }
}

/// The runs that share planner, map, robot and outcome.
#[derive(Debug, Clone)]
struct Bucket {
    planner: u32,
    map: u32,
    robot: u32,
    outcome: Outcome,
    runs: u64,
}

/// One planner's runs.
#[derive(Debug, Clone, Default)]
struct PlannerData {
    runs: u64,
    /// One column per metric, in [`Metric::ALL`] order.
    columns: [Column; 6],
}

/// Every collected run report, counted once, with the fleet statistics of any filter.
#[derive(Debug, Clone, Default)]
pub struct StatsIndex {
    reports: Vec<RunReport>,
    /// robot → run id → run index.
    by_key: HashMap<String, HashMap<String, u32>>,
    run_bucket: Vec<u32>,
    run_started: Vec<f64>,
    planners: Dict<String>,
    maps: Dict<Option<String>>,
    robots: Dict<String>,
    buckets: Vec<Bucket>,
    bucket_ids: HashMap<(u32, u32, u32, Outcome), u32>,
    planner_data: Vec<PlannerData>,
    duplicates: u64,
    conflicts: u64,
}

impl StatsIndex {
    /// An empty index.
    pub fn new() -> StatsIndex {
        StatsIndex::default()
    }

    /// Counts a report, once per `(robot, run_id)` (see [`Inserted`]).
    pub fn insert(&mut self, report: RunReport) -> Inserted {
        if let Some(&i) = self
            .by_key
            .get(&report.robot)
            .and_then(|runs| runs.get(&report.run_id))
        {
            return if self.reports[i as usize] == report {
                self.duplicates += 1;
                Inserted::Duplicate
            } else {
                self.conflicts += 1;
                Inserted::Conflict
            };
        }
        let Ok(idx) = u32::try_from(self.reports.len()) else {
            return Inserted::Full;
        };
        if idx == u32::MAX {
            return Inserted::Full;
        }
        let planner = self.planners.id(&report.planner);
        let map = self.maps.id(&report.map);
        let robot = self.robots.id(&report.robot);
        let next_bucket = self.buckets.len() as u32;
        let bucket = *self
            .bucket_ids
            .entry((planner, map, robot, report.outcome))
            .or_insert(next_bucket);
        if bucket == next_bucket {
            self.buckets.push(Bucket {
                planner,
                map,
                robot,
                outcome: report.outcome,
                runs: 0,
            });
        }
        self.buckets[bucket as usize].runs += 1;
        if self.planner_data.len() <= planner as usize {
            self.planner_data
                .resize_with(planner as usize + 1, PlannerData::default);
        }
        let data = &mut self.planner_data[planner as usize];
        data.runs += 1;
        for (k, metric) in Metric::ALL.into_iter().enumerate() {
            // Non-finite values are no statistic (MetricSummary leaves them out too).
            if let Some(v) = report.metrics.get(metric).filter(|v| v.is_finite()) {
                data.columns[k].insert(v, idx);
            }
        }
        self.run_bucket.push(bucket);
        self.run_started.push(report.started_at);
        self.by_key
            .entry(report.robot.clone())
            .or_default()
            .insert(report.run_id.clone(), idx);
        self.reports.push(report);
        Inserted::New
    }

    /// Inserts every report of `reports` (another aggregator's run set, an archive read back),
    /// each run counting once.
    pub fn merge_from(&mut self, reports: impl IntoIterator<Item = RunReport>) -> MergeCounts {
        let mut counts = MergeCounts::default();
        for report in reports {
            match self.insert(report) {
                Inserted::New => counts.new += 1,
                Inserted::Duplicate => counts.duplicates += 1,
                Inserted::Conflict => counts.conflicts += 1,
                Inserted::Full => counts.refused += 1,
            }
        }
        counts
    }

    /// The report of a run, if collected.
    pub fn get(&self, robot: &str, run_id: &str) -> Option<&RunReport> {
        let i = *self.by_key.get(robot)?.get(run_id)?;
        self.reports.get(i as usize)
    }

    /// Number of distinct runs collected.
    pub fn len(&self) -> usize {
        self.reports.len()
    }

    /// Whether no run was collected.
    pub fn is_empty(&self) -> bool {
        self.reports.is_empty()
    }

    /// Every collected report, in arrival order.
    pub fn reports(&self) -> impl ExactSizeIterator<Item = &RunReport> + '_ {
        self.reports.iter()
    }

    /// The collected reports of one robot, in arrival order.
    pub fn reports_of<'a>(&'a self, robot: &str) -> impl Iterator<Item = &'a RunReport> + 'a {
        let mut idx: Vec<u32> = self
            .by_key
            .get(robot)
            .map(|runs| runs.values().copied().collect())
            .unwrap_or_default();
        idx.sort_unstable();
        idx.into_iter().filter_map(|i| self.reports.get(i as usize))
    }

    /// Reports received again with the same content, since the index was made.
    pub fn duplicates(&self) -> u64 {
        self.duplicates
    }

    /// Reports received again with different content (the first was kept).
    pub fn conflicts(&self) -> u64 {
        self.conflicts
    }

    /// The fleet statistics of the runs that `filter` selects; equal to
    /// [`FleetStats::from_reports`] over the collected reports.
    pub fn query(&self, filter: &StatsFilter) -> FleetStats {
        let planner_sel = self.planners.selected(filter.planner.iter());
        let robot_sel = self.robots.selected(filter.robot.iter());
        let map_sel = if filter.map.is_empty() {
            vec![true; self.maps.names.len()]
        } else {
            let wanted: Vec<Option<String>> = filter.map.iter().cloned().map(Some).collect();
            self.maps.selected(wanted.iter())
        };
        let outcome_sel: [bool; 4] =
            Outcome::ALL.map(|o| filter.outcome.is_empty() || filter.outcome.contains(&o));
        let bucket_ok: Vec<bool> = self
            .buckets
            .iter()
            .map(|b| {
                planner_sel[b.planner as usize]
                    && map_sel[b.map as usize]
                    && robot_sel[b.robot as usize]
                    && outcome_sel[outcome_index(b.outcome)]
            })
            .collect();

        // Runs selected per bucket; with `since`, the mask of selected runs too.
        let mut mask: Option<Vec<u64>> = None;
        let hits: Vec<u64> = match filter.since {
            None => self
                .buckets
                .iter()
                .zip(&bucket_ok)
                .map(|(b, &ok)| if ok { b.runs } else { 0 })
                .collect(),
            Some(since) => {
                let (m, hits) = self.select_runs(&bucket_ok, since);
                mask = Some(m);
                hits
            }
        };

        let mut acc: Vec<(u64, OutcomeCounts, Vec<u32>)> =
            vec![(0, OutcomeCounts::default(), Vec::new()); self.planners.names.len()];
        for (b, &n) in self.buckets.iter().zip(&hits) {
            if n > 0 {
                let a = &mut acc[b.planner as usize];
                a.0 += n;
                a.1.add(b.outcome, n);
                a.2.push(b.robot);
            }
        }

        let mut order: Vec<u32> = (0..self.planners.names.len() as u32)
            .filter(|&p| acc[p as usize].0 > 0)
            .collect();
        order.sort_by(|&a, &b| {
            self.planners.names[a as usize].cmp(&self.planners.names[b as usize])
        });

        let longest = order
            .iter()
            .flat_map(|&p| self.planner_data[p as usize].columns.iter().map(|c| c.len))
            .max()
            .unwrap_or(0);
        let mut scratch: Vec<f64> = Vec::with_capacity(longest);
        let mut planners = Vec::with_capacity(order.len());
        let mut total = 0;
        for p in order {
            let (runs, outcomes, mut robots) = std::mem::take(&mut acc[p as usize]);
            robots.sort_unstable();
            robots.dedup();
            let data = &self.planner_data[p as usize];
            let whole = runs == data.runs;
            if !whole && mask.is_none() {
                mask = Some(self.select_runs(&bucket_ok, f64::NEG_INFINITY).0);
            }
            let metrics = MetricSummaries::from_fn(|metric| {
                let column = &data.columns[metric_index(metric)];
                match (&mask, whole) {
                    (Some(mask), false) => {
                        scratch.resize(column.len, 0.0);
                        let k = column.select_into(mask, &mut scratch);
                        summarize_sorted(&scratch[..k])
                    }
                    _ => {
                        scratch.clear();
                        column.extend_all(&mut scratch);
                        summarize_sorted(&scratch)
                    }
                }
            });
            let (success_rate, success_rate_ci95) = PlannerStats::success_rate_of(&outcomes);
            total += runs;
            planners.push(PlannerStats {
                planner: self.planners.names[p as usize].clone(),
                runs,
                robots: robots.len() as u64,
                outcomes,
                success_rate,
                success_rate_ci95,
                metrics,
            });
        }
        FleetStats {
            filters: filter.clone(),
            runs: total,
            planners,
        }
    }

    /// The mask of runs in a selected bucket that started at or after `since`, and the count
    /// of such runs per bucket.
    fn select_runs(&self, bucket_ok: &[bool], since: f64) -> (Vec<u64>, Vec<u64>) {
        let n = self.run_bucket.len();
        let mut mask = vec![0u64; n.div_ceil(64)];
        let mut hits = vec![0u64; self.buckets.len()];
        for (i, (&b, &t)) in self.run_bucket.iter().zip(&self.run_started).enumerate() {
            // Branch-free, as in `Column::extend_selected`.
            let bit = u64::from(bucket_ok[b as usize]) & u64::from(t >= since);
            mask[i >> 6] |= bit << (i & 63);
            hits[b as usize] += bit;
        }
        (mask, hits)
    }
}

/// The summary of finite values sorted in increasing order, with the conventions of
/// [`MetricSummary`] (`n`, `min`, `max`, `median` and `p95` are the same numbers as
/// [`MetricSummary::from_sorted`] gives, using the same [`quantile_sorted`]; `ci95` uses the
/// same [`student_t_975`]).
///
/// The mean and the variance come from the corrected two-pass algorithm (sum, then the sum of
/// the deviations and of their squares, four lanes at a time) rather than Welford's update:
/// as accurate, and about ten times faster since no division sits in the loop. They agree with
/// `from_sorted` to floating-point rounding (relative 1e-12 in practice).
pub fn summarize_sorted(sorted: &[f64]) -> MetricSummary {
    let n = sorted.len();
    let (Some(&min), Some(&max)) = (sorted.first(), sorted.last()) else {
        return MetricSummary::from_sorted(&[]);
    };
    let nf = n as f64;
    let mean0 = sum4(sorted, |x| x) / nf;
    let (dev, sq) = sum4_pair(sorted, |x| {
        let d = x - mean0;
        (d, d * d)
    });
    let mean = (mean0 + dev / nf).clamp(min, max);
    let std = (n >= 2).then(|| ((sq - dev * dev / nf).max(0.0) / (nf - 1.0)).sqrt());
    let ci95 = std.map(|s| {
        let half = student_t_975(n as u64 - 1) * s / nf.sqrt();
        [mean - half, mean + half]
    });
    MetricSummary {
        n: n as u64,
        mean: Some(mean),
        std,
        min: Some(min),
        median: Some(quantile_sorted(sorted, 0.5)),
        p95: Some(quantile_sorted(sorted, 0.95)),
        max: Some(max),
        ci95,
    }
}

/// Sum of `f(x)` over `xs`, in four independent lanes (which the compiler vectorises).
fn sum4(xs: &[f64], f: impl Fn(f64) -> f64) -> f64 {
    let mut lanes = [0.0f64; 4];
    let mut chunks = xs.chunks_exact(4);
    for c in &mut chunks {
        for k in 0..4 {
            lanes[k] += f(c[k]);
        }
    }
    let rest: f64 = chunks.remainder().iter().map(|&x| f(x)).sum();
    (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]) + rest
}

/// The two sums of `f(x)` over `xs`, in four lanes each.
fn sum4_pair(xs: &[f64], f: impl Fn(f64) -> (f64, f64)) -> (f64, f64) {
    let mut a = [0.0f64; 4];
    let mut b = [0.0f64; 4];
    let mut chunks = xs.chunks_exact(4);
    for c in &mut chunks {
        for k in 0..4 {
            let (x, y) = f(c[k]);
            a[k] += x;
            b[k] += y;
        }
    }
    let (mut ra, mut rb) = (0.0, 0.0);
    for &x in chunks.remainder() {
        let (p, q) = f(x);
        ra += p;
        rb += q;
    }
    (
        (a[0] + a[1]) + (a[2] + a[3]) + ra,
        (b[0] + b[1]) + (b[2] + b[3]) + rb,
    )
}

fn outcome_index(outcome: Outcome) -> usize {
    match outcome {
        Outcome::Reached => 0,
        Outcome::Collided => 1,
        Outcome::Timeout => 2,
        Outcome::Aborted => 3,
    }
}

fn metric_index(metric: Metric) -> usize {
    match metric {
        Metric::MinObstacleDistance => 0,
        Metric::TimeInDanger => 1,
        Metric::TravelTime => 2,
        Metric::MeanPlanningTime => 3,
        Metric::PathSmoothness => 4,
        Metric::VelocitySmoothness => 5,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_stay_sorted_across_block_splits() {
        let mut c = Column::default();
        // A permutation of 0..10_000 in a scrambled order.
        for i in 0..10_000u32 {
            let v = ((i as u64 * 7919) % 10_000) as f64;
            c.insert(v, i);
        }
        let mut all = Vec::new();
        c.extend_all(&mut all);
        assert_eq!(all.len(), 10_000);
        assert!(all.windows(2).all(|w| w[0] <= w[1]));
        assert!(c.blocks.len() > 4);
        assert!(c.blocks.iter().all(|b| b.values.len() <= BLOCK_MAX));
        let mut mask = vec![0u64; 10_000usize.div_ceil(64)];
        mask[0] = 0b1011;
        mask[156] = 1 << 15; // run 9999
        let mut some = vec![0.0; c.len];
        let k = c.select_into(&mask, &mut some);
        // Runs 0, 1, 3 and 9999 hold 0, 7919, 3757 and 2081.
        assert_eq!(some[..k], [0.0, 2081.0, 3757.0, 7919.0]);
    }
}
