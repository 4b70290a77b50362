//! The TF buffer: a robot's frames as its `/tf` and `/tf_static` topics describe them, and the
//! transform between any two of them at a given time, as `tf2`'s buffer answers it.
//!
//! Each frame has at most one parent; a transform `parent -> child` is the pose of the child
//! frame in its parent (what a `geometry_msgs/TransformStamped` carries). Dynamic transforms
//! keep a bounded history per frame (10 s by default, and a bounded count); static ones are
//! kept without time. A lookup at a stamp walks both frames up to their common ancestor;
//! between two stamped transforms of a frame the translation is interpolated linearly and the
//! rotation by slerp; before the first or after the last one the lookup is refused unless the
//! stamp is within a small tolerance of it (then the nearest transform is used): no
//! extrapolation. Frame names are taken as ROS writes them: a leading `/` is ignored, and
//! namespaced frames such as `robot1/odom` are names like any other.
//!
//! Plain data fed with values: no clock, no thread. A clock reset (a simulator starting a new
//! episode) is the caller's to see; [`TfBuffer::clear_dynamic`] forgets the history then.
//!
//! ```
//! use fleet_core::tf::{TfBuffer, Transform3};
//! use nalgebra::{Translation3, UnitQuaternion, Vector3};
//!
//! let mut tf = TfBuffer::default();
//! // Localization says where odom is in the map; odometry says where the robot is in odom.
//! let map_odom = Transform3::from_parts(Translation3::new(2.0, 0.0, 0.0), UnitQuaternion::identity());
//! tf.insert("map", "odom", 10.0, map_odom, false)?;
//! tf.insert("map", "odom", 11.0, map_odom, false)?;
//! let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
//! tf.insert("odom", "base_footprint", 10.0, Transform3::from_parts(Translation3::new(1.0, 0.0, 0.0), yaw), false)?;
//! tf.insert("odom", "base_footprint", 11.0, Transform3::from_parts(Translation3::new(3.0, 0.0, 0.0), yaw), false)?;
//! // Halfway between the two stamps, the robot is at x = 2 in odom, x = 4 in the map.
//! let pose = tf.lookup("map", "/base_footprint", 10.5)?;
//! assert!((pose.translation.x - 4.0).abs() < 1e-12);
//! // Ten seconds later nothing is known: no extrapolation.
//! assert!(tf.lookup("map", "base_footprint", 20.0).is_err());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::{HashMap, VecDeque};

use fleet_proto::ros;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::geometry;

/// A rigid transform in space: the pose of a child frame in its parent frame.
pub type Transform3 = Isometry3<f64>;

/// The limits of a buffer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TfConfig {
    /// How long dynamic transforms are kept, seconds before the newest of their frame.
    pub history: f64,
    /// How far before the first or after the last transform of a frame a lookup may be and
    /// still take that transform, seconds.
    pub tolerance: f64,
    /// Frames at most (a robot has a few dozen); transforms of more frames are refused.
    pub max_frames: usize,
    /// Stamped transforms kept per frame at most, whatever their stamps.
    pub max_samples: usize,
}

impl Default for TfConfig {
    /// 10 s of history, 0.25 s of tolerance, 256 frames, 4096 transforms per frame (10 s at
    /// 400 Hz).
    fn default() -> TfConfig {
        TfConfig {
            history: 10.0,
            tolerance: 0.25,
            max_frames: 256,
            max_samples: 4096,
        }
    }
}

/// Why a transform was not taken into the buffer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TfInsertError {
    #[error("a transform needs two frame names, got {parent:?} -> {child:?}")]
    EmptyFrame { parent: String, child: String },
    #[error("frame {0:?} cannot be its own parent")]
    SelfParent(String),
    #[error("transform {parent} -> {child} has a non-finite stamp, translation or rotation")]
    NotFinite { parent: String, child: String },
    #[error("transform {parent} -> {child} would close a loop of frames")]
    Loop { parent: String, child: String },
    #[error("the buffer already holds {0} frames")]
    TooManyFrames(usize),
    #[error("transform {parent} -> {child} at {stamp} is older than the {history} s kept")]
    TooOld {
        parent: String,
        child: String,
        stamp: f64,
        history: f64,
    },
}

