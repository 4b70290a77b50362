//! Local planners: what turns the robot's state, the global path and the distance field into
//! a velocity command, once per control period.
//!
//! Three real algorithms, each reacting to obstacles through the distance field:
//!
//! - [`dwa`]: the Dynamic Window Approach (Fox, Burgard & Thrun 1997), scored as ROS
//!   `dwa_local_planner` does.
//! - [`rpp`]: Regulated Pure Pursuit (Macenski et al. 2023), with Nav2's defaults.
//! - [`apf`]: an artificial potential field (Khatib 1986) pulled along the path.
//!
//! [`PlannerKind`] names them for the command line.
//!
//! ```
//! use fleet_sim::planners::PlannerKind;
//!
//! let kind = PlannerKind::from_name("rpp")?;
//! let planner = kind.build(&Default::default(), 0.1)?;
//! assert_eq!(planner.name(), "rpp");
//! assert!(PlannerKind::from_name("teb").unwrap_err().to_string().contains("dwa, rpp, apf"));
//! # Ok::<(), fleet_sim::planners::PlannerError>(())
//! ```

pub mod apf;
pub mod dwa;
pub mod rpp;

use std::fmt;
use std::str::FromStr;

use fleet_core::distance::DistanceField;
use fleet_core::geometry::Point2;

use crate::global_path::{GlobalPath, Projection};
use crate::robot::{Command, RobotError, RobotLimits, RobotState};

/// A local planner: called once per control period with what the robot knows, it answers
/// the velocity command to drive until the next call.
///
/// A planner may keep state between calls (its progress along the path, a trajectory it
/// committed to); [`reset`](LocalPlanner::reset) forgets it before a new path.
pub trait LocalPlanner: Send {
    /// The planner's short name (`"dwa"`, `"rpp"`, `"apf"`).
    fn name(&self) -> &'static str;

    /// Forgets what earlier calls learnt, before following a new path.
    fn reset(&mut self);

    /// The command for the robot in `state` following `path` among the obstacles of
    /// `field`. The goal is the path's last point.
    fn plan(&mut self, state: &RobotState, path: &GlobalPath, field: &DistanceField) -> Command;

    /// What the planner's `field` is made of on a robot with sensors: the local costmap's
    /// lethal cells (the default: DWA's scoring and collision check, RPP's collision check)
    /// or the laser's points alone (the potential field's repulsion).
    fn senses(&self) -> Senses {
        Senses::Costmap
    }
}

/// Which sensor a planner's obstacles come from on a robot with sensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Senses {
    /// The local costmap's lethal cells (static map and laser).
    Costmap,
    /// The laser's points.
    Scan,
}

/// The local planners fleet-sim has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PlannerKind {
    /// The Dynamic Window Approach, [`dwa::Dwa`].
    Dwa,
    /// Regulated Pure Pursuit, [`rpp::Rpp`].
    Rpp,
    /// The artificial potential field, [`apf::Apf`].
    Apf,
}

/// Why a planner could not be had.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlannerError {
    /// No planner has this name.
    #[error("unknown planner `{0}`: the planners are dwa, rpp, apf")]
    Unknown(String),
    /// A planner setting is out of range.
    #[error("{planner} {name} must be {rule}, got {value}")]
    Config {
        /// The planner.
        planner: &'static str,
        /// The setting's name.
        name: &'static str,
        /// What it must be.
        rule: &'static str,
        /// Its value.
        value: f64,
    },
    /// The robot limits are not valid.
    #[error("bad robot limits for the planner: {0}")]
    Limits(#[from] RobotError),
}

