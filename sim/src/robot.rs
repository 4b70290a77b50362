//! The simulated robot: a disc-shaped differential-drive (unicycle) base with velocity and
//! acceleration limits, integrated in fixed steps.
//!
//! At each step the commanded velocities are first clamped to the velocity limits, then the
//! robot's velocities move towards them by at most `acceleration × dt` (braking is limited
//! the same way), and the pose follows the exact unicycle arc of those velocities over the
//! step: `x' = x + v/ω (sin(θ + ω dt) - sin θ)`, `y' = y - v/ω (cos(θ + ω dt) - cos θ)`,
//! `θ' = θ + ω dt` (a straight segment when ω = 0), computed as a [`Rollout`] step. The
//! planners roll their commands out with the same [`Rollout`].
//!
//! The robot collides when the distance from its centre to the closest obstacle (the
//! distance field's bicubic sample) is below its radius.
//!
//! A pose is a [`Pose2`] (an [`Isometry2`](fleet_core::geometry::Isometry2)): its rotation's
//! unit complex carries the heading's cosine and sine, so stepping turns it by a product of
//! unit complexes, without wrapping angles.
//!
//! ```
//! use fleet_core::geometry::Pose2;
//! use fleet_sim::robot::{Command, Robot, RobotLimits};
//!
//! let mut robot = Robot::new(RobotLimits::default(), Pose2::identity())?;
//! // Full speed asked from rest: 1 m/s² reaches 0.02 m/s in one 0.02 s step.
//! robot.step(Command { v: 5.0, omega: 0.0 }, 0.02);
//! assert!((robot.state().v - 0.02).abs() < 1e-12);
//! # Ok::<(), fleet_sim::robot::RobotError>(())
//! ```

use fleet_core::distance::DistanceField;
use fleet_core::geometry::{self, Point2, Pose2, UnitComplex, Vector2};

use crate::maps::clearance;

/// A velocity command: linear `v` (m/s, forward positive) and angular `omega` (rad/s,
/// counter-clockwise positive), as in `geometry_msgs/Twist`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Command {
    /// Linear velocity, m/s.
    pub v: f64,
    /// Angular velocity, rad/s.
    pub omega: f64,
}

impl Command {
    /// Standing still.
    pub const STOP: Command = Command { v: 0.0, omega: 0.0 };
}

/// What the robot is doing: its pose in the map frame and its current velocities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// Pose in the map frame.
    pub pose: Pose2,
    /// Linear velocity, m/s.
    pub v: f64,
    /// Angular velocity, rad/s.
    pub omega: f64,
}

/// The robot's shape and limits.
///
/// The defaults describe a Pioneer 3-DX-like base as the ROS local planners are usually
/// configured for one:
///
/// | field | default | where it comes from |
/// | --- | --- | --- |
/// | `radius` | 0.25 m | a disc approximating the Pioneer 3-DX body (455 mm × 381 mm) |
/// | `v_min` | 0.0 m/s | `dwa_local_planner` `min_vel_x` default: no reversing |
/// | `v_max` | 0.5 m/s | Nav2 RPP `desired_linear_vel` default (`dwa_local_planner` `max_vel_x` is 0.55); the P3-DX can do 1.2 m/s |
/// | `w_max` | 1.0 rad/s | `dwa_local_planner` `max_vel_theta` default |
/// | `acc_lin` | 1.0 m/s² | `dwa_local_planner` `acc_lim_trans` default |
/// | `acc_ang` | 2.0 rad/s² | conservative, below the 3.2 rad/s² of `dwa_local_planner` `acc_lim_theta` and Nav2 RPP `max_angular_accel` |
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotLimits {
    /// Radius of the robot's disc, m.
    pub radius: f64,
    /// Lowest linear velocity, m/s (negative allows reversing).
    pub v_min: f64,
    /// Highest linear velocity, m/s.
    pub v_max: f64,
    /// Highest angular speed either way, rad/s.
    pub w_max: f64,
    /// Linear acceleration (and deceleration) limit, m/s².
    pub acc_lin: f64,
    /// Angular acceleration (and deceleration) limit, rad/s².
    pub acc_ang: f64,
}

impl Default for RobotLimits {
    fn default() -> RobotLimits {
        RobotLimits {
            radius: 0.25,
            v_min: 0.0,
            v_max: 0.5,
            w_max: 1.0,
            acc_lin: 1.0,
            acc_ang: 2.0,
        }
    }
}

