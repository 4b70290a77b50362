//! Fleet statistics: what an aggregator answers on `<prefix>/stats`, and the filter a query
//! selects runs with.
//!
//! ```json
//! {"filters": {"planner": [], "map": [], "robot": [], "outcome": [], "since": null},
//!  "runs": 12,
//!  "planners": [{"planner": "dwa", "runs": 12, "robots": 4,
//!    "outcomes": {"reached": 10, "collided": 1, "timeout": 1, "aborted": 0},
//!    "success_rate": 0.833, "success_rate_ci95": [0.552, 0.953],
//!    "metrics": {"min_obstacle_distance": {"n": 12, "mean": 0.41, ...}, ...all six...}}]}
//! ```
//!
//! Conventions:
//! - Each run counts once, by `(robot, run_id)`, however often it was delivered.
//! - A metric's summary covers the selected runs where the metric is defined (`n` may be
//!   smaller than `runs`); the statistics are those of [`MetricSummary`].
//! - `success_rate` is `reached / runs`, with the Wilson 95% interval.
//! - Planners are listed by name; a planner with no selected run is not listed.
//!
//! Stats from several aggregators are merged by their runs, not by their summaries: collect
//! the reports of each (`<prefix>/runs/**`), keep one per `(robot, run_id)`, and compute the
//! statistics over the union (`fleet_core::stats`, the one statistics engine).
//!
//! A query selects runs with [`StatsFilter::from_query`]: `planner`, `map`, `robot` and
//! `outcome` may each repeat or hold a list (`planner=dwa,teb`), and a run matches when it
//! matches every parameter given and, for each, one of its values. `since` keeps the runs that
//! started at or after a time (RFC 3339 or seconds since the Unix epoch, compared with
//! [`RunReport::began`]: the agent's wall-clock start, else the robot clock's `started_at`).

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::metrics::{AnyMetric, Metric, ReadOn};
use crate::report::{Outcome, RunReport};
use crate::summary::MetricSummary;

/// The query parameters [`StatsFilter::from_query`] knows, besides `label.<key>`.
pub const FILTER_PARAMETERS: [&str; 7] = [
    "planner", "map", "robot", "outcome", "since", "task", "runs",
];

/// Which runs the metrics of an answer are read on (`runs=`); every answer says which in its
/// `filters`. Which runs are *selected* is the other filters' business: this only says which
/// of the selected runs each metric's values come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunsRead {
    /// Each metric on the runs [`AnyMetric::read_on`] gives: safety, planning time, the BARN
    /// score and the counts over every run; efficiency and smoothness over reached runs.
    #[default]
    ByMetric,
    /// Every metric on every selected run (`runs=all`).
    All,
}

impl RunsRead {
    /// The name in queries and answers: `by_metric` or `all`.
    pub fn name(self) -> &'static str {
        match self {
            RunsRead::ByMetric => "by_metric",
            RunsRead::All => "all",
        }
    }

    /// Whether `metric` is read on a run that ended `outcome`.
    pub fn reads(self, metric: AnyMetric, outcome: Outcome) -> bool {
        self == RunsRead::All || metric.read_on() == ReadOn::EveryRun || outcome == Outcome::Reached
    }

    /// The value of `metric` of `report` as this rule reads it: `None` where the metric is
    /// undefined or not read on the run.
    pub fn value(self, metric: AnyMetric, report: &RunReport) -> Option<f64> {
        if self.reads(metric, report.outcome) {
            metric.get(&report.metrics, &report.extra_metrics)
        } else {
            None
        }
    }
}

/// The prefix of a label filter's parameter: `label.stack=humble,jazzy`.
pub const LABEL_PARAMETER: &str = "label.";

