//! An artificial potential field (Khatib, "Real-time obstacle avoidance for manipulators and
//! mobile robots", IJRR 1986) pulled along the global path, turned into unicycle commands.
//!
//! Each call:
//!
//! - The attractive force points at a carrot `carrot_distance` metres ahead of the robot on
//!   the path (the path's end near the goal), with constant magnitude `attractive_gain` (a
//!   conic well: the pull does not fade as the carrot comes close).
//! - The repulsive force pushes along the distance field's gradient (central differences over
//!   one cell), with Khatib's magnitude `repulsive_gain (1/ρ - 1/ρ₀) / ρ²`, where `ρ` is the
//!   clearance from the robot's edge (distance field at the centre minus the radius, floored
//!   at 1 cm) and `ρ₀` the `influence_distance`; zero beyond it.
//! - The robot turns towards the total force: `ω = heading_gain × e`, `e` the angle between
//!   the force and the heading, clamped to the robot's limit; and drives at
//!   `v_max × cos e` (nothing while `|e|` exceeds `max_drive_angle`), slowed to
//!   `ρ / slow_distance` of that when the clearance is below `slow_distance`, and over the
//!   last `approach_distance` of the path.
//!
//! The default gains put the repulsion on a par with the attraction at 0.12 m of clearance
//! and make it dominate closer in; the carrot on the path is what keeps the robot out of the
//! local minima a plain goal attractor gets caught in.

use fleet_core::distance::DistanceField;
use fleet_core::geometry::{Point2, Vector2};

use super::{lookahead_point, LocalPlanner, PlannerBase, PlannerError};
use crate::global_path::GlobalPath;
use crate::maps::clearance;
use crate::robot::{Command, RobotLimits, RobotState};

/// Settings of the potential field planner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApfConfig {
    /// Distance of the carrot ahead of the robot on the path, m. 0.8.
    pub carrot_distance: f64,
    /// Magnitude of the pull towards the carrot. 1.0.
    pub attractive_gain: f64,
    /// Gain of the repulsion, m³. 0.002.
    pub repulsive_gain: f64,
    /// Clearance (from the robot's edge) beyond which obstacles do not repel, m. 0.5.
    pub influence_distance: f64,
    /// Angular speed per radian of heading error, 1/s. 2.0.
    pub heading_gain: f64,
    /// Heading error beyond which the robot turns on the spot, rad. π/2.
    pub max_drive_angle: f64,
    /// Clearance below which the robot slows down, m. 0.25.
    pub slow_distance: f64,
    /// Remaining path length over which the robot slows down for the goal, m. 0.6.
    pub approach_distance: f64,
    /// Floor of the linear speed while driving, m/s. 0.05.
    pub min_speed: f64,
}

impl Default for ApfConfig {
    fn default() -> ApfConfig {
        ApfConfig {
            carrot_distance: 0.8,
            attractive_gain: 1.0,
            repulsive_gain: 0.002,
            influence_distance: 0.5,
            heading_gain: 2.0,
            max_drive_angle: std::f64::consts::FRAC_PI_2,
            slow_distance: 0.25,
            approach_distance: 0.6,
            min_speed: 0.05,
        }
    }
}

/// The potential field planner.
#[derive(Debug, Clone)]
pub struct Apf {
    config: ApfConfig,
    base: PlannerBase,
}

impl Apf {
    /// A potential field planner for a robot with `limits`; an error if a setting is out
    /// of range. The control period does not enter its law; it is checked and taken for
    /// symmetry with the other planners.
    pub fn new(
        config: ApfConfig,
        limits: RobotLimits,
        control_period: f64,
    ) -> Result<Apf, PlannerError> {
        let c = &config;
        let base = PlannerBase::new(
            "apf",
            limits,
            control_period,
            &[
                ("carrot_distance", c.carrot_distance, true),
                ("attractive_gain", c.attractive_gain, true),
                ("repulsive_gain", c.repulsive_gain, false),
                ("influence_distance", c.influence_distance, true),
                ("heading_gain", c.heading_gain, true),
                ("max_drive_angle", c.max_drive_angle, false),
                ("slow_distance", c.slow_distance, true),
                ("approach_distance", c.approach_distance, true),
                ("min_speed", c.min_speed, false),
            ],
        )?;
        Ok(Apf { config, base })
    }

    /// The planner's settings.
    pub fn config(&self) -> &ApfConfig {
        &self.config
    }

