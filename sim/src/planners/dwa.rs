//! The Dynamic Window Approach (Fox, Burgard & Thrun, "The dynamic window approach to
//! collision avoidance", IEEE RAM 1997), scored after ROS `dwa_local_planner`.
//!
//! Each call samples a grid of `v_samples × w_samples` velocity pairs over the dynamic window:
//! the velocities reachable from the current ones within one control period under the
//! acceleration limits, cut to the velocity limits. Each pair is rolled out at constant
//! velocity over `sim_time` seconds in steps of `sim_step`, and the trajectory is dropped if
//! any point of it comes closer to an obstacle than the robot's radius plus `safety_margin`
//! (Fox's admissible velocities: with `sim_time` longer than the stopping time, a
//! trajectory free that long is one the robot can still brake on). The others are scored as
//! `dwa_local_planner` does, the lowest cost winning:
//!
//! - `path_distance_bias` × the distance (m) from the trajectory's end to the global path,
//! - `goal_distance_bias` × the distance (m) from its end to the local goal, the point
//!   `local_goal_distance` metres ahead on the path (what ROS takes where the path leaves the
//!   local costmap), counted along the path,
//! - the same two terms for the point `forward_point_distance` ahead of the end along its
//!   heading (ROS's alignment and goal-front costs, which make the robot face the path),
//!   dropped within `goal_align_distance` of the goal (ROS drops them within
//!   `forward_point_distance`, which leaves a robot parked a forward point short of the goal
//!   when the goal tolerance is wider than that: the two goal terms then balance),
//! - `occdist_scale` × the highest costmap cost along the trajectory, with the cost of ROS
//!   `costmap_2d`'s inflation layer: 252 e^{-cost_scaling_factor (d - radius)} for
//!   centre distances `d` up to `inflation_radius`, 0 beyond.
//!
//! ROS multiplies distances counted in cells by `resolution × bias`, so the biases here
//! multiply metres. When no trajectory is admissible the planner stops (zero command); a
//! disc turning on the spot cannot hit anything, so the next window has a way out.

use fleet_core::distance::DistanceField;
use fleet_core::geometry::{Point2, UnitComplex, Vector2};

use super::{LocalPlanner, PlannerBase, PlannerError};
use crate::global_path::GlobalPath;
use crate::maps::clearance;
use crate::robot::{self, Command, RobotLimits, RobotState, Rollout};

/// Settings of the DWA planner. Defaults after `dwa_local_planner` where it has the setting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DwaConfig {
    /// Rollout horizon, s. ROS default 1.7 s.
    pub sim_time: f64,
    /// Rollout step, s. 0.1 s (ROS samples every `sim_granularity` = 0.025 m; at 0.5 m/s a
    /// 0.1 s step is 0.05 m, one cell).
    pub sim_step: f64,
    /// Linear velocity samples. 10 (ROS default 3).
    pub v_samples: usize,
    /// Angular velocity samples. ROS default 20.
    pub w_samples: usize,
    /// Weight of the distance to the path, per m. ROS default 32.
    pub path_distance_bias: f64,
    /// Weight of the distance to the local goal, per m. ROS default 24.
    pub goal_distance_bias: f64,
    /// Weight of the costmap cost (0-254). ROS default 0.01.
    pub occdist_scale: f64,
    /// Distance of the alignment point ahead of a trajectory's end, m. ROS default 0.325.
    pub forward_point_distance: f64,
    /// Distance to the goal within which the forward-point terms are dropped, m. 1.0.
    pub goal_align_distance: f64,
    /// How far ahead on the path the local goal lies, m. 3 m (the edge of a 6 m rolling
    /// local costmap).
    pub local_goal_distance: f64,
    /// Inflation radius of the costmap, m. `costmap_2d` default 0.55.
    pub inflation_radius: f64,
    /// Decay of the inflation cost, 1/m. `costmap_2d` default 10.
    pub cost_scaling_factor: f64,
    /// Clearance beyond the radius a trajectory point needs, m. 0.02.
    pub safety_margin: f64,
}

