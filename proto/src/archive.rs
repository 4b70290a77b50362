//! The layout of the fleet's MCAP archives, for every program that writes or reads them: the
//! channel topics, schema and message encodings, metadata record names, the longest record a
//! reader accepts, and [`LiveRecord`], a live record as readers give it.
//!
//! Per robot, channels declared when their first message comes:
//! - [`report_topic`] (`/<robot>/report`): one [`RunReport`] a message, JSON with its JSON
//!   Schema ([`REPORT_SCHEMA`]);
//! - [`records_topic`] (`/<robot>/records`): one batch of live records a message, the ROS 2
//!   message [`RECORD_BATCH_SCHEMA`] in CDR with its definition as the schema ([`ROS2MSG`],
//!   [`CDR`]), as the agent published it. Archives of the first format hold one
//!   [`LiveRecord`] a message there instead, JSON ([`RECORD_SCHEMA`]); readers take both;
//! - [`pose_topic`] (`/<robot>/pose`): the newest pose of each batch,
//!   `geometry_msgs/msg/PoseStamped` in the frame of the run's map ([`map_frame`]);
//! - [`path_topic`] (`/<robot>/path`): each run's path at its end, `nav_msgs/msg/Path`;
//! - [`conflicts_topic`] (`/<robot>/conflicts`): the reports of runs already archived that
//!   came again with other content, as [`RunReport`]s.
//!
//! For the whole fleet: [`map_topic`] (`/maps/<map>`), each map the runs drove on as a
//! `nav_msgs/msg/OccupancyGrid` in its own frame, and [`TF_STATIC_TOPIC`], where each map
//! frame lies in [`WORLD_FRAME`] (`tf2_msgs/msg/TFMessage`). Every message's log time is the
//! aggregator's wall clock when it came (nanoseconds since the Unix epoch, never decreasing);
//! the robot's own times stay in the messages. Each file holds a [`SESSION`] metadata record
//! (the session's settings); the last file of a session, a [`FLEET_STATS`] record (the
//! statistics as JSON under [`FLEET_STATS_JSON`]); a recovered file, a [`RECOVERED`] record.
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

/// The end of a pose channel's topic.
pub const POSE_SUFFIX: &str = "/pose";

/// The end of a path channel's topic.
pub const PATH_SUFFIX: &str = "/path";

/// The topic of a robot's newest pose per batch: `/<robot>/pose`.
pub fn pose_topic(robot: &str) -> String {
    format!("/{robot}{POSE_SUFFIX}")
}

/// The topic of a robot's paths, one a run: `/<robot>/path`.
pub fn path_topic(robot: &str) -> String {
    format!("/{robot}{PATH_SUFFIX}")
}

/// The start of a map channel's topic.
pub const MAPS_PREFIX: &str = "/maps/";

/// The topic of a map's grid: `/maps/<map>`.
pub fn map_topic(map: &str) -> String {
    format!("{MAPS_PREFIX}{map}")
}

/// The topic of the maps' placements in the world frame.
pub const TF_STATIC_TOPIC: &str = "/tf_static";

/// The frame the maps are placed in, side by side.
pub const WORLD_FRAME: &str = "world";

/// The frame of a map's grid and of the poses and paths of the runs on it: `map/<map>`, or
/// `map` when the run's map is not known.
pub fn map_frame(map: Option<&str>) -> String {
    match map {
        Some(m) => format!("map/{m}"),
        None => "map".to_owned(),
    }
}

/// The schema name of record batches ([`crate::record_batch`]).
pub const RECORD_BATCH_SCHEMA: &str = crate::record_batch::TYPE_NAME;

/// The schema name of the poses.
pub const POSE_SCHEMA: &str = "geometry_msgs/msg/PoseStamped";

/// The schema name of the paths.
pub const PATH_SCHEMA: &str = "nav_msgs/msg/Path";

/// The schema name of the maps.
pub const MAP_SCHEMA: &str = "nav_msgs/msg/OccupancyGrid";

/// The schema name of the maps' placements.
pub const TF_SCHEMA: &str = "tf2_msgs/msg/TFMessage";

/// The schema encoding of the ROS 2 channels: the message definition, dependencies after it.
pub const ROS2MSG: &str = "ros2msg";

/// The message encoding of the ROS 2 channels.
pub const CDR: &str = "cdr";

/// The schema name of report messages.
pub const REPORT_SCHEMA: &str = "fleet_eval.RunReport";

/// The schema name of live-record messages in archives of the first format.
pub const RECORD_SCHEMA: &str = "fleet_eval.LiveRecord";

/// The schema encoding of the JSON channels: the JSON Schema of the message type.
pub const SCHEMA_ENCODING: &str = "jsonschema";

/// The message encoding of the JSON channels.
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

/// One live record as a reader of the archive gives it (in archives of the first format, the
/// message of a records channel).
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
        assert_eq!(pose_topic("bot1"), "/bot1/pose");
        assert_eq!(path_topic("bot1"), "/bot1/path");
        assert_eq!(map_topic("office02"), "/maps/office02");
        assert_eq!(map_frame(Some("office02")), "map/office02");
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
