//! The paired comparison of planners, sans-IO: which planner is better than a baseline, on
//! which metric, by how much, and whether the difference is more than noise. What
//! `fleet-aggregator compare` prints and `<prefix>/compare` answers.
//!
//! # Pairing
//!
//! Runs are paired on their task and seed: for a task, the seeds that both planners ran are
//! the keys `(task, seed)`; a task on which the two planners share no seed is paired on the
//! task alone. Within a key, each planner's runs are taken in the order they started
//! (`started_at`, then `run_id`), and the k-th run of the planner pairs with the k-th run of
//! the baseline. A run without a named task is paired on the task derived from its map and
//! goal ([`derived_task`]: `derived:<map>@<x>,<y>,<heading>`, the goal rounded to 0.5 m and
//! 45 degrees) in the same way; named and derived tasks never mix (a named task is never the
//! same key as a derived one, whatever its name). A run with neither (no task, no map) is never
//! paired. The answer counts the runs with a derived task (`runs_with_derived_task`) and, per
//! row, the pairs on derived tasks (`pairs_on_derived_tasks`).
//!
//! # Per planner and metric
//!
//! A pair counts for a metric when both runs define it as the query's rule reads it
//! ([`RunsRead::value`], `runs=` in the filters): under the default `by_metric`, a metric
//! read on reached runs only ([`ReadOn::Reached`]: efficiency and smoothness) is compared on
//! the pairs where both runs reached their goal, the others on every pair; under `runs=all`,
//! every metric on every pair. The success rates are compared on every pair.
//!
//! - `difference` = planner − baseline, per pair; its median (type 7), and a 95% interval of
//!   the median. Up to [`BOOTSTRAP_MAX_PAIRS`] differences, the percentile bootstrap:
//!   [`BOOTSTRAP_RESAMPLES`] resamples of the pairs with replacement from a SplitMix64
//!   generator seeded with the query's seed (default [`DEFAULT_SEED`]), the 2.5 % and 97.5 %
//!   quantiles (type 7) of their medians. Beyond, the distribution-free interval of the
//!   median from order statistics, which the bootstrap approximates there: `[x_(q), x_(n+1-q)]`
//!   with `q` the 2.5 % quantile of Binomial(n, 1/2) (coverage at least 95 %); its cost is
//!   one sort, where the bootstrap's would grow with the pairs.
//! - The medians of each side's values over the same pairs (`planner_median`,
//!   `baseline_median`), and the relative change `median_difference / |baseline_median|`
//!   with its interval, the median difference's divided by the same (none when the
//!   baseline's median is 0).
//! - Wilcoxon's signed-rank test, two-sided: zero differences are dropped (Wilcoxon's
//!   treatment), the absolute differences ranked with average ranks for ties. Exact (the
//!   distribution of W+ counted) when at most [`EXACT_MAX`] differences remain and none tie;
//!   otherwise the normal approximation of W+ with the tie correction of its variance
//!   (n(n+1)(2n+1)/24 − Σ(t³ − t)/48), no continuity correction. The p-values are scipy's
//!   `wilcoxon(d, zero_method="wilcox", correction=False)` with `method="exact"` and
//!   `method="approx"` (see `scripts/compare-reference.py`).
//! - The matched-pairs rank-biserial correlation (W+ − W−) / (W+ + W−): +1 when every
//!   non-zero difference is positive (the planner's values are larger), −1 when negative.
//! - Success rates: McNemar's exact test on the pairs (the binomial test at 1/2 of the pairs
//!   where exactly one of the two reached its goal).
//!
//! # Families
//!
//! The query's `family` ([`Family`]) says which tests one correction covers:
//!
//! - `metric` (the default): Holm's step-down correction ([`holm`]) within each metric, over
//!   the planners compared with the baseline; the success rates (the McNemar tests of every
//!   planner) are a family of their own. A question about one metric is not diluted by the
//!   others asked alongside it.
//! - `all`: Holm's correction over every test of the answer, every Wilcoxon and every
//!   McNemar test (the strictest; what answers computed before `family` existed).
//! - `bh`: Benjamini-Hochberg's step-up adjustment ([`benjamini_hochberg`], scipy's
//!   `false_discovery_control(method="bh")`, R's `p.adjust(method="BH")`) within the
//!   families of `metric`: it bounds the expected share of false discoveries rather than the
//!   chance of any.
//!
//! The corrected p-value is in `holm_p` whatever the family; `family_tests` gives the size of
//! the row's family, `tests` the tests of the answer. `better` names the planner or the
//! baseline when the corrected p-value is below [`ALPHA`], by the metric's direction
//! ([`AnyMetric::lower_is_better`]).
//!
//! # Too few pairs
//!
//! With n non-zero differences (Wilcoxon) or n discordant pairs (McNemar), the smallest
//! two-sided p-value a test can give is `2 / 2^n`; corrected in a family of m tests (Holm's
//! first step, and the bound of Benjamini-Hochberg's smallest adjusted p-value), at least
//! `m · 2 / 2^n`. [`pairs_needed`] is the smallest n for which that falls below [`ALPHA`],
//! given in a row (`pairs_needed`) only when the row has fewer: then the row counts only if
//! other tests of its family count first, and when every row of the family is short, none
//! can. For a row without a test (every difference zero), m counts the test it would add.
//!
//! # Cost
//!
//! At most [`MAX_COMPARED_PLANNERS`] planners (besides the baseline, by name) are compared in
//! one answer; the others are left out and counted in `planners_left_out`. With the bound on
//! the bootstrap, an answer costs at most a few hundred milliseconds whatever the runs.

use std::borrow::Cow;
use std::collections::BTreeMap;

use super::summary::quantile_sorted;
pub use fleet_proto::compare::{
    derived_task, Better, CompareError, CompareQuery, Comparison, Family, MetricComparison,
    SuccessComparison, WilcoxonMethod, ALPHA, COMPARE_PARAMETERS, DEFAULT_SEED,
    DERIVED_TASK_GRID_M, DERIVED_TASK_HEADING_DEG, DERIVED_TASK_PREFIX, MAX_METRICS,
};
use fleet_proto::metrics::AnyMetric;
#[cfg(doc)]
use fleet_proto::metrics::ReadOn;
use fleet_proto::report::{Outcome, RunReport};
#[cfg(doc)]
use fleet_proto::stats::RunsRead;
use statrs::distribution::{Binomial, ContinuousCDF, DiscreteCDF, Normal};

/// Bootstrap resamples of the median difference.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;
/// Most differences whose median's interval is bootstrapped; beyond, order statistics.
pub const BOOTSTRAP_MAX_PAIRS: usize = 100;
/// Most planners compared with the baseline in one answer.
pub const MAX_COMPARED_PLANNERS: usize = 64;
/// Most non-zero differences for which Wilcoxon's test is exact (without ties).
pub const EXACT_MAX: usize = 50;

/// A pair of runs: the planner's and the baseline's.
type Pair<'a> = (&'a RunReport, &'a RunReport);

