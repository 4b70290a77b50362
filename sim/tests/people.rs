//! The people tracker of a simulated robot, seen from outside over real Zenoh sessions on
//! loopback (multicast scouting off, a port of its own from the system): `<ns>/people`
//! decoded as `people_msgs/msg/People` (with `fleet_proto::ros` and with the agent's
//! decoder), against the simulator's truth.
//!
//! The truth comes from running the same episodes again offline (same seed, same episodes:
//! the compute time the edge measures does not steer them) and reading the crowd itself at
//! every tick, before the tick moves it on: where each person stands at each tick's time.
//! From those positions alone the test works out what the tracker must say: the positions
//! at the message's stamp within float error, and the velocities by the tracker's stated
//! rule (the displacement over the last physics step divided by the step, zero at an
//! episode's first tick); one message on the first tick at or after each multiple of 0.1 s
//! of the simulated clock, in the `map` frame, with the episode's people, named
//! `person_<k>`, reliability 1, no tags; and each message out after its tick's odometry and
//! before its tick's command.

use std::sync::Arc;
use std::time::Duration;

use fleet_core::geometry::{Point2, Vector2};
use fleet_core::topics::{decode, CmdVelType, Input, Topic};
use fleet_edge::ZenohArgs;
use fleet_proto::ros::{self, People};
use fleet_sim::episode::{Episode, EpisodeConfig};
use fleet_sim::fleet::{self, EpisodeClock, FleetPlan, SimRobot, TaskSource};
use fleet_sim::maps::SimMap;
use fleet_sim::planners::PlannerKind;
use fleet_sim::robot::RobotLimits;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

const PEOPLE: usize = 4;

/// The people tracker's period, s of the simulated clock.
const PERIOD: f64 = 0.1;

fn robot(speedup: f64) -> SimRobot {
    let plan = FleetPlan {
        robots: 1,
        planners: vec![PlannerKind::Rpp],
        maps: vec![Arc::new(SimMap::builtin("room02").expect("built-in map"))],
        tasks: TaskSource::Mrpb,
        runs: Some(2),
        passes: 1,
        seed: 9,
        limits: RobotLimits::default(),
        episode: EpisodeConfig::nav2(PEOPLE),
        people: vec![PEOPLE],
        speedup,
        clock: EpisodeClock::Reset,
        epoch: 0.0,
    };
    let (mut robots, skipped) = fleet::assemble(&plan).expect("a fleet");
    assert!(skipped.is_empty());
    let mut r = robots.remove(0);
    r.map_lead = Duration::from_millis(200);
    r.match_wait = Duration::from_secs(5);
    r
}

/// A people message as it arrived: the stamp of the odometry just before it, whether a
/// command went out since that odometry, and the message decoded both ways.
struct Seen {
    odom_before: Option<f64>,
    command_since_odom: bool,
    msg: People,
    agent: Input,
}

/// Every people message the robot publishes, in order.
async fn record(speedup: f64) -> Vec<Seen> {
    let port = free_port();
    let listener = ZenohArgs::loopback(Some(port), &[])
        .open()
        .await
        .expect("listener");
    let (tx, rx) = flume::unbounded();
    let _sub = listener
        .declare_subscriber("robot1/**")
        .callback(move |s| {
            let key = s.key_expr().to_string();
            let raw = s.payload().to_bytes().into_owned();
            tx.send((key, raw, s.encoding().to_string()))
                .expect("queue");
        })
        .await
        .expect("subscriber");
    let session = ZenohArgs::loopback(None, &[port])
        .open()
        .await
        .expect("session");
    let (dtx, drx) = flume::unbounded();
    fleet::drive(session.clone(), robot(speedup), dtx)
        .await
        .expect("the robot drives");
    assert_eq!(drx.drain().count(), 2);
    tokio::time::sleep(Duration::from_millis(300)).await;
    session.close().await.expect("close");
    let mut odom_before = None;
    let mut command_since_odom = false;
    let mut seen = Vec::new();
    for (key, raw, encoding) in rx.drain() {
        match key.as_str() {
            "robot1/odom" => {
                let o: ros::Odometry = ros::decode(&raw).expect("an Odometry");
                odom_before = Some(o.header.stamp.seconds());
                command_since_odom = false;
            }
            "robot1/cmd_vel" => command_since_odom = true,
            "robot1/people" => {
                let msg: People = ros::decode(&raw).expect("a People");
                let agent = decode(Topic::People, &raw, &encoding, CmdVelType::Auto)
                    .expect("the agent decodes the people");
                seen.push(Seen {
                    odom_before,
                    command_since_odom,
                    msg,
                    agent,
                });
            }
            _ => {}
        }
    }
    seen
}

/// One episode run again offline: each tick's time and where the people stood then.
struct Truth {
    dt: f64,
    ticks: Vec<(f64, Vec<Point2<f64>>)>,
}

