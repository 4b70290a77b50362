//! fleet-sim (in progress)
pub mod global_path;
pub mod maps;
pub mod robot;
