//! A robot's local topics: their names, the Zenoh keys they arrive on (as
//! `zenoh-bridge-ros2dds` or `rmw_zenoh` expose them), and the decoding of their payloads into
//! plain inputs for the run tracker.
//!
//! Decoding never panics: a payload that is not valid CDR, has an unexpected encoding, or
//! holds a grid of absurd size or inconsistent data is an [`InputError`] that the caller
//! counts against the topic.

use fleet_proto::report::RunEvent;
use fleet_proto::ros;

use crate::geometry::{self, Point2, Pose2};
use crate::map::{GridGeometry, MapError, OccupancyGrid};
use crate::nav2::{GoalId, Nav2Action};
use crate::tf::{self, Transform3};

/// The topics the agent reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    Odometry,
    CmdVel,
    Map,
    Goal,
    ComputeTime,
    RunEvent,
    /// `tf2_msgs/TFMessage`: the robot's moving frames.
    Tf,
    /// `tf2_msgs/TFMessage`: the robot's fixed frames (published once, transient-local).
    TfStatic,
    /// `geometry_msgs/PoseWithCovarianceStamped`: a localization's estimate (`amcl_pose`).
    PoseEstimate,
    /// `nav_msgs/OccupancyGrid`: nav2's rolling local costmap.
    Costmap,
    /// `sensor_msgs/LaserScan`.
    Scan,
    /// `action_msgs/GoalStatusArray`: `navigate_to_pose/_action/status`.
    NavigateToPoseStatus,
    /// `nav2_msgs/action/NavigateToPose_FeedbackMessage`: `navigate_to_pose/_action/feedback`.
    NavigateToPoseFeedback,
    /// `action_msgs/GoalStatusArray`: `navigate_through_poses/_action/status`.
    NavigateThroughPosesStatus,
    /// `nav2_msgs/action/NavigateThroughPoses_FeedbackMessage`.
    NavigateThroughPosesFeedback,
    /// `nav_msgs/Path`: the global plan; its last pose is the goal of an action's run.
    Plan,
    /// nav2's controller's own commands (`cmd_vel_nav` on Jazzy and later, before the
    /// velocity smoother): one local-planner call each, preferred to `cmd_vel` once seen.
    ControllerCmdVel,
    /// A contact sensor: `std_msgs/Bool`, `ros_gz_interfaces/Contacts` or
    /// `gazebo_msgs/ContactsState` (told apart by their bytes).
    Contact,
    /// `people_msgs/msg/People`: the people the robot's tracker sees.
    People,
}

impl Topic {
    pub const ALL: [Topic; 19] = [
        Topic::Odometry,
        Topic::CmdVel,
        Topic::Map,
        Topic::Goal,
        Topic::ComputeTime,
        Topic::RunEvent,
        Topic::Tf,
        Topic::TfStatic,
        Topic::PoseEstimate,
        Topic::Costmap,
        Topic::Scan,
        Topic::NavigateToPoseStatus,
        Topic::NavigateToPoseFeedback,
        Topic::NavigateThroughPosesStatus,
        Topic::NavigateThroughPosesFeedback,
        Topic::Plan,
        Topic::ControllerCmdVel,
        Topic::Contact,
        Topic::People,
    ];

    /// The topic's place in [`Topic::ALL`] (for counters kept per topic).
    pub fn index(self) -> usize {
        self as usize
    }

    /// The short name used in counters and reports.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Odometry => "odom",
            Topic::CmdVel => "cmd_vel",
            Topic::Map => "map",
            Topic::Goal => "goal_pose",
            Topic::ComputeTime => "compute_time",
            Topic::RunEvent => "run_event",
            Topic::Tf => "tf",
            Topic::TfStatic => "tf_static",
            Topic::PoseEstimate => "pose",
            Topic::Costmap => "local_costmap",
            Topic::Scan => "scan",
            Topic::NavigateToPoseStatus => "navigate_to_pose/status",
            Topic::NavigateToPoseFeedback => "navigate_to_pose/feedback",
            Topic::NavigateThroughPosesStatus => "navigate_through_poses/status",
            Topic::NavigateThroughPosesFeedback => "navigate_through_poses/feedback",
            Topic::Plan => "plan",
            Topic::ControllerCmdVel => "cmd_vel_nav",
            Topic::Contact => "contact",
            Topic::People => "people",
        }
    }

    /// The nav2 action whose status or feedback this topic carries, if any.
    pub fn action(self) -> Option<Nav2Action> {
        match self {
            Topic::NavigateToPoseStatus | Topic::NavigateToPoseFeedback => {
                Some(Nav2Action::NavigateToPose)
            }
            Topic::NavigateThroughPosesStatus | Topic::NavigateThroughPosesFeedback => {
                Some(Nav2Action::NavigateThroughPoses)
            }
            _ => None,
        }
    }

    /// Whether the robot publishes this topic once, transient-local (nav2's `/map` and
    /// `/tf_static`): a late subscriber must ask the publisher's cache for it.
    pub fn is_latched(self) -> bool {
        matches!(self, Topic::Map | Topic::TfStatic)
    }
}

/// The ROS topic names, relative to the robot's namespace unless they start with `/`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicNames {
    pub odom: String,
    pub cmd_vel: String,
    pub map: String,
    pub goal: String,
    pub compute_time: String,
    pub run_event: String,
    pub tf: String,
    pub tf_static: String,
    pub pose: String,
    pub costmap: String,
    pub scan: String,
    /// nav2's `NavigateToPose` action; its topics are `<name>/_action/status` and
    /// `<name>/_action/feedback`.
    pub navigate_to_pose: String,
    /// nav2's `NavigateThroughPoses` action.
    pub navigate_through_poses: String,
    pub plan: String,
    /// nav2's controller's own commands (Jazzy and later).
    pub cmd_vel_nav: String,
    pub contact: String,
    pub people: String,
}