/// Which runs a statistics query covers. An empty list selects every value of its field.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StatsFilter {
    /// Planners to include; empty: all.
    #[serde(default)]
    pub planner: Vec<String>,
    /// Maps to include; empty: all. A run whose map is unknown (`null`) matches only when
    /// this list is empty.
    #[serde(default)]
    pub map: Vec<String>,
    /// Robots to include; empty: all.
    #[serde(default)]
    pub robot: Vec<String>,
    /// Outcomes to include; empty: all.
    #[serde(default)]
    pub outcome: Vec<Outcome>,
    /// Only runs with [`RunReport::began`] `>= since` (seconds since the Unix epoch).
    #[serde(default)]
    pub since: Option<f64>,
    /// Tasks to include; empty: all. A run without a task is task `unknown`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub task: Vec<String>,
    /// Per label key, the values to include (a run matches when its label has one of them;
    /// a run without the label does not match); empty: all.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub labels: BTreeMap<String, Vec<String>>,
    /// Which runs each metric is read on ([`RunsRead`]); `by_metric` when absent.
    #[serde(default)]
    pub runs: RunsRead,
}

/// Why a statistics query was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FilterError {
    #[error(
        "unknown query parameter `{name}` (known: planner, map, robot, outcome, since, task, \
         label.<key>, runs)"
    )]
    UnknownParameter { name: String },
    #[error("query parameter `{name}` has no value")]
    EmptyValue { name: String },
    #[error("unknown outcome `{value}` (known: reached, collided, timeout, aborted)")]
    UnknownOutcome { value: String },
    #[error("unknown `runs={value}` (known: by_metric, the default rule, and all)")]
    UnknownRuns { value: String },
    #[error(
        "`since={value}` is not a time: {reason} (give RFC 3339, e.g. 2026-12-13T04:00:00Z \
         or 2026-12-13T06:00:00+02:00, or seconds since the Unix epoch, e.g. 1797134400.5)"
    )]
    BadSince { value: String, reason: String },
    #[error("`since` is given twice (`{first}` and `{second}`)")]
    RepeatedSince { first: String, second: String },
    #[error("more than {MAX_QUERY_PARAMETERS} query parameters")]
    TooManyParameters,
    #[error("`{name}` has more than {MAX_QUERY_VALUES} values")]
    TooManyValues { name: String },
    #[error("a value of `{name}` is longer than {MAX_QUERY_VALUE_BYTES} bytes")]
    ValueTooLong { name: String },
    #[error("the query's parameters are {0} bytes (at most {MAX_QUERY_BYTES})")]
    QueryTooLong(usize),
}

/// Longest query, all its parameters, in bytes: checked before they are split.
pub const MAX_QUERY_BYTES: usize = 64 * 1024;

/// A query's parameters, `bytes` long, against [`MAX_QUERY_BYTES`].
pub fn check_query_size(bytes: usize) -> Result<(), FilterError> {
    if bytes > MAX_QUERY_BYTES {
        return Err(FilterError::QueryTooLong(bytes));
    }
    Ok(())
}

/// A query's parameters (`name=value`) as the query parsers take them: separated by `;`,
/// Zenoh's separator, or by `&`, a URL's, which people type (`planner=rpp&map=office02` is
/// two parameters, not the planner `rpp&map=office02`); a name without `=` has an empty value.
/// Refused beyond [`MAX_QUERY_BYTES`] bytes before anything is split; at most one more pair
/// than [`MAX_QUERY_PARAMETERS`] is split off (the parsers refuse it).
pub fn query_pairs(parameters: &str) -> Result<Vec<(String, String)>, FilterError> {
    check_query_size(parameters.len())?;
    Ok(parameters
        .split([';', '&'])
        .filter(|p| !p.is_empty())
        .take(MAX_QUERY_PARAMETERS + 1)
        .map(|p| {
            let (name, value) = p.split_once('=').unwrap_or((p, ""));
            (name.to_owned(), value.to_owned())
        })
        .collect())
}

/// Most parameters one query may have (each of its filters, `group_by`, a comparison's).
pub const MAX_QUERY_PARAMETERS: usize = 64;

/// Most values one filter may list (`planner=a,b,...`, over its repetitions).
pub const MAX_QUERY_VALUES: usize = 256;

/// Longest value of one query parameter, in bytes.
pub const MAX_QUERY_VALUE_BYTES: usize = 16 * 1024;

