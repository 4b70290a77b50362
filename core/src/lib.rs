//! # fleet-core
//!
//! The sans-IO core that every part of fleet-eval shares: the agent runs it live, the offline
//! tools run it on logs and bags, the aggregator re-evaluates archived records with it, and
//! the simulator drives its robots on its maps and distance fields. Plain types fed with
//! values: no network, no clock, no thread spawned (zenoh, tokio and clap are not even
//! dependencies), so everything here is tested and benchmarked as it is. Threads are used
//! in one place, within a call: the distance transform of a grid of 2^18 cells or more
//! shares its work out on rayon's global pool (which rayon starts at its first use) and
//! returns when all of it is done; a smaller grid stays on the calling thread.
//!
//! - [`geometry`]: planar poses and points on nalgebra, headings from quaternions.
//! - [`metrics`]: the metrics engine, the six MRPB metrics of a run, one record at a time.
//! - [`map`]: occupancy grids from ROS `map_server` files or `nav_msgs/OccupancyGrid` data.
//! - [`reference`]: the reference path of a run (shortest collision-free grid path).
//! - [`distance`]: the exact Euclidean distance transform and its bicubic sampler.
//! - [`runlog`]: run logs (MRPB text format and CSV), read one record at a time.
//! - [`topics`]: a robot's ROS 2 topics, their Zenoh keys, and decoding their payloads.
//! - [`tf`]: the TF buffer, transforms between a robot's frames at a given time.
//! - [`nav2`]: following nav2's navigation actions (which goal executes, how it ends).
//! - [`runs`]: pairing messages into records and cutting them into runs (the run tracker).
//! - [`stats`]: the one statistics engine: summaries, the statistics index, grouped and
//!   filtered statistics, the direct computation from reports.
//!
//! ```
//! use fleet_core::distance::DistanceField;
//! use fleet_core::geometry::{pose, Point2};
//! use fleet_core::map::{GridGeometry, OccupancyGrid, UnknownCells};
//! use fleet_core::metrics::{MetricsEngine, Record};
//!
//! // A 10 m x 1 m corridor of 0.1 m cells, walled at its left end.
//! let geometry = GridGeometry { resolution: 0.1, width: 100, height: 10, origin: pose(0.0, 0.0, 0.0) };
//! let mut cells = vec![0_i8; 1000];
//! for j in 0..10 { cells[j * 100] = 100; }
//! let field = DistanceField::from_grid(&OccupancyGrid::new(geometry, cells)?, UnknownCells::Free);
//!
//! // A robot driving away from the wall at 1 m/s, one planner call every 0.1 s.
//! let mut engine = MetricsEngine::new(0.45)?;
//! for k in 0..=20 {
//!     let (t, x, y) = (k as f64 * 0.1, 0.15 + k as f64 * 0.1, 0.55);
//!     let d = field.sample(Point2::new(x, y));
//!     engine.push(&Record { people: Vec::new(), t, x, y, theta: 0.0, v: 1.0, omega: 0.0, d, c: Some(0.002) })?;
//! }
//! let m = engine.metrics();
//! assert!((m.travel_time.unwrap() - 2.0).abs() < 1e-9);
//! // d = x - 0.05: within 0.45 m of the wall from x = 0.15 to 0.45, t = 0 to 0.3 s of 2 s.
//! assert!((m.time_in_danger.unwrap() - 15.0).abs() < 1e-6);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod distance;
pub mod geometry;
pub mod map;
pub mod metrics;
pub mod nav2;
pub mod reference;
pub mod runlog;
pub mod runs;
pub mod social;
pub mod stats;
pub mod tf;
pub mod topics;
