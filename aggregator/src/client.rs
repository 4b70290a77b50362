//! Fleet statistics from the running aggregators, for any Rust client: the queries that
//! `fleet-aggregator stats` and `compare` make ([`fleet_stats`], [`fleet_grouped`],
//! [`fleet_compare`]: the same queryables any client asks), and the merge of several
//! aggregators' answers ([`merge`], [`distinct_runs`]), which needs no network.
//!
//! One aggregator's answer (on `<prefix>/stats`, with or without `group_by`, or on
//! `<prefix>/compare`) is the fleet's. Several aggregators (one per site, say) may have
//! collected the same runs: their answers cannot be added, so, by the one merge rule, their
//! runs (`<prefix>/runs/**`, the same filter) are merged by `(robot, run_id)`, each counted
//! once (the first report kept), the merge refused when fewer distinct runs arrived than one
//! aggregator alone counts, and the answer computed over the distinct runs by the statistics
//! engine (`fleet_core::stats`: `FleetStats::from_reports`, `GroupedStats::from_reports`) or
//! the comparison ([`crate::compare::compare`]).

use std::time::Duration;

use fleet_core::stats::{FleetStatsOf, GroupedStatsOf};
use fleet_edge::format::visible;
use fleet_proto::compare::{CompareQuery, Comparison};
use fleet_proto::groups::{GroupField, GroupedStats};
use fleet_proto::keys;
use fleet_proto::report::RunReport;
use fleet_proto::stats::{FleetStats, StatsFilter, StatsQuery};
use serde::de::DeserializeOwned;
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::{ConsolidationMode, QueryTarget, Reply};
use zenoh::Session;

/// What several aggregators answered.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Answers {
    /// Each aggregator's statistics, from `<prefix>/stats`.
    pub stats: Vec<FleetStats>,
    /// The name of the aggregator of each of `stats`, as its answer's attachment says it
    /// ([`answerer`]).
    pub aggregators: Vec<String>,
    /// Their collected runs, from `<prefix>/runs/**`, all together: a run that several
    /// aggregators collected comes once from each.
    pub reports: Vec<RunReport>,
    /// Answers to the run query that were not run reports (left out).
    pub unreadable: u64,
}

/// The merged statistics of several aggregators, and how they were merged.
#[derive(Debug, Clone, PartialEq)]
pub struct Merged {
    /// The statistics of the distinct runs.
    pub stats: FleetStats,
    /// Aggregators that answered.
    pub aggregators: usize,
    /// Their names, as their answers say them.
    pub names: Vec<String>,
    /// Their runs added up (a run collected by two counted twice).
    pub answered: u64,
    /// Collected runs received, before merging.
    pub collected: usize,
    /// Answers to the run query that were not run reports (left out).
    pub unreadable: u64,
}

/// Aggregators' names for a terminal, comma-separated, control characters escaped.
fn shown_names(names: &[String]) -> String {
    names
        .iter()
        .map(|n| visible(n).into_owned())
        .collect::<Vec<_>>()
        .join(", ")
}

impl std::fmt::Display for Merged {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} aggregators ({}) answered with {} runs in all; their {} collected runs merged \
             by (robot, run_id) into {} distinct runs",
            self.aggregators,
            shown_names(&self.names),
            self.answered,
            self.collected,
            self.stats.runs
        )?;
        if self.unreadable > 0 {
            write!(f, " ({} unreadable answers left out)", self.unreadable)?;
        }
        Ok(())
    }
}

/// Why several aggregators' answers do not merge.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MergeError {
    /// Fewer distinct runs arrived than one aggregator alone counts: runs never disappear
    /// from an aggregator, so answers were lost on the way.
    #[error(
        "the aggregators' runs did not all arrive ({distinct} distinct, but one aggregator \
         alone counts {most})"
    )]
    Undercount { distinct: u64, most: u64 },
}

/// Merges several aggregators' answers: the statistics of their runs under `filter`, each
/// `(robot, run_id)` counted once (the first report of a run kept). Refuses a merge with fewer
/// distinct runs than one of the aggregators counts.
pub fn merge(filter: &StatsFilter, answers: &Answers) -> Result<Merged, MergeError> {
    let stats = FleetStats::from_reports(filter, &answers.reports);
    let most = answers.stats.iter().map(|a| a.runs).max().unwrap_or(0);
    if stats.runs < most {
        return Err(MergeError::Undercount {
            distinct: stats.runs,
            most,
        });
    }
    Ok(Merged {
        aggregators: answers.stats.len(),
        names: answers.aggregators.clone(),
        answered: answers.stats.iter().map(|a| a.runs).sum(),
        collected: answers.reports.len(),
        unreadable: answers.unreadable,
        stats,
    })
}