/// Why a lookup failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TfError {
    #[error("frame {0:?} is not in the buffer")]
    UnknownFrame(String),
    #[error("frames {target:?} and {from:?} are not connected")]
    NotConnected { target: String, from: String },
    #[error(
        "no transform {parent} -> {child} at {stamp}: the buffer holds it from {first} to {last}"
    )]
    Extrapolation {
        parent: String,
        child: String,
        stamp: f64,
        first: f64,
        last: f64,
    },
}

/// A frame's place in the tree and its transforms.
#[derive(Debug, Clone)]
struct Frame {
    name: String,
    /// Index of the parent frame; `None` for a root (a frame only ever seen as a parent).
    parent: Option<usize>,
    /// The transform to the parent if it is static.
    fixed: Option<Transform3>,
    /// Stamped transforms to the parent, in increasing stamp order.
    samples: VecDeque<(f64, Transform3)>,
}

/// Transforms between a robot's frames over the last seconds.
#[derive(Debug, Clone, Default)]
pub struct TfBuffer {
    config: TfConfig,
    /// Frame names to their index, with a fast hash: a lookup hashes two names per record.
    ids: HashMap<String, usize, foldhash::fast::RandomState>,
    frames: Vec<Frame>,
}

/// A frame name as ROS writes it, without the leading `/` of ROS 1 habits.
pub fn frame_name(name: &str) -> &str {
    name.strip_prefix('/').unwrap_or(name)
}

/// A ROS transform as an isometry (its rotation normalised; see [`geometry::rotation_of`]).
pub fn from_ros(t: &ros::Transform) -> Transform3 {
    let v = t.translation;
    Transform3::from_parts(
        Translation3::new(v.x, v.y, v.z),
        geometry::rotation_of(&t.rotation),
    )
}

/// A ROS pose as an isometry.
pub fn pose_from_ros(p: &ros::Pose) -> Transform3 {
    let v = p.position;
    Transform3::from_parts(
        Translation3::new(v.x, v.y, v.z),
        geometry::rotation_of(&p.orientation),
    )
}

/// The planar pose of a transform: its x and y and its heading ([`geometry::heading`]).
pub fn planar(t: &Transform3) -> geometry::Pose2 {
    geometry::Isometry2::from_parts(
        nalgebra::Translation2::new(t.translation.x, t.translation.y),
        geometry::heading(&t.rotation),
    )
}

fn finite(t: &Transform3) -> bool {
    t.translation.vector.iter().all(|c| c.is_finite())
        && t.rotation.coords.iter().all(|c| c.is_finite())
}

/// The transform a fraction `s` (0 to 1) of the way from `a` to `b`.
fn interpolate(a: &Transform3, b: &Transform3, s: f64) -> Transform3 {
    let translation = a.translation.vector.lerp(&b.translation.vector, s);
    // Slerp takes the shorter way; two rotations too close for it are as good as either.
    let rotation = a
        .rotation
        .try_slerp(&b.rotation, s, 1e-12)
        .unwrap_or(if s < 0.5 { a.rotation } else { b.rotation });
    Transform3::from_parts(translation.into(), rotation)
}

impl TfBuffer {
    /// An empty buffer with `config`.
    pub fn new(config: TfConfig) -> TfBuffer {
        TfBuffer {
            config,
            ids: HashMap::default(),
            frames: Vec::new(),
        }
    }

    pub fn config(&self) -> &TfConfig {
        &self.config
    }

    /// Frames known, as parents or children.
    pub fn frames(&self) -> usize {
        self.frames.len()
    }

    /// Whether `frame` is known.
    pub fn has_frame(&self, frame: &str) -> bool {
        self.ids.contains_key(frame_name(frame))
    }

