//! The paired comparison's wire types: what `<prefix>/compare` takes ([`CompareQuery`], its
//! one parser) and answers ([`Comparison`]), and the task a run without a named one is paired
//! on ([`derived_task`]). The statistics behind them (pairing, bootstrap, Wilcoxon, McNemar,
//! Holm, Benjamini-Hochberg) are computed by `fleet_core::stats::compare`.
//!
//! ```json
//! {"filters": {...}, "baseline": "dwa", "seed": 24301, "runs": 40, "runs_with_task": 30,
//!  "runs_with_derived_task": 10, "family": "metric", "tests": 2,
//!  "metrics": [{"planner": "rpp", "metric": "travel_time", "unit": "s",
//!    "lower_is_better": true, "pairs": 18, "pairs_on_derived_tasks": 4,
//!    "median_difference": -1.5, "median_difference_ci95": [-2.0, -0.9],
//!    "planner_median": 19.0, "baseline_median": 20.5, "relative_change": -0.073,
//!    "relative_change_ci95": [-0.098, -0.044], "wilcoxon_p": 0.0001,
//!    "wilcoxon_method": "exact", "rank_biserial": -0.9, "family_tests": 1,
//!    "holm_p": 0.0001, "better": "planner"}],
//!  "success": [{"planner": "rpp", "pairs": 20, "pairs_on_derived_tasks": 5, "both": 18,
//!    "baseline_only": 1, "planner_only": 1, "neither": 0, "planner_success_rate": 0.95,
//!    "baseline_success_rate": 0.95, "mcnemar_p": 1.0, "family_tests": 1, "holm_p": 1.0,
//!    "better": null, "pairs_needed": 6}]}
//! ```
//!
//! `holm_p` is the corrected p-value in the row's family whatever the correction: Holm's under
//! `family` `metric` and `all`, Benjamini-Hochberg's adjusted p-value under `bh` (the name is
//! kept for the clients that read it). `pairs_needed` is absent when the row has enough pairs.
//! Answers written before `family` existed read back as `family` `all` (what they computed),
//! their rows with `family_tests` 0 and the other added fields absent.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::metrics::AnyMetric;
use crate::report::RunReport;
use crate::stats::{FilterError, StatsFilter, MAX_QUERY_PARAMETERS, MAX_QUERY_VALUE_BYTES};

/// The bootstrap's seed when the query gives none.
pub const DEFAULT_SEED: u64 = 0x5eed;
/// The corrected p-value below which a difference counts.
pub const ALPHA: f64 = 0.05;
/// Most metrics one query may name.
pub const MAX_METRICS: usize = 16;

/// The query parameters of a comparison besides the statistics' filters.
pub const COMPARE_PARAMETERS: [&str; 4] = ["baseline", "metric", "family", "seed"];

/// The grid, in metres, a derived task rounds the goal's position to ([`derived_task`]).
pub const DERIVED_TASK_GRID_M: f64 = 0.5;
/// The step, in degrees, a derived task rounds the goal's heading to ([`derived_task`]).
pub const DERIVED_TASK_HEADING_DEG: f64 = 45.0;
/// The prefix of a derived task's name.
pub const DERIVED_TASK_PREFIX: &str = "derived:";

/// The task a run without a named task is paired on: `derived:<map>@<x>,<y>,<heading>`, its
/// map and its goal, the goal's position rounded to the nearest [`DERIVED_TASK_GRID_M`]
/// (`(v / grid).round() * grid`, halves away from zero, printed with one decimal) and its
/// heading (`goal.theta`, radians) to the nearest [`DERIVED_TASK_HEADING_DEG`] degrees in
/// [0, 360) (printed whole): `derived:office02@3.5,-1.0,90`. Negative zero prints as `0.0`.
///
/// `None` when the run names its task (named and derived tasks never mix), has no map (or an
/// empty map name), or its goal is not finite: such a run stays unpaired.
pub fn derived_task(report: &RunReport) -> Option<String> {
    if report.task.is_some() {
        return None;
    }
    let map = report.map.as_deref().filter(|m| !m.is_empty())?;
    let goal = &report.goal;
    if !(goal.x.is_finite() && goal.y.is_finite() && goal.theta.is_finite()) {
        return None;
    }
    // `+ 0.0` turns a negative zero into a positive one.
    let grid = |v: f64, step: f64| (v / step).round() * step + 0.0;
    let heading = grid(goal.theta.to_degrees(), DERIVED_TASK_HEADING_DEG).rem_euclid(360.0) + 0.0;
    Some(format!(
        "{DERIVED_TASK_PREFIX}{map}@{:.1},{:.1},{:.0}",
        grid(goal.x, DERIVED_TASK_GRID_M),
        grid(goal.y, DERIVED_TASK_GRID_M),
        heading
    ))
}