/// The pairs of `planner`'s runs with `baseline`'s (see the module doc).
pub fn pairs<'a>(runs: &[&'a RunReport], planner: &str, baseline: &str) -> Vec<Pair<'a>> {
    // task -> seed -> (planner's runs, baseline's runs)
    type Sides<'a> = (Vec<&'a RunReport>, Vec<&'a RunReport>);
    // (derived, task): a named task and a derived one are never the same key.
    type Task<'a> = (bool, Cow<'a, str>);
    let mut by_task: BTreeMap<Task<'a>, BTreeMap<Option<u64>, Sides<'a>>> = BTreeMap::new();
    for r in runs {
        if r.planner != planner && r.planner != baseline {
            continue;
        }
        let task = match (r.task.as_deref(), derived_task(r)) {
            (Some(named), _) => (false, Cow::Borrowed(named)),
            (None, Some(derived)) => (true, Cow::Owned(derived)),
            (None, None) => continue,
        };
        let side = if r.planner == planner {
            0
        } else if r.planner == baseline {
            1
        } else {
            continue;
        };
        let entry = by_task.entry(task).or_default().entry(r.seed).or_default();
        if side == 0 {
            entry.0.push(r);
        } else {
            entry.1.push(r);
        }
    }
    let order = |a: &&RunReport, b: &&RunReport| {
        a.began()
            .total_cmp(&b.began())
            .then_with(|| a.run_id.cmp(&b.run_id))
            .then_with(|| a.robot.cmp(&b.robot))
    };
    let mut out = Vec::new();
    for seeds in by_task.into_values() {
        let shared = seeds
            .iter()
            .any(|(s, (p, b))| s.is_some() && !p.is_empty() && !b.is_empty());
        let keys: Vec<Sides<'a>> = if shared {
            seeds.into_values().collect()
        } else {
            let (mut p, mut b) = (Vec::new(), Vec::new());
            for (ps, bs) in seeds.into_values() {
                p.extend(ps);
                b.extend(bs);
            }
            vec![(p, b)]
        };
        for (mut p, mut b) in keys {
            p.sort_by(order);
            b.sort_by(order);
            out.extend(p.into_iter().zip(b));
        }
    }
    out
}

