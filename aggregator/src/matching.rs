//! What a question matched: the values of a filter or a baseline that match no run, each said
//! with the values the runs do have, so that a typo (`--planner DWA`, `--map office2`) is a
//! warning naming what there is, not a silent empty answer. Sans-IO: the known values come
//! from reports (archives) or from grouped answers (the running aggregators, through
//! [`crate::client::fleet_known`]).

use std::collections::BTreeSet;

use fleet_edge::format::visible;
use fleet_proto::groups::{GroupField, GroupedStats};
use fleet_proto::report::RunReport;
use fleet_proto::stats::StatsFilter;

/// Most known values a warning lists; the others are counted.
pub const MAX_LISTED: usize = 24;

/// The values the runs have, per field a filter names.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Known {
    pub planners: BTreeSet<String>,
    pub maps: BTreeSet<String>,
    pub robots: BTreeSet<String>,
    pub tasks: BTreeSet<String>,
}

/// The fields of a filter whose values [`unmatched`] checks.
pub const CHECKED_FIELDS: [GroupField; 4] = [
    GroupField::Planner,
    GroupField::Map,
    GroupField::Robot,
    GroupField::Task,
];

impl Known {
    /// The values of `reports`.
    pub fn of_reports<'a>(reports: impl IntoIterator<Item = &'a RunReport>) -> Known {
        let mut known = Known::default();
        for r in reports {
            for field in &CHECKED_FIELDS {
                known.insert(field, field.value_of(r));
            }
        }
        known
    }

    /// Adds the values of `field` that the groups of `grouped` (grouped by `field`) have.
    pub fn add_groups(&mut self, field: &GroupField, grouped: &GroupedStats) {
        let name = field.name();
        for g in &grouped.groups {
            if let Some(v) = g.key.get(&name) {
                self.insert(field, v);
            }
        }
    }

    fn insert(&mut self, field: &GroupField, value: &str) {
        if let Some(set) = self.of_mut(field) {
            if !set.contains(value) {
                set.insert(value.to_owned());
            }
        }
    }

    fn of_mut(&mut self, field: &GroupField) -> Option<&mut BTreeSet<String>> {
        match field {
            GroupField::Planner => Some(&mut self.planners),
            GroupField::Map => Some(&mut self.maps),
            GroupField::Robot => Some(&mut self.robots),
            GroupField::Task => Some(&mut self.tasks),
            GroupField::Label(_) => None,
        }
    }

    fn of(&self, field: &GroupField) -> Option<&BTreeSet<String>> {
        match field {
            GroupField::Planner => Some(&self.planners),
            GroupField::Map => Some(&self.maps),
            GroupField::Robot => Some(&self.robots),
            GroupField::Task => Some(&self.tasks),
            GroupField::Label(_) => None,
        }
    }
}

/// The fields `filter` names values of, among [`CHECKED_FIELDS`]: those whose known values
/// [`unmatched`] needs.
pub fn named_fields(filter: &StatsFilter) -> Vec<GroupField> {
    CHECKED_FIELDS
        .into_iter()
        .filter(|f| !values_of(filter, f).is_empty())
        .collect()
}

fn values_of<'a>(filter: &'a StatsFilter, field: &GroupField) -> &'a [String] {
    match field {
        GroupField::Planner => &filter.planner,
        GroupField::Map => &filter.map,
        GroupField::Robot => &filter.robot,
        GroupField::Task => &filter.task,
        GroupField::Label(_) => &[],
    }
}

/// One warning per value of `filter` that no run has, naming the values the runs have
/// (`planner DWA matches no run; known planners: dwa, rpp, teb`). Names are escaped
/// ([`visible`]).
pub fn unmatched(filter: &StatsFilter, known: &Known) -> Vec<String> {
    let mut warnings = Vec::new();
    for field in CHECKED_FIELDS {
        let Some(set) = known.of(&field) else {
            continue;
        };
        for value in values_of(filter, &field) {
            // A run without a task has the task `unknown` ([`GroupField::value_of`]).
            if !set.contains(value.as_str()) {
                warnings.push(format!(
                    "{} {} matches no run; {}",
                    field.name(),
                    visible(value),
                    listed(&field, set)
                ));
            }
        }
    }
    warnings
}

/// A warning when `baseline` is none of the known planners.
pub fn unknown_baseline(baseline: &str, known: &Known) -> Option<String> {
    (!known.planners.contains(baseline)).then(|| {
        format!(
            "baseline {} matches no run; {}",
            visible(baseline),
            listed(&GroupField::Planner, &known.planners)
        )
    })
}

/// `known planners: a, b, c` (at most [`MAX_LISTED`], then how many more), or `there is no
/// run` when there is none.
fn listed(field: &GroupField, set: &BTreeSet<String>) -> String {
    if set.is_empty() {
        return "there is no run".to_owned();
    }
    let mut names: Vec<String> = set
        .iter()
        .take(MAX_LISTED)
        .map(|v| visible(v).into_owned())
        .collect();
    if set.len() > MAX_LISTED {
        names.push(format!("and {} more", set.len() - MAX_LISTED));
    }
    let plural = match field {
        GroupField::Planner => "planners",
        GroupField::Map => "maps",
        GroupField::Robot => "robots",
        GroupField::Task => "tasks",
        GroupField::Label(_) => "values",
    };
    format!("known {plural}: {}", names.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(robot: &str, id: &str, planner: &str, map: &str) -> RunReport {
        RunReport::builder(robot, id, planner).map(map).build()
    }

    #[test]
    fn a_typo_is_named_with_what_there_is() {
        let reports = [
            run("bot1", "r1", "dwa", "office02"),
            run("bot2", "r2", "teb", "narrow_graph"),
        ];
        let known = Known::of_reports(&reports);
        let filter = StatsFilter::from_query([
            ("planner", "DWA,teb"),
            ("map", "office2"),
            ("task", "unknown"),
        ])
        .unwrap();
        assert_eq!(
            named_fields(&filter),
            [GroupField::Planner, GroupField::Map, GroupField::Task]
        );
        assert_eq!(
            unmatched(&filter, &known),
            [
                "planner DWA matches no run; known planners: dwa, teb",
                "map office2 matches no run; known maps: narrow_graph, office02",
            ]
        );
        assert_eq!(
            unknown_baseline("TEB", &known).as_deref(),
            Some("baseline TEB matches no run; known planners: dwa, teb")
        );
        assert_eq!(unknown_baseline("teb", &known), None);
        assert_eq!(
            unmatched(&filter, &Known::default())[0],
            "planner DWA matches no run; there is no run"
        );
    }

    #[test]
    fn names_from_outside_are_escaped_and_long_lists_cut() {
        let reports: Vec<RunReport> = (0..30)
            .map(|i| run("bot", &format!("r{i}"), &format!("p{i:02}"), "m"))
            .collect();
        let known = Known::of_reports(&reports);
        let filter = StatsFilter::from_query([("planner", "x\u{1b}[2J")]).unwrap();
        let w = &unmatched(&filter, &known)[0];
        assert!(w.starts_with("planner x\\u{1b}[2J matches no run; known planners: p00, p01"));
        assert!(w.ends_with("p23, and 6 more"), "{w}");
    }
}
