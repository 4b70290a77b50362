//! Regulated Pure Pursuit (Macenski, Singh, Martín, Ginés, "Regulated Pure Pursuit for Robot
//! Path Tracking", Autonomous Robots 2023), with the defaults of Nav2's
//! `nav2_regulated_pure_pursuit_controller`.
//!
//! Each call:
//!
//! 1. The lookahead distance is the current speed times `lookahead_time`, clamped to
//!    `[min_lookahead_dist, max_lookahead_dist]` (or `lookahead_dist` without velocity
//!    scaling); the carrot is the first point of the path ahead of the robot's projection
//!    that far from the robot (the path's end near the goal).
//! 2. If the carrot lies more than `rotate_to_heading_min_angle` off the robot's heading, the
//!    robot turns on the spot towards it at `rotate_to_heading_angular_vel`, limited to what
//!    `max_angular_accel` reaches in one control period.
//! 3. Otherwise the pure-pursuit curvature to the carrot is `κ = 2 y / L²` (carrot at
//!    `(x, y)` in the robot's frame, `L` its distance), and the linear speed is regulated:
//!    by curvature, `v × r / regulated_linear_scaling_min_radius` when the turning radius `r
//!    = 1/|κ|` is below that radius; by proximity, `v × cost_scaling_gain × c /
//!    cost_scaling_dist` when the clearance `c` is below `cost_scaling_dist`; the lower of
//!    the two, raised to `regulated_linear_scaling_min_speed`; and when approaching the goal,
//!    `v × remaining / approach_velocity_scaling_dist` within that distance of the path's end,
//!    raised to `min_approach_linear_velocity`. The angular speed is `v κ`.
//! 4. Collision detection: the command's arc is projected forward for up to
//!    `max_allowed_time_to_collision_up_to_carrot` seconds (and no farther than the carrot);
//!    if the robot would touch an obstacle on it, the planner stops and turns on the spot
//!    towards the carrot instead (where Nav2's controller would fail and leave the robot to
//!    its recovery behaviours).
//!
//! Two choices where the simulator differs from Nav2, both noted on their settings: the
//! lookahead is velocity-scaled (Nav2's default is a fixed 0.6 m), and the proximity
//! regulation measures the clearance from the robot's edge (the distance field at its
//! centre minus its radius), where Nav2 recovers the centre's distance from costmap costs; a
//! 0.3 m `cost_scaling_dist` from the centre of a 0.25 m robot would only act in the last
//! 5 cm. When `v κ` exceeds the robot's angular limit both speeds are scaled down together,
//! keeping the curvature, rather than letting the base clamp the turn.

use fleet_core::distance::DistanceField;

use super::{lookahead_point, LocalPlanner, PlannerBase, PlannerError};
use crate::global_path::GlobalPath;
use crate::maps::clearance;
use crate::robot::{position, Command, RobotLimits, RobotState, Rollout};

/// Settings of Regulated Pure Pursuit: Nav2's names and defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RppConfig {
    /// Top linear speed, m/s. Nav2 default 0.5 (capped by the robot's `v_max`).
    pub desired_linear_vel: f64,
    /// Fixed lookahead, m, when not velocity-scaled. Nav2 default 0.6.
    pub lookahead_dist: f64,
    /// Lower bound of the scaled lookahead, m. Nav2 default 0.3.
    pub min_lookahead_dist: f64,
    /// Upper bound of the scaled lookahead, m. Nav2 default 0.9.
    pub max_lookahead_dist: f64,
    /// Lookahead gain: seconds of travel at the current speed, s. Nav2 default 1.5.
    pub lookahead_time: f64,
    /// Whether the lookahead scales with speed. true here (Nav2 default false).
    pub use_velocity_scaled_lookahead_dist: bool,
    /// Whether to turn on the spot towards a carrot far off the heading. Nav2 default true.
    pub use_rotate_to_heading: bool,
    /// Angle off the heading beyond which to turn on the spot, rad. Nav2 default 0.785.
    pub rotate_to_heading_min_angle: f64,
    /// Speed of that turn, rad/s. Nav2 default 1.8 (capped by the robot's `w_max`).
    pub rotate_to_heading_angular_vel: f64,
    /// Angular acceleration of that turn, rad/s². Nav2 default 3.2.
    pub max_angular_accel: f64,
    /// Whether to slow down in tight turns. Nav2 default true.
    pub use_regulated_linear_velocity_scaling: bool,
    /// Turning radius below which to slow down, m. Nav2 default 0.9.
    pub regulated_linear_scaling_min_radius: f64,
    /// Whether to slow down near obstacles. true here (on in Nav2's example configuration).
    pub use_cost_regulated_linear_velocity_scaling: bool,
    /// Clearance (from the robot's edge here) below which to slow down, m. Nav2 default 0.3.
    pub cost_scaling_dist: f64,
    /// Gain of the proximity slow-down. Nav2 default 1.0.
    pub cost_scaling_gain: f64,
    /// Floor of the regulated speed, m/s. Nav2 default 0.25.
    pub regulated_linear_scaling_min_speed: f64,
    /// Remaining path length below which to slow down for the goal, m. Nav2 default 0.6.
    pub approach_velocity_scaling_dist: f64,
    /// Floor of the approach speed, m/s. Nav2 default 0.05.
    pub min_approach_linear_velocity: f64,
    /// Whether to check the command's arc for collisions. Nav2 default true.
    pub use_collision_detection: bool,
    /// How far ahead to check, s. Nav2 default 1.0.
    pub max_allowed_time_to_collision_up_to_carrot: f64,
}

