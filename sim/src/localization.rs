//! Odometry drift and the localization that undoes it, as nav2 robots show them on TF.
//!
//! Each episode the odometry frame `odom` starts at the robot's spawn pose, then drifts: its
//! pose in the map moves at a constant rate (`drift` metres per second in a direction drawn
//! from the seed, and a fifth of that in radians per second of heading, either way), so
//! `map -> odom` at time `t` of the episode is `spawn × (r_x t, r_y t, r_θ t)` and the
//! odometry reports the true pose seen from there, `(map -> odom)⁻¹ × truth`.
//!
//! The localization publishes `map -> odom` at 20 Hz, post-dated by 0.1 s as AMCL's
//! `transform_tolerance` does (the first one of an episode also at its start), so that
//! every odometry stamp lies between two of them. With `noise` above 0, each published
//! estimate is off the truth by a Gaussian error of that standard deviation (metres each
//! axis, and a tenth of it in radians of heading). Since the drift is linear in time, the
//! interpolation a TF buffer does between two published transforms gives the true
//! `map -> odom` at any stamp between them: without noise the robot's pose through TF is the
//! truth within float error.
//!
//! ```
//! use fleet_core::geometry::pose;
//! use fleet_sim::localization::Localization;
//!
//! let spawn = pose(2.0, 1.0, 0.5);
//! let mut loc = Localization::new(spawn, 0.01, 0.0, 3);
//! assert_eq!(loc.map_to_odom(0.0), spawn);
//! // Two fixes at the start, stamped 0 and 0.1 s; then one each 0.05 s, 0.1 s ahead.
//! assert_eq!(loc.due(0.0).iter().map(|f| f.stamp).collect::<Vec<_>>(), [0.0, 0.1]);
//! assert!(loc.due(0.04).is_empty());
//! assert_eq!(loc.due(0.06)[0].stamp, 0.05 + 0.1);
//! // After 100 s the odometry frame has moved by 1 m.
//! let moved = loc.map_to_odom(100.0).translation.vector - spawn.translation.vector;
//! assert!((moved.norm() - 1.0).abs() < 1e-9);
//! ```

use fleet_core::geometry::{Pose2, UnitComplex, Vector2};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Localization fixes per second, Hz.
pub const RATE: f64 = 20.0;
/// How far ahead a fix is stamped, s.
pub const LEAD: f64 = 0.1;

/// One published `map -> odom` estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fix {
    /// Stamp on the episode's clock, s.
    pub stamp: f64,
    /// The estimated pose of `odom` in the map.
    pub map_to_odom: Pose2,
}

/// The drift of one episode's odometry frame and its localization (see the module docs).
#[derive(Debug, Clone)]
pub struct Localization {
    spawn: Pose2,
    /// Drift of the odometry frame's origin, m/s (in the spawn's frame), and heading, rad/s.
    rate: Vector2<f64>,
    yaw_rate: f64,
    noise: f64,
    rng: StdRng,
    /// Number of fixes published so far.
    fixes: u64,
    latest: Option<Fix>,
}

impl Localization {
    /// The odometry frame of an episode that starts at `spawn`, drifting at `drift` m/s,
    /// localized with an error of standard deviation `noise`, from `seed`.
    pub fn new(spawn: Pose2, drift: f64, noise: f64, seed: u64) -> Localization {
        let mut rng = StdRng::seed_from_u64(seed);
        let a = rng.gen::<f64>() * std::f64::consts::TAU;
        let sign = if rng.gen::<bool>() { 1.0 } else { -1.0 };
        Localization {
            spawn,
            rate: Vector2::new(a.cos(), a.sin()) * drift,
            yaw_rate: sign * drift / 5.0,
            noise,
            rng,
            fixes: 0,
            latest: None,
        }
    }

    /// The true pose of the odometry frame in the map at `t`.
    pub fn map_to_odom(&self, t: f64) -> Pose2 {
        let drift = Pose2::new(self.rate * t, self.yaw_rate * t);
        self.spawn * drift
    }

    /// The odometry's view of the true pose `truth` at `t`.
    pub fn odom_pose(&self, truth: &Pose2, t: f64) -> Pose2 {
        self.map_to_odom(t).inverse() * truth
    }