impl Default for DwaConfig {
    fn default() -> DwaConfig {
        DwaConfig {
            sim_time: 1.7,
            sim_step: 0.1,
            v_samples: 10,
            w_samples: 20,
            path_distance_bias: 32.0,
            goal_distance_bias: 24.0,
            occdist_scale: 0.01,
            forward_point_distance: 0.325,
            goal_align_distance: 1.0,
            local_goal_distance: 3.0,
            inflation_radius: 0.55,
            cost_scaling_factor: 10.0,
            safety_margin: 0.02,
        }
    }
}

/// The DWA planner.
#[derive(Debug, Clone)]
pub struct Dwa {
    config: DwaConfig,
    base: PlannerBase,
}

impl Dwa {
    /// A DWA planner for a robot with `limits`, called every `control_period` seconds; an
    /// error if a setting is out of range (the rollout may have at most 10,000 steps).
    pub fn new(
        config: DwaConfig,
        limits: RobotLimits,
        control_period: f64,
    ) -> Result<Dwa, PlannerError> {
        let c = &config;
        let base = PlannerBase::new(
            "dwa",
            limits,
            control_period,
            &[
                ("sim_time", c.sim_time, true),
                ("sim_step", c.sim_step, true),
                ("v_samples", c.v_samples as f64, true),
                ("w_samples", c.w_samples as f64, true),
                ("path_distance_bias", c.path_distance_bias, false),
                ("goal_distance_bias", c.goal_distance_bias, false),
                ("occdist_scale", c.occdist_scale, false),
                ("forward_point_distance", c.forward_point_distance, false),
                ("goal_align_distance", c.goal_align_distance, false),
                ("local_goal_distance", c.local_goal_distance, false),
                ("inflation_radius", c.inflation_radius, false),
                ("cost_scaling_factor", c.cost_scaling_factor, false),
                ("safety_margin", c.safety_margin, false),
            ],
        )?;
        if c.sim_time / c.sim_step > 10_000.0 {
            return Err(PlannerError::Config {
                planner: "dwa",
                name: "sim_step",
                rule: "at least sim_time / 10000",
                value: c.sim_step,
            });
        }
        Ok(Dwa { config, base })
    }

    /// The planner's settings.
    pub fn config(&self) -> &DwaConfig {
        &self.config
    }

    /// `costmap_2d`'s inflation cost at centre distance `d` from the closest obstacle.
    fn cell_cost(&self, d: f64) -> f64 {
        let r = self.base.limits.radius;
        if d < r {
            253.0
        } else if d > self.config.inflation_radius {
            0.0
        } else {
            252.0 * (-self.config.cost_scaling_factor * (d - r)).exp()
        }
    }
}

/// Evenly spaced samples of `[lo, hi]` (one sample, `lo`, when the range is empty).
fn samples(lo: f64, hi: f64, n: usize) -> impl Iterator<Item = f64> {
    let n = n.max(1);
    let step = if n > 1 {
        (hi - lo) / (n - 1) as f64
    } else {
        0.0
    };
    (0..n).map(move |k| {
        if k + 1 == n && n > 1 {
            hi
        } else {
            lo + step * k as f64
        }
    })
}

