//! The statistics index: every run report the aggregator has collected, counted once, and
//! the fleet statistics of any [`StatsFilter`] computed from in-memory columns, kept up to
//! date as runs arrive, without rescanning an archive. Sans-IO: plain values in and out.
//!
//! # Counting each run once
//!
//! A run is identified by `(robot, run_id)`. A report delivered again with the same content
//! (equal, or equal as JSON) is a [`Inserted::Duplicate`]; one with different content is a
//! [`Inserted::Conflict`]: the first is kept and the conflict counted. Several aggregators merge by their run sets, never
//! by their summaries: feed the other aggregators' reports to [`StatsIndex::merge_from`] (or
//! compute [`FleetStats::from_reports`] over the union), and each run still counts once.
//!
//! # Data structure
//!
//! - Runs get dense indices in arrival order. Each run belongs to a *bucket*, a dense id of
//!   its `(planner, map, robot, outcome)`; the index keeps, per run, its bucket and its
//!   `started_at`, and per bucket its number of runs.
//! - Per planner and metric, two *columns* of the metric's defined values over the planner's
//!   runs: one sorted by value (each entry with its run index), one sorted by bucket, then
//!   value (each entry with its run's `started_at`). A column is a list of sorted blocks of at
//!   most 1 024 entries, so an insert costs two binary searches and a short memmove, and
//!   reading a column or a bucket's range of it goes through memory in order.
//!
//! # Queries
//!
//! The categorical part of the filter (planner, map, robot, outcome) selects buckets. Without
//! `since`, run counts, outcomes and robots come from the buckets alone; with `since`, one
//! pass over the runs marks the selected ones in a bitmask (N bits: 12.5 KB for 100k runs)
//! and counts them per bucket. Then, for each planner with selected runs, the selected values
//! of each metric are gathered in increasing order, in the cheapest of three ways:
//!
//! - every run of the planner is selected: the value-sorted column as it is, no copy;
//! - a small share is selected: the selected buckets' ranges of the bucket-sorted column
//!   (keeping the runs started since `since`), each range already sorted, merged pairwise;
//! - otherwise: the value-sorted column read through the bitmask of selected runs.
//!
//! Either way the selected values come out sorted, and [`summarize_chunks`] summarises them:
//! `n`, `min`, `median`, `p95` and `max` are exactly those of `MetricSummary::from_values`
//! over the filtered reports (the same order statistics, interpolated by the same
//! `quantile_sorted`); mean, std and `ci95` agree with it to floating-point rounding (see
//! [`summarize_chunks`] for why they are not computed with Welford's update).
//!
//! # Complexity (N runs, B buckets; n_p runs of planner p, k_p of them selected in m_p buckets)
//!
//! - [`StatsIndex::insert`]: O(1) expected for the key, O(log N + 1 024) per defined metric.
//! - [`StatsIndex::query`]: O(B) to select buckets, O(N) for the mask if `since` is given or
//!   a planner is read through it; then per selected planner and metric O(1) blocks + O(n_p)
//!   to summarise when it is selected whole, else min(O(n_p) through the mask,
//!   O(m_p log n_p + k_p log m_p) by merging). At 100k runs that is about a millisecond on one
//!   core (see `benches/stats.rs`).
//! - Memory: 32 bytes per defined metric value, plus the reports themselves.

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

/// The defined values of one metric over one planner's runs, sorted by value, each with its
/// run index.
#[derive(Debug, Default, Clone)]
struct ValueColumn {
    blocks: Vec<ValueBlock>,
    len: usize,
}

/// One sorted block of a [`ValueColumn`]: values and their runs, side by side.
#[derive(Debug, Default, Clone)]
struct ValueBlock {
    values: Vec<f64>,
    runs: Vec<u32>,
}

