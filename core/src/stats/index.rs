//! The statistics index: every run report the aggregator has collected, counted once, and
//! the fleet statistics of any [`StatsFilter`] computed from in-memory columns, kept up to
//! date as runs arrive, without rescanning an archive. Sans-IO: plain values in and out.
//!
//! # Counting each run once
//!
//! A run is identified by `(robot, run_id)`. A report delivered again with the same content
//! (equal, or equal as JSON) is a [`Inserted::Duplicate`]; one with different content is a
//! [`Inserted::Conflict`]: the first is kept and the conflict counted. Several aggregators merge
//! by their run sets, never by their summaries: feed the other aggregators' reports to
//! [`StatsIndex::merge_from`] (or compute [`FleetStatsOf::from_reports`] over the union), and
//! each run still counts once.
//!
//! # Data structure
//!
//! - Runs get dense indices in arrival order. Each run belongs to a *bucket*, a dense id of
//!   its `(planner, map, robot, outcome)`, and has a *tag*, a dense id of its `(task, label
//!   set)` (its task `unknown` when it has none, its labels as the whole set). Per run the
//!   index keeps its bucket, tag and `started_at`; per bucket the `started_at`, tag and six
//!   metric values of its runs, in arrival order (NaN where a metric is undefined), and their
//!   start times sorted (`TimeColumn`); per tag its runs, in increasing order (a *run
//!   list*). Tasks and labels are off the buckets: 8 000 buckets at 1M runs of 4 planners,
//!   10 maps, 50 robots and 4 outcomes, whatever the tasks and labels (160 000 when the
//!   buckets carried the 100 tasks and 2 label values too).
//! - A *class* is a bucket's runs of one tag (planner, map, robot, outcome, task, labels:
//!   `BucketKey`); every run again as a row (class, start time, the six metrics and the
//!   extra ones), and the reports, the classes' keys and the dictionaries of names, in
//!   append-only logs ([`AppendLog`]) whose snapshot costs O(N / 256 + 256): what grouped
//!   statistics by any field, comparisons and run listings read after the lock on the index
//!   is released ([`StatsIndex::snapshot`], [`IndexSnapshot`]). Each class's number of
//!   runs: what a task or label filter without `since` counts instead of the runs.
//! - Per planner and metric, a *column* of the metric's defined values over the planner's
//!   runs, sorted by value, each entry with its run index and start time. A column is a list
//!   of sorted blocks of at most 1 024 entries, so an insert costs a few binary searches and
//!   short memmoves, and reading a column goes through memory in order. Each block also keeps
//!   its entries in start-time order: their start times, and the sums of the values'
//!   deviations from a value of the block and of their squares over every suffix, so that the
//!   entries of a block started since a time are counted by one binary search and summed by
//!   one read. The search is among the few start times between two *cuts*: up to 128 start
//!   times per column that split its entries into intervals of about equal size, with, per
//!   block, the position of each in the block's start-time order (`cuts.rs`; columns of
//!   8 192 entries or more). The blocks' last values and sizes sit side by side in two
//!   arrays, so that finding a block reads no block. The same columns again per planner and
//!   *label set* (the runs' whole set of labels), without run indices, for label filters: at
//!   1M runs they cost inserts about 45% more time and the index 10% more memory.
//! - Per *cell*, a (planner, map), a column of the same kind for each of the thirteen metrics
//!   a grouped answer carries (the six and the extra ones), without run indices: what grouped
//!   statistics by planner and map read instead of the rows. These are shared with
//!   snapshots at two levels of `Arc`s (copy on write, `Arc::make_mut`): each cell, and the
//!   buckets' start-time columns in chunks of 64 buckets, behind one; each block behind one.
//!   A snapshot clones the list of cells and of chunks: O(cells + B / 64) reference counts.
//!   The first insert into a cell or chunk a snapshot still holds copies its lists of blocks
//!   (reference counts again, no entry), and the first insert into a block it holds copies
//!   that block (at most 1 024 entries): once per cell, chunk and block written, per
//!   snapshot.
//!
//! # Queries
//!
//! The planner, map, robot and outcome filters select buckets; the task and label filters
//! select tags. Without `since` or tags, run counts, outcomes and robots come from the
//! buckets alone. With `since` and no other filter than planners and outcomes, each
//! planner's runs of each outcome are counted in their sorted start times (two binary
//! searches), and a bucket holds selected runs (its robot counted) if its latest start is
//! selected. With `since` and a map or robot filter, the selected runs of each bucket are
//! counted either in the buckets' sorted start times (in parallel) or by one pass over the
//! runs that also marks them in a bitmask (N bits: 125 KB for 1M runs), whichever costs
//! less. With a task or label
//! filter, the runs are marked and counted per bucket either from the selected tags' run
//! lists (a task's 10 000 runs of 1M) or by that pass, checking each run's tag too (a label
//! value half the fleet holds), whichever costs less (`cost::count_in_lists`). Then, for each
//! planner with selected runs (the planners in parallel, and within one its six metrics), the
//! selected values of each metric are read in one of four ways (see `Plan`):
//!
//! - the bucket filters select every run of the planner and no tag filter is given (`since`
//!   may select fewer): the column's blocks, each counted and summed since `since` as above;
//!   the order statistics found by walking the blocks' counts to the block holding each, then
//!   inside it; mean and variance combined from the blocks' sums (Chan et al.'s pairwise
//!   combination; a block whose sums would cancel is summed again in two passes);
//! - the same, with label filters (and no task filter): the columns of the label sets the
//!   filters select, read as a grouped answer reads a group's cells (`summary_of_columns`:
//!   one column as above; several by binary searches on their values for the order
//!   statistics, or copied out with `since`). At 1M runs, a label value half the fleet
//!   holds read through the mask had a p99 of 16 to 20 ms;
//! - otherwise, the cheapest of: the value-sorted column read through the bitmask of selected
//!   runs (the values come out sorted); the selected buckets' rows gathered, each run's tag
//!   checked (the values come out unsorted; one histogram of their order keys finds the bins
//!   holding the order statistics, and a selection among those bins' keys gives them); or the
//!   rows of the selected runs read by one walk of the mask's set bits (few runs selected
//!   among many: a task), the values selected as when gathered.
//!
//! `n`, `min`, `median`, `p95` and `max` are exactly those of `MetricSummary::from_values` over
//! the filtered reports (the same order statistics, interpolated by the same
//! `quantile_sorted`); mean, std and `ci95` agree with it to floating-point rounding (the same
//! moments, summed in another order; [`Summarize::from_moments`] ends every form).
//!
//! Grouped statistics are the snapshot's ([`IndexSnapshot::grouped`]): grouped by planner
//! and/or map and filtered at most on planner, map and `since`, from the cells' columns
//! (`summary_of_columns`: a group of one cell by its blocks, a group of several cells by a
//! bisection of order keys across their columns); otherwise by a pass over the rows. The plan
//! is in `snapshot.rs`.
//!
//! # Complexity (N runs, B buckets, T tags; n_p runs of planner p in b_p blocks of a column,
//! k_p of them selected in m_p buckets holding r_p runs)
//!
//! - [`StatsIndex::insert`]: O(1) expected for the keys, O(log N + 1 024) per defined metric
//!   value, twice for the six (the planner's column and the cell's), once for the extra ones;
//!   in a column with cuts, O(128) more for the block's row, and an interval's split, once
//!   per about N / 128 inserts into it, O(N / 128 + 128 blocks).
//! - [`StatsIndex::query`]: O(B + T) to select buckets and tags, O(N) for the mask if it is
//!   made (or O(listed) from the run lists, O(B + log N) to count `since` per planner and
//!   outcome, O(B log) in the buckets); then per selected planner and metric
//!   O(b_p log(1 024 / cuts) + 1 024) from the blocks, O(n_p) read through the mask,
//!   O(m_p + r_p) when gathered, O(N / 64 + k_p) from the rows.
//! - [`StatsIndex::snapshot`]: O(N / 256 + 256) for the logs, O(cells + B / 64) reference
//!   counts for the shared columns, O(B) to copy the buckets' run counts.
//! - Memory, per run (beyond the report itself and its key): 16 bytes (bucket, tag, start
//!   time), 4 in its tag's run list, 60 in its bucket (start time, tag, six values), 8 in its
//!   bucket's sorted start times and 8 in its planner and outcome's, 120 for its row of every
//!   metric; 44 per defined value of the six metrics in its planner's column (value, run,
//!   start time, and in start-time order the start time and two sums) and 40 per defined
//!   value of any of the thirteen in its cell's (no run index); 256 bytes per block of a
//!   column with cuts (its row of positions: about 0.3 bytes an entry). With the bench's
//!   runs (eight of the thirteen metrics defined):
//!   about 800 bytes a run before the blocks' spare capacity, against about 470 before the
//!   cells' columns and tags; measured at 1M runs, about 570 more resident bytes a run than
//!   before (2 630 a run with the reports; see docs/benchmarks.md).

use std::collections::{BTreeMap, HashMap};
use std::hash::Hash;
use std::sync::Arc;

use fleet_proto::metrics::{AnyMetric, ExtraMetric, Metric};
use fleet_proto::report::{Outcome, RunReport};
use fleet_proto::stats::{
    FleetStats, MetricSummaries, OutcomeCounts, PlannerStats, RunsRead, StatsFilter,
};
use fleet_proto::summary::MetricSummary;

use super::cuts::TimeCuts;
use super::direct::FleetStatsOf;
use super::log::AppendLog;
pub use super::snapshot::IndexSnapshot;
use super::summary::{quantile_sorted, success_rate, type7_positions, Summarize};
use rayon::prelude::*;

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

/// The defined values of one metric over a set of runs (one planner's, one planner and map's),
/// sorted by value, each with its run index and start time. The blocks are shared behind
/// `Arc`s: a snapshot clones the list of them, O(blocks), and an insert into a block a
/// snapshot still holds copies that block first (`Arc::make_mut`, at most 1 024 entries).
#[derive(Debug, Default, Clone)]
pub(crate) struct ValueColumn {
    blocks: Vec<Arc<ValueBlock>>,
    /// Each block's last (largest) value and its number of entries, side by side in one
    /// array each: a block is found by a binary search here, not through every block's
    /// memory.
    lasts: Vec<f64>,
    sizes: Vec<u32>,
    len: usize,
    /// Where a `since` falls in each block, without searching the whole block.
    cuts: TimeCuts,
}

/// One sorted block of a [`ValueColumn`]: values, their runs and the runs' start times side by
/// side, in value order; and the same entries in start-time order, as their start times and the
/// sums over every suffix of them, so that the entries started since a time are counted by one
/// binary search and summed by one read.
#[derive(Debug, Default, Clone)]
pub(crate) struct ValueBlock {
    values: Vec<f64>,
    runs: Vec<u32>,
    started: Vec<f64>,
    /// The start times, sorted (`total_cmp`; a NaN as [`NAN_START`], first: never selected by
    /// a `since`).
    by_start: Vec<f64>,
    /// `tail[i]`: the sums of `d` and `d²`, `d = value - shift`, over the entries from
    /// position `i` of `by_start` on.
    tail: Vec<[f64; 2]>,
    /// A value of the block when it was made: the deviations from it are small, so the sums
    /// of their squares lose no precision to cancellation (see [`moments_of`]).
    shift: f64,
}

/// The start time a NaN is kept as in [`ValueBlock::by_start`]: a negative NaN, which
/// `total_cmp` orders before every number, and which no `since` selects.
const NAN_START: f64 = f64::from_bits(0xFFF8_0000_0000_0000);

impl ValueBlock {
    /// A block of entries in value order (`values`, `runs`, `started`), its start-time order
    /// and sums made, deviations taken from its middle value.
    fn new(values: Vec<f64>, runs: Vec<u32>, started: Vec<f64>) -> ValueBlock {
        let shift = values.get(values.len() / 2).copied().unwrap_or(0.0);
        let mut order: Vec<u32> = (0..values.len() as u32).collect();
        order.sort_by(|&a, &b| {
            start_key(started[a as usize]).total_cmp(&start_key(started[b as usize]))
        });
        let by_start = order
            .iter()
            .map(|&i| start_key(started[i as usize]))
            .collect();
        let mut tail = vec![[0.0; 2]; values.len()];
        let mut sums = [0.0; 2];
        for (k, &i) in order.iter().enumerate().rev() {
            let d = values[i as usize] - shift;
            sums = [sums[0] + d, sums[1] + d * d];
            tail[k] = sums;
        }
        ValueBlock {
            values,
            runs,
            started,
            by_start,
            tail,
            shift,
        }
    }

    fn len(&self) -> usize {
        self.values.len()
    }