impl LocalPlanner for Dwa {
    fn name(&self) -> &'static str {
        "dwa"
    }

    fn reset(&mut self) {
        self.base.reset();
    }

    fn plan(&mut self, state: &RobotState, path: &GlobalPath, field: &DistanceField) -> Command {
        let c = self.config;
        let l = self.base.limits;
        let pose = state.pose;
        let here = self.base.locate(state, path);
        let position = state.position();
        let s_local = (here.s + c.local_goal_distance).min(path.length());
        let near_goal = (path.goal() - position).norm() <= c.goal_align_distance;
        // Distances of a point to the path and, along it, to the local goal; searched near
        // the robot's own projection.
        let (s_lo, s_hi) = (here.s - 0.5, s_local + 0.5);
        let score_point = |p: Point2<f64>| -> (f64, f64) {
            let p = path.project(p, s_lo, s_hi);
            (p.distance, (s_local - p.s).max(0.0) + p.distance)
        };

        let (dv, dw) = (l.acc_lin * self.base.period, l.acc_ang * self.base.period);
        let (v_lo, v_hi) = ((state.v - dv).max(l.v_min), (state.v + dv).min(l.v_max));
        let (w_lo, w_hi) = (
            (state.omega - dw).max(-l.w_max),
            (state.omega + dw).min(l.w_max),
        );
        // If the current velocity lies outside the limits, the window is empty: take the
        // closest limit.
        let (v_lo, v_hi) = if v_lo > v_hi {
            (v_hi, v_hi)
        } else {
            (v_lo, v_hi)
        };
        let (w_lo, w_hi) = if w_lo > w_hi {
            (w_hi, w_hi)
        } else {
            (w_lo, w_hi)
        };

        let steps = (c.sim_time / c.sim_step).ceil().max(1.0) as usize;
        let need = l.radius + c.safety_margin;
        let mut best: Option<(f64, Command)> = None;
        for v in samples(v_lo, v_hi, c.v_samples) {
            for omega in samples(w_lo, w_hi, c.w_samples) {
                // The arc of (v, omega), step by step (no trigonometry in the loop).
                let mut p = position;
                let mut nearest = f64::INFINITY;
                let mut admissible = true;
                // Turning on the spot stays where it is: one check is enough.
                let checks = if v == 0.0 { 1 } else { steps };
                for step in Rollout::new(pose, v, omega, c.sim_step).take(checks) {
                    p = robot::position(&step);
                    let d = clearance(field, p);
                    if d < need {
                        admissible = false;
                        break;
                    }
                    nearest = nearest.min(d);
                }
                if !admissible {
                    continue;
                }
                // The cost falls with the distance: the worst point is the nearest one.
                let worst = self.cell_cost(nearest);
                let (path_d, goal_d) = score_point(p);
                let mut cost = c.path_distance_bias * path_d
                    + c.goal_distance_bias * goal_d
                    + c.occdist_scale * worst;
                if !near_goal {
                    // The heading at the end of the whole horizon (also when turning on the
                    // spot was checked once).
                    let end = pose.rotation * UnitComplex::new(omega * c.sim_step * steps as f64);
                    let f = p + Vector2::new(end.re, end.im) * c.forward_point_distance;
                    let (fp, fg) = score_point(f);
                    cost += c.path_distance_bias * fp + c.goal_distance_bias * fg;
                }
                match best {
                    Some((b, _)) if b <= cost => {}
                    _ => best = Some((cost, Command { v, omega })),
                }
            }
        }
        best.map_or(Command::STOP, |(_, cmd)| cmd)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::path_of;

    #[test]
    fn window_samples_cover_the_range() {
        let s: Vec<f64> = samples(0.1, 0.3, 3).collect();
        assert_eq!(s.len(), 3);
        assert!((s[0] - 0.1).abs() < 1e-12 && (s[1] - 0.2).abs() < 1e-12 && s[2] == 0.3);
        assert_eq!(samples(0.2, 0.2, 1).collect::<Vec<_>>(), vec![0.2]);
    }

    #[test]
    fn commands_stay_in_the_dynamic_window() {
        let map = crate::testutil::open_room(20.0);
        let path = path_of(&[[0.0, 0.0], [0.0, 5.0]]);
        let limits = RobotLimits::default();
        let mut dwa = Dwa::new(DwaConfig::default(), limits, 0.1).unwrap();
        let state = RobotState {
            v: 0.3,
            ..RobotState::default()
        };
        let cmd = dwa.plan(&state, &path, map.field());
        // Window: v in [0.2, 0.4], omega in [-0.2, 0.2]. The path is to the left: turn left.
        assert!(cmd.v >= 0.2 - 1e-12 && cmd.v <= 0.4 + 1e-12, "{cmd:?}");
        assert!(cmd.omega > 0.0 && cmd.omega <= 0.2 + 1e-12, "{cmd:?}");
    }

    #[test]
    fn heads_along_a_straight_path_at_speed() {
        let map = crate::testutil::open_room(20.0);
        let path = path_of(&[[0.0, 0.0], [5.0, 0.0]]);
        let mut dwa = Dwa::new(DwaConfig::default(), RobotLimits::default(), 0.1).unwrap();
        let state = RobotState {
            v: 0.45,
            ..RobotState::default()
        };
        let cmd = dwa.plan(&state, &path, map.field());
        assert!(
            (cmd.v - 0.5).abs() < 1e-12 && cmd.omega.abs() < 0.05,
            "{cmd:?}"
        );
    }
}