    fn id_or_insert(&mut self, name: &str) -> Result<usize, TfInsertError> {
        if let Some(&id) = self.ids.get(name) {
            return Ok(id);
        }
        if self.frames.len() >= self.config.max_frames {
            return Err(TfInsertError::TooManyFrames(self.frames.len()));
        }
        let id = self.frames.len();
        self.frames.push(Frame {
            name: name.to_owned(),
            parent: None,
            fixed: None,
            samples: VecDeque::new(),
        });
        self.ids.insert(name.to_owned(), id);
        Ok(id)
    }

    /// Takes the transform `parent -> child` (the pose of `child` in `parent`) at `stamp`,
    /// static or not. A frame given a new parent forgets what it had of the old one; a static
    /// transform replaces the frame's history, a dynamic one its static transform.
    pub fn insert(
        &mut self,
        parent: &str,
        child: &str,
        stamp: f64,
        transform: Transform3,
        is_static: bool,
    ) -> Result<(), TfInsertError> {
        let (parent, child) = (frame_name(parent), frame_name(child));
        if parent.is_empty() || child.is_empty() {
            return Err(TfInsertError::EmptyFrame {
                parent: parent.into(),
                child: child.into(),
            });
        }
        if parent == child {
            return Err(TfInsertError::SelfParent(child.into()));
        }
        if !(finite(&transform) && (is_static || stamp.is_finite())) {
            return Err(TfInsertError::NotFinite {
                parent: parent.into(),
                child: child.into(),
            });
        }
        // Both frames must fit before either is added.
        let missing = [parent, child]
            .iter()
            .filter(|n| !self.ids.contains_key(**n))
            .count();
        if self.frames.len() + missing > self.config.max_frames {
            return Err(TfInsertError::TooManyFrames(self.frames.len()));
        }
        let p = self.id_or_insert(parent)?;
        let c = self.id_or_insert(child)?;
        if self.frames[c].parent != Some(p) {
            // The parent's ancestors must not include the child.
            let mut up = Some(p);
            let mut steps = 0;
            while let Some(f) = up {
                if f == c || steps > self.frames.len() {
                    return Err(TfInsertError::Loop {
                        parent: parent.into(),
                        child: child.into(),
                    });
                }
                up = self.frames[f].parent;
                steps += 1;
            }
            let frame = &mut self.frames[c];
            frame.parent = Some(p);
            frame.fixed = None;
            frame.samples.clear();
        }
        let (history, max_samples) = (self.config.history, self.config.max_samples);
        let frame = &mut self.frames[c];
        if is_static {
            frame.fixed = Some(transform);
            frame.samples.clear();
            return Ok(());
        }
        frame.fixed = None;
        let samples = &mut frame.samples;
        match samples.back() {
            Some(&(last, _)) if stamp < last - history => {
                return Err(TfInsertError::TooOld {
                    parent: parent.into(),
                    child: child.into(),
                    stamp,
                    history,
                });
            }
            Some(&(last, _)) if stamp < last => {
                // Late, within the history: in its place (the same stamp again replaces).
                let i = samples.partition_point(|&(s, _)| s < stamp);
                if samples.get(i).is_some_and(|&(s, _)| s == stamp) {
                    samples[i].1 = transform;
                } else {
                    samples.insert(i, (stamp, transform));
                }
            }
            Some(&(last, _)) if stamp == last => {
                if let Some(back) = samples.back_mut() {
                    back.1 = transform;
                }
            }
            _ => samples.push_back((stamp, transform)),
        }
        let newest = samples.back().map_or(stamp, |&(s, _)| s);
        while samples.front().is_some_and(|&(s, _)| s < newest - history)
            || samples.len() > max_samples
        {
            samples.pop_front();
        }
        Ok(())
    }

