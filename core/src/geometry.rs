//! Planar geometry on nalgebra: the poses and points of fleet-eval, and headings from the
//! quaternions that ROS messages carry.
//!
//! A pose in the plane is an [`Isometry2`] (a rotation by the heading, then a translation), a
//! position is a [`Point2`]; both in metres and radians, counter-clockwise. The wire types of
//! `fleet-proto` ([`Pose2D`]) and of ROS ([`ros::Pose`]) are converted here, once.
//!
//! ```
//! use fleet_core::geometry::{pose, yaw, Point2};
//!
//! // A robot at (1, 2) heading +90°: a point 1 m ahead of it is at (1, 3) in the map.
//! let robot = pose(1.0, 2.0, std::f64::consts::FRAC_PI_2);
//! let ahead = robot * Point2::new(1.0, 0.0);
//! assert!((ahead - Point2::new(1.0, 3.0)).norm() < 1e-12);
//! assert!((yaw(&robot) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
//! ```

use fleet_proto::report::Pose2D;
use fleet_proto::ros;
pub use nalgebra::{Isometry2, Point2, Quaternion, UnitComplex, UnitQuaternion, Vector2, Vector3};

/// A pose in the plane: where a frame (a robot, a grid's corner) is and where it heads.
pub type Pose2 = Isometry2<f64>;

/// The pose at `(x, y)` heading `yaw` radians.
pub fn pose(x: f64, y: f64, yaw: f64) -> Pose2 {
    Isometry2::new(Vector2::new(x, y), yaw)
}

/// The heading of a pose, radians in (-π, π].
pub fn yaw(pose: &Pose2) -> f64 {
    pose.rotation.angle()
}

/// The heading about z of a 3-D rotation (the yaw of its ZYX Euler angles), radians in
/// (-π, π]: how a planar robot reads the orientation of a ROS pose.
pub fn yaw_of(rotation: &UnitQuaternion<f64>) -> f64 {
    // The x axis rotated, projected on the plane (the yaw of the ZYX angles, also in gimbal
    // lock, where nalgebra's `euler_angles` puts the whole turn in the roll).
    let x = rotation * Vector3::x();
    x.y.atan2(x.x)
}

/// A ROS quaternion as a rotation; the components are normalised, and a quaternion of zero
/// norm (all four components 0, as a message nobody filled in carries) is the identity. A
/// non-finite component stays non-finite: bad input is refused by the caller, not hidden.
pub fn rotation_of(q: &ros::Quaternion) -> UnitQuaternion<f64> {
    let q = Quaternion::new(q.w, q.x, q.y, q.z);
    if !q.coords.iter().all(|c| c.is_finite()) {
        return UnitQuaternion::new_unchecked(q);
    }
    UnitQuaternion::try_new(q, f64::EPSILON).unwrap_or_else(UnitQuaternion::identity)
}

/// The planar pose of a ROS `geometry_msgs/Pose`: its x and y, and the heading of its
/// orientation, [`yaw_of`] (its z and the tilt are dropped). Non-finite input gives a
/// non-finite pose (see [`is_finite`]), never a panic.
pub fn planar(p: &ros::Pose) -> Pose2 {
    let rotation = heading(&rotation_of(&p.orientation));
    Isometry2::from_parts(Vector2::new(p.position.x, p.position.y).into(), rotation)
}

/// The heading of a 3-D rotation as a rotation in the plane ([`yaw_of`] without
/// trigonometry): its x axis rotated, projected on the plane and normalised. A frame pitched
/// straight up has no heading and takes 0; a non-finite rotation stays non-finite.
pub fn heading(rotation: &UnitQuaternion<f64>) -> UnitComplex<f64> {
    let x = rotation * Vector3::x();
    let h = nalgebra::Complex::new(x.x, x.y);
    if h.re.is_finite() && h.im.is_finite() {
        nalgebra::Unit::try_new(h, 0.0).unwrap_or_else(UnitComplex::identity)
    } else {
        UnitComplex::new_unchecked(h)
    }
}

/// A planar pose as a ROS `geometry_msgs/Pose` (z 0, a rotation about z).
pub fn to_ros(p: &Pose2) -> ros::Pose {
    ros::Pose {
        position: ros::Point {
            x: p.translation.x,
            y: p.translation.y,
            z: 0.0,
        },
        orientation: ros::Quaternion::from_yaw(yaw(p)),
    }
}

