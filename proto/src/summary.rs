//! The summary of one metric over many runs, as the fleet statistics carry it.
//!
//! Conventions (the numbers are computed by `fleet_core::stats`, the one statistics engine):
//! - `std` is the sample standard deviation (divisor `n - 1`); absent for `n < 2`.
//! - `median` and `p95` interpolate linearly between order statistics (Hyndman & Fan type 7,
//!   the default of NumPy and R).
//! - `ci95` is the Student-t 95% interval of the mean, `mean ± t(0.975, n-1) · std / √n`;
//!   absent for `n < 2`.
//! - The success rate's interval is the Wilson score interval at 95%.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Summary of one metric over the runs where it is defined.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MetricSummary {
    /// Number of runs where the metric is defined.
    pub n: u64,
    pub mean: Option<f64>,
    pub std: Option<f64>,
    pub min: Option<f64>,
    pub median: Option<f64>,
    pub p95: Option<f64>,
    pub max: Option<f64>,
    /// Student-t 95% interval of the mean.
    pub ci95: Option<[f64; 2]>,
}

impl MetricSummary {
    /// The summary of no value.
    pub const EMPTY: MetricSummary = MetricSummary {
        n: 0,
        mean: None,
        std: None,
        min: None,
        median: None,
        p95: None,
        max: None,
        ci95: None,
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_empty_summary_is_all_null() {
        let json = serde_json::to_string(&MetricSummary::EMPTY).unwrap();
        assert_eq!(
            json,
            r#"{"n":0,"mean":null,"std":null,"min":null,"median":null,"p95":null,"max":null,"ci95":null}"#
        );
    }
}
