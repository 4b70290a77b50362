//! The layout of the fleet's MCAP archives, for every program that writes or reads them: the
//! channel topics, schema and message encodings, metadata record names, the longest record a
//! reader accepts, and [`LiveRecord`], the message of a records channel.
//!
//! Per robot, up to three channels, each declared when its first message comes:
//! [`report_topic`] (`/<robot>/report`, one [`RunReport`] a message, log time = the run's end),
//! [`records_topic`] (`/<robot>/records`, one [`LiveRecord`] a message, log time = the record's
//! time) and [`conflicts_topic`] (`/<robot>/conflicts`, the reports of runs already archived
//! that came again with other content, as [`RunReport`]s). Schemas are JSON Schemas ([`SCHEMA_ENCODING`]),
//! messages JSON ([`MESSAGE_ENCODING`]). Each file holds a [`SESSION`] metadata record (the
//! session's settings); the last file of a session, a [`FLEET_STATS`] record (the statistics as
//! JSON under [`FLEET_STATS_JSON`]); a recovered file, a [`RECOVERED`] record.
//!
//! [`RunReport`]: crate::report::RunReport

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::report::Record;

/// The longest MCAP record a reader accepts, bytes: a corrupt length field must be an error,
/// not an allocation of exabytes.
pub const RECORD_LIMIT: usize = 256 << 20;

/// The file in an archive folder that the aggregator writing there holds an advisory lock on
/// (and names itself in).
pub const LOCK_FILE: &str = ".fleet-archive.lock";

/// The MCAP profile of the archives.
pub const PROFILE: &str = "fleet-eval";

/// The end of a report channel's topic.
pub const REPORT_SUFFIX: &str = "/report";

/// The end of a records channel's topic.
pub const RECORDS_SUFFIX: &str = "/records";

/// The end of a conflicts channel's topic.
pub const CONFLICTS_SUFFIX: &str = "/conflicts";

/// The topic of a robot's conflicting reports (known runs, other content):
/// `/<robot>/conflicts`.
pub fn conflicts_topic(robot: &str) -> String {
    format!("/{robot}{CONFLICTS_SUFFIX}")
}

/// The topic of a robot's reports: `/<robot>/report`.
pub fn report_topic(robot: &str) -> String {
    format!("/{robot}{REPORT_SUFFIX}")
}

/// The topic of a robot's live records: `/<robot>/records`.
pub fn records_topic(robot: &str) -> String {
    format!("/{robot}{RECORDS_SUFFIX}")
}

/// The schema name of report messages.
pub const REPORT_SCHEMA: &str = "fleet_eval.RunReport";

/// The schema name of live-record messages.
pub const RECORD_SCHEMA: &str = "fleet_eval.LiveRecord";

/// The schema encoding of every channel: the JSON Schema of the message type.
pub const SCHEMA_ENCODING: &str = "jsonschema";

/// The message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";

/// The metadata record of the session's settings, in every file; it also holds
/// [`SESSION_NAME`] and [`FILE_INDEX`].
pub const SESSION: &str = "session";

/// The session's name, in the [`SESSION`] record.
pub const SESSION_NAME: &str = "session";

/// The file's number within its session (1, 2, ...), in the [`SESSION`] record.
pub const FILE_INDEX: &str = "file_index";

/// The metadata record of the fleet statistics at the end of a session.
pub const FLEET_STATS: &str = "fleet_stats";

/// The key of the [`FLEET_STATS`] record holding the statistics as JSON.
pub const FLEET_STATS_JSON: &str = "json";

/// The metadata record a recovery adds, saying what broke under [`RECOVERED_DAMAGE`].
pub const RECOVERED: &str = "recovered";

/// The key of the [`RECOVERED`] record that says what broke (`none` if nothing did).
pub const RECOVERED_DAMAGE: &str = "damage";

/// One live record in the archive: a message of a records channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LiveRecord {
    pub robot: String,
    pub run_id: String,
    /// The batch it came in.
    pub seq: u64,
    /// The fields of an MRPB log line, as the agent published them.
    #[serde(flatten)]
    pub record: Record,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_end_with_their_suffixes() {
        assert_eq!(report_topic("bot1"), "/bot1/report");
        assert_eq!(records_topic("bot1"), "/bot1/records");
        assert!(report_topic("x").ends_with(REPORT_SUFFIX));
        assert!(records_topic("x").ends_with(RECORDS_SUFFIX));
        assert_eq!(conflicts_topic("bot1"), "/bot1/conflicts");
    }

    #[test]
    fn a_live_record_is_flat_json() {
        let r = LiveRecord {
            robot: "bot1".into(),
            run_id: "r1".into(),
            seq: 3,
            record: Record {
                people: Vec::new(),
                t: 1.5,
                x: 1.0,
                y: 2.0,
                theta: 0.0,
                v: 0.5,
                omega: 0.0,
                d: None,
                c: Some(0.01),
            },
        };
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["robot"], "bot1");
        assert_eq!(json["t"], 1.5);
        assert!(json["d"].is_null());
        assert_eq!(serde_json::from_value::<LiveRecord>(json).unwrap(), r);
    }
}
