//! Statistics grouped by any of a run's planner, map, task, robot or labels: what an
//! aggregator answers on `<prefix>/stats?group_by=planner,map` and what
//! `fleet-aggregator stats --group-by` prints.
//!
//! ```json
//! {"filters": {...}, "group_by": ["planner", "map"], "runs": 12,
//!  "groups": [{"key": {"planner": "dwa", "map": "office02"}, "runs": 6, "robots": 2,
//!    "outcomes": {...}, "success_rate": 0.833, "success_rate_ci95": [0.44, 0.97],
//!    "metrics": {...the six...}, "extra_metrics": {"path_length": {...}, ...}}]}
//! ```
//!
//! Groups are listed in the order of their keys; a run without a map or a task is in the
//! group `unknown` of that field, a run without a label in the group `unknown` of that
//! label. The summaries are those of [`MetricSummary`], as in [`crate::stats`].

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::report::{RunReport, UNKNOWN_TASK};
use crate::stats::{MetricSummaries, OutcomeCounts, StatsFilter};
use crate::summary::MetricSummary;

/// The query parameter of grouped statistics.
pub const GROUP_BY_PARAMETER: &str = "group_by";

/// Most fields one query may group by.
pub const MAX_GROUP_FIELDS: usize = 4;

/// Most groups one answer may hold (a query whose runs fall into more is refused: filter
/// first, or group by fewer fields).
pub const MAX_GROUPS: usize = 10_000;

/// A field runs are grouped by.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum GroupField {
    Planner,
    Map,
    Task,
    Robot,
    /// A label, by key (`label.stack`).
    Label(String),
}

/// Why a `group_by` was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GroupError {
    #[error("cannot group by `{0}` (known: planner, map, task, robot, label.<key>)")]
    Unknown(String),
    #[error("`group_by` has no field")]
    Empty,
    #[error("`group_by` has more than {MAX_GROUP_FIELDS} fields")]
    TooMany,
    #[error("`group_by` names `{0}` twice")]
    Repeated(String),
    #[error(
        "`group_by` gives more than {MAX_GROUPS} groups of the selected runs: filter them \
         first, or group by fewer fields"
    )]
    TooManyGroups,
}

impl GroupField {
    /// The field's name: `planner`, `map`, `task`, `robot`, `label.<key>`.
    pub fn name(&self) -> String {
        match self {
            GroupField::Planner => "planner".into(),
            GroupField::Map => "map".into(),
            GroupField::Task => "task".into(),
            GroupField::Robot => "robot".into(),
            GroupField::Label(k) => format!("{}{k}", crate::stats::LABEL_PARAMETER),
        }
    }

    /// The field named `name`.
    pub fn from_name(name: &str) -> Result<GroupField, GroupError> {
        Ok(match name {
            "planner" => GroupField::Planner,
            "map" => GroupField::Map,
            "task" => GroupField::Task,
            "robot" => GroupField::Robot,
            _ => match name.strip_prefix(crate::stats::LABEL_PARAMETER) {
                Some(key) if crate::task::check_label_key(key).is_ok() => {
                    GroupField::Label(key.to_owned())
                }
                _ => return Err(GroupError::Unknown(name.to_owned())),
            },
        })
    }

    /// The run's value of this field (`unknown` where it has none).
    pub fn value_of<'a>(&self, report: &'a RunReport) -> &'a str {
        match self {
            GroupField::Planner => &report.planner,
            GroupField::Map => report.map.as_deref().unwrap_or(UNKNOWN_TASK),
            GroupField::Task => report.task_or_unknown(),
            GroupField::Robot => &report.robot,
            GroupField::Label(k) => report.labels.get(k).map_or(UNKNOWN_TASK, |v| v.as_str()),
        }
    }

    /// Parses a list of fields (`planner,map`, items separated by `,` or `|`).
    pub fn parse_list(text: &str) -> Result<Vec<GroupField>, GroupError> {
        let mut fields = Vec::new();
        for item in text
            .split([',', '|'])
            .map(str::trim)
            .filter(|s| !s.is_empty())
        {
            let f = GroupField::from_name(item)?;
            if fields.contains(&f) {
                return Err(GroupError::Repeated(item.to_owned()));
            }
            fields.push(f);
        }
        if fields.is_empty() {
            return Err(GroupError::Empty);
        }
        if fields.len() > MAX_GROUP_FIELDS {
            return Err(GroupError::TooMany);
        }
        Ok(fields)
    }
}

/// The statistics of one group of runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GroupStats {
    /// The group's value of each field grouped by, by field name.
    pub key: BTreeMap<String, String>,
    pub runs: u64,
    pub robots: u64,
    pub outcomes: OutcomeCounts,
    pub success_rate: Option<f64>,
    pub success_rate_ci95: Option<[f64; 2]>,
    /// The six MRPB metrics.
    pub metrics: MetricSummaries,
    /// The extra metrics, by name.
    pub extra_metrics: BTreeMap<String, MetricSummary>,
}

/// The answer to a grouped statistics query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GroupedStats {
    pub filters: StatsFilter,
    /// The fields grouped by, in the query's order.
    pub group_by: Vec<String>,
    pub runs: u64,
    pub groups: Vec<GroupStats>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_group_by_is_an_error() {
        assert_eq!(
            GroupField::parse_list("planer"),
            Err(GroupError::Unknown("planer".into()))
        );
        assert_eq!(GroupField::parse_list(" , "), Err(GroupError::Empty));
        assert_eq!(
            GroupField::parse_list("map,map"),
            Err(GroupError::Repeated("map".into()))
        );
        assert_eq!(
            GroupField::parse_list("planner,map,task,robot,label.x"),
            Err(GroupError::TooMany)
        );
        assert!(GroupField::parse_list("label.a;b").is_err());
    }
}