/// Which tests one multiple-testing correction covers (`family=`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Family {
    /// Holm's step-down correction within each metric, over the planners compared; the
    /// success rates (the McNemar tests of every planner) are a family of their own.
    #[default]
    Metric,
    /// Holm's step-down correction over every test of the answer.
    All,
    /// Benjamini-Hochberg's step-up adjustment (the false discovery rate) within each metric,
    /// the families of `metric`.
    Bh,
}

impl Family {
    /// The three families, the default first.
    pub const ALL: [Family; 3] = [Family::Metric, Family::All, Family::Bh];

    /// The name in queries and answers: `metric`, `all` or `bh`.
    pub fn name(self) -> &'static str {
        match self {
            Family::Metric => "metric",
            Family::All => "all",
            Family::Bh => "bh",
        }
    }

    /// The family of `name`; `None` for an unknown name.
    pub fn from_name(name: &str) -> Option<Family> {
        Family::ALL.into_iter().find(|f| f.name() == name)
    }

    /// What an answer written before `family` existed computed: Holm over every test.
    fn of_older_answers() -> Family {
        Family::All
    }
}

/// What a comparison compares.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CompareQuery {
    pub filter: StatsFilter,
    /// The baseline planner; `None`: the first planner by name.
    pub baseline: Option<String>,
    /// The metrics; empty: every metric with pairs.
    pub metrics: Vec<AnyMetric>,
    /// Which tests each correction covers; [`Family::Metric`] by default.
    pub family: Family,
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
    #[error("unknown family `{0}` (known: metric, all, bh)")]
    UnknownFamily(String),
}

