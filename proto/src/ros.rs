//! The ROS 2 messages a robot's local topics carry, as serde types that follow the `.msg`
//! definitions field by field, and their CDR encoding (little-endian, with the 4-byte
//! encapsulation header that DDS, `zenoh-bridge-ros2dds` and `rmw_zenoh` put in front).
//!
//! The agent decodes these; the simulator encodes them. Field order is the wire order: do not
//! reorder.
//!
//! ```
//! use fleet_proto::ros::{self, Float64};
//!
//! let bytes = ros::encode(&Float64 { data: 0.25 }).unwrap();
//! // Encapsulation header CDR_LE (00 01 00 00), then the float.
//! assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
//! assert_eq!(ros::decode::<Float64>(&bytes).unwrap().data, 0.25);
//! ```

use serde::{Deserialize, Serialize};
use serde_big_array::BigArray;

/// Why a CDR payload could not be decoded or encoded.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    #[error("payload of {0} bytes is too short for a CDR message")]
    TooShort(usize),
    #[error("unknown CDR encapsulation {0:02x} {1:02x}")]
    Encapsulation(u8, u8),
    #[error("malformed CDR: {0}")]
    Malformed(String),
}

/// Decodes a CDR payload (encapsulation header included) into `T`.
pub fn decode<T: for<'de> Deserialize<'de>>(bytes: &[u8]) -> Result<T, CdrError> {
    if bytes.len() < 4 {
        return Err(CdrError::TooShort(bytes.len()));
    }
    // CDR_BE = 00 00, CDR_LE = 00 01; PL_CDR and XCDR2 are not what ROS 2 topics carry. The
    // two option bytes that follow are ignored, as DDS readers do. Every length in the body is
    // checked against the bytes there are before anything is allocated.
    let body = &bytes[4..];
    let decoded = match (bytes[0], bytes[1]) {
        (0, 1) => cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body),
        (0, 0) => cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body),
        (a, b) => return Err(CdrError::Encapsulation(a, b)),
    };
    decoded
        .map(|(value, _)| value)
        .map_err(|e| CdrError::Malformed(e.to_string()))
}

