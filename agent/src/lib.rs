//! # fleet-agent
//!
//! What runs on each robot of a fleet-eval fleet, around the sans-IO core of `fleet-core`
//! (metrics engine, maps, distance field, run tracker, topic decoding):
//!
//! - [`node`]: the agent's core, sans-IO: one state machine deciding what the live agent does.
//! - [`live`]: the live agent, the Zenoh edge that feeds the node and performs its actions.
//! - [`inbox`]: the robot's messages on their way from the network thread to the node.
//! - [`spool`]: finished reports on disk until an aggregator acknowledges them.
//! - [`replay`]: a recorded robot (a ROS 2 bag in MCAP) through the same tracker, offline.
//! - [`evaluate`]: offline evaluation of logs, the engine of `fleet-agent evaluate`.
//! - [`output`]: tables, JSON and CSV of results.
//!
//! ```no_run
//! use fleet_agent::evaluate::evaluate_log;
//!
//! // A log of MRPB's text format, with `d` as logged (no map), safety distance 0.5 m.
//! let evaluation = evaluate_log("examples/runs/office02_task1_dwa.log".as_ref(), 0.5, None)?;
//! println!("{:?}", evaluation.metrics);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod evaluate;
pub mod inbox;
pub mod live;
pub mod node;
pub mod output;
pub mod replay;
pub mod spool;