impl Default for TopicNames {
    fn default() -> TopicNames {
        TopicNames {
            odom: "odom".into(),
            cmd_vel: "cmd_vel".into(),
            map: "map".into(),
            goal: "goal_pose".into(),
            compute_time: "local_planner/compute_time".into(),
            run_event: "fleet/run_event".into(),
            tf: "tf".into(),
            tf_static: "tf_static".into(),
            pose: "amcl_pose".into(),
            costmap: "local_costmap/costmap".into(),
            scan: "scan".into(),
            navigate_to_pose: "navigate_to_pose".into(),
            navigate_through_poses: "navigate_through_poses".into(),
            plan: "plan".into(),
            cmd_vel_nav: "cmd_vel_nav".into(),
            contact: "bumper".into(),
            people: "people".into(),
        }
    }
}

impl TopicNames {
    /// The name of `topic` (for an action's topics, the action's name).
    pub fn get(&self, topic: Topic) -> &str {
        match topic {
            Topic::Odometry => &self.odom,
            Topic::CmdVel => &self.cmd_vel,
            Topic::Map => &self.map,
            Topic::Goal => &self.goal,
            Topic::ComputeTime => &self.compute_time,
            Topic::RunEvent => &self.run_event,
            Topic::Tf => &self.tf,
            Topic::TfStatic => &self.tf_static,
            Topic::PoseEstimate => &self.pose,
            Topic::Costmap => &self.costmap,
            Topic::Scan => &self.scan,
            Topic::NavigateToPoseStatus | Topic::NavigateToPoseFeedback => &self.navigate_to_pose,
            Topic::NavigateThroughPosesStatus | Topic::NavigateThroughPosesFeedback => {
                &self.navigate_through_poses
            }
            Topic::Plan => &self.plan,
            Topic::ControllerCmdVel => &self.cmd_vel_nav,
            Topic::Contact => &self.contact,
            Topic::People => &self.people,
        }
    }

    /// The topic's full ROS name without the leading `/`, in namespace `ns`.
    pub fn resolve(&self, ns: &str, topic: Topic) -> String {
        let suffix = match topic {
            Topic::NavigateToPoseStatus | Topic::NavigateThroughPosesStatus => "/_action/status",
            Topic::NavigateToPoseFeedback | Topic::NavigateThroughPosesFeedback => {
                "/_action/feedback"
            }
            _ => "",
        };
        let name = format!("{}{suffix}", self.get(topic));
        let name = name.as_str();
        match name.strip_prefix('/') {
            Some(absolute) => absolute.to_owned(),
            None => {
                let ns = ns.trim_matches('/');
                if ns.is_empty() {
                    name.to_owned()
                } else {
                    format!("{ns}/{name}")
                }
            }
        }
    }
}

/// How ROS topics appear as Zenoh keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyFormat {
    /// `zenoh-bridge-ros2dds`: the topic name without its leading `/`.
    Bridge,
    /// ROS 2's `rmw_zenoh`: `<domain>/<topic>/<type>/<hash>`.
    RmwZenoh { domain: u32 },
}

/// The kinds of [`KeyFormat`] by name, as `fleet-agent run --keys` takes them: `bridge`,
/// `rmw-zenoh`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum KeyFormatKind {
    /// `zenoh-bridge-ros2dds` ([`KeyFormat::Bridge`]).
    #[default]
    Bridge,
    /// ROS 2's `rmw_zenoh` ([`KeyFormat::RmwZenoh`]).
    RmwZenoh,
}

impl KeyFormatKind {
    /// The names, in order.
    pub const NAMES: [&'static str; 2] = ["bridge", "rmw-zenoh"];

    /// The kind's name.
    pub fn name(self) -> &'static str {
        match self {
            KeyFormatKind::Bridge => "bridge",
            KeyFormatKind::RmwZenoh => "rmw-zenoh",
        }
    }

    /// The key format of this kind; `domain` is the ROS domain of `rmw-zenoh`.
    pub fn format(self, domain: u32) -> KeyFormat {
        match self {
            KeyFormatKind::Bridge => KeyFormat::Bridge,
            KeyFormatKind::RmwZenoh => KeyFormat::RmwZenoh { domain },
        }
    }
}

/// A key format's name that is none of [`KeyFormatKind::NAMES`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown key format `{0}` (known: bridge, rmw-zenoh)")]
pub struct UnknownKeyFormat(pub String);

impl std::str::FromStr for KeyFormatKind {
    type Err = UnknownKeyFormat;

    fn from_str(name: &str) -> Result<KeyFormatKind, UnknownKeyFormat> {
        match name {
            "bridge" => Ok(KeyFormatKind::Bridge),
            "rmw-zenoh" => Ok(KeyFormatKind::RmwZenoh),
            _ => Err(UnknownKeyFormat(name.to_owned())),
        }
    }
}

impl KeyFormat {
    /// The key expression to subscribe to for a resolved topic name.
    pub fn subscription(&self, resolved: &str) -> String {
        match self {
            KeyFormat::Bridge => resolved.to_owned(),
            KeyFormat::RmwZenoh { domain } => format!("{domain}/{resolved}/*/*"),
        }
    }

    /// The key expression to query for the history a latched (transient-local) topic keeps
    /// for late joiners: the cache of `zenoh-bridge-ros2dds` (1.5.1 and later) and of
    /// `rmw_zenoh` are those of a Zenoh advanced publisher, whose queryable answers on
    /// `<key>/@adv/...` with samples on `<key>` (the query must accept replies on any key).
    pub fn history(&self, resolved: &str) -> String {
        format!("{}/@adv/**", self.subscription(resolved))
    }
}