/// The fleet's statistics, from one aggregator or merged from several.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    /// The one aggregator's statistics, and its name.
    One {
        stats: FleetStats,
        aggregator: String,
    },
    /// Several aggregators' runs, merged.
    Merged(Merged),
}

impl Answer {
    /// The statistics.
    pub fn stats(&self) -> &FleetStats {
        match self {
            Answer::One { stats, .. } => stats,
            Answer::Merged(m) => &m.stats,
        }
    }

    /// The names of the aggregators that answered.
    pub fn aggregators(&self) -> Vec<&str> {
        match self {
            Answer::One { aggregator, .. } => vec![aggregator.as_str()],
            Answer::Merged(m) => m.names.iter().map(String::as_str).collect(),
        }
    }

    /// The statistics, owned.
    pub fn into_stats(self) -> FleetStats {
        match self {
            Answer::One { stats, .. } => stats,
            Answer::Merged(m) => m.stats,
        }
    }
}

/// Why the aggregators gave no statistics.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The query could not be sent (its reason in the message, not as a source, so that a
    /// report of the chain does not say it twice).
    #[error("cannot query {selector}: {error}")]
    Query {
        selector: String,
        error: zenoh::Error,
    },
    #[error("the aggregator refused the query: {why}")]
    Refused { why: String },
    #[error("an aggregator refused {selector}: {why}")]
    RunsRefused { selector: String, why: String },
    #[error("no aggregator answered on {prefix}/stats within {:.1} s", timeout.as_secs_f64())]
    NoAnswer { prefix: String, timeout: Duration },
    #[error(
        "the aggregators' runs did not all arrive within {:.1} s ({distinct} distinct, but one \
         aggregator alone counts {most})",
        timeout.as_secs_f64()
    )]
    Incomplete {
        timeout: Duration,
        distinct: u64,
        most: u64,
    },
}

/// Asks `<prefix>/stats` of every aggregator, waiting `timeout` for the answers. With one
/// answer, that is the fleet's statistics; with several, their runs are asked for too
/// (`<prefix>/runs/**`, same filter) and merged ([`merge`]).
pub async fn fleet_stats(
    session: &Session,
    prefix: &str,
    filter: &StatsFilter,
    timeout: Duration,
) -> Result<Answer, ClientError> {
    let selector = keys::selector(&keys::stats(prefix), &filter.to_parameters());
    let replies = ask(session, &selector, timeout).await?;
    let mut answers = Answers::default();
    while let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => match serde_json::from_slice(&sample.payload().to_bytes()) {
                Ok(s) => {
                    answers.stats.push(s);
                    answers.aggregators.push(answerer(sample));
                }
                Err(e) => tracing::warn!("an aggregator's answer is not statistics: {e}"),
            },
            Err(e) => {
                let why = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                return Err(ClientError::Refused { why });
            }
        }
    }
    match answers.stats.len() {
        0 => {
            return Err(ClientError::NoAnswer {
                prefix: prefix.to_owned(),
                timeout,
            })
        }
        1 => {
            return Ok(Answer::One {
                stats: answers.stats.remove(0),
                aggregator: answers.aggregators.remove(0),
            })
        }
        _ => {}
    }
    (answers.reports, answers.unreadable) = collected(session, prefix, filter, timeout).await?;
    match merge(filter, &answers) {
        Ok(merged) => Ok(Answer::Merged(merged)),
        Err(MergeError::Undercount { distinct, most }) => Err(ClientError::Incomplete {
            timeout,
            distinct,
            most,
        }),
    }
}

/// The name of the aggregator that sent a statistics answer: its attachment, when that is a
/// name an aggregator may have (a key chunk of at most 64 bytes); `(unnamed)` otherwise.
pub fn answerer(sample: &zenoh::sample::Sample) -> String {
    sample
        .attachment()
        .and_then(|a| String::from_utf8(a.to_bytes().into_owned()).ok())
        .filter(|name| name.len() <= 64 && fleet_proto::keys::check_chunk("name", name).is_ok())
        .unwrap_or_else(|| "(unnamed)".to_owned())
}

