//! The Zenoh key expressions of the fleet, built in one place so that agent, aggregator and
//! clients agree on them.
//!
//! | key | who declares it |
//! |---|---|
//! | `<prefix>/robots/<robot>/alive` | agent, liveliness token |
//! | `<prefix>/robots/<robot>/status` | agent, publisher |
//! | `<prefix>/robots/<robot>/runs/<run_id>/samples` | agent, publisher |
//! | `<prefix>/robots/<robot>/runs/<run_id>/report` | agent, publisher |
//! | `<prefix>/robots/<robot>/runs/<run_id>/ack` | aggregator, put |
//! | `<prefix>/robots/<robot>/runs/**` | agent, queryable (spooled reports) |
//! | `<prefix>/aggregators/<name>/alive` | aggregator, liveliness token |
//! | `<prefix>/stats`, `<prefix>/stats/<planner>` | aggregator, queryable |
//! | `<prefix>/compare` | aggregator, queryable |
//! | `<prefix>/runs/<robot>/<run_id>` | aggregator, queryable |
//! | `<prefix>/aggregators/<name>/status` | aggregator, queryable |

/// The default prefix of every fleet key.
pub const DEFAULT_PREFIX: &str = "fleet";

/// Why a name cannot be part of a key expression.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    #[error("{what} is empty")]
    Empty { what: &'static str },
    #[error("{what} {name:?} may not contain {ch:?} (key expressions reserve / * $ ? # @)")]
    Reserved {
        what: &'static str,
        name: String,
        ch: char,
    },
    /// A control character: it would reach every terminal and file that shows the name.
    #[error("{what} {name:?} may not contain the control character {ch:?}")]
    Control {
        what: &'static str,
        name: String,
        ch: char,
    },
}

/// Checks that `name` (a robot, planner, run id or aggregator name) is one chunk of a key
/// expression: not empty, none of `/ * $ ? # @`, no whitespace, no control character.
pub fn check_chunk(what: &'static str, name: &str) -> Result<(), KeyError> {
    if name.is_empty() {
        return Err(KeyError::Empty { what });
    }
    if let Some(ch) = name.chars().find(|c| c.is_control()) {
        return Err(KeyError::Control {
            what,
            name: name.to_owned(),
            ch,
        });
    }
    if let Some(ch) = name
        .chars()
        .find(|c| matches!(c, '/' | '*' | '$' | '?' | '#' | '@') || c.is_whitespace())
    {
        return Err(KeyError::Reserved {
            what,
            name: name.to_owned(),
            ch,
        });
    }
    Ok(())
}

/// Checks a prefix: one or more chunks separated by `/`.
pub fn check_prefix(prefix: &str) -> Result<(), KeyError> {
    if prefix.is_empty() {
        return Err(KeyError::Empty { what: "prefix" });
    }
    prefix.split('/').try_for_each(|c| check_chunk("prefix", c))
}

pub fn robot_alive(prefix: &str, robot: &str) -> String {
    format!("{prefix}/robots/{robot}/alive")
}

pub fn robot_status(prefix: &str, robot: &str) -> String {
    format!("{prefix}/robots/{robot}/status")
}

pub fn run_samples(prefix: &str, robot: &str, run_id: &str) -> String {
    format!("{prefix}/robots/{robot}/runs/{run_id}/samples")
}

pub fn run_report(prefix: &str, robot: &str, run_id: &str) -> String {
    format!("{prefix}/robots/{robot}/runs/{run_id}/report")
}

pub fn run_ack(prefix: &str, robot: &str, run_id: &str) -> String {
    format!("{prefix}/robots/{robot}/runs/{run_id}/ack")
}

/// The agent's queryable of spooled reports.
pub fn robot_runs(prefix: &str, robot: &str) -> String {
    format!("{prefix}/robots/{robot}/runs/**")
}

/// Every acknowledgement addressed to one robot.
pub fn robot_acks(prefix: &str, robot: &str) -> String {
    format!("{prefix}/robots/{robot}/runs/*/ack")
}

/// Every agent's liveliness token.
pub fn all_robots_alive(prefix: &str) -> String {
    format!("{prefix}/robots/*/alive")
}

/// Every robot's reports.
pub fn all_reports(prefix: &str) -> String {
    format!("{prefix}/robots/*/runs/*/report")
}

/// Every robot's live records.
pub fn all_samples(prefix: &str) -> String {
    format!("{prefix}/robots/*/runs/*/samples")
}

/// Every agent's spool, to query.
pub fn all_runs(prefix: &str) -> String {
    format!("{prefix}/robots/*/runs/**")
}

pub fn aggregator_alive(prefix: &str, name: &str) -> String {
    format!("{prefix}/aggregators/{name}/alive")
}

pub fn all_aggregators_alive(prefix: &str) -> String {
    format!("{prefix}/aggregators/*/alive")
}

pub fn stats(prefix: &str) -> String {
    format!("{prefix}/stats")
}

/// Every planner's statistics key, `<prefix>/stats/<planner>`.
pub fn stats_of_planners(prefix: &str) -> String {
    format!("{prefix}/stats/*")
}