impl Default for RppConfig {
    fn default() -> RppConfig {
        RppConfig {
            desired_linear_vel: 0.5,
            lookahead_dist: 0.6,
            min_lookahead_dist: 0.3,
            max_lookahead_dist: 0.9,
            lookahead_time: 1.5,
            use_velocity_scaled_lookahead_dist: true,
            use_rotate_to_heading: true,
            rotate_to_heading_min_angle: 0.785,
            rotate_to_heading_angular_vel: 1.8,
            max_angular_accel: 3.2,
            use_regulated_linear_velocity_scaling: true,
            regulated_linear_scaling_min_radius: 0.9,
            use_cost_regulated_linear_velocity_scaling: true,
            cost_scaling_dist: 0.3,
            cost_scaling_gain: 1.0,
            regulated_linear_scaling_min_speed: 0.25,
            approach_velocity_scaling_dist: 0.6,
            min_approach_linear_velocity: 0.05,
            use_collision_detection: true,
            max_allowed_time_to_collision_up_to_carrot: 1.0,
        }
    }
}

/// The Regulated Pure Pursuit planner.
#[derive(Debug, Clone)]
pub struct Rpp {
    config: RppConfig,
    base: PlannerBase,
}

impl Rpp {
    /// An RPP planner for a robot with `limits`, called every `control_period` seconds; an
    /// error if a setting is out of range.
    pub fn new(
        config: RppConfig,
        limits: RobotLimits,
        control_period: f64,
    ) -> Result<Rpp, PlannerError> {
        let c = &config;
        let base = PlannerBase::new(
            "rpp",
            limits,
            control_period,
            &[
                ("desired_linear_vel", c.desired_linear_vel, true),
                ("lookahead_dist", c.lookahead_dist, true),
                ("min_lookahead_dist", c.min_lookahead_dist, true),
                ("max_lookahead_dist", c.max_lookahead_dist, true),
                ("lookahead_time", c.lookahead_time, false),
                (
                    "rotate_to_heading_min_angle",
                    c.rotate_to_heading_min_angle,
                    false,
                ),
                (
                    "rotate_to_heading_angular_vel",
                    c.rotate_to_heading_angular_vel,
                    true,
                ),
                ("max_angular_accel", c.max_angular_accel, true),
                (
                    "regulated_linear_scaling_min_radius",
                    c.regulated_linear_scaling_min_radius,
                    true,
                ),
                ("cost_scaling_dist", c.cost_scaling_dist, true),
                ("cost_scaling_gain", c.cost_scaling_gain, false),
                (
                    "regulated_linear_scaling_min_speed",
                    c.regulated_linear_scaling_min_speed,
                    false,
                ),
                (
                    "approach_velocity_scaling_dist",
                    c.approach_velocity_scaling_dist,
                    true,
                ),
                (
                    "min_approach_linear_velocity",
                    c.min_approach_linear_velocity,
                    false,
                ),
                (
                    "max_allowed_time_to_collision_up_to_carrot",
                    c.max_allowed_time_to_collision_up_to_carrot,
                    false,
                ),
            ],
        )?;
        if c.min_lookahead_dist > c.max_lookahead_dist {
            return Err(PlannerError::Config {
                planner: "rpp",
                name: "min_lookahead_dist",
                rule: "at most max_lookahead_dist",
                value: c.min_lookahead_dist,
            });
        }
        Ok(Rpp { config, base })
    }