/// The distinct runs under `filter` of every aggregator (`<prefix>/runs/**`), each
/// `(robot, run_id)` once (the first report kept), checked against the aggregators' own
/// counts (`<prefix>/stats`): what grouped statistics and comparisons are computed from.
pub async fn fleet_runs(
    session: &Session,
    prefix: &str,
    filter: &StatsFilter,
    timeout: Duration,
) -> Result<Vec<RunReport>, ClientError> {
    let selector = keys::selector(&keys::stats(prefix), &filter.to_parameters());
    let answers: Vec<(FleetStats, String)> = answers_of(session, &selector, timeout).await?;
    let most = most_runs(&answers, |s| s.runs, prefix, timeout)?;
    let (runs, _) = merged_runs(session, prefix, filter, most, timeout).await?;
    Ok(runs)
}

/// The most runs any one answer covers; no answer is an error.
fn most_runs<T>(
    answers: &[(T, String)],
    runs_of: impl Fn(&T) -> u64,
    prefix: &str,
    timeout: Duration,
) -> Result<u64, ClientError> {
    answers
        .iter()
        .map(|(a, _)| runs_of(a))
        .max()
        .ok_or_else(|| ClientError::NoAnswer {
            prefix: prefix.to_owned(),
            timeout,
        })
}

/// Every aggregator's runs under `filter` merged by the one rule, refused when fewer than
/// `most`; and how many runs were collected before merging.
async fn merged_runs(
    session: &Session,
    prefix: &str,
    filter: &StatsFilter,
    most: u64,
    timeout: Duration,
) -> Result<(Vec<RunReport>, usize), ClientError> {
    let (reports, _) = collected(session, prefix, filter, timeout).await?;
    let n = reports.len();
    Ok((distinct_checked(reports, filter, most, timeout)?, n))
}

/// An answer of the aggregators: one aggregator's, or computed from several aggregators'
/// runs merged by the one rule (see the module doc).
#[derive(Debug, Clone, PartialEq)]
pub enum Served<T> {
    /// The one aggregator's answer, and its name.
    One { answer: T, aggregator: String },
    /// Several aggregators answered: their runs merged.
    Merged {
        answer: T,
        /// Their names, as their answers say them.
        aggregators: Vec<String>,
        /// Collected runs received, before merging.
        collected: usize,
        /// Distinct runs under the filter.
        distinct: usize,
    },
}

impl<T> Served<T> {
    /// The answer.
    pub fn answer(&self) -> &T {
        match self {
            Served::One { answer, .. } | Served::Merged { answer, .. } => answer,
        }
    }

    /// The answer, owned.
    pub fn into_answer(self) -> T {
        match self {
            Served::One { answer, .. } | Served::Merged { answer, .. } => answer,
        }
    }

    /// What answered, in words: `answered by aggregator main`, or how the runs were merged.
    pub fn how(&self) -> String {
        match self {
            Served::One { aggregator, .. } => {
                format!("answered by aggregator {}", visible(aggregator))
            }
            Served::Merged {
                aggregators,
                collected,
                distinct,
                ..
            } => format!(
                "{} aggregators ({}) answered; their {collected} collected runs merged by \
                 (robot, run_id) into {distinct} distinct runs",
                aggregators.len(),
                shown_names(aggregators)
            ),
        }
    }
}

/// Grouped statistics (`query.group_by` given) from `<prefix>/stats?group_by=...`: one
/// aggregator's answer, or several aggregators' runs merged and grouped.
pub async fn fleet_grouped(
    session: &Session,
    prefix: &str,
    query: &StatsQuery,
    timeout: Duration,
) -> Result<Served<GroupedStats>, ClientError> {
    let selector = keys::selector(&keys::stats(prefix), &query.to_query_pairs());
    let fields = query.group_by.clone().unwrap_or_default();
    served(
        session,
        prefix,
        &selector,
        &query.filter,
        timeout,
        |a: &GroupedStats| a.runs,
        |runs| GroupedStats::from_reports(&query.filter, &fields, runs),
    )
    .await
}

/// The values the fleet's runs have for `fields`: each aggregator's
/// `<prefix>/stats?group_by=<field>`, their groups' keys united (no merge of runs needed).
/// What a filter's typo is told it could have been ([`crate::matching`]).
pub async fn fleet_known(
    session: &Session,
    prefix: &str,
    fields: &[GroupField],
    timeout: Duration,
) -> Result<crate::matching::Known, ClientError> {
    let mut known = crate::matching::Known::default();
    for field in fields {
        let query = StatsQuery {
            filter: StatsFilter::default(),
            group_by: Some(vec![field.clone()]),
        };
        let selector = keys::selector(&keys::stats(prefix), &query.to_query_pairs());
        let answers: Vec<(GroupedStats, String)> = answers_of(session, &selector, timeout).await?;
        for (grouped, _) in &answers {
            known.add_groups(field, grouped);
        }
    }
    Ok(known)
}