    /// The repulsive force at the robot's centre `p` and the clearance from the robot's edge
    /// there.
    pub fn repulsion(&self, p: Point2<f64>, field: &DistanceField) -> (Vector2<f64>, f64) {
        let c = &self.config;
        let d = clearance(field, p);
        let rho = (d - self.base.limits.radius).max(0.01);
        if !d.is_finite() || rho >= c.influence_distance {
            return (Vector2::zeros(), rho);
        }
        let h = field.geometry().resolution;
        let (dx, dy) = (Vector2::new(h, 0.0), Vector2::new(0.0, h));
        let gradient = Vector2::new(
            clearance(field, p + dx) - clearance(field, p - dx),
            clearance(field, p + dy) - clearance(field, p - dy),
        ) / (2.0 * h);
        let norm = gradient.norm();
        if norm < 1e-9 {
            return (Vector2::zeros(), rho);
        }
        let magnitude = c.repulsive_gain * (1.0 / rho - 1.0 / c.influence_distance) / (rho * rho);
        (gradient * magnitude / norm, rho)
    }
}

impl LocalPlanner for Apf {
    fn name(&self) -> &'static str {
        "apf"
    }

    fn senses(&self) -> super::Senses {
        super::Senses::Scan
    }

    fn reset(&mut self) {
        self.base.reset();
    }

    fn plan(&mut self, state: &RobotState, path: &GlobalPath, field: &DistanceField) -> Command {
        let c = self.config;
        let l = self.base.limits;
        let here = self.base.locate(state, path);
        let position = state.position();
        let (carrot, _) = lookahead_point(path, here.s, position, c.carrot_distance);
        let to_carrot = carrot - position;
        let a_norm = to_carrot.norm();
        if a_norm < 1e-9 {
            return Command::STOP;
        }
        let attract = to_carrot * c.attractive_gain / a_norm;
        let (repel, rho) = self.repulsion(position, field);
        // The total force in the robot's frame: its direction there is the heading error.
        let force = state
            .pose
            .rotation
            .inverse_transform_vector(&(attract + repel));
        let error = force.y.atan2(force.x);
        let omega = (c.heading_gain * error).max(-l.w_max).min(l.w_max);
        if error.abs() > c.max_drive_angle {
            return Command { v: 0.0, omega };
        }
        let mut v = l.v_max * error.cos();
        if rho < c.slow_distance {
            v *= rho / c.slow_distance;
        }
        let remaining = path.remaining(&here);
        if remaining < c.approach_distance {
            v *= remaining / c.approach_distance;
        }
        Command {
            v: v.max(c.min_speed).min(l.v_max),
            omega,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::path_of;

    #[test]
    fn drives_straight_in_the_open_and_turns_towards_the_path() {
        let map = crate::testutil::open_room(20.0);
        let mut apf = Apf::new(ApfConfig::default(), RobotLimits::default(), 0.1).unwrap();
        let path = path_of(&[[0.0, 0.0], [5.0, 0.0]]);
        let state = RobotState::default();
        let cmd = apf.plan(&state, &path, map.field());
        assert!(
            (cmd.v - 0.5).abs() < 1e-12 && cmd.omega.abs() < 1e-12,
            "{cmd:?}"
        );
        // Path to the left: e = pi/2, omega = 2 x pi/2 clamped to 1; the linear speed is
        // v_max cos(pi/2) = 0, floored at the minimum speed.
        let path = path_of(&[[0.0, 0.0], [0.0, 5.0]]);
        apf.reset();
        let cmd = apf.plan(&state, &path, map.field());
        assert!((cmd.omega - 1.0).abs() < 1e-12, "{cmd:?}");
        assert!(cmd.v <= 0.05 + 1e-12, "{cmd:?}");
    }

    #[test]
    fn walls_push_away() {
        // 0.15 m from the edge of the room's left wall cell, x = -10 + 0.05 + 0.25 + 0.15.
        let map = crate::testutil::open_room(20.0);
        let apf = Apf::new(ApfConfig::default(), RobotLimits::default(), 0.1).unwrap();
        let x = -10.0 + 0.025 + 0.25 + 0.15;
        let (f, rho) = apf.repulsion(Point2::new(x, 0.0), map.field());
        assert!((rho - 0.15).abs() < 0.01, "{rho}");
        assert!(f.x > 0.0 && f.y.abs() < 1e-6, "{f:?}");
        // Far from walls: nothing.
        assert_eq!(
            apf.repulsion(Point2::origin(), map.field()).0,
            Vector2::zeros()
        );
    }
}