impl CompareQuery {
    /// Parses a comparison's parameters: `baseline`, `metric` (repeatable, or a list),
    /// `family` (`metric`, `all` or `bh`), `seed`, and the statistics' filters.
    pub fn from_query<'a>(
        params: impl IntoIterator<Item = (&'a str, &'a str)>,
    ) -> Result<CompareQuery, CompareError> {
        let mut q = CompareQuery {
            seed: DEFAULT_SEED,
            ..CompareQuery::default()
        };
        let mut rest = Vec::new();
        let mut seed_given = false;
        let mut family_given = false;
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
                "family" => {
                    if value.is_empty() {
                        return Err(CompareError::Empty { name: "family" });
                    }
                    if family_given {
                        return Err(CompareError::Repeated { name: "family" });
                    }
                    q.family = Family::from_name(value)
                        .ok_or_else(|| CompareError::UnknownFamily(value.to_owned()))?;
                    family_given = true;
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
    /// ([`StatsFilter::to_parameters`]), then `baseline`, `metric`, `family` (only when not
    /// the default) and `seed`.
    pub fn to_query_pairs(&self) -> Vec<(String, String)> {
        let mut p = self.filter.to_parameters();
        if let Some(b) = &self.baseline {
            p.push(("baseline".into(), b.clone()));
        }
        if !self.metrics.is_empty() {
            let names: Vec<&str> = self.metrics.iter().map(|m| m.name()).collect();
            p.push(("metric".into(), names.join(",")));
        }
        if self.family != Family::default() {
            p.push(("family".into(), self.family.name().into()));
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
    /// Pairs where both runs define the metric as the query's `runs` rule reads it: under
    /// `by_metric`, a metric read on reached runs only is compared on pairs where both reached.
    pub pairs: u64,
    /// Of `pairs`, those on a derived task ([`derived_task`]).
    #[serde(default)]
    pub pairs_on_derived_tasks: u64,
    /// Median of planner − baseline over the pairs.
    pub median_difference: Option<f64>,
    /// 95% interval of the median difference: the bootstrap's up to 100 pairs, order
    /// statistics' beyond.
    pub median_difference_ci95: Option<[f64; 2]>,
    /// Median of the planner's values and of the baseline's, over the same pairs.
    #[serde(default)]
    pub planner_median: Option<f64>,
    #[serde(default)]
    pub baseline_median: Option<f64>,
    /// `median_difference / |baseline_median|`: -0.1 is 10 % less than the baseline; `null`
    /// when the baseline's median is 0 or absent.
    #[serde(default)]
    pub relative_change: Option<f64>,
    /// `median_difference_ci95 / |baseline_median|`, when `relative_change` is given.
    #[serde(default)]
    pub relative_change_ci95: Option<[f64; 2]>,
    /// Wilcoxon's signed-rank test, two-sided; `null` without a non-zero difference.
    pub wilcoxon_p: Option<f64>,
    /// `exact` or `normal`.
    pub wilcoxon_method: Option<WilcoxonMethod>,
    /// Matched-pairs rank-biserial correlation, in [-1, 1].
    pub rank_biserial: Option<f64>,
    /// Tests in this row's family (the answer's `family`), this row's included if it has one.
    #[serde(default)]
    pub family_tests: u64,
    /// The corrected p-value in the row's family: Holm's under `family` `metric` and `all`,
    /// Benjamini-Hochberg's adjusted p-value under `bh` (the name is kept for older clients).
    pub holm_p: Option<f64>,
    /// `planner`, `baseline`, or `null` when the corrected p-value is not below 0.05.
    pub better: Option<Better>,
    /// Too few pairs: the number of non-zero differences from which Wilcoxon's smallest
    /// p-value, `2 / 2^n`, times `family_tests` (Holm's first step, and Benjamini-Hochberg's
    /// bound), falls below 0.05; given only when the row has fewer. With fewer, the row can
    /// count only after other tests of its family have; when every row of a family is short,
    /// none can. Absent when the row has enough.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pairs_needed: Option<u64>,
}

/// One planner's success rate against the baseline's, on the same pairs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SuccessComparison {
    pub planner: String,
    /// Every pair, whatever the runs' outcomes.
    pub pairs: u64,
    /// Of `pairs`, those on a derived task ([`derived_task`]).
    #[serde(default)]
    pub pairs_on_derived_tasks: u64,
    /// Pairs where both reached the goal, only the baseline, only the planner, neither.
    pub both: u64,
    pub baseline_only: u64,
    pub planner_only: u64,
    pub neither: u64,
    pub planner_success_rate: Option<f64>,
    pub baseline_success_rate: Option<f64>,
    /// McNemar's exact test, two-sided.
    pub mcnemar_p: f64,
    /// Tests in this row's family: the McNemar tests of every planner, or every test of the
    /// answer under `family` `all`.
    #[serde(default)]
    pub family_tests: u64,
    /// The corrected p-value in the row's family (Benjamini-Hochberg's under `bh`).
    pub holm_p: f64,
    /// `planner`, `baseline`, or `null` when the corrected p-value is not below 0.05.
    pub better: Option<Better>,
    /// Too few discordant pairs (`baseline_only + planner_only`): the number from which
    /// McNemar's smallest p-value, `2 / 2^n`, times `family_tests` falls below 0.05; given
    /// only when the row has fewer (see [`MetricComparison::pairs_needed`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pairs_needed: Option<u64>,
}

/// The answer of a comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Comparison {
    pub filters: StatsFilter,
    /// The baseline planner; `null` when there is no run.
    pub baseline: Option<String>,
    /// The bootstrap's seed.
    pub seed: u64,
    /// Runs selected, those of them with a named task, and those with a task derived from
    /// their map and goal ([`derived_task`]; runs with neither are never paired).
    pub runs: u64,
    pub runs_with_task: u64,
    #[serde(default)]
    pub runs_with_derived_task: u64,
    /// Which tests each correction covers ([`Family`]); `all` in answers written before it.
    #[serde(default = "Family::of_older_answers")]
    pub family: Family,
    /// Tests in the answer (every Wilcoxon test with a p-value and every McNemar test); each
    /// row's `family_tests` says how many its correction covered.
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

    #[test]
    fn the_family_parses_round_trips_and_is_written_only_when_not_the_default() {
        assert_eq!(CompareQuery::from_query([]).unwrap().family, Family::Metric);
        for f in Family::ALL {
            let q = CompareQuery::from_query([("family", f.name())]).unwrap();
            assert_eq!(q.family, f);
            let pairs = q.to_query_pairs();
            let written = pairs.iter().any(|(k, _)| k == "family");
            assert_eq!(written, f != Family::Metric, "{pairs:?}");
            let back =
                CompareQuery::from_query(pairs.iter().map(|(k, v)| (k.as_str(), v.as_str())))
                    .unwrap();
            assert_eq!(back, q);
            assert_eq!(serde_json::to_value(f).unwrap(), f.name());
        }
        let err = CompareQuery::from_query([("family", "bonferroni")]).unwrap_err();
        assert_eq!(err, CompareError::UnknownFamily("bonferroni".into()));
        let text = err.to_string();
        for known in ["metric", "all", "bh"] {
            assert!(text.contains(known), "{text}");
        }
        assert_eq!(
            CompareQuery::from_query([("family", "all"), ("family", "bh")]),
            Err(CompareError::Repeated { name: "family" })
        );
        assert_eq!(
            CompareQuery::from_query([("family", " ")]),
            Err(CompareError::Empty { name: "family" })
        );
        assert!(COMPARE_PARAMETERS.contains(&"family"));
    }

    #[test]
    fn an_answer_written_before_the_families_reads_back_as_holm_over_all() {
        let old = r#"{"filters": {"planner": [], "map": [], "robot": [], "outcome": [],
            "since": null}, "baseline": "dwa", "seed": 1, "runs": 2, "runs_with_task": 2,
            "tests": 2,
            "metrics": [{"planner": "rpp", "metric": "travel_time", "unit": "s",
              "lower_is_better": true, "pairs": 1, "median_difference": -1.0,
              "median_difference_ci95": [-1.0, -1.0], "wilcoxon_p": 1.0,
              "wilcoxon_method": "exact", "rank_biserial": -1.0, "holm_p": 1.0,
              "better": null}],
            "success": [{"planner": "rpp", "pairs": 1, "both": 1, "baseline_only": 0,
              "planner_only": 0, "neither": 0, "planner_success_rate": 1.0,
              "baseline_success_rate": 1.0, "mcnemar_p": 1.0, "holm_p": 1.0,
              "better": null}]}"#;
        let c: Comparison = serde_json::from_str(old).unwrap();
        assert_eq!(c.family, Family::All);
        assert_eq!(c.runs_with_derived_task, 0);
        let m = &c.metrics[0];
        assert_eq!(
            (m.family_tests, m.pairs_needed, m.relative_change),
            (0, None, None)
        );
        // Written again, the added fields are there, `pairs_needed` only when given.
        let text = serde_json::to_string(&c).unwrap();
        for field in [
            "\"family\":\"all\"",
            "runs_with_derived_task",
            "family_tests",
            "relative_change_ci95",
            "baseline_median",
        ] {
            assert!(text.contains(field), "{field}: {text}");
        }
        assert!(!text.contains("pairs_needed"), "{text}");
    }

    fn at(map: Option<&str>, x: f64, y: f64, deg: f64) -> RunReport {
        let mut b = RunReport::builder("bot", "r1", "dwa").goal(crate::report::Pose2D {
            x,
            y,
            theta: deg.to_radians(),
        });
        if let Some(m) = map {
            b = b.map(m);
        }
        b.build()
    }

    #[test]
    fn derived_tasks_round_the_goal_to_half_metres_and_45_degrees() {
        let name = |map, x, y, deg| derived_task(&at(map, x, y, deg));
        let m = Some("office02");
        assert_eq!(
            name(m, 3.4, -1.1, 88.0).as_deref(),
            Some("derived:office02@3.5,-1.0,90")
        );
        // Halves away from zero; no negative zero, in position or heading.
        assert_eq!(
            name(m, -0.25, -0.2, -10.0).as_deref(),
            Some("derived:office02@-0.5,0.0,0")
        );
        assert_eq!(
            name(m, 0.24, 0.76, 22.4).as_deref(),
            Some("derived:office02@0.0,1.0,0")
        );
        // Headings in [0, 360): -90 is 270, 350 rounds to 360, which is 0.
        assert_eq!(
            name(m, 0.0, 0.0, -90.0).as_deref(),
            Some("derived:office02@0.0,0.0,270")
        );
        assert_eq!(
            name(m, 0.0, 0.0, 350.0).as_deref(),
            Some("derived:office02@0.0,0.0,0")
        );
        assert_eq!(
            name(m, 0.0, 0.0, -180.0).as_deref(),
            Some("derived:office02@0.0,0.0,180")
        );
        assert_eq!(
            name(m, 12.74, 100.0, 135.0 + 720.0).as_deref(),
            Some("derived:office02@12.5,100.0,135")
        );
        // No map, an empty map, a goal not finite, or a named task: none.
        assert_eq!(name(None, 1.0, 1.0, 0.0), None);
        assert_eq!(name(Some(""), 1.0, 1.0, 0.0), None);
        assert_eq!(name(m, f64::NAN, 1.0, 0.0), None);
        let mut named = at(m, 1.0, 1.0, 0.0);
        named.task = Some("t1".into());
        assert_eq!(derived_task(&named), None);
    }
}
