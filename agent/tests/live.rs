//! The live agent over real Zenoh sessions on loopback (multicast scouting off, one port per
//! test): a scripted test robot publishes CDR topics as `zenoh-bridge-ros2dds` would, and an
//! aggregator-like client reads what the agent publishes.

use std::sync::Arc;
use std::time::Duration;

use fleet_agent::live::AgentOptions;
use fleet_core::distance::DistanceField;
use fleet_core::geometry::{self, Point2};
use fleet_core::metrics::Record;
use fleet_core::runs::TrackerConfig;
use fleet_core::topics::KeyFormat;
use fleet_proto::report::{Ack, Outcome, RunReport};
use fleet_proto::ros;
use zenoh::Session;

mod common;
use common::{fleet, matched, next_report, offline, session, wait_status, Agent, Fleet};

/// The test map: 20 m x 10 m of 0.1 m cells, a wall along the bottom row (y = 0.05).
fn grid_msg() -> ros::OccupancyGrid {
    common::map_msg(200, 100, |_, row| row == 0)
}

/// The same map as the agent will build it, for the offline expectation.
fn field() -> DistanceField {
    common::map_field(&grid_msg())
}

/// A test robot behind a bridge: publishes its topics under `<ns>/`.
struct TestRobot {
    session: Session,
    ns: String,
    /// The records the agent should form, worked out on this side.
    expected: Vec<Record>,
    pose: (f64, f64, f64),
    v: f64,
    t: f64,
    compute_time: Option<f64>,
    /// The goal of the run the agent should see as active (`None` once the rules of the
    /// interface say it ended: within 0.3 m of the goal, or closer than 0.25 m to a wall).
    goal: Option<(f64, f64)>,
    field: DistanceField,
}

impl TestRobot {
    fn new(session: Session, ns: &str) -> TestRobot {
        TestRobot {
            session,
            ns: ns.to_owned(),
            expected: Vec::new(),
            pose: (0.0, 0.0, 0.0),
            v: 0.0,
            t: 1000.0,
            compute_time: None,
            goal: None,
            field: field(),
        }
    }

    async fn put(&self, topic: &str, bytes: Vec<u8>) {
        common::put(&self.session, format!("{}/{topic}", self.ns), bytes).await;
    }

    async fn map(&self) {
        self.put("map", ros::encode(&grid_msg()).unwrap()).await;
    }

    async fn goal(&mut self, x: f64, y: f64) {
        self.goal = Some((x, y));
        let msg = ros::PoseStamped {
            header: ros::Header {
                stamp: ros::Time::from_seconds(self.t),
                frame_id: "map".into(),
            },
            pose: ros::Pose {
                position: ros::Point { x, y, z: 0.0 },
                orientation: ros::Quaternion::from_yaw(0.0),
            },
        };
        self.put("goal_pose", ros::encode(&msg).unwrap()).await;
    }

    async fn odom(&mut self, x: f64, y: f64, theta: f64, v: f64, dt: f64) {
        self.t += dt;
        self.pose = (x, y, theta);
        self.v = v;
        if let Some((gx, gy)) = self.goal {
            let d = self.field.sample(Point2::new(x, y)).unwrap();
            // A contact beyond the map's tolerance: half a 0.1 m cell's diagonal.
            let contact = d < 0.25 - 0.1 * std::f64::consts::FRAC_1_SQRT_2;
            if (x - gx).hypot(y - gy) <= 0.3 || contact {
                self.goal = None;
            }
        }
        let mut cov = [0.0; 36];
        cov[0] = 0.01;
        let mut msg = ros::Odometry::planar(ros::Header::at(self.t, "map"), x, y, theta, v, 0.1);
        msg.pose.covariance = cov;
        msg.twist.covariance = cov;
        self.put("odom", ros::encode(&msg).unwrap()).await;
    }

    async fn compute_time(&mut self, c: f64) {
        self.compute_time = Some(c);
        self.put(
            "local_planner/compute_time",
            ros::encode(&ros::Float64 { data: c }).unwrap(),
        )
        .await;
    }

    /// One planner call; a record of the run if a run is active.
    async fn cmd(&mut self, field: &DistanceField) {
        let msg = ros::Twist {
            linear: ros::Vector3 {
                x: self.v,
                y: 0.0,
                z: 0.0,
            },
            angular: ros::Vector3::default(),
        };
        self.put("cmd_vel", ros::encode(&msg).unwrap()).await;
        let (x, y, theta) = self.pose;
        let c = self.compute_time.take();
        if self.goal.is_some() {
            // The heading as it comes back from the wire's quaternion.
            let theta = geometry::yaw(&geometry::planar(&ros::Pose {
                orientation: ros::Quaternion::from_yaw(theta),
                ..Default::default()
            }));
            // The stamp as the wire carries it, in whole nanoseconds.
            let t = ros::Time::from_seconds(self.t).seconds();
            self.expected.push(Record {
                people: Vec::new(),
                t,
                x,
                y,
                theta,
                v: self.v,
                omega: 0.1,
                d: field.sample(Point2::new(x, y)),
                c,
            });
        }
    }

