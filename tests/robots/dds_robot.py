#!/usr/bin/env python3
"""A ROS 2 robot on DDS, without ROS: nav2 as zenoh-bridge-ros2dds sees it.

It speaks only DDS (Cyclone DDS through the `cyclonedds` package), with the topic names, type
names, QoS and discovery of a ROS 2 Jazzy node, so that a real zenoh-bridge-ros2dds routes it
as it routes nav2:

- a node (`/bot/nav2_test_robot`) announced on `ros_discovery_info`, since the bridge routes
  only the writers that a node announces;
- `rt/bot/map` (nav_msgs/OccupancyGrid) and `rt/bot/tf_static`, transient-local, written once
  before anyone listens;
- `rt/bot/odom` and `rt/bot/tf` at 20 Hz: odometry in a frame that drifts from the map's, and a
  localization (`map -> odom`, post-dated by 0.1 s as AMCL does) that undoes the drift;
- `rt/bot/cmd_vel_nav` (the controller's commands, one per planner call) and `rt/bot/cmd_vel`
  (the velocity smoother's), as nav2 on Jazzy publishes them;
- the `navigate_to_pose` action server of bt_navigator: its status array (transient-local,
  every goal it remembers) and its feedback at 10 Hz, plus the readers and writers of its three
  services, without which the bridge does not route the action. Goals come through the action
  as nav2_simple_commander sends them on the robot: nothing is published on `goal_pose`;
- an episodic simulator: the clock restarts between episodes and the robot respawns.

Episode 1 drives past a wall closer than the robot's radius and nav2 reports SUCCEEDED, with
one recovery in its feedback; episode 2 (clock restarted) is ABORTED half way.

At the end it writes the ground truth as JSON (`--truth`): the map's cells and, per goal, its
id, nav2's final status, the recoveries, and the true map-frame pose and odometry velocities at
each controller command, from which a test computes the metrics on its own.
"""

import argparse
import json
import math
import sys
import time
import uuid
from dataclasses import dataclass, field

from cyclonedds.core import Qos, Policy
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float32, float64, int8, int16, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