/// Encodes `value` as little-endian CDR with its encapsulation header.
pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>, CdrError> {
    let mut out = vec![0x00, 0x01, 0x00, 0x00];
    cdr_encoding::to_writer::<T, byteorder::LittleEndian, _>(&mut out, value)
        .map_err(|e| CdrError::Malformed(e.to_string()))?;
    Ok(out)
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Seconds as a float.
    pub fn seconds(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }

    /// The time closest to `seconds` (which must be finite and within the i32 range).
    pub fn from_seconds(seconds: f64) -> Time {
        let sec = seconds.floor();
        let mut nanosec = ((seconds - sec) * 1e9).round() as u32;
        let mut sec = sec as i32;
        if nanosec >= 1_000_000_000 {
            sec += 1;
            nanosec -= 1_000_000_000;
        }
        Time { sec, nanosec }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Quaternion {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

impl Quaternion {
    /// The rotation by `yaw` radians about z.
    pub fn from_yaw(yaw: f64) -> Quaternion {
        let (s, c) = (yaw / 2.0).sin_cos();
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

/// `geometry_msgs/msg/Twist`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

/// `geometry_msgs/msg/TwistStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistStamped {
    pub header: Header,
    pub twist: Twist,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// `nav_msgs/msg/Odometry`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

impl Header {
    /// A header stamped `stamp` (seconds) in frame `frame_id`.
    pub fn at(stamp: f64, frame_id: &str) -> Header {
        Header {
            stamp: Time::from_seconds(stamp),
            frame_id: frame_id.to_owned(),
        }
    }
}

impl Odometry {
    /// A planar robot's odometry, child frame `base_link`: at (`x`, `y`) heading `yaw`,
    /// moving forward at `v` m/s and turning at `omega` rad/s, covariances zero.
    pub fn planar(header: Header, x: f64, y: f64, yaw: f64, v: f64, omega: f64) -> Odometry {
        Odometry {
            header,
            child_frame_id: "base_link".into(),
            pose: PoseWithCovariance {
                pose: Pose {
                    position: Point { x, y, z: 0.0 },
                    orientation: Quaternion::from_yaw(yaw),
                },
                covariance: [0.0; 36],
            },
            twist: TwistWithCovariance {
                twist: Twist {
                    linear: Vector3 {
                        x: v,
                        y: 0.0,
                        z: 0.0,
                    },
                    angular: Vector3 {
                        x: 0.0,
                        y: 0.0,
                        z: omega,
                    },
                },
                covariance: [0.0; 36],
            },
        }
    }
}

/// `nav_msgs/msg/MapMetaData`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct MapMetaData {
    pub map_load_time: Time,
    pub resolution: f32,
    pub width: u32,
    pub height: u32,
    pub origin: Pose,
}

/// `nav_msgs/msg/OccupancyGrid`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct OccupancyGrid {
    pub header: Header,
    pub info: MapMetaData,
    /// On the wire a `sequence<int8>`: a count, then one byte a cell, read as one block.
    #[serde(with = "octets")]
    pub data: Vec<i8>,
}

/// A `sequence<int8>` read and written as one block of bytes rather than element by element:
/// in CDR both are a 4-byte-aligned `u32` count followed by the bytes, and the block form is
/// fifty times faster on a 200 x 200 costmap. The count is checked against the bytes there are before
/// anything is allocated, as for every sequence.
mod octets {
    use serde::de::{Error, SeqAccess, Visitor};
    use serde::{Deserializer, Serializer};

    pub fn serialize<S: Serializer>(cells: &[i8], s: S) -> Result<S::Ok, S::Error> {
        let bytes: Vec<u8> = cells.iter().map(|&c| c as u8).collect();
        s.serialize_bytes(&bytes)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<i8>, D::Error> {
        struct Cells;
        impl<'de> Visitor<'de> for Cells {
            type Value = Vec<i8>;

            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a sequence of int8")
            }

            fn visit_bytes<E: Error>(self, bytes: &[u8]) -> Result<Vec<i8>, E> {
                Ok(bytes.iter().map(|&b| b as i8).collect())
            }

            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<i8>, A::Error> {
                let mut cells = Vec::new();
                while let Some(c) = seq.next_element::<i8>()? {
                    cells.push(c);
                }
                Ok(cells)
            }
        }
        d.deserialize_bytes(Cells)
    }
}

/// `std_msgs/msg/Float64`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Float64 {
    pub data: f64,
}

/// `geometry_msgs/msg/PoseWithCovarianceStamped` (what `amcl_pose` carries).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovarianceStamped {
    pub header: Header,
    pub pose: PoseWithCovariance,
}

/// `geometry_msgs/msg/Transform`: the pose of a child frame in its parent frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`: `header.frame_id` is the parent frame.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`, the type of `/tf` and `/tf_static`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TFMessage {
    pub transforms: Vec<TransformStamped>,
}

/// `sensor_msgs/msg/LaserScan`: ranges in metres from `angle_min`, one every
/// `angle_increment` radians counter-clockwise, in the laser's frame (`header.frame_id`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LaserScan {
    pub header: Header,
    pub angle_min: f32,
    pub angle_max: f32,
    pub angle_increment: f32,
    pub time_increment: f32,
    pub scan_time: f32,
    pub range_min: f32,
    pub range_max: f32,
    pub ranges: Vec<f32>,
    pub intensities: Vec<f32>,
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Duration {
    pub sec: i32,
    pub nanosec: u32,
}

impl Duration {
    /// Seconds as a float.
    pub fn seconds(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }
}

/// `std_msgs/msg/String`: how a ROS node sends the agent a run event (its `data` the JSON).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RosString {
    pub data: String,
}

/// `std_msgs/msg/Bool`: the simplest contact sensor (`true` while touching).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Bool {
    pub data: bool,
}

/// `nav_msgs/msg/Path`: a global plan, nav2's `plan` topic; its last pose is the goal.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Path {
    pub header: Header,
    pub poses: Vec<PoseStamped>,
}

/// `action_msgs/msg/GoalInfo`: a goal's id (`unique_identifier_msgs/UUID`) and when the
/// action server accepted it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalInfo {
    pub goal_id: [u8; 16],
    pub stamp: Time,
}

/// `action_msgs/msg/GoalStatus`: one goal and its state (see [`goal_status`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalStatus {
    pub goal_info: GoalInfo,
    pub status: i8,
}

/// The states of `action_msgs/msg/GoalStatus`.
pub mod goal_status {
    pub const UNKNOWN: i8 = 0;
    pub const ACCEPTED: i8 = 1;
    pub const EXECUTING: i8 = 2;
    pub const CANCELING: i8 = 3;
    pub const SUCCEEDED: i8 = 4;
    pub const CANCELED: i8 = 5;
    pub const ABORTED: i8 = 6;
}

