//! The one statistics engine: every number of the fleet statistics (per planner, grouped,
//! filtered on any field, merged from several aggregators, computed offline from an archive)
//! comes from here.
//!
//! - [`summary`]: the summary of one metric (mean, std, median, p95, Student-t interval) and
//!   the success rate's Wilson interval, in three forms with the same numbers.
//! - [`index`]: the statistics index, kept up to date as runs arrive: each run counted once,
//!   the statistics of any filter (planner, map, robot, outcome, since, task, labels) from
//!   in-memory columns and buckets.
//! - `cuts`: the start-time cuts of the index's columns, where a `since` falls in each block.
//! - [`snapshot`]: a snapshot of the index, taken in microseconds, and what is computed from
//!   it once the index's lock is released: grouped statistics, the runs of comparisons and
//!   listings.
//! - [`compare`]: the paired comparison of planners (pairing on task and seed, bootstrap
//!   interval of the median difference, Wilcoxon, McNemar, Holm).
//! - [`log`]: the append-only logs whose snapshots share their sealed segments.
//! - [`direct`]: the same statistics computed directly from reports (the reference, and what
//!   small run sets use).
//!
//! The wire types (`FleetStats`, `GroupedStats`, `MetricSummary`, the filters and their
//! parsers) are `fleet_proto`'s; this module computes them.

pub mod compare;
mod cuts;
pub mod direct;
pub mod index;
pub mod log;
pub mod snapshot;
pub mod summary;

pub use direct::{FleetStatsOf, GroupedStatsOf};
pub use index::StatsIndex;
pub use snapshot::IndexSnapshot;
pub use summary::{quantile_sorted, student_t_975, success_rate, wilson_ci95, Summarize};