/// The paired comparison from `<prefix>/compare`: one aggregator's answer, or several
/// aggregators' runs merged and compared.
pub async fn fleet_compare(
    session: &Session,
    prefix: &str,
    query: &CompareQuery,
    timeout: Duration,
) -> Result<Served<Comparison>, ClientError> {
    let selector = keys::selector(&keys::compare(prefix), &query.to_query_pairs());
    served(
        session,
        prefix,
        &selector,
        &query.filter,
        timeout,
        |a: &Comparison| a.runs,
        |runs| crate::compare::compare(query, runs),
    )
    .await
}

/// Asks `selector` of every aggregator; with several answers, their runs under `filter`
/// merged and `compute`d. `runs_of` says how many runs an answer covers (the merge must have
/// as many).
async fn served<T: DeserializeOwned>(
    session: &Session,
    prefix: &str,
    selector: &str,
    filter: &StatsFilter,
    timeout: Duration,
    runs_of: impl Fn(&T) -> u64,
    compute: impl FnOnce(&[RunReport]) -> T,
) -> Result<Served<T>, ClientError> {
    let mut answers: Vec<(T, String)> = answers_of(session, selector, timeout).await?;
    if answers.len() == 1 {
        if let Some((answer, aggregator)) = answers.pop() {
            return Ok(Served::One { answer, aggregator });
        }
    }
    let most = most_runs(&answers, runs_of, prefix, timeout)?;
    let (runs, collected) = merged_runs(session, prefix, filter, most, timeout).await?;
    Ok(Served::Merged {
        answer: compute(&runs),
        aggregators: answers.into_iter().map(|(_, name)| name).collect(),
        collected,
        distinct: runs.len(),
    })
}

/// The merge rule: each `(robot, run_id)` once (the first report kept), then the runs
/// `filter` selects.
pub fn distinct_runs(reports: Vec<RunReport>, filter: &StatsFilter) -> Vec<RunReport> {
    let mut seen = std::collections::HashSet::new();
    reports
        .into_iter()
        .filter(|r| seen.insert((r.robot.clone(), r.run_id.clone())) && filter.matches(r))
        .collect()
}

/// [`distinct_runs`], refused when fewer than `most` (what one aggregator alone counts).
fn distinct_checked(
    reports: Vec<RunReport>,
    filter: &StatsFilter,
    most: u64,
    timeout: Duration,
) -> Result<Vec<RunReport>, ClientError> {
    let runs = distinct_runs(reports, filter);
    if (runs.len() as u64) < most {
        return Err(ClientError::Incomplete {
            timeout,
            distinct: runs.len() as u64,
            most,
        });
    }
    Ok(runs)
}

/// Every aggregator's answer on `selector`, with its name; an error reply refuses the query.
async fn answers_of<T: DeserializeOwned>(
    session: &Session,
    selector: &str,
    timeout: Duration,
) -> Result<Vec<(T, String)>, ClientError> {
    let replies = ask(session, selector, timeout).await?;
    let mut answers = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => match serde_json::from_slice(&sample.payload().to_bytes()) {
                Ok(a) => answers.push((a, answerer(sample))),
                Err(e) => tracing::warn!("an aggregator's answer on {selector} is unreadable: {e}"),
            },
            Err(e) => {
                let why = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                return Err(ClientError::Refused { why });
            }
        }
    }
    Ok(answers)
}

/// The runs every aggregator collected under `filter` (`<prefix>/runs/**`), as they came (a
/// run collected by two comes twice), and how many answers were not run reports.
async fn collected(
    session: &Session,
    prefix: &str,
    filter: &StatsFilter,
    timeout: Duration,
) -> Result<(Vec<RunReport>, u64), ClientError> {
    let selector = keys::selector(&keys::collected_runs(prefix), &filter.to_parameters());
    let replies = ask(session, &selector, timeout).await?;
    let (mut reports, mut unreadable) = (Vec::new(), 0);
    while let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => match serde_json::from_slice(&sample.payload().to_bytes()) {
                Ok(r) => reports.push(r),
                Err(e) => {
                    unreadable += 1;
                    tracing::warn!("{} is not a run report: {e}", sample.key_expr());
                }
            },
            Err(e) => {
                let why = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                return Err(ClientError::RunsRefused { selector, why });
            }
        }
    }
    Ok((reports, unreadable))
}