/// Which ROS type the command topic carries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum CmdVelType {
    /// `geometry_msgs/msg/Twist`.
    Twist,
    /// `geometry_msgs/msg/TwistStamped`.
    TwistStamped,
    /// Told by the payload: a Twist is exactly 52 bytes (header + six f64), anything else is
    /// taken as a TwistStamped.
    #[default]
    Auto,
}

impl std::str::FromStr for CmdVelType {
    type Err = String;

    /// `twist`, `twist-stamped` or `auto`, as the command line writes them.
    fn from_str(s: &str) -> Result<CmdVelType, String> {
        match s {
            "twist" => Ok(CmdVelType::Twist),
            "twist-stamped" => Ok(CmdVelType::TwistStamped),
            "auto" => Ok(CmdVelType::Auto),
            other => Err(format!(
                "unknown command type {other:?}: expected twist, twist-stamped or auto"
            )),
        }
    }
}

impl std::fmt::Display for CmdVelType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            CmdVelType::Twist => "twist",
            CmdVelType::TwistStamped => "twist-stamped",
            CmdVelType::Auto => "auto",
        })
    }
}

/// One stamped transform of a TF message: the pose of `child` in `parent` at `stamp`.
#[derive(Debug, Clone, PartialEq)]
pub struct StampedTransform {
    pub parent: String,
    pub child: String,
    pub stamp: f64,
    pub transform: Transform3,
}

/// One message of a robot, decoded. Frame names are as the message wrote them (a leading
/// `/` is the reader's to ignore: [`crate::tf::frame_name`]).
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    Odometry {
        stamp: f64,
        /// The frame the pose is given in (`header.frame_id`: `odom` on a nav2 robot).
        frame: String,
        /// The robot's frame (`child_frame_id`: `base_footprint` or `base_link`).
        child_frame: String,
        /// The pose as the odometry gives it, in `frame`.
        pose: Pose2,
        v: f64,
        omega: f64,
    },
    /// A velocity command: one local-planning call. `stamp` is the TwistStamped header stamp
    /// when there is one (and it is not zero).
    Command {
        stamp: Option<f64>,
    },
    /// A command on the controller's own topic (`cmd_vel_nav`): from the first one on, these
    /// are the records and `cmd_vel` (the velocity smoother's output) is not.
    ControllerCommand {
        stamp: Option<f64>,
    },
    /// A map, in its `frame` (the map frame of the robot).
    Map {
        frame: String,
        grid: OccupancyGrid,
    },
    Goal {
        /// Zero when the sender left the stamp empty (as `ros2 topic pub` does).
        stamp: f64,
        /// The frame the goal is given in; empty when the sender left it empty.
        frame: String,
        pose: Pose2,
    },
    ComputeTime(f64),
    RunEvent(RunEvent),
    /// The transforms of a TF message, `is_static` for `/tf_static`.
    Transforms {
        is_static: bool,
        transforms: Vec<StampedTransform>,
    },
    /// A localization's estimate of the robot's pose, in `frame`.
    PoseEstimate {
        stamp: f64,
        frame: String,
        pose: Pose2,
    },
    /// A local costmap, in its `frame` (usually `odom`), stamped.
    Costmap {
        stamp: f64,
        frame: String,
        grid: OccupancyGrid,
    },
    /// A laser scan's valid beams (finite, within the range limits) as points in the laser's
    /// `frame`, metres.
    Scan {
        stamp: f64,
        frame: String,
        points: Vec<Point2<f64>>,
    },
    /// A status array of one of nav2's actions (at most [`crate::nav2::MAX_STATUSES`] entries read
    /// by the tracker).
    GoalStatuses {
        action: Nav2Action,
        statuses: Vec<ros::GoalStatus>,
    },
    /// A feedback of one of nav2's actions, for goal `goal`.
    Feedback {
        action: Nav2Action,
        goal: GoalId,
        recoveries: i16,
        distance_remaining: f32,
        /// Seconds.
        navigation_time: f64,
    },
    /// A global plan: its frame, and its last pose (`None` for an empty plan). A pose's own
    /// frame, when it names one, wins over the path's.
    Plan {
        stamp: f64,
        frame: String,
        goal: Option<Pose2>,
    },
    /// A contact sensor's reading: whether anything touches the robot.
    Contact {
        stamp: Option<f64>,
        touching: bool,
    },
    /// The people a tracker sees, in `frame` at `stamp`: at most
    /// [`fleet_proto::bounds::MAX_PEOPLE`], each named in at most
    /// [`fleet_proto::bounds::MAX_NAME`] bytes.
    People {
        stamp: f64,
        frame: String,
        people: Vec<PersonSeen>,
    },
}

/// A person of a people message, in the message's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PersonSeen {
    pub position: Point2<f64>,
    /// Metres per second.
    pub velocity: nalgebra::Vector2<f64>,
}

/// Why a message was refused.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error("{topic}: unexpected encoding {encoding:?}")]
    Encoding {
        topic: &'static str,
        encoding: String,
    },
    #[error("{topic}: {source}")]
    Cdr {
        topic: &'static str,
        source: ros::CdrError,
    },
    #[error("{topic}: bad grid: {source}")]
    Grid {
        topic: &'static str,
        source: MapError,
    },
    #[error("{topic}: bad JSON: {source}")]
    Json {
        topic: &'static str,
        source: serde_json::Error,
    },
    #[error("{topic}: {reason}")]
    Invalid { topic: &'static str, reason: String },
}

/// Encodings a CDR topic may arrive with: none at all (the bridge sets none), raw bytes, or
/// CDR named explicitly.
fn cdr_encoding_ok(encoding: &str) -> bool {
    let base = encoding.split(';').next().unwrap_or("");
    matches!(
        base,
        "" | "zenoh/bytes" | "application/cdr" | "application/octet-stream"
    )
}