    /// Inserts an entry at its place in both orders, updating the sums; its run index kept
    /// if given (a column read through a mask of runs keeps them, one read only by value and
    /// start time does not).
    fn insert(&mut self, value: f64, run: Option<u32>, started: f64) {
        if self.values.is_empty() {
            self.shift = value;
        }
        let at = self.values.partition_point(|x| x.total_cmp(&value).is_le());
        self.values.insert(at, value);
        if let Some(run) = run {
            self.runs.insert(at, run);
        }
        self.started.insert(at, started);
        let key = start_key(started);
        let s = self.by_start.partition_point(|x| x.total_cmp(&key).is_le());
        let d = value - self.shift;
        for t in &mut self.tail[..s] {
            t[0] += d;
            t[1] += d * d;
        }
        let after = self.tail.get(s).copied().unwrap_or([0.0; 2]);
        self.by_start.insert(s, key);
        self.tail.insert(s, [after[0] + d, after[1] + d * d]);
    }

    /// The `j`-th smallest value among the entries selected from start-time position `first`
    /// on (see [`firsts_since`]); `j` < their number.
    fn nth_since(&self, first: usize, since: Option<f64>, j: usize) -> Option<f64> {
        match since {
            Some(since) if first > 0 => {
                // Branch-free counting; the one branch, whether the count has passed `j`,
                // is taken once.
                let mut k = 0;
                for (&v, &t) in self.values.iter().zip(&self.started) {
                    k += usize::from(t >= since);
                    if k > j {
                        return Some(v);
                    }
                }
                None
            }
            _ => self.values.get(j).copied(),
        }
    }

    /// The `j`-th and `j + 1`-th smallest values among the selected entries (as
    /// [`ValueBlock::nth_since`]), in one scan; `j + 1` < their number.
    fn pair_since(&self, first: usize, since: Option<f64>, j: usize) -> Option<(f64, f64)> {
        match since {
            Some(since) if first > 0 => {
                let mut k = 0;
                let mut lo = None;
                for (&v, &t) in self.values.iter().zip(&self.started) {
                    k += usize::from(t >= since);
                    if k > j {
                        match lo {
                            None => lo = Some(v),
                            Some(lo) if k > j + 1 => return Some((lo, v)),
                            Some(_) => {}
                        }
                    }
                }
                None
            }
            _ => Some((*self.values.get(j)?, *self.values.get(j + 1)?)),
        }
    }

    /// The largest selected value (scanned from the top), if any.
    fn last_since(&self, first: usize, since: Option<f64>) -> Option<f64> {
        match since {
            Some(since) if first > 0 => self
                .values
                .iter()
                .zip(&self.started)
                .rev()
                .find(|(_, &t)| t >= since)
                .map(|(&v, _)| v),
            _ => self.values.last().copied(),
        }
    }

    /// The number, mean and sum of squared deviations of the values selected from start-time
    /// position `first` on: from the suffix sums, or, where those would lose precision to
    /// cancellation (the values far from `shift` relative to their spread), by two passes over
    /// the selected values.
    fn moments_since(&self, first: usize, since: Option<f64>) -> (usize, f64, f64) {
        let c = self.len() - first;
        let Some(&[s1, s2]) = self.tail.get(first) else {
            return (0, 0.0, 0.0);
        };
        let cf = c as f64;
        let m2 = s2 - s1 * s1 / cf;
        if m2 * 1e3 >= s2 {
            return (c, self.shift + s1 / cf, m2);
        }
        let selected = || {
            self.values
                .iter()
                .zip(&self.started)
                .filter(move |(_, &t)| since.is_none_or(|s| t >= s))
                .map(|(&v, _)| v)
        };
        let mean0 = selected().sum::<f64>() / cf;
        let (dev, sq) = selected().fold((0.0, 0.0), |(a, b), v| {
            let d = v - mean0;
            (a + d, b + d * d)
        });
        (c, mean0 + dev / cf, sq - dev * dev / cf)
    }
}

/// Binary searches [`firsts_since`] runs side by side.
const LANES: usize = 8;

/// Appends to `out`, for each of `arrays` (start keys, [`start_key`], sorted by
/// `total_cmp`), the position of its first start time at or after `since`: the start times
/// before it are the prefix where [`selected_since`] does not hold (NaNs, first, and the
/// times before `since`). The binary searches go eight at a time, a step of each in turn,
/// branch-free: the arrays lie apart in memory, and the eight reads of a step, independent,
/// overlap their cache misses instead of waiting for each in turn.
fn firsts_since(arrays: &[&[f64]], since: f64, out: &mut Vec<usize>) {
    for group in arrays.chunks(LANES) {
        let mut base = [0usize; LANES];
        let mut size = [0usize; LANES];
        for (k, xs) in group.iter().enumerate() {
            size[k] = xs.len();
        }
        while size.iter().any(|&n| n > 1) {
            for (k, xs) in group.iter().enumerate() {
                // A lane whose search has ended (size 0 or 1) steps by nothing.
                let half = size[k] / 2;
                let mid = base[k] + half;
                if let Some(&x) = xs.get(mid) {
                    base[k] = if x >= since { base[k] } else { mid };
                }
                size[k] -= half;
            }
        }
        for (k, xs) in group.iter().enumerate() {
            let before = xs.get(base[k]).is_some_and(|&x| !selected_since(x, since));
            out.push(base[k] + usize::from(before));
        }
    }
}

/// Whether a run started at `started` is selected by `since`: `started >= since` (never when
/// either is NaN).
fn selected_since(started: f64, since: f64) -> bool {
    started >= since
}

/// The key a start time is ordered by in [`ValueBlock::by_start`].
fn start_key(started: f64) -> f64 {
    if started.is_nan() {
        NAN_START
    } else {
        started
    }
}

impl ValueColumn {
    /// Inserts a value of run `run`, started at `started`.
    fn insert(&mut self, value: f64, run: u32, started: f64) {
        self.insert_entry(value, Some(run), started);
    }

    /// Inserts a value started at `started`, without its run index: for a column read only
    /// by value and start time (a cell's), never through a mask of runs.
    fn insert_value(&mut self, value: f64, started: f64) {
        self.insert_entry(value, None, started);
    }

    fn insert_entry(&mut self, value: f64, run: Option<u32>, started: f64) {
        self.len += 1;
        // The first block whose last value is above `value`, or the last block.
        let b = self
            .lasts
            .partition_point(|l| l.total_cmp(&value).is_le())
            .min(self.blocks.len().saturating_sub(1));
        if self.blocks.is_empty() {
            self.blocks.push(Arc::default());
            self.lasts.push(value);
            self.sizes.push(0);
        }
        let block = Arc::make_mut(&mut self.blocks[b]);
        block.insert(value, run, started);
        let interval = self.cuts.inserted(b, start_key(started));
        self.sizes[b] += 1;
        if value.total_cmp(&self.lasts[b]).is_gt() {
            self.lasts[b] = value;
        }
        if block.len() > BLOCK_MAX {
            let half = block.len() / 2;
            let upper_runs = if block.runs.is_empty() {
                Vec::new()
            } else {
                block.runs.split_off(half)
            };
            let upper = ValueBlock::new(
                block.values.split_off(half),
                upper_runs,
                block.started.split_off(half),
            );
            let lower = ValueBlock::new(
                std::mem::take(&mut block.values),
                std::mem::take(&mut block.runs),
                std::mem::take(&mut block.started),
            );
            let (lower_last, lower_len) = (lower.values.last().copied(), lower.len());
            self.cuts.block_split(b, &lower.by_start, &upper.by_start);
            *block = lower;
            self.lasts.insert(b + 1, self.lasts[b]);
            self.sizes.insert(b + 1, upper.len() as u32);
            self.lasts[b] = lower_last.unwrap_or(f64::NAN);
            self.sizes[b] = lower_len as u32;
            self.blocks.insert(b + 1, Arc::new(upper));
        }
        if self.cuts.wants_split(interval, self.len) {
            // The blocks' start keys (not `start_keys`, which borrows the cuts too).
            let keys: Vec<&[f64]> = self.blocks.iter().map(|b| &b.by_start[..]).collect();
            self.cuts.refine(interval, self.len, &keys);
        }
    }

    /// Each block's start keys, in order.
    fn start_keys(&self) -> Vec<&[f64]> {
        self.blocks.iter().map(|b| &b.by_start[..]).collect()
    }

    /// Per block, the position in its start-time order of the first entry `since` selects
    /// (0 for every block without `since`), into `firsts`: searched among the start times
    /// between the two cuts around `since` ([`TimeCuts`]), or among all of them in a column
    /// without cuts.
    fn firsts(&self, since: Option<f64>, firsts: &mut Vec<usize>) {
        firsts.clear();
        let Some(since) = since else {
            firsts.resize(self.blocks.len(), 0);
            return;
        };
        let Some(c) = self.cuts.bracket(since) else {
            firsts_since(&self.start_keys(), since, firsts);
            return;
        };
        let mut los = Vec::with_capacity(self.blocks.len());
        let arrays: Vec<&[f64]> = self
            .blocks
            .iter()
            .enumerate()
            .map(|(b, block)| {
                let (lo, hi) = self.cuts.range(c, b, block.by_start.len());
                match block.by_start.get(lo..hi) {
                    Some(within) => {
                        los.push(lo);
                        within
                    }
                    None => {
                        los.push(0); // unreachable: the positions are in order
                        &block.by_start[..]
                    }
                }
            })
            .collect();
        firsts_since(&arrays, since, firsts);
        for (f, lo) in firsts.iter_mut().zip(los) {
            *f += lo;
        }
    }

    /// Appends the number, mean and sum of squared deviations of the selected entries of
    /// each block holding some to `parts` (`firsts` from [`ValueColumn::firsts`]).
    fn moments_into(
        &self,
        firsts: &[usize],
        since: Option<f64>,
        parts: &mut Vec<(usize, f64, f64)>,
    ) {
        parts.extend(
            self.blocks
                .iter()
                .zip(firsts)
                .zip(self.selected_counts(firsts))
                .filter(|&(_, c)| c > 0)
                .map(|((b, &f), _)| b.moments_since(f, since)),
        );
    }

    /// Per block, the number of its entries selected from start-time position `firsts[b]` on.
    fn selected_counts<'a>(&'a self, firsts: &'a [usize]) -> impl Iterator<Item = usize> + 'a {
        self.sizes
            .iter()
            .zip(firsts)
            .map(|(&size, &f)| (size as usize).saturating_sub(f))
    }

    /// Appends the selected values, in value order, to `out`.
    fn selected_into(&self, firsts: &[usize], since: Option<f64>, out: &mut Vec<f64>) {
        for (b, &f) in self.blocks.iter().zip(firsts) {
            match since {
                Some(since) if f > 0 => {
                    // Branch-free, as in `select_into`: which runs started since `since`
                    // follows no pattern.
                    let at = out.len();
                    out.resize(at + b.len(), 0.0);
                    let mut k = at;
                    for (&v, &t) in b.values.iter().zip(&b.started) {
                        out[k] = v;
                        k += usize::from(t >= since);
                    }
                    out.truncate(k);
                }
                _ => out.extend_from_slice(&b.values),
            }
        }
    }

    /// The number of values at or below `v` (`total_cmp`), without `since`.
    fn count_le(&self, v: f64) -> usize {
        let b = self.lasts.partition_point(|l| l.total_cmp(&v).is_le());
        let before: usize = self.sizes[..b].iter().map(|&n| n as usize).sum();
        before
            + self.blocks.get(b).map_or(0, |blk| {
                blk.values.partition_point(|x| x.total_cmp(&v).is_le())
            })
    }

    /// The smallest value above `v` (`total_cmp`), if any.
    fn next_above(&self, v: f64) -> Option<f64> {
        let b = self.lasts.partition_point(|l| l.total_cmp(&v).is_le());
        let blk = self.blocks.get(b)?;
        let at = blk.values.partition_point(|x| x.total_cmp(&v).is_le());
        blk.values.get(at).copied()
    }

    fn first(&self) -> Option<f64> {
        self.blocks.first().and_then(|b| b.values.first().copied())
    }

    fn last(&self) -> Option<f64> {
        self.lasts.last().copied()
    }

    /// The values, in order, as consecutive slices.
    #[cfg(test)]
    fn chunks(&self) -> Vec<&[f64]> {
        self.blocks.iter().map(|b| b.values.as_slice()).collect()
    }