impl StatsFilter {
    /// Parses the parameters of a query (`planner=dwa,teb&outcome=reached&since=...`, already
    /// split into name/value pairs and unescaped by the caller). Lists are separated by `,`
    /// or `|` (Zenoh's list separator); blanks around items are ignored. Unknown parameters,
    /// unknown outcomes and times that do not parse are errors.
    pub fn from_query<'a>(
        params: impl IntoIterator<Item = (&'a str, &'a str)>,
    ) -> Result<StatsFilter, FilterError> {
        let mut filter = StatsFilter::default();
        let mut since_text: Option<String> = None;
        for (count, (name, value)) in params.into_iter().enumerate() {
            if count >= MAX_QUERY_PARAMETERS {
                return Err(FilterError::TooManyParameters);
            }
            if value.len() > MAX_QUERY_VALUE_BYTES {
                return Err(FilterError::ValueTooLong { name: name.into() });
            }
            // At most one more item than a list may hold is split off: a value of a
            // thousand items costs no more than one of MAX_QUERY_VALUES + 1.
            let items: Vec<&str> = value
                .split([',', '|'])
                .map(str::trim)
                .filter(|s| !s.is_empty())
                .take(MAX_QUERY_VALUES + 1)
                .collect();
            if items.len() > MAX_QUERY_VALUES {
                return Err(FilterError::TooManyValues { name: name.into() });
            }
            if items.is_empty() {
                if FILTER_PARAMETERS.contains(&name) || name.starts_with(LABEL_PARAMETER) {
                    return Err(FilterError::EmptyValue { name: name.into() });
                }
                return Err(FilterError::UnknownParameter { name: name.into() });
            }
            if let Some(key) = name.strip_prefix(LABEL_PARAMETER) {
                if crate::task::check_label_key(key).is_err() {
                    return Err(FilterError::UnknownParameter { name: name.into() });
                }
                let values = filter.labels.entry(key.to_owned()).or_default();
                push_unique(values, &items);
                if values.len() > MAX_QUERY_VALUES {
                    return Err(FilterError::TooManyValues { name: name.into() });
                }
                continue;
            }
            match name {
                "task" => push_unique(&mut filter.task, &items),
                "planner" => push_unique(&mut filter.planner, &items),
                "map" => push_unique(&mut filter.map, &items),
                "robot" => push_unique(&mut filter.robot, &items),
                "outcome" => {
                    for item in items {
                        let outcome = Outcome::from_name(item)
                            .ok_or_else(|| FilterError::UnknownOutcome { value: item.into() })?;
                        if !filter.outcome.contains(&outcome) {
                            filter.outcome.push(outcome);
                        }
                    }
                }
                "since" => {
                    let text = value.trim();
                    if let Some(first) = &since_text {
                        return Err(FilterError::RepeatedSince {
                            first: first.clone(),
                            second: text.into(),
                        });
                    }
                    filter.since = Some(parse_time(text)?);
                    since_text = Some(text.into());
                }
                "runs" => {
                    filter.runs = match value.trim() {
                        "all" => RunsRead::All,
                        "by_metric" => RunsRead::ByMetric,
                        other => {
                            return Err(FilterError::UnknownRuns {
                                value: other.into(),
                            })
                        }
                    }
                }
                _ => return Err(FilterError::UnknownParameter { name: name.into() }),
            }
            let values = match name {
                "task" => filter.task.len(),
                "planner" => filter.planner.len(),
                "map" => filter.map.len(),
                "robot" => filter.robot.len(),
                _ => 0,
            };
            if values > MAX_QUERY_VALUES {
                return Err(FilterError::TooManyValues { name: name.into() });
            }
        }
        Ok(filter)
    }

    /// The filter as query parameters, the inverse of [`StatsFilter::from_query`]
    /// (`planner=dwa,teb&since=1797134400`); empty for the filter that selects everything.
    /// Values are not escaped.
    pub fn to_query_string(&self) -> String {
        let parts: Vec<String> = self
            .to_parameters()
            .into_iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect();
        parts.join("&")
    }

    /// The filter as name/value pairs, the inverse of [`StatsFilter::from_query`]: what a
    /// client puts in a selector ([`crate::keys::selector`]).
    pub fn to_parameters(&self) -> Vec<(String, String)> {
        let mut parts = Vec::new();
        for (name, values) in [
            ("planner", &self.planner),
            ("map", &self.map),
            ("robot", &self.robot),
        ] {
            if !values.is_empty() {
                parts.push((name.to_owned(), values.join(",")));
            }
        }
        if !self.outcome.is_empty() {
            let names: Vec<&str> = self.outcome.iter().map(|o| o.name()).collect();
            parts.push(("outcome".to_owned(), names.join(",")));
        }
        if let Some(since) = self.since {
            parts.push(("since".to_owned(), since.to_string()));
        }
        if !self.task.is_empty() {
            parts.push(("task".to_owned(), self.task.join(",")));
        }
        for (key, values) in &self.labels {
            parts.push((format!("{LABEL_PARAMETER}{key}"), values.join(",")));
        }
        if self.runs != RunsRead::default() {
            parts.push(("runs".to_owned(), self.runs.name().to_owned()));
        }
        parts
    }

    /// Whether the filter selects every run.
    pub fn is_everything(&self) -> bool {
        self.planner.is_empty()
            && self.map.is_empty()
            && self.robot.is_empty()
            && self.outcome.is_empty()
            && self.since.is_none()
            && self.task.is_empty()
            && self.labels.is_empty()
    }

    /// Whether the filter selects on a run's task or labels (which the statistics index does
    /// not keep in buckets).
    pub fn selects_task_or_labels(&self) -> bool {
        !(self.task.is_empty() && self.labels.is_empty())
    }

    /// Whether `report` is one of the runs the filter selects.
    pub fn matches(&self, report: &RunReport) -> bool {
        (self.planner.is_empty() || self.planner.contains(&report.planner))
            && (self.map.is_empty()
                || report
                    .map
                    .as_deref()
                    .is_some_and(|m| self.map.iter().any(|f| f == m)))
            && (self.robot.is_empty() || self.robot.contains(&report.robot))
            && (self.outcome.is_empty() || self.outcome.contains(&report.outcome))
            && self.since.is_none_or(|since| report.began() >= since)
            && (self.task.is_empty() || self.task.iter().any(|t| t == report.task_or_unknown()))
            && self.labels.iter().all(|(key, values)| {
                report
                    .labels
                    .get(key)
                    .is_some_and(|v| values.iter().any(|w| w == v))
            })
    }
}