/// `action_msgs/msg/GoalStatusArray`: an action server's `_action/status` topic, every goal
/// it still remembers with its state, published on each change.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalStatusArray {
    pub status_list: Vec<GoalStatus>,
}

/// The feedback of `nav2_msgs/action/NavigateToPose`, and the first five fields of
/// `NavigateThroughPoses`'s (which adds `number_of_poses_remaining`, and in later
/// distributions more, after them).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NavigationFeedback {
    pub current_pose: PoseStamped,
    pub navigation_time: Duration,
    pub estimated_time_remaining: Duration,
    pub number_of_recoveries: i16,
    pub distance_remaining: f32,
}

/// `nav2_msgs/action/NavigateToPose_FeedbackMessage` (and `NavigateThroughPoses_`'s, read up
/// to `distance_remaining`): the `_action/feedback` topic, the goal's id then its feedback.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NavigationFeedbackMessage {
    pub goal_id: [u8; 16],
    pub feedback: NavigationFeedback,
}

/// The head of a contact sensor's message that says whether anything touches: the header
/// and the length of the sequence of contacts that follows it. Both
/// `ros_gz_interfaces/msg/Contacts` (`contacts`) and `gazebo_msgs/msg/ContactsState`
/// (`states`) begin so; the contacts themselves are not read.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactsHead {
    pub header: Header,
    pub count: u32,
}

/// `people_msgs/msg/Person`: one person as a people tracker gives it (`position` and
/// `velocity` in the message's frame; `velocity` is a `Point` in the `.msg`, as here).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Person {
    pub name: String,
    pub position: Point,
    pub velocity: Point,
    pub reliability: f64,
    pub tagnames: Vec<String>,
    pub tags: Vec<String>,
}

/// `people_msgs/msg/People`: the people a tracker sees, in `header.frame_id` at
/// `header.stamp`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct People {
    pub header: Header,
    pub people: Vec<Person>,
}

/// The ROS 2 type names, as `rmw_zenoh` writes them in its key expressions.
pub mod type_names {
    pub const ODOMETRY: &str = "nav_msgs::msg::dds_::Odometry_";
    pub const TWIST: &str = "geometry_msgs::msg::dds_::Twist_";
    pub const TWIST_STAMPED: &str = "geometry_msgs::msg::dds_::TwistStamped_";
    pub const OCCUPANCY_GRID: &str = "nav_msgs::msg::dds_::OccupancyGrid_";
    pub const POSE_STAMPED: &str = "geometry_msgs::msg::dds_::PoseStamped_";
    pub const FLOAT64: &str = "std_msgs::msg::dds_::Float64_";
    pub const TF_MESSAGE: &str = "tf2_msgs::msg::dds_::TFMessage_";
    pub const POSE_WITH_COVARIANCE_STAMPED: &str =
        "geometry_msgs::msg::dds_::PoseWithCovarianceStamped_";
    pub const LASER_SCAN: &str = "sensor_msgs::msg::dds_::LaserScan_";
    pub const STRING: &str = "std_msgs::msg::dds_::String_";
    pub const BOOL: &str = "std_msgs::msg::dds_::Bool_";
    pub const PATH: &str = "nav_msgs::msg::dds_::Path_";
    pub const GOAL_STATUS_ARRAY: &str = "action_msgs::msg::dds_::GoalStatusArray_";
    pub const NAVIGATE_TO_POSE_FEEDBACK: &str =
        "nav2_msgs::action::dds_::NavigateToPose_FeedbackMessage_";
    pub const NAVIGATE_THROUGH_POSES_FEEDBACK: &str =
        "nav2_msgs::action::dds_::NavigateThroughPoses_FeedbackMessage_";
    pub const GZ_CONTACTS: &str = "ros_gz_interfaces::msg::dds_::Contacts_";
    pub const GAZEBO_CONTACTS_STATE: &str = "gazebo_msgs::msg::dds_::ContactsState_";
    pub const PEOPLE: &str = "people_msgs::msg::dds_::People_";
}

#[cfg(test)]
mod tests {
    //! The byte strings here are written out by hand from the CDR rules (XCDR1, little-endian):
    //! after the 4-byte encapsulation header, each primitive is aligned to its own size counted
    //! from the start of the body; a string is a u32 length that counts the closing NUL, the
    //! bytes, the NUL; a sequence is a u32 count then its elements; fixed arrays have no count.

    use super::*;