    /// The planner's settings.
    pub fn config(&self) -> &RppConfig {
        &self.config
    }

    /// The lookahead distance at linear speed `v`.
    fn lookahead(&self, v: f64) -> f64 {
        let c = &self.config;
        if c.use_velocity_scaled_lookahead_dist {
            (v.abs() * c.lookahead_time)
                .max(c.min_lookahead_dist)
                .min(c.max_lookahead_dist)
        } else {
            c.lookahead_dist
        }
    }

    /// Turning on the spot towards `angle`, as fast as the angular acceleration allows.
    fn rotate_towards(&self, angle: f64, omega_now: f64) -> Command {
        let c = &self.config;
        let target = c.rotate_to_heading_angular_vel.min(self.base.limits.w_max) * angle.signum();
        let dw = c.max_angular_accel * self.base.period;
        Command {
            v: 0.0,
            omega: target.max(omega_now - dw).min(omega_now + dw),
        }
    }

    /// Whether driving `cmd` from `state` hits an obstacle within the checked horizon.
    fn collision_ahead(
        &self,
        state: &RobotState,
        cmd: Command,
        carrot_dist: f64,
        field: &DistanceField,
    ) -> bool {
        if cmd.v.abs() < 1e-6 {
            return false;
        }
        let res = field.geometry().resolution;
        let dt = res / cmd.v.abs();
        let horizon = self
            .config
            .max_allowed_time_to_collision_up_to_carrot
            .min(carrot_dist / cmd.v.abs());
        // Steps while the time before them is below the horizon.
        let mut t = 0.0;
        Rollout::new(state.pose, cmd.v, cmd.omega, dt)
            .take_while(|_| {
                let within = t < horizon;
                t += dt;
                within
            })
            .any(|p| clearance(field, position(&p)) < self.base.limits.radius)
    }
}