/// A query on `<prefix>/stats`: which runs, and the fields to group them by if `group_by` is
/// given (then the answer is [`crate::groups::GroupedStats`], else [`FleetStats`]). The one
/// parser of these parameters: the aggregator's queryable and the command line both take it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StatsQuery {
    pub filter: StatsFilter,
    /// The fields to group by (at most [`crate::groups::MAX_GROUP_FIELDS`]); `None`: the
    /// per-planner statistics.
    pub group_by: Option<Vec<crate::groups::GroupField>>,
}

/// Why a statistics query was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatsQueryError {
    #[error(transparent)]
    Filter(#[from] FilterError),
    #[error(transparent)]
    Group(#[from] crate::groups::GroupError),
    #[error("`group_by` is given twice")]
    RepeatedGroupBy,
}

impl StatsQuery {
    /// Parses a query's parameters: `group_by` (see
    /// [`crate::groups::GroupField::parse_list`]) and the filter's
    /// ([`StatsFilter::from_query`]).
    pub fn from_query<'a>(
        params: impl IntoIterator<Item = (&'a str, &'a str)>,
    ) -> Result<StatsQuery, StatsQueryError> {
        let mut group_by = None;
        let mut rest = Vec::new();
        for (count, (name, value)) in params.into_iter().enumerate() {
            if count >= MAX_QUERY_PARAMETERS {
                return Err(FilterError::TooManyParameters.into());
            }
            if name == crate::groups::GROUP_BY_PARAMETER {
                if group_by.is_some() {
                    return Err(StatsQueryError::RepeatedGroupBy);
                }
                if value.len() > MAX_QUERY_VALUE_BYTES {
                    return Err(FilterError::ValueTooLong { name: name.into() }.into());
                }
                group_by = Some(crate::groups::GroupField::parse_list(value)?);
            } else {
                rest.push((name, value));
            }
        }
        Ok(StatsQuery {
            filter: StatsFilter::from_query(rest)?,
            group_by,
        })
    }

    /// The query as parameters, the inverse of [`StatsQuery::from_query`].
    pub fn to_query_pairs(&self) -> Vec<(String, String)> {
        let mut p = Vec::new();
        if let Some(fields) = &self.group_by {
            let names: Vec<String> = fields.iter().map(|f| f.name()).collect();
            p.push((
                crate::groups::GROUP_BY_PARAMETER.to_owned(),
                names.join(","),
            ));
        }
        p.extend(self.filter.to_parameters());
        p
    }
}