# ---- The ROS 2 messages, laid out as their .msg files (type names as rmw_cyclonedds_cpp) ----


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Duration(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: sequence[TransformStamped] = field(default_factory=list)


@dataclass
class MapMetaData(IdlStruct, typename="nav_msgs::msg::dds_::MapMetaData_"):
    map_load_time: Time = field(default_factory=Time)
    resolution: float32 = 0.0
    width: uint32 = 0
    height: uint32 = 0
    origin: Pose = field(default_factory=Pose)


@dataclass
class OccupancyGrid(IdlStruct, typename="nav_msgs::msg::dds_::OccupancyGrid_"):
    header: Header = field(default_factory=Header)
    info: MapMetaData = field(default_factory=MapMetaData)
    data: sequence[int8] = field(default_factory=list)


@dataclass
class UUID(IdlStruct, typename="unique_identifier_msgs::msg::dds_::UUID_"):
    uuid: array[uint8, 16] = field(default_factory=lambda: [0] * 16)


@dataclass
class GoalInfo(IdlStruct, typename="action_msgs::msg::dds_::GoalInfo_"):
    goal_id: UUID = field(default_factory=UUID)
    stamp: Time = field(default_factory=Time)


@dataclass
class GoalStatus(IdlStruct, typename="action_msgs::msg::dds_::GoalStatus_"):
    goal_info: GoalInfo = field(default_factory=GoalInfo)
    status: int8 = 0


@dataclass
class GoalStatusArray(IdlStruct, typename="action_msgs::msg::dds_::GoalStatusArray_"):
    status_list: sequence[GoalStatus] = field(default_factory=list)


@dataclass
class NavigateToPoseFeedback(IdlStruct, typename="nav2_msgs::action::dds_::NavigateToPose_Feedback_"):
    current_pose: PoseStamped = field(default_factory=PoseStamped)
    navigation_time: Duration = field(default_factory=Duration)
    estimated_time_remaining: Duration = field(default_factory=Duration)
    number_of_recoveries: int16 = 0
    distance_remaining: float32 = 0.0


@dataclass
class NavigateToPoseFeedbackMessage(
    IdlStruct, typename="nav2_msgs::action::dds_::NavigateToPose_FeedbackMessage_"
):
    goal_id: UUID = field(default_factory=UUID)
    feedback: NavigateToPoseFeedback = field(default_factory=NavigateToPoseFeedback)


@dataclass
class Path(IdlStruct, typename="nav_msgs::msg::dds_::Path_"):
    header: Header = field(default_factory=Header)
    poses: sequence[PoseStamped] = field(default_factory=list)


# The action's three services. This robot never serves them (its goals come from a commander
# on the robot), but the bridge routes an action server only once it has seen all of them.
def _service_type(name):
    @dataclass
    class Message(IdlStruct, typename=name):
        unused: uint8 = 0

    return Message


SEND_GOAL_REQUEST = _service_type("nav2_msgs::action::dds_::NavigateToPose_SendGoal_Request_")
SEND_GOAL_RESPONSE = _service_type("nav2_msgs::action::dds_::NavigateToPose_SendGoal_Response_")
CANCEL_REQUEST = _service_type("action_msgs::srv::dds_::CancelGoal_Request_")
CANCEL_RESPONSE = _service_type("action_msgs::srv::dds_::CancelGoal_Response_")
RESULT_REQUEST = _service_type("nav2_msgs::action::dds_::NavigateToPose_GetResult_Request_")
RESULT_RESPONSE = _service_type("nav2_msgs::action::dds_::NavigateToPose_GetResult_Response_")


# rmw_dds_common's discovery messages, Iron and later (16-byte GIDs).
@dataclass
class Gid(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):
    data: array[uint8, 16] = field(default_factory=lambda: [0] * 16)


@dataclass
class NodeEntitiesInfo(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    node_namespace: str = ""
    node_name: str = ""
    reader_gid_seq: sequence[Gid] = field(default_factory=list)
    writer_gid_seq: sequence[Gid] = field(default_factory=list)


@dataclass
class ParticipantEntitiesInfo(
    IdlStruct, typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"
):
    gid: Gid = field(default_factory=Gid)
    node_entities_info_seq: sequence[NodeEntitiesInfo] = field(default_factory=list)


# action_msgs/msg/GoalStatus
ACCEPTED, EXECUTING, SUCCEEDED, ABORTED = 1, 2, 4, 6

# ---- QoS as rclcpp sets it ----

RELIABLE = Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100))
LATCHED = Qos(RELIABLE, Policy.Durability.TransientLocal, Policy.History.KeepLast(1))
SENSOR = Qos(RELIABLE, Policy.Durability.Volatile, Policy.History.KeepLast(10))
TF_STATIC = Qos(RELIABLE, Policy.Durability.TransientLocal, Policy.History.KeepLast(100))

# ---- Geometry of poses (x, y, yaw) ----


def compose(a, b):
    ax, ay, at = a
    bx, by, bt = b
    c, s = math.cos(at), math.sin(at)
    return (ax + c * bx - s * by, ay + s * bx + c * by, at + bt)


def inverse(a):
    x, y, t = a
    c, s = math.cos(t), math.sin(t)
    return (-(c * x + s * y), s * x - c * y, -t)


def stamp(t):
    """A ROS time from seconds, whole nanoseconds (as rclcpp's Time does)."""
    ns = round(t * 1e9)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def seconds(t):
    """Seconds of a stamp, as the agent reads it."""
    return t.sec + t.nanosec * 1e-9


def ros_pose(p):
    x, y, t = p
    return Pose(
        position=Point(x=x, y=y, z=0.0),
        orientation=Quaternion(x=0.0, y=0.0, z=math.sin(t / 2), w=math.cos(t / 2)),
    )


def transform(parent, child, t, p):
    x, y, th = p
    return TransformStamped(
        header=Header(stamp=stamp(t), frame_id=parent),
        child_frame_id=child,
        transform=Transform(
            translation=Vector3(x=x, y=y, z=0.0),
            rotation=Quaternion(x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2)),
        ),
    )