/// Checks a planner's settings: `positive` (finite, above 0) or else finite and at least 0.
fn check(
    planner: &'static str,
    settings: &[(&'static str, f64, bool)],
) -> Result<(), PlannerError> {
    for &(name, value, positive) in settings {
        let ok = value.is_finite() && if positive { value > 0.0 } else { value >= 0.0 };
        if !ok {
            return Err(PlannerError::Config {
                planner,
                name,
                rule: if positive {
                    "a finite number above 0"
                } else {
                    "a finite number of at least 0"
                },
                value,
            });
        }
    }
    Ok(())
}

impl PlannerKind {
    /// Every planner, in the order of their names in errors.
    pub const ALL: [PlannerKind; 3] = [PlannerKind::Dwa, PlannerKind::Rpp, PlannerKind::Apf];

    /// The planner called `name` (`dwa`, `rpp` or `apf`, any case).
    pub fn from_name(name: &str) -> Result<PlannerKind, PlannerError> {
        PlannerKind::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(name.trim()))
            .ok_or_else(|| PlannerError::Unknown(name.to_owned()))
    }

    /// The planner's name.
    pub fn name(self) -> &'static str {
        match self {
            PlannerKind::Dwa => "dwa",
            PlannerKind::Rpp => "rpp",
            PlannerKind::Apf => "apf",
        }
    }

    /// A planner of this kind with its default settings, for a robot with `limits` called
    /// every `control_period` seconds; an error if the limits or the period are not valid.
    pub fn build(
        self,
        limits: &RobotLimits,
        control_period: f64,
    ) -> Result<Box<dyn LocalPlanner>, PlannerError> {
        Ok(match self {
            PlannerKind::Dwa => Box::new(dwa::Dwa::new(
                dwa::DwaConfig::default(),
                *limits,
                control_period,
            )?),
            PlannerKind::Rpp => Box::new(rpp::Rpp::new(
                rpp::RppConfig::default(),
                *limits,
                control_period,
            )?),
            PlannerKind::Apf => Box::new(apf::Apf::new(
                apf::ApfConfig::default(),
                *limits,
                control_period,
            )?),
        })
    }
}

impl fmt::Display for PlannerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for PlannerKind {
    type Err = PlannerError;

    fn from_str(s: &str) -> Result<PlannerKind, PlannerError> {
        PlannerKind::from_name(s)
    }
}

/// What each planner here holds besides its own settings: the robot's limits, the control
/// period, and the robot's progress along the path.
#[derive(Debug, Clone)]
pub(crate) struct PlannerBase {
    /// The robot's limits.
    pub(crate) limits: RobotLimits,
    /// Seconds between two calls.
    pub(crate) period: f64,
    tracker: PathTracker,
}

impl PlannerBase {
    /// Checks the robot's limits, the control period (a finite number above 0) and the
    /// `planner`'s own `settings` (`(name, value, positive)`: finite and above 0 if
    /// `positive`, else finite and at least 0), in that order.
    pub(crate) fn new(
        planner: &'static str,
        limits: RobotLimits,
        control_period: f64,
        settings: &[(&'static str, f64, bool)],
    ) -> Result<PlannerBase, PlannerError> {
        limits.validate()?;
        check(planner, &[("control_period", control_period, true)])?;
        check(planner, settings)?;
        Ok(PlannerBase {
            limits,
            period: control_period,
            tracker: PathTracker::default(),
        })
    }

    /// Forgets the progress along the path.
    pub(crate) fn reset(&mut self) {
        self.tracker.reset();
    }

    /// The projection on the path of the robot in `state`, near the previous one.
    pub(crate) fn locate(&mut self, state: &RobotState, path: &GlobalPath) -> Projection {
        self.tracker.update(path, state.position())
    }
}

/// Where the robot is along the path, followed from call to call so that the projection
/// never jumps to another stretch of the path that passes nearby (behind a wall, say).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PathTracker {
    /// Arc length of the last projection, once there is one.
    s: Option<f64>,
}

impl PathTracker {
    /// How far back from the last projection the next one may land, m.
    const BACK: f64 = 0.5;
    /// How far ahead, m.
    const AHEAD: f64 = 2.0;
    /// Beyond this distance from the path the robot is searched along the whole path.
    const LOST: f64 = 2.0;

    /// Forgets the progress.
    pub fn reset(&mut self) {
        self.s = None;
    }