/// The valid beams of a scan as points in its frame: finite ranges within
/// `range_min..=range_max`, beam `i` at angle `angle_min + i angle_increment`. A scan whose
/// angles are not finite numbers is refused.
pub fn scan_points(scan: &ros::LaserScan) -> Result<Vec<Point2<f64>>, String> {
    let (a0, da) = (scan.angle_min as f64, scan.angle_increment as f64);
    let (lo, hi) = (scan.range_min as f64, scan.range_max as f64);
    if !(a0.is_finite() && da.is_finite() && lo.is_finite()) || hi.is_nan() {
        return Err(format!(
            "scan angles or range limits are not finite (angle_min {a0}, angle_increment {da}, range_min {lo}, range_max {hi})"
        ));
    }
    Ok(scan
        .ranges
        .iter()
        .enumerate()
        .filter_map(|(i, &r)| {
            let r = r as f64;
            (r.is_finite() && r >= lo && r <= hi).then(|| {
                let (sin, cos) = (a0 + i as f64 * da).sin_cos();
                Point2::new(r * cos, r * sin)
            })
        })
        .collect())
}

/// A run event: JSON, or a ROS node's `std_msgs/msg/String` whose data is the JSON (CDR: it
/// begins with an encapsulation header, which JSON never does). At most
/// [`fleet_proto::task::MAX_RUN_EVENT`] bytes of JSON (and the String's 16 bytes of framing).
fn decode_run_event(payload: &[u8], encoding: &str) -> Result<RunEvent, InputError> {
    let topic = Topic::RunEvent.name();
    let ros_string = payload.len() >= 4 && payload[0] == 0 && cdr_encoding_ok(encoding);
    let base = encoding.split(';').next().unwrap_or("");
    let json_encoding = matches!(
        base,
        "" | "application/json" | "text/json" | "text/plain" | "zenoh/bytes" | "zenoh/string"
    );
    if !ros_string && !json_encoding {
        return Err(InputError::Encoding {
            topic,
            encoding: encoding.to_owned(),
        });
    }
    let framing = if ros_string { 16 } else { 0 };
    if payload.len() > fleet_proto::task::MAX_RUN_EVENT + framing {
        return Err(InputError::Invalid {
            topic,
            reason: format!(
                "{} bytes, more than the {} a run event may have",
                payload.len(),
                fleet_proto::task::MAX_RUN_EVENT
            ),
        });
    }
    let json = |source| InputError::Json { topic, source };
    if ros_string {
        let s: ros::RosString =
            ros::decode(payload).map_err(|source| InputError::Cdr { topic, source })?;
        serde_json::from_str(&s.data).map_err(json)
    } else {
        serde_json::from_slice(payload).map_err(json)
    }
}

/// A people message: at most [`fleet_proto::bounds::MAX_PEOPLE_BYTES`] bytes,
/// [`fleet_proto::bounds::MAX_PEOPLE`] people, names of at most
/// [`fleet_proto::bounds::MAX_NAME`] bytes; every position and velocity finite. Whatever
/// breaks a bound refuses the message whole.
fn decode_people(payload: &[u8]) -> Result<Input, InputError> {
    use fleet_proto::bounds::{MAX_NAME, MAX_PEOPLE, MAX_PEOPLE_BYTES};
    let topic = Topic::People.name();
    let invalid = |reason: String| InputError::Invalid { topic, reason };
    if payload.len() > MAX_PEOPLE_BYTES {
        return Err(invalid(format!(
            "{} bytes, more than the {MAX_PEOPLE_BYTES} a people message may have",
            payload.len()
        )));
    }
    let m: ros::People =
        ros::decode(payload).map_err(|source| InputError::Cdr { topic, source })?;
    if m.people.len() > MAX_PEOPLE {
        return Err(invalid(format!(
            "{} people, more than the {MAX_PEOPLE} a message may hold",
            m.people.len()
        )));
    }
    let mut people = Vec::with_capacity(m.people.len());
    for (i, p) in m.people.iter().enumerate() {
        if p.name.len() > MAX_NAME {
            return Err(invalid(format!(
                "person {i}: a name of {} bytes (at most {MAX_NAME})",
                p.name.len()
            )));
        }
        let (q, v) = (p.position, p.velocity);
        if ![q.x, q.y, v.x, v.y].iter().all(|x| x.is_finite()) {
            return Err(invalid(format!(
                "person {i}: position ({}, {}) or velocity ({}, {}) is not finite",
                q.x, q.y, v.x, v.y
            )));
        }
        people.push(PersonSeen {
            position: Point2::new(q.x, q.y),
            velocity: nalgebra::Vector2::new(v.x, v.y),
        });
    }
    Ok(Input::People {
        stamp: m.header.stamp.seconds(),
        frame: m.header.frame_id,
        people,
    })
}