/// The planner a key `<prefix>/stats/<planner>` names; `None` for any other key.
pub fn planner_of_stats_key<'a>(prefix: &str, key: &'a str) -> Option<&'a str> {
    let planner = key.strip_prefix(prefix)?.strip_prefix("/stats/")?;
    (!planner.is_empty() && !planner.contains('/')).then_some(planner)
}

/// Every collected run of an aggregator (its queryable).
pub fn collected_runs(prefix: &str) -> String {
    format!("{prefix}/runs/**")
}

/// An aggregator's counters (its queryable).
pub fn aggregator_status(prefix: &str, name: &str) -> String {
    format!("{prefix}/aggregators/{name}/status")
}

/// A selector: `key`, then the parameters, `?name=value;name=value` (Zenoh separates them
/// with `;`; a value is not escaped, so it holds no `;`). Just `key` without parameters.
pub fn selector<K: AsRef<str>, V: AsRef<str>>(key: &str, parameters: &[(K, V)]) -> String {
    let mut s = key.to_owned();
    for (i, (k, v)) in parameters.iter().enumerate() {
        s.push(if i == 0 { '?' } else { ';' });
        s.push_str(k.as_ref());
        s.push('=');
        s.push_str(v.as_ref());
    }
    s
}

/// The aggregators' paired comparison of planners.
pub fn compare(prefix: &str) -> String {
    format!("{prefix}/compare")
}

pub fn collected_run(prefix: &str, robot: &str, run_id: &str) -> String {
    format!("{prefix}/runs/{robot}/{run_id}")
}

/// What a key under `<prefix>/robots/` says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RobotKey<'a> {
    Alive { robot: &'a str },
    Status { robot: &'a str },
    Samples { robot: &'a str, run_id: &'a str },
    Report { robot: &'a str, run_id: &'a str },
    Ack { robot: &'a str, run_id: &'a str },
}

/// Parses a key under `<prefix>/robots/`; `None` for anything else.
pub fn parse_robot_key<'a>(prefix: &str, key: &'a str) -> Option<RobotKey<'a>> {
    let rest = key.strip_prefix(prefix)?.strip_prefix("/robots/")?;
    let parts: Vec<&'a str> = rest.split('/').collect();
    match parts.as_slice() {
        [robot, "alive"] => Some(RobotKey::Alive { robot }),
        [robot, "status"] => Some(RobotKey::Status { robot }),
        [robot, "runs", run_id, "samples"] => Some(RobotKey::Samples { robot, run_id }),
        [robot, "runs", run_id, "report"] => Some(RobotKey::Report { robot, run_id }),
        [robot, "runs", run_id, "ack"] => Some(RobotKey::Ack { robot, run_id }),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_built_and_parsed_back() {
        let k = run_report("fleet", "bot1", "r-1");
        assert_eq!(k, "fleet/robots/bot1/runs/r-1/report");
        assert_eq!(
            parse_robot_key("fleet", &k),
            Some(RobotKey::Report {
                robot: "bot1",
                run_id: "r-1"
            })
        );
        let k = run_samples("site/a", "bot1", "r-1");
        assert_eq!(
            parse_robot_key("site/a", &k),
            Some(RobotKey::Samples {
                robot: "bot1",
                run_id: "r-1"
            })
        );
        assert_eq!(
            parse_robot_key("fleet", "fleet/robots/bot1/runs/x/other"),
            None
        );
        assert_eq!(parse_robot_key("fleet", "other/robots/bot1/alive"), None);
    }

    #[test]
    fn query_keys_and_selectors() {
        assert_eq!(stats_of_planners("fleet"), "fleet/stats/*");
        assert_eq!(
            planner_of_stats_key("fleet", "fleet/stats/dwa"),
            Some("dwa")
        );
        assert_eq!(planner_of_stats_key("fleet", "fleet/stats"), None);
        assert_eq!(planner_of_stats_key("fleet", "fleet/stats/a/b"), None);
        assert_eq!(collected_runs("site/a"), "site/a/runs/**");
        assert_eq!(
            aggregator_status("fleet", "main"),
            "fleet/aggregators/main/status"
        );
        let none: [(&str, &str); 0] = [];
        assert_eq!(selector("fleet/stats", &none), "fleet/stats");
        assert_eq!(
            selector(
                "fleet/stats",
                &[("group_by", "planner,map"), ("task", "a/1")]
            ),
            "fleet/stats?group_by=planner,map;task=a/1"
        );
    }

    #[test]
    fn names_that_would_break_keys_are_refused() {
        assert!(check_chunk("robot", "bot-1_a.b").is_ok());
        for bad in [
            "",
            "a/b",
            "a*",
            "a b",
            "$x",
            "a?b",
            "a#",
            "@x",
            "a\u{1b}]0;x",
            "a\u{9b}",
        ] {
            assert!(check_chunk("robot", bad).is_err(), "{bad:?}");
        }
        assert!(check_prefix("fleet/site1").is_ok());
        assert!(check_prefix("fleet//x").is_err());
        assert_eq!(
            check_chunk("robot", "a/b").unwrap_err().to_string(),
            "robot \"a/b\" may not contain '/' (key expressions reserve / * $ ? # @)"
        );
    }
}
