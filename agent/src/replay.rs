//! Offline evaluation of a recorded robot: a ROS 2 bag in MCAP (profile `ros2`, schema
//! encoding `ros2msg`, message encoding `cdr`) fed through the same decoding, pairing and
//! metrics as the live agent, one message at a time.
//!
//! Messages are taken in the bag's order (log time, as `ros2 bag record` writes them): the
//! odometry, commands, goals and compute times, and as the settings need them `/tf`,
//! `/tf_static`, the pose topic, the local costmap and the scan, as they were recorded. A map
//! or a costmap is turned into its distance field on the spot: offline there is no record
//! path to keep moving. A run still open at the end of the bag is reported `aborted`.

use std::collections::BTreeMap;
use std::io::Read;

use fleet_proto::report::RunReport;

use fleet_core::map::UnknownCells;
use fleet_core::runs::{Output, RunTracker, TrackerConfig, TrackerError};
use fleet_core::topics::{self, CmdVelType, Topic, TopicNames};

/// How to read a bag.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    pub tracker: TrackerConfig,
    /// The robot's namespace in the bag's topic names (`bot1` for `/bot1/odom`).
    pub namespace: String,
    pub topics: TopicNames,
    pub cmd_vel_type: CmdVelType,
    pub unknown: UnknownCells,
}

/// What a bag gave.
#[derive(Debug, Default)]
pub struct Replay {
    pub reports: Vec<RunReport>,
    /// Messages on the robot's topics, by topic.
    pub messages: BTreeMap<String, u64>,
    /// Messages refused (bad encoding, malformed CDR, absurd grid), by topic.
    pub rejected: BTreeMap<String, u64>,
    /// Messages on topics the agent does not read.
    pub other_messages: u64,
    /// Why reading stopped early (a truncated or corrupt file), if it did. The reports up to
    /// there are kept.
    pub error: Option<String>,
}

/// Why a replay could not start.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Settings(#[from] TrackerError),
}

/// Replays the bag read from `bag`.
pub fn replay(bag: impl Read, options: &ReplayOptions) -> Result<Replay, ReplayError> {
    let mut tracker = RunTracker::new(options.tracker.clone())?;
    let names: Vec<(String, Topic)> = options
        .tracker
        .topics()
        .into_iter()
        .map(|t| {
            (
                format!("/{}", options.topics.resolve(&options.namespace, t)),
                t,
            )
        })
        .collect();
    let mut out = Replay::default();
    let mut outputs = Vec::new();
    // A corrupt length field must be an error, not an allocation of exabytes: the same limit
    // as the archive's reader.
    let reader_options = mcap::sans_io::LinearReaderOptions::default()
        .with_record_length_limit(fleet_proto::archive::RECORD_LIMIT);
    for message in mcap::io::MessageReader::new_with_options(bag, reader_options) {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                out.error = Some(e.to_string());
                break;
            }
        };
        let Some(&(_, topic)) = names.iter().find(|(n, _)| *n == message.channel.topic) else {
            out.other_messages += 1;
            continue;
        };
        *out.messages.entry(topic.name().to_owned()).or_default() += 1;
        tracker.count_message(topic);
        let schema = message.channel.schema.as_ref().map(|s| s.name.as_str());
        let cmd_vel_type = match (options.cmd_vel_type, schema) {
            (CmdVelType::Auto, Some("geometry_msgs/msg/TwistStamped")) => CmdVelType::TwistStamped,
            (CmdVelType::Auto, Some("geometry_msgs/msg/Twist")) => CmdVelType::Twist,
            (t, _) => t,
        };
        // A bag names its encoding per channel; the run event is JSON, the rest CDR.
        let encoding = match message.channel.message_encoding.as_str() {
            "cdr" => "application/cdr",
            "json" => "application/json",
            other => other,
        };
        match topics::decode(topic, &message.data, encoding, cmd_vel_type) {
            Ok(input) => {
                outputs.extend(tracker.handle_building_fields(input, options.unknown, || {
                    uuid::Uuid::now_v7().to_string()
                }))
            }
            Err(why) => {
                tracing::debug!("refused message on {}: {why}", message.channel.topic);
                tracker.reject_message(topic);
                *out.rejected.entry(topic.name().to_owned()).or_default() += 1;
            }
        }
    }
    outputs.extend(tracker.abort("the bag ended during the run"));
    out.reports = outputs
        .into_iter()
        .filter_map(|o| match o {
            Output::RunEnded(r) => Some(*r),
            _ => None,
        })
        .collect();
    Ok(out)
}