/// Decodes one message of `topic`. `encoding` is the Zenoh encoding of the sample as text.
pub fn decode(
    topic: Topic,
    payload: &[u8],
    encoding: &str,
    cmd_vel_type: CmdVelType,
) -> Result<Input, InputError> {
    let name = topic.name();
    if topic == Topic::RunEvent {
        return decode_run_event(payload, encoding).map(Input::RunEvent);
    }
    if !cdr_encoding_ok(encoding) {
        return Err(InputError::Encoding {
            topic: name,
            encoding: encoding.to_owned(),
        });
    }
    let cdr = |source| InputError::Cdr {
        topic: name,
        source,
    };
    match topic {
        Topic::Odometry => {
            let o: ros::Odometry = ros::decode(payload).map_err(cdr)?;
            Ok(Input::Odometry {
                stamp: o.header.stamp.seconds(),
                pose: geometry::planar(&o.pose.pose),
                frame: o.header.frame_id,
                child_frame: o.child_frame_id,
                v: o.twist.twist.linear.x,
                omega: o.twist.twist.angular.z,
            })
        }
        Topic::CmdVel | Topic::ControllerCmdVel => {
            let stamped = match cmd_vel_type {
                CmdVelType::Twist => false,
                CmdVelType::TwistStamped => true,
                CmdVelType::Auto => payload.len() != 52,
            };
            let stamp = if stamped {
                let t: ros::TwistStamped = ros::decode(payload).map_err(cdr)?;
                let s = t.header.stamp;
                (s != ros::Time::default()).then(|| s.seconds())
            } else {
                let _: ros::Twist = ros::decode(payload).map_err(cdr)?;
                None
            };
            Ok(if topic == Topic::ControllerCmdVel {
                Input::ControllerCommand { stamp }
            } else {
                Input::Command { stamp }
            })
        }
        Topic::Map | Topic::Costmap => {
            let g: ros::OccupancyGrid = ros::decode(payload).map_err(cdr)?;
            let geometry = GridGeometry {
                resolution: g.info.resolution as f64,
                width: g.info.width,
                height: g.info.height,
                origin: geometry::planar(&g.info.origin),
            };
            let grid = OccupancyGrid::new(geometry, g.data).map_err(|source| InputError::Grid {
                topic: name,
                source,
            })?;
            let frame = g.header.frame_id;
            if topic == Topic::Map {
                Ok(Input::Map { frame, grid })
            } else {
                Ok(Input::Costmap {
                    stamp: g.header.stamp.seconds(),
                    frame,
                    grid,
                })
            }
        }
        Topic::Goal => {
            let p: ros::PoseStamped = ros::decode(payload).map_err(cdr)?;
            let pose = geometry::planar(&p.pose);
            let (x, y) = (pose.translation.x, pose.translation.y);
            if !(x.is_finite() && y.is_finite()) {
                return Err(InputError::Invalid {
                    topic: name,
                    reason: format!("goal ({x}, {y}) is not finite"),
                });
            }
            Ok(Input::Goal {
                stamp: p.header.stamp.seconds(),
                frame: p.header.frame_id,
                pose,
            })
        }
        Topic::ComputeTime => {
            let f: ros::Float64 = ros::decode(payload).map_err(cdr)?;
            Ok(Input::ComputeTime(f.data))
        }
        Topic::Tf | Topic::TfStatic => {
            let m: ros::TFMessage = ros::decode(payload).map_err(cdr)?;
            let transforms = m
                .transforms
                .into_iter()
                .map(|t| StampedTransform {
                    stamp: t.header.stamp.seconds(),
                    transform: tf::from_ros(&t.transform),
                    parent: t.header.frame_id,
                    child: t.child_frame_id,
                })
                .collect();
            Ok(Input::Transforms {
                is_static: topic == Topic::TfStatic,
                transforms,
            })
        }
        Topic::PoseEstimate => {
            let p: ros::PoseWithCovarianceStamped = ros::decode(payload).map_err(cdr)?;
            Ok(Input::PoseEstimate {
                stamp: p.header.stamp.seconds(),
                pose: geometry::planar(&p.pose.pose),
                frame: p.header.frame_id,
            })
        }
        Topic::Scan => {
            let scan: ros::LaserScan = ros::decode(payload).map_err(cdr)?;
            Ok(Input::Scan {
                stamp: scan.header.stamp.seconds(),
                points: scan_points(&scan).map_err(|reason| InputError::Invalid {
                    topic: name,
                    reason,
                })?,
                frame: scan.header.frame_id,
            })
        }
        Topic::NavigateToPoseStatus | Topic::NavigateThroughPosesStatus => {
            let a: ros::GoalStatusArray = ros::decode(payload).map_err(cdr)?;
            let action = topic.action().unwrap_or(Nav2Action::NavigateToPose);
            Ok(Input::GoalStatuses {
                action,
                statuses: a.status_list,
            })
        }
        Topic::NavigateToPoseFeedback | Topic::NavigateThroughPosesFeedback => {
            let m: ros::NavigationFeedbackMessage = ros::decode(payload).map_err(cdr)?;
            let action = topic.action().unwrap_or(Nav2Action::NavigateToPose);
            Ok(Input::Feedback {
                action,
                goal: GoalId(m.goal_id),
                recoveries: m.feedback.number_of_recoveries,
                distance_remaining: m.feedback.distance_remaining,
                navigation_time: m.feedback.navigation_time.seconds(),
            })
        }
        Topic::Plan => {
            let p: ros::Path = ros::decode(payload).map_err(cdr)?;
            let last = p.poses.last();
            let frame = match last {
                Some(l) if !l.header.frame_id.is_empty() => l.header.frame_id.clone(),
                _ => p.header.frame_id,
            };
            Ok(Input::Plan {
                stamp: p.header.stamp.seconds(),
                frame,
                goal: last.map(|l| geometry::planar(&l.pose)),
            })
        }
        Topic::Contact => {
            // A Bool is one byte (padded to at most 8); a contacts message's header alone
            // is longer (17 bytes at least).
            if payload.len() <= 8 {
                let b: ros::Bool = ros::decode(payload).map_err(cdr)?;
                Ok(Input::Contact {
                    stamp: None,
                    touching: b.data,
                })
            } else {
                let c: ros::ContactsHead = ros::decode(payload).map_err(cdr)?;
                let s = c.header.stamp;
                Ok(Input::Contact {
                    stamp: (s != ros::Time::default()).then(|| s.seconds()),
                    touching: c.count > 0,
                })
            }
        }
        Topic::People => decode_people(payload),
        Topic::RunEvent => unreachable!("handled above"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_topics_index_is_its_place_in_all_and_its_name_is_its_own() {
        for (i, topic) in Topic::ALL.iter().enumerate() {
            assert_eq!(topic.index(), i, "{topic:?}");
        }
        let names: std::collections::BTreeSet<_> = Topic::ALL.iter().map(|t| t.name()).collect();
        assert_eq!(names.len(), Topic::ALL.len());
    }

    #[test]
    fn nav2_topics_resolve_and_decode() {
        let names = TopicNames::default();
        assert_eq!(
            names.resolve("bot1", Topic::NavigateToPoseStatus),
            "bot1/navigate_to_pose/_action/status"
        );
        assert_eq!(
            names.resolve("", Topic::NavigateThroughPosesFeedback),
            "navigate_through_poses/_action/feedback"
        );
        let rmw = KeyFormat::RmwZenoh { domain: 0 };
        assert_eq!(
            rmw.subscription(&names.resolve("bot1", Topic::NavigateToPoseFeedback)),
            "0/bot1/navigate_to_pose/_action/feedback/*/*"
        );

        let status = ros::GoalStatusArray {
            status_list: vec![ros::GoalStatus {
                goal_info: ros::GoalInfo {
                    goal_id: [9; 16],
                    stamp: ros::Time { sec: 4, nanosec: 0 },
                },
                status: ros::goal_status::EXECUTING,
            }],
        };
        let bytes = ros::encode(&status).unwrap();
        match decode(
            Topic::NavigateThroughPosesStatus,
            &bytes,
            "",
            CmdVelType::Auto,
        ) {
            Ok(Input::GoalStatuses { action, statuses }) => {
                assert_eq!(action, Nav2Action::NavigateThroughPoses);
                assert_eq!(statuses, status.status_list);
            }
            other => panic!("{other:?}"),
        }

        // A plan's goal is its last pose, in the pose's frame when it names one.
        let pose_at = |x: f64, frame: &str| ros::PoseStamped {
            header: ros::Header {
                stamp: ros::Time::default(),
                frame_id: frame.into(),
            },
            pose: ros::Pose {
                position: ros::Point { x, y: 1.0, z: 0.0 },
                orientation: ros::Quaternion::from_yaw(0.0),
            },
        };
        let path = ros::Path {
            header: ros::Header::at(3.0, "map"),
            poses: vec![pose_at(1.0, ""), pose_at(2.0, "odom")],
        };
        match decode(
            Topic::Plan,
            &ros::encode(&path).unwrap(),
            "",
            CmdVelType::Auto,
        ) {
            Ok(Input::Plan { stamp, frame, goal }) => {
                assert_eq!((stamp, frame.as_str()), (3.0, "odom"));
                assert_eq!(goal.map(|g| g.translation.x), Some(2.0));
            }
            other => panic!("{other:?}"),
        }

        // Contacts: a Bool, or the head of a contacts message.
        let b = ros::encode(&ros::Bool { data: true }).unwrap();
        assert!(matches!(
            decode(Topic::Contact, &b, "", CmdVelType::Auto),
            Ok(Input::Contact {
                touching: true,
                stamp: None
            })
        ));
        let none = ros::encode(&ros::ContactsHead {
            header: ros::Header::at(2.0, "base_link"),
            count: 0,
        })
        .unwrap();
        assert!(matches!(
            decode(Topic::Contact, &none, "", CmdVelType::Auto),
            Ok(Input::Contact {
                touching: false,
                stamp: Some(2.0)
            })
        ));
    }

    #[test]
    fn a_run_event_comes_as_json_or_as_a_ros_string() {
        let json = r#"{"event":"start","task":"map3/7"}"#;
        let as_json = decode(Topic::RunEvent, json.as_bytes(), "", CmdVelType::Auto).unwrap();
        let cdr = ros::encode(&ros::RosString { data: json.into() }).unwrap();
        let as_string = decode(Topic::RunEvent, &cdr, "", CmdVelType::Auto).unwrap();
        assert_eq!(as_json, as_string);
        assert!(matches!(as_string, Input::RunEvent(ref e) if e.task.as_deref() == Some("map3/7")));
        // A String that is not an event, and one beyond the bound, are refused.
        let bad = ros::encode(&ros::RosString {
            data: "hello".into(),
        })
        .unwrap();
        assert!(matches!(
            decode(Topic::RunEvent, &bad, "", CmdVelType::Auto),
            Err(InputError::Json { .. })
        ));
        let big = ros::encode(&ros::RosString {
            data: "x".repeat(fleet_proto::task::MAX_RUN_EVENT + 100),
        })
        .unwrap();
        assert!(matches!(
            decode(Topic::RunEvent, &big, "", CmdVelType::Auto),
            Err(InputError::Invalid { .. })
        ));
        // Truncated CDR is a CDR error, not a panic.
        assert!(matches!(
            decode(Topic::RunEvent, &cdr[..10], "", CmdVelType::Auto),
            Err(InputError::Cdr { .. })
        ));
    }

    #[test]
    fn topic_names_resolve_in_the_namespace_or_absolutely() {
        let mut names = TopicNames::default();
        assert_eq!(names.resolve("/bot1/", Topic::Odometry), "bot1/odom");
        assert_eq!(names.resolve("", Topic::Odometry), "odom");
        assert_eq!(
            names.resolve("a/b", Topic::ComputeTime),
            "a/b/local_planner/compute_time"
        );
        names.odom = "/localization/odom".into();
        assert_eq!(names.resolve("bot1", Topic::Odometry), "localization/odom");
        let rmw = KeyFormat::RmwZenoh { domain: 0 };
        assert_eq!(rmw.subscription("bot1/odom"), "0/bot1/odom/*/*");
        assert_eq!(KeyFormat::Bridge.subscription("bot1/odom"), "bot1/odom");
    }

    #[test]
    fn twist_or_twist_stamped_by_size() {
        let twist = ros::encode(&ros::Twist::default()).unwrap();
        assert_eq!(twist.len(), 52);
        assert_eq!(
            decode(Topic::CmdVel, &twist, "", CmdVelType::Auto).unwrap(),
            Input::Command { stamp: None }
        );
        let stamped = ros::TwistStamped {
            header: ros::Header {
                stamp: ros::Time {
                    sec: 5,
                    nanosec: 500_000_000,
                },
                frame_id: "base_link".into(),
            },
            twist: ros::Twist::default(),
        };
        let bytes = ros::encode(&stamped).unwrap();
        assert_eq!(
            decode(Topic::CmdVel, &bytes, "", CmdVelType::Auto).unwrap(),
            Input::Command { stamp: Some(5.5) }
        );
    }

    #[test]
    fn people_decode_within_their_bounds_and_are_refused_beyond() {
        use fleet_proto::bounds::{MAX_NAME, MAX_PEOPLE, MAX_PEOPLE_BYTES};
        let person = |name: &str, x: f64| ros::Person {
            name: name.into(),
            position: ros::Point { x, y: 2.0, z: 0.5 },
            velocity: ros::Point {
                x: 0.25,
                y: -0.5,
                z: 0.0,
            },
            reliability: 0.8,
            tagnames: vec!["id".into()],
            tags: vec!["4".into()],
        };
        let encode = |people: Vec<ros::Person>| {
            ros::encode(&ros::People {
                header: ros::Header::at(7.25, "odom"),
                people,
            })
            .unwrap()
        };
        let decode_people = |bytes: &[u8]| decode(Topic::People, bytes, "", CmdVelType::Auto);
        match decode_people(&encode(vec![person("a", 1.0); MAX_PEOPLE])) {
            Ok(Input::People {
                stamp,
                frame,
                people,
            }) => {
                assert_eq!(
                    (stamp, frame.as_str(), people.len()),
                    (7.25, "odom", MAX_PEOPLE)
                );
                assert_eq!(people[0].position, Point2::new(1.0, 2.0));
                assert_eq!(people[0].velocity, nalgebra::Vector2::new(0.25, -0.5));
            }
            other => panic!("{other:?}"),
        }
        let refused = |bytes: Vec<u8>, says: &str| match decode_people(&bytes) {
            Err(e) => assert!(e.to_string().contains(says), "{e}"),
            Ok(i) => panic!("{i:?} decoded"),
        };
        refused(encode(vec![person("a", 1.0); MAX_PEOPLE + 1]), "65 people");
        refused(
            encode(vec![person(&"n".repeat(MAX_NAME + 1), 1.0)]),
            "a name of 257 bytes",
        );
        refused(
            encode(vec![person("a", 1.0), person("b", f64::NAN)]),
            "person 1",
        );
        // Beyond the size bound, refused before it is decoded (tags alone make it big).
        let mut big = person("a", 1.0);
        big.tags = vec!["t".repeat(1024); MAX_PEOPLE_BYTES / 1024];
        big.tagnames = big.tags.clone();
        refused(encode(vec![big]), "more than the 262144");
    }

    #[test]
    fn bad_payloads_are_errors() {
        let twist = ros::encode(&ros::Twist::default()).unwrap();
        let e = decode(Topic::Odometry, &twist, "", CmdVelType::Auto).unwrap_err();
        assert!(e.to_string().starts_with("odom: malformed CDR"), "{e}");
        let e = decode(Topic::CmdVel, &twist, "application/json", CmdVelType::Auto).unwrap_err();
        assert!(matches!(e, InputError::Encoding { .. }), "{e}");
        let grid = ros::OccupancyGrid {
            info: ros::MapMetaData {
                resolution: 0.05,
                width: 10,
                height: 10,
                ..Default::default()
            },
            data: vec![0; 99],
            ..Default::default()
        };
        let e = decode(
            Topic::Map,
            &ros::encode(&grid).unwrap(),
            "",
            CmdVelType::Auto,
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "map: bad grid: grid of 10 x 10 cells has 99 values"
        );
        let e = decode(
            Topic::RunEvent,
            b"{\"event\": 3}",
            "application/json",
            CmdVelType::Auto,
        )
        .unwrap_err();
        assert!(matches!(e, InputError::Json { .. }), "{e}");
        let e = decode(
            Topic::RunEvent,
            br#"{"event": "end", "outcome": "exploded"}"#,
            "application/json",
            CmdVelType::Auto,
        )
        .unwrap_err();
        assert!(matches!(e, InputError::Json { .. }), "{e}");
    }

    #[test]
    fn run_event_and_goal_decode() {
        let e = decode(
            Topic::RunEvent,
            br#"{"event": "end", "outcome": "collided"}"#,
            "application/json",
            CmdVelType::Auto,
        )
        .unwrap();
        assert_eq!(
            e,
            Input::RunEvent(RunEvent {
                event: "end".into(),
                outcome: Some(fleet_proto::report::Outcome::Collided),
                ..RunEvent::default()
            })
        );
        // A start event with its task, seed and labels; an oversized one is refused.
        let start = decode(
            Topic::RunEvent,
            br#"{"event": "start", "task": "office02/1", "seed": 7, "labels": {"stack": "humble"}}"#,
            "application/json",
            CmdVelType::Auto,
        )
        .unwrap();
        let Input::RunEvent(start) = start else {
            panic!("{start:?}")
        };
        assert_eq!(
            (
                start.task.as_deref(),
                start.seed,
                start.labels["stack"].as_str()
            ),
            (Some("office02/1"), Some(7), "humble")
        );
        let huge = format!(
            r#"{{"event": "start", "task": "{}"}}"#,
            "x".repeat(fleet_proto::task::MAX_RUN_EVENT)
        );
        assert!(matches!(
            decode(
                Topic::RunEvent,
                huge.as_bytes(),
                "application/json",
                CmdVelType::Auto
            ),
            Err(InputError::Invalid { .. })
        ));
        assert!(decode(
            Topic::RunEvent,
            br#"{"event": "start", "seed": -1}"#,
            "application/json",
            CmdVelType::Auto
        )
        .is_err());
        let goal = ros::PoseStamped {
            header: ros::Header {
                stamp: ros::Time { sec: 3, nanosec: 0 },
                frame_id: "map".into(),
            },
            pose: ros::Pose {
                position: ros::Point {
                    x: 1.0,
                    y: 2.0,
                    z: 0.0,
                },
                orientation: ros::Quaternion::from_yaw(0.5),
            },
        };
        match decode(
            Topic::Goal,
            &ros::encode(&goal).unwrap(),
            "",
            CmdVelType::Auto,
        )
        .unwrap()
        {
            Input::Goal { stamp, frame, pose } => {
                assert_eq!(stamp, 3.0);
                assert_eq!(frame, "map");
                assert_eq!((pose.translation.x, pose.translation.y), (1.0, 2.0));
                assert!((geometry::yaw(&pose) - 0.5).abs() < 1e-12);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn tf_scan_pose_and_costmap_decode() {
        let m = ros::TFMessage {
            transforms: vec![ros::TransformStamped {
                header: ros::Header::at(2.5, "/map"),
                child_frame_id: "robot1/odom".into(),
                transform: ros::Transform {
                    translation: ros::Vector3 {
                        x: 1.0,
                        y: 2.0,
                        z: 0.0,
                    },
                    rotation: ros::Quaternion::from_yaw(0.25),
                },
            }],
        };
        let bytes = ros::encode(&m).unwrap();
        match decode(Topic::TfStatic, &bytes, "", CmdVelType::Auto).unwrap() {
            Input::Transforms {
                is_static,
                transforms,
            } => {
                assert!(is_static);
                let t = &transforms[0];
                assert_eq!(
                    (t.parent.as_str(), t.child.as_str(), t.stamp),
                    ("/map", "robot1/odom", 2.5)
                );
                assert_eq!(t.transform.translation.x, 1.0);
                let yaw = geometry::yaw_of(&t.transform.rotation);
                assert!((yaw - 0.25).abs() < 1e-12);
            }
            other => panic!("{other:?}"),
        }

        // Beams every 90° from -90°: 1 m, infinity, 0.05 m (below range_min), 2 m at 180°, NaN.
        let scan = ros::LaserScan {
            header: ros::Header::at(3.0, "base_scan"),
            angle_min: -std::f32::consts::FRAC_PI_2,
            angle_max: std::f32::consts::PI,
            angle_increment: std::f32::consts::FRAC_PI_2,
            range_min: 0.1,
            range_max: 12.0,
            ranges: vec![1.0, f32::INFINITY, 0.05, 2.0, f32::NAN],
            ..Default::default()
        };
        match decode(
            Topic::Scan,
            &ros::encode(&scan).unwrap(),
            "",
            CmdVelType::Auto,
        )
        .unwrap()
        {
            Input::Scan {
                stamp,
                frame,
                points,
            } => {
                assert_eq!((stamp, frame.as_str()), (3.0, "base_scan"));
                assert_eq!(points.len(), 2);
                assert!(
                    (points[0] - Point2::new(0.0, -1.0)).norm() < 1e-6,
                    "{points:?}"
                );
                assert!(
                    (points[1] - Point2::new(-2.0, 0.0)).norm() < 1e-6,
                    "{points:?}"
                );
            }
            other => panic!("{other:?}"),
        }
        let bad = ros::LaserScan {
            angle_increment: f32::NAN,
            ..scan
        };
        let e = decode(
            Topic::Scan,
            &ros::encode(&bad).unwrap(),
            "",
            CmdVelType::Auto,
        )
        .unwrap_err();
        assert!(e.to_string().starts_with("scan: scan angles"), "{e}");

        let estimate = ros::PoseWithCovarianceStamped {
            header: ros::Header::at(4.0, "map"),
            pose: ros::PoseWithCovariance {
                pose: ros::Pose {
                    position: ros::Point {
                        x: 1.5,
                        y: -1.0,
                        z: 0.0,
                    },
                    orientation: ros::Quaternion::from_yaw(-1.0),
                },
                covariance: [0.0; 36],
            },
        };
        match decode(
            Topic::PoseEstimate,
            &ros::encode(&estimate).unwrap(),
            "",
            CmdVelType::Auto,
        )
        .unwrap()
        {
            Input::PoseEstimate { stamp, frame, pose } => {
                assert_eq!((stamp, frame.as_str()), (4.0, "map"));
                assert_eq!((pose.translation.x, pose.translation.y), (1.5, -1.0));
                assert!((geometry::yaw(&pose) + 1.0).abs() < 1e-12);
            }
            other => panic!("{other:?}"),
        }

        let costmap = ros::OccupancyGrid {
            header: ros::Header::at(5.0, "odom"),
            info: ros::MapMetaData {
                resolution: 0.05,
                width: 2,
                height: 1,
                ..Default::default()
            },
            data: vec![0, 100],
        };
        match decode(
            Topic::Costmap,
            &ros::encode(&costmap).unwrap(),
            "",
            CmdVelType::Auto,
        )
        .unwrap()
        {
            Input::Costmap { stamp, frame, grid } => {
                assert_eq!((stamp, frame.as_str()), (5.0, "odom"));
                assert_eq!(grid.data, vec![0, 100]);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn key_format_kinds_by_name() {
        for name in KeyFormatKind::NAMES {
            let kind: KeyFormatKind = name.parse().unwrap();
            assert_eq!(kind.name(), name);
        }
        assert_eq!(KeyFormatKind::Bridge.format(3), KeyFormat::Bridge);
        assert_eq!(
            KeyFormatKind::RmwZenoh.format(3),
            KeyFormat::RmwZenoh { domain: 3 }
        );
        assert!("zenoh".parse::<KeyFormatKind>().is_err());
    }
}