    /// Drives in a straight line along x from `from` to `to` at `v`, odometry at 50 Hz and a
    /// command (with its compute time) every 2nd odometry (25 Hz).
    async fn drive(
        &mut self,
        field: &DistanceField,
        from: f64,
        to: f64,
        y: f64,
        v: f64,
        steps: usize,
    ) {
        for k in 1..=steps {
            let x = from + (to - from) * k as f64 / steps as f64;
            self.odom(x, y, 0.0, v, 0.02).await;
            if k % 2 == 0 {
                self.compute_time(0.001 * (k % 7) as f64 + 0.002).await;
                self.cmd(field).await;
            }
        }
    }
}

fn options(spool: &std::path::Path, robot: &str) -> AgentOptions {
    let mut tracker = TrackerConfig::new(robot, "dwa");
    tracker.map = Some("test_corridor".into());
    tracker.run_timeout = 30.0;
    common::options(tracker, spool, robot)
}

async fn start_agent(fleet: &Fleet, o: AgentOptions) -> Agent {
    let robot = o.tracker.robot.clone();
    let agent = Agent::spawn(fleet, o).await;
    // The token is declared once every subscription is in place.
    wait_alive(&fleet.client, &robot).await;
    agent
}

async fn wait_alive(client: &Session, robot: &str) {
    let key = format!("fleet/robots/{robot}/alive");
    for _ in 0..200 {
        let replies = client.liveliness().get(&key).await.unwrap();
        if replies.recv_async().await.is_ok() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    panic!("agent {robot} never came up");
}

/// Waits until the agent says its distance field is ready.
async fn wait_map(fleet: &Fleet) {
    wait_status(fleet, |s| s.has_map).await;
}

/// A robot's session, once the agent's subscription on `key` matches it (puts made before
/// that would be lost).
async fn robot_session(fleet: &Fleet, key: &str) -> Session {
    let s = session(None, &[fleet.port]).await;
    assert!(matched(&s, key, 400).await, "no subscriber on {key}");
    s
}

/// What most of these tests start from: a fleet, an agent for `robot` (its options from
/// [`options`], changed by `adjust`), a test robot whose map the agent has, the map's
/// distance field (for the robot's expected records) and the agent's spool (removed when
/// dropped).
async fn mapped(
    robot: &str,
    adjust: impl FnOnce(&mut AgentOptions),
) -> (Fleet, Agent, TestRobot, DistanceField, tempfile::TempDir) {
    let fleet = fleet().await;
    let spool = tempfile::tempdir().unwrap();
    let mut o = options(spool.path(), robot);
    adjust(&mut o);
    let agent = start_agent(&fleet, o).await;
    let session = robot_session(&fleet, &format!("{robot}/odom")).await;
    let test_robot = TestRobot::new(session, robot);
    test_robot.map().await;
    wait_map(&fleet).await;
    (fleet, agent, test_robot, field(), spool)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scripted_run_report_equals_the_offline_engine() {
    let (fleet, agent, mut robot, field, _spool) = mapped("bot1", |_| {}).await;

    robot.odom(2.0, 0.6, 0.0, 0.0, 0.02).await;
    robot.goal(8.0, 1.2).await;
    // Close to the wall (d = 0.55, then 0.45 in danger), then away.
    robot.drive(&field, 2.0, 5.0, 0.6, 0.5, 150).await;
    robot.drive(&field, 5.0, 6.0, 0.5, 0.3, 50).await;
    robot.drive(&field, 6.0, 8.0, 1.2, 0.6, 100).await;
    let report = next_report(&fleet, 10).await;

    assert_eq!(report.robot, "bot1");
    assert_eq!(report.planner, "dwa");
    assert_eq!(report.map.as_deref(), Some("test_corridor"));
    assert_eq!(report.outcome, Outcome::Reached);
    assert_eq!((report.goal.x, report.goal.y), (8.0, 1.2));
    assert_eq!(report.d_safe, 0.5);
    assert_eq!(report.rejected_records, 0);
    assert_eq!(report.records, robot.expected.len() as u64);
    let want = offline(&robot.expected);
    assert_eq!(
        report.metrics, want,
        "the report's metrics are the engine's on the same records"
    );
    assert!(report.metrics.time_in_danger.unwrap() > 0.0);
    assert!(report.metrics.mean_planning_time.is_some());

    // The live records that went out are the records of the run, in order.
    let mut live = Vec::new();
    while let Ok(batch) = fleet.samples.try_recv() {
        assert_eq!(batch.run_id, report.run_id);
        live.extend(batch.records);
    }
    assert_eq!(live.len(), robot.expected.len());
    assert!(live
        .iter()
        .zip(&robot.expected)
        .all(|(s, r)| s.t == r.t && s.x == r.x && s.d == r.d));
    agent.stop().await;
}

/// A robot's messages wait in the agent's inbox until one comes a batch period after the
/// oldest. A robot that falls silent right after a burst (this one publishes without pausing)
/// still has its live records out, at the agent's next status tick, while its run goes on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_live_records_of_a_robot_that_falls_silent_still_go_out() {
    let (fleet, agent, mut robot, field, _spool) = mapped("bot11", |_| {}).await;
    robot.odom(2.0, 0.6, 0.0, 0.0, 0.02).await;
    robot.goal(8.0, 1.2).await;
    robot.drive(&field, 2.0, 3.0, 0.6, 0.5, 40).await;
    assert_eq!(robot.expected.len(), 20);

    let mut live = Vec::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    while live.len() < robot.expected.len() {
        let batch = tokio::time::timeout_at(deadline, fleet.samples.recv_async())
            .await
            .unwrap_or_else(|_| panic!("{} of 20 live records within 5 s", live.len()))
            .expect("samples");
        live.extend(batch.records);
    }
    assert_eq!(live.len(), robot.expected.len());
    assert!(live
        .iter()
        .zip(&robot.expected)
        .all(|(s, r)| s.t == r.t && s.x == r.x && s.d == r.d));
    assert!(fleet.reports.try_recv().is_err(), "the run goes on");
    agent.stop().await;
}

/// A map too large to build its field on the spot (300 000 cells): its field is built on a
/// blocking thread and handed back to the record path. A wall across it at x = 30.05 m, 1 to 3
/// m ahead of the robot, makes the distances this map's alone.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_large_maps_field_is_built_off_the_record_path_and_used() {
    let fleet = fleet().await;
    let spool = tempfile::tempdir().unwrap();
    let agent = start_agent(&fleet, options(spool.path(), "bot9")).await;
    let grid = common::map_msg(600, 500, |col, row| row == 0 || (col == 300 && row >= 20));
    assert!(
        grid.data.len() > 1 << 18,
        "beyond the cells built on the spot"
    );
    let field = common::map_field(&grid);
    let mut robot = TestRobot::new(robot_session(&fleet, "bot9/odom").await, "bot9");
    robot.field = common::map_field(&grid);
    robot.put("map", ros::encode(&grid).unwrap()).await;
    wait_map(&fleet).await;

    robot.odom(27.0, 5.0, 0.0, 0.0, 0.02).await;
    robot.goal(29.5, 5.0).await;
    robot.drive(&field, 27.0, 29.3, 5.0, 0.5, 100).await;
    let report = next_report(&fleet, 10).await;
    assert_eq!(report.outcome, Outcome::Reached);
    assert_eq!(report.records, robot.expected.len() as u64);
    // The nearest obstacle is the wall ahead (its cells' centres at x = 30.05), not the one
    // 4.95 m below: within a cell of 30.05 m less the last record's x.
    let x_last = robot.expected.last().unwrap().x;
    let d_min = report.metrics.min_obstacle_distance.unwrap();
    assert!(
        (d_min - (30.05 - x_last)).abs() <= 0.1,
        "{d_min} at x = {x_last}"
    );
    assert_eq!(report.metrics, offline(&robot.expected));
    agent.stop().await;
}