    #[test]
    fn planar_odometry_holds_what_it_was_given() {
        let o = Odometry::planar(Header::at(12.5, "map"), 1.0, -2.0, 2.0, 0.4, -0.3);
        assert_eq!(
            o.header.stamp,
            Time {
                sec: 12,
                nanosec: 500_000_000
            }
        );
        assert_eq!(o.header.frame_id, "map");
        assert_eq!(o.child_frame_id, "base_link");
        let p = o.pose.pose.position;
        assert_eq!((p.x, p.y, p.z), (1.0, -2.0, 0.0));
        assert_eq!(o.pose.pose.orientation, Quaternion::from_yaw(2.0));
        assert_eq!(o.twist.twist.linear.x, 0.4);
        assert_eq!(o.twist.twist.angular.z, -0.3);
        assert_eq!(o.pose.covariance, [0.0; 36]);
    }

    const LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

    fn f64le(v: f64) -> [u8; 8] {
        v.to_le_bytes()
    }

    /// Pads `buf` so that the body (after the header) is aligned to `n`.
    fn align(buf: &mut Vec<u8>, n: usize) {
        while !(buf.len() - 4).is_multiple_of(n) {
            buf.push(0);
        }
    }

    fn string(buf: &mut Vec<u8>, s: &str) {
        align(buf, 4);
        buf.extend_from_slice(&(s.len() as u32 + 1).to_le_bytes());
        buf.extend_from_slice(s.as_bytes());
        buf.push(0);
    }

    fn header(buf: &mut Vec<u8>, sec: i32, nanosec: u32, frame: &str) {
        buf.extend_from_slice(&sec.to_le_bytes());
        buf.extend_from_slice(&nanosec.to_le_bytes());
        string(buf, frame);
    }

    fn f64s(buf: &mut Vec<u8>, values: &[f64]) {
        align(buf, 8);
        for &v in values {
            buf.extend_from_slice(&f64le(v));
        }
    }

    #[test]
    fn float64_by_hand() {
        let mut b = LE.to_vec();
        b.extend_from_slice(&f64le(0.0125));
        assert_eq!(decode::<Float64>(&b).unwrap().data, 0.0125);
        assert_eq!(encode(&Float64 { data: 0.0125 }).unwrap(), b);
    }

    #[test]
    fn twist_by_hand() {
        let mut b = LE.to_vec();
        f64s(&mut b, &[0.4, 0.0, 0.0, 0.0, 0.0, -0.3]);
        let t: Twist = decode(&b).unwrap();
        assert_eq!((t.linear.x, t.angular.z), (0.4, -0.3));
    }

    #[test]
    fn odometry_by_hand() {
        // header: stamp 12 s 500000000 ns, frame "map" -> length 4 ("map" + NUL) at body
        // offset 8, bytes at 12..16; child_frame_id "base_link" -> length 10 at 16 (aligned),
        // bytes 20..30; then the pose's f64s align to 32 (2 bytes of padding).
        let mut b = LE.to_vec();
        header(&mut b, 12, 500_000_000, "map");
        string(&mut b, "base_link");
        assert_eq!(b.len() - 4, 30);
        let mut pose = vec![
            1.5,
            -2.0,
            0.0,
            0.0,
            0.0,
            0.382_683_432_365_089_8,
            0.923_879_532_511_286_7,
        ];
        let cov: Vec<f64> = (0..36).map(|k| k as f64 * 0.01).collect();
        pose.extend(&cov);
        f64s(&mut b, &pose);
        assert_eq!(b.len() - 4, 32 + 43 * 8);
        let mut twist = vec![0.3, 0.0, 0.0, 0.0, 0.0, 0.2];
        twist.extend(&cov);
        f64s(&mut b, &twist);
        let o: Odometry = decode(&b).unwrap();
        assert_eq!(
            o.header.stamp,
            Time {
                sec: 12,
                nanosec: 500_000_000
            }
        );
        assert_eq!(o.header.frame_id, "map");
        assert_eq!(o.child_frame_id, "base_link");
        assert_eq!(o.pose.pose.position.x, 1.5);
        let q = o.pose.pose.orientation;
        assert_eq!(
            (q.x, q.y, q.z, q.w),
            (0.0, 0.0, 0.382_683_432_365_089_8, 0.923_879_532_511_286_7)
        );
        assert_eq!(o.pose.covariance[35], 35.0 * 0.01);
        assert_eq!(o.twist.twist.linear.x, 0.3);
        assert_eq!(o.twist.twist.angular.z, 0.2);
        // Our encoder writes the same bytes.
        assert_eq!(encode(&o).unwrap(), b);
    }

