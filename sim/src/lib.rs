//! # fleet-sim
//!
//! The fleet-eval simulator: disc-shaped differential-drive robots driving real local
//! planners on occupancy maps, in simulated time. Its core is sans-IO: plain types fed with
//! values, no threads, no clock, no network, and no file but the optional map YAML loader;
//! the [`fleet`] edge publishes each [`Tick`](episode::Tick) as ROS 2 topics on Zenoh.
//!
//! Geometry is fleet-core's, on nalgebra: a robot's pose, a task's start and goal are
//! [`Pose2`](fleet_core::geometry::Pose2) isometries, positions and the points of a path are
//! [`Point2`](fleet_core::geometry::Point2)s, and the maps' distance fields are
//! [`DistanceField`](fleet_core::distance::DistanceField)s, the same the agent measures with.
//!
//! ```
//! use std::sync::Arc;
//! use fleet_sim::episode::{Episode, EpisodeConfig, EpisodeEnd};
//! use fleet_sim::maps::SimMap;
//! use fleet_sim::planners::PlannerKind;
//! use fleet_sim::robot::{position, RobotLimits};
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
//!     if let Some(end) = tick.outcome {
//!         println!("{end} after {:.1} s", tick.time);
//!     }
//! }
//! if episode.outcome() == Some(EpisodeEnd::Reached) {
//!     // Within the goal tolerance of the goal, without touching anything.
//!     let left = (position(&task.goal) - episode.state().position()).norm();
//!     assert!(left <= config.goal_tolerance);
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! The modules, in the order a run uses them:
//!
//! - [`maps`]: the ten MRPB maps embedded in the library, any `map_server` YAML, and their
//!   distance fields.
//! - [`scenario`]: the MRPB tasks, random reachable tasks, global paths and timeouts.
//! - [`global_path`]: 8-connected A* on the grid inflated by the robot's radius, and the
//!   path the planners follow.
//! - [`robot`]: the unicycle with velocity and acceleration limits, and the
//!   [`Rollout`](robot::Rollout) of its arc that the planners check commands with.
//! - [`planners`]: the [`LocalPlanner`](planners::LocalPlanner) trait and DWA, Regulated
//!   Pure Pursuit and a potential field.
//! - [`people`]: people walking between random waypoints, giving way to each other, and
//!   the people tracker's report of them (`people_msgs/People`).
//! - [`laser`]: the laser ray-cast on the map's obstacles and the people.
//! - [`costmap`]: nav2's rolling local costmap in the odometry frame, with its inflation.
//! - [`localization`]: the odometry frame's drift and the `map -> odom` fixes undoing it.
//! - [`episode`]: one robot on one task, tick by tick, to `reached`, `collided` or
//!   `timeout` (an [`EpisodeEnd`](episode::EpisodeEnd)).
//!
//! And at the edge:
//!
//! - [`fleet`]: each robot in its own Zenoh session, publishing its ROS 2 topics as a robot
//!   behind `zenoh-bridge-ros2dds` does; assembling a fleet from planners, maps and tasks.
//! - [`table`]: the outcomes of every planner on every map, without and with people.
//! - [`demo`]: the one-command demonstration: aggregator, one agent per robot, the fleet.

pub mod costmap;
pub mod demo;
pub mod episode;
pub mod fleet;
pub mod global_path;
pub mod laser;
pub mod localization;
pub mod maps;
pub mod people;
pub mod planners;
pub mod robot;
pub mod scenario;
pub mod table;

#[cfg(test)]
mod testutil;
