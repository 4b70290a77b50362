//! # fleet-aggregator
//!
//! Collects the run reports of a whole fleet over Zenoh, archives every evaluation session to
//! MCAP and answers per-planner statistics. Not built yet: this crate holds its place in the
//! workspace until the aggregator lands.