    /// The fixes due by `t` that were not yet published, in order (at most two).
    pub fn due(&mut self, t: f64) -> Vec<Fix> {
        let mut out = Vec::new();
        if self.fixes == 0 {
            out.push(self.fix(0.0));
            self.fixes = 1;
        }
        // Fix k (k ≥ 1) is due at k / RATE and stamped LEAD after; the first is stamped 0.
        while (self.fixes as f64 - 1.0) / RATE <= t + 1e-9 {
            let due = (self.fixes as f64 - 1.0) / RATE;
            let fix = self.fix(due + LEAD);
            out.push(fix);
            self.fixes += 1;
        }
        out
    }

    /// The latest published estimate, if any.
    pub fn latest(&self) -> Option<Fix> {
        self.latest
    }

    fn fix(&mut self, stamp: f64) -> Fix {
        let mut estimate = self.map_to_odom(stamp);
        if self.noise > 0.0 {
            let n = self.noise;
            let dx = gaussian(&mut self.rng, n);
            let dy = gaussian(&mut self.rng, n);
            let dth = gaussian(&mut self.rng, n / 10.0);
            estimate = Pose2::from_parts(
                (estimate.translation.vector + Vector2::new(dx, dy)).into(),
                estimate.rotation * UnitComplex::new(dth),
            );
        }
        let fix = Fix {
            stamp,
            map_to_odom: estimate,
        };
        self.latest = Some(fix);
        fix
    }
}

/// A zero-mean Gaussian sample of standard deviation `sigma` (Box-Muller).
fn gaussian(rng: &mut StdRng, sigma: f64) -> f64 {
    let u1: f64 = 1.0 - rng.gen::<f64>();
    let u2: f64 = rng.gen();
    sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use fleet_core::geometry::pose;

    #[test]
    fn fixes_come_at_20_hz_ahead_of_the_clock() {
        let mut loc = Localization::new(pose(0.0, 0.0, 0.0), 0.005, 0.0, 1);
        let mut stamps = Vec::new();
        for k in 0..100 {
            let t = k as f64 * 0.02;
            let fixes = loc.due(t);
            // Every stamp so far covers the clock.
            stamps.extend(fixes.iter().map(|f| f.stamp));
            assert!(stamps.last().is_some_and(|&s| s >= t + 0.05 - 1e-9), "{t}");
        }
        // 2 s at 20 Hz, plus the one at the start.
        assert_eq!(stamps.len(), 1 + 40);
        for w in stamps[1..].windows(2) {
            assert!((w[1] - w[0] - 0.05).abs() < 1e-9);
        }
    }

    #[test]
    fn the_odometry_drifts_and_the_fixes_undo_it() {
        let spawn = pose(3.0, -1.0, 2.0);
        let mut loc = Localization::new(spawn, 0.01, 0.0, 9);
        let truth = pose(4.0, 0.5, 1.0);
        let o0 = loc.odom_pose(&truth, 0.0);
        let o1 = loc.odom_pose(&truth, 50.0);
        // The odometry reading of a robot standing still moves by the drift: 0.5 m in 50 s
        // (its origin moved 0.5 m and turned 0.1 rad).
        assert!((o1.translation.vector - o0.translation.vector).norm() > 0.3);
        assert!((o0.rotation.angle() - (1.0 - 2.0)).abs() < 1e-12);
        let fixes = loc.due(0.0);
        // The estimate times the odometry is the truth.
        let back = fixes[0].map_to_odom * o0;
        assert!((back.translation.vector - truth.translation.vector).norm() < 1e-12);
        // Interpolating two fixes linearly gives the frame in between.
        let (a, b) = (loc.map_to_odom(1.0), loc.map_to_odom(1.1));
        let mid = loc.map_to_odom(1.05);
        let lerp = (a.translation.vector + b.translation.vector) / 2.0;
        assert!((lerp - mid.translation.vector).norm() < 1e-12);
        assert!((a.rotation.slerp(&b.rotation, 0.5).angle() - mid.rotation.angle()).abs() < 1e-12);
    }

    #[test]
    fn noise_moves_the_estimate_only() {
        let mut clean = Localization::new(pose(0.0, 0.0, 0.0), 0.01, 0.0, 4);
        let mut noisy = Localization::new(pose(0.0, 0.0, 0.0), 0.01, 0.05, 4);
        assert_eq!(clean.map_to_odom(7.0), noisy.map_to_odom(7.0));
        let (a, b) = (clean.due(1.0), noisy.due(1.0));
        assert_eq!(a.len(), b.len());
        let off =
            (a[3].map_to_odom.translation.vector - b[3].map_to_odom.translation.vector).norm();
        assert!(off > 1e-4 && off < 0.5, "{off}");
    }
}
