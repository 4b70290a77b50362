//! # fleet-proto
//!
//! The messages that the fleet-eval agent publishes and the aggregator reads, as plain serde
//! types, with their JSON Schemas. One definition of each: the agent serialises these types,
//! the aggregator deserialises the same ones.
//!
//! - [`metrics`]: the six MRPB metrics of one run, under the names that every report uses.
//! - [`summary`]: summary statistics of a metric over many runs (mean, std, quantiles,
//!   Student-t and Wilson intervals), as the fleet statistics report them.
//! - [`report`]: run reports, live record batches, acknowledgements, run events, status.
//! - [`keys`]: the Zenoh key expressions of the fleet.
//! - [`definitions`]: the `ros2msg` definitions of the standard ROS 2 types the archive writes.
//! - [`record_batch`]: the binary (ROS 2 CDR) form of a batch of live records, on the wire
//!   and in the archive.
//! - [`ros`]: the ROS 2 messages of a robot's local topics and their CDR encoding.
//! - [`schema`]: the JSON Schemas of the messages.
//! - [`stats`]: the fleet statistics an aggregator answers, and the filter of a query.
//! - [`groups`]: statistics grouped by planner, map, task, robot or label.
//! - [`compare`]: the paired comparison's query and answer.
//! - [`task`]: a run's task, seed and labels, and their bounds.
//! - [`archive`]: the layout of the MCAP archives (topics, metadata names, record limit) and
//!   the archived live record.
//!
//! ```
//! use fleet_proto::metrics::Metrics;
//!
//! let m = Metrics { travel_time: Some(12.5), ..Metrics::default() };
//! let json = serde_json::to_value(&m).unwrap();
//! // Undefined metrics are `null`, never 0 or NaN.
//! assert!(json["time_in_danger"].is_null());
//! assert_eq!(json["travel_time"], 12.5);
//! let back: Metrics = serde_json::from_value(json).unwrap();
//! assert_eq!(back, m);
//! ```

pub mod archive;
pub mod bounds;
pub mod compare;
pub mod definitions;
pub mod groups;
pub mod keys;
pub mod metrics;
pub mod record_batch;
pub mod report;
pub mod ros;
pub mod schema;
pub mod stats;
pub mod summary;
pub mod task;