fn truth() -> Vec<Truth> {
    let r = robot(1.0);
    r.tasks
        .iter()
        .enumerate()
        .map(|(k, task)| {
            let config = r.episode_of(k);
            let mut e = Episode::with_planner(r.map.clone(), task, r.planner, r.limits, config)
                .expect("episode");
            let mut ticks = Vec::new();
            loop {
                let people = e.crowd().people().iter().map(|p| p.position).collect();
                let Some(t) = e.step() else { break };
                ticks.push((t.time, people));
            }
            Truth {
                dt: config.physics_dt,
                ticks,
            }
        })
        .collect()
}

impl Truth {
    /// The ticks the tracker reports at: the first at or after each multiple of its period,
    /// but the last tick (the one that ends the episode, where nothing is sensed).
    fn due(&self) -> Vec<usize> {
        let mut due = Vec::new();
        let last = self.ticks.len().saturating_sub(1);
        for (i, (time, _)) in self.ticks[..last].iter().enumerate() {
            if *time >= due.len() as f64 * PERIOD - 1e-9 {
                due.push(i);
            }
        }
        due
    }

    /// The velocity of person `n` at tick `i` by the tracker's rule.
    fn velocity(&self, i: usize, n: usize) -> Vector2<f64> {
        match i.checked_sub(1) {
            None => Vector2::zeros(),
            Some(h) => (self.ticks[i].1[n] - self.ticks[h].1[n]) / self.dt,
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn people_go_out_at_10_hz_as_the_crowd_stands() {
    let got = record(20.0).await;
    let truth = truth();
    // The messages split into episodes: the clock starts from zero at each.
    let mut episodes: Vec<Vec<&Seen>> = Vec::new();
    let mut last = f64::INFINITY;
    for s in &got {
        let stamp = s.msg.header.stamp.seconds();
        if stamp <= last {
            episodes.push(Vec::new());
        }
        last = stamp;
        episodes.last_mut().expect("an episode").push(s);
    }
    assert_eq!(episodes.len(), truth.len(), "one series per episode");
    let mut walking = 0;
    for (e, (seen, truth)) in episodes.iter().zip(&truth).enumerate() {
        let dt = truth.dt;
        assert!(truth.ticks.iter().all(|(_, p)| p.len() == PEOPLE));
        let mut at = Vec::new();
        for s in seen {
            let m = &s.msg;
            let stamp = m.header.stamp.seconds();
            assert_eq!(m.header.frame_id, "map");
            // The stamp is a tick's time (to the nanosecond of a ROS time).
            let i = (stamp / dt).round() as usize;
            let (time, positions) = &truth.ticks[i];
            assert!((stamp - time).abs() < 1e-8, "episode {e}: stamp {stamp}");
            at.push(i);
            // Out after its tick's odometry, before its tick's command.
            let odom = s.odom_before.expect("an odometry before the people");
            assert!(
                (odom - stamp).abs() < 1e-8,
                "people at {stamp} after odom {odom}"
            );
            assert!(!s.command_since_odom, "people at {stamp} after the command");
            // The episode's people, in order, where they stood, at the rule's velocity.
            assert_eq!(m.people.len(), positions.len(), "episode {e} at {stamp}");
            for (n, (p, want)) in m.people.iter().zip(positions).enumerate() {
                assert_eq!(p.name, format!("person_{n}"));
                assert_eq!(p.reliability, 1.0);
                assert!(p.tagnames.is_empty() && p.tags.is_empty());
                assert_eq!((p.position.z, p.velocity.z), (0.0, 0.0));
                let off = (Point2::new(p.position.x, p.position.y) - want).norm();
                assert!(off < 1e-9, "episode {e} {stamp} person {n}: {off} m off");
                let v = Vector2::new(p.velocity.x, p.velocity.y);
                let v_want = truth.velocity(i, n);
                assert!(
                    (v - v_want).norm() < 1e-9,
                    "episode {e} {stamp} person {n}: {v:?} for {v_want:?}"
                );
                assert!(v.norm() <= 1.2 + 1e-9, "faster than people walk: {v:?}");
                if v.norm() > 0.1 {
                    walking += 1;
                }
            }
            // The agent reads the same.
            let Input::People {
                stamp: agent_stamp,
                frame,
                people,
            } = &s.agent
            else {
                panic!("not people: {:?}", s.agent);
            };
            assert_eq!((*agent_stamp, frame.as_str()), (stamp, "map"));
            assert_eq!(people.len(), m.people.len());
            for (a, p) in people.iter().zip(&m.people) {
                assert_eq!((a.position.x, a.velocity.y), (p.position.x, p.velocity.y));
            }
        }
        // 10 Hz of the simulated clock: at every tick due, from the episode's start.
        assert_eq!(at, truth.due(), "episode {e}: the ticks reported");
        assert_eq!(at.first(), Some(&0));
        for w in seen.windows(2) {
            let gap = w[1].msg.header.stamp.seconds() - w[0].msg.header.stamp.seconds();
            assert!(
                (gap - PERIOD).abs() <= dt / 2.0,
                "episode {e}: period {gap}"
            );
        }
        assert!(seen.len() > 10, "episode {e}: {} reports", seen.len());
    }
    assert!(walking > 0, "nobody walked");
}