/// Reproducible uniform numbers: SplitMix64.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> SplitMix64 {
        SplitMix64(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n > 0`), by the high half of a 128-bit product.
    pub fn below(&mut self, n: usize) -> usize {
        ((u128::from(self.next_u64()) * n as u128) >> 64) as usize
    }
}

/// The median (type 7) of finite values; `None` for none.
pub fn median(values: &[f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    Some(quantile_sorted(&v, 0.5))
}

/// The 95% interval of the median of `values`: the percentile bootstrap from `seed` up to
/// [`BOOTSTRAP_MAX_PAIRS`] values, the order-statistic interval beyond (see the module doc).
pub fn median_ci95(values: &[f64], seed: u64) -> Option<[f64; 2]> {
    if values.len() <= BOOTSTRAP_MAX_PAIRS {
        bootstrap_median_ci95(values, seed)
    } else {
        order_statistic_median_ci95(values)
    }
}

/// The distribution-free 95% interval of the median: `[x_(q), x_(n+1-q)]` (1-based order
/// statistics), `q` the smallest count with P(Binomial(n, 1/2) <= q) >= 0.025.
pub fn order_statistic_median_ci95(values: &[f64]) -> Option<[f64; 2]> {
    let n = values.len();
    if n == 0 {
        return None;
    }
    let q = Binomial::new(0.5, n as u64)
        .map(|b| b.inverse_cdf(0.025))
        .unwrap_or(0)
        .clamp(1, n as u64) as usize;
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    Some([v[q - 1], v[n - q]])
}

/// The percentile bootstrap 95% interval of the median of `values`, from `seed`.
pub fn bootstrap_median_ci95(values: &[f64], seed: u64) -> Option<[f64; 2]> {
    let n = values.len();
    if n == 0 {
        return None;
    }
    let mut rng = SplitMix64::new(seed);
    let mut sample = vec![0.0; n];
    let mut medians = Vec::with_capacity(BOOTSTRAP_RESAMPLES);
    for _ in 0..BOOTSTRAP_RESAMPLES {
        for s in sample.iter_mut() {
            *s = values[rng.below(n)];
        }
        sample.sort_by(f64::total_cmp);
        medians.push(quantile_sorted(&sample, 0.5));
    }
    medians.sort_by(f64::total_cmp);
    Some([
        quantile_sorted(&medians, 0.025),
        quantile_sorted(&medians, 0.975),
    ])
}

/// Wilcoxon's signed-rank test of differences `d` (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wilcoxon {
    /// Non-zero differences.
    pub n: usize,
    /// Sum of the ranks of the positive and of the negative differences.
    pub w_plus: f64,
    pub w_minus: f64,
    /// Two-sided p-value.
    pub p: f64,
    pub exact: bool,
}

impl Wilcoxon {
    /// The matched-pairs rank-biserial correlation.
    pub fn rank_biserial(&self) -> f64 {
        (self.w_plus - self.w_minus) / (self.w_plus + self.w_minus)
    }
}

/// Wilcoxon's signed-rank test, two-sided; `None` without a non-zero finite difference.
pub fn wilcoxon(d: &[f64]) -> Option<Wilcoxon> {
    let mut nz: Vec<f64> = d
        .iter()
        .copied()
        .filter(|x| x.is_finite() && *x != 0.0)
        .collect();
    let n = nz.len();
    if n == 0 {
        return None;
    }
    nz.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    // Average ranks of ties in |d|, and the tie correction Σ(t³ − t).
    let (mut w_plus, mut w_minus, mut ties) = (0.0, 0.0, 0.0);
    let mut i = 0;
    while i < n {
        let mut j = i + 1;
        while j < n && nz[j].abs() == nz[i].abs() {
            j += 1;
        }
        let rank = (i + 1 + j) as f64 / 2.0;
        for x in &nz[i..j] {
            if *x > 0.0 {
                w_plus += rank;
            } else {
                w_minus += rank;
            }
        }
        let t = (j - i) as f64;
        ties += t * t * t - t;
        i = j;
    }
    let nf = n as f64;
    let exact = n <= EXACT_MAX && ties == 0.0;
    let p = if exact {
        exact_p(n, w_plus.round() as usize)
    } else {
        let mean = nf * (nf + 1.0) / 4.0;
        let var = nf * (nf + 1.0) * (2.0 * nf + 1.0) / 24.0 - ties / 48.0;
        if var <= 0.0 {
            1.0
        } else {
            let z = (w_plus.min(w_minus) - mean) / var.sqrt();
            match Normal::new(0.0, 1.0) {
                Ok(normal) => (2.0 * normal.cdf(-z.abs())).min(1.0),
                Err(_) => f64::NAN,
            }
        }
    };
    Some(Wilcoxon {
        n,
        w_plus,
        w_minus,
        p,
        exact,
    })
}

/// The exact two-sided p-value of W+ = `w` among `n` untied ranks: the number of the 2^n
/// sign assignments with W+ at most min(w, max − w), doubled, over 2^n.
fn exact_p(n: usize, w: usize) -> f64 {
    let max = n * (n + 1) / 2;
    // counts[s]: subsets of {1..k} with sum s (f64 is exact to 2^53, n <= 50).
    let mut counts = vec![0.0f64; max + 1];
    counts[0] = 1.0;
    for k in 1..=n {
        for s in (k..=max).rev() {
            counts[s] += counts[s - k];
        }
    }
    let low = w.min(max - w);
    let tail: f64 = counts[..=low].iter().sum();
    (2.0 * tail / 2f64.powi(n as i32)).min(1.0)
}

/// McNemar's exact test of `b` and `c` discordant pairs: two-sided binomial test at 1/2.
pub fn mcnemar_exact(b: u64, c: u64) -> f64 {
    let n = b + c;
    if n == 0 {
        return 1.0;
    }
    if n <= 1000 {
        // Σ_{k <= min} C(n, k) / 2^n by the terms' recurrence (2^-1000 is a normal f64).
        let mut term = 0.5f64.powi(n as i32);
        let mut tail = term;
        for k in 0..b.min(c) {
            term *= (n - k) as f64 / (k + 1) as f64;
            tail += term;
        }
        return (2.0 * tail).min(1.0);
    }
    match Binomial::new(0.5, n) {
        Ok(binom) => (2.0 * binom.cdf(b.min(c))).min(1.0),
        Err(_) => f64::NAN,
    }
}

/// Benjamini-Hochberg's step-up adjustment of `p`, in the same order: the k-th smallest's
/// `min_{j >= k} min(1, m · p_(j) / j)` (scipy's `false_discovery_control(p, method="bh")`).
pub fn benjamini_hochberg(p: &[f64]) -> Vec<f64> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| p[a].total_cmp(&p[b]));
    let mut out = vec![0.0; m];
    let mut running: f64 = 1.0;
    for (i, &j) in order.iter().enumerate().rev() {
        running = running.min(p[j] * m as f64 / (i + 1) as f64);
        out[j] = running;
    }
    out
}

/// The smallest two-sided p-value of Wilcoxon's exact test with `n` non-zero differences, or
/// of McNemar's with `n` discordant pairs: `2 / 2^n` (every sign the same), at most 1.
pub fn smallest_p(n: u64) -> f64 {
    (2.0 * 0.5f64.powi(n.min(2000) as i32)).min(1.0)
}

/// Too few pairs (see the module doc): the smallest `n` with `tests · 2 / 2^n < ALPHA`, when
/// `have` is less than it; `None` when `have` is enough. `tests` is taken as at least 1.
pub fn pairs_needed(have: u64, tests: u64) -> Option<u64> {
    let m = tests.max(1) as f64;
    // 2^n > 2m / ALPHA: n <= 70 for any count of tests a u64 holds.
    let need = (1..=2000u64)
        .find(|&n| m * smallest_p(n) < ALPHA)
        .unwrap_or(2000);
    (have < need).then_some(need)
}

/// Holm's step-down adjustment of `p`, in the same order.
pub fn holm(p: &[f64]) -> Vec<f64> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| p[a].total_cmp(&p[b]));
    let mut out = vec![0.0; m];
    let mut running: f64 = 0.0;
    for (i, &j) in order.iter().enumerate() {
        running = running.max(((m - i) as f64 * p[j]).min(1.0));
        out[j] = running;
    }
    out
}

/// Which family a row's test is in: every test (`all`), a metric's, or the success rates'.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum FamilyKey {
    All,
    Metric(usize),
    Success,
}

/// A row of the answer: a metric's (by index) or a success rate's.
#[derive(Debug, Clone, Copy)]
enum Row {
    Metric(usize),
    Success(usize),
}

/// The comparison of `reports` under `query`; reports deduplicated on `(robot, run_id)`,
/// the first kept.
pub fn compare<'a>(
    query: &CompareQuery,
    reports: impl IntoIterator<Item = &'a RunReport>,
) -> Comparison {
    let mut seen = std::collections::HashSet::new();
    let runs: Vec<&RunReport> = reports
        .into_iter()
        .filter(|r| seen.insert((r.robot.as_str(), r.run_id.as_str())) && query.filter.matches(r))
        .collect();
    let planners: std::collections::BTreeSet<&str> =
        runs.iter().map(|r| r.planner.as_str()).collect();
    let baseline = query
        .baseline
        .clone()
        .or_else(|| planners.iter().next().map(|p| p.to_string()));
    let metrics: Vec<AnyMetric> = if query.metrics.is_empty() {
        AnyMetric::all().collect()
    } else {
        query.metrics.clone()
    };
    let rule = query.filter.runs;
    let mut out_metrics = Vec::new();
    // Per metric row: its metric's index in `metrics`, and Wilcoxon's non-zero differences.
    let mut metric_rows: Vec<(usize, u64)> = Vec::new();
    let mut out_success = Vec::new();
    let mut planners_left_out = 0;
    if let Some(base) = &baseline {
        let others: Vec<&str> = planners.iter().copied().filter(|p| p != base).collect();
        planners_left_out = others.len().saturating_sub(MAX_COMPARED_PLANNERS) as u64;
        for planner in others.into_iter().take(MAX_COMPARED_PLANNERS) {
            let pairs = pairs(&runs, planner, base);
            for (mi, &m) in metrics.iter().enumerate() {
                // (planner's value, baseline's value, on a derived task) where the difference
                // is finite.
                let values: Vec<(f64, f64, bool)> = pairs
                    .iter()
                    .filter_map(|(p, b)| {
                        let x = rule.value(m, p)?;
                        let y = rule.value(m, b)?;
                        (x - y).is_finite().then_some((x, y, p.task.is_none()))
                    })
                    .collect();
                if values.is_empty() && query.metrics.is_empty() {
                    continue;
                }
                let d: Vec<f64> = values.iter().map(|(x, y, _)| x - y).collect();
                let xs: Vec<f64> = values.iter().map(|v| v.0).collect();
                let ys: Vec<f64> = values.iter().map(|v| v.1).collect();
                let w = wilcoxon(&d);
                let median_difference = median(&d);
                let ci = median_ci95(&d, query.seed);
                let baseline_median = median(&ys);
                let scale = baseline_median
                    .map(f64::abs)
                    .filter(|s| *s > 0.0 && s.is_finite());
                let relative = |v: f64| scale.map(|s| v / s).filter(|r| r.is_finite());
                let relative_change_ci95 = match ci {
                    Some([lo, hi]) => relative(lo).zip(relative(hi)).map(|(lo, hi)| [lo, hi]),
                    None => None,
                };
                metric_rows.push((mi, w.map_or(0, |w| w.n as u64)));
                out_metrics.push(MetricComparison {
                    planner: planner.to_string(),
                    metric: m.name().to_owned(),
                    unit: m.unit().to_owned(),
                    lower_is_better: m.lower_is_better(),
                    pairs: d.len() as u64,
                    pairs_on_derived_tasks: values.iter().filter(|v| v.2).count() as u64,
                    median_difference,
                    median_difference_ci95: ci,
                    planner_median: median(&xs),
                    baseline_median,
                    relative_change: median_difference.and_then(relative),
                    relative_change_ci95,
                    wilcoxon_p: w.map(|w| w.p),
                    wilcoxon_method: w.map(|w| {
                        if w.exact {
                            WilcoxonMethod::Exact
                        } else {
                            WilcoxonMethod::Normal
                        }
                    }),
                    rank_biserial: w.map(|w| w.rank_biserial()),
                    family_tests: 0,
                    holm_p: None,
                    better: None,
                    pairs_needed: None,
                });
            }
            if !pairs.is_empty() {
                let reached = |r: &RunReport| r.outcome == Outcome::Reached;
                let (mut both, mut b_only, mut p_only, mut neither) = (0, 0, 0, 0);
                for (p, b) in &pairs {
                    match (reached(p), reached(b)) {
                        (true, true) => both += 1,
                        (false, true) => b_only += 1,
                        (true, false) => p_only += 1,
                        (false, false) => neither += 1,
                    }
                }
                let n = pairs.len() as f64;
                out_success.push(SuccessComparison {
                    planner: planner.to_string(),
                    pairs: pairs.len() as u64,
                    pairs_on_derived_tasks: pairs.iter().filter(|(p, _)| p.task.is_none()).count()
                        as u64,
                    both,
                    baseline_only: b_only,
                    planner_only: p_only,
                    neither,
                    planner_success_rate: Some((both + p_only) as f64 / n),
                    baseline_success_rate: Some((both + b_only) as f64 / n),
                    mcnemar_p: mcnemar_exact(b_only, p_only),
                    family_tests: 0,
                    holm_p: 1.0,
                    better: None,
                    pairs_needed: None,
                });
            }
        }
    }
    // The families: each test (a Wilcoxon test with a p-value, a McNemar test) in its own.
    let key = |row: Row| match (query.family, row) {
        (Family::All, _) => FamilyKey::All,
        (Family::Metric | Family::Bh, Row::Metric(i)) => FamilyKey::Metric(metric_rows[i].0),
        (Family::Metric | Family::Bh, Row::Success(_)) => FamilyKey::Success,
    };
    let mut families: BTreeMap<FamilyKey, (Vec<Row>, Vec<f64>)> = BTreeMap::new();
    for (i, m) in out_metrics.iter().enumerate() {
        if let Some(p) = m.wilcoxon_p {
            let f = families.entry(key(Row::Metric(i))).or_default();
            f.0.push(Row::Metric(i));
            f.1.push(p);
        }
    }
    for (i, s) in out_success.iter().enumerate() {
        let f = families.entry(key(Row::Success(i))).or_default();
        f.0.push(Row::Success(i));
        f.1.push(s.mcnemar_p);
    }
    let tests: usize = families.values().map(|(rows, _)| rows.len()).sum();
    for (rows, p) in families.values() {
        let adjusted = match query.family {
            Family::Metric | Family::All => holm(p),
            Family::Bh => benjamini_hochberg(p),
        };
        for (row, q) in rows.iter().zip(adjusted) {
            match *row {
                Row::Metric(i) => out_metrics[i].holm_p = Some(q),
                Row::Success(i) => out_success[i].holm_p = q,
            }
        }
    }
    let family_size = |row: Row| families.get(&key(row)).map_or(0, |f| f.0.len()) as u64;
    for (i, m) in out_metrics.iter_mut().enumerate() {
        m.family_tests = family_size(Row::Metric(i));
        // A row without a test would add one to its family.
        let own = u64::from(m.wilcoxon_p.is_none());
        m.pairs_needed = pairs_needed(metric_rows[i].1, m.family_tests + own);
        let planner_larger = m.median_difference.is_some_and(|d| d > 0.0)
            || (m.median_difference == Some(0.0) && m.rank_biserial.is_some_and(|r| r > 0.0));
        let planner_smaller = m.median_difference.is_some_and(|d| d < 0.0)
            || (m.median_difference == Some(0.0) && m.rank_biserial.is_some_and(|r| r < 0.0));
        if m.holm_p.is_some_and(|p| p < ALPHA) && (planner_larger || planner_smaller) {
            let planner_better = planner_larger != m.lower_is_better;
            m.better = Some(if planner_better {
                Better::Planner
            } else {
                Better::Baseline
            });
        }
    }
    for (i, s) in out_success.iter_mut().enumerate() {
        s.family_tests = family_size(Row::Success(i));
        s.pairs_needed = pairs_needed(s.baseline_only + s.planner_only, s.family_tests);
        if s.holm_p < ALPHA && s.planner_only != s.baseline_only {
            let planner_better = s.planner_only > s.baseline_only;
            s.better = Some(if planner_better {
                Better::Planner
            } else {
                Better::Baseline
            });
        }
    }
    Comparison {
        filters: query.filter.clone(),
        baseline,
        seed: query.seed,
        runs: runs.len() as u64,
        runs_with_task: runs.iter().filter(|r| r.task.is_some()).count() as u64,
        runs_with_derived_task: runs.iter().filter(|r| derived_task(r).is_some()).count() as u64,
        family: query.family,
        tests: tests as u64,
        metrics: out_metrics,
        success: out_success,
        planners_left_out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fleet_proto::metrics::Metrics;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1e-300)
    }

    // Data and numbers from scripts/compare-reference.py (scipy 1.17.1, numpy 2.4.6).
    const SMALL: [f64; 10] = [0.8, -1.3, 2.1, 0.45, 1.7, -0.2, 3.3, 0.95, 1.15, -0.6];

    fn tied() -> Vec<f64> {
        // round(((k * 37) % 23 - 9) * 0.25, 2), k = 0..60: ties and two zeros.
        (0..60)
            .map(|k: i64| ((k * 37) % 23 - 9) as f64 * 0.25)
            .collect()
    }

    fn mid() -> Vec<f64> {
        (0..30)
            .map(|k: i64| ((k * 7919) % 101 - 40) as f64 / 10.0 + 0.013 * k as f64)
            .collect()
    }

    #[test]
    fn wilcoxon_matches_scipy() {
        // scipy.stats.wilcoxon(SMALL, method="exact"): statistic 11, p 0.10546875;
        // W+ 44, W- 11, rank-biserial 0.6; numpy median 0.875.
        let w = wilcoxon(&SMALL).unwrap();
        assert!(w.exact);
        assert_eq!((w.w_plus, w.w_minus), (44.0, 11.0));
        assert!(close(w.p, 0.10546875, 1e-12), "{w:?}");
        assert!(close(w.rank_biserial(), 0.6, 1e-12));
        assert_eq!(median(&SMALL), Some(0.875));

        // Ties and zeros (zero_method="wilcox", correction=False, method="approx"):
        // statistic 595, p 0.043_532_055_762_795_01; W+ 1116, W- 595, r 0.304500292226768;
        // median 0.5.
        let d = tied();
        assert_eq!(d.iter().filter(|x| **x == 0.0).count(), 2);
        let w = wilcoxon(&d).unwrap();
        assert!(!w.exact);
        assert_eq!((w.n, w.w_plus, w.w_minus), (58, 1116.0, 595.0));
        assert!(close(w.p, 0.043_532_055_762_795_01, 1e-9), "{w:?}");
        assert!(close(w.rank_biserial(), 0.304500292226768, 1e-12));
        assert_eq!(median(&d), Some(0.5));

        // n = 30 without ties, exact: statistic 143, p 0.066_664_708_778_262_14, r 0.384_946_236_559_139_8.
        let w = wilcoxon(&mid()).unwrap();
        assert!(w.exact);
        assert_eq!(w.w_plus.min(w.w_minus), 143.0);
        assert!(close(w.p, 0.066_664_708_778_262_14, 1e-12), "{w:?}");
        assert!(close(w.rank_biserial(), 0.384_946_236_559_139_8, 1e-12));

        assert_eq!(wilcoxon(&[0.0, 0.0]), None);
        // One difference: p = 1 (2 of 2 sign assignments are at least as extreme).
        assert_eq!(wilcoxon(&[1.0]).unwrap().p, 1.0);
    }

    #[test]
    fn mcnemar_and_holm_match_scipy() {
        // scipy.stats.binomtest(b, b + c, 0.5).pvalue
        for (b, c, p) in [
            (3, 11, 0.057373046875),
            (0, 5, 0.0625),
            (6, 6, 1.0),
            (1, 0, 1.0),
            (10, 25, 0.016673847800120715),
        ] {
            let got = mcnemar_exact(b, c);
            assert!(close(got, p, 1e-10), "{b} {c}: {got} vs {p}");
        }
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        // Beyond the direct sum, statrs' binomial: symmetric, and tiny for a lopsided split.
        assert!(close(mcnemar_exact(600, 601), 1.0, 1e-9));
        assert!(mcnemar_exact(400, 800) < 1e-20);
        // The script's step-down Holm adjustment (numpy).
        let adj = holm(&[0.01, 0.04, 0.03, 0.005, 0.5, 0.04]);
        let want = [0.05, 0.12, 0.12, 0.03, 0.5, 0.12];
        for (a, w) in adj.iter().zip(want) {
            assert!(close(*a, w, 1e-12), "{adj:?}");
        }
        // scipy.stats.false_discovery_control(p, method="bh") of the same p-values.
        let adj = benjamini_hochberg(&[0.01, 0.04, 0.03, 0.005, 0.5, 0.04]);
        let want = [0.03, 0.048, 0.048, 0.03, 0.5, 0.048];
        for (a, w) in adj.iter().zip(want) {
            assert!(close(*a, w, 1e-12), "{adj:?}");
        }
        assert_eq!(benjamini_hochberg(&[]), Vec::<f64>::new());
        assert_eq!(benjamini_hochberg(&[0.7]), [0.7]);
    }

    #[test]
    fn the_bootstrap_is_reproducible_and_brackets_the_median() {
        let d = tied();
        let a = bootstrap_median_ci95(&d, 7).unwrap();
        assert_eq!(bootstrap_median_ci95(&d, 7), Some(a));
        let m = median(&d).unwrap();
        assert!(a[0] <= m && m <= a[1], "{a:?} {m}");
        // Medians of resamples lie among the data's values' range.
        assert!(a[0] >= -2.25 && a[1] <= 3.25);
        // One value, or all equal: the interval is that value.
        assert_eq!(bootstrap_median_ci95(&[2.5; 7], 1), Some([2.5, 2.5]));
        assert_eq!(bootstrap_median_ci95(&[], 1), None);
        // SplitMix64's first output for seed 0 (the reference implementation's).
        assert_eq!(SplitMix64::new(0).next_u64(), 0xe220_a839_7b1d_cdaf);
    }

    #[test]
    fn many_pairs_take_the_order_statistic_interval_of_the_median() {
        // 0, 1, ..., 1000 shuffled: n = 1001. The 2.5 % quantile of Binomial(1001, 1/2),
        // summed here from its probabilities (logs of binomial coefficients): the smallest q
        // with P(B <= q) >= 0.025.
        let n = 1001_usize;
        let ln_fact: Vec<f64> = std::iter::once(0.0)
            .chain((1..=n).scan(0.0, |acc, k| {
                *acc += (k as f64).ln();
                Some(*acc)
            }))
            .collect();
        let mut cdf = 0.0;
        let mut q = 0;
        for k in 0..=n {
            cdf += (ln_fact[n] - ln_fact[k] - ln_fact[n - k] - n as f64 * 2f64.ln()).exp();
            if cdf >= 0.025 {
                q = k;
                break;
            }
        }
        assert!((469..=471).contains(&q), "{q}");
        let mut values: Vec<f64> = (0..n).map(|k| ((k * 389) % n) as f64).collect();
        values.rotate_left(17);
        // x_(q) = q - 1 and x_(n + 1 - q) = n - q for the values 0..n-1.
        let want = [(q - 1) as f64, (n - q) as f64];
        assert_eq!(median_ci95(&values, 7), Some(want));
        assert_eq!(order_statistic_median_ci95(&values), Some(want));
        // Up to the bound, the bootstrap (its interval depends on the seed).
        let few = &values[..BOOTSTRAP_MAX_PAIRS];
        assert_eq!(median_ci95(few, 7), bootstrap_median_ci95(few, 7));
    }

    #[test]
    fn one_answer_compares_at_most_so_many_planners_and_says_how_many_were_left_out() {
        let mut reports = vec![run("base", "b", "t1", None, 10.0, true)];
        for k in 0..MAX_COMPARED_PLANNERS + 6 {
            reports.push(run(
                &format!("p{k:03}"),
                &format!("r{k}"),
                "t1",
                None,
                9.0,
                true,
            ));
        }
        let q = CompareQuery {
            baseline: Some("base".into()),
            ..CompareQuery::default()
        };
        let c = compare(&q, &reports);
        assert_eq!(c.planners_left_out, 6);
        let compared: std::collections::BTreeSet<&str> =
            c.success.iter().map(|s| s.planner.as_str()).collect();
        assert_eq!(compared.len(), MAX_COMPARED_PLANNERS);
        assert!(compared.contains("p000") && !compared.contains("p069"));
    }

    fn run(planner: &str, id: &str, task: &str, seed: Option<u64>, tt: f64, ok: bool) -> RunReport {
        let mut b = RunReport::builder("bot", id, planner)
            .task(task)
            .outcome(if ok {
                Outcome::Reached
            } else {
                Outcome::Collided
            })
            .times(id.len() as f64, 100.0)
            .metrics(Metrics {
                travel_time: Some(tt),
                min_obstacle_distance: Some(1.0 / tt),
                ..Metrics::default()
            });
        if let Some(s) = seed {
            b = b.seed(s);
        }
        b.build()
    }

    #[test]
    fn runs_pair_on_task_and_seed_or_on_task_alone() {
        let reports = [
            // t1: seeds 1 and 2 on both sides: pairs on (t1, 1) and (t1, 2).
            run("dwa", "a1", "t1", Some(1), 10.0, true),
            run("dwa", "a2", "t1", Some(2), 12.0, true),
            run("rpp", "b1", "t1", Some(2), 11.0, true),
            run("rpp", "b2", "t1", Some(1), 8.0, false),
            // t2: seeds differ: paired on the task alone, in start order.
            run("dwa", "a3", "t2", Some(5), 20.0, true),
            run("rpp", "b3", "t2", Some(6), 15.0, true),
            // No task on the other side: unpaired.
            run("dwa", "a4", "t3", None, 1.0, true),
            RunReport::builder("bot", "b4", "rpp").build(),
        ];
        let refs: Vec<&RunReport> = reports.iter().collect();
        let p = pairs(&refs, "rpp", "dwa");
        let ids: Vec<(&str, &str)> = p
            .iter()
            .map(|(a, b)| (a.run_id.as_str(), b.run_id.as_str()))
            .collect();
        assert_eq!(ids, [("b2", "a1"), ("b1", "a2"), ("b3", "a3")]);

        // Every run read (the failed b2 too), Holm over every test.
        let q = CompareQuery::from_query([
            ("baseline", "dwa"),
            ("metric", "travel_time"),
            ("runs", "all"),
            ("family", "all"),
        ])
        .unwrap();
        let c = compare(&q, &reports);
        assert_eq!(c.baseline.as_deref(), Some("dwa"));
        assert_eq!(
            (c.runs, c.runs_with_task, c.runs_with_derived_task),
            (8, 7, 0)
        );
        let tt = &c.metrics[0];
        // Differences rpp - dwa: -2, -1, -5: median -2; all negative: r = -1; exact p of
        // n = 3 with W+ = 0: 2 / 8.
        assert_eq!((tt.pairs, tt.median_difference), (3, Some(-2.0)));
        assert_eq!(tt.rank_biserial, Some(-1.0));
        assert_eq!(tt.wilcoxon_p, Some(0.25));
        // Success: (false, true) once, both reached twice: McNemar b=1, c=0: p 1.
        let s = &c.success[0];
        assert_eq!(
            (s.both, s.baseline_only, s.planner_only, s.neither),
            (2, 1, 0, 0)
        );
        assert_eq!(s.mcnemar_p, 1.0);
        // Family: one Wilcoxon and one McNemar test.
        assert_eq!((c.tests, c.family, tt.family_tests), (2, Family::All, 2));
        assert_eq!(tt.holm_p, Some(0.5));
        assert_eq!(tt.better, None);
        // 3 differences can't reach 0.05 over 2 tests: 2 · 2 / 2^n < 0.05 from n = 7.
        assert_eq!(tt.pairs_needed, Some(7));

        // The defaults: the failed b2's travel time is not read (its pair with a1 is left
        // out), and each metric is its own family.
        let q = CompareQuery::from_query([("baseline", "dwa"), ("metric", "travel_time")]).unwrap();
        let c = compare(&q, &reports);
        let tt = &c.metrics[0];
        // Differences -1, -5: exact p of n = 2 with W+ = 0: 2 / 4.
        assert_eq!((tt.pairs, tt.median_difference), (2, Some(-3.0)));
        assert_eq!((tt.wilcoxon_p, tt.holm_p), (Some(0.5), Some(0.5)));
        assert_eq!((c.tests, c.family, tt.family_tests), (2, Family::Metric, 1));
        assert_eq!(c.success[0].pairs, 3);
        assert_eq!(tt.pairs_needed, Some(6));
    }

    #[test]
    fn better_follows_the_direction_of_each_metric() {
        // rpp always 1 s faster (travel time lower is better) and so farther from obstacles
        // (1 / tt higher: better too): 12 pairs, exact p = 2 / 4096 each.
        let mut reports = Vec::new();
        for k in 0..12 {
            let tt = 10.0 + k as f64;
            reports.push(run(
                "dwa",
                &format!("a{k}"),
                &format!("t{k}"),
                Some(1),
                tt,
                true,
            ));
            reports.push(run(
                "rpp",
                &format!("b{k}"),
                &format!("t{k}"),
                Some(1),
                tt - 1.0 - 0.01 * k as f64,
                true,
            ));
        }
        let q = CompareQuery::from_query([
            ("baseline", "dwa"),
            ("metric", "travel_time,min_obstacle_distance"),
        ])
        .unwrap();
        let c = compare(&q, &reports);
        for m in &c.metrics {
            assert_eq!(m.pairs, 12);
            assert!(close(m.wilcoxon_p.unwrap(), 2.0 / 4096.0, 1e-12), "{m:?}");
            assert_eq!(m.better, Some(Better::Planner), "{m:?}");
        }
        // Each metric its own family (one test each): Holm leaves the p-values alone.
        assert!(close(c.metrics[0].holm_p.unwrap(), 2.0 / 4096.0, 1e-12));
        // Holm with 3 tests (two Wilcoxon, one McNemar at p 1) under `family=all`.
        let q = CompareQuery::from_query([
            ("baseline", "dwa"),
            ("metric", "travel_time,min_obstacle_distance"),
            ("family", "all"),
        ])
        .unwrap();
        let all = compare(&q, &reports);
        assert!(close(
            all.metrics[0].holm_p.unwrap(),
            3.0 * 2.0 / 4096.0,
            1e-12
        ));
        // The opposite baseline: the baseline is better.
        let q = CompareQuery::from_query([("baseline", "rpp"), ("metric", "travel_time")]).unwrap();
        assert_eq!(
            compare(&q, &reports).metrics[0].better,
            Some(Better::Baseline)
        );
    }

    #[test]
    fn bad_compare_queries_say_why() {
        assert_eq!(
            CompareQuery::from_query([("metric", "speed")]),
            Err(CompareError::UnknownMetric("speed".into()))
        );
        assert!(matches!(
            CompareQuery::from_query([("seed", "-1")]),
            Err(CompareError::BadSeed(_))
        ));
        assert!(matches!(
            CompareQuery::from_query([("baseline", "a"), ("baseline", "b")]),
            Err(CompareError::Repeated { .. })
        ));
        assert!(matches!(
            CompareQuery::from_query([("planer", "a")]),
            Err(CompareError::Filter(_))
        ));
        let q = CompareQuery::from_query([("planner", "dwa,rpp"), ("seed", "9")]).unwrap();
        assert_eq!((q.seed, q.filter.planner.len()), (9, 2));
    }

    // The fleet of scripts/compare-reference.py: a baseline and three planners on 24 tasks
    // (seed 1), values on grids of 1/4 s and 1/32 m (ties and zero differences), some runs
    // failed (collided) with their travel time still in the report.
    const FLEET: [&str; 4] = ["base", "p1", "p2", "p3"];
    const TT_OFFSET: [i64; 4] = [0, -4, -1, 0];
    const D_OFFSET: [i64; 4] = [0, 1, 0, -1];
    const FAIL_EVERY: [i64; 4] = [4, 12, 6, 4];
    const FAIL_AT: [i64; 4] = [0, 5, 1, 1];

    fn fleet() -> Vec<RunReport> {
        let mut out = Vec::new();
        for (j, &planner) in FLEET.iter().enumerate() {
            let on = i64::from(j > 0);
            let ji = j as i64;
            for k in 0..24_i64 {
                let tt = 20.0
                    + (k % 5) as f64 * 0.5
                    + (TT_OFFSET[j] + ((k * 37 + ji * 11) % 9 - 4) * on) as f64 * 0.25;
                let d = 0.5
                    + (k % 4) as f64 * 0.0625
                    + (D_OFFSET[j] + ((k * 17 + ji * 5) % 7 - 3) * on) as f64 / 32.0;
                let reached = k % FAIL_EVERY[j] != FAIL_AT[j];
                out.push(
                    RunReport::builder("bot", format!("{planner}-{k}"), planner)
                        .task(format!("t{k}"))
                        .seed(1)
                        .outcome(if reached {
                            Outcome::Reached
                        } else {
                            Outcome::Collided
                        })
                        .times(k as f64, k as f64 + 30.0)
                        .metrics(Metrics {
                            travel_time: Some(tt),
                            min_obstacle_distance: Some(d),
                            ..Metrics::default()
                        })
                        .build(),
                );
            }
        }
        out
    }

    fn fleet_compare(extra: &[(&str, &str)]) -> Comparison {
        let mut params = vec![
            ("baseline", "base"),
            ("metric", "travel_time,min_obstacle_distance"),
        ];
        params.extend_from_slice(extra);
        compare(&CompareQuery::from_query(params).unwrap(), &fleet())
    }

    #[test]
    fn the_fleets_tests_and_families_match_scipy() {
        // scripts/compare-reference.py, "fleet" lines (scipy 1.17.1, numpy 2.4.6).
        let c = fleet_compare(&[]);
        assert_eq!((c.runs, c.tests, c.family), (96, 9, Family::Metric));
        // (planner, metric, pairs, non-zero differences' p, median difference, baseline median)
        let want = [
            (
                "p1",
                "travel_time",
                16,
                0.000_956_237_906_749_308_5,
                -0.875,
                21.0,
            ),
            (
                "p1",
                "min_obstacle_distance",
                24,
                0.019_611_829_034_078_46,
                f64::NAN,
                f64::NAN,
            ),
            (
                "p2",
                "travel_time",
                14,
                0.149_573_950_492_507_13,
                -0.25,
                21.0,
            ),
            (
                "p2",
                "min_obstacle_distance",
                24,
                0.805_813_368_701_575_2,
                f64::NAN,
                f64::NAN,
            ),
            (
                "p3",
                "travel_time",
                12,
                0.654_559_298_700_963_4,
                -0.125,
                21.0,
            ),
            (
                "p3",
                "min_obstacle_distance",
                24,
                0.013_009_720_478_987_947,
                f64::NAN,
                f64::NAN,
            ),
        ];
        assert_eq!(c.metrics.len(), want.len());
        for (m, (planner, metric, pairs, p, median_d, base_median)) in c.metrics.iter().zip(want) {
            assert_eq!((m.planner.as_str(), m.metric.as_str()), (planner, metric));
            assert_eq!(m.pairs, pairs, "{m:?}");
            assert_eq!(m.wilcoxon_method, Some(WilcoxonMethod::Normal), "{m:?}");
            assert!(close(m.wilcoxon_p.unwrap(), p, 1e-9), "{m:?}");
            if !median_d.is_nan() {
                assert_eq!(m.median_difference, Some(median_d));
                assert_eq!(m.baseline_median, Some(base_median));
                assert_eq!(m.relative_change, Some(median_d / base_median));
            }
            assert_eq!((m.family_tests, m.pairs_needed), (3, None), "{m:?}");
        }
        // (baseline only, planner only, McNemar's p)
        let want = [(2, 6, 0.2890625), (4, 6, 0.75390625), (6, 6, 1.0)];
        for (s, (b, p, mp)) in c.success.iter().zip(want) {
            assert_eq!((s.pairs, s.baseline_only, s.planner_only), (24, b, p));
            assert!(close(s.mcnemar_p, mp, 1e-12), "{s:?}");
            assert_eq!((s.family_tests, s.pairs_needed), (3, None), "{s:?}");
        }

        let corrected = |c: &Comparison| -> Vec<f64> {
            let mut v: Vec<f64> = c.metrics.iter().filter_map(|m| m.holm_p).collect();
            v.extend(c.success.iter().map(|s| s.holm_p));
            v
        };
        let check = |got: Vec<f64>, want: [f64; 9]| {
            for (g, w) in got.iter().zip(want) {
                assert!(close(*g, w, 1e-9), "{got:?} vs {want:?}");
            }
        };
        // family=metric: Holm within travel_time, within min_obstacle_distance, within success.
        check(
            corrected(&c),
            [
                0.002_868_713_720_247_925_7,
                0.039_223_658_068_156_92,
                0.299_147_900_985_014_26,
                0.805_813_368_701_575_2,
                0.654_559_298_700_963_4,
                0.039_029_161_436_963_84,
                0.867_187_5,
                1.0,
                1.0,
            ],
        );
        let better: Vec<Option<Better>> = c.metrics.iter().map(|m| m.better).collect();
        use Better::{Baseline, Planner};
        assert_eq!(
            better,
            [
                Some(Planner),
                Some(Planner),
                None,
                None,
                None,
                Some(Baseline)
            ]
        );

        // family=all: Holm over the nine tests; only p1's travel time stays.
        let all = fleet_compare(&[("family", "all")]);
        assert_eq!((all.tests, all.family), (9, Family::All));
        check(
            corrected(&all),
            [
                0.008_606_141_160_743_777,
                0.137_282_803_238_549_22,
                0.897_443_702_955_042_8,
                1.0,
                1.0,
                0.104_077_763_831_903_58,
                1.0,
                1.0,
                1.0,
            ],
        );
        let better: Vec<Option<Better>> = all.metrics.iter().map(|m| m.better).collect();
        assert_eq!(better, [Some(Planner), None, None, None, None, None]);
        assert!(all.metrics.iter().all(|m| m.family_tests == 9));
        // p1's 8 discordant pairs cannot reach 0.05 over 9 tests: 9 · 2 / 2^n < 0.05 from 9.
        let short: Vec<Option<u64>> = all.success.iter().map(|s| s.pairs_needed).collect();
        assert_eq!(short, [Some(9), None, None]);

        // family=bh: Benjamini-Hochberg within the families of `metric`.
        let bh = fleet_compare(&[("family", "bh")]);
        assert_eq!((bh.tests, bh.family), (9, Family::Bh));
        check(
            corrected(&bh),
            [
                0.002_868_713_720_247_925_7,
                0.029_417_743_551_117_69,
                0.224_360_925_738_760_7,
                0.805_813_368_701_575_2,
                0.654_559_298_700_963_4,
                0.029_417_743_551_117_69,
                0.867_187_5,
                1.0,
                1.0,
            ],
        );

        // runs=all: the failed runs' travel times are compared too, on every pair.
        let every = fleet_compare(&[("runs", "all")]);
        let tt: Vec<(u64, f64)> = every
            .metrics
            .iter()
            .filter(|m| m.metric == "travel_time")
            .map(|m| (m.pairs, m.wilcoxon_p.unwrap()))
            .collect();
        for ((pairs, p), want) in
            tt.iter()
                .zip([3.889_337_415_486_073_5e-5, 0.208_065_416_309_455_74, 1.0])
        {
            assert_eq!(*pairs, 24);
            assert!(close(*p, want, 1e-9), "{tt:?}");
        }
    }

    #[test]
    fn a_failed_runs_travel_time_is_compared_only_under_runs_all() {
        let reports = [
            run("dwa", "a1", "t1", Some(1), 10.0, true),
            run("rpp", "b1", "t1", Some(1), 9.0, true),
            // rpp failed early: a short travel time that says nothing.
            run("dwa", "a2", "t2", Some(1), 10.0, true),
            run("rpp", "b2", "t2", Some(1), 3.0, false),
        ];
        let by = |runs: &str| {
            let q = CompareQuery::from_query([
                ("baseline", "dwa"),
                ("metric", "travel_time,min_obstacle_distance"),
                ("runs", runs),
            ])
            .unwrap();
            let c = compare(&q, &reports);
            let pairs: Vec<(String, u64, Option<f64>)> = c
                .metrics
                .iter()
                .map(|m| (m.metric.clone(), m.pairs, m.median_difference))
                .collect();
            (pairs, c.success[0].pairs)
        };
        let (rows, success) = by("by_metric");
        assert_eq!(rows[0], ("travel_time".into(), 1, Some(-1.0)));
        // min_obstacle_distance is read on every run (1/tt here).
        assert_eq!(rows[1].1, 2);
        assert_eq!(success, 2);
        let (rows, success) = by("all");
        assert_eq!(rows[0], ("travel_time".into(), 2, Some(-4.0)));
        assert_eq!(success, 2);
    }

    #[test]
    fn relative_change_is_the_median_difference_over_the_baselines_median() {
        let mut reports = Vec::new();
        for (k, (b, p)) in [(10.0, 9.0), (20.0, 18.0), (30.0, 27.0)].iter().enumerate() {
            reports.push(run(
                "dwa",
                &format!("a{k}"),
                &format!("t{k}"),
                None,
                *b,
                true,
            ));
            reports.push(run(
                "rpp",
                &format!("b{k}"),
                &format!("t{k}"),
                None,
                *p,
                true,
            ));
        }
        let q = CompareQuery::from_query([("baseline", "dwa"), ("metric", "travel_time")]).unwrap();
        let c = compare(&q, &reports);
        let m = &c.metrics[0];
        // Differences -1, -2, -3: median -2; the baseline's median 20, the planner's 18.
        assert_eq!(
            (m.median_difference, m.baseline_median),
            (Some(-2.0), Some(20.0))
        );
        assert_eq!(m.planner_median, Some(18.0));
        assert_eq!(m.relative_change, Some(-0.1));
        let [lo, hi] = m.median_difference_ci95.unwrap();
        assert_eq!(m.relative_change_ci95, Some([lo / 20.0, hi / 20.0]));
        // 3 differences over 1 test: 2 / 2^n < 0.05 from n = 6.
        assert_eq!((m.family_tests, m.pairs_needed), (1, Some(6)));

        // A baseline median of 0: no relative change.
        let zero = [
            run("dwa", "a0", "t0", None, 0.0, true),
            run("rpp", "b0", "t0", None, 1.0, true),
        ];
        let m = &compare(&q, &zero).metrics[0];
        assert_eq!(
            (m.baseline_median, m.median_difference),
            (Some(0.0), Some(1.0))
        );
        assert_eq!((m.relative_change, m.relative_change_ci95), (None, None));
    }

    #[test]
    fn too_few_pairs_say_how_many_would_be_needed() {
        // 9 pairs, Holm over 3 tests: 3 · 2 / 2^9 = 0.0117 < 0.05: enough.
        assert_eq!(pairs_needed(9, 3), None);
        // Over 27 tests: 27 · 2 / 512 = 0.105; 27 · 2 / 2^n < 0.05 needs 2^n > 1080: n = 11.
        assert_eq!(pairs_needed(9, 27), Some(11));
        assert_eq!(pairs_needed(10, 27), Some(11));
        assert_eq!(pairs_needed(11, 27), None);
        // One test: 2^n > 40, n = 6; no test is taken as one.
        assert_eq!(pairs_needed(5, 1), Some(6));
        assert_eq!(pairs_needed(0, 0), Some(6));
        assert_eq!(pairs_needed(6, 1), None);
        assert!(pairs_needed(0, u64::MAX).is_some_and(|n| n <= 70));
        assert_eq!(smallest_p(0), 1.0);
        assert_eq!(smallest_p(1), 1.0);
        assert_eq!(smallest_p(9), 2.0 / 512.0);
        assert_eq!(smallest_p(u64::MAX), 0.0);
        // The bound is the exact tests' own smallest p-value.
        assert_eq!(wilcoxon(&[-1.0; 1][..]).map(|w| w.p), Some(smallest_p(1)));
        let d: Vec<f64> = (1..=9).map(|k| -(k as f64)).collect();
        assert_eq!(wilcoxon(&d).map(|w| w.p), Some(smallest_p(9)));
        assert_eq!(mcnemar_exact(0, 9), smallest_p(9));
    }

    fn going(
        planner: &str,
        id: &str,
        map: Option<&str>,
        goal: (f64, f64, f64),
        tt: f64,
    ) -> RunReport {
        let mut b = RunReport::builder("bot", id, planner)
            .goal(fleet_proto::report::Pose2D {
                x: goal.0,
                y: goal.1,
                theta: goal.2.to_radians(),
            })
            .outcome(Outcome::Reached)
            .times(id.len() as f64, 100.0)
            .metrics(Metrics {
                travel_time: Some(tt),
                ..Metrics::default()
            });
        if let Some(m) = map {
            b = b.map(m);
        }
        b.build()
    }

    #[test]
    fn runs_without_a_task_pair_on_the_task_derived_from_map_and_goal() {
        let mut named = going("rpp", "b9", Some("office02"), (3.5, -1.0, 90.0), 1.0);
        named.task = Some("derived:office02@3.5,-1.0,90".into());
        let reports = [
            // The same derived task (goals within the grid): paired.
            going("dwa", "a1", Some("office02"), (3.4, -1.1, 88.0), 10.0),
            going("rpp", "b1", Some("office02"), (3.6, -0.9, 92.0), 8.0),
            // Another goal on the same map: a task of its own.
            going("dwa", "a2", Some("office02"), (0.0, 0.0, -90.0), 10.0),
            going("rpp", "b2", Some("office02"), (0.1, 0.2, 270.0), 9.0),
            // A named task with a derived task's name never meets a derived one.
            named,
            // No map: no task, never paired.
            going("dwa", "a3", None, (1.0, 1.0, 0.0), 10.0),
            going("rpp", "b3", None, (1.0, 1.0, 0.0), 1.0),
            // A named task pairs as before.
            run("dwa", "a4", "t1", None, 10.0, true),
            run("rpp", "b4", "t1", None, 7.0, true),
        ];
        assert_eq!(
            derived_task(&reports[0]).as_deref(),
            Some("derived:office02@3.5,-1.0,90")
        );
        assert_eq!(
            derived_task(&reports[3]).as_deref(),
            Some("derived:office02@0.0,0.0,270")
        );
        let refs: Vec<&RunReport> = reports.iter().collect();
        let mut ids: Vec<(&str, &str)> = pairs(&refs, "rpp", "dwa")
            .iter()
            .map(|(a, b)| (a.run_id.as_str(), b.run_id.as_str()))
            .collect();
        ids.sort();
        assert_eq!(ids, [("b1", "a1"), ("b2", "a2"), ("b4", "a4")]);

        let q = CompareQuery::from_query([("baseline", "dwa"), ("metric", "travel_time")]).unwrap();
        let c = compare(&q, &reports);
        assert_eq!(
            (c.runs, c.runs_with_task, c.runs_with_derived_task),
            (9, 3, 4)
        );
        let m = &c.metrics[0];
        assert_eq!((m.pairs, m.pairs_on_derived_tasks), (3, 2));
        assert_eq!(
            (c.success[0].pairs, c.success[0].pairs_on_derived_tasks),
            (3, 2)
        );
    }
}
