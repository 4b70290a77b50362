//! Summary statistics over many runs: what the fleet statistics report for each metric and
//! for the success rate.
//!
//! Conventions (fixed here, so that every consumer computes the same numbers):
//! - `std` is the sample standard deviation (divisor `n - 1`); absent for `n < 2`.
//! - `median` and `p95` interpolate linearly between order statistics (Hyndman & Fan type 7,
//!   the default of NumPy and R).
//! - `ci95` is the Student-t 95% interval of the mean, `mean ± t(0.975, n-1) · std / √n`;
//!   absent for `n < 2`.
//! - The success rate's interval is the Wilson score interval at 95%.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};

/// The two-sided 95% quantile of the standard normal distribution.
const Z_95: f64 = 1.959_963_984_540_054;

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
    /// Summarises `values`. Non-finite values are not statistics of anything: they are left
    /// out, as absent metrics are (the metrics engine never produces them).
    pub fn from_values(values: impl IntoIterator<Item = f64>) -> MetricSummary {
        let mut sorted: Vec<f64> = values.into_iter().filter(|v| v.is_finite()).collect();
        sorted.sort_by(f64::total_cmp);
        MetricSummary::from_sorted(&sorted)
    }

    /// Summarises finite values already sorted in increasing order.
    pub fn from_sorted(sorted: &[f64]) -> MetricSummary {
        debug_assert!(sorted.windows(2).all(|w| w[0] <= w[1]));
        let n = sorted.len();
        if n == 0 {
            return MetricSummary {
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
        // Welford's update: stable where the naive sum of squares cancels.
        let (mut mean, mut m2) = (0.0_f64, 0.0_f64);
        for (k, &x) in sorted.iter().enumerate() {
            let delta = x - mean;
            mean += delta / (k + 1) as f64;
            m2 += delta * (x - mean);
        }
        let std = (n >= 2).then(|| (m2 / (n - 1) as f64).sqrt());
        let ci95 = std.map(|s| {
            let half = student_t_975(n as u64 - 1) * s / (n as f64).sqrt();
            [mean - half, mean + half]
        });
        MetricSummary {
            n: n as u64,
            mean: Some(mean),
            std,
            min: Some(sorted[0]),
            median: Some(quantile_sorted(sorted, 0.5)),
            p95: Some(quantile_sorted(sorted, 0.95)),
            max: Some(sorted[n - 1]),
            ci95,
        }
    }
}

/// The `p`-quantile of non-empty sorted values, interpolating linearly between order
/// statistics (type 7).
pub fn quantile_sorted(sorted: &[f64], p: f64) -> f64 {
    assert!(!sorted.is_empty(), "quantile of no values");
    let h = (sorted.len() - 1) as f64 * p.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// The 0.975 quantile of Student's t distribution with `dof` degrees of freedom (`dof >= 1`).
pub fn student_t_975(dof: u64) -> f64 {
    match StudentsT::new(0.0, 1.0, dof.max(1) as f64) {
        Ok(t) => t.inverse_cdf(0.975),
        // Unreachable for dof >= 1; the normal quantile is the limit.
        Err(_) => Z_95,
    }
}

/// The Wilson score 95% interval of a proportion `successes / trials`; `None` for no trial.
pub fn wilson_ci95(successes: u64, trials: u64) -> Option<[f64; 2]> {
    if trials == 0 {
        return None;
    }
    let n = trials as f64;
    let p = successes.min(trials) as f64 / n;
    let z2 = Z_95 * Z_95;
    let denom = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / denom;
    let half = Z_95 * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / denom;
    Some([(centre - half).max(0.0), (centre + half).min(1.0)])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn summary_of_five_values_by_hand() {
        // values 1 2 3 4 10: mean 4, deviations -3 -2 -1 0 6, squares 9 4 1 0 36 = 50,
        // variance 50/4 = 12.5, std 3.5355339.
        // median: h = 4*0.5 = 2 -> 3. p95: h = 4*0.95 = 3.8 -> 4 + 0.8*(10-4) = 8.8.
        // t(0.975, 4) = 2.7764451; half = 2.7764451 * 3.5355339 / sqrt(5) = 4.3899452.
        let s = MetricSummary::from_values([10.0, 2.0, 4.0, 1.0, 3.0]);
        assert_eq!(s.n, 5);
        assert_eq!(s.mean, Some(4.0));
        assert!(close(s.std.unwrap(), 3.535_533_9, 1e-6));
        assert_eq!(s.min, Some(1.0));
        assert_eq!(s.median, Some(3.0));
        assert!(close(s.p95.unwrap(), 8.8, 1e-12));
        assert_eq!(s.max, Some(10.0));
        let [lo, hi] = s.ci95.unwrap();
        assert!(close(lo, 4.0 - 4.389_945_2, 1e-6), "{lo}");
        assert!(close(hi, 4.0 + 4.389_945_2, 1e-6), "{hi}");
    }

    #[test]
    fn one_value_has_no_spread_and_none_has_nothing() {
        let s = MetricSummary::from_values([2.5]);
        assert_eq!(
            (s.n, s.mean, s.median, s.p95),
            (1, Some(2.5), Some(2.5), Some(2.5))
        );
        assert_eq!((s.std, s.ci95), (None, None));
        let s = MetricSummary::from_values([f64::NAN]);
        assert_eq!((s.n, s.mean, s.min), (0, None, None));
    }

    #[test]
    fn student_t_quantiles_match_the_tables() {
        // Standard table values of t(0.975, dof).
        for (dof, t) in [
            (1, 12.706_204_7),
            (2, 4.302_652_7),
            (10, 2.228_138_9),
            (30, 2.042_272_5),
        ] {
            assert!(close(student_t_975(dof), t, 1e-6), "dof {dof}");
        }
    }

    #[test]
    fn wilson_interval_by_hand() {
        // 10 of 12: p = 0.8333, z^2 = 3.8414588; denom = 1 + 3.8414588/12 = 1.3201216;
        // centre = (0.8333333 + 0.1600608) / 1.3201216 = 0.7524392;
        // half = 1.959964 * sqrt(0.8333*0.1667/12 + 3.8414588/576) / 1.3201216
        //      = 1.959964 * sqrt(0.0115741 + 0.0066692) / 1.3201216 = 0.2005216.
        let [lo, hi] = wilson_ci95(10, 12).unwrap();
        assert!(
            close(lo, 0.552, 5e-4) && close(hi, 0.953, 5e-4),
            "{lo} {hi}"
        );
        assert_eq!(wilson_ci95(0, 0), None);
        let [lo, hi] = wilson_ci95(0, 5).unwrap();
        assert!(lo == 0.0 && hi > 0.0 && hi < 1.0);
    }
}