impl ValueColumn {
    fn insert(&mut self, value: f64, run: u32) {
        self.len += 1;
        // The first block whose last value is above `value`, or the last block.
        let b = self
            .blocks
            .partition_point(|b| {
                b.values
                    .last()
                    .is_some_and(|&l| l.total_cmp(&value).is_le())
            })
            .min(self.blocks.len().saturating_sub(1));
        if self.blocks.is_empty() {
            self.blocks.push(ValueBlock::default());
        }
        let block = &mut self.blocks[b];
        let at = block
            .values
            .partition_point(|x| x.total_cmp(&value).is_le());
        block.values.insert(at, value);
        block.runs.insert(at, run);
        if block.values.len() > BLOCK_MAX {
            let half = block.values.len() / 2;
            let upper = ValueBlock {
                values: block.values.split_off(half),
                runs: block.runs.split_off(half),
            };
            self.blocks.insert(b + 1, upper);
        }
    }

    /// The values, in order, as consecutive slices.
    fn chunks(&self) -> Vec<&[f64]> {
        self.blocks.iter().map(|b| b.values.as_slice()).collect()
    }

    /// Writes, in order, the values of the runs whose bit is set in `mask` (which covers
    /// every run) to the start of `out`, and returns how many; `out` is grown to the
    /// column's length if shorter. Branch-free: about half the runs may be selected, which a
    /// branch would mispredict.
    fn select_into(&self, mask: &[u64], out: &mut Vec<f64>) -> usize {
        if out.len() < self.len {
            out.resize(self.len, 0.0);
        }
        let mut k = 0;
        for block in &self.blocks {
            for (&v, &r) in block.values.iter().zip(&block.runs) {
                // k <= entries seen so far < self.len <= out.len().
                out[k] = v;
                k += usize::from(bit(mask, r as usize));
            }
        }
        k
    }
}

