//! # fleet-aggregator
//!
//! Collects the run reports of a whole fleet over Zenoh, archives every evaluation session to
//! MCAP and answers per-planner statistics.
//!
//! The core is sans-IO or plain files, tested and benchmarked without a network:
//!
//! - [`stats`]: the statistics index. Every run counted once by `(robot, run_id)`, the
//!   [`fleet_proto::stats::FleetStats`] of any filter in milliseconds at 100k runs.
//! - [`archive`]: the MCAP archive of evaluation sessions: a writer on its own thread behind
//!   a bounded queue (measured back-pressure, reports acknowledged once on disk), rotation,
//!   recovery of files a crash left unfinished, and reading archives back.
//! - [`collect`]: the Zenoh edge: reports and live records in, acknowledgements out, spools
//!   caught up with, statistics and runs served.

pub mod archive;
pub mod client;
pub mod collect;
pub mod intake;
pub mod stats;
pub mod table;