    /// The summary of the values of the runs started at or after `since` (of every value,
    /// without `since`): per block, the selected entries counted by a binary search and
    /// summed by a read of the suffix sums; the order statistics found by walking the
    /// blocks' counts and reading inside the one block holding each; mean and variance
    /// combined from the blocks' (Chan et al.'s pairwise update, as stable as two passes).
    /// `firsts` is scratch.
    pub(crate) fn summary_since(
        &self,
        since: Option<f64>,
        firsts: &mut Vec<usize>,
    ) -> MetricSummary {
        self.firsts(since, firsts);
        // Per block, its selected entries: from the blocks' sizes, side by side in memory.
        let counts: Vec<usize> = self.selected_counts(firsts).collect();
        let n: usize = counts.iter().sum();
        if n == 0 {
            return MetricSummary::from_sorted(&[]);
        }
        // The block holding rank r, and r's rank among that block's selected entries.
        let locate = |mut r: usize| -> Option<(usize, usize)> {
            for (k, &c) in counts.iter().enumerate() {
                if r < c {
                    return Some((k, r));
                }
                r -= c;
            }
            None // unreachable: r < n
        };
        let nth = |r: usize| -> f64 {
            locate(r)
                .and_then(|(k, r)| self.blocks[k].nth_since(firsts[k], since, r))
                .unwrap_or(f64::NAN)
        };
        // The values of ranks lo and lo + 1 (< n): one scan of a block when both are in it.
        let pair = |lo: usize| -> (f64, f64) {
            match locate(lo) {
                Some((k, r)) if r + 1 < counts[k] => self.blocks[k]
                    .pair_since(firsts[k], since, r)
                    .unwrap_or((f64::NAN, f64::NAN)),
                _ => (nth(lo), nth(lo + 1)),
            }
        };
        let quantile = |p: f64| {
            let (lo, hi, frac) = type7_positions(n, p);
            let (lo_v, hi_v) = if hi == lo {
                let v = nth(lo);
                (v, v)
            } else {
                pair(lo)
            };
            quantile_sorted(&[lo_v, hi_v], frac)
        };
        let max = (0..counts.len())
            .rev()
            .find(|&k| counts[k] > 0)
            .and_then(|k| self.blocks[k].last_since(firsts[k], since))
            .unwrap_or(f64::NAN);
        let order = [nth(0), quantile(0.5), quantile(0.95), max];
        let mut parts = Vec::new();
        self.moments_into(firsts, since, &mut parts);
        combined(n, &parts, order)
    }

    /// Writes, in order, the values of the runs whose bit is set in `mask` (which covers
    /// every run) to the start of `out`, and returns how many; `out` is grown to the
    /// column's length if shorter. Branch-free: about half the runs may be selected, which a
    /// branch would mispredict.
    fn select_into(&self, mask: &[u64], out: &mut Vec<f64>) -> usize {
        if out.len() < self.len {
            out.resize(self.len, 0.0);
        }
        let out = &mut out[..self.len];
        let mut k = 0;
        for block in &self.blocks {
            // k <= entries seen before the block, so the block's values fit from k on; the
            // slices hoisted out of the loop leave it a load, a store and an add per entry.
            let Some(dst) = out.get_mut(k..k + block.values.len()) else {
                break;
            };
            let mut j = 0;
            for (&v, &r) in block.values.iter().zip(&block.runs) {
                dst[j] = v;
                j += usize::from(bit(mask, r as usize));
            }
            k += j;
        }
        k
    }
}

/// The summary of `n > 0` values from their order statistics and the moments of parts of
/// them (Chan et al.'s pairwise combination).
fn combined(n: usize, parts: &[(usize, f64, f64)], order: [f64; 4]) -> MetricSummary {
    let nf = n as f64;
    let mean = parts.iter().map(|&(c, m, _)| c as f64 * m).sum::<f64>() / nf;
    let m2 = parts
        .iter()
        .map(|&(c, m, q)| {
            let d = m - mean;
            q + c as f64 * d * d
        })
        .sum::<f64>();
    MetricSummary::from_moments(n as u64, mean, m2, order)
}

/// Up to this many selected values, [`summary_of_columns`] copies them out in order and
/// summarises them with `MetricSummary::from_sorted`: the direct computation's numbers, to the
/// last bit.
pub(crate) const COPY_MAX: usize = super::snapshot::SORT_MAX;

/// The summary of the values of several columns (the cells of one group) that `since`
/// selects, as [`MetricSummary::from_values`] over them gives it:
///
/// - columns of at most [`COPY_MAX`] values in all: the selected ones copied out in order
///   (sorted again when several columns give them) and summarised from the sorted values,
///   to the last bit;
/// - one larger column: its blocks' counts and sums ([`ValueColumn::summary_since`]);
/// - several, without `since`: each order statistic by a bisection of the values' order keys
///   (at most 64 steps, each counting the values at or below a key in every column by two
///   binary searches), the one after it as the smallest value above it; the moments
///   combined from every block's sums;
/// - several, with `since`: the selected values copied out (branch-free, O(values)) and
///   summarised sorted (up to [`COPY_MAX`] of them, to the last bit) or in any order
///   ([`summary_unsorted`]).
///
/// `firsts` is scratch.
pub(crate) fn summary_of_columns(
    columns: &[&ValueColumn],
    since: Option<f64>,
    firsts: &mut Vec<usize>,
) -> MetricSummary {
    let mut all_firsts: Vec<Vec<usize>> = Vec::with_capacity(columns.len());
    let stored: usize = columns.iter().map(|c| c.len).sum();
    let mut n = 0;
    for c in columns {
        c.firsts(since, firsts);
        n += c.selected_counts(firsts).sum::<usize>();
        all_firsts.push(firsts.clone());
    }
    if n == 0 {
        return MetricSummary::from_sorted(&[]);
    }
    if stored <= COPY_MAX || (columns.len() > 1 && since.is_some()) {
        let mut values = Vec::with_capacity(n);
        for (c, f) in columns.iter().zip(&all_firsts) {
            c.selected_into(f, since, &mut values);
        }
        if n > COPY_MAX {
            return summary_unsorted(&mut values, &mut Vec::new());
        }
        if columns.len() > 1 {
            values.sort_by(f64::total_cmp);
        }
        return MetricSummary::from_sorted(&values);
    }
    if let [one] = columns {
        return one.summary_since(since, firsts);
    }
    // Several columns, every value selected.
    let count_le = |v: f64| columns.iter().map(|c| c.count_le(v)).sum::<usize>();
    let lo_key = columns
        .iter()
        .filter_map(|c| c.first())
        .map(order_key)
        .min()
        .unwrap_or(0);
    let hi_key = columns
        .iter()
        .filter_map(|c| c.last())
        .map(order_key)
        .max()
        .unwrap_or(0);
    // The value of rank r: the smallest key with more than r values at or below it.
    let nth = |r: usize| {
        let (mut lo, mut hi) = (lo_key, hi_key);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if count_le(from_order_key(mid)) > r {
                hi = mid;
            } else {
                lo = mid + 1;
            }
        }
        from_order_key(lo)
    };
    // The values of ranks r and r + 1 (r + 1 < n).
    let pair = |r: usize| {
        let v = nth(r);
        if count_le(v) > r + 1 {
            (v, v)
        } else {
            let next = columns
                .iter()
                .filter_map(|c| c.next_above(v))
                .min_by(f64::total_cmp)
                .unwrap_or(v);
            (v, next)
        }
    };
    let quantile = |p: f64| {
        let (lo, hi, frac) = type7_positions(n, p);
        let (lo_v, hi_v) = if hi == lo {
            let v = nth(lo);
            (v, v)
        } else {
            pair(lo)
        };
        quantile_sorted(&[lo_v, hi_v], frac)
    };
    let order = [
        from_order_key(lo_key),
        quantile(0.5),
        quantile(0.95),
        from_order_key(hi_key),
    ];
    let mut parts = Vec::new();
    for (c, f) in columns.iter().zip(&all_firsts) {
        c.moments_into(f, since, &mut parts);
    }
    combined(n, &parts, order)
}

/// Start times, sorted (as [`ValueBlock::by_start`] keeps them), in blocks of at most
/// [`BLOCK_MAX`] shared behind `Arc`s as [`ValueColumn`]'s are: the runs of a bucket started
/// since a time counted by two binary searches, by the index and by its snapshots.
#[derive(Debug, Default, Clone)]
pub(crate) struct TimeColumn {
    blocks: Vec<Arc<Vec<f64>>>,
    len: usize,
}

impl TimeColumn {
    fn insert(&mut self, started: f64) {
        let key = start_key(started);
        self.len += 1;
        if self.blocks.is_empty() {
            self.blocks.push(Arc::default());
        }
        let b = self
            .blocks
            .partition_point(|b| b.last().is_some_and(|l| l.total_cmp(&key).is_le()))
            .min(self.blocks.len() - 1);
        let block = Arc::make_mut(&mut self.blocks[b]);
        let at = block.partition_point(|x| x.total_cmp(&key).is_le());
        block.insert(at, key);
        if block.len() > BLOCK_MAX {
            let upper = block.split_off(block.len() / 2);
            self.blocks.insert(b + 1, Arc::new(upper));
        }
    }

    /// The one block, when there is at most one (an empty slice for none).
    fn single(&self) -> Option<&[f64]> {
        match &self.blocks[..] {
            [] => Some(&[]),
            [one] => Some(&one[..]),
            _ => None,
        }
    }

    /// How many start times `since` selects.
    pub(crate) fn count_since(&self, since: f64) -> usize {
        count_since(&self.blocks, since)
    }
}

/// How many start times of sorted `blocks` `since` selects: two binary searches.
fn count_since(blocks: &[Arc<Vec<f64>>], since: f64) -> usize {
    let b = blocks.partition_point(|blk| blk.last().is_some_and(|&l| !selected_since(l, since)));
    let Some(first) = blocks.get(b) else {
        return 0;
    };
    let within = first.partition_point(|&x| !selected_since(x, since));
    first.len() - within + blocks[b + 1..].iter().map(|b| b.len()).sum::<usize>()
}

/// Buckets per chunk of [`SharedTimes`].
const TIME_CHUNK: usize = 64;

/// The [`TimeColumn`]s of every bucket, in chunks of [`TIME_CHUNK`] behind `Arc`s: a snapshot
/// clones the list of chunks (B / 64 reference counts), and an insert into a chunk a snapshot
/// still holds copies that chunk first (64 lists of shared blocks).
#[derive(Debug, Clone, Default)]
pub(crate) struct SharedTimes {
    chunks: Vec<Arc<Vec<TimeColumn>>>,
}

impl SharedTimes {
    /// Adds an empty column for a new bucket.
    fn push(&mut self) {
        match self.chunks.last_mut() {
            Some(last) if last.len() < TIME_CHUNK => {
                Arc::make_mut(last).push(TimeColumn::default())
            }
            _ => {
                let mut chunk = Vec::with_capacity(TIME_CHUNK);
                chunk.push(TimeColumn::default());
                self.chunks.push(Arc::new(chunk));
            }
        }
    }

    /// Inserts a start time into bucket `b`'s column.
    fn insert(&mut self, b: usize, started: f64) {
        if let Some(chunk) = self.chunks.get_mut(b / TIME_CHUNK) {
            if let Some(column) = Arc::make_mut(chunk).get_mut(b % TIME_CHUNK) {
                column.insert(started);
            }
        }
    }

    /// How many runs of bucket `b` `since` selects (none for a bucket it does not hold).
    pub(crate) fn count_since(&self, b: usize, since: f64) -> usize {
        self.chunks
            .get(b / TIME_CHUNK)
            .and_then(|chunk| chunk.get(b % TIME_CHUNK))
            .map_or(0, |column| column.count_since(since))
    }
}