/// Asks every aggregator on `selector`, their replies taken as they come for `timeout`.
async fn ask(
    session: &Session,
    selector: &str,
    timeout: Duration,
) -> Result<FifoChannelHandler<Reply>, ClientError> {
    session
        .get(selector)
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(timeout)
        .await
        .map_err(|error| ClientError::Query {
            selector: selector.to_owned(),
            error,
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{run, travel_time};

    fn report(robot: &str, run_id: &str, planner: &str, travel_time_s: f64) -> RunReport {
        run(robot, run_id, planner)
            .map("office02")
            .metrics(travel_time(travel_time_s))
            .build()
    }

    /// Two sites: a has 5 runs, b has 4, 2 of them the same: 7 distinct runs.
    fn two_sites() -> (Vec<RunReport>, Vec<RunReport>, Vec<RunReport>) {
        let only_a: Vec<RunReport> = (0..3)
            .map(|k| report("a1", &format!("r{k}"), "dwa", 10.0 + f64::from(k)))
            .collect();
        let only_b: Vec<RunReport> = (0..2)
            .map(|k| report("b1", &format!("r{k}"), "teb", 20.0 + f64::from(k)))
            .collect();
        let both: Vec<RunReport> = (0..2)
            .map(|k| report("ab", &format!("r{k}"), "dwa", 30.0 + f64::from(k)))
            .collect();
        (only_a, only_b, both)
    }

    fn answers_of(sites: &[Vec<RunReport>]) -> Answers {
        let all = StatsFilter::default();
        Answers {
            stats: sites
                .iter()
                .map(|runs| FleetStats::from_reports(&all, runs))
                .collect(),
            aggregators: (0..sites.len()).map(|k| format!("site-{k}")).collect(),
            reports: sites.concat(),
            unreadable: 0,
        }
    }

    #[test]
    fn several_aggregators_merge_by_robot_and_run_id() {
        let (only_a, only_b, both) = two_sites();
        let a = [only_a.clone(), both.clone()].concat();
        let b = [only_b.clone(), both.clone()].concat();
        let answers = answers_of(&[a, b]);
        let all = StatsFilter::default();
        let merged = merge(&all, &answers).unwrap();
        let distinct = [only_a, only_b, both].concat();
        assert_eq!(merged.stats, FleetStats::from_reports(&all, &distinct));
        assert_eq!(
            (
                merged.stats.runs,
                merged.aggregators,
                merged.answered,
                merged.collected
            ),
            (7, 2, 9, 9)
        );
        let dwa = &merged.stats.planners[0];
        assert_eq!((dwa.planner.as_str(), dwa.runs, dwa.robots), ("dwa", 5, 2));
        let said = merged.to_string();
        assert!(
            said.contains("2 aggregators (site-0, site-1)") && said.contains("7 distinct"),
            "{said}"
        );
        assert!(!said.contains("unreadable"), "{said}");
        // A filter applies to the merged runs too.
        let dwa_only = StatsFilter {
            planner: vec!["dwa".into()],
            ..StatsFilter::default()
        };
        assert_eq!(merge(&dwa_only, &answers).unwrap().stats.runs, 5);
    }

    #[test]
    fn fewer_distinct_runs_than_one_aggregator_counts_is_an_undercount() {
        let (only_a, only_b, both) = two_sites();
        let a = [only_a.clone(), both.clone()].concat();
        let b = [only_b, both].concat();
        let mut answers = answers_of(&[a, b]);
        // Site a's five runs, but only three of them arrived (and none of b's).
        answers.reports = only_a;
        answers.unreadable = 2;
        assert_eq!(
            merge(&StatsFilter::default(), &answers),
            Err(MergeError::Undercount {
                distinct: 3,
                most: 5
            })
        );
        // As many as the largest aggregator counts is enough: the runs may overlap.
        let (only_a, _, both) = two_sites();
        answers.reports = [only_a, both].concat();
        let merged = merge(&StatsFilter::default(), &answers).unwrap();
        assert_eq!(merged.stats.runs, 5);
        assert!(
            merged
                .to_string()
                .ends_with(" (2 unreadable answers left out)"),
            "{merged}"
        );
    }
}