/// The items of list values as a query takes them: split on `,` or `|`, blanks around items
/// trimmed, empty items left out, each item once, in order.
pub fn list_items<'a>(values: impl IntoIterator<Item = &'a str>) -> Vec<String> {
    let mut out = Vec::new();
    for value in values {
        let items: Vec<&str> = value
            .split([',', '|'])
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .collect();
        push_unique(&mut out, &items);
    }
    out
}

fn push_unique(list: &mut Vec<String>, items: &[&str]) {
    for item in items {
        if !list.iter().any(|x| x == item) {
            list.push((*item).to_owned());
        }
    }
}

/// Parses a time: seconds since the Unix epoch, or RFC 3339 with `Z` or an offset (what
/// `since` takes).
pub fn parse_time(text: &str) -> Result<f64, FilterError> {
    let bad = |reason: String| FilterError::BadSince {
        value: text.into(),
        reason,
    };
    if text.is_empty() {
        return Err(bad("it is empty".into()));
    }
    if let Ok(seconds) = text.parse::<f64>() {
        return if seconds.is_finite() {
            Ok(seconds)
        } else {
            Err(bad("the number is not finite".into()))
        };
    }
    use time::format_description::well_known::Rfc3339;
    match time::OffsetDateTime::parse(text, &Rfc3339) {
        // Whole seconds and the fraction apart: exact for whole and binary fractions.
        Ok(t) => Ok(t.unix_timestamp() as f64 + f64::from(t.nanosecond()) / 1e9),
        Err(e) => Err(bad(format!(
            "neither a number of seconds nor an RFC 3339 time ({e})"
        ))),
    }
}

/// How the selected runs of a planner ended.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct OutcomeCounts {
    pub reached: u64,
    pub collided: u64,
    pub timeout: u64,
    pub aborted: u64,
}

impl OutcomeCounts {
    /// The count of one outcome.
    pub fn get(&self, outcome: Outcome) -> u64 {
        match outcome {
            Outcome::Reached => self.reached,
            Outcome::Collided => self.collided,
            Outcome::Timeout => self.timeout,
            Outcome::Aborted => self.aborted,
        }
    }

    /// Adds `n` runs that ended with `outcome`.
    pub fn add(&mut self, outcome: Outcome, n: u64) {
        match outcome {
            Outcome::Reached => self.reached += n,
            Outcome::Collided => self.collided += n,
            Outcome::Timeout => self.timeout += n,
            Outcome::Aborted => self.aborted += n,
        }
    }

    /// All runs counted.
    pub fn total(&self) -> u64 {
        self.reached + self.collided + self.timeout + self.aborted
    }
}

/// The summaries of the six metrics, in report order.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MetricSummaries {
    pub min_obstacle_distance: MetricSummary,
    pub time_in_danger: MetricSummary,
    pub travel_time: MetricSummary,
    pub mean_planning_time: MetricSummary,
    pub path_smoothness: MetricSummary,
    pub velocity_smoothness: MetricSummary,
}

impl MetricSummaries {
    /// Builds the six summaries from a function of the metric.
    pub fn from_fn(mut f: impl FnMut(Metric) -> MetricSummary) -> MetricSummaries {
        MetricSummaries {
            min_obstacle_distance: f(Metric::MinObstacleDistance),
            time_in_danger: f(Metric::TimeInDanger),
            travel_time: f(Metric::TravelTime),
            mean_planning_time: f(Metric::MeanPlanningTime),
            path_smoothness: f(Metric::PathSmoothness),
            velocity_smoothness: f(Metric::VelocitySmoothness),
        }
    }