/// Whether bit `i` of `mask` is set.
#[inline]
fn bit(mask: &[u64], i: usize) -> bool {
    (mask[i >> 6] >> (i & 63)) & 1 == 1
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

/// The runs that share planner, map, robot and outcome, in arrival order.
#[derive(Debug, Clone)]
struct Bucket {
    planner: u32,
    map: u32,
    robot: u32,
    outcome: Outcome,
    /// Each run's `started_at`.
    started: Vec<f64>,
    /// Each run's six metrics, in [`Metric::ALL`] order; NaN where undefined.
    values: Vec<[f64; 6]>,
}

/// One planner's runs: per metric, in [`Metric::ALL`] order, its value-sorted column.
#[derive(Debug, Clone, Default)]
struct PlannerData {
    runs: u64,
    by_value: [ValueColumn; 6],
}

/// What a query selects of one planner.
#[derive(Debug, Default, Clone)]
struct PlannerSelection {
    runs: u64,
    outcomes: OutcomeCounts,
    robots: Vec<u32>,
    /// Selected buckets with at least one selected run, in increasing order.
    buckets: Vec<u32>,
    /// Runs in those buckets, selected or not.
    bucket_runs: u64,
}

/// How a query reads one planner's selected values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Plan {
    /// Every run of the planner is selected: the value-sorted columns as they are.
    Whole,
    /// The value-sorted columns, through the mask of selected runs.
    Scan,
    /// The selected runs' values gathered from their buckets, order statistics selected.
    Gather,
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
    /// Tests read partly selected planners this way, whatever the costs.
    #[cfg(test)]
    force_plan: Option<Plan>,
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
            return if same_content(&self.reports[i as usize], &report) {
                self.duplicates += 1;
                Inserted::Duplicate
            } else {
                self.conflicts += 1;
                Inserted::Conflict
            };
        }
        let idx = match u32::try_from(self.reports.len()) {
            Ok(idx) if idx < u32::MAX => idx,
            _ => return Inserted::Full,
        };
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
                started: Vec::new(),
                values: Vec::new(),
            });
        }
        if self.planner_data.len() <= planner as usize {
            self.planner_data
                .resize_with(planner as usize + 1, PlannerData::default);
        }
        let data = &mut self.planner_data[planner as usize];
        data.runs += 1;
        let mut values = [f64::NAN; 6];
        for (k, metric) in Metric::ALL.into_iter().enumerate() {
            // Non-finite values are no statistic (MetricSummary leaves them out too).
            if let Some(value) = report.metrics.get(metric).filter(|v| v.is_finite()) {
                data.by_value[k].insert(value, idx);
                values[k] = value;
            }
        }
        let b = &mut self.buckets[bucket as usize];
        b.started.push(report.started_at);
        b.values.push(values);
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
    /// [`FleetStats::from_reports`] over the collected reports (see the module doc).
    pub fn query(&self, filter: &StatsFilter) -> FleetStats {
        let bucket_ok = self.select_buckets(filter);
        let since = filter.since;
        let from = since.unwrap_or(f64::NEG_INFINITY);
        // With `since`, the selected runs of each bucket are counted either in the buckets
        // (when few are selected) or, in order, by the pass over all runs that also makes the
        // mask (when visiting the buckets would cost more: ~250 ns a bucket, ~2 ns a run).
        let mut mask: Option<Vec<u64>> = None;
        let selected = bucket_ok.iter().filter(|&&ok| ok).count() as u64;
        let run_pass_hits = match since {
            Some(_) if 125 * selected > self.run_bucket.len() as u64 => {
                let (m, hits) = self.select_runs(&bucket_ok, from);
                mask = Some(m);
                Some(hits)
            }
            _ => None,
        };
        let mut sel = vec![PlannerSelection::default(); self.planners.names.len()];
        for (i, b) in self.buckets.iter().enumerate() {
            if !bucket_ok[i] {
                continue;
            }
            let n = match (&run_pass_hits, since) {
                (Some(hits), _) => hits[i],
                (None, None) => b.started.len() as u64,
                (None, Some(_)) => b.started.iter().map(|&t| u64::from(t >= from)).sum(),
            };
            if n > 0 {
                let s = &mut sel[b.planner as usize];
                s.runs += n;
                s.outcomes.add(b.outcome, n);
                s.robots.push(b.robot);
                s.buckets.push(i as u32);
                s.bucket_runs += b.started.len() as u64;
            }
        }
        let mut order: Vec<u32> = (0..self.planners.names.len() as u32)
            .filter(|&p| sel[p as usize].runs > 0)
            .collect();
        order.sort_by(|&a, &b| {
            self.planners.names[a as usize].cmp(&self.planners.names[b as usize])
        });

        let mut scratch: Vec<f64> = Vec::new();
        let mut gathered: [Vec<f64>; 6] = Default::default();
        let mut planners = Vec::with_capacity(order.len());
        let mut total = 0;
        for p in order {
            let mut s = std::mem::take(&mut sel[p as usize]);
            s.robots.sort_unstable();
            s.robots.dedup();
            let data = &self.planner_data[p as usize];
            let plan = self.plan(data, &s, mask.is_some());
            let metrics = match plan {
                Plan::Whole => MetricSummaries::from_fn(|m| {
                    summarize_chunks(&data.by_value[metric_index(m)].chunks())
                }),
                Plan::Scan => {
                    let mask = mask.get_or_insert_with(|| self.select_runs(&bucket_ok, from).0);
                    MetricSummaries::from_fn(|m| {
                        // `scratch` is reused without clearing: only its first k count.
                        let k = data.by_value[metric_index(m)].select_into(mask, &mut scratch);
                        summarize_chunks(&[&scratch[..k]])
                    })
                }
                Plan::Gather => {
                    // Branch-free: which runs started since `since` and which metrics are
                    // defined follow no pattern a branch predictor could learn.
                    let room = s.bucket_runs as usize;
                    let mut len = [0usize; 6];
                    for out in gathered.iter_mut() {
                        out.clear();
                        out.resize(room, 0.0);
                    }
                    for &b in &s.buckets {
                        let b = &self.buckets[b as usize];
                        for (&t, vs) in b.started.iter().zip(&b.values) {
                            let keep = t >= from;
                            for k in 0..6 {
                                let v = vs[k];
                                // len[k] <= runs read so far < room.
                                gathered[k][len[k]] = v;
                                len[k] += usize::from(keep & v.is_finite());
                            }
                        }
                    }
                    for (out, &n) in gathered.iter_mut().zip(&len) {
                        out.truncate(n);
                    }
                    MetricSummaries::from_fn(|m| summarize_unsorted(&mut gathered[metric_index(m)]))
                }
            };
            let (success_rate, success_rate_ci95) = PlannerStats::success_rate_of(&s.outcomes);
            total += s.runs;
            planners.push(PlannerStats {
                planner: self.planners.names[p as usize].clone(),
                runs: s.runs,
                robots: s.robots.len() as u64,
                outcomes: s.outcomes,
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

    /// Per bucket, whether the categorical part of `filter` selects it.
    fn select_buckets(&self, filter: &StatsFilter) -> Vec<bool> {
        let planner_sel = self.planners.selected(filter.planner.iter());
        let robot_sel = self.robots.selected(filter.robot.iter());
        let wanted_maps: Vec<Option<String>> = filter.map.iter().cloned().map(Some).collect();
        let map_sel = self.maps.selected(wanted_maps.iter());
        let outcome_sel: [bool; 4] =
            Outcome::ALL.map(|o| filter.outcome.is_empty() || filter.outcome.contains(&o));
        self.buckets
            .iter()
            .map(|b| {
                planner_sel[b.planner as usize]
                    && map_sel[b.map as usize]
                    && robot_sel[b.robot as usize]
                    && outcome_sel[outcome_index(b.outcome)]
            })
            .collect()
    }

    /// Chooses how to read a planner's selected values: whole columns when every run is
    /// selected; otherwise the cheaper, by estimated nanoseconds (measured on a 2-core VM
    /// whose memory latency makes each bucket visited cost about as much as 50 runs read in
    /// order), of
    /// - reading its six value-sorted columns through the mask: ~24 ns per run of the
    ///   planner, plus ~2 per run of the fleet to build the mask if not built yet;
    /// - gathering the selected buckets: ~250 ns per bucket, ~5 per run read, and ~48 per
    ///   selected run for the six quickselects and sums.
    fn plan(&self, data: &PlannerData, s: &PlannerSelection, have_mask: bool) -> Plan {
        if s.runs == data.runs {
            return Plan::Whole;
        }
        #[cfg(test)]
        if let Some(plan) = self.force_plan {
            return plan;
        }
        let mask_cost = if have_mask {
            0
        } else {
            2 * self.run_bucket.len() as u64
        };
        let scan = 24 * data.runs + mask_cost;
        let gather = 250 * s.buckets.len() as u64 + 5 * s.bucket_runs + 48 * s.runs;
        if gather <= scan {
            Plan::Gather
        } else {
            Plan::Scan
        }
    }

    /// The mask of runs in a selected bucket that started at or after `since`, and the count
    /// of such runs per bucket: one pass over the runs, in order.
    fn select_runs(&self, bucket_ok: &[bool], since: f64) -> (Vec<u64>, Vec<u64>) {
        let n = self.run_bucket.len();
        let mut mask = vec![0u64; n.div_ceil(64)];
        let mut hits = vec![0u64; self.buckets.len()];
        for (i, (&b, &t)) in self.run_bucket.iter().zip(&self.run_started).enumerate() {
            // Branch-free, as in `ValueColumn::select_into`.
            let bit = u64::from(bucket_ok[b as usize]) & u64::from(t >= since);
            mask[i >> 6] |= bit << (i & 63);
            hits[b as usize] += bit;
        }
        (mask, hits)
    }
}

/// The summary of finite values sorted in increasing order and given as consecutive slices
/// (the blocks of a column, or one slice), with the conventions of [`MetricSummary`]: `n`,
/// `min`, `max`, `median` and `p95` are the very numbers [`MetricSummary::from_sorted`] gives
/// for the concatenation (each quantile is [`quantile_sorted`] of the two order statistics
/// around it, which is the same arithmetic); `ci95` uses the same [`student_t_975`].
///
/// The mean and the variance come from the corrected two-pass algorithm (the sum, then the
/// sums of the deviations from that mean and of their squares, four lanes at a time) rather
/// than from Welford's update: as accurate, and about ten times faster since no division
/// sits in the loop, which is what keeps a query at 100k runs within milliseconds. They agree
/// with `from_sorted` to floating-point rounding (relative 1e-12 in practice).
pub fn summarize_chunks(chunks: &[&[f64]]) -> MetricSummary {
    let n: usize = chunks.iter().map(|c| c.len()).sum();
    let first = chunks.iter().find_map(|c| c.first());
    let last = chunks.iter().rev().find_map(|c| c.last());
    let (Some(&min), Some(&max)) = (first, last) else {
        return MetricSummary::from_sorted(&[]);
    };
    debug_assert!(chunks
        .iter()
        .flat_map(|c| c.iter())
        .zip(chunks.iter().flat_map(|c| c.iter()).skip(1))
        .all(|(a, b)| a <= b));
    let median = quantile_of_chunks(chunks, n, 0.5);
    let p95 = quantile_of_chunks(chunks, n, 0.95);
    summary(chunks, n, [min, median, p95, max])
}

/// The summary of finite values in any order, with the conventions of [`MetricSummary`]:
/// the same numbers as [`summarize_chunks`] of the sorted values, without sorting them. The
/// order statistics come from two quickselects (`select_nth_unstable_by`, O(n) each: the
/// p95's lower order statistic, then the median's among the values below it) and linear
/// passes over the parts those leave; they are exactly those of the sorted values. `values`
/// is left reordered.
pub fn summarize_unsorted(values: &mut [f64]) -> MetricSummary {
    let n = values.len();
    if n == 0 {
        return MetricSummary::from_sorted(&[]);
    }
    let (mlo, mhi, mfrac) = type7_positions(n, 0.5);
    let (plo, phi, pfrac) = type7_positions(n, 0.95);
    // mlo <= plo, mhi <= phi; hi = lo, or lo + 1.
    let (below_p, p_lo, above_p) = values.select_nth_unstable_by(plo, f64::total_cmp);
    let p_lo = *p_lo;
    let p_hi = if phi == plo {
        p_lo
    } else {
        min_of(above_p).unwrap_or(p_lo)
    };
    let max = max_of(above_p).unwrap_or(p_lo);
    let (m_lo, m_hi, min) = if mlo == plo {
        (p_lo, p_hi, min_of(below_p).unwrap_or(p_lo))
    } else {
        let (below_m, m_lo, between) = below_p.select_nth_unstable_by(mlo, f64::total_cmp);
        let m_lo = *m_lo;
        let m_hi = if mhi == mlo {
            m_lo
        } else {
            // Position mlo + 1: the smallest of those between, or p_lo if none is.
            min_of(between).unwrap_or(p_lo)
        };
        (m_lo, m_hi, min_of(below_m).unwrap_or(m_lo))
    };
    let median = quantile_sorted(&[m_lo, m_hi], mfrac);
    let p95 = quantile_sorted(&[p_lo, p_hi], pfrac);
    summary(&[values], n, [min, median, p95, max])
}

/// The smallest value in `total_cmp` order, if any.
fn min_of(xs: &[f64]) -> Option<f64> {
    xs.iter()
        .copied()
        .reduce(|a, b| if b.total_cmp(&a).is_lt() { b } else { a })
}

/// The largest value in `total_cmp` order, if any.
fn max_of(xs: &[f64]) -> Option<f64> {
    xs.iter()
        .copied()
        .reduce(|a, b| if b.total_cmp(&a).is_gt() { b } else { a })
}

/// The positions `(lo, hi)` of the two order statistics that the type-7 `p`-quantile of `n`
/// sorted values interpolates between, and the fraction between them (as in
/// `quantile_sorted`).
fn type7_positions(n: usize, p: f64) -> (usize, usize, f64) {
    let h = (n - 1) as f64 * p.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    (lo, (lo + 1).min(n - 1), h - lo as f64)
}

/// The summary of `n > 0` finite values given as slices, from their order statistics
/// `[min, median, p95, max]`: mean and std by the corrected two-pass algorithm, `ci95` by
/// Student's t.
fn summary(chunks: &[&[f64]], n: usize, [min, median, p95, max]: [f64; 4]) -> MetricSummary {
    let nf = n as f64;
    let mean0 = chunks.iter().map(|c| sum4(c, |x| x)).sum::<f64>() / nf;
    let (mut dev, mut sq) = (0.0, 0.0);
    for c in chunks {
        let (d, q) = sum4_pair(c, |x| {
            let d = x - mean0;
            (d, d * d)
        });
        dev += d;
        sq += q;
    }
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
        median: Some(median),
        p95: Some(p95),
        max: Some(max),
        ci95,
    }
}

/// The `p`-quantile (type 7) of `n > 0` sorted values given as consecutive slices.
fn quantile_of_chunks(chunks: &[&[f64]], n: usize, p: f64) -> f64 {
    if let [one] = chunks {
        return quantile_sorted(one, p);
    }
    // The two order statistics that quantile_sorted would interpolate between, interpolated
    // by quantile_sorted itself: (n - 1) p = lo + frac gives [x_lo, x_hi] at frac, the same
    // arithmetic.
    let (lo, hi, frac) = type7_positions(n, p);
    let (Some(a), Some(b)) = (nth_of_chunks(chunks, lo), nth_of_chunks(chunks, hi)) else {
        return f64::NAN; // unreachable: lo <= hi < n
    };
    quantile_sorted(&[a, b], frac)
}

/// The `i`-th value of slices taken end to end.
fn nth_of_chunks(chunks: &[&[f64]], mut i: usize) -> Option<f64> {
    for c in chunks {
        if i < c.len() {
            return Some(c[i]);
        }
        i -= c.len();
    }
    None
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

/// Whether two reports say the same: equal, or equal as JSON (the form they travel in, where
/// a NaN, which is never equal to itself, is `null`).
fn same_content(a: &RunReport, b: &RunReport) -> bool {
    a == b
        || matches!(
            (serde_json::to_value(a), serde_json::to_value(b)),
            (Ok(x), Ok(y)) if x == y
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
        let mut c = ValueColumn::default();
        // A permutation of 0..10_000 in a scrambled order.
        for i in 0..10_000u32 {
            let v = ((i as u64 * 7919) % 10_000) as f64;
            c.insert(v, i);
        }
        let all: Vec<f64> = c.chunks().concat();
        assert_eq!(all.len(), 10_000);
        assert!(all.windows(2).all(|w| w[0] <= w[1]));
        assert!(c.blocks.len() > 4);
        assert!(c.blocks.iter().all(|b| b.values.len() <= BLOCK_MAX));
        let mut mask = vec![0u64; 10_000usize.div_ceil(64)];
        mask[0] = 0b1011;
        mask[156] = 1 << 15; // run 9999
        let mut some = vec![-1.0];
        let k = c.select_into(&mask, &mut some);
        // Runs 0, 1, 3 and 9999 hold 0, 7919, 3757 and 2081.
        assert_eq!(some[..k], [0.0, 2081.0, 3757.0, 7919.0]);
    }

    #[test]
    fn summaries_of_chunks_match_from_sorted() {
        let values: Vec<f64> = (0..1001).map(|i| ((i * 37) % 1001) as f64 * 0.37).collect();
        let mut sorted = values.clone();
        sorted.sort_by(f64::total_cmp);
        let want = MetricSummary::from_sorted(&sorted);
        for split in [1, 2, 7, 500, 1000] {
            let chunks: Vec<&[f64]> = sorted.chunks(split).collect();
            let got = summarize_chunks(&chunks);
            assert_eq!(
                (got.n, got.min, got.median, got.p95, got.max),
                (want.n, want.min, want.median, want.p95, want.max),
                "split {split}"
            );
            let (gm, wm) = (got.mean.unwrap(), want.mean.unwrap());
            assert!((gm - wm).abs() <= 1e-12 * wm.abs(), "{gm} {wm}");
            let (gs, ws) = (got.std.unwrap(), want.std.unwrap());
            assert!((gs - ws).abs() <= 1e-12 * ws, "{gs} {ws}");
        }
        for len in [1usize, 2, 3, 4, 20, 21, 1001] {
            let mut unsorted: Vec<f64> = values[..len].to_vec();
            let mut sorted = unsorted.clone();
            sorted.sort_by(f64::total_cmp);
            let want = MetricSummary::from_sorted(&sorted);
            let got = summarize_unsorted(&mut unsorted);
            assert_eq!(
                (got.n, got.min, got.median, got.p95, got.max),
                (want.n, want.min, want.median, want.p95, want.max),
                "len {len}"
            );
            let (gm, wm) = (got.mean.unwrap(), want.mean.unwrap());
            assert!((gm - wm).abs() <= 1e-12 * wm.abs().max(1.0), "{gm} {wm}");
        }
        assert_eq!(summarize_unsorted(&mut []), MetricSummary::from_sorted(&[]));
        assert_eq!(summarize_chunks(&[]), MetricSummary::from_sorted(&[]));
        assert_eq!(
            summarize_chunks(&[&[], &[2.5], &[]]),
            MetricSummary::from_sorted(&[2.5])
        );
    }

    /// Every way of reading a planner gives the statistics of the direct computation.
    #[test]
    fn every_plan_matches_the_direct_computation() {
        use fleet_proto::metrics::Metrics;
        use fleet_proto::report::{Pose2D, RejectionCounts};
        let mut seed = 12345u64;
        let mut next = move |n: u64| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) % n
        };
        let mut reports = Vec::new();
        for i in 0..600 {
            let v = |x: u64| (x != 0).then_some(x as f64 * 0.25);
            reports.push(RunReport {
                robot: format!("r{}", next(5)),
                planner: ["dwa", "teb", "apf"][next(3) as usize].into(),
                run_id: format!("run{i}"),
                map: [None, Some("a".to_owned()), Some("b".to_owned())][next(3) as usize].clone(),
                start: None,
                goal: Pose2D::default(),
                outcome: Outcome::ALL[next(4) as usize],
                reason: String::new(),
                started_at: next(50) as f64,
                ended_at: 0.0,
                records: 0,
                rejected_records: 0,
                rejections: RejectionCounts::default(),
                rejected_messages: Default::default(),
                samples_dropped: 0,
                d_safe: 0.5,
                metrics: Metrics {
                    min_obstacle_distance: v(next(40)),
                    time_in_danger: v(next(40)),
                    travel_time: v(next(400)),
                    mean_planning_time: v(next(4)),
                    path_smoothness: Some(next(1000) as f64 * 1e-3),
                    velocity_smoothness: Some(-(next(9) as f64)),
                },
                agent: String::new(),
            });
        }
        let filters = [
            "",
            "planner=dwa",
            "robot=r1,r3",
            "map=a&outcome=reached,timeout",
            "since=25",
            "since=49&robot=r0",
            "planner=teb,apf&map=b&since=10",
        ];
        for plan in [None, Some(Plan::Scan), Some(Plan::Gather)] {
            let mut index = StatsIndex {
                force_plan: plan,
                ..StatsIndex::default()
            };
            for r in &reports {
                assert_eq!(index.insert(r.clone()), Inserted::New);
            }
            for q in filters {
                let pairs = q.split('&').filter_map(|p| p.split_once('='));
                let f = StatsFilter::from_query(pairs).unwrap();
                let got = index.query(&f);
                let want = FleetStats::from_reports(&f, &reports);
                assert_eq!(got.runs, want.runs, "{plan:?} {q}");
                assert_eq!(got.planners.len(), want.planners.len(), "{plan:?} {q}");
                for (g, w) in got.planners.iter().zip(&want.planners) {
                    assert_eq!(
                        (&g.planner, g.runs, g.robots, g.outcomes, g.success_rate),
                        (&w.planner, w.runs, w.robots, w.outcomes, w.success_rate),
                        "{plan:?} {q}"
                    );
                    for m in Metric::ALL {
                        let (a, b) = (g.metrics.get(m), w.metrics.get(m));
                        assert_eq!(
                            (a.n, a.min, a.median, a.p95, a.max),
                            (b.n, b.min, b.median, b.p95, b.max),
                            "{plan:?} {q} {m}"
                        );
                        let close = |x: Option<f64>, y: Option<f64>| match (x, y) {
                            (Some(x), Some(y)) => (x - y).abs() <= 1e-9 * (1.0 + y.abs()),
                            (x, y) => x == y,
                        };
                        assert!(close(a.mean, b.mean), "{plan:?} {q} {m}");
                        assert!(close(a.std, b.std), "{plan:?} {q} {m}");
                    }
                }
            }
        }
    }
}