/// Whether a pose is made of finite numbers only.
pub fn is_finite(p: &Pose2) -> bool {
    let (t, r) = (p.translation, p.rotation);
    t.x.is_finite() && t.y.is_finite() && r.re.is_finite() && r.im.is_finite()
}

/// A pose as the fleet's messages carry it.
pub fn to_wire(p: &Pose2) -> Pose2D {
    Pose2D {
        x: p.translation.x,
        y: p.translation.y,
        theta: yaw(p),
    }
}

/// A pose of the fleet's messages as an isometry.
pub fn from_wire(p: &Pose2D) -> Pose2 {
    pose(p.x, p.y, p.theta)
}

/// The position of a pose of the fleet's messages.
pub fn position(p: &Pose2D) -> Point2<f64> {
    Point2::new(p.x, p.y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

    #[test]
    fn yaw_of_a_rotation_about_z_is_its_angle() {
        for a in [0.0, 0.3, FRAC_PI_2, -2.0, PI] {
            let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a);
            let got = yaw_of(&q);
            // PI and -PI are the same heading.
            let diff = (got - a).rem_euclid(2.0 * PI);
            assert!(diff < 1e-12 || 2.0 * PI - diff < 1e-12, "{a}: {got}");
        }
    }

    #[test]
    fn yaw_of_a_tilted_rotation_is_the_heading_of_its_x_axis() {
        // Yaw 45°, then pitched 30°: the x axis still points at 45° in the plane.
        let q = UnitQuaternion::from_euler_angles(0.0, 0.5, FRAC_PI_4);
        assert!((yaw_of(&q) - FRAC_PI_4).abs() < 1e-12);
    }

    #[test]
    fn ros_quaternions_are_normalised_and_zero_is_the_identity() {
        // (0, 0, sin 45°, cos 45°) scaled by 3: still a quarter turn.
        let (s, c) = (FRAC_PI_4.sin(), FRAC_PI_4.cos());
        let q = ros::Quaternion {
            x: 0.0,
            y: 0.0,
            z: 3.0 * s,
            w: 3.0 * c,
        };
        assert!((yaw_of(&rotation_of(&q)) - FRAC_PI_2).abs() < 1e-12);
        let zero = ros::Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 0.0,
        };
        assert_eq!(rotation_of(&zero), UnitQuaternion::identity());
    }

    #[test]
    fn planar_poses_of_ros_poses_keep_position_and_heading() {
        let p = ros::Pose {
            position: ros::Point {
                x: 1.0,
                y: -2.0,
                z: 0.3,
            },
            orientation: ros::Quaternion::from_yaw(2.5),
        };
        let planar = planar(&p);
        assert_eq!((planar.translation.x, planar.translation.y), (1.0, -2.0));
        assert!((yaw(&planar) - 2.5).abs() < 1e-12);
        let back = to_ros(&planar);
        assert_eq!(
            (back.position.x, back.position.y, back.position.z),
            (1.0, -2.0, 0.0)
        );
        assert!((yaw(&super::planar(&back)) - 2.5).abs() < 1e-12);
        let nan = ros::Pose {
            orientation: ros::Quaternion {
                x: f64::NAN,
                ..ros::Quaternion::default()
            },
            ..p
        };
        assert!(!is_finite(&super::planar(&nan)));
    }

    #[test]
    fn wire_poses_round_trip() {
        let p = Pose2D {
            x: 1.5,
            y: -2.0,
            theta: 0.7,
        };
        let back = to_wire(&from_wire(&p));
        assert!((back.x - p.x).abs() < 1e-15 && (back.y - p.y).abs() < 1e-15);
        assert!((back.theta - p.theta).abs() < 1e-15);
    }

    #[test]
    fn a_pose_maps_points_of_its_frame_into_the_parent_frame() {
        let p = pose(2.0, 0.0, PI);
        let q = p * Point2::new(1.0, 1.0);
        assert!((q - Point2::new(1.0, -1.0)).norm() < 1e-12);
        let back = p.inverse_transform_point(&q);
        assert!((back - Point2::new(1.0, 1.0)).norm() < 1e-12);
    }
}