/// Why a robot could not be built or stepped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobotError {
    /// A limit that must be positive is not.
    #[error("robot {name} must be a finite number above 0, got {value}")]
    NotPositive {
        /// The limit's name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// The linear velocity range is empty or not finite.
    #[error("robot v_min ({v_min}) must be finite and at most v_max ({v_max})")]
    VelocityRange {
        /// Lowest linear velocity, m/s.
        v_min: f64,
        /// Highest linear velocity, m/s.
        v_max: f64,
    },
    /// The starting pose is not finite.
    #[error("robot pose must be finite, got ({x}, {y}, yaw {yaw})")]
    Pose {
        /// Position, m.
        x: f64,
        /// Position, m.
        y: f64,
        /// Heading, rad.
        yaw: f64,
    },
}

impl Default for RobotState {
    /// At rest at the origin, heading +x.
    fn default() -> RobotState {
        RobotState {
            pose: Pose2::identity(),
            v: 0.0,
            omega: 0.0,
        }
    }
}

impl RobotState {
    /// Where the robot's centre is, in the map frame.
    pub fn position(&self) -> Point2<f64> {
        position(&self.pose)
    }
}

/// The point a pose stands at: the position of a robot's centre, of a task's start or goal.
#[inline]
pub fn position(pose: &Pose2) -> Point2<f64> {
    pose.translation.vector.into()
}

impl RobotLimits {
    /// Checks that every limit is a finite positive number (`v_min` finite, at most
    /// `v_max`).
    pub fn validate(&self) -> Result<(), RobotError> {
        for (name, value) in [
            ("radius", self.radius),
            ("v_max", self.v_max),
            ("w_max", self.w_max),
            ("acc_lin", self.acc_lin),
            ("acc_ang", self.acc_ang),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(RobotError::NotPositive { name, value });
            }
        }
        if !(self.v_min.is_finite() && self.v_min <= self.v_max) {
            return Err(RobotError::VelocityRange {
                v_min: self.v_min,
                v_max: self.v_max,
            });
        }
        Ok(())
    }

    /// The command clamped to the velocity limits; a non-finite component becomes 0.
    pub fn clamp(&self, cmd: Command) -> Command {
        let finite = |x: f64| if x.is_finite() { x } else { 0.0 };
        Command {
            // max/min rather than clamp: no panic on limits that were never validated.
            v: finite(cmd.v).max(self.v_min).min(self.v_max),
            omega: finite(cmd.omega).max(-self.w_max).min(self.w_max),
        }
    }

    /// The velocities reached after `dt` seconds of driving towards `cmd` (clamped) from
    /// `(v, omega)` under the acceleration limits.
    pub fn accelerate(&self, v: f64, omega: f64, cmd: Command, dt: f64) -> (f64, f64) {
        let target = self.clamp(cmd);
        let (dv, dw) = (self.acc_lin * dt, self.acc_ang * dt);
        (
            v + (target.v - v).max(-dv).min(dv),
            omega + (target.omega - omega).max(-dw).min(dw),
        )
    }
}

/// The pose reached from `pose` after driving at constant `(v, omega)` for `dt` seconds (the
/// exact unicycle arc): the first step of its [`Rollout`].
#[inline]
pub fn integrate(pose: Pose2, v: f64, omega: f64, dt: f64) -> Pose2 {
    let mut end = Rollout::new(pose, v, omega, dt).step();
    // Products of unit complexes drift from norm 1 by rounding; one cheap step brings it back.
    end.rotation.renormalize_fast();
    end
}

/// The poses a robot driving at constant `(v, omega)` from `pose` passes every `dt` seconds,
/// on the exact unicycle arc, the first one `dt` after `pose`: how the robot moves over a
/// physics step, and how the planners roll a command out to check it.
///
/// Each step moves along the chord of the arc, of length `2 v/ω sin(ω dt / 2)` (`v dt` when
/// `ω dt` is below 1e-9 rad) at the heading half-way through the turn, then turns the heading
/// by `ω dt`: the trigonometry is done once, when the rollout is made, and a step costs two
/// products of unit complexes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rollout {
    pose: Pose2,
    /// The heading's turn over one step.
    turn: UnitComplex<f64>,
    /// One step's displacement in the frame of the heading at the step's start.
    chord: Vector2<f64>,
}

impl Rollout {
    /// The rollout of `(v, omega)` from `pose` in steps of `dt` seconds.
    #[inline]
    pub fn new(pose: Pose2, v: f64, omega: f64, dt: f64) -> Rollout {
        let dtheta = omega * dt;
        let half = UnitComplex::new(0.5 * dtheta);
        let length = if dtheta.abs() < 1e-9 {
            v * dt
        } else {
            2.0 * v / omega * half.im
        };
        Rollout {
            pose,
            turn: UnitComplex::new(dtheta),
            chord: Vector2::new(half.re, half.im) * length,
        }
    }