    /// The projection of the robot at `p` on the path, near the previous one.
    pub fn update(&mut self, path: &GlobalPath, p: Point2<f64>) -> Projection {
        let here = match self.s {
            Some(s) => {
                let near = path.project(p, s - Self::BACK, s + Self::AHEAD);
                if near.distance > Self::LOST {
                    path.project(p, 0.0, f64::INFINITY)
                } else {
                    near
                }
            }
            None => path.project(p, 0.0, f64::INFINITY),
        };
        self.s = Some(here.s);
        here
    }
}

/// The first point ahead of `s0` along the path that is `lookahead` metres from `q` (where
/// the path leaves the circle of that radius, found exactly on the segment that crosses it),
/// or the path's end if the whole rest of the path is inside; with its arc length.
pub(crate) fn lookahead_point(
    path: &GlobalPath,
    s0: f64,
    q: Point2<f64>,
    lookahead: f64,
) -> (Point2<f64>, f64) {
    let s0 = s0.clamp(0.0, path.length());
    let mut a = path.point_at(s0);
    if (a - q).norm() >= lookahead {
        return (a, s0);
    }
    let (points, s) = (path.points(), path.arc_lengths());
    let mut sa = s0;
    // First point of the path beyond s0.
    let first = s.partition_point(|&sk| sk <= s0);
    for k in first..points.len() {
        let b = points[k];
        if (b - q).norm() >= lookahead {
            // |a + t (b - a) - q| = lookahead, with |a - q| < lookahead: the positive root.
            let (d, f) = (b - a, a - q);
            let qa = d.norm_squared();
            let qb = 2.0 * f.dot(&d);
            let qc = f.norm_squared() - lookahead * lookahead;
            let t = if qa > 0.0 {
                ((-qb + (qb * qb - 4.0 * qa * qc).max(0.0).sqrt()) / (2.0 * qa)).clamp(0.0, 1.0)
            } else {
                0.0
            };
            return (a + d * t, sa + t * (s[k] - sa));
        }
        a = b;
        sa = s[k];
    }
    (path.goal(), path.length())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::path_of;

    #[test]
    fn names_round_trip() {
        for k in PlannerKind::ALL {
            assert_eq!(PlannerKind::from_name(k.name()), Ok(k));
            assert_eq!(k.to_string().parse::<PlannerKind>(), Ok(k));
            assert_eq!(
                k.build(&RobotLimits::default(), 0.1).unwrap().name(),
                k.name()
            );
            assert!(matches!(
                k.build(&RobotLimits::default(), 0.0),
                Err(PlannerError::Config {
                    name: "control_period",
                    ..
                })
            ));
            let bad = RobotLimits {
                w_max: f64::NAN,
                ..RobotLimits::default()
            };
            assert!(matches!(k.build(&bad, 0.1), Err(PlannerError::Limits(_))));
        }
        assert_eq!(PlannerKind::from_name(" DWA "), Ok(PlannerKind::Dwa));
        assert_eq!(
            PlannerKind::from_name("teb").unwrap_err().to_string(),
            "unknown planner `teb`: the planners are dwa, rpp, apf"
        );
    }

    #[test]
    fn lookahead_point_on_a_straight_path() {
        let path = path_of(&[[0.0, 0.0], [10.0, 0.0]]);
        let (p, s) = lookahead_point(&path, 2.0, Point2::new(2.0, 0.0), 0.6);
        assert!((p.x - 2.6).abs() < 1e-9 && p.y.abs() < 1e-12 && (s - 2.6).abs() < 1e-9);
        // Near the end: the end itself.
        let (p, _) = lookahead_point(&path, 9.8, Point2::new(9.8, 0.0), 0.6);
        assert_eq!(p, Point2::new(10.0, 0.0));
    }

    #[test]
    fn tracker_stays_on_its_stretch_of_a_hairpin() {
        // Out along y = 0, back along y = 0.4: a point at y = 0.25 is closer to the way back,
        // but a robot that has been driving out stays on the way out.
        let path = path_of(&[[0.0, 0.0], [5.0, 0.0], [5.0, 0.4], [0.0, 0.4]]);
        let mut t = PathTracker::default();
        for k in 0..10 {
            t.update(&path, Point2::new(0.2 * k as f64, 0.0));
        }
        let p = t.update(&path, Point2::new(2.0, 0.25));
        assert!(p.s < 5.0, "{p:?}");
        let mut fresh = PathTracker::default();
        assert!(fresh.update(&path, Point2::new(2.0, 0.25)).s > 5.0);
    }
}
