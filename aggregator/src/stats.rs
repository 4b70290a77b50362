//! The statistics index of the aggregator: `fleet_core::stats::index`, the one statistics
//! engine's index, under the name the aggregator's clients know it by.

pub use fleet_core::stats::index::*;