    #[test]
    fn occupancy_grid_by_hand() {
        // header (frame "map" ends at body 16); info: map_load_time (8 bytes, 16..24),
        // resolution f32 at 24, width u32 at 28, height u32 at 32, origin pose f64s aligned
        // to 40 (4 bytes of padding); data: u32 count then int8s.
        let mut b = LE.to_vec();
        header(&mut b, 3, 0, "map");
        b.extend_from_slice(&[0; 8]);
        b.extend_from_slice(&0.05_f32.to_le_bytes());
        b.extend_from_slice(&3_u32.to_le_bytes());
        b.extend_from_slice(&2_u32.to_le_bytes());
        assert_eq!(b.len() - 4, 36);
        f64s(&mut b, &[-1.0, -2.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        assert_eq!(b.len() - 4, 40 + 56);
        b.extend_from_slice(&6_u32.to_le_bytes());
        b.extend_from_slice(&[0, 100, 0xff, 0, 0, 100]);
        let g: OccupancyGrid = decode(&b).unwrap();
        assert_eq!(
            (g.info.width, g.info.height, g.info.resolution),
            (3, 2, 0.05)
        );
        assert_eq!(g.info.origin.position.y, -2.0);
        assert_eq!(g.data, vec![0, 100, -1, 0, 0, 100]);
        assert_eq!(encode(&g).unwrap(), b);
    }

    #[test]
    fn pose_stamped_and_twist_stamped_by_hand() {
        let mut b = LE.to_vec();
        header(&mut b, 7, 1, "map");
        f64s(&mut b, &[4.0, 5.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        let p: PoseStamped = decode(&b).unwrap();
        assert_eq!(p.pose.position.x, 4.0);
        let q = p.pose.orientation;
        assert_eq!((q.x, q.y, q.z, q.w), (0.0, 0.0, 1.0, 0.0));

        let mut b = LE.to_vec();
        header(&mut b, 7, 250_000_000, "");
        f64s(&mut b, &[0.5, 0.0, 0.0, 0.0, 0.0, 0.1]);
        let t: TwistStamped = decode(&b).unwrap();
        assert_eq!(t.header.stamp.seconds(), 7.25);
        assert_eq!(t.twist.linear.x, 0.5);
    }

    fn u32s(buf: &mut Vec<u8>, values: &[u32]) {
        align(buf, 4);
        for &v in values {
            buf.extend_from_slice(&v.to_le_bytes());
        }
    }

    fn f32s(buf: &mut Vec<u8>, values: &[f32]) {
        align(buf, 4);
        for &v in values {
            buf.extend_from_slice(&v.to_le_bytes());
        }
    }

    #[test]
    fn tf_message_by_hand() {
        // A sequence of two TransformStamped: u32 count 2 at body 0; each element: header
        // (stamp 8 bytes, frame string), child frame string, then 7 f64 aligned to 8.
        let mut b = LE.to_vec();
        u32s(&mut b, &[2]);
        header(&mut b, 3, 500_000_000, "map"); // body 4..12 stamp, 12..16 len 4, "map\0" 16..20
        assert_eq!(b.len() - 4, 20);
        string(&mut b, "odom"); // len at 20, "odom\0" 24..29
        assert_eq!(b.len() - 4, 29);
        f64s(&mut b, &[1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0]); // aligned to 32
        assert_eq!(b.len() - 4, 32 + 56);
        header(&mut b, 3, 0, "/odom"); // stamp at 88 (4-aligned already)
        string(&mut b, "robot1/base_footprint");
        f64s(&mut b, &[0.5, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        let m: TFMessage = decode(&b).unwrap();
        assert_eq!(m.transforms.len(), 2);
        let (a, c) = (&m.transforms[0], &m.transforms[1]);
        assert_eq!(a.header.frame_id, "map");
        assert_eq!(a.header.stamp.seconds(), 3.5);
        assert_eq!(a.child_frame_id, "odom");
        assert_eq!(a.transform.translation.x, 1.0);
        assert_eq!(a.transform.translation.y, 2.0);
        assert_eq!(a.transform.rotation.w, 1.0);
        assert_eq!(c.header.frame_id, "/odom");
        assert_eq!(c.child_frame_id, "robot1/base_footprint");
        assert_eq!(c.transform.rotation.z, 1.0);
        assert_eq!(encode(&m).unwrap(), b);
        // An empty message is a count of zero.
        let empty: TFMessage = decode(&[0, 1, 0, 0, 0, 0, 0, 0]).unwrap();
        assert!(empty.transforms.is_empty());
        // A count far beyond the payload is an error, not an allocation.
        let mut b = LE.to_vec();
        u32s(&mut b, &[u32::MAX]);
        assert!(decode::<TFMessage>(&b).is_err());
    }

    #[test]
    fn pose_with_covariance_stamped_by_hand() {
        let mut b = LE.to_vec();
        header(&mut b, 10, 0, "map"); // ends at body 16
        let mut values = vec![2.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        values.extend((0..36).map(|k| k as f64));
        f64s(&mut b, &values); // aligned at 16 already
        assert_eq!(b.len() - 4, 16 + 43 * 8);
        let p: PoseWithCovarianceStamped = decode(&b).unwrap();
        assert_eq!(p.header.frame_id, "map");
        assert_eq!(p.pose.pose.position.x, 2.0);
        assert_eq!(p.pose.pose.position.y, -1.0);
        assert_eq!(p.pose.covariance[35], 35.0);
        assert_eq!(encode(&p).unwrap(), b);
    }

    #[test]
    fn laser_scan_by_hand() {
        // header (frame "base_scan": len at 8, 10 bytes 12..22), then seven f32 aligned to 4
        // (24..52), ranges: count at 52 then f32s, intensities: count then f32s.
        let mut b = LE.to_vec();
        header(&mut b, 1, 0, "base_scan");
        assert_eq!(b.len() - 4, 22);
        f32s(&mut b, &[-1.5, 1.5, 1.0, 0.0, 0.1, 0.1, 12.0]);
        assert_eq!(b.len() - 4, 24 + 28);
        u32s(&mut b, &[4]);
        f32s(&mut b, &[1.0, f32::INFINITY, 0.05, 2.5]);
        u32s(&mut b, &[0]);
        let scan: LaserScan = decode(&b).unwrap();
        assert_eq!(scan.header.frame_id, "base_scan");
        assert_eq!((scan.angle_min, scan.angle_max), (-1.5, 1.5));
        assert_eq!(scan.angle_increment, 1.0);
        assert_eq!((scan.range_min, scan.range_max), (0.1, 12.0));
        assert_eq!(scan.ranges.len(), 4);
        assert_eq!(scan.ranges[1], f32::INFINITY);
        assert!(scan.intensities.is_empty());
        assert_eq!(encode(&scan).unwrap(), b);
    }

    #[test]
    fn malformed_payloads_are_errors_not_panics() {
        assert!(matches!(
            decode::<Float64>(&[0, 1]),
            Err(CdrError::TooShort(2))
        ));
        assert!(matches!(
            decode::<Float64>(&[0, 1, 0, 0, 1, 2]),
            Err(CdrError::Malformed(_))
        ));
        assert!(matches!(
            decode::<Float64>(&[0x00, 0x03, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]),
            Err(CdrError::Encapsulation(0, 3))
        ));
        // A string length far past the end of the payload.
        let mut b = LE.to_vec();
        b.extend_from_slice(&[0; 8]);
        b.extend_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode::<PoseStamped>(&b).is_err());
        // A grid whose count promises more bytes than there are.
        let g = OccupancyGrid {
            data: vec![0; 4],
            ..OccupancyGrid::default()
        };
        let mut bytes = encode(&g).unwrap();
        bytes.truncate(bytes.len() - 2);
        assert!(decode::<OccupancyGrid>(&bytes).is_err());
        // Random bytes never panic.
        let mut x = 12345_u64;
        for len in 0..200 {
            let mut bytes = vec![0, 1, 0, 0];
            for _ in 0..len {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                bytes.push((x >> 33) as u8);
            }
            let _ = decode::<Odometry>(&bytes);
            let _ = decode::<OccupancyGrid>(&bytes);
        }
    }

    #[test]
    fn goal_status_arrays_decode_from_hand_written_bytes() {
        let mut b = LE.to_vec();
        b.extend_from_slice(&2u32.to_le_bytes());
        // First goal: id 0x10..0x1f, accepted at 5.5 s, EXECUTING.
        b.extend((0x10u8..0x20).collect::<Vec<_>>());
        b.extend_from_slice(&5i32.to_le_bytes());
        b.extend_from_slice(&500_000_000u32.to_le_bytes());
        b.push(2);
        // Second goal: id 0xa0..0xaf, at 1 s, SUCCEEDED; its stamp aligned to 4.
        b.extend((0xa0u8..0xb0).collect::<Vec<_>>());
        align(&mut b, 4);
        b.extend_from_slice(&1i32.to_le_bytes());
        b.extend_from_slice(&0u32.to_le_bytes());
        b.push(4);
        assert_eq!(b.len() - 4, 57);
        let a: GoalStatusArray = decode(&b).unwrap();
        assert_eq!(a.status_list.len(), 2);
        let first = a.status_list[0];
        assert_eq!(first.goal_info.goal_id[0], 0x10);
        assert_eq!(first.goal_info.goal_id[15], 0x1f);
        assert_eq!(first.goal_info.stamp.seconds(), 5.5);
        assert_eq!(first.status, goal_status::EXECUTING);
        let second = a.status_list[1];
        assert_eq!(second.goal_info.goal_id[3], 0xa3);
        assert_eq!(second.status, goal_status::SUCCEEDED);
        assert_eq!(encode(&a).unwrap(), b);
        // A count that promises more goals than the bytes hold is refused.
        let mut short = b.clone();
        short.truncate(40);
        assert!(decode::<GoalStatusArray>(&short).is_err());
    }

    #[test]
    fn navigation_feedback_decodes_from_hand_written_bytes() {
        let mut b = LE.to_vec();
        b.extend([7u8; 16]);
        header(&mut b, 12, 250_000_000, "map");
        f64s(&mut b, &[1.5, -2.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        // navigation_time 30.5 s, estimated_time_remaining 4 s.
        b.extend_from_slice(&30i32.to_le_bytes());
        b.extend_from_slice(&500_000_000u32.to_le_bytes());
        b.extend_from_slice(&4i32.to_le_bytes());
        b.extend_from_slice(&0u32.to_le_bytes());
        b.extend_from_slice(&3i16.to_le_bytes());
        align(&mut b, 4);
        b.extend_from_slice(&2.25f32.to_le_bytes());
        let m: NavigationFeedbackMessage = decode(&b).unwrap();
        assert_eq!(m.goal_id, [7; 16]);
        let f = &m.feedback;
        assert_eq!(f.current_pose.header.frame_id, "map");
        assert_eq!(f.current_pose.header.stamp.seconds(), 12.25);
        assert_eq!(f.current_pose.pose.position.x, 1.5);
        assert_eq!(f.navigation_time.seconds(), 30.5);
        assert_eq!(f.number_of_recoveries, 3);
        assert_eq!(f.distance_remaining, 2.25);
        assert_eq!(encode(&m).unwrap(), b);
        // NavigateThroughPoses's feedback goes on with `number_of_poses_remaining` (and later
        // fields): the head reads the same.
        let mut through = b.clone();
        through.extend_from_slice(&5i16.to_le_bytes());
        assert_eq!(decode::<NavigationFeedbackMessage>(&through).unwrap(), m);
    }

    #[test]
    fn people_decode_from_hand_written_bytes() {
        // people_msgs/People in `odom`: two people, the first with one tag.
        let mut b = LE.to_vec();
        header(&mut b, 7, 500_000_000, "odom");
        align(&mut b, 4);
        b.extend_from_slice(&2u32.to_le_bytes());
        let people = [
            (
                "alice",
                [1.0, 2.0, 0.0],
                [0.5, -0.25, 0.0],
                0.9,
                vec![("id", "7")],
            ),
            ("", [-3.0, 0.5, 0.0], [0.0, 0.0, 0.0], 1.0, vec![]),
        ];
        for (name, position, velocity, reliability, tags) in &people {
            string(&mut b, name);
            f64s(&mut b, position);
            f64s(&mut b, velocity);
            f64s(&mut b, &[*reliability]);
            for pick in [0, 1] {
                align(&mut b, 4);
                b.extend_from_slice(&(tags.len() as u32).to_le_bytes());
                for tag in tags {
                    string(&mut b, if pick == 0 { tag.0 } else { tag.1 });
                }
            }
        }
        let m: People = decode(&b).unwrap();
        assert_eq!(m.header.frame_id, "odom");
        assert_eq!(m.header.stamp.seconds(), 7.5);
        assert_eq!(m.people.len(), 2);
        assert_eq!(m.people[0].name, "alice");
        assert_eq!(m.people[0].velocity.y, -0.25);
        assert_eq!(m.people[0].tagnames, ["id"]);
        assert_eq!(m.people[0].tags, ["7"]);
        assert_eq!(m.people[1].position.x, -3.0);
        assert_eq!(m.people[1].reliability, 1.0);
        assert_eq!(encode(&m).unwrap(), b);
        // A count of people beyond the bytes there are is an error, not an allocation.
        let mut huge = LE.to_vec();
        header(&mut huge, 7, 0, "odom");
        align(&mut huge, 4);
        huge.extend_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode::<People>(&huge).is_err());
    }

    #[test]
    fn paths_strings_bools_and_contacts_decode_from_hand_written_bytes() {
        // nav_msgs/Path in `map` with two poses.
        let mut b = LE.to_vec();
        header(&mut b, 3, 0, "map");
        align(&mut b, 4);
        b.extend_from_slice(&2u32.to_le_bytes());
        for x in [1.0, 4.0] {
            header(&mut b, 3, 0, "map");
            f64s(&mut b, &[x, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        }
        let p: Path = decode(&b).unwrap();
        assert_eq!(p.poses.len(), 2);
        assert_eq!(p.poses[1].pose.position.x, 4.0);
        assert_eq!(encode(&p).unwrap(), b);

        let mut b = LE.to_vec();
        string(&mut b, "{\"event\":\"start\"}");
        let s: RosString = decode(&b).unwrap();
        assert_eq!(s.data, "{\"event\":\"start\"}");

        let b = [0, 1, 0, 0, 1];
        assert!(decode::<Bool>(&b).unwrap().data);

        // ros_gz_interfaces/Contacts: header, then 1 contact whose entities follow (unread).
        let mut b = LE.to_vec();
        header(&mut b, 9, 0, "base_link");
        align(&mut b, 4);
        b.extend_from_slice(&1u32.to_le_bytes());
        align(&mut b, 8);
        b.extend_from_slice(&42u64.to_le_bytes());
        string(&mut b, "robot::base::collision");
        let c: ContactsHead = decode(&b).unwrap();
        assert_eq!((c.header.frame_id.as_str(), c.count), ("base_link", 1));

        // gazebo_msgs/ContactsState (ROS 2 gazebo_ros bumper): header, then 2 states, each
        // `string info, collision1_name, collision2_name; Wrench[] wrenches; Wrench
        // total_wrench; Vector3[] contact_positions, contact_normals; float64[] depths`.
        let mut b = LE.to_vec();
        header(&mut b, 31, 500, "bumper_link");
        align(&mut b, 4);
        b.extend_from_slice(&2u32.to_le_bytes());
        for _ in 0..2 {
            string(&mut b, "Debug:  i:(0/1)");
            string(&mut b, "robot::base_link::collision");
            string(&mut b, "wall::link::collision");
            align(&mut b, 4);
            b.extend_from_slice(&0u32.to_le_bytes()); // wrenches
            align(&mut b, 8);
            for f in [1.0_f64, 0.0, 0.0, 0.0, 0.0, 0.5] {
                b.extend_from_slice(&f.to_le_bytes()); // total_wrench
            }
            b.extend_from_slice(&1u32.to_le_bytes()); // contact_positions
            align(&mut b, 8);
            for f in [2.0_f64, 3.0, 0.1] {
                b.extend_from_slice(&f.to_le_bytes());
            }
            b.extend_from_slice(&0u32.to_le_bytes()); // contact_normals
            b.extend_from_slice(&1u32.to_le_bytes()); // depths
            b.extend_from_slice(&0.002f64.to_le_bytes());
        }
        let c: ContactsHead = decode(&b).unwrap();
        assert_eq!(
            (c.header.frame_id.as_str(), c.header.stamp.sec, c.count),
            ("bumper_link", 31, 2)
        );
        // No contact: the header and an empty sequence.
        let mut b = LE.to_vec();
        header(&mut b, 31, 600, "bumper_link");
        align(&mut b, 4);
        b.extend_from_slice(&0u32.to_le_bytes());
        assert_eq!(decode::<ContactsHead>(&b).unwrap().count, 0);
    }

    #[test]
    fn time_round_trips_through_seconds() {
        let t = Time::from_seconds(12.75);
        assert_eq!(
            t,
            Time {
                sec: 12,
                nanosec: 750_000_000
            }
        );
        assert_eq!(
            Time::from_seconds(1.999_999_999_9),
            Time { sec: 2, nanosec: 0 }
        );
    }
}
