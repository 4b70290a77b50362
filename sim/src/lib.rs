//! # fleet-sim
//!
//! The sans-IO core of the fleet-eval simulator: disc-shaped differential-drive robots
//! driving real local planners on occupancy maps, in simulated time. Plain types fed with
//! values: no threads, no clock, no network, and no file but the optional map YAML loader.
//! A later IO layer publishes each [`Tick`](episode::Tick) as ROS 2 topics.
//!
//! ```
//! use std::sync::Arc;
//! use fleet_sim::episode::{Episode, EpisodeConfig};
//! use fleet_sim::maps::SimMap;
//! use fleet_sim::planners::PlannerKind;
//! use fleet_sim::robot::RobotLimits;
//! use fleet_sim::scenario::{mrpb_tasks_for, TaskPlanner};
//!
//! let map = Arc::new(SimMap::builtin("office02")?);
//! let limits = RobotLimits::default();
//! let task = mrpb_tasks_for("office02")?.remove(2);
//! let prepared = TaskPlanner::new(&map, limits)?.prepare(&task)?;
//! println!("global path {:.1} m, timeout {:.0} s", prepared.path.length(), prepared.timeout);
//!
//! let config = EpisodeConfig::default();
//! let mut episode = Episode::with_planner(map.clone(), &prepared, PlannerKind::Dwa, limits, config)?;
//! while let Some(tick) = episode.step() {
//!     if let Some(outcome) = tick.outcome {
//!         println!("{outcome} after {:.1} s", tick.time);
//!     }
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! The modules, in the order a run uses them:
//!
//! - [`maps`]: the ten MRPB maps embedded in the library, any `map_server` YAML, and their
//!   distance fields.
//! - [`scenario`]: the MRPB tasks, random reachable tasks, global paths and timeouts.
//! - [`global_path`]: 8-connected A* on the grid inflated by the robot's radius.
//! - [`robot`]: the unicycle with velocity and acceleration limits.
//! - [`planners`]: the [`LocalPlanner`](planners::LocalPlanner) trait and DWA, Regulated
//!   Pure Pursuit and a potential field.
//! - [`episode`]: one robot on one task, tick by tick, to `reached`, `collided` or
//!   `timeout`.
//!
//! And at the edge:
//!
//! - [`fleet`]: each robot in its own Zenoh session, publishing its ROS 2 topics as a robot
//!   behind `zenoh-bridge-ros2dds` does; assembling a fleet from planners, maps and tasks.
//! - [`demo`]: the one-command demonstration: aggregator, one agent per robot, the fleet.

pub mod demo;
pub mod episode;
pub mod fleet;
pub mod global_path;
pub mod maps;
pub mod planners;
pub mod robot;
pub mod scenario;

#[cfg(test)]
mod testutil;