thread_local! {
    /// Per thread, the values a column read through a mask writes ([`ValueColumn::select_into`]).
    static SCRATCH: std::cell::RefCell<Vec<f64>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Below this many values, [`summary_unsorted`] leaves the order statistics to quickselect.
pub(crate) const HISTOGRAM_MIN: usize = 1024;

/// The histogram of [`summary_unsorted`] has at most 2^11 bins.
const HISTOGRAM_BITS: u32 = 11;

/// The summary of finite values in any order: the numbers of
/// [`MetricSummary::from_unsorted`], exactly, in a few linear passes. The values' order keys
/// (their bits, ordered as `total_cmp` orders them) are counted into at most 2 048 bins of
/// equal key width between the smallest and the largest; the counts say which bin holds each
/// order statistic the median and the 95th percentile interpolate between and at which rank;
/// only the keys of those bins are kept, and selected among. Half to a tenth of the work of
/// two quickselects over the values. `keys` is scratch; `values` is left as it is.
pub(crate) fn summary_unsorted(values: &mut [f64], keys: &mut Vec<u64>) -> MetricSummary {
    let n = values.len();
    if n < HISTOGRAM_MIN {
        return MetricSummary::from_unsorted(values);
    }
    keys.clear();
    keys.extend(values.iter().map(|&v| order_key(v)));
    let (lo, hi) = keys
        .iter()
        .fold((u64::MAX, 0), |(a, b), &k| (a.min(k), b.max(k)));
    let shift = (64 - (hi - lo).leading_zeros()).saturating_sub(HISTOGRAM_BITS);
    let bin = |k: u64| ((k - lo) >> shift) as usize;
    let mut counts = vec![0u32; bin(hi) + 1];
    for &k in keys.iter() {
        counts[bin(k)] += 1;
    }
    let (mlo, mhi, mfrac) = type7_positions(n, 0.5);
    let (plo, phi, pfrac) = type7_positions(n, 0.95);
    // Each rank's bin and its rank among the keys of that bin.
    let locate = |mut r: usize| {
        for (b, &c) in counts.iter().enumerate() {
            if r < c as usize {
                return (b, r);
            }
            r -= c as usize;
        }
        (counts.len() - 1, 0) // unreachable: r < n
    };
    let ranks = [mlo, mhi, plo, phi].map(locate);
    // The kept keys of each bin holding a rank: slot[bin] = 1 + its index in `kept`.
    let mut slot = vec![0u8; counts.len()];
    let mut kept: Vec<Vec<u64>> = Vec::new();
    for &(b, _) in &ranks {
        if slot[b] == 0 {
            kept.push(Vec::with_capacity(counts[b] as usize));
            slot[b] = kept.len() as u8;
        }
    }
    for &k in keys.iter() {
        let s = slot[bin(k)];
        if s != 0 {
            kept[s as usize - 1].push(k);
        }
    }
    let [m_lo, m_hi, p_lo, p_hi] = ranks.map(|(b, r)| {
        let keys = &mut kept[slot[b] as usize - 1];
        from_order_key(*keys.select_nth_unstable(r).1)
    });
    let median = quantile_sorted(&[m_lo, m_hi], mfrac);
    let p95 = quantile_sorted(&[p_lo, p_hi], pfrac);
    MetricSummary::with_order_statistics(
        values,
        [from_order_key(lo), median, p95, from_order_key(hi)],
    )
}

/// The bits of `x` as a key whose unsigned order is `total_cmp`'s order of the values.
fn order_key(x: f64) -> u64 {
    let bits = x.to_bits();
    if bits >> 63 == 1 {
        !bits
    } else {
        bits | 1 << 63
    }
}

/// The value of an [`order_key`].
fn from_order_key(key: u64) -> f64 {
    f64::from_bits(if key >> 63 == 1 {
        key & !(1 << 63)
    } else {
        !key
    })
}

/// Whether bit `i` of `mask` is set.
#[inline]
fn bit(mask: &[u64], i: usize) -> bool {
    (mask[i >> 6] >> (i & 63)) & 1 == 1
}

/// Dense ids for the distinct values of a field; the values by id in an [`AppendLog`], so
/// that a snapshot shares them.
#[derive(Debug, Clone)]
struct Dict<K> {
    ids: HashMap<K, u32>,
    names: AppendLog<K>,
}

impl<K> Default for Dict<K> {
    fn default() -> Self {
        Dict {
            ids: HashMap::new(),
            names: AppendLog::default(),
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

    /// The id of `key`, as [`Dict::id`], looked up by a borrowed form of it.
    fn id_of<Q>(&mut self, key: &Q) -> u32
    where
        K: std::borrow::Borrow<Q>,
        Q: Hash + Eq + ?Sized + ToOwned<Owned = K>,
    {
        match self.ids.get(key) {
            Some(&id) => id,
            None => self.id(&key.to_owned()),
        }
    }

    /// The value of an id.
    fn name(&self, id: u32) -> &K {
        match self.names.get(id as usize) {
            Some(k) => k,
            None => unreachable!("dictionary ids are dense"),
        }
    }

    fn len(&self) -> usize {
        self.names.len()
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

/// What the runs of a *class* share: planner, map, robot, outcome, task and labels (ids in
/// the index's dictionaries). A class is a bucket's runs of one tag (task and label set):
/// what grouped statistics by any field read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) struct BucketKey {
    pub(crate) planner: u32,
    pub(crate) map: u32,
    pub(crate) robot: u32,
    pub(crate) outcome: Outcome,
    pub(crate) task: u32,
    pub(crate) labels: u32,
}

/// What the runs of a bucket share: planner, map, robot and outcome.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) struct CoarseKey {
    pub(crate) planner: u32,
    pub(crate) map: u32,
    pub(crate) robot: u32,
    pub(crate) outcome: Outcome,
}

/// One run as grouped statistics read it: its class ([`BucketKey`]), start time and the values of the six
/// metrics and of the extra metrics (NaN where undefined), in arrival order.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RunRow {
    /// Its class (an id of [`BucketKey`]s).
    pub(crate) bucket: u32,
    pub(crate) started: f64,
    /// The six metrics in [`Metric::ALL`] order, then the extra ones in [`ExtraMetric::ALL`]
    /// order.
    pub(crate) values: [f64; ALL_METRICS],
}

/// The six metrics and the extra ones.
pub(crate) const ALL_METRICS: usize = 6 + ExtraMetric::ALL.len();

/// The runs that share planner, map, robot and outcome, in arrival order.
#[derive(Debug, Clone)]
struct Bucket {
    planner: u32,
    robot: u32,
    outcome: Outcome,
    /// Its cell: the (planner, map) of its runs.
    cell: u32,
    /// Each run's `started_at`.
    started: Vec<f64>,
    /// Each run's tag (task and label set).
    tags: Vec<u32>,
    /// Each run's six metrics, in [`Metric::ALL`] order; NaN where undefined.
    values: Vec<[f64; 6]>,
}

/// The runs of one planner on one map: per metric (the six and the extra ones, in
/// [`RunRow::values`] order), its value-sorted column; shared with snapshots.
#[derive(Debug, Clone, Default)]
pub(crate) struct Cell {
    pub(crate) planner: u32,
    pub(crate) map: u32,
    pub(crate) columns: Vec<ValueColumn>,
}

/// One planner's runs: per metric, in [`Metric::ALL`] order, its value-sorted column.
#[derive(Debug, Clone, Default)]
struct PlannerData {
    runs: u64,
    /// Per outcome ([`outcome_index`]), the start times of the planner's runs, sorted: what
    /// a `since` counts when no map or robot filter splits the planner's runs of an outcome.
    started: [TimeColumn; 4],
    by_value: [ValueColumn; 6],
    /// The same columns per label set (its id) of the planner's runs: what a label filter
    /// alone reads (`Plan::Labels`) instead of the planner's columns through a mask.
    by_labels: BTreeMap<u32, [ValueColumn; 6]>,
}

/// What the task and label filters of a query select.
#[derive(Debug, Clone, Copy)]
struct TagSelection<'a> {
    /// Per tag, whether it is selected; `None` when every tag is.
    tags: Option<&'a [bool]>,
    /// Per label set, whether it is selected (empty without a label filter).
    label_sets: &'a [bool],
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
    /// The categorical part of the filter selects every run of the planner (`since` may
    /// select fewer): the value-sorted columns' blocks, their counts and sums since `since`
    /// ([`ValueColumn::summary_since`]).
    Blocks,
    /// The value-sorted columns, through the mask of selected runs.
    Scan,
    /// The selected runs' values gathered from their buckets, order statistics selected.
    Gather,
    /// The selected runs' values read from their rows, the runs found by a walk of the
    /// mask's set bits, order statistics selected: few runs selected among many (a task).
    Runs,
    /// The filter selects label sets and nothing else of the planner (`since` may select
    /// fewer): the selected label sets' value-sorted columns, as a group of cells is read
    /// ([`summary_of_columns`]).
    Labels,
}

/// What the filter's categorical part selects of one planner, for [`StatsIndex::plan`].
#[derive(Debug, Clone, Copy)]
struct Reads {
    /// Every run of the planner, without a task or label filter (`since` may select fewer).
    every_run: bool,
    /// Every run of the planner but for label filters, and no task filter.
    labels_only: bool,
}

/// Every collected run report, counted once, with the fleet statistics of any filter.
#[derive(Debug, Clone, Default)]
pub struct StatsIndex {
    reports: AppendLog<RunReport>,
    /// robot → run id → run index.
    by_key: HashMap<String, HashMap<String, u32>>,
    run_bucket: Vec<u32>,
    run_started: Vec<f64>,
    planners: Dict<String>,
    maps: Dict<Option<String>>,
    robots: Dict<String>,
    /// Tasks (`unknown` for a run without one).
    tasks: Dict<String>,
    /// The distinct label sets of runs.
    labelsets: Dict<BTreeMap<String, String>>,
    /// Tags: the distinct (task, label set) pairs of runs.
    tags: Dict<(u32, u32)>,
    /// Per tag, its runs, in increasing order.
    tag_runs: Vec<Vec<u32>>,
    /// Each run's tag.
    run_tag: Vec<u32>,
    buckets: Vec<Bucket>,
    bucket_ids: HashMap<CoarseKey, u32>,
    /// Per bucket: its cell, its number of runs and their sorted start times (shared with
    /// snapshots).
    bucket_cells: AppendLog<u32>,
    bucket_runs: Vec<u32>,
    bucket_times: SharedTimes,
    /// Per bucket, the latest start key of its runs ([`start_key`]; [`NAN_START`] while it
    /// has none): whether a `since` selects any of them, read side by side in memory.
    bucket_last: Vec<f64>,
    /// The buckets' keys, by bucket id, for snapshots.
    coarse_keys: AppendLog<CoarseKey>,
    /// Classes: a bucket's runs of one tag.
    class_ids: HashMap<BucketKey, u32>,
    /// The classes' keys, by class id, for snapshots.
    bucket_keys: AppendLog<BucketKey>,
    /// Per class: its bucket, its tag and its number of runs, what a task or label filter
    /// without `since` counts instead of the runs.
    class_runs: Vec<(u32, u32, u64)>,
    /// (planner, map) → cell.
    cell_ids: HashMap<(u32, u32), u32>,
    /// Each behind an `Arc`, shared with snapshots: the first insert into a cell after a
    /// snapshot copies its lists of blocks (13 lists of shared blocks), not the blocks.
    cells: Vec<Arc<Cell>>,
    /// Every run, in arrival order, for grouped statistics ([`StatsIndex::snapshot`]).
    rows: AppendLog<RunRow>,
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
            let same = self
                .reports
                .get(i as usize)
                .is_some_and(|known| same_content(known, &report));
            return if same {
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
        // `since` and the order of runs: the wall-clock start when the report has it.
        let began = report.began();
        let key = BucketKey {
            planner: self.planners.id_of(report.planner.as_str()),
            map: self.maps.id(&report.map),
            robot: self.robots.id_of(report.robot.as_str()),
            outcome: report.outcome,
            task: self.tasks.id_of(report.task_or_unknown()),
            labels: self.labelsets.id(&report.labels),
        };
        let planner = key.planner;
        let tag = self.tags.id(&(key.task, key.labels));
        if tag as usize == self.tag_runs.len() {
            self.tag_runs.push(Vec::new());
        }
        self.tag_runs[tag as usize].push(idx);
        self.run_tag.push(tag);
        let next_class = self.bucket_keys.len() as u32;
        let class = *self.class_ids.entry(key).or_insert(next_class);
        if class == next_class {
            self.bucket_keys.push(key);
        }
        let next_cell = self.cells.len() as u32;
        let cell = *self.cell_ids.entry((planner, key.map)).or_insert(next_cell);
        if cell == next_cell {
            self.cells.push(Arc::new(Cell {
                planner,
                map: key.map,
                columns: vec![ValueColumn::default(); ALL_METRICS],
            }));
        }
        let coarse = CoarseKey {
            planner,
            map: key.map,
            robot: key.robot,
            outcome: key.outcome,
        };
        let next_bucket = self.buckets.len() as u32;
        let bucket = *self.bucket_ids.entry(coarse).or_insert(next_bucket);
        if bucket == next_bucket {
            self.buckets.push(Bucket {
                planner,
                robot: key.robot,
                outcome: key.outcome,
                cell,
                started: Vec::new(),
                tags: Vec::new(),
                values: Vec::new(),
            });
            self.coarse_keys.push(coarse);
            self.bucket_cells.push(cell);
            self.bucket_runs.push(0);
            self.bucket_times.push();
            self.bucket_last.push(NAN_START);
        }
        if self.planner_data.len() <= planner as usize {
            self.planner_data
                .resize_with(planner as usize + 1, PlannerData::default);
        }
        let data = &mut self.planner_data[planner as usize];
        data.runs += 1;
        let by_labels = data.by_labels.entry(key.labels).or_default();
        let mut values = [f64::NAN; 6];
        // The values as the default rule reads them (an efficiency metric of a run that did
        // not reach its goal is no value here); `runs=all` is answered from the reports.
        let read = |m: AnyMetric| RunsRead::ByMetric.value(m, &report);
        for (k, metric) in Metric::ALL.into_iter().enumerate() {
            // Non-finite values are no statistic (MetricSummary leaves them out too).
            if let Some(value) = read(AnyMetric::Mrpb(metric)).filter(|v| v.is_finite()) {
                data.by_value[k].insert(value, idx, began);
                by_labels[k].insert_value(value, began);
                values[k] = value;
            }
        }
        let b = &mut self.buckets[bucket as usize];
        b.started.push(began);
        b.tags.push(tag);
        self.bucket_runs[bucket as usize] += 1;
        self.bucket_times.insert(bucket as usize, began);
        if let Some(last) = self.bucket_last.get_mut(bucket as usize) {
            if start_key(began).total_cmp(last).is_gt() {
                *last = start_key(began);
            }
        }
        data.started[outcome_index(key.outcome)].insert(began);
        b.values.push(values);
        let mut row = [f64::NAN; ALL_METRICS];
        row[..6].copy_from_slice(&values);
        for (k, metric) in ExtraMetric::ALL.into_iter().enumerate() {
            if let Some(value) = read(AnyMetric::Extra(metric)).filter(|v| v.is_finite()) {
                row[6 + k] = value;
            }
        }
        let columns = &mut Arc::make_mut(&mut self.cells[cell as usize]).columns;
        for (k, &v) in row.iter().enumerate() {
            if v.is_finite() {
                columns[k].insert_value(v, began);
            }
        }
        self.rows.push(RunRow {
            bucket: class,
            started: began,
            values: row,
        });
        if class as usize == self.class_runs.len() {
            self.class_runs.push((bucket, tag, 0));
        }
        self.class_runs[class as usize].2 += 1;
        self.run_bucket.push(bucket);
        self.run_started.push(began);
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

    /// Whether `report` names a run already collected with other content: a conflict, if it
    /// were inserted.
    pub fn conflicts_with(&self, report: &RunReport) -> bool {
        self.get(&report.robot, &report.run_id)
            .is_some_and(|known| !same_content(known, report))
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

    /// What grouped statistics, comparisons and run listings read, shared with the index as
    /// it is now: O(N / 256 + 256) (see [`AppendLog`]), so that they are computed after the
    /// lock on the index is released. See [`IndexSnapshot`].
    pub fn snapshot(&self) -> IndexSnapshot {
        IndexSnapshot {
            reports: self.reports.snapshot(),
            rows: self.rows.snapshot(),
            buckets: self.bucket_keys.snapshot(),
            planners: self.planners.names.snapshot(),
            maps: self.maps.names.snapshot(),
            robots: self.robots.names.snapshot(),
            tasks: self.tasks.names.snapshot(),
            labelsets: self.labelsets.names.snapshot(),
            coarse: self.coarse_keys.snapshot(),
            coarse_runs: self.bucket_runs.clone(),
            coarse_cell: self.bucket_cells.snapshot(),
            coarse_times: self.bucket_times.clone(),
            cells: self.cells.clone(),
        }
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
    /// [`FleetStatsOf::from_reports`] over the collected reports (see the module doc).
    pub fn query(&self, filter: &StatsFilter) -> FleetStats {
        if filter.runs == RunsRead::All {
            // The columns hold the values the default rule reads: `runs=all` from the
            // reports (O(N log N); the aggregator answers it from a snapshot, off the lock).
            return FleetStats::from_reports(filter, self.reports.iter());
        }
        let bucket_ok = self.select_buckets(filter);
        let tag_ok = self.select_tags(filter);
        // Per label set, whether the label filters select it (for `Plan::Labels`).
        let labels_sel = if filter.labels.is_empty() {
            Vec::new()
        } else {
            labels_selected(self.labelsets.names.iter(), filter)
        };
        let since = filter.since;
        let from = since.unwrap_or(f64::NEG_INFINITY);
        // With `since`, the selected runs of each bucket are counted either in the buckets
        // or, in order, by the pass over all runs that also makes the mask, whichever costs
        // less (see `cost`). With a task or label filter, by classes (a bucket's runs of one
        // tag) without `since`; with it, by the selected tags' run lists or that pass,
        // whichever costs less.
        let mut mask: Option<Vec<u64>> = None;
        // `since` without task, label, map or robot filters selects, of each planner and
        // outcome, all of its runs' buckets or none: its runs are counted in its sorted start
        // times, and a bucket holds some iff its latest start is selected.
        let by_groups = tag_ok.is_none() && filter.map.is_empty() && filter.robot.is_empty();
        let hits: Option<Vec<u64>> = match (&tag_ok, since) {
            // Counted per class: no run read (the mask made below if a plan reads it).
            (Some(tag_ok), None) => Some(self.count_in_classes(&bucket_ok, tag_ok)),
            (Some(tag_ok), Some(_)) => {
                let (m, hits) = if self.count_in_lists(tag_ok) {
                    self.select_listed(&bucket_ok, tag_ok, from)
                } else {
                    self.select_runs(&bucket_ok, Some(tag_ok), from)
                };
                mask = Some(m);
                Some(hits)
            }
            (None, None) => None,
            (None, Some(_)) if by_groups => None,
            (None, Some(_)) if !self.count_in_buckets(&bucket_ok) => {
                let (m, hits) = self.select_runs(&bucket_ok, None, from);
                mask = Some(m);
                Some(hits)
            }
            // Binary searches in the selected buckets' sorted start times, in parallel.
            (None, Some(_)) => {
                let parts: Vec<Vec<u64>> = self
                    .bucket_times
                    .chunks
                    .par_iter()
                    .zip(bucket_ok.par_chunks(TIME_CHUNK))
                    .map(|(buckets, ok)| {
                        // Buckets of one block searched eight at a time; others alone.
                        let arrays: Vec<&[f64]> = buckets
                            .iter()
                            .zip(ok)
                            .map(|(b, &ok)| match b.single() {
                                Some(xs) if ok => xs,
                                _ => &[][..],
                            })
                            .collect();
                        let mut firsts = Vec::with_capacity(arrays.len());
                        firsts_since(&arrays, from, &mut firsts);
                        buckets
                            .iter()
                            .zip(ok)
                            .zip(arrays.iter().zip(firsts))
                            .map(|((b, &ok), (xs, f))| match b.single() {
                                _ if !ok => 0,
                                Some(_) => (xs.len() - f) as u64,
                                None => b.count_since(from) as u64,
                            })
                            .collect()
                    })
                    .collect();
                Some(parts.concat())
            }
        };
        let mut sel = vec![PlannerSelection::default(); self.planners.len()];
        // Per planner, the runs of the buckets that the categorical part selects.
        let mut category_runs = vec![0u64; self.planners.len()];
        let grouped_since = since.filter(|_| hits.is_none());
        // Per planner and outcome, whether its buckets are selected (with `grouped_since`).
        let mut groups = vec![[false; 4]; self.planners.len()];
        for (i, b) in self.buckets.iter().enumerate() {
            if !bucket_ok[i] {
                continue;
            }
            category_runs[b.planner as usize] += b.started.len() as u64;
            let n = match (&hits, grouped_since) {
                (Some(hits), _) => hits[i],
                (None, None) => b.started.len() as u64,
                (None, Some(since)) => {
                    groups[b.planner as usize][outcome_index(b.outcome)] = true;
                    let last = self.bucket_last.get(i).copied().unwrap_or(NAN_START);
                    u64::from(selected_since(last, since))
                }
            };
            if n > 0 {
                let s = &mut sel[b.planner as usize];
                if grouped_since.is_none() {
                    s.runs += n;
                    s.outcomes.add(b.outcome, n);
                }
                s.robots.push(b.robot);
                s.buckets.push(i as u32);
                s.bucket_runs += b.started.len() as u64;
            }
        }
        if let Some(since) = grouped_since {
            for ((s, data), groups) in sel.iter_mut().zip(&self.planner_data).zip(&groups) {
                for ((outcome, times), _) in Outcome::ALL
                    .into_iter()
                    .zip(&data.started)
                    .zip(groups)
                    .filter(|(_, &ok)| ok)
                {
                    let n = times.count_since(since) as u64;
                    s.runs += n;
                    s.outcomes.add(outcome, n);
                }
            }
        }
        let mut order: Vec<u32> = (0..self.planners.len() as u32)
            .filter(|&p| sel[p as usize].runs > 0)
            .collect();
        let total_selected: u64 = sel.iter().map(|s| s.runs).sum();
        order.sort_by(|&a, &b| self.planners.name(a).cmp(self.planners.name(b)));

        // The plans first (the mask made once if a plan reads through it), then the planners
        // in parallel, and within a planner its six metrics.
        let plans: Vec<(u32, PlannerSelection, Plan)> = order
            .into_iter()
            .map(|p| {
                let mut s = std::mem::take(&mut sel[p as usize]);
                s.robots.sort_unstable();
                s.robots.dedup();
                let data = &self.planner_data[p as usize];
                let whole = category_runs[p as usize] == data.runs;
                let every_run = tag_ok.is_none() && whole;
                let labels_only = whole && filter.task.is_empty() && !filter.labels.is_empty();
                let reads = Reads {
                    every_run,
                    labels_only,
                };
                let plan = self.plan(data, &s, reads, mask.is_some(), total_selected);
                (p, s, plan)
            })
            .collect();
        let needs_mask = |plan: &Plan| matches!(plan, Plan::Scan | Plan::Runs);
        if mask.is_none() && plans.iter().any(|(_, _, plan)| needs_mask(plan)) {
            mask = Some(self.select_runs(&bucket_ok, tag_ok.as_deref(), from).0);
        }
        let mask = mask.as_deref().unwrap_or(&[]);
        // The runs read from their rows: one walk of the mask for every such planner.
        let mut run_values = self.gather_runs(mask, &plans);
        let planners: Vec<PlannerStats> = plans
            .into_par_iter()
            .zip(run_values.par_iter_mut())
            .map(|((p, s, plan), values)| {
                let metrics = match values {
                    Some(values) => {
                        let summaries: Vec<MetricSummary> = values
                            .par_iter_mut()
                            .map(|v| summary_unsorted(v, &mut Vec::new()))
                            .collect();
                        MetricSummaries::from_fn(|m| summaries[metric_index(m)])
                    }
                    None => {
                        let tags = TagSelection {
                            tags: tag_ok.as_deref(),
                            label_sets: &labels_sel,
                        };
                        self.planner_metrics(p, &s, plan, tags, since, mask)
                    }
                };
                let (success_rate, success_rate_ci95) = success_rate(&s.outcomes);
                PlannerStats {
                    planner: self.planners.name(p).clone(),
                    runs: s.runs,
                    robots: s.robots.len() as u64,
                    outcomes: s.outcomes,
                    success_rate,
                    success_rate_ci95,
                    metrics,
                }
            })
            .collect();
        let total = planners.iter().map(|p| p.runs).sum();
        FleetStats {
            filters: filter.clone(),
            runs: total,
            planners,
        }
    }

    /// The summaries of planner `p`'s selected values (`s`), read as `plan` says; `mask`
    /// holds the selected runs if the plan reads through it. The six metrics in parallel.
    fn planner_metrics(
        &self,
        p: u32,
        s: &PlannerSelection,
        plan: Plan,
        tags: TagSelection<'_>,
        since: Option<f64>,
        mask: &[u64],
    ) -> MetricSummaries {
        let TagSelection {
            tags: tag_ok,
            label_sets: labels_sel,
        } = tags;
        let data = &self.planner_data[p as usize];
        let from = since.unwrap_or(f64::NEG_INFINITY);
        let summaries: Vec<MetricSummary> = match plan {
            Plan::Blocks => data
                .by_value
                .par_iter()
                .map(|column| column.summary_since(since, &mut Vec::new()))
                .collect(),
            Plan::Scan => data
                .by_value
                .par_iter()
                .map(|column| {
                    // The thread's scratch, kept between queries: a column's worth of values
                    // zeroed afresh each time would cost as much as reading it.
                    SCRATCH.with(|scratch| {
                        let mut scratch = scratch.borrow_mut();
                        let k = column.select_into(mask, &mut scratch);
                        MetricSummary::from_sorted(&scratch[..k])
                    })
                })
                .collect(),
            Plan::Gather => {
                // Branch-free: which runs started since `since` and which metrics are
                // defined follow no pattern a branch predictor could learn.
                let room = s.bucket_runs as usize;
                let mut len = [0usize; 6];
                let mut gathered: [Vec<f64>; 6] = std::array::from_fn(|_| vec![0.0; room]);
                for &b in &s.buckets {
                    let b = &self.buckets[b as usize];
                    for ((&t, vs), &tag) in b.started.iter().zip(&b.values).zip(&b.tags) {
                        let keep = t >= from && tag_ok.is_none_or(|ok| ok[tag as usize]);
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
                gathered
                    .par_iter_mut()
                    .map(|values| summary_unsorted(values, &mut Vec::new()))
                    .collect()
            }
            // Read by `gather_runs`.
            Plan::Runs => vec![MetricSummary::from_sorted(&[]); 6],
            Plan::Labels => {
                let sets: Vec<&[ValueColumn; 6]> = data
                    .by_labels
                    .iter()
                    .filter(|(&set, _)| labels_sel.get(set as usize).copied().unwrap_or(false))
                    .map(|(_, columns)| columns)
                    .collect();
                (0..6)
                    .into_par_iter()
                    .map(|k| {
                        let columns: Vec<&ValueColumn> = sets.iter().map(|c| &c[k]).collect();
                        summary_of_columns(&columns, since, &mut Vec::new())
                    })
                    .collect()
            }
        };
        MetricSummaries::from_fn(|m| summaries[metric_index(m)])
    }

    /// For each planner read from its runs' rows ([`Plan::Runs`]), its selected values of the
    /// six metrics, from one walk of the set bits of `mask`, in run order.
    fn gather_runs(
        &self,
        mask: &[u64],
        plans: &[(u32, PlannerSelection, Plan)],
    ) -> Vec<Option<[Vec<f64>; 6]>> {
        let mut out: Vec<Option<[Vec<f64>; 6]>> = plans
            .iter()
            .map(|(_, s, plan)| {
                (*plan == Plan::Runs)
                    .then(|| std::array::from_fn(|_| Vec::with_capacity(s.runs as usize)))
            })
            .collect();
        if out.iter().all(Option::is_none) {
            return out;
        }
        // Planner id → its position in `plans`, if read this way.
        let mut slot = vec![usize::MAX; self.planners.len()];
        for (k, (p, _, plan)) in plans.iter().enumerate() {
            if *plan == Plan::Runs {
                slot[*p as usize] = k;
            }
        }
        for (w, &word) in mask.iter().enumerate() {
            let mut bits = word;
            while bits != 0 {
                let r = w * 64 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let b = self.run_bucket[r] as usize;
                let k = slot[self.buckets[b].planner as usize];
                let (Some(Some(values)), Some(row)) = (out.get_mut(k), self.rows.get(r)) else {
                    continue;
                };
                for (list, &v) in values.iter_mut().zip(&row.values[..6]) {
                    if v.is_finite() {
                        list.push(v);
                    }
                }
            }
        }
        out
    }

    /// Per bucket, whether the planner, map, robot and outcome filters of `filter` select it.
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
                let cell = &self.cells[b.cell as usize];
                planner_sel[b.planner as usize]
                    && map_sel[cell.map as usize]
                    && robot_sel[b.robot as usize]
                    && outcome_sel[outcome_index(b.outcome)]
            })
            .collect()
    }

    /// Per tag, whether the task and label filters of `filter` select it; `None` when they
    /// select every tag.
    fn select_tags(&self, filter: &StatsFilter) -> Option<Vec<bool>> {
        if filter.task.is_empty() && filter.labels.is_empty() {
            return None;
        }
        let task_sel = self.tasks.selected(filter.task.iter());
        let labels_sel = labels_selected(self.labelsets.names.iter(), filter);
        let ok: Vec<bool> = self
            .tags
            .names
            .iter()
            .map(|&(task, labels)| task_sel[task as usize] && labels_sel[labels as usize])
            .collect();
        (!ok.iter().all(|&ok| ok)).then_some(ok)
    }

    /// Per bucket, its runs in a selected bucket (`bucket_ok`) of a selected tag (`tag_ok`),
    /// counted by classes.
    fn count_in_classes(&self, bucket_ok: &[bool], tag_ok: &[bool]) -> Vec<u64> {
        let mut hits = vec![0u64; self.buckets.len()];
        for &(bucket, tag, runs) in &self.class_runs {
            if bucket_ok[bucket as usize] && tag_ok[tag as usize] {
                hits[bucket as usize] += runs;
            }
        }
        hits
    }

    /// Whether reading the selected tags' run lists costs less than the pass over every run.
    fn count_in_lists(&self, tag_ok: &[bool]) -> bool {
        let lens = tag_ok
            .iter()
            .zip(&self.tag_runs)
            .filter(|(&ok, _)| ok)
            .map(|(_, runs)| runs.len() as u64);
        cost::count_in_lists(lens, self.run_bucket.len() as u64)
    }

    /// The mask of the runs of the selected tags (`tag_ok`) in a selected bucket that started
    /// at or after `since`, and the count of such runs per bucket: the tags' run lists read.
    fn select_listed(
        &self,
        bucket_ok: &[bool],
        tag_ok: &[bool],
        since: f64,
    ) -> (Vec<u64>, Vec<u64>) {
        let n = self.run_bucket.len();
        let mut mask = vec![0u64; n.div_ceil(64)];
        let mut hits = vec![0u64; self.buckets.len()];
        for (runs, _) in self.tag_runs.iter().zip(tag_ok).filter(|(_, &ok)| ok) {
            for &r in runs {
                let i = r as usize;
                let b = self.run_bucket[i] as usize;
                let bit = u64::from(bucket_ok[b]) & u64::from(self.run_started[i] >= since);
                mask[i >> 6] |= bit << (i & 63);
                hits[b] += bit;
            }
        }
        (mask, hits)
    }

    /// Whether counting the runs started since `since` bucket by bucket costs less than the
    /// pass over every run (which makes the mask too); see [`cost`].
    fn count_in_buckets(&self, bucket_ok: &[bool]) -> bool {
        let buckets = bucket_ok.iter().filter(|&&ok| ok).count() as u64;
        cost::count_in_buckets(buckets, self.run_bucket.len() as u64)
    }

    /// Chooses how to read a planner's selected values: the selected label sets' columns
    /// when the filter selects label sets and nothing else of the planner; its columns'
    /// blocks when the categorical part of the filter selects every run of the planner;
    /// otherwise the cheaper of reading its columns through the mask and gathering its
    /// selected buckets, by the work each does (see [`cost`]). A test's forced plan is taken
    /// wherever it can read the selection.
    fn plan(
        &self,
        data: &PlannerData,
        s: &PlannerSelection,
        reads: Reads,
        have_mask: bool,
        total_selected: u64,
    ) -> Plan {
        #[cfg(test)]
        if let Some(forced) = self.force_plan {
            let fits = match forced {
                Plan::Labels => reads.labels_only,
                Plan::Blocks => reads.every_run,
                Plan::Scan | Plan::Gather | Plan::Runs => true,
            };
            if fits {
                return forced;
            }
        }
        if reads.labels_only {
            return Plan::Labels;
        }
        if reads.every_run {
            return Plan::Blocks;
        }
        let fleet = self.run_bucket.len() as u64;
        let mask_runs = if have_mask { 0 } else { fleet };
        let plan = cost::cheaper(
            data.runs,
            mask_runs,
            s.buckets.len() as u64,
            s.bucket_runs,
            s.runs,
        );
        let chosen = match plan {
            Plan::Gather => cost::gather(s.buckets.len() as u64, s.bucket_runs, s.runs),
            _ => cost::scan(data.runs, mask_runs),
        };
        if cost::runs(mask_runs, fleet, s.runs, total_selected) < chosen {
            Plan::Runs
        } else {
            plan
        }
    }

    /// The mask of runs in a selected bucket that started at or after `since`, and the count
    /// of such runs per bucket: one pass over the runs, in order.
    fn select_runs(
        &self,
        bucket_ok: &[bool],
        tag_ok: Option<&[bool]>,
        since: f64,
    ) -> (Vec<u64>, Vec<u64>) {
        let n = self.run_bucket.len();
        let mut mask = vec![0u64; n.div_ceil(64)];
        let mut hits = vec![0u64; self.buckets.len()];
        let runs = self.run_bucket.iter().zip(&self.run_started).enumerate();
        match tag_ok {
            None => {
                for (i, (&b, &t)) in runs {
                    // Branch-free, as in `ValueColumn::select_into`.
                    let bit = u64::from(bucket_ok[b as usize]) & u64::from(t >= since);
                    mask[i >> 6] |= bit << (i & 63);
                    hits[b as usize] += bit;
                }
            }
            Some(tag_ok) => {
                for ((i, (&b, &t)), &tag) in runs.zip(&self.run_tag) {
                    let bit = u64::from(bucket_ok[b as usize])
                        & u64::from(tag_ok[tag as usize])
                        & u64::from(t >= since);
                    mask[i >> 6] |= bit << (i & 63);
                    hits[b as usize] += bit;
                }
            }
        }
        (mask, hits)
    }
}

/// The work of each way of reading a query's selected runs, counted in *words*: one 8-byte
/// value read or written in order, which the processor streams in ahead of use. The weights
/// count what each loop touches, so they hold on any machine; the one hardware property is
/// [`MISS`](cost::MISS), the price of a read no prefetcher sees coming, which matters only
/// when buckets hold few runs each. Work both ways share (the two summary passes over each
/// selected value) is left out.
mod cost {
    use super::Plan;

    /// A read no prefetcher sees coming (the start of a bucket's arrays, somewhere in the
    /// heap), in words: the memory latency (about 100 ns) over the time one word streams in
    /// (0.3 to 1 ns) is 100 to 300 on current hardware; the upper end, since at 100k runs a
    /// bucket's arrays are rarely in cache.
    pub const MISS: u64 = 256;

    /// The pass over every run of the fleet that makes the mask, per run: its bucket and start
    /// time read; the bucket's flag, the bucket's count and the mask's word (small arrays,
    /// cache-resident) read or updated.
    pub const MASK_PER_RUN: u64 = 4;

    /// Counting a bucket's runs started since `since`: a binary search in its sorted start
    /// times, a miss away (its later probes, near the first and independent of the other
    /// buckets' searches, overlap with them).
    pub const COUNT_PER_BUCKET: u64 = MISS;

    /// Reading a planner's six columns through the mask, per run of the planner: per metric,
    /// the value, its run index (with the mask bit it looks up) and the branch-free write.
    pub const SCAN_PER_RUN: u64 = 6 * 3;

    /// Gathering, per selected bucket: its start times and its rows, each a miss away.
    pub const GATHER_PER_BUCKET: u64 = 2 * MISS;

    /// Gathering, per run of the selected buckets: its start time and its row of six values
    /// read, six values written (branch-free, selected or not).
    pub const GATHER_PER_RUN: u64 = 1 + 6 + 6;

    /// Gathering, per selected run: per metric, what the sorted column gives for free. Two
    /// quickselects, linear: about 2.4 k comparisons for the p95's order statistic near the
    /// top of k values, then 3.2 k for the median's among the 95% below it (Knuth's expected
    /// 2n + 2j ln(n/j) + 2(n - j) ln(n/(n - j)) for rank j of n), and about k for the passes
    /// over what they leave (minimum, maximum, the order statistics next to them): 7 words.
    pub const GATHER_PER_SELECTED: u64 = 6 * 7;

    /// Reading a run's row ([`super::RunRow`], 15 words) when the selected runs lie
    /// `fleet / selected` rows apart: the rows in between are skipped, a miss at most.
    pub const ROW: u64 = 15;

    /// Reading a run's bucket or start time out of order, at most: a miss, but one whose
    /// address is known ahead (a run list is read in order), so that several overlap.
    pub const FAR_READ: u64 = MISS / 4;

    /// Whether reading the run lists of `lens` runs (the selected tags') costs less than the
    /// pass over all `fleet` runs (with their tags). Per run listed: its index read in order,
    /// and its bucket and start time, `fleet / len` runs (as many words of start times) after
    /// the last one read, `FAR_READ` at most.
    pub fn count_in_lists(lens: impl Iterator<Item = u64>, fleet: u64) -> bool {
        let lists: u64 = lens
            .map(|len| {
                let apart = fleet / len.max(1);
                MISS + len * (1 + 2 * apart.clamp(1, FAR_READ))
            })
            .sum();
        lists <= (MASK_PER_RUN + 1) * fleet
    }

    /// Reading a planner's columns through the mask (made over `mask_runs` runs first).
    pub fn scan(planner_runs: u64, mask_runs: u64) -> u64 {
        SCAN_PER_RUN * planner_runs + MASK_PER_RUN * mask_runs
    }

    /// Gathering the selected buckets.
    pub fn gather(buckets: u64, bucket_runs: u64, selected: u64) -> u64 {
        GATHER_PER_BUCKET * buckets + GATHER_PER_RUN * bucket_runs + GATHER_PER_SELECTED * selected
    }

    /// Reading the rows of a planner's `selected` runs, `total` runs selected of `fleet`: the
    /// mask (made over `mask_runs` runs first) walked, a row read per selected run.
    pub fn runs(mask_runs: u64, fleet: u64, selected: u64, total: u64) -> u64 {
        let apart = fleet / total.max(1);
        MASK_PER_RUN * mask_runs
            + fleet / 64
            + selected * ((ROW * apart).min(MISS) + GATHER_PER_SELECTED)
    }

    /// Whether counting since `since` in the `buckets` selected buckets costs less than the
    /// pass over all `fleet` runs.
    pub fn count_in_buckets(buckets: u64, fleet: u64) -> bool {
        COUNT_PER_BUCKET * buckets <= MASK_PER_RUN * fleet
    }

    /// The cheaper way to read a planner of `planner_runs` runs, `selected` of them selected
    /// in `buckets` buckets holding `bucket_runs` runs, when the mask is still to be made over
    /// `mask_runs` runs (0 if it is made): through the mask, or gathering the buckets.
    pub fn cheaper(
        planner_runs: u64,
        mask_runs: u64,
        buckets: u64,
        bucket_runs: u64,
        selected: u64,
    ) -> Plan {
        if gather(buckets, bucket_runs, selected) <= scan(planner_runs, mask_runs) {
            Plan::Gather
        } else {
            Plan::Scan
        }
    }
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

/// Per label set, whether the label filters of `filter` select it: for each key filtered on,
/// the set has the key with one of the values.
pub(crate) fn labels_selected<'a>(
    sets: impl Iterator<Item = &'a BTreeMap<String, String>>,
    filter: &StatsFilter,
) -> Vec<bool> {
    sets.map(|set| {
        filter
            .labels
            .iter()
            .all(|(key, values)| set.get(key).is_some_and(|v| values.iter().any(|w| w == v)))
    })
    .collect()
}

pub(crate) fn outcome_index(outcome: Outcome) -> usize {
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
    use crate::stats::direct::FleetStatsOf;

    /// A small deterministic generator for the tests' data (Knuth's MMIX LCG): its successive
    /// 64-bit states.
    fn lcg(mut seed: u64) -> impl FnMut() -> u64 {
        move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            seed
        }
    }

    /// Efficiency is read on reached runs, safety on every run, by every path of the index
    /// (the per-planner columns, the cells of grouped answers, the rows) as by the direct
    /// computation; `runs=all` reads every run. Numbers by hand.
    #[test]
    fn efficiency_is_read_on_reached_runs_and_runs_all_reads_every_run() {
        use crate::stats::direct::GroupedStatsOf;
        use fleet_proto::groups::{GroupField, GroupedStats};
        use fleet_proto::metrics::{ExtraMetrics, Metrics};
        let run = |id: &str, outcome: Outcome, travel: f64, distance: f64, length: f64| {
            RunReport::builder("bot", id, "dwa")
                .map("office02")
                .task("office02/1")
                .outcome(outcome)
                .metrics(Metrics {
                    travel_time: Some(travel),
                    min_obstacle_distance: Some(distance),
                    ..Metrics::default()
                })
                .extra_metrics(ExtraMetrics {
                    path_length: Some(length),
                    barn_score: Some(0.5),
                    ..ExtraMetrics::default()
                })
                .build()
        };
        let reports = [
            run("r1", Outcome::Reached, 10.0, 0.5, 4.0),
            run("r2", Outcome::Reached, 20.0, 0.7, 6.0),
            run("r3", Outcome::Aborted, 3.0, 0.1, 1.0),
        ];
        let mut index = StatsIndex::new();
        for r in &reports {
            index.insert(r.clone());
        }
        let by_metric = StatsFilter::default();
        let all = StatsFilter {
            runs: RunsRead::All,
            ..StatsFilter::default()
        };
        let task = StatsFilter {
            task: vec!["office02/1".into()],
            ..StatsFilter::default()
        };
        for filter in [&by_metric, &task] {
            let s = index.query(filter);
            let dwa = s.planner("dwa").unwrap();
            assert_eq!(dwa.runs, 3);
            assert_eq!(
                (dwa.metrics.travel_time.n, dwa.metrics.travel_time.mean),
                (2, Some(15.0))
            );
            assert_eq!(dwa.metrics.min_obstacle_distance.n, 3);
            assert_eq!(dwa.metrics.min_obstacle_distance.min, Some(0.1));
            let direct = FleetStats::from_reports(filter, &reports);
            let d = direct.planner("dwa").unwrap();
            assert_eq!(dwa.outcomes, d.outcomes);
            for m in Metric::ALL {
                let (a, b) = (dwa.metrics.get(m), d.metrics.get(m));
                assert_eq!((a.n, a.min, a.median, a.max), (b.n, b.min, b.median, b.max));
                let close = |x: Option<f64>, y: Option<f64>| match (x, y) {
                    (Some(x), Some(y)) => (x - y).abs() <= 1e-12 * (1.0 + y.abs()),
                    (x, y) => x == y,
                };
                assert!(close(a.mean, b.mean) && close(a.std, b.std), "{m}");
            }
        }
        let s = index.query(&all);
        let dwa = s.planner("dwa").unwrap();
        assert_eq!(
            (dwa.metrics.travel_time.n, dwa.metrics.travel_time.mean),
            (3, Some(11.0))
        );
        assert_eq!(s.filters.runs, RunsRead::All);
        assert_eq!(index.snapshot().stats(&all), s);
        // Grouped: from the cells (by planner and map), from the rows (by task), directly.
        let snapshot = index.snapshot();
        for fields in [
            [GroupField::Planner, GroupField::Map],
            [GroupField::Task, GroupField::Planner],
        ] {
            for (filter, travel_n, length_mean) in [(&by_metric, 2, 5.0), (&all, 3, 11.0 / 3.0)] {
                let g = snapshot.grouped(filter, &fields).unwrap();
                assert_eq!(g, GroupedStats::from_reports(filter, &fields, &reports));
                let group = &g.groups[0];
                assert_eq!(group.metrics.travel_time.n, travel_n);
                let length = group.extra_metrics["path_length"];
                assert!((length.mean.unwrap() - length_mean).abs() < 1e-12);
                // The BARN score is read on every run.
                assert_eq!(group.extra_metrics["barn_score"].n, 3);
            }
        }
    }

    #[test]
    fn columns_stay_sorted_across_block_splits() {
        let mut c = ValueColumn::default();
        // A permutation of 0..10_000 in a scrambled order.
        for i in 0..10_000u32 {
            let v = ((i as u64 * 7919) % 10_000) as f64;
            c.insert(v, i, f64::from(i));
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

    /// The blocks' counts, sums and order statistics since a time give the summary of the
    /// values they select, over random columns of several blocks: uniform values, many ties,
    /// values far from zero with a small spread (where sums of squares cancel), and values
    /// that only grow (each a new maximum, deviations growing from the last block's shift);
    /// start times with repeats and NaNs.
    #[test]
    fn block_summaries_since_match_the_direct_computation() {
        let mut state = lcg(99);
        let mut next = move |n: u64| (state() >> 33) % n;
        for case in 0..4 {
            let mut column = ValueColumn::default();
            let mut entries = Vec::new();
            for i in 0..5000u32 {
                let v = match case {
                    0 => next(1 << 30) as f64 * 1e-6 - 300.0,
                    1 => next(20) as f64 * 0.5,
                    2 => 1e9 + next(1000) as f64 * 1e-3,
                    _ => f64::from(i) * 0.1,
                };
                let t = if next(100) == 0 {
                    f64::NAN
                } else {
                    next(1000) as f64
                };
                column.insert(v, i, t);
                entries.push((v, t));
            }
            assert!(column.blocks.len() > 4, "case {case}");
            for since in [
                None,
                Some(f64::NEG_INFINITY),
                Some(0.0),
                Some(0.5),
                Some(500.0),
                Some(998.0),
                Some(999.0),
                Some(1000.0),
                Some(f64::NAN),
            ] {
                let (got, want) = summary_since_checked(&column, &entries, since, case);
                let close = |x: Option<f64>, y: Option<f64>, tol: f64| match (x, y) {
                    (Some(x), Some(y)) => (x - y).abs() <= tol * y.abs() + 1e-12,
                    (x, y) => x == y,
                };
                assert!(
                    close(got.mean, want.mean, 1e-12),
                    "case {case} since {since:?}: {got:?} {want:?}"
                );
                assert!(
                    close(got.std, want.std, 1e-7),
                    "case {case} since {since:?}: {got:?} {want:?}"
                );
            }
        }
    }

    /// A column's start-time cuts stay those of its entries through inserts and block splits,
    /// whatever order the start times come in (at random, rising as a live fleet's, falling,
    /// few distinct ones, signed zeros and infinities); the first selected entry of each block
    /// found between two cuts is the one a search of the whole block finds, for a `since` at
    /// every cut, next to it, between cuts and past either end; and the cuts do their job, a
    /// `since` leaving few entries between them in a block.
    #[test]
    fn start_time_cuts_find_what_a_whole_search_finds() {
        let mut state = lcg(2026);
        let mut next = move |n: u64| (state() >> 33) % n;
        for case in 0..5 {
            let mut column = ValueColumn::default();
            let mut entries = Vec::new();
            let runs = 40_000u32;
            for i in 0..runs {
                let v = next(1 << 20) as f64 * 1e-3;
                let t = match case {
                    0 if next(100) == 0 => f64::NAN,
                    0 => next(1 << 30) as f64 * 1e-3,
                    1 => f64::from(i) + next(50) as f64 * 0.1,
                    2 => next(30) as f64,
                    3 => f64::from(runs - i),
                    _ => [-0.0, 0.0, f64::INFINITY, f64::NEG_INFINITY, 1.0][next(5) as usize],
                };
                column.insert(v, i, t);
                entries.push((v, t));
                if i == 10_000 || i == 25_000 {
                    column.cuts.check(&column.start_keys());
                }
            }
            column.cuts.check(&column.start_keys());
            let cuts = column.cuts.cuts().to_vec();
            match case {
                // Time ranges cut into about equal shares.
                0 | 1 | 3 => assert!((32..=128).contains(&cuts.len()), "case {case}: {cuts:?}"),
                // At most one cut between two of the distinct start times.
                2 => assert!((1..30).contains(&cuts.len()), "case {case}: {cuts:?}"),
                _ => assert!(cuts.len() <= 4, "case {case}: {cuts:?}"),
            }
            let mut sinces = vec![f64::NEG_INFINITY, f64::INFINITY, f64::NAN, -0.0, 0.0, 1e12];
            for &c in &cuts {
                sinces.extend([c, c.next_down(), c.next_up()]);
            }
            for _ in 0..20 {
                sinces.push(match case {
                    0 => next(1 << 30) as f64 * 1e-3,
                    2 => next(300) as f64 * 0.1,
                    _ => next(u64::from(runs)) as f64 + 0.5,
                });
            }
            let mut firsts = Vec::new();
            let mut whole = Vec::new();
            for since in sinces {
                column.firsts(Some(since), &mut firsts);
                whole.clear();
                firsts_since(&column.start_keys(), since, &mut whole);
                assert_eq!(firsts, whole, "case {case} since {since}");
                let counted: Vec<usize> = column
                    .blocks
                    .iter()
                    .map(|b| {
                        b.started
                            .iter()
                            .filter(|&&t| !selected_since(t, since))
                            .count()
                    })
                    .collect();
                assert_eq!(firsts, counted, "case {case} since {since}");
                if case != 0 || !since.is_finite() {
                    continue;
                }
                let c = column.cuts.bracket(since).unwrap_or(0);
                let between: usize = (0..column.blocks.len())
                    .map(|b| {
                        let (lo, hi) = column.cuts.range(c, b, column.blocks[b].len());
                        hi - lo
                    })
                    .sum();
                let per_block = between as f64 / column.blocks.len() as f64;
                assert!(
                    per_block <= 32.0,
                    "since {since}: {per_block} entries a block"
                );
            }
            let since = Some(cuts.get(cuts.len() / 2).copied().unwrap_or(1.0));
            summary_since_checked(&column, &entries, since, case);
        }
    }

    /// `column`'s summary of the entries started since `since` and the direct computation's
    /// over `entries` (value, start time), their count and order statistics asserted equal.
    fn summary_since_checked(
        column: &ValueColumn,
        entries: &[(f64, f64)],
        since: Option<f64>,
        case: usize,
    ) -> (MetricSummary, MetricSummary) {
        let want = MetricSummary::from_values(
            entries
                .iter()
                .filter(|(_, t)| since.is_none_or(|s| *t >= s))
                .map(|&(v, _)| v),
        );
        let got = column.summary_since(since, &mut Vec::new());
        assert_eq!(
            (got.n, got.min, got.median, got.p95, got.max),
            (want.n, want.min, want.median, want.p95, want.max),
            "case {case} since {since:?}"
        );
        (got, want)
    }

    /// The lockstep searches find what one search at a time finds, over arrays of any length
    /// (empty ones too, and groups of fewer than eight), with NaN start times first.
    #[test]
    fn lockstep_searches_match_partition_point() {
        let arrays: Vec<Vec<f64>> = (0..21)
            .map(|k| {
                let mut xs: Vec<f64> = (0..(k * 7) % 40)
                    .map(|i| {
                        start_key(if i % 11 == 3 {
                            f64::NAN
                        } else {
                            ((i * 13) % 17) as f64
                        })
                    })
                    .collect();
                xs.sort_by(f64::total_cmp);
                xs
            })
            .collect();
        let slices: Vec<&[f64]> = arrays.iter().map(|a| &a[..]).collect();
        for since in [f64::NEG_INFINITY, -1.0, 0.0, 5.0, 5.5, 16.0, 17.0, f64::NAN] {
            let mut got = Vec::new();
            firsts_since(&slices, since, &mut got);
            let want: Vec<usize> = arrays
                .iter()
                .map(|a| a.iter().filter(|&&x| !selected_since(x, since)).count())
                .collect();
            assert_eq!(got, want, "since {since}");
        }
    }

    /// The histogram selection gives the order statistics of the sorted values, exactly, and
    /// their moments, over sizes around where it starts and distributions that crowd one bin:
    /// uniform, ties, every value equal, two values, zeros of both signs with negatives, far
    /// outliers, and a heavy tail.
    #[test]
    fn histogram_selection_matches_the_sorted_values() {
        let mut state = lcg(7);
        let mut next = move || (state() >> 11) as f64 / (1u64 << 53) as f64;
        for case in 0..8 {
            for n in [HISTOGRAM_MIN - 1, HISTOGRAM_MIN, 1500, 20_000] {
                let values: Vec<f64> = (0..n)
                    .map(|i| {
                        let u = next();
                        match case {
                            0 => u * 70.0 + 20.0,
                            1 => (u * 12.0).floor() * 0.25,
                            2 => 3.5,
                            3 => [1.0, 2.0][i % 2],
                            4 => [-0.0, 0.0, -(u * 5.0), u][i % 4],
                            5 if i % 97 == 0 => [1e300, -1e3, 1e-300][i % 3],
                            5 => u,
                            6 => -u.ln() * 1e-3,
                            _ => (1.0 / (u + 1e-12)).powf(3.0),
                        }
                    })
                    .collect();
                let want = MetricSummary::from_values(values.iter().copied());
                let mut got_values = values.clone();
                let got = summary_unsorted(&mut got_values, &mut Vec::new());
                let bits = |x: Option<f64>| x.map(f64::to_bits);
                assert_eq!(
                    (
                        got.n,
                        bits(got.min),
                        bits(got.median),
                        bits(got.p95),
                        bits(got.max)
                    ),
                    (
                        want.n,
                        bits(want.min),
                        bits(want.median),
                        bits(want.p95),
                        bits(want.max)
                    ),
                    "case {case} n {n}"
                );
                let close = |x: Option<f64>, y: Option<f64>| match (x, y) {
                    (Some(x), Some(y)) => x == y || (x - y).abs() <= 1e-12 * y.abs(),
                    (x, y) => x == y,
                };
                assert!(close(got.mean, want.mean), "case {case} n {n}");
                assert!(close(got.std, want.std), "case {case} n {n}");
            }
        }
        for x in [0.0, -0.0, 1.5, -2.25, f64::MAX, f64::MIN, f64::MIN_POSITIVE] {
            assert_eq!(from_order_key(order_key(x)).to_bits(), x.to_bits());
        }
        assert!(order_key(-0.0) < order_key(0.0) && order_key(-1.0) < order_key(-0.5));
    }

    /// The choices at 100k runs (4 planners, 50 robots, 10 maps, 4 outcomes: 8 000 buckets,
    /// as in `benches/stats.rs`).
    #[test]
    fn the_cost_rule_picks_the_plan_that_does_less() {
        let fleet = 100_000;
        // robot=robot07: a planner's 500 runs in 40 buckets, against its whole 25k columns.
        assert_eq!(cost::cheaper(25_000, fleet, 40, 500, 500), Plan::Gather);
        // map=map3&outcome=reached: 2 000 runs in 50 buckets.
        assert_eq!(cost::cheaper(25_000, fleet, 50, 2_000, 2_000), Plan::Gather);
        // since (half): every bucket visited for half the runs, mask made or not.
        assert_eq!(cost::cheaper(25_000, 0, 2_000, 25_000, 12_500), Plan::Scan);
        assert_eq!(
            cost::cheaper(25_000, fleet, 2_000, 25_000, 12_500),
            Plan::Scan
        );
        // A thousand runs alone in their buckets: gathering costs a miss each, cheaper than
        // making the mask, dearer than reading through a mask already made.
        assert_eq!(
            cost::cheaper(25_000, fleet, 1_000, 1_000, 1_000),
            Plan::Gather
        );
        assert_eq!(cost::cheaper(25_000, 0, 1_000, 1_000, 1_000), Plan::Scan);
        // Counting since `since`: in the buckets of one robot; by the pass over the runs for
        // every bucket, or for one planner's 2 000.
        assert!(cost::count_in_buckets(160, fleet));
        assert!(!cost::count_in_buckets(8_000, fleet));
        assert!(!cost::count_in_buckets(2_000, fleet));
        // At 1M runs (the same 8 000 buckets, of 125 runs each), the searches in every
        // bucket cost less.
        assert!(cost::count_in_buckets(8_000, 10 * fleet));
    }

    /// Every way of reading a planner gives the statistics of the direct computation.
    #[test]
    fn every_plan_matches_the_direct_computation() {
        use fleet_proto::metrics::Metrics;
        let mut state = lcg(12345);
        let mut next = move |n: u64| (state() >> 33) % n;
        let mut reports = Vec::new();
        for i in 0..600 {
            let v = |x: u64| (x != 0).then_some(x as f64 * 0.25);
            // In the order the generator has always drawn them.
            let robot = format!("r{}", next(5));
            let planner = ["dwa", "teb", "apf"][next(3) as usize];
            let map = [None, Some("a"), Some("b")][next(3) as usize];
            let outcome = Outcome::ALL[next(4) as usize];
            let started_at = next(50) as f64;
            let metrics = Metrics {
                min_obstacle_distance: v(next(40)),
                time_in_danger: v(next(40)),
                travel_time: v(next(400)),
                mean_planning_time: v(next(4)),
                path_smoothness: Some(next(1000) as f64 * 1e-3),
                velocity_smoothness: Some(-(next(9) as f64)),
            };
            let mut report = RunReport::builder(robot, format!("run{i}"), planner)
                .outcome(outcome)
                .times(started_at, 0.0)
                .metrics(metrics)
                .build();
            report.map = map.map(str::to_owned);
            // Tasks and labels from the run's number (the generator's draws stay as they were).
            if i % 5 != 0 {
                report.task = Some(format!("t{}", i % 4));
            }
            if i % 3 != 0 {
                let stack = ["humble", "jazzy"][i % 2];
                report.labels.insert("stack".into(), stack.into());
            }
            reports.push(report);
        }
        let filters = [
            "",
            "planner=dwa",
            "robot=r1,r3",
            "map=a&outcome=reached,timeout",
            "since=25",
            // `since` with planner and outcome filters alone: each planner's runs of an
            // outcome counted in their sorted start times.
            "since=49&outcome=collided,aborted",
            "planner=dwa,apf&since=12",
            "since=50",
            "since=49&robot=r0",
            "planner=teb,apf&map=b&since=10",
            "task=t1",
            "task=t0,unknown&planner=dwa",
            "label.stack=jazzy",
            "label.stack=humble&since=20&robot=r2",
            "task=t2&label.stack=humble,jazzy&outcome=reached",
            "task=nothing",
            // Label filters alone (and with a planner or `since`): the label sets' columns.
            "label.stack=humble,jazzy",
            "label.stack=jazzy&since=20",
            "label.stack=humble&planner=dwa",
            "label.stack=nothing",
        ];
        for plan in [
            None,
            Some(Plan::Blocks),
            Some(Plan::Scan),
            Some(Plan::Gather),
            Some(Plan::Runs),
            Some(Plan::Labels),
        ] {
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

    /// Sorted start times in shared blocks count what `since` selects across block splits
    /// (NaNs never selected), and a clone taken before more inserts (a snapshot's) keeps what
    /// it held while the original's shared blocks are copied on write.
    #[test]
    fn time_columns_count_since_across_blocks_and_clones() {
        let mut state = lcg(3);
        let mut next = move |n: u64| (state() >> 33) % n;
        let mut column = TimeColumn::default();
        let mut times = Vec::new();
        for _ in 0..5000 {
            let t = if next(50) == 0 {
                f64::NAN
            } else {
                next(2000) as f64 * 0.5
            };
            column.insert(t);
            times.push(t);
        }
        assert!(column.blocks.len() > 4 && column.single().is_none());
        let before = column.clone();
        let kept = times.clone();
        for _ in 0..3000 {
            let t = next(2000) as f64 * 0.5;
            column.insert(t);
            times.push(t);
        }
        assert!(Arc::ptr_eq(&before.blocks[0], &before.clone().blocks[0]));
        for since in [f64::NEG_INFINITY, 0.0, 0.25, 500.0, 999.5, 1000.0, f64::NAN] {
            let count = |ts: &[f64]| ts.iter().filter(|&&t| selected_since(t, since)).count();
            assert_eq!(column.count_since(since), count(&times), "since {since}");
            assert_eq!(before.count_since(since), count(&kept), "since {since}");
        }
        assert_eq!((before.len, column.len), (5000, 8000));
    }

    /// The summary of several columns (a group of cells) is the direct computation's: up to
    /// `COPY_MAX` values copied out, to the last bit; beyond, by the bisection of order keys (without
    /// `since`) or the histogram selection (with it), order statistics exactly and moments to
    /// rounding; one column by its blocks. Values with ties, negative values and zeros of both
    /// signs, start times with NaNs; columns cloned before more inserts keep their values.
    #[test]
    fn column_groups_match_the_direct_computation() {
        let mut state = lcg(41);
        let mut next = move |n: u64| (state() >> 33) % n;
        for case in 0..3 {
            let mut columns: Vec<ValueColumn> = vec![ValueColumn::default(); 4];
            let mut entries: Vec<Vec<(f64, f64)>> = vec![Vec::new(); 4];
            let mut snapshot = None;
            for i in 0..24_000u32 {
                let c = next(4) as usize;
                let v = match case {
                    0 => next(1 << 20) as f64 * 1e-3 - 100.0,
                    1 => [-0.0, 0.0, 1.0, 2.5][next(4) as usize] * (c as f64 + 1.0),
                    _ => 1e6 + next(5000) as f64 * 1e-3,
                };
                let t = if next(97) == 0 {
                    f64::NAN
                } else {
                    next(100) as f64
                };
                columns[c].insert(v, i, t);
                entries[c].push((v, t));
                if i == 14_000 {
                    snapshot = Some((columns.clone(), entries.clone()));
                }
            }
            let Some(snapshot) = snapshot else {
                unreachable!("taken at 14 000")
            };
            for (columns, entries) in [(columns, entries), snapshot] {
                for chosen in [&[0usize][..], &[1, 3], &[0, 1, 2, 3], &[2]] {
                    for since in [None, Some(0.0), Some(50.0), Some(99.0), Some(100.0)] {
                        let values = chosen.iter().flat_map(|&c| {
                            entries[c]
                                .iter()
                                .filter(|(_, t)| since.is_none_or(|s| *t >= s))
                                .map(|&(v, _)| v)
                        });
                        let want = MetricSummary::from_values(values);
                        let cols: Vec<&ValueColumn> = chosen.iter().map(|&c| &columns[c]).collect();
                        let got = summary_of_columns(&cols, since, &mut Vec::new());
                        let bits = |x: Option<f64>| x.map(f64::to_bits);
                        let what = format!("case {case} columns {chosen:?} since {since:?}");
                        assert_eq!(
                            (got.n, bits(got.min), bits(got.median), bits(got.p95)),
                            (want.n, bits(want.min), bits(want.median), bits(want.p95)),
                            "{what}"
                        );
                        assert_eq!(bits(got.max), bits(want.max), "{what}");
                        let stored: usize = chosen.iter().map(|&c| entries[c].len()).sum();
                        let copied = stored <= COPY_MAX || (chosen.len() > 1 && since.is_some());
                        if copied && want.n as usize <= COPY_MAX {
                            assert_eq!(got, want, "{what}");
                        }
                        let close = |x: Option<f64>, y: Option<f64>| match (x, y) {
                            (Some(x), Some(y)) => (x - y).abs() <= 1e-9 * (1.0 + y.abs()),
                            (x, y) => x == y,
                        };
                        assert!(close(got.mean, want.mean), "{what}: {got:?} {want:?}");
                        assert!(close(got.std, want.std), "{what}: {got:?} {want:?}");
                    }
                }
            }
        }
    }

    /// Task and label filters select the same runs whether the tags' run lists are read or
    /// every run is passed over.
    #[test]
    fn tag_lists_and_the_pass_select_the_same_runs() {
        let mut state = lcg(77);
        let mut next = move |n: u64| (state() >> 33) % n;
        let mut index = StatsIndex::new();
        for i in 0..3000 {
            let mut b = RunReport::builder(format!("r{}", next(7)), format!("run{i}"), "dwa")
                .outcome(Outcome::ALL[next(4) as usize])
                .times(next(30) as f64, 0.0);
            if next(5) != 0 {
                b = b.task(format!("t{}", next(9)));
            }
            if next(3) != 0 {
                b = b.label("stack", ["humble", "jazzy"][next(2) as usize]);
            }
            if next(4) == 0 {
                b = b.label("site", "lab");
            }
            index.insert(b.build());
        }
        for q in [
            "task=t1",
            "task=t2,t5,unknown&since=10",
            "label.stack=jazzy",
            "label.stack=humble&label.site=lab&robot=r3",
            "task=t4&label.stack=jazzy,humble&outcome=reached&since=29",
            "task=none",
        ] {
            let pairs = q.split('&').filter_map(|p| p.split_once('='));
            let f = StatsFilter::from_query(pairs).unwrap();
            let bucket_ok = index.select_buckets(&f);
            let Some(tag_ok) = index.select_tags(&f) else {
                panic!("{q} filters on tags")
            };
            let from = f.since.unwrap_or(f64::NEG_INFINITY);
            let listed = index.select_listed(&bucket_ok, &tag_ok, from);
            let passed = index.select_runs(&bucket_ok, Some(&tag_ok), from);
            assert!(listed == passed, "{q}");
            let want = index.reports().filter(|r| f.matches(r)).count() as u64;
            assert_eq!(listed.1.iter().sum::<u64>(), want, "{q}");
        }
    }
}
