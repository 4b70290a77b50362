//! Summary statistics over many runs: the numbers of a [`MetricSummary`] and of the success
//! rate, for every consumer (the statistics index, grouped statistics, the direct
//! computation from reports, the agent's `evaluate` summary).
//!
//! Conventions (fixed here, so that every consumer computes the same numbers):
//! - `std` is the sample standard deviation (divisor `n - 1`); absent for `n < 2`.
//! - `median` and `p95` interpolate linearly between order statistics (Hyndman & Fan type 7,
//!   the default of NumPy and R).
//! - `ci95` is the Student-t 95% interval of the mean, `mean ± t(0.975, n-1) · std / √n`;
//!   absent for `n < 2`.
//! - The success rate's interval is the Wilson score interval at 95%.
//!
//! One implementation serves every consumer, in three forms with the same numbers
//! ([`Summarize`], implemented for [`MetricSummary`]): `from_sorted` (one sorted slice),
//! `from_sorted_chunks` (sorted values given as consecutive slices, such as the blocks of an
//! index's column) and `from_unsorted` (values in any order, order statistics by
//! quickselect). `n`, `min`, `median`, `p95` and `max` are the same numbers in all three (each
//! quantile is [`quantile_sorted`] of the two order statistics around it); the mean and the
//! variance come from the corrected two-pass algorithm (the sum, then the sums of the
//! deviations from that mean and of their squares, four lanes at a time): as stable as
//! Welford's update and about ten times faster, since no division sits in the loop. The forms
//! agree on them to floating-point rounding (the sums run in another order).

use fleet_proto::stats::OutcomeCounts;
pub use fleet_proto::summary::MetricSummary;
use statrs::distribution::{ContinuousCDF, StudentsT};

/// The two-sided 95% quantile of the standard normal distribution.
const Z_95: f64 = 1.959_963_984_540_054;

/// The summary computations of a [`MetricSummary`]: `MetricSummary::from_values(..)` with
/// this trait in scope.
pub trait Summarize: Sized {
    /// Summarises `values`. Non-finite values are not statistics of anything: they are left
    /// out, as absent metrics are (the metrics engine never produces them).
    fn from_values(values: impl IntoIterator<Item = f64>) -> Self;
    /// Summarises finite values already sorted in increasing order.
    fn from_sorted(sorted: &[f64]) -> Self;
    /// Summarises finite values sorted in increasing order and given as consecutive slices
    /// (the blocks of a column, say): the summary of their concatenation, without copying it.
    fn from_sorted_chunks(chunks: &[&[f64]]) -> Self;
    /// Summarises finite values in any order: the numbers of `from_sorted` of the sorted
    /// values, without sorting them (see the impl). `values` is left reordered.
    fn from_unsorted(values: &mut [f64]) -> Self;
    /// Summarises finite values in any order whose order statistics `[min, median, p95, max]`
    /// the caller has found (by a selection of its own): the mean and the variance as every
    /// form computes them.
    fn with_order_statistics(values: &[f64], order: [f64; 4]) -> Self;
    /// The summary of `n > 0` finite values from their order statistics
    /// `[min, median, p95, max]`, their mean and the sum of their squared deviations from the
    /// mean (`m2`), however these were computed (a statistics index combines them from parts,
    /// say): the mean clamped to `[min, max]`, `std` and `ci95` by the conventions above.
    fn from_moments(n: u64, mean: f64, m2: f64, order: [f64; 4]) -> Self;
}

impl Summarize for MetricSummary {
    /// Summarises `values`. Non-finite values are not statistics of anything: they are left
    /// out, as absent metrics are (the metrics engine never produces them).
    fn from_values(values: impl IntoIterator<Item = f64>) -> MetricSummary {
        let mut sorted: Vec<f64> = values.into_iter().filter(|v| v.is_finite()).collect();
        sorted.sort_by(f64::total_cmp);
        MetricSummary::from_sorted(&sorted)
    }

    /// Summarises finite values already sorted in increasing order.
    fn from_sorted(sorted: &[f64]) -> MetricSummary {
        MetricSummary::from_sorted_chunks(&[sorted])
    }