    /// The summary of one metric.
    pub fn get(&self, metric: Metric) -> &MetricSummary {
        match metric {
            Metric::MinObstacleDistance => &self.min_obstacle_distance,
            Metric::TimeInDanger => &self.time_in_danger,
            Metric::TravelTime => &self.travel_time,
            Metric::MeanPlanningTime => &self.mean_planning_time,
            Metric::PathSmoothness => &self.path_smoothness,
            Metric::VelocitySmoothness => &self.velocity_smoothness,
        }
    }
}

/// The statistics of one planner over the selected runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PlannerStats {
    pub planner: String,
    /// Selected runs of this planner.
    pub runs: u64,
    /// Distinct robots among them.
    pub robots: u64,
    pub outcomes: OutcomeCounts,
    /// `reached / runs`; `null` without runs.
    pub success_rate: Option<f64>,
    /// Wilson score 95% interval of the success rate.
    pub success_rate_ci95: Option<[f64; 2]>,
    pub metrics: MetricSummaries,
}

/// The answer to a statistics query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FleetStats {
    /// The filter the query asked for.
    pub filters: StatsFilter,
    /// Selected runs, all planners together.
    pub runs: u64,
    /// One entry per planner with selected runs, by name.
    pub planners: Vec<PlannerStats>,
}