/// A run's reference path is searched off the record path, within a time bound: with a
/// bound of 1 ms, a run whose search spans the whole 300 000-cell map ends, and its report
/// comes without a reference, saying why.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reference_search_beyond_its_bound_leaves_the_report_without_one_saying_why() {
    let fleet = fleet().await;
    let spool = tempfile::tempdir().unwrap();
    let mut o = options(spool.path(), "bot9");
    o.reference_timeout = Duration::from_millis(1);
    o.tracker.run_timeout = 0.5;
    let agent = start_agent(&fleet, o).await;
    let grid = common::map_msg(600, 500, |col, row| row == 0 || (col == 300 && row >= 20));
    let field = common::map_field(&grid);
    let mut robot = TestRobot::new(robot_session(&fleet, "bot9/odom").await, "bot9");
    robot.field = common::map_field(&grid);
    robot.put("map", ros::encode(&grid).unwrap()).await;
    wait_map(&fleet).await;

    robot.odom(2.0, 5.0, 0.0, 0.0, 0.02).await;
    // Beyond the wall, across the map: the search settles most of its cells.
    robot.goal(55.0, 45.0).await;
    robot.drive(&field, 2.0, 3.0, 5.0, 0.5, 60).await;
    let report = next_report(&fleet, 10).await;
    assert_eq!(report.outcome, Outcome::Timeout);
    assert!(report.records > 0 && report.start.is_some());
    assert_eq!(report.reference_length, None);
    assert_eq!(report.extra_metrics.path_efficiency, None);
    assert_eq!(report.extra_metrics.barn_score, None);
    let why = report.reference_unavailable.as_deref().expect("a reason");
    assert!(why.contains("did not end within 0.001 s"), "{why}");
    // The spool holds its final form and nothing is left held.
    let spooled = std::fs::read(spool.path().join(format!("{}.json", report.run_id))).unwrap();
    let spooled: fleet_proto::report::RunReport = serde_json::from_slice(&spooled).unwrap();
    assert_eq!(spooled, report);
    let held = spool.path().join("held");
    assert!(std::fs::read_dir(&held).map_or(true, |mut d| d.next().is_none()));
    agent.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runs_back_to_back_a_replaced_goal_a_timeout_and_a_collision() {
    let (fleet, agent, mut robot, field, _spool) = mapped("bot2", |o| {
        o.tracker.run_timeout = 3.0;
    })
    .await;

    // Run 1: reached.
    robot.odom(2.0, 5.0, 0.0, 0.0, 0.02).await;
    robot.goal(4.0, 5.0).await;
    robot.drive(&field, 2.0, 4.0, 5.0, 0.5, 100).await;
    let r1 = next_report(&fleet, 10).await;
    assert_eq!(r1.outcome, Outcome::Reached);
    let want1 = offline(&robot.expected);
    assert_eq!(r1.metrics, want1);

    // Run 2, right after: its goal is replaced half way.
    robot.expected.clear();
    robot.goal(9.0, 5.0).await;
    robot.drive(&field, 4.0, 5.0, 5.0, 0.5, 40).await;
    let first_half = offline(&robot.expected);
    robot.expected.clear();
    robot.goal(5.0, 8.0).await;
    let r2 = next_report(&fleet, 10).await;
    assert_eq!(r2.outcome, Outcome::Aborted);
    assert_eq!(r2.reason, "a new goal arrived");
    assert_eq!(r2.metrics, first_half);
    assert_ne!(r2.run_id, r1.run_id);

    // Run 3 (the replacement goal): the robot dawdles past the 3 s timeout.
    robot.drive(&field, 5.0, 5.2, 5.0, 0.05, 200).await;
    let r3 = next_report(&fleet, 10).await;
    assert_eq!(r3.outcome, Outcome::Timeout);

    // Run 4: into the wall.
    robot.expected.clear();
    robot.goal(9.0, 5.0).await;
    for k in 1..=60 {
        let y = 5.0 - k as f64 * 0.08;
        robot.odom(5.2, y, -1.57, 0.4, 0.02).await;
        robot.cmd(&field).await;
    }
    let r4 = next_report(&fleet, 10).await;
    assert_eq!(r4.outcome, Outcome::Collided);
    assert!(
        r4.reason.contains("below the robot radius"),
        "{}",
        r4.reason
    );
    assert_eq!(r4.metrics, offline(&robot.expected));
    let ids = [&r1.run_id, &r2.run_id, &r3.run_id, &r4.run_id];
    for (i, a) in ids.iter().enumerate() {
        assert!(ids[i + 1..].iter().all(|b| b != a), "run ids are unique");
    }
    agent.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_payloads_are_counted_and_leave_the_metrics_alone() {
    let g = grid_msg();
    let (fleet, agent, mut robot, field, _spool) = mapped("bot3", |o| {
        o.max_grid_cells = (g.info.width * g.info.height) as usize;
    })
    .await;
    robot.odom(2.0, 5.0, 0.0, 0.0, 0.02).await;
    robot.goal(6.0, 5.0).await;
    robot.drive(&field, 2.0, 4.0, 5.0, 0.5, 60).await;

    // Garbage on every topic, and a grid whose data does not match its size.
    for topic in [
        "odom",
        "cmd_vel",
        "goal_pose",
        "local_planner/compute_time",
        "map",
    ] {
        robot.put(topic, vec![0, 1, 0, 0, 0xde, 0xad]).await;
    }
    let mut bad_grid = grid_msg();
    bad_grid.data.truncate(100);
    robot.put("map", ros::encode(&bad_grid).unwrap()).await;
    // A valid grid one row beyond the agent's limit of cells (its field stays the old one).
    let mut big_grid = grid_msg();
    big_grid.info.height += 1;
    big_grid
        .data
        .resize((big_grid.info.width * big_grid.info.height) as usize, 100);
    robot.put("map", ros::encode(&big_grid).unwrap()).await;
    robot.put("fleet/run_event", b"{not json".to_vec()).await;
    robot
        .session
        .put(
            "bot3/odom",
            ros::encode(&ros::Float64 { data: 1.0 }).unwrap(),
        )
        .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
        .await
        .unwrap();

    robot.drive(&field, 4.0, 6.0, 5.0, 0.5, 60).await;
    let report = next_report(&fleet, 10).await;
    assert_eq!(report.outcome, Outcome::Reached);
    assert_eq!(report.metrics, offline(&robot.expected));
    let m = &report.rejected_messages;
    assert_eq!(m.get("odom"), Some(&2), "{m:?}");
    assert_eq!(m.get("cmd_vel"), Some(&1), "{m:?}");
    assert_eq!(m.get("goal_pose"), Some(&1), "{m:?}");
    assert_eq!(m.get("compute_time"), Some(&1), "{m:?}");
    assert_eq!(m.get("map"), Some(&3), "{m:?}");
    assert_eq!(m.get("run_event"), Some(&1), "{m:?}");
    agent.stop().await;
}

/// A forged peer floods the robot's `tf` with 20 000 malformed messages while the robot
/// drives: each message is handled where it arrives, so every one of them is counted as
/// refused, none is dropped unseen, and none of the robot's own messages is lost.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flooding_peer_is_counted_message_by_message_and_costs_the_robot_nothing() {
    const FLOOD: u64 = 20_000;
    let (fleet, agent, mut robot, field, _spool) = mapped("bot10", |_| {}).await;
    let intruder = robot_session(&fleet, "bot10/tf").await;
    robot.odom(2.0, 5.0, 0.0, 0.0, 0.02).await;
    robot.goal(6.0, 5.0).await;

    let flood = tokio::spawn(async move {
        for _ in 0..FLOOD {
            common::put(&intruder, "bot10/tf".into(), vec![0, 1, 0, 0, 0xde, 0xad]).await;
        }
    });
    robot.drive(&field, 2.0, 4.0, 5.0, 0.5, 100).await;
    flood.await.unwrap();
    robot.drive(&field, 4.0, 6.0, 5.0, 0.5, 100).await;
    let report = next_report(&fleet, 10).await;
    assert_eq!(report.outcome, Outcome::Reached);
    assert_eq!(report.records, robot.expected.len() as u64);
    assert_eq!(report.metrics, offline(&robot.expected));
    wait_status(&fleet, |s| {
        s.rejected_messages.get("tf") == Some(&FLOOD) && s.queue_overflows == 0
    })
    .await;
    agent.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reports_survive_a_restart_and_leave_the_spool_when_acknowledged() {
    let (fleet, agent, mut robot, field, spool) = mapped("bot4", |_| {}).await;
    robot.odom(2.0, 5.0, 0.0, 0.0, 0.02).await;
    robot.goal(3.0, 5.0).await;
    robot.drive(&field, 2.0, 3.0, 5.0, 0.5, 50).await;
    let finished = next_report(&fleet, 10).await;
    // A second run, cut by the agent stopping once it has seen all 25 + 10 commands.
    robot.goal(9.0, 5.0).await;
    robot.drive(&field, 3.0, 3.5, 5.0, 0.5, 20).await;
    wait_status(&fleet, |s| s.messages.get("cmd_vel") == Some(&35)).await;
    agent.stop().await;

    // Nobody acknowledged: both are still in the spool after a restart (the second one as
    // aborted by the shutdown, whether or not its last publication made it out), and an
    // aggregator-like client that joins late gets them from the agent's queryable.
    let agent = start_agent(&fleet, options(spool.path(), "bot4")).await;
    let get = |client: Session| async move {
        let replies = client
            .get("fleet/robots/bot4/runs/**")
            .target(zenoh::query::QueryTarget::All)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(Duration::from_secs(3))
            .await
            .unwrap();
        let mut got = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                let r: RunReport = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
                got.push(r);
            }
        }
        got.sort_by(|a, b| a.started_at.total_cmp(&b.started_at));
        got
    };
    let late = session(None, &[fleet.port]).await;
    wait_alive(&late, "bot4").await;
    let got = get(late.clone()).await;
    assert_eq!(got.len(), 2, "{got:?}");
    assert_eq!(got[0], finished);
    let aborted = got[1].clone();
    assert_eq!(aborted.outcome, Outcome::Aborted);
    assert_eq!(aborted.reason, "the agent shut down");
    assert_eq!(
        aborted.records,
        robot.expected.len() as u64 - finished.records
    );

    // Acknowledge the first: it leaves the spool, the other stays. The agent takes
    // acknowledgements only from an aggregator whose liveliness token it has seen.
    let _token = late
        .liveliness()
        .declare_token("fleet/aggregators/test/alive")
        .await
        .unwrap();
    let ack = Ack {
        robot: "bot4".into(),
        run_id: finished.run_id.clone(),
        aggregator: "test".into(),
    };
    late.put(
        format!("fleet/robots/bot4/runs/{}/ack", finished.run_id),
        serde_json::to_vec(&ack).unwrap(),
    )
    .congestion_control(zenoh::qos::CongestionControl::Block)
    .await
    .unwrap();
    let path = spool.path().join(format!("{}.json", finished.run_id));
    for _ in 0..200 {
        if !path.exists() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(!path.exists(), "acknowledged report left the spool");
    let got = get(late.clone()).await;
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].run_id, aborted.run_id);
    agent.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rmw_zenoh_keys_and_twist_stamped() {
    let fleet = fleet().await;
    let spool = tempfile::tempdir().unwrap();
    let mut o = options(spool.path(), "bot5");
    o.key_format = KeyFormat::RmwZenoh { domain: 7 };
    o.static_field = Some(Arc::new(field()));
    let agent = start_agent(&fleet, o).await;
    let robot = robot_session(&fleet, "7/bot5/odom/x/y").await;
    let put = |topic: &'static str, ty: &'static str, bytes: Vec<u8>| {
        let robot = robot.clone();
        async move {
            robot
                .put(format!("7/bot5/{topic}/{ty}/RIHS01_0123"), bytes)
                .attachment(vec![0_u8; 33])
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .unwrap();
        }
    };
    let goal = ros::PoseStamped {
        pose: ros::Pose {
            position: ros::Point {
                x: 3.0,
                y: 5.0,
                z: 0.0,
            },
            ..Default::default()
        },
        ..Default::default()
    };
    use ros::type_names as ty;
    let odom =
        |t: f64, x: f64| ros::Odometry::planar(ros::Header::at(t, "map"), x, 5.0, 0.0, 0.5, 0.0);
    put("odom", ty::ODOMETRY, ros::encode(&odom(10.0, 2.0)).unwrap()).await;
    put("goal_pose", ty::POSE_STAMPED, ros::encode(&goal).unwrap()).await;
    for k in 1..=20 {
        let x = 2.0 + 0.05 * k as f64;
        put(
            "odom",
            ty::ODOMETRY,
            ros::encode(&odom(10.0 + 0.1 * k as f64, x)).unwrap(),
        )
        .await;
        // The command's own stamp, a little after the odometry's, is the record's time.
        let cmd = ros::TwistStamped {
            header: ros::Header {
                stamp: ros::Time::from_seconds(10.0 + 0.1 * k as f64 + 0.01),
                frame_id: "base_link".into(),
            },
            twist: ros::Twist::default(),
        };
        put("cmd_vel", ty::TWIST_STAMPED, ros::encode(&cmd).unwrap()).await;
    }
    let report = next_report(&fleet, 10).await;
    assert_eq!(report.outcome, Outcome::Reached);
    // The odometry at k = 14 puts the robot at x = 2.7, 0.3 m from the goal: the run ends
    // there, with the commands 1 to 13 as records, stamped 10.11 to 11.31.
    assert_eq!(report.records, 13);
    let tt = report.metrics.travel_time.unwrap();
    assert!((tt - 1.2).abs() < 1e-6, "{tt}");
    assert_eq!(report.started_at, 10.0);
    agent.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_cut_by_kill_9_is_reported_aborted_with_its_checkpointed_metrics() {
    let fleet = fleet().await;
    let spool = tempfile::tempdir().unwrap();
    let spawn = || {
        std::process::Command::new(env!("CARGO_BIN_EXE_fleet-agent"))
            .args([
                "run",
                "--robot",
                "bot6",
                "--planner",
                "rpp",
                "--namespace",
                "bot6",
            ])
            .arg("--spool")
            .arg(spool.path())
            .args(["--connect", &format!("tcp/127.0.0.1:{}", fleet.port)])
            .arg("--no-multicast-scouting")
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("fleet-agent starts")
    };
    let mut child = spawn();
    wait_alive(&fleet.client, "bot6").await;
    let field = field();
    let mut robot = TestRobot::new(robot_session(&fleet, "bot6/odom").await, "bot6");
    robot.map().await;
    wait_map(&fleet).await;
    robot.odom(2.0, 5.0, 0.0, 0.0, 0.02).await;
    robot.goal(9.0, 5.0).await;
    robot.drive(&field, 2.0, 4.0, 5.0, 0.4, 100).await;

    // Wait for a checkpoint that holds every record sent, then kill the agent outright.
    let active = spool.path().join("active.json");
    let sent = robot.expected.len() as u64;
    let mut checkpointed = 0;
    for _ in 0..300 {
        if let Ok(bytes) = std::fs::read(&active) {
            if let Ok(run) = serde_json::from_slice::<fleet_core::runs::ActiveRun>(&bytes) {
                checkpointed = run.engine.records();
                if checkpointed == sent {
                    break;
                }
            }
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(checkpointed, sent, "the checkpoint caught up with the run");
    child.kill().expect("SIGKILL");
    let _ = child.wait();

    // The restarted agent reports the interrupted run as aborted, with the metrics of the
    // records it had checkpointed.
    let mut child = spawn();
    let report = next_report(&fleet, 10).await;
    assert_eq!(report.outcome, Outcome::Aborted);
    assert_eq!(
        report.reason,
        "the agent stopped during the run and restarted"
    );
    assert_eq!(report.records, sent);
    assert_eq!(report.metrics, offline(&robot.expected));
    assert_eq!(report.planner, "rpp");
    assert!(
        !active.exists(),
        "the checkpoint is cleared once the report is spooled"
    );
    assert!(spool
        .path()
        .join(format!("{}.json", report.run_id))
        .exists());
    let _ = child.kill();
    let _ = child.wait();
}

/// Puts an acknowledgement: `payload` on `.../robots/<robot>/runs/<run_id>/ack`.
async fn put_ack(client: &Session, robot: &str, run_id: &str, payload: &Ack) {
    common::put(
        client,
        format!("fleet/robots/{robot}/runs/{run_id}/ack"),
        serde_json::to_vec(payload).unwrap(),
    )
    .await;
}

async fn wait_gone(path: &std::path::Path) {
    for _ in 0..250 {
        if !path.exists() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("{} is still there", path.display());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_a_known_aggregators_consistent_ack_deletes_a_spooled_report() {
    let fleet = fleet().await;
    let root = tempfile::tempdir().unwrap();
    let outside = root.path().join("outside.json");
    std::fs::write(&outside, b"{}").unwrap();
    let dir = root.path().join("spool");
    let spool = fleet_agent::spool::Spool::open(&dir).unwrap();
    for id in ["run-a", "run-b", "run-c"] {
        spool
            .put(&RunReport::builder("bot7", id, "dwa").build())
            .unwrap();
    }
    let (a, b, run_c) = (
        dir.join("run-a.json"),
        dir.join("run-b.json"),
        dir.join("run-c.json"),
    );
    // Aggregator `agg` is up before the agent; `late` comes after it.
    let _agg = fleet
        .client
        .liveliness()
        .declare_token("fleet/aggregators/agg/alive")
        .await
        .unwrap();
    let agent = start_agent(&fleet, options(&dir, "bot7")).await;
    let ack = |robot: &str, run_id: &str, aggregator: &str| Ack {
        robot: robot.into(),
        run_id: run_id.into(),
        aggregator: aggregator.into(),
    };
    let c = &fleet.client;
    // An aggregator the agent never saw.
    put_ack(c, "bot7", "run-a", &ack("bot7", "run-a", "mallory")).await;
    // Key and payload disagree: on the run, on the robot.
    put_ack(c, "bot7", "run-b", &ack("bot7", "run-a", "agg")).await;
    put_ack(c, "bot7", "run-a", &ack("bot7", "run-b", "agg")).await;
    put_ack(c, "bot7", "run-a", &ack("other", "run-a", "agg")).await;
    // Run ids that would be paths, or the checkpoint.
    put_ack(c, "bot7", "x", &ack("bot7", "../outside", "agg")).await;
    put_ack(c, "bot7", "..", &ack("bot7", "..", "agg")).await;
    put_ack(c, "bot7", "active", &ack("bot7", "active", "agg")).await;
    common::put(
        c,
        "fleet/robots/bot7/runs/run-a/ack".into(),
        b"{not json".to_vec(),
    )
    .await;
    // A genuine one for run-b: once it is gone, every forged one was seen (in order).
    put_ack(c, "bot7", "run-b", &ack("bot7", "run-b", "agg")).await;
    wait_gone(&b).await;
    assert!(a.exists(), "a forged acknowledgement deleted run-a");
    assert!(
        outside.exists(),
        "an acknowledgement deleted a file outside the spool"
    );
    wait_status(&fleet, |s| s.spooled_reports == 2).await;

    // An aggregator that has gone is no longer one: its name acknowledges nothing.
    let gone = c
        .liveliness()
        .declare_token("fleet/aggregators/gone/alive")
        .await
        .unwrap();
    while fleet.reports.try_recv().is_ok() {}
    let _ = next_report(&fleet, 10).await; // its token made the agent offer its spool
    gone.undeclare().await.unwrap();
    put_ack(c, "bot7", "run-a", &ack("bot7", "run-a", "gone")).await;
    put_ack(c, "bot7", "run-c", &ack("bot7", "run-c", "agg")).await;
    wait_gone(&run_c).await;
    assert!(a.exists(), "an aggregator that left acknowledged run-a");
    wait_status(&fleet, |s| s.spooled_reports == 1).await;

    // An aggregator that comes up later is known from its token.
    while fleet.reports.try_recv().is_ok() {}
    let late = session(None, &[fleet.port]).await;
    let _late_token = late
        .liveliness()
        .declare_token("fleet/aggregators/late/alive")
        .await
        .unwrap();
    // Its token made the agent offer its spool again: then it surely knows the name.
    let report = next_report(&fleet, 10).await;
    assert_eq!(report.run_id, "run-a");
    put_ack(&late, "bot7", "run-a", &ack("bot7", "run-a", "late")).await;
    wait_gone(&a).await;
    assert!(outside.exists());
    agent.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_crash_after_the_report_and_before_the_checkpoint_cleared_keeps_the_report() {
    let fleet = fleet().await;
    let spool_dir = tempfile::tempdir().unwrap();
    // What a crash between writing the report and clearing the checkpoint leaves: the run's
    // finished report and its checkpoint.
    let spool = fleet_agent::spool::Spool::open(spool_dir.path()).unwrap();
    let mut engine = fleet_core::metrics::MetricsEngine::new(0.5).unwrap();
    for k in 0..3 {
        let t = 100.0 + k as f64;
        let r = Record {
            people: Vec::new(),
            t,
            x: k as f64,
            y: 5.0,
            theta: 0.0,
            v: 1.0,
            omega: 0.0,
            d: Some(1.0),
            c: None,
        };
        engine.push(&r).unwrap();
    }
    let run = fleet_core::runs::ActiveRun {
        last_time: 102.0,
        seq: 1,
        ..fleet_core::runs::ActiveRun::new("run-done", "bot8", "dwa", engine, 100.0)
    };
    let finished = run
        .clone()
        .into_report(Outcome::Reached, "within 0.3 m of the goal");
    spool.put(&finished).unwrap();
    spool.save_active(&run, true).unwrap();
    drop(spool);

    let agent = start_agent(&fleet, options(spool_dir.path(), "bot8")).await;
    // The first status comes once the agent is past its start.
    wait_status(&fleet, |s| s.robot == "bot8").await;
    let replies = fleet
        .client
        .get("fleet/robots/bot8/runs/**")
        .target(zenoh::query::QueryTarget::All)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(Duration::from_secs(3))
        .await
        .unwrap();
    let mut got = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            got.push(serde_json::from_slice::<RunReport>(&sample.payload().to_bytes()).unwrap());
        }
    }
    assert_eq!(got, vec![finished.clone()], "exactly the finished report");
    let on_disk: RunReport =
        serde_json::from_slice(&std::fs::read(spool_dir.path().join("run-done.json")).unwrap())
            .unwrap();
    assert_eq!(on_disk, finished);
    assert!(!spool_dir.path().join("active.json").exists());
    // What went out at start is the finished report only.
    while let Ok(r) = fleet.reports.try_recv() {
        assert_eq!(r, finished);
    }
    agent.stop().await;
}

/// The record path does not block on the disk: with a spool writer slowed to 1.5 s per
/// report, the agent goes on taking messages while a report is written, and the report goes
/// out once durable. (A current-thread runtime, where blocking in place panics, would show it
/// too, but Zenoh refuses to run on one: "Zenoh runtime doesn't support Tokio's current
/// thread scheduler".)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_record_path_does_not_wait_for_the_disk() {
    let (fleet, agent, mut robot, field, spool) = mapped("bot9", |o| {
        o.spool_write_delay = Duration::from_millis(1500);
    })
    .await;
    robot.odom(2.0, 5.0, 0.0, 0.0, 0.02).await;
    robot.goal(3.0, 5.0).await;
    robot.drive(&field, 2.0, 3.0, 5.0, 0.5, 50).await;
    let reached = tokio::time::Instant::now();
    // While the report is being written, commands are still taken and counted.
    robot.drive(&field, 3.0, 3.2, 5.0, 0.5, 20).await;
    wait_status(&fleet, |s| s.messages.get("cmd_vel") == Some(&35)).await;
    assert!(
        reached.elapsed() < Duration::from_millis(1500),
        "the record loop waited for the disk ({:?})",
        reached.elapsed()
    );
    assert!(
        fleet.reports.try_recv().is_err(),
        "published before durable"
    );
    let report = next_report(&fleet, 10).await;
    assert_eq!(report.outcome, Outcome::Reached);
    assert!(spool
        .path()
        .join(format!("{}.json", report.run_id))
        .exists());
    agent.stop().await;
}

/// A burst of aggregator tokens (anyone may declare one) costs one republication of the
/// spool, not one per token, and does not grow the agent without bound; an aggregator that
/// comes up in the burst still gets the spool.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_burst_of_aggregator_tokens_republishes_the_spool_once() {
    let fleet = fleet().await;
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("spool");
    let spool = fleet_agent::spool::Spool::open(&dir).unwrap();
    spool
        .put(&RunReport::builder("bot9", "run-z", "dwa").build())
        .unwrap();
    let agent = start_agent(&fleet, options(&dir, "bot9")).await;
    // The offer at start.
    assert_eq!(next_report(&fleet, 10).await.run_id, "run-z");
    let burst = session(None, &[fleet.port]).await;
    let mut tokens = Vec::new();
    for k in 0..300 {
        tokens.push(
            burst
                .liveliness()
                .declare_token(format!("fleet/aggregators/forged{k}/alive"))
                .await
                .unwrap(),
        );
    }
    // Within the next 8 s: one more offer (once the period since the first has passed),
    // where one per token would be 300.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(8);
    let mut offers = 0;
    while let Ok(Ok(r)) = tokio::time::timeout_at(deadline, fleet.reports.recv_async()).await {
        assert_eq!(r.run_id, "run-z");
        offers += 1;
    }
    assert!(
        (1..=2).contains(&offers),
        "{offers} republications for 300 tokens"
    );
    agent.stop().await;
}

/// A start run event before the goal names the run's task and seed; the agent's own labels
/// and the event's go into the report with the extra metrics, which are the engine's on the
/// same records; an event out of bounds is counted and changes nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_start_event_and_the_agents_labels_reach_the_report_with_its_extra_metrics() {
    let (fleet, agent, mut robot, field, _spool) = mapped("bot9", |o| {
        o.tracker.labels.insert("stack".into(), "humble".into());
        o.tracker.labels.insert("controller".into(), "a".into());
    })
    .await;
    let too_many: String = (0..20)
        .map(|i| format!("\"k{i}\": \"v\""))
        .collect::<Vec<_>>()
        .join(",");
    robot
        .put(
            "fleet/run_event",
            format!(r#"{{"event": "start", "task": "x", "labels": {{{too_many}}}}}"#).into_bytes(),
        )
        .await;
    robot
        .put(
            "fleet/run_event",
            br#"{"event": "start", "task": "corridor/1", "seed": 42, "labels": {"controller": "b"}}"#
                .to_vec(),
        )
        .await;
    robot.odom(2.0, 5.0, 0.0, 0.0, 0.02).await;
    robot.goal(6.0, 5.0).await;
    robot.drive(&field, 2.0, 6.0, 5.0, 0.5, 80).await;
    let report = next_report(&fleet, 10).await;
    assert_eq!(report.outcome, Outcome::Reached);
    assert_eq!(report.task.as_deref(), Some("corridor/1"));
    assert_eq!(report.seed, Some(42));
    assert_eq!(report.labels.len(), 2);
    assert_eq!(report.labels["stack"], "humble");
    assert_eq!(report.labels["controller"], "b");
    // Refused before the run began: counted in the agent's status, not in the run's report.
    wait_status(&fleet, |s| s.rejected_messages.get("run_event") == Some(&1)).await;

    let mut engine = fleet_core::metrics::MetricsEngine::with_robot_radius(0.5, 0.25).unwrap();
    for r in &robot.expected {
        engine.push(r).unwrap();
    }
    let want = engine.extra_metrics();
    let got = report.extra_metrics;
    assert_eq!(got.path_length, want.path_length);
    assert_eq!(got.jerk, want.jerk);
    assert_eq!(got.stop_time, want.stop_time);
    assert_eq!(got.angle_over_length, want.angle_over_length);
    assert_eq!(got.collisions, Some(0));
    // A straight corridor run: the reference is about the straight distance less the goal
    // tolerance, and the efficiency its ratio to the driven length.
    let reference = report.reference_length.expect("a reference on the map");
    assert!((reference - (4.0 - 0.3)).abs() < 0.2, "{reference}");
    let eff = got.path_efficiency.expect("reached: an efficiency");
    assert!((eff - reference / want.path_length.unwrap()).abs() < 1e-12);
    assert!(got.barn_score.is_some_and(|s| s > 0.0 && s <= 1.0));
    agent.stop().await;
}
