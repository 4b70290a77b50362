//! The paired comparison's wire types: what `<prefix>/compare` takes ([`CompareQuery`], its
//! one parser) and answers ([`Comparison`]). The statistics behind them (pairing, bootstrap,
//! Wilcoxon, McNemar, Holm) are computed by the aggregator.
//!
//! ```json
//! {"filters": {...}, "baseline": "dwa", "seed": 24301, "runs": 40, "runs_with_task": 40,
//!  "tests": 3,
//!  "metrics": [{"planner": "rpp", "metric": "travel_time", "unit": "s",
//!    "lower_is_better": true, "pairs": 20, "median_difference": -1.5,
//!    "median_difference_ci95": [-2.0, -0.9], "wilcoxon_p": 0.0001,
//!    "wilcoxon_method": "exact", "rank_biserial": -0.9, "holm_p": 0.0003,
//!    "better": "planner"}],
//!  "success": [{"planner": "rpp", "pairs": 20, "both": 18, "baseline_only": 1,
//!    "planner_only": 1, "neither": 0, "planner_success_rate": 0.95,
//!    "baseline_success_rate": 0.95, "mcnemar_p": 1.0, "holm_p": 1.0, "better": null}]}
//! ```

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::metrics::AnyMetric;
use crate::stats::{FilterError, StatsFilter, MAX_QUERY_PARAMETERS, MAX_QUERY_VALUE_BYTES};

/// The bootstrap's seed when the query gives none.
pub const DEFAULT_SEED: u64 = 0x5eed;
/// The corrected p-value below which a difference counts.
pub const ALPHA: f64 = 0.05;
/// Most metrics one query may name.
pub const MAX_METRICS: usize = 16;

/// The query parameters of a comparison besides the statistics' filters.
pub const COMPARE_PARAMETERS: [&str; 3] = ["baseline", "metric", "seed"];

/// What a comparison compares.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CompareQuery {
    pub filter: StatsFilter,
    /// The baseline planner; `None`: the first planner by name.
    pub baseline: Option<String>,
    /// The metrics; empty: every metric with pairs.
    pub metrics: Vec<AnyMetric>,
    /// The bootstrap's seed.
    pub seed: u64,
}

/// Why a comparison query was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CompareError {
    #[error(transparent)]
    Filter(#[from] FilterError),
    #[error("unknown metric `{0}`")]
    UnknownMetric(String),
    #[error("more than {MAX_METRICS} metrics")]
    TooManyMetrics,
    #[error("`{name}` is given twice")]
    Repeated { name: &'static str },
    #[error("`seed={0}` is not a whole number from 0 to 2^64 - 1")]
    BadSeed(String),
    #[error("`{name}` has no value")]
    Empty { name: &'static str },
}

impl CompareQuery {
    /// Parses a comparison's parameters: `baseline`, `metric` (repeatable, or a list), `seed`,
    /// and the statistics' filters.
    pub fn from_query<'a>(
        params: impl IntoIterator<Item = (&'a str, &'a str)>,
    ) -> Result<CompareQuery, CompareError> {
        let mut q = CompareQuery {
            seed: DEFAULT_SEED,
            ..CompareQuery::default()
        };
        let mut rest = Vec::new();
        let mut seed_given = false;
        for (count, (name, value)) in params.into_iter().enumerate() {
            if count >= MAX_QUERY_PARAMETERS {
                return Err(FilterError::TooManyParameters.into());
            }
            if value.len() > MAX_QUERY_VALUE_BYTES {
                return Err(FilterError::ValueTooLong { name: name.into() }.into());
            }
            let value = value.trim();
            match name {
                "baseline" => {
                    if value.is_empty() {
                        return Err(CompareError::Empty { name: "baseline" });
                    }
                    if q.baseline.is_some() {
                        return Err(CompareError::Repeated { name: "baseline" });
                    }
                    q.baseline = Some(value.to_owned());
                }
                "metric" => {
                    for item in value.split([',', '|']).map(str::trim) {
                        if item.is_empty() {
                            continue;
                        }
                        let m = AnyMetric::from_name(item)
                            .ok_or_else(|| CompareError::UnknownMetric(item.to_owned()))?;
                        if !q.metrics.contains(&m) {
                            q.metrics.push(m);
                        }
                        if q.metrics.len() > MAX_METRICS {
                            return Err(CompareError::TooManyMetrics);
                        }
                    }
                }
                "seed" => {
                    if seed_given {
                        return Err(CompareError::Repeated { name: "seed" });
                    }
                    q.seed = value
                        .parse()
                        .map_err(|_| CompareError::BadSeed(value.to_owned()))?;
                    seed_given = true;
                }
                _ => rest.push((name, value)),
            }
        }
        q.filter = StatsFilter::from_query(rest)?;
        Ok(q)
    }

    /// The query as parameters, the inverse of [`CompareQuery::from_query`]: the filter's
    /// ([`StatsFilter::to_parameters`]), then `baseline`, `metric` and `seed`.
    pub fn to_query_pairs(&self) -> Vec<(String, String)> {
        let mut p = self.filter.to_parameters();
        if let Some(b) = &self.baseline {
            p.push(("baseline".into(), b.clone()));
        }
        if !self.metrics.is_empty() {
            let names: Vec<&str> = self.metrics.iter().map(|m| m.name()).collect();
            p.push(("metric".into(), names.join(",")));
        }
        p.push(("seed".into(), self.seed.to_string()));
        p
    }
}

/// One planner against the baseline on one metric.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MetricComparison {
    pub planner: String,
    pub metric: String,
    pub unit: String,
    pub lower_is_better: bool,
    /// Pairs where both runs define the metric.
    pub pairs: u64,
    /// Median of planner − baseline over the pairs.
    pub median_difference: Option<f64>,
    /// 95% interval of the median difference: the bootstrap's up to 100 pairs, order
    /// statistics' beyond.
    pub median_difference_ci95: Option<[f64; 2]>,
    /// Wilcoxon's signed-rank test, two-sided; `null` without a non-zero difference.
    pub wilcoxon_p: Option<f64>,
    /// `exact` or `normal`.
    pub wilcoxon_method: Option<WilcoxonMethod>,
    /// Matched-pairs rank-biserial correlation, in [-1, 1].
    pub rank_biserial: Option<f64>,
    /// Holm-corrected p-value over the answer's family of tests.
    pub holm_p: Option<f64>,
    /// `planner`, `baseline`, or `null` when the corrected p-value is not below 0.05.
    pub better: Option<Better>,
}