impl FleetStats {
    /// The statistics of one planner, if it has selected runs.
    pub fn planner(&self, name: &str) -> Option<&PlannerStats> {
        self.planners.iter().find(|p| p.planner == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::Metrics;
    use crate::report::RunReport;

    fn q(s: &str) -> Result<StatsFilter, FilterError> {
        let pairs: Vec<(&str, &str)> = s
            .split('&')
            .filter(|p| !p.is_empty())
            .map(|p| p.split_once('=').unwrap_or((p, "")))
            .collect();
        StatsFilter::from_query(pairs)
    }

    fn report(robot: &str, run: &str, planner: &str, outcome: Outcome, t: f64) -> RunReport {
        RunReport::builder(robot, run, planner)
            .map("office02")
            .outcome(outcome)
            .times(t, t + 10.0)
            .records(10)
            .metrics(Metrics {
                travel_time: Some(t),
                ..Metrics::default()
            })
            .build()
    }

    #[test]
    fn lists_repeat_and_split() {
        let f =
            q("planner=dwa,teb&planner=apf| dwa&outcome=reached,collided&map=a&robot=r1").unwrap();
        assert_eq!(f.planner, ["dwa", "teb", "apf"]);
        assert_eq!(f.outcome, [Outcome::Reached, Outcome::Collided]);
        assert_eq!(f.map, ["a"]);
        assert_eq!(f.robot, ["r1"]);
        assert_eq!(f.since, None);
        assert!(q("").unwrap().is_everything());
        let back = q(&f.to_query_string()).unwrap();
        assert_eq!(back, f);
    }

    #[test]
    fn since_takes_rfc3339_and_epoch_seconds() {
        let z = q("since=2026-12-13T04:00:00Z").unwrap().since.unwrap();
        let off = q("since=2026-12-13T06:00:00+02:00").unwrap().since.unwrap();
        let frac = q("since=2026-12-13T04:00:00.25Z").unwrap().since.unwrap();
        assert_eq!(z, 1_797_134_400.0);
        assert_eq!(off, z);
        assert_eq!(frac, z + 0.25);
        assert_eq!(
            q("since=1797134400.5").unwrap().since,
            Some(1_797_134_400.5)
        );
        assert_eq!(q("since=0").unwrap().since, Some(0.0));
    }

    #[test]
    fn bad_queries_say_what_is_wrong() {
        let e = q("outcome=reached,crashed").unwrap_err();
        assert_eq!(
            e,
            FilterError::UnknownOutcome {
                value: "crashed".into()
            }
        );
        assert!(e.to_string().contains("crashed"), "{e}");
        let e = q("since=yesterday").unwrap_err();
        assert!(
            matches!(&e, FilterError::BadSince { value, .. } if value == "yesterday"),
            "{e}"
        );
        assert!(e.to_string().contains("RFC 3339"), "{e}");
        assert!(matches!(
            q("since=2026-13-13T04:00:00Z"),
            Err(FilterError::BadSince { .. })
        ));
        assert!(matches!(
            q("since=1e999"),
            Err(FilterError::BadSince { .. })
        ));
        assert!(matches!(q("since=1-2"), Err(FilterError::BadSince { .. })));
        let e = q("planer=dwa").unwrap_err();
        assert_eq!(
            e,
            FilterError::UnknownParameter {
                name: "planer".into()
            }
        );
        assert!(e.to_string().contains("planer"));
        assert!(matches!(q("planner="), Err(FilterError::EmptyValue { .. })));
        assert!(matches!(
            q("since=1&since=2"),
            Err(FilterError::RepeatedSince { .. })
        ));
    }

    #[test]
    fn stats_queries_parse_once_and_are_bounded() {
        let pairs = [
            ("group_by", "planner,map"),
            ("task", "a/1"),
            ("planner", "dwa"),
        ];
        let q = StatsQuery::from_query(pairs).unwrap();
        assert_eq!(q.filter.task, ["a/1"]);
        assert_eq!(q.group_by.as_ref().map(Vec::len), Some(2));
        let back = StatsQuery::from_query(
            q.to_query_pairs()
                .iter()
                .map(|(k, v)| (k.as_str(), v.as_str())),
        )
        .unwrap();
        assert_eq!(back, q);
        assert_eq!(
            StatsQuery::from_query([("group_by", "map"), ("group_by", "task")]),
            Err(StatsQueryError::RepeatedGroupBy)
        );
        assert!(matches!(
            StatsQuery::from_query([("group_by", "speed")]),
            Err(StatsQueryError::Group(_))
        ));
        assert!(matches!(
            StatsQuery::from_query([("planer", "dwa")]),
            Err(StatsQueryError::Filter(
                FilterError::UnknownParameter { .. }
            ))
        ));
        assert_eq!(StatsQuery::from_query([]).unwrap(), StatsQuery::default());
        // Hostile sizes: too many parameters, values, bytes.
        let many: Vec<(&str, &str)> = (0..=MAX_QUERY_PARAMETERS).map(|_| ("map", "a")).collect();
        assert_eq!(
            StatsFilter::from_query(many.iter().copied()),
            Err(FilterError::TooManyParameters)
        );
        let list = vec!["x"; MAX_QUERY_VALUES + 1]
            .iter()
            .enumerate()
            .map(|(i, _)| format!("r{i}"))
            .collect::<Vec<_>>()
            .join(",");
        assert!(matches!(
            StatsFilter::from_query([("robot", list.as_str())]),
            Err(FilterError::TooManyValues { .. })
        ));
        assert!(matches!(
            StatsFilter::from_query([("label.stack", list.as_str())]),
            Err(FilterError::TooManyValues { .. })
        ));
        let long = "a".repeat(MAX_QUERY_VALUE_BYTES + 1);
        assert!(matches!(
            StatsFilter::from_query([("map", long.as_str())]),
            Err(FilterError::ValueTooLong { .. })
        ));
    }

    #[test]
    fn since_takes_the_wall_clock_start_when_the_report_has_one() {
        let since = StatsFilter {
            since: Some(1_700_000_000.0),
            ..StatsFilter::default()
        };
        // A simulator's run: its clock restarted at 0; the agent's wall clock says today.
        let mut r = RunReport::builder("bot", "run1", "dwa")
            .times(3.0, 40.0)
            .build();
        assert!(!since.matches(&r));
        r.started_wall = Some(1_700_000_100.0);
        assert!(since.matches(&r));
        assert_eq!(r.began(), 1_700_000_100.0);
        r.started_wall = Some(1_600_000_000.0);
        assert!(!since.matches(&r));
    }

    #[test]
    fn matches_every_given_parameter() {
        let r = report("r1", "a", "dwa", Outcome::Reached, 100.0);
        assert!(StatsFilter::default().matches(&r));
        assert!(q("planner=teb,dwa&outcome=reached&since=100")
            .unwrap()
            .matches(&r));
        assert!(!q("since=100.5").unwrap().matches(&r));
        assert!(!q("robot=r2").unwrap().matches(&r));
        assert!(!q("map=other").unwrap().matches(&r));
        let mut no_map = r.clone();
        no_map.map = None;
        assert!(!q("map=office02").unwrap().matches(&no_map));
        assert!(StatsFilter::default().matches(&no_map));
    }

    #[test]
    fn tasks_and_labels_filter_and_old_filters_serialise_as_before() {
        let r = RunReport::builder("r1", "a", "dwa")
            .task("office02/1")
            .label("stack", "humble")
            .build();
        let old = RunReport::builder("r1", "b", "dwa").build();
        let f = q("task=office02/1&label.stack=humble,jazzy").unwrap();
        assert_eq!(f.task, ["office02/1"]);
        assert_eq!(f.labels["stack"], ["humble", "jazzy"]);
        assert!(f.matches(&r) && !f.matches(&old));
        assert!(!q("label.stack=jazzy").unwrap().matches(&r));
        assert!(!q("label.other=x").unwrap().matches(&r));
        // A report without a task is task `unknown`.
        assert!(q("task=unknown").unwrap().matches(&old));
        assert_eq!(q(&f.to_query_string()).unwrap(), f);
        assert!(matches!(
            q("label.a b=x"),
            Err(FilterError::UnknownParameter { .. })
        ));
        assert!(matches!(
            q("label.stack="),
            Err(FilterError::EmptyValue { .. })
        ));
        // The default filter's JSON is what it always was, and says which runs the metrics
        // are read on; a filter of an older client (without `runs`) reads as the default.
        let old_json = r#"{"planner":[],"map":[],"robot":[],"outcome":[],"since":null}"#;
        assert_eq!(
            serde_json::to_string(&StatsFilter::default()).unwrap(),
            old_json.replace('}', r#","runs":"by_metric"}"#)
        );
        let old: StatsFilter = serde_json::from_str(old_json).unwrap();
        assert_eq!(old, StatsFilter::default());
    }

    #[test]
    fn parameters_are_separated_by_semicolons_or_ampersands() {
        let pairs = query_pairs("planner=rpp&map=office02;outcome=reached;;flag").unwrap();
        let pairs: Vec<(&str, &str)> = pairs
            .iter()
            .map(|(k, v)| (k.as_str(), v.as_str()))
            .collect();
        assert_eq!(
            pairs,
            [
                ("planner", "rpp"),
                ("map", "office02"),
                ("outcome", "reached"),
                ("flag", "")
            ]
        );
        let f = StatsFilter::from_query(pairs[..3].iter().copied()).unwrap();
        assert_eq!(
            (f.planner.as_slice(), f.map.as_slice()),
            (&["rpp".to_owned()][..], &["office02".to_owned()][..])
        );
        let many = "a=1&".repeat(1000);
        assert_eq!(query_pairs(&many).unwrap().len(), MAX_QUERY_PARAMETERS + 1);
        assert!(query_pairs(&"x".repeat(MAX_QUERY_BYTES + 1)).is_err());
    }

    #[test]
    fn runs_all_reads_every_metric_on_every_run_and_round_trips() {
        let f = q("runs=all&planner=dwa").unwrap();
        assert_eq!(f.runs, RunsRead::All);
        assert_eq!(q(&f.to_query_string()).unwrap(), f);
        assert_eq!(q("runs=by_metric").unwrap(), StatsFilter::default());
        assert!(q("").unwrap().to_parameters().is_empty());
        assert!(matches!(
            q("runs=reached"),
            Err(FilterError::UnknownRuns { .. })
        ));
        let failed = RunReport::builder("bot", "r1", "dwa")
            .outcome(Outcome::Aborted)
            .metrics(Metrics {
                travel_time: Some(4.0),
                min_obstacle_distance: Some(0.3),
                ..Metrics::default()
            })
            .build();
        let travel = AnyMetric::Mrpb(Metric::TravelTime);
        let distance = AnyMetric::Mrpb(Metric::MinObstacleDistance);
        assert_eq!(RunsRead::ByMetric.value(travel, &failed), None);
        assert_eq!(RunsRead::ByMetric.value(distance, &failed), Some(0.3));
        assert_eq!(RunsRead::All.value(travel, &failed), Some(4.0));
    }
}
