//! The message definitions (`ros2msg`) of the standard ROS 2 types that the archive writes,
//! each with its dependencies after it as rosbag2's MCAP storage writes them (a line of `=`,
//! then `MSG: package/Type` and that type's definition), so that Foxglove and the Python
//! `mcap-ros2-support` decoder read the messages from the file alone. Field order is that of
//! the serde types in [`crate::ros`], which encode them.

/// The separator before each dependency.
const SEPARATOR: &str =
    "================================================================================\n";

const HEADER: &str = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
const TIME: &str = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";
const POSE: &str =
    "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n";
const POINT: &str = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n";
const QUATERNION: &str =
    "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n";
const VECTOR3: &str = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n";
const POSE_STAMPED_DEP: &str =
    "MSG: geometry_msgs/PoseStamped\nstd_msgs/Header header\ngeometry_msgs/Pose pose\n";
const MAP_META_DATA: &str = "MSG: nav_msgs/MapMetaData\nbuiltin_interfaces/Time map_load_time\n\
float32 resolution\nuint32 width\nuint32 height\ngeometry_msgs/Pose origin\n";
const TRANSFORM_STAMPED: &str = "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\n\
string child_frame_id\ngeometry_msgs/Transform transform\n";
const TRANSFORM: &str = "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\n\
geometry_msgs/Quaternion rotation\n";

/// A definition: the type's own fields, then each dependency.
fn definition(fields: &str, dependencies: &[&str]) -> String {
    let mut out = fields.to_owned();
    for d in dependencies {
        out.push_str(SEPARATOR);
        out.push_str(d);
    }
    out
}

/// `geometry_msgs/msg/PoseStamped`.
pub fn pose_stamped() -> String {
    definition(
        "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
        &[HEADER, TIME, POSE, POINT, QUATERNION],
    )
}

/// `nav_msgs/msg/Path`.
pub fn path() -> String {
    definition(
        "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses\n",
        &[HEADER, TIME, POSE_STAMPED_DEP, POSE, POINT, QUATERNION],
    )
}

/// `nav_msgs/msg/OccupancyGrid`.
pub fn occupancy_grid() -> String {
    definition(
        "std_msgs/Header header\nnav_msgs/MapMetaData info\nint8[] data\n",
        &[HEADER, TIME, MAP_META_DATA, POSE, POINT, QUATERNION],
    )
}

/// `tf2_msgs/msg/TFMessage`.
pub fn tf_message() -> String {
    definition(
        "geometry_msgs/TransformStamped[] transforms\n",
        &[
            TRANSFORM_STAMPED,
            HEADER,
            TIME,
            TRANSFORM,
            VECTOR3,
            QUATERNION,
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every type a definition names is defined in it, once.
    #[test]
    fn every_dependency_is_there_once() {
        for d in [pose_stamped(), path(), occupancy_grid(), tf_message()] {
            let defined: Vec<&str> = d.lines().filter_map(|l| l.strip_prefix("MSG: ")).collect();
            let mut unique = defined.clone();
            unique.sort();
            unique.dedup();
            assert_eq!(unique.len(), defined.len(), "{d}");
            for line in d.lines() {
                let Some(ty) = line.split_whitespace().next() else {
                    continue;
                };
                let ty = ty.trim_end_matches("[]");
                if ty.contains('/') && !line.starts_with("MSG:") {
                    assert!(defined.contains(&ty), "{ty} undefined in\n{d}");
                }
            }
        }
    }
}