impl LocalPlanner for Rpp {
    fn name(&self) -> &'static str {
        "rpp"
    }

    fn reset(&mut self) {
        self.base.reset();
    }

    fn plan(&mut self, state: &RobotState, path: &GlobalPath, field: &DistanceField) -> Command {
        let c = self.config;
        let here = self.base.locate(state, path);
        let position = state.position();
        let lookahead = self.lookahead(state.v);
        let (carrot, _) = lookahead_point(path, here.s, position, lookahead);
        // The carrot in the robot's frame: x ahead, y to the left.
        let carrot = state.pose.inverse_transform_point(&carrot);
        let (cy, carrot_dist) = (carrot.y, carrot.coords.norm());
        if carrot_dist < 1e-9 {
            return Command::STOP;
        }
        let angle = carrot.y.atan2(carrot.x);
        if c.use_rotate_to_heading && angle.abs() > c.rotate_to_heading_min_angle {
            return self.rotate_towards(angle, state.omega);
        }
        let curvature = 2.0 * cy / (carrot_dist * carrot_dist);

        let v_top = c.desired_linear_vel.min(self.base.limits.v_max);
        let mut v = v_top;
        let regulate =
            c.use_regulated_linear_velocity_scaling || c.use_cost_regulated_linear_velocity_scaling;
        if regulate {
            let mut curvature_vel = v;
            if c.use_regulated_linear_velocity_scaling && curvature.abs() > 1e-9 {
                let radius = 1.0 / curvature.abs();
                if radius < c.regulated_linear_scaling_min_radius {
                    curvature_vel *= radius / c.regulated_linear_scaling_min_radius;
                }
            }
            let mut cost_vel = v;
            if c.use_cost_regulated_linear_velocity_scaling {
                let edge = clearance(field, position) - self.base.limits.radius;
                if edge < c.cost_scaling_dist {
                    cost_vel *= c.cost_scaling_gain * edge.max(0.0) / c.cost_scaling_dist;
                }
            }
            v = curvature_vel
                .min(cost_vel)
                .max(c.regulated_linear_scaling_min_speed);
        }
        // Approach: slow down over the last stretch of the path.
        let remaining = path.remaining(&here);
        if remaining < c.approach_velocity_scaling_dist {
            v = (v * remaining / c.approach_velocity_scaling_dist)
                .max(c.min_approach_linear_velocity);
        }
        v = v.min(v_top);
        let mut omega = v * curvature;
        if omega.abs() > self.base.limits.w_max {
            let k = self.base.limits.w_max / omega.abs();
            v *= k;
            omega *= k;
        }
        let cmd = Command { v, omega };
        if c.use_collision_detection && self.collision_ahead(state, cmd, carrot_dist, field) {
            return self.rotate_towards(angle, state.omega);
        }
        cmd
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::path_of;
    use fleet_core::geometry::pose;

    fn at(x: f64, y: f64, yaw: f64, v: f64) -> RobotState {
        RobotState {
            pose: pose(x, y, yaw),
            v,
            omega: 0.0,
        }
    }

    #[test]
    fn full_speed_on_a_straight_path_in_the_open() {
        let map = crate::testutil::open_room(20.0);
        let path = path_of(&[[0.0, 0.0], [5.0, 0.0]]);
        let mut rpp = Rpp::new(RppConfig::default(), RobotLimits::default(), 0.1).unwrap();
        let cmd = rpp.plan(&at(0.0, 0.0, 0.0, 0.5), &path, map.field());
        assert!(
            (cmd.v - 0.5).abs() < 1e-12 && cmd.omega.abs() < 1e-12,
            "{cmd:?}"
        );
    }

    #[test]
    fn rotates_on_the_spot_towards_a_carrot_behind() {
        let map = crate::testutil::open_room(20.0);
        let path = path_of(&[[0.0, 0.0], [-5.0, 0.0]]);
        let mut rpp = Rpp::new(RppConfig::default(), RobotLimits::default(), 0.1).unwrap();
        // Heading +x, the path goes to -x; turn at most 3.2 rad/s² x 0.1 s = 0.32 rad/s.
        let cmd = rpp.plan(&at(0.0, 0.0, 0.1, 0.0), &path, map.field());
        assert_eq!(cmd.v, 0.0);
        assert!((cmd.omega - 0.32).abs() < 1e-12, "{cmd:?}");
    }

    #[test]
    fn curvature_regulation_by_hand() {
        let map = crate::testutil::open_room(20.0);
        // At rest the lookahead is 0.3 m. The path turns left at (0.25, 0): the carrot is
        // (0.25, y) with 0.0625 + y^2 = 0.09, y = 0.1658, 0.586 rad off the heading (no turn
        // on the spot). kappa = 2 y / 0.09 = 3.685, r = 0.271 < 0.9: v = 0.5 x 0.271 / 0.9 =
        // 0.151, raised to the 0.25 floor; omega = 0.25 kappa = 0.92.
        let path = path_of(&[[0.0, 0.0], [0.25, 0.0], [0.25, 3.0]]);
        let mut rpp = Rpp::new(RppConfig::default(), RobotLimits::default(), 0.1).unwrap();
        let cmd = rpp.plan(&at(0.0, 0.0, 0.0, 0.0), &path, map.field());
        let y = (0.09_f64 - 0.0625).sqrt();
        let kappa = 2.0 * y / 0.09;
        assert!((cmd.v - 0.25).abs() < 1e-9, "{cmd:?}");
        assert!((cmd.omega - 0.25 * kappa).abs() < 1e-9, "{cmd:?}");
        // A sharper turn: omega = v kappa beyond 1 rad/s scales both down.
        let path = path_of(&[[0.0, 0.0], [0.22, 0.0], [0.22, 3.0]]);
        rpp.reset();
        let cmd = rpp.plan(&at(0.0, 0.0, 0.0, 0.0), &path, map.field());
        let y = (0.09_f64 - 0.0484).sqrt();
        let kappa = 2.0 * y / 0.09;
        assert!(0.25 * kappa > 1.0);
        assert!((cmd.omega - 1.0).abs() < 1e-9, "{cmd:?}");
        assert!((cmd.v - 1.0 / kappa).abs() < 1e-9, "{cmd:?}");
    }
}