/// One planner's success rate against the baseline's, on the same pairs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SuccessComparison {
    pub planner: String,
    pub pairs: u64,
    /// Pairs where both reached the goal, only the baseline, only the planner, neither.
    pub both: u64,
    pub baseline_only: u64,
    pub planner_only: u64,
    pub neither: u64,
    pub planner_success_rate: Option<f64>,
    pub baseline_success_rate: Option<f64>,
    /// McNemar's exact test, two-sided.
    pub mcnemar_p: f64,
    pub holm_p: f64,
    /// `planner`, `baseline`, or `null` when the corrected p-value is not below 0.05.
    pub better: Option<Better>,
}

/// The answer of a comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Comparison {
    pub filters: StatsFilter,
    /// The baseline planner; `null` when there is no run.
    pub baseline: Option<String>,
    /// The bootstrap's seed.
    pub seed: u64,
    /// Runs selected, and those of them with a known task.
    pub runs: u64,
    pub runs_with_task: u64,
    /// Tests in the family Holm's correction covers.
    pub tests: u64,
    pub metrics: Vec<MetricComparison>,
    pub success: Vec<SuccessComparison>,
    /// Planners not compared because one answer compares at most 64 (by name, after the
    /// baseline); narrow the query with `planner=` to see them. Absent when none.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub planners_left_out: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// Which side of a comparison is better, when the difference counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Better {
    /// The planner compared with the baseline.
    Planner,
    /// The baseline.
    Baseline,
}

impl Better {
    /// The name on the wire: `planner` or `baseline`.
    pub fn name(self) -> &'static str {
        match self {
            Better::Planner => "planner",
            Better::Baseline => "baseline",
        }
    }
}

/// How Wilcoxon's p-value was computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum WilcoxonMethod {
    /// The exact distribution of W+ (few differences, no ties).
    Exact,
    /// The normal approximation, with the tie correction.
    Normal,
}

impl WilcoxonMethod {
    /// The name on the wire: `exact` or `normal`.
    pub fn name(self) -> &'static str {
        match self {
            WilcoxonMethod::Exact => "exact",
            WilcoxonMethod::Normal => "normal",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closed_sets_keep_their_names_on_the_wire() {
        for (b, name) in [(Better::Planner, "planner"), (Better::Baseline, "baseline")] {
            assert_eq!(serde_json::to_value(b).unwrap(), name);
            assert_eq!(b.name(), name);
            assert_eq!(serde_json::from_value::<Better>(name.into()).unwrap(), b);
        }
        for (m, name) in [
            (WilcoxonMethod::Exact, "exact"),
            (WilcoxonMethod::Normal, "normal"),
        ] {
            assert_eq!(serde_json::to_value(m).unwrap(), name);
            assert_eq!(m.name(), name);
        }
        assert!(serde_json::from_value::<Better>("both".into()).is_err());
    }

    #[test]
    fn compare_queries_parse_once() {
        let q = CompareQuery::from_query([
            ("baseline", "dwa"),
            ("metric", "travel_time,path_length"),
            ("seed", "7"),
            ("planner", "dwa,rpp"),
        ])
        .unwrap();
        assert_eq!(q.baseline.as_deref(), Some("dwa"));
        assert_eq!(q.metrics.len(), 2);
        assert_eq!(q.seed, 7);
        assert_eq!(q.filter.planner, ["dwa", "rpp"]);
        assert_eq!(CompareQuery::from_query([]).unwrap().seed, DEFAULT_SEED);
        assert!(matches!(
            CompareQuery::from_query([("seed", "-1")]),
            Err(CompareError::BadSeed(_))
        ));
        assert!(matches!(
            CompareQuery::from_query([("metric", "speed")]),
            Err(CompareError::UnknownMetric(_))
        ));
        assert!(matches!(
            CompareQuery::from_query([("baseline", "a"), ("baseline", "b")]),
            Err(CompareError::Repeated { .. })
        ));
        let back = CompareQuery::from_query(
            q.to_query_pairs()
                .iter()
                .map(|(k, v)| (k.as_str(), v.as_str())),
        )
        .unwrap();
        assert_eq!(back, q);
    }
}