    /// Summarises finite values sorted in increasing order and given as consecutive slices
    /// (the blocks of a column, say): the summary of their concatenation, without copying it.
    fn from_sorted_chunks(chunks: &[&[f64]]) -> MetricSummary {
        let n: usize = chunks.iter().map(|c| c.len()).sum();
        let first = chunks.iter().find_map(|c| c.first());
        let last = chunks.iter().rev().find_map(|c| c.last());
        let (Some(&min), Some(&max)) = (first, last) else {
            return MetricSummary::EMPTY;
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

    /// Summarises finite values in any order: the numbers of [`MetricSummary::from_sorted`]
    /// of the sorted values, without sorting them. The order statistics come from two
    /// quickselects (`select_nth_unstable_by`, O(n) each: the p95's lower order statistic,
    /// then the median's among the values below it) and linear passes over the parts those
    /// leave; they are exactly those of the sorted values. `values` is left reordered.
    fn from_unsorted(values: &mut [f64]) -> MetricSummary {
        let n = values.len();
        if n == 0 {
            return MetricSummary::EMPTY;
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

    /// Summarises finite values in any order whose order statistics `[min, median, p95, max]`
    /// the caller has found (by a selection of its own): the mean and the variance as every
    /// form computes them.
    fn with_order_statistics(values: &[f64], order: [f64; 4]) -> MetricSummary {
        if values.is_empty() {
            return MetricSummary::EMPTY;
        }
        summary(&[values], values.len(), order)
    }

    fn from_moments(n: u64, mean: f64, m2: f64, order: [f64; 4]) -> MetricSummary {
        moments_summary(n, mean, m2, order)
    }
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
    moments_summary(
        n as u64,
        mean0 + dev / nf,
        sq - dev * dev / nf,
        [min, median, p95, max],
    )
}

/// The summary of `n > 0` finite values from their order statistics `[min, median, p95, max]`,
/// their mean and the sum of their squared deviations from the mean (`m2`): see
/// [`Summarize::from_moments`].
fn moments_summary(n: u64, mean: f64, m2: f64, [min, median, p95, max]: [f64; 4]) -> MetricSummary {
    if n == 0 {
        return MetricSummary::EMPTY;
    }
    let nf = n as f64;
    // Finite inputs give finite outputs or undefined ones, never NaN or infinity: a sum that
    // overflowed leaves the mean (and what follows from it) undefined, a sum of squares that
    // overflowed (finite values beyond 1e154) the std and the interval.
    let mean = mean.is_finite().then(|| mean.clamp(min, max));
    let std = mean
        .filter(|_| n >= 2 && m2.is_finite())
        .map(|_| (m2.max(0.0) / (nf - 1.0)).sqrt())
        .filter(|s| s.is_finite());
    let ci95 = mean.zip(std).and_then(|(mean, s)| {
        let half = student_t_975(n - 1) * s / nf.sqrt();
        let ci = [mean - half, mean + half];
        ci.iter().all(|b| b.is_finite()).then_some(ci)
    });
    MetricSummary {
        n,
        mean,
        std,
        min: Some(min),
        median: Some(median),
        p95: Some(p95),
        max: Some(max),
        ci95,
    }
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
/// [`quantile_sorted`]).
pub fn type7_positions(n: usize, p: f64) -> (usize, usize, f64) {
    let h = (n - 1) as f64 * p.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    (lo, (lo + 1).min(n - 1), h - lo as f64)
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

/// The `p`-quantile of non-empty sorted values, interpolating linearly between order
/// statistics (type 7).
pub fn quantile_sorted(sorted: &[f64], p: f64) -> f64 {
    assert!(!sorted.is_empty(), "quantile of no values");
    let h = (sorted.len() - 1) as f64 * p.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// From this many degrees of freedom on, [`student_t_975`] sums the Cornish-Fisher expansion
/// instead of inverting the distribution function: within 4e-16 of the quantile there, and
/// a thousand times faster (a grouped answer takes one per group and metric).
const T_EXPANSION_DOF: u64 = 1000;

/// The 0.975 quantile of Student's t distribution with `dof` degrees of freedom (`dof >= 1`).
pub fn student_t_975(dof: u64) -> f64 {
    if dof >= T_EXPANSION_DOF {
        // The quantile's expansion about the normal's in powers of 1/dof, four terms
        // (Abramowitz & Stegun 26.7.5).
        let (z, n) = (Z_95, dof as f64);
        let z2 = z * z;
        let g1 = z * (z2 + 1.0) / 4.0;
        let g2 = z * ((5.0 * z2 + 16.0) * z2 + 3.0) / 96.0;
        let g3 = z * (((3.0 * z2 + 19.0) * z2 + 17.0) * z2 - 15.0) / 384.0;
        let g4 = z * ((((79.0 * z2 + 776.0) * z2 + 1482.0) * z2 - 1920.0) * z2 - 945.0) / 92160.0;
        return z + (g1 + (g2 + (g3 + g4 / n) / n) / n) / n;
    }
    match StudentsT::new(0.0, 1.0, dof.max(1) as f64) {
        Ok(t) => t.inverse_cdf(0.975),
        // Unreachable for dof >= 1; the normal quantile is the limit.
        Err(_) => Z_95,
    }
}

/// `reached / runs` of `outcomes` (`None` without runs) and its Wilson 95% interval.
pub fn success_rate(outcomes: &OutcomeCounts) -> (Option<f64>, Option<[f64; 2]>) {
    let runs = outcomes.total();
    let rate = (runs > 0).then(|| outcomes.reached as f64 / runs as f64);
    (rate, wilson_ci95(outcomes.reached, runs))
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
    fn finite_values_never_give_a_non_finite_summary() {
        // Squares of 1e200 overflow: the mean is right, the spread undefined.
        let s = MetricSummary::from_values([1e200, 1e200, 3e200]);
        assert!(close(s.mean.unwrap(), 5e200 / 3.0, 1e-12));
        assert_eq!((s.std, s.ci95), (None, None));
        assert_eq!((s.min, s.max), (Some(1e200), Some(3e200)));
        // Their sum overflows: the mean is undefined too, never infinity or NaN.
        let s = MetricSummary::from_values([f64::MAX, f64::MAX, 1.0]);
        assert_eq!((s.mean, s.std, s.ci95), (None, None, None));
        assert_eq!(s.max, Some(f64::MAX));
        // As JSON every number is a number or null where the type allows it.
        let json = serde_json::to_string(&s).unwrap();
        let back: MetricSummary = serde_json::from_str(&json).unwrap();
        assert_eq!(back, s);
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

    /// Welford's update: mean and sample standard deviation.
    fn welford(xs: &[f64]) -> (f64, f64) {
        let (mut mean, mut m2) = (0.0_f64, 0.0_f64);
        for (k, &x) in xs.iter().enumerate() {
            let delta = x - mean;
            mean += delta / (k + 1) as f64;
            m2 += delta * (x - mean);
        }
        (mean, (m2 / (xs.len() - 1) as f64).sqrt())
    }

    #[test]
    fn the_three_forms_give_the_same_numbers() {
        let values: Vec<f64> = (0..1001).map(|i| ((i * 37) % 1001) as f64 * 0.37).collect();
        let mut sorted = values.clone();
        sorted.sort_by(f64::total_cmp);
        let want = MetricSummary::from_sorted(&sorted);
        for split in [1, 2, 7, 500, 1000] {
            let chunks: Vec<&[f64]> = sorted.chunks(split).collect();
            let got = MetricSummary::from_sorted_chunks(&chunks);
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
            let got = MetricSummary::from_unsorted(&mut unsorted);
            assert_eq!(
                (got.n, got.min, got.median, got.p95, got.max),
                (want.n, want.min, want.median, want.p95, want.max),
                "len {len}"
            );
            let (gm, wm) = (got.mean.unwrap(), want.mean.unwrap());
            assert!((gm - wm).abs() <= 1e-12 * wm.abs().max(1.0), "{gm} {wm}");
        }
        let empty = MetricSummary::from_values([]);
        assert_eq!(MetricSummary::from_unsorted(&mut []), empty);
        assert_eq!(MetricSummary::from_sorted_chunks(&[]), empty);
        assert_eq!(MetricSummary::from_sorted(&[]), empty);
        assert_eq!(
            MetricSummary::from_sorted_chunks(&[&[], &[2.5], &[]]),
            MetricSummary::from_sorted(&[2.5])
        );
    }

    #[test]
    fn moments_stay_exact_where_a_naive_sum_of_squares_cancels() {
        // Small spread on a large offset: sum(x^2) - n mean^2 loses every digit here. The
        // offsets x - 1e9 are exact (Sterbenz), and their moments are well conditioned: the
        // reference.
        let values: Vec<f64> = (0..10_000)
            .map(|i| 1e9 + ((i * 7919) % 10_000) as f64 * 1e-3)
            .collect();
        let offsets: Vec<f64> = values.iter().map(|x| x - 1e9).collect();
        let (mean, std) = welford(&offsets);
        let s = MetricSummary::from_values(values.iter().copied());
        // Within an ulp of 1e9 (1.2e-7) of the mean, and 1e-9 relative of the std.
        assert!(
            (s.mean.unwrap() - 1e9 - mean).abs() <= 1.2e-7,
            "{s:?} {mean}"
        );
        assert!((s.std.unwrap() - std).abs() <= 1e-9 * std, "{s:?} {std}");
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
        // Where the expansion takes over, and far past it: the quantiles as SciPy computes
        // them (`scipy.stats.t.ppf(0.975, dof)`), to two ulps; and the inversion's value
        // just below agrees with the expansion's at the threshold.
        for (dof, t) in [
            (1000, 1.962_339_080_826_408_3),
            (2000, 1.961_150_826_099_437_7),
            (25_000, 1.960_058_879_905_427_3),
            (1_000_000, 1.959_966_356_814_107),
        ] {
            let got = student_t_975(dof);
            assert!(
                (got - t).abs() <= 4.5e-16 * t,
                "dof {dof}: {got} against {t}"
            );
        }
        let below = student_t_975(T_EXPANSION_DOF - 1);
        let at = student_t_975(T_EXPANSION_DOF);
        assert!(below > at && below - at < 1e-5, "{below} {at}");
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