    /// The pose one step further.
    #[inline]
    pub fn step(&mut self) -> Pose2 {
        let p = &mut self.pose;
        p.translation.vector += p.rotation * self.chord;
        p.rotation *= self.turn;
        *p
    }
}

impl Iterator for Rollout {
    type Item = Pose2;

    #[inline]
    fn next(&mut self) -> Option<Pose2> {
        Some(self.step())
    }
}

/// A differential-drive robot: its limits and current state.
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    limits: RobotLimits,
    state: RobotState,
}

impl Robot {
    /// A robot at rest at `pose`.
    pub fn new(limits: RobotLimits, pose: Pose2) -> Result<Robot, RobotError> {
        limits.validate()?;
        if !geometry::is_finite(&pose) {
            return Err(RobotError::Pose {
                x: pose.translation.x,
                y: pose.translation.y,
                yaw: geometry::yaw(&pose),
            });
        }
        Ok(Robot {
            limits,
            state: RobotState {
                pose,
                v: 0.0,
                omega: 0.0,
            },
        })
    }

    /// The robot's limits.
    pub fn limits(&self) -> &RobotLimits {
        &self.limits
    }

    /// The robot's current pose and velocities.
    pub fn state(&self) -> RobotState {
        self.state
    }

    /// Advances the robot by `dt` seconds driving towards `cmd`: the velocities change first
    /// (clamped, acceleration-limited), then the pose follows their arc.
    pub fn step(&mut self, cmd: Command, dt: f64) {
        let s = &mut self.state;
        let (v, omega) = self.limits.accelerate(s.v, s.omega, cmd, dt);
        s.v = v;
        s.omega = omega;
        s.pose = integrate(s.pose, v, omega, dt);
    }

    /// The distance from the robot's centre to the closest obstacle, m (infinite without
    /// obstacle).
    pub fn clearance(&self, field: &DistanceField) -> f64 {
        clearance(field, self.state.position())
    }