    /// Takes every transform of a `tf2_msgs/TFMessage` (from `/tf`, or `/tf_static` when
    /// `is_static`); returns the ones refused, with why. The others are all taken.
    pub fn insert_message(
        &mut self,
        message: &ros::TFMessage,
        is_static: bool,
    ) -> Vec<TfInsertError> {
        let mut refused = Vec::new();
        for t in &message.transforms {
            if let Err(e) = self.insert(
                &t.header.frame_id,
                &t.child_frame_id,
                t.header.stamp.seconds(),
                from_ros(&t.transform),
                is_static,
            ) {
                refused.push(e);
            }
        }
        refused
    }

    /// Forgets every dynamic transform, keeping the frames and the static transforms: what a
    /// clock reset calls for.
    pub fn clear_dynamic(&mut self) {
        for frame in &mut self.frames {
            frame.samples.clear();
        }
    }

    /// The transform of frame `f` to its parent at `stamp`.
    fn to_parent(&self, f: usize, stamp: f64) -> Result<Transform3, TfError> {
        let frame = &self.frames[f];
        if let Some(fixed) = frame.fixed {
            return Ok(fixed);
        }
        let samples = &frame.samples;
        let extrapolation = || {
            let parent = frame.parent.map_or("", |p| self.frames[p].name.as_str());
            TfError::Extrapolation {
                parent: parent.to_owned(),
                child: frame.name.clone(),
                stamp,
                first: samples.front().map_or(f64::NAN, |s| s.0),
                last: samples.back().map_or(f64::NAN, |s| s.0),
            }
        };
        let (Some(&(first, a)), Some(&(last, b))) = (samples.front(), samples.back()) else {
            return Err(extrapolation());
        };
        let tol = self.config.tolerance;
        if !(stamp >= first - tol && stamp <= last + tol) {
            return Err(extrapolation());
        }
        if stamp <= first {
            return Ok(a);
        }
        if stamp >= last {
            return Ok(b);
        }
        // first < stamp < last: the samples around it.
        let i = samples.partition_point(|&(s, _)| s <= stamp);
        let (s0, t0) = samples[i - 1];
        let (s1, t1) = samples[i];
        Ok(interpolate(&t0, &t1, (stamp - s0) / (s1 - s0)))
    }

    /// The transform from `source` to `target` at `stamp`: it maps a point given in `source`
    /// to `target`, so `lookup("map", "base_footprint", t)` is the robot's pose in the map.
    pub fn lookup(&self, target: &str, source: &str, stamp: f64) -> Result<Transform3, TfError> {
        let id = |name: &str| {
            let name = frame_name(name);
            self.ids
                .get(name)
                .copied()
                .ok_or_else(|| TfError::UnknownFrame(name.to_owned()))
        };
        let (t, s) = (id(target)?, id(source)?);
        if t == s {
            return Ok(Transform3::identity());
        }
        // The common ancestor first, from the parent links alone: a transform above it is not
        // needed and may well not exist at this stamp. Both frames are brought to the same
        // depth, then climb together until they meet: no allocation. Inserts refuse loops;
        // the walks are bounded by the number of frames all the same.
        let depth = |mut f: usize| {
            let mut d = 0;
            while let Some(p) = self.frames[f].parent {
                if d > self.frames.len() {
                    break;
                }
                f = p;
                d += 1;
            }
            d
        };
        let (mut a, mut b) = (s, t);
        let (mut da, mut db) = (depth(s), depth(t));
        let mut source_to = Transform3::identity();
        let mut target_to = Transform3::identity();
        let not_connected = || TfError::NotConnected {
            target: self.frames[t].name.clone(),
            from: self.frames[s].name.clone(),
        };
        while da > db {
            source_to = self.to_parent(a, stamp)? * source_to;
            a = self.frames[a].parent.ok_or_else(not_connected)?;
            da -= 1;
        }
        while db > da {
            target_to = self.to_parent(b, stamp)? * target_to;
            b = self.frames[b].parent.ok_or_else(not_connected)?;
            db -= 1;
        }
        let mut steps = 0;
        while a != b {
            let (Some(pa), Some(pb)) = (self.frames[a].parent, self.frames[b].parent) else {
                return Err(not_connected());
            };
            steps += 1;
            if steps > self.frames.len() {
                return Err(not_connected());
            }
            source_to = self.to_parent(a, stamp)? * source_to;
            target_to = self.to_parent(b, stamp)? * target_to;
            (a, b) = (pa, pb);
        }
        // `source_to` maps source to the common ancestor, `target_to` target to it.
        Ok(target_to.inverse() * source_to)
    }

