//! # fleet-aggregator
//!
//! Collects the run reports of a whole fleet over Zenoh, archives every evaluation session to
//! MCAP and answers per-planner statistics.
//!
//! The core is sans-IO or plain files, tested and benchmarked without a network:
//!
//! - [`intake`]: what to do with each report and batch of live records, decided on plain
//!   values: decoding and checking, each run counted once, acknowledgements only after
//!   durability, runs the archive could not take, lost batches, the collector's counters.
//! - [`stats`], [`compare`]: the statistics engine's index and paired comparison
//!   (`fleet_core::stats`), under the names the aggregator's clients know them by; queries
//!   at 1M runs in fleet-core's `benches/stats.rs`.
//! - [`archive`]: the MCAP archive of evaluation sessions: a writer on its own thread behind
//!   a bounded queue (measured back-pressure, reports acknowledged once on disk), rotation,
//!   recovery of files a crash left unfinished, and reading archives back.
//! - [`table`]: statistics printed as a table, Markdown, CSV or JSON.
//! - [`verdict`]: a comparison's verdict in words (better, worse, no difference shown, too
//!   few pairs), for the terminal and the HTML report.
//! - [`maps`]: a folder of maps looked up by the names runs carry (plain names only).
//! - [`export`]: archived runs and live records as CSV or JSON Lines for analysis tools.
//! - [`parquet`]: the same rows as typed Parquet, one file or a Hive-partitioned folder.
//! - [`html`]: the HTML report, one self-contained file.
//! - [`resync`]: when to ask the agents' spools again.
//! - [`matching`]: the values of a filter or a baseline that match no run, with the values
//!   there are (a typo is a warning, not a silent empty answer).
//!
//! At the Zenoh edge:
//!
//! - [`collect`]: subscriptions into the intake and its actions performed (archive,
//!   acknowledgements), spools caught up with, robots followed, statistics, runs and status
//!   served.
//! - [`client`]: fleet statistics for any Rust client: the query of one or several
//!   aggregators, and the merge of several aggregators' runs (which needs no network).

pub mod archive;
pub mod client;
pub mod collect;
pub mod compare;
pub mod export;
pub mod html;
pub mod intake;
pub mod maps;
pub mod matching;
pub mod parquet;
pub mod resync;
pub mod stats;
pub mod table;
#[cfg(test)]
pub(crate) mod testutil;
pub mod verdict;