    /// Whether the robot touches an obstacle: its centre is closer than its radius.
    pub fn in_collision(&self, field: &DistanceField) -> bool {
        self.clearance(field) < self.limits.radius
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fleet_core::geometry::{pose, yaw};
    use std::f64::consts::{FRAC_PI_2, PI};

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn commands_are_clamped_to_the_velocity_limits() {
        let l = RobotLimits::default();
        assert_eq!(
            l.clamp(Command {
                v: 3.0,
                omega: -4.0
            }),
            Command {
                v: 0.5,
                omega: -1.0
            }
        );
        assert_eq!(
            l.clamp(Command {
                v: -1.0,
                omega: 0.3
            }),
            Command { v: 0.0, omega: 0.3 }
        );
        assert_eq!(
            l.clamp(Command {
                v: f64::NAN,
                omega: f64::INFINITY
            }),
            Command::STOP
        );
    }

    #[test]
    fn acceleration_is_limited_per_step() {
        let mut r = Robot::new(RobotLimits::default(), Pose2::identity()).unwrap();
        let full = Command { v: 0.5, omega: 1.0 };
        // 1 m/s² and 2 rad/s² over 0.02 s: +0.02 m/s and +0.04 rad/s per step.
        r.step(full, 0.02);
        assert!(close(r.state().v, 0.02) && close(r.state().omega, 0.04));
        for _ in 0..9 {
            r.step(full, 0.02);
        }
        // After 0.2 s: 0.2 m/s and 0.4 rad/s.
        assert!(close(r.state().v, 0.2) && close(r.state().omega, 0.4));
        // v reaches 0.5 after 0.5 s, omega 1.0 after 0.5 s, then stay.
        for _ in 0..40 {
            r.step(full, 0.02);
        }
        assert!(close(r.state().v, 0.5) && close(r.state().omega, 1.0));
        // Braking is limited too: one step of STOP takes 0.02 m/s and 0.04 rad/s off.
        r.step(Command::STOP, 0.02);
        assert!(close(r.state().v, 0.48) && close(r.state().omega, 0.96));
    }

    #[test]
    fn velocities_never_leave_the_limits() {
        let l = RobotLimits::default();
        let mut r = Robot::new(l, Pose2::identity()).unwrap();
        let cmds = [(9.0, 9.0), (-9.0, -9.0), (0.3, -0.2), (1e9, -1e9)];
        for k in 0..400 {
            let (v, omega) = cmds[(k / 37) % cmds.len()];
            let before = r.state();
            r.step(Command { v, omega }, 0.02);
            let s = r.state();
            assert!(s.v >= l.v_min - 1e-12 && s.v <= l.v_max + 1e-12);
            assert!(s.omega.abs() <= l.w_max + 1e-12);
            assert!((s.v - before.v).abs() <= l.acc_lin * 0.02 + 1e-12);
            assert!((s.omega - before.omega).abs() <= l.acc_ang * 0.02 + 1e-12);
        }
    }

    #[test]
    fn straight_and_arc_integration_by_hand() {
        // Straight: 0.5 m/s for 2 s heading 90 degrees: (0, 1).
        let p = integrate(pose(0.0, 0.0, FRAC_PI_2), 0.5, 0.0, 2.0);
        assert!((position(&p) - Point2::new(0.0, 1.0)).norm() < 1e-9);
        assert!(close(yaw(&p), FRAC_PI_2));
        // Quarter circle of radius 1 (v = 0.5, omega = 0.5) from the origin heading +x:
        // ends at (1, 1) heading +y after pi s.
        let p = integrate(Pose2::identity(), 0.5, 0.5, PI);
        assert!((position(&p) - Point2::new(1.0, 1.0)).norm() < 1e-9);
        assert!(close(yaw(&p), FRAC_PI_2));
        // Turning on the spot does not move.
        let p = integrate(Pose2::identity(), 0.0, 1.0, 1.0);
        assert!(position(&p).coords.norm() < 1e-12 && close(yaw(&p), 1.0));
    }

    #[test]
    fn rollout_steps_follow_the_closed_form_arc() {
        let start = pose(1.0, -2.0, 0.7);
        for (v, omega) in [
            (0.5, 0.0),
            (0.4, 0.8),
            (0.3, -1e-12),
            (0.0, 1.0),
            (0.5, -0.6),
        ] {
            for (k, p) in Rollout::new(start, v, omega, 0.1).take(17).enumerate() {
                let t = 0.1 * (k + 1) as f64;
                let theta = 0.7 + omega * t;
                let want = if omega.abs() < 1e-9 {
                    Point2::new(1.0 + v * t * 0.7_f64.cos(), -2.0 + v * t * 0.7_f64.sin())
                } else {
                    let r = v / omega;
                    Point2::new(
                        1.0 + r * (theta.sin() - 0.7_f64.sin()),
                        -2.0 - r * (theta.cos() - 0.7_f64.cos()),
                    )
                };
                assert!(
                    (position(&p) - want).norm() < 1e-12,
                    "{v} {omega} {k}: {p:?}, not {want:?}"
                );
                assert!((p.rotation.angle_to(&UnitComplex::new(theta))).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn headings_stay_unit_and_within_minus_pi_pi() {
        // Thirteen and three quarter turns on the spot in 0.02 s steps: the heading ends at
        // -π/2 and the rotation is still a unit complex.
        let mut p = Pose2::identity();
        for _ in 0..1375 {
            p = integrate(p, 0.0, PI, 0.02);
        }
        assert!(close(yaw(&p), -FRAC_PI_2), "{}", yaw(&p));
        assert!((p.rotation.norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_limits_and_poses_are_refused() {
        let l = RobotLimits {
            acc_lin: 0.0,
            ..RobotLimits::default()
        };
        assert_eq!(
            Robot::new(l, Pose2::identity()).unwrap_err().to_string(),
            "robot acc_lin must be a finite number above 0, got 0"
        );
        let l = RobotLimits {
            v_min: 1.0,
            ..RobotLimits::default()
        };
        assert!(matches!(
            Robot::new(l, Pose2::identity()),
            Err(RobotError::VelocityRange { .. })
        ));
        let p = pose(f64::NAN, 0.0, 0.0);
        assert!(matches!(
            Robot::new(RobotLimits::default(), p),
            Err(RobotError::Pose { .. })
        ));
    }

    #[test]
    fn collision_is_centre_closer_than_the_radius() {
        // 2 m x 1 m of 0.05 m cells, wall in the leftmost column (centre x = 0.025).
        let map = crate::testutil::walled("wall", (40, 20), Pose2::identity(), |i, _| i == 0);
        let field = map.field();
        let at = |x: f64| Robot::new(RobotLimits::default(), pose(x, 0.525, 0.0)).unwrap();
        // Cell centres at x = 0.025 + 0.05 k: distance 0.05 k.
        assert!(at(0.225).in_collision(field)); // 0.20 m
        assert!(!at(0.325).in_collision(field)); // 0.30 m
        assert!((at(0.325).clearance(field) - 0.30).abs() < 1e-6);
    }
}