    /// The planar pose of frame `source` in frame `target` at `stamp`.
    pub fn lookup_planar(
        &self,
        target: &str,
        source: &str,
        stamp: f64,
    ) -> Result<geometry::Pose2, TfError> {
        self.lookup(target, source, stamp).map(|t| planar(&t))
    }
}

/// A rotation of `yaw` radians about z, for building transforms of planar robots.
pub fn yaw_rotation(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn tf(x: f64, y: f64, yaw: f64) -> Transform3 {
        Transform3::from_parts(Translation3::new(x, y, 0.0), yaw_rotation(yaw))
    }

    fn close(a: &Transform3, b: &Transform3) -> bool {
        (a.translation.vector - b.translation.vector).norm() < 1e-9
            && a.rotation.angle_to(&b.rotation) < 1e-9
    }

    #[test]
    fn a_chain_of_three_frames_composes_parent_to_child() {
        // map -> odom: 10 m along x, turned 90°; odom -> base: 1 m along odom's x, turned 90°;
        // base -> laser (static): 0.2 m ahead of the base.
        let mut b = TfBuffer::default();
        for t in [0.0, 1.0] {
            b.insert("map", "odom", t, tf(10.0, 0.0, FRAC_PI_2), false)
                .unwrap();
            b.insert("odom", "base", t, tf(1.0, 0.0, FRAC_PI_2), false)
                .unwrap();
        }
        b.insert("base", "laser", 0.0, tf(0.2, 0.0, 0.0), true)
            .unwrap();
        // By hand: odom's x axis is the map's +y, so base is at (10, 1) heading 180°; the
        // laser 0.2 m ahead of it, at (9.8, 1).
        let base = b.lookup("map", "base", 0.5).unwrap();
        assert!(close(&base, &tf(10.0, 1.0, PI)), "{base}");
        let laser = b.lookup("map", "laser", 0.5).unwrap();
        assert!(close(&laser, &tf(9.8, 1.0, PI)), "{laser}");
        // The inverse: the map's origin seen from the laser.
        let back = b.lookup("laser", "map", 0.5).unwrap();
        assert!(close(&(back * laser), &Transform3::identity()));
        // Between two leaves: laser in odom, through base only.
        let l = b.lookup("odom", "laser", 0.5).unwrap();
        assert!(close(&l, &tf(1.0, 0.2, FRAC_PI_2)), "{l}");
        // A planar pose of it.
        let p = b.lookup_planar("map", "laser", 0.5).unwrap();
        assert!((p.translation.x - 9.8).abs() < 1e-9);
        assert!((geometry::yaw(&p).abs() - PI).abs() < 1e-9);
    }

    #[test]
    fn interpolation_between_stamps_is_linear_and_slerp() {
        let mut b = TfBuffer::default();
        b.insert("odom", "base", 2.0, tf(0.0, 0.0, 0.0), false)
            .unwrap();
        b.insert("odom", "base", 4.0, tf(2.0, -4.0, FRAC_PI_2), false)
            .unwrap();
        // A quarter of the way: (0.5, -1), heading 22.5° (slerp about one axis is linear in
        // the angle).
        let q = b.lookup("odom", "base", 2.5).unwrap();
        assert!(close(&q, &tf(0.5, -1.0, FRAC_PI_2 / 4.0)), "{q}");
        // Exactly at a stamp, that transform.
        assert!(close(
            &b.lookup("odom", "base", 4.0).unwrap(),
            &tf(2.0, -4.0, FRAC_PI_2)
        ));
        // Slerp takes the short way round: from 170° to -170° passes through 180°.
        b.insert(
            "odom",
            "turn",
            0.0,
            tf(0.0, 0.0, 170f64.to_radians()),
            false,
        )
        .unwrap();
        b.insert(
            "odom",
            "turn",
            1.0,
            tf(0.0, 0.0, -170f64.to_radians()),
            false,
        )
        .unwrap();
        let half = b.lookup("odom", "turn", 0.5).unwrap();
        assert!(close(&half, &tf(0.0, 0.0, PI)), "{half}");
    }

    #[test]
    fn late_transforms_take_their_place_in_time() {
        let mut b = TfBuffer::default();
        b.insert("odom", "base", 1.0, tf(1.0, 0.0, 0.0), false)
            .unwrap();
        b.insert("odom", "base", 3.0, tf(3.0, 0.0, 0.0), false)
            .unwrap();
        b.insert("odom", "base", 2.0, tf(20.0, 0.0, 0.0), false)
            .unwrap();
        let at = |t| b.lookup("odom", "base", t).unwrap().translation.x;
        assert!((at(1.5) - 10.5).abs() < 1e-9);
        assert!((at(2.5) - 11.5).abs() < 1e-9);
    }

    #[test]
    fn static_frames_hold_at_any_time() {
        let mut b = TfBuffer::default();
        b.insert("base_footprint", "base_scan", 0.0, tf(0.1, 0.0, 0.0), true)
            .unwrap();
        for t in [-1e9, 0.0, 123.0, 1e9] {
            let s = b.lookup("base_footprint", "base_scan", t).unwrap();
            assert!(close(&s, &tf(0.1, 0.0, 0.0)));
        }
        // A static transform survives a clock reset; dynamic ones do not.
        b.insert("odom", "base_footprint", 5.0, tf(1.0, 0.0, 0.0), false)
            .unwrap();
        b.clear_dynamic();
        assert!(b.lookup("base_footprint", "base_scan", 0.0).is_ok());
        assert!(matches!(
            b.lookup("odom", "base_footprint", 5.0),
            Err(TfError::Extrapolation { .. })
        ));
    }

    #[test]
    fn extrapolation_is_refused_beyond_the_tolerance() {
        let mut b = TfBuffer::new(TfConfig {
            tolerance: 0.1,
            ..TfConfig::default()
        });
        b.insert("odom", "base", 10.0, tf(1.0, 0.0, 0.0), false)
            .unwrap();
        b.insert("odom", "base", 11.0, tf(2.0, 0.0, 0.0), false)
            .unwrap();
        // Within the tolerance: the nearest transform, not an extrapolated one.
        let x = b.lookup("odom", "base", 11.05).unwrap().translation.x;
        assert_eq!(x, 2.0);
        let x = b.lookup("odom", "base", 9.95).unwrap().translation.x;
        assert_eq!(x, 1.0);
        let err = b.lookup("odom", "base", 11.2).unwrap_err();
        assert_eq!(
            err.to_string(),
            "no transform odom -> base at 11.2: the buffer holds it from 10 to 11"
        );
        assert!(b.lookup("odom", "base", 9.8).is_err());
    }

    #[test]
    fn history_is_bounded_by_time_and_count() {
        let mut b = TfBuffer::new(TfConfig {
            history: 10.0,
            max_samples: 50,
            ..TfConfig::default()
        });
        for k in 0..=200 {
            b.insert(
                "odom",
                "base",
                k as f64 * 0.1,
                tf(k as f64, 0.0, 0.0),
                false,
            )
            .unwrap();
        }
        // 50 transforms at most: from t = 15 to 20.
        assert!(b.lookup("odom", "base", 14.0).is_err());
        assert!(b.lookup("odom", "base", 15.05).is_ok());
        // Older than the history behind the newest: refused.
        let err = b
            .insert("odom", "base", 5.0, tf(0.0, 0.0, 0.0), false)
            .unwrap_err();
        assert!(matches!(err, TfInsertError::TooOld { .. }), "{err}");
    }

    #[test]
    fn names_as_ros_writes_them() {
        let mut b = TfBuffer::default();
        b.insert("/map", "robot1/odom", 0.0, tf(1.0, 0.0, 0.0), true)
            .unwrap();
        b.insert(
            "robot1/odom",
            "/robot1/base_link",
            0.0,
            tf(1.0, 0.0, 0.0),
            true,
        )
        .unwrap();
        let p = b.lookup("map", "robot1/base_link", 0.0).unwrap();
        assert!((p.translation.x - 2.0).abs() < 1e-12);
        assert!(b.has_frame("/robot1/odom"));
        assert!(matches!(
            b.lookup("map", "robot2/base_link", 0.0),
            Err(TfError::UnknownFrame(_))
        ));
    }

    #[test]
    fn bad_transforms_are_refused_and_frames_bounded() {
        let mut b = TfBuffer::new(TfConfig {
            max_frames: 3,
            ..TfConfig::default()
        });
        let nan = tf(f64::NAN, 0.0, 0.0);
        assert!(matches!(
            b.insert("a", "b", 0.0, nan, false),
            Err(TfInsertError::NotFinite { .. })
        ));
        assert!(matches!(
            b.insert("a", "b", f64::INFINITY, tf(0.0, 0.0, 0.0), false),
            Err(TfInsertError::NotFinite { .. })
        ));
        assert!(b.insert("a", "a", 0.0, tf(0.0, 0.0, 0.0), false).is_err());
        assert!(b.insert("", "a", 0.0, tf(0.0, 0.0, 0.0), false).is_err());
        b.insert("a", "b", 0.0, tf(0.0, 0.0, 0.0), true).unwrap();
        b.insert("b", "c", 0.0, tf(0.0, 0.0, 0.0), true).unwrap();
        // c -> a would make a loop a -> b -> c -> a.
        assert!(matches!(
            b.insert("c", "a", 0.0, tf(0.0, 0.0, 0.0), true),
            Err(TfInsertError::Loop { .. })
        ));
        assert!(matches!(
            b.insert("c", "d", 0.0, tf(0.0, 0.0, 0.0), true),
            Err(TfInsertError::TooManyFrames(3))
        ));
        assert_eq!(b.frames(), 3);
        // Two trees are not connected.
        let mut b = TfBuffer::default();
        b.insert("map", "odom", 0.0, tf(0.0, 0.0, 0.0), true)
            .unwrap();
        b.insert("world", "base", 0.0, tf(0.0, 0.0, 0.0), true)
            .unwrap();
        assert!(matches!(
            b.lookup("map", "base", 0.0),
            Err(TfError::NotConnected { .. })
        ));
    }

    #[test]
    fn a_frame_given_a_new_parent_forgets_the_old_one() {
        let mut b = TfBuffer::default();
        b.insert("odom", "base", 0.0, tf(1.0, 0.0, 0.0), true)
            .unwrap();
        b.insert("map", "base", 0.0, tf(5.0, 0.0, 0.0), true)
            .unwrap();
        assert!(b.lookup("odom", "base", 0.0).is_err());
        assert!((b.lookup("map", "base", 0.0).unwrap().translation.x - 5.0).abs() < 1e-12);
    }

    #[test]
    fn a_tf_message_inserts_each_transform() {
        let t = |parent: &str, child: &str, x: f64| ros::TransformStamped {
            header: ros::Header::at(1.0, parent),
            child_frame_id: child.into(),
            transform: ros::Transform {
                translation: ros::Vector3 { x, y: 0.0, z: 0.0 },
                rotation: ros::Quaternion::default(),
            },
        };
        let m = ros::TFMessage {
            transforms: vec![
                t("map", "odom", 1.0),
                t("odom", "odom", 0.0),
                t("odom", "base", 2.0),
            ],
        };
        let mut b = TfBuffer::default();
        let refused = b.insert_message(&m, true);
        assert_eq!(refused, vec![TfInsertError::SelfParent("odom".into())]);
        assert!((b.lookup("map", "base", 7.0).unwrap().translation.x - 3.0).abs() < 1e-12);
    }
}
