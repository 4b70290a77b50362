//! # fleet-agent
//!
//! What runs on each robot of a fleet-eval fleet, and the sans-IO core that every part of
//! fleet-eval shares:
//!
//! - [`metrics`]: the metrics engine, the six MRPB metrics of a run, one record at a time.
//! - [`map`]: occupancy grids from ROS `map_server` files or `nav_msgs/OccupancyGrid` data.
//! - [`distance`]: the exact Euclidean distance transform and its bicubic sampler.
//! - [`runlog`]: run logs on disk (MRPB text format and CSV), read one record at a time.
//! - [`evaluate`]: offline evaluation of logs, the engine of `fleet-agent evaluate`.
//! - [`output`]: tables, JSON and CSV of results.
//! - [`topics`]: a robot's ROS 2 topics, their Zenoh keys, and decoding their payloads.
//! - [`runs`]: pairing messages into records and cutting them into runs (the live agent's core).
//! - [`spool`]: finished reports on disk until an aggregator acknowledges them.
//! - [`live`]: the live agent, the Zenoh edge around the run tracker.
//! - [`replay`]: a recorded robot (a ROS 2 bag in MCAP) through the same tracker, offline.
//! - [`net`]: Zenoh session settings shared by the programs.
//!
//! The core types take values and return values: no network, no clock, no thread of their
//! own, so they are tested and benchmarked as they are.
//!
//! ```
//! use fleet_agent::distance::DistanceField;
//! use fleet_agent::map::{GridGeometry, OccupancyGrid, Pose2, UnknownCells};
//! use fleet_agent::metrics::{MetricsEngine, Record};
//!
//! // A 10 m x 1 m corridor of 0.1 m cells, walled at its left end.
//! let geometry = GridGeometry { resolution: 0.1, width: 100, height: 10, origin: Pose2::default() };
//! let mut cells = vec![0_i8; 1000];
//! for j in 0..10 { cells[j * 100] = 100; }
//! let field = DistanceField::from_grid(&OccupancyGrid::new(geometry, cells)?, UnknownCells::Free);
//!
//! // A robot driving away from the wall at 1 m/s, one planner call every 0.1 s.
//! let mut engine = MetricsEngine::new(0.45)?;
//! for k in 0..=20 {
//!     let (t, x, y) = (k as f64 * 0.1, 0.15 + k as f64 * 0.1, 0.55);
//!     let d = field.sample(x, y);
//!     engine.push(&Record::new(t, x, y, 0.0, 1.0, 0.0, d, Some(0.002)))?;
//! }
//! let m = engine.metrics();
//! assert!((m.travel_time.unwrap() - 2.0).abs() < 1e-9);
//! // d = x - 0.05: within 0.45 m of the wall from x = 0.15 to 0.45, t = 0 to 0.3 s of 2 s.
//! assert!((m.time_in_danger.unwrap() - 15.0).abs() < 1e-6);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod distance;
pub mod evaluate;
pub mod live;
pub mod map;
pub mod metrics;
pub mod net;
pub mod output;
pub mod replay;
pub mod runlog;
pub mod runs;
pub mod spool;
pub mod topics;
