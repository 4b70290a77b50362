//! The paired comparison of planners: `fleet_core::stats::compare`, the one statistics
//! engine's, under the name the aggregator's clients know it by (its wire types are
//! `fleet_proto::compare`'s).

pub use fleet_core::stats::compare::*;
