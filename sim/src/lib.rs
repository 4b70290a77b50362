//! # fleet-sim
//!
//! Simulated robots that drive real local planners on occupancy maps and publish their local
//! topics as a ROS 2 robot behind `zenoh-bridge-ros2dds` would. Not built yet: this crate holds
//! its place in the workspace until the simulator lands.