# ---- The world: 20 m x 8 m of 0.05 m cells, a wall along the bottom row and a pillar ----

RESOLUTION = 0.05
WIDTH, HEIGHT = 400, 160
ORIGIN = (-1.0, -2.0)


def occupied(i, j):
    x = ORIGIN[0] + (i + 0.5) * RESOLUTION
    y = ORIGIN[1] + (j + 0.5) * RESOLUTION
    return j == 0 or (7.0 <= x <= 7.5 and 0.45 <= y <= 1.0)


def map_cells():
    return [100 if occupied(i, j) else 0 for j in range(HEIGHT) for i in range(WIDTH)]


DT = 0.05  # the odometry's and the controller's period, seconds (20 Hz)


class Robot:
    def __init__(self, domain, ns):
        self.ns = ns
        self.dp = DomainParticipant(domain)
        self.readers = []
        self.writers = []

        def writer(name, typ, qos):
            w = DataWriter(self.dp, Topic(self.dp, name, typ), qos=qos)
            self.writers.append(w)
            return w

        def reader(name, typ, qos):
            r = DataReader(self.dp, Topic(self.dp, name, typ), qos=qos)
            self.readers.append(r)
            return r

        t = f"rt/{ns}"
        self.map = writer(f"{t}/map", OccupancyGrid, LATCHED)
        self.tf_static = writer(f"{t}/tf_static", TFMessage, TF_STATIC)
        self.tf = writer(f"{t}/tf", TFMessage, Qos(RELIABLE, Policy.History.KeepLast(100)))
        self.odom = writer(f"{t}/odom", Odometry, SENSOR)
        self.cmd_vel_nav = writer(f"{t}/cmd_vel_nav", Twist, SENSOR)
        self.cmd_vel = writer(f"{t}/cmd_vel", Twist, SENSOR)
        self.plan = writer(f"{t}/plan", Path, SENSOR)
        action = f"{ns}/navigate_to_pose/_action"
        self.status = writer(f"rt/{action}/status", GoalStatusArray, LATCHED)
        self.feedback = writer(f"rt/{action}/feedback", NavigateToPoseFeedbackMessage, SENSOR)
        services = [
            ("send_goal", SEND_GOAL_REQUEST, SEND_GOAL_RESPONSE),
            ("cancel_goal", CANCEL_REQUEST, CANCEL_RESPONSE),
            ("get_result", RESULT_REQUEST, RESULT_RESPONSE),
        ]
        service_qos = Qos(RELIABLE, Policy.Durability.Volatile, Policy.History.KeepLast(10))
        for name, request, response in services:
            reader(f"rq/{action}/{name}Request", request, service_qos)
            writer(f"rr/{action}/{name}Reply", response, service_qos)

        # The node, as rmw announces it: the bridge routes only what a node owns.
        info = ParticipantEntitiesInfo(
            gid=Gid(data=list(self.dp.guid.bytes)),
            node_entities_info_seq=[
                NodeEntitiesInfo(
                    node_namespace=f"/{ns}",
                    node_name="nav2_test_robot",
                    reader_gid_seq=[Gid(data=list(r.guid.bytes)) for r in self.readers],
                    writer_gid_seq=[Gid(data=list(w.guid.bytes)) for w in self.writers],
                )
            ],
        )
        discovery = DataWriter(
            self.dp,
            Topic(self.dp, "ros_discovery_info", ParticipantEntitiesInfo),
            qos=Qos(RELIABLE, Policy.Durability.TransientLocal, Policy.History.KeepLast(1)),
        )
        discovery.write(info)
        self.discovery = discovery

        # The episode's state.
        self.t = 0.0
        self.t0 = 0.0
        self.spawn = (0.0, 0.0, 0.0)
        self.drift = (0.0, 0.0, 0.0)
        self.truth = (0.0, 0.0, 0.0)
        self.next_localization = 0.0
        self.goals = []  # GoalStatus, every goal remembered
        self.current = None
        self.recoveries = 0
        self.next_feedback = 0.0
        self.runs = []  # the truth of each goal

    def wait_matched(self, timeout):
        """Until the bridge reads every topic of ours (its routes exist), or `timeout`."""
        deadline = time.monotonic() + timeout
        topics = [self.map, self.tf_static, self.tf, self.odom, self.cmd_vel_nav, self.cmd_vel, self.status]
        while time.monotonic() < deadline:
            if all(w.get_publication_matched_status().current_count > 0 for w in topics):
                return True
            time.sleep(0.05)
        return False

    def publish_latched(self):
        cells = map_cells()
        self.map.write(
            OccupancyGrid(
                header=Header(stamp=stamp(0.0), frame_id="map"),
                info=MapMetaData(
                    map_load_time=stamp(0.0),
                    resolution=RESOLUTION,
                    width=WIDTH,
                    height=HEIGHT,
                    origin=ros_pose((ORIGIN[0], ORIGIN[1], 0.0)),
                ),
                data=cells,
            )
        )
        # The laser's and the body's mounts (static: nav2's robot_state_publisher).
        self.tf_static.write(
            TFMessage(
                transforms=[
                    transform("base_footprint", "base_link", 0.0, (0.0, 0.0, 0.0)),
                    transform("base_link", "base_scan", 0.0, (0.15, 0.0, 0.1)),
                ]
            )
        )

    def map_to_odom(self, t):
        s = t - self.t0
        return compose(self.spawn, (self.drift[0] * s, self.drift[1] * s, self.drift[2] * s))

    def respawn(self, t0, spawn, drift):
        self.t = t0
        self.t0 = t0
        self.spawn = spawn
        self.truth = spawn
        self.drift = drift
        self.next_localization = t0

    def publish_status(self):
        self.status.write(GoalStatusArray(status_list=list(self.goals)))

    def send_goal(self, target):
        n = len(self.goals) + 1
        goal_id = [0xB0] + [n] * 15
        self.goals.append(
            GoalStatus(goal_info=GoalInfo(goal_id=UUID(uuid=goal_id), stamp=stamp(self.t)), status=ACCEPTED)
        )
        self.publish_status()
        self.current = len(self.goals) - 1
        self.goals[self.current].status = EXECUTING
        self.publish_status()
        self.recoveries = 0
        self.next_feedback = self.t
        self.target = target
        self.runs.append(
            {
                "goal_id": str(uuid.UUID(bytes=bytes(goal_id))),
                "started_at": seconds(stamp(self.t)),
                "records": [],
            }
        )
        x, y, _ = self.truth
        n = max(1, math.ceil(math.hypot(target[0] - x, target[1] - y) / 0.05))
        poses = [
            PoseStamped(
                header=Header(stamp=stamp(self.t), frame_id="map"),
                pose=ros_pose((x + (target[0] - x) * k / n, y + (target[1] - y) * k / n, 0.0)),
            )
            for k in range(n + 1)
        ]
        self.plan.write(Path(header=Header(stamp=stamp(self.t), frame_id="map"), poses=poses))

    def finish(self, status):
        self.goals[self.current].status = status
        self.runs[-1]["status"] = status
        self.runs[-1]["recoveries"] = self.recoveries
        self.current = None
        self.publish_status()

    def publish_feedback(self):
        if self.current is None or self.t + 1e-9 < self.next_feedback:
            return
        self.next_feedback += 0.1
        goal = self.goals[self.current]
        elapsed = self.t - seconds(goal.goal_info.stamp)
        x, y, _ = self.truth
        self.feedback.write(
            NavigateToPoseFeedbackMessage(
                goal_id=goal.goal_info.goal_id,
                feedback=NavigateToPoseFeedback(
                    current_pose=PoseStamped(header=Header(stamp=stamp(self.t), frame_id="map"), pose=ros_pose(self.truth)),
                    navigation_time=Duration(sec=int(elapsed), nanosec=int((elapsed % 1) * 1e9)),
                    number_of_recoveries=self.recoveries,
                    distance_remaining=math.hypot(self.target[0] - x, self.target[1] - y),
                ),
            )
        )

    def step(self, v, omega):
        """One 20 Hz period, paced in real time: localization and TF, odometry, then (half a
        period later, so that the two routes cannot overtake each other) the controller's
        command, one planner call."""
        t = self.t
        while self.next_localization <= t + 1e-9:
            first = self.next_localization == self.t0
            at = self.t0 if first else self.next_localization + 0.1
            self.tf.write(TFMessage(transforms=[transform("map", "odom", at, self.map_to_odom(at))]))
            if first:
                self.tf.write(TFMessage(transforms=[transform("map", "odom", t + 0.1, self.map_to_odom(t + 0.1))]))
            self.next_localization += 0.05
        odom_pose = compose(inverse(self.map_to_odom(t)), self.truth)
        self.tf.write(TFMessage(transforms=[transform("odom", "base_footprint", t, odom_pose)]))
        twist = Twist(linear=Vector3(x=v), angular=Vector3(z=omega))
        self.odom.write(
            Odometry(
                header=Header(stamp=stamp(t), frame_id="odom"),
                child_frame_id="base_footprint",
                pose=PoseWithCovariance(pose=ros_pose(odom_pose)),
                twist=TwistWithCovariance(twist=twist),
            )
        )
        self.publish_feedback()
        time.sleep(DT / 2)
        self.cmd_vel_nav.write(twist)
        if self.current is not None:
            x, y, th = self.truth
            self.runs[-1]["records"].append([seconds(stamp(t)), x, y, th, v, omega])
        time.sleep(0.005)
        self.cmd_vel.write(twist)
        time.sleep(max(0.0, DT / 2 - 0.005))
        # The motion, exact for a unicycle at constant (v, omega) over the period.
        x, y, th = self.truth
        if abs(omega) < 1e-12:
            self.truth = (x + v * DT * math.cos(th), y + v * DT * math.sin(th), th)
        else:
            r = v / omega
            self.truth = (
                x + r * (math.sin(th + omega * DT) - math.sin(th)),
                y - r * (math.cos(th + omega * DT) - math.cos(th)),
                th + omega * DT,
            )
        self.t = round((t + DT) * 1e9) / 1e9

    def idle(self, periods):
        for _ in range(periods):
            self.step(0.0, 0.0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", type=int, required=True, help="DDS domain id")
    ap.add_argument("--namespace", default="bot", help="the robot's ROS namespace")
    ap.add_argument("--truth", required=True, help="where to write the ground truth (JSON)")
    ap.add_argument("--match-timeout", type=float, default=60.0, help="seconds to wait for the bridge")
    args = ap.parse_args()

    robot = Robot(args.domain, args.namespace)
    robot.publish_latched()
    if not robot.wait_matched(args.match_timeout):
        print("the bridge never read this robot's topics", file=sys.stderr)
        return 2
    # The bridge's routes reach the agent a little after they match.
    time.sleep(1.0)

    # Episode 1, the simulator's clock from 40 s: along the wall 0.2 m from it (closer than
    # the robot's radius), then around the pillar; nav2 reports SUCCEEDED, one recovery.
    robot.respawn(40.0, (0.5, -1.78, 0.0), (0.002, -0.001, 0.0005))
    robot.idle(10)
    robot.send_goal((6.0, 0.0))
    for k in range(60):
        if k == 30:
            robot.recoveries = 1
        robot.step(0.5, 0.0 if k < 40 else 0.3)
    robot.finish(SUCCEEDED)
    robot.idle(10)

    # Episode 2: the simulator restarts, the clock from 0 s; the goal is ABORTED half way.
    robot.respawn(0.0, (2.0, 2.0, 1.0), (-0.001, 0.002, -0.0003))
    robot.idle(10)
    robot.send_goal((4.0, 5.0))
    for _ in range(30):
        robot.step(0.4, -0.1)
    robot.finish(ABORTED)
    robot.idle(20)

    truth = {
        "map": {
            "resolution": RESOLUTION,
            "width": WIDTH,
            "height": HEIGHT,
            "origin": list(ORIGIN),
            "data": map_cells(),
        },
        "runs": robot.runs,
    }
    with open(args.truth, "w") as f:
        json.dump(truth, f)
    # Stay up a moment: the agent reads the last messages through the bridge.
    time.sleep(1.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
