//! End to end: a `fleet-agent` process with its defaults (poses through TF, distances from
//! the static map) evaluates simulated robots as nav2 shows them (drifting odometry,
//! localization on TF, the clock restarting at each episode, people walking), over Zenoh on
//! loopback; each of its reports equals the offline metrics engine on the simulator's truth.
//!
//! The truth is the same episodes run again offline (same seed, same episodes: the compute
//! time the edge measures does not steer them); the records are built from it as the agent
//! must pair them: at each planner call the true pose and velocities, the static map's
//! distance at the true position (the field of the grid the robot publishes, as the agent
//! builds it), the compute time the robot published just before the command, and the people
//! of the simulator's latest people report (their true positions), so that the social
//! metrics are checked too.

use std::sync::Arc;
use std::time::Duration;

use fleet_core::distance::DistanceField;
use fleet_core::geometry::{self, Point2};
use fleet_core::map::UnknownCells;
use fleet_core::metrics::{MetricsEngine, Record};
use fleet_core::topics::{decode, CmdVelType, Input, Topic};
use fleet_proto::metrics::ExtraMetric;
use fleet_proto::report::{Outcome, Person, RunReport};
use fleet_proto::ros;
use fleet_sim::episode::{Episode, EpisodeConfig};
use fleet_sim::fleet::{self, EpisodeClock, FleetPlan, SimRobot, TaskSource};
use fleet_sim::maps::SimMap;
use fleet_sim::planners::PlannerKind;
use fleet_sim::robot::RobotLimits;
use fleet_tests::{bin, free_port, show_logs, wait_alive, Proc};

fn robots() -> Vec<SimRobot> {
    let plan = FleetPlan {
        robots: 2,
        planners: vec![PlannerKind::Rpp, PlannerKind::Apf],
        maps: vec![Arc::new(SimMap::builtin("room02").expect("built-in map"))],
        tasks: TaskSource::Mrpb,
        runs: Some(2),
        passes: 1,
        seed: 11,
        limits: RobotLimits::default(),
        episode: EpisodeConfig::nav2(3),
        people: vec![3],
        speedup: 8.0,
        clock: EpisodeClock::Reset,
        epoch: 0.0,
    };
    let (robots, skipped) = fleet::assemble(&plan).expect("a fleet");
    assert!(skipped.is_empty());
    robots
        .into_iter()
        .map(|mut r| {
            r.map_lead = Duration::from_millis(500);
            r.match_wait = Duration::from_secs(20);
            r
        })
        .collect()
}

/// The records of each of the robot's episodes, from the truth, with the compute times it
/// published (in order).
fn expected(robot: &SimRobot, field: &DistanceField, compute: &[f64]) -> Vec<Vec<Record>> {
    let mut c = compute.iter();
    robot
        .tasks
        .iter()
        .enumerate()
        .map(|(k, task)| {
            let mut e = Episode::with_planner(
                robot.map.clone(),
                task,
                robot.planner,
                robot.limits,
                robot.episode_of(k),
            )
            .expect("episode");
            let mut records = Vec::new();
            // The people tracker's latest report: its stamp and the people, true positions
            // in the map frame.
            let mut seen: Option<(f64, Vec<Person>)> = None;
            while let Some(t) = e.step() {
                if t.people {
                    let people = e
                        .tracked_people()
                        .iter()
                        .map(|p| Person {
                            x: p.position.x,
                            y: p.position.y,
                            vx: p.velocity.x,
                            vy: p.velocity.y,
                        })
                        .collect();
                    seen = Some((ros::Time::from_seconds(t.time).seconds(), people));
                }
                if t.control.is_some() {
                    let p = Point2::from(t.truth.pose.translation.vector);
                    let at = ros::Time::from_seconds(t.time).seconds();
                    let people = match &seen {
                        Some((stamp, people)) if (at - stamp).abs() <= 0.5 => people.clone(),
                        _ => Vec::new(),
                    };
                    records.push(Record {
                        people,
                        t: ros::Time::from_seconds(t.time).seconds(),
                        x: p.x,
                        y: p.y,
                        theta: geometry::yaw(&t.truth.pose),
                        v: t.odometry.v,
                        omega: t.odometry.omega,
                        d: field.sample(p),
                        c: c.next().copied(),
                    });
                }
            }
            records
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn agents_with_their_defaults_evaluate_nav2_robots_across_resets() {
    let dir = tempfile::tempdir().expect("temp dir");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session = zenoh::open(
        fleet_edge::ZenohArgs::loopback(Some(port), &[])
            .to_config()
            .expect("config"),
    )
    .await
    .expect("session");
    let robots = robots();
    let mut agents = Vec::new();
    for r in &robots {
        agents.push(Proc::spawn(
            &r.name,
            std::process::Command::new(bin("fleet-agent"))
                .args(["run", "--robot", &r.name, "--planner", r.planner.name()])
                .args(["--namespace", &r.name, "--map-name", "room02"])
                .args(["--run-timeout", "100000"])
                .arg("--spool")
                .arg(dir.path().join(&r.name))
                .args(["--connect", &endpoint, "--no-multicast-scouting"])
                .env("RUST_LOG", "info"),
            &dir.path().join(format!("{}.log", r.name)),
        ));
    }
    for r in &robots {
        wait_alive(&session, &fleet_proto::keys::robot_alive("fleet", &r.name)).await;
    }
    let (rtx, rrx) = flume::unbounded::<RunReport>();
    let _reports = session
        .declare_subscriber(fleet_proto::keys::all_reports("fleet"))
        .callback(move |s| {
            if let Ok(r) = serde_json::from_slice(&s.payload().to_bytes()) {
                let _ = rtx.send(r);
            }
        })
        .await
        .expect("subscriber");
    // What each robot publishes: its compute times in order, and its map.
    let (mtx, mrx) = flume::unbounded::<(String, Topic, Input)>();
    let _topics = session
        .declare_subscriber("*/**")
        .callback(move |s| {
            let key = s.key_expr().to_string();
            let Some((robot, topic)) = key.split_once('/') else {
                return;
            };
            let topic = match topic {
                "local_planner/compute_time" => Topic::ComputeTime,
                "map" => Topic::Map,
                _ => return,
            };
            let input = decode(
                topic,
                &s.payload().to_bytes(),
                &s.encoding().to_string(),
                CmdVelType::Auto,
            )
            .expect("the robot's messages decode");
            let _ = mtx.send((robot.to_owned(), topic, input));
        })
        .await
        .expect("subscriber");
    let mut drivers = Vec::new();
    for r in robots.clone() {
        let s = fleet_edge::ZenohArgs::loopback(None, &[port])
            .open()
            .await
            .expect("robot session");
        // The agent's subscriptions reach a new session a little after it opens: what the
        // robot put before would be lost.
        for topic in ["cmd_vel", "odom", "tf"] {
            let key = format!("{}/{topic}", r.name);
            tokio::time::timeout(
                Duration::from_secs(30),
                fleet_tests::wait_for_subscriber(&s, &key),
            )
            .await
            .unwrap_or_else(|_| panic!("no agent subscribes to {key}"));
        }
        drivers.push(tokio::spawn(async move {
            let (tx, rx) = flume::unbounded();
            let result = fleet::drive(s.clone(), r, tx).await;
            let _ = s.close().await;
            result.map(|()| rx.drain().collect::<Vec<_>>())
        }));
    }
    let mut done = Vec::new();
    for d in drivers {
        done.extend(d.await.expect("driver").expect("the robot drives"));
    }
    let reports = fleet_tests::distinct_reports(&rrx, 4, Duration::from_secs(30)).await;
    assert_eq!(
        reports.len(),
        4,
        "reports: {reports:?}\n{}",
        show_logs(dir.path())
    );
    let messages: Vec<(String, Topic, Input)> = mrx.drain().collect();
    for r in &robots {
        let compute: Vec<f64> = messages
            .iter()
            .filter_map(|(name, _, i)| match i {
                Input::ComputeTime(c) if *name == r.name => Some(*c),
                _ => None,
            })
            .collect();
        let grid = messages
            .iter()
            .find_map(|(name, _, i)| match i {
                Input::Map { grid, .. } if *name == r.name => Some(grid.clone()),
                _ => None,
            })
            .expect("the robot's map");
        let field = DistanceField::from_grid(&grid, UnknownCells::Free);
        let want = expected(r, &field, &compute);
        let mut got: Vec<&RunReport> = reports.iter().filter(|k| k.robot == r.name).collect();
        got.sort_by(|a, b| a.run_id.cmp(&b.run_id));
        assert_eq!(got.len(), 2);
        let outcomes: Vec<Outcome> = done
            .iter()
            .filter(|d| d.robot == r.name)
            .map(|d| d.outcome.into())
            .collect();
        for ((report, records), outcome) in got.iter().zip(&want).zip(&outcomes) {
            // The simulator's outcome, which the agent judges itself or hears of.
            assert_eq!(
                report.outcome, *outcome,
                "{}: {}",
                report.run_id, report.reason
            );
            // The agent's defaults: a robot of 0.25 m, people of 0.3 m.
            let mut engine = MetricsEngine::with_robot_radius(0.5, 0.25).expect("d_safe");
            for rec in records {
                engine.push(rec).expect("a valid record");
            }
            assert_eq!(report.records as usize, records.len(), "{}", report.run_id);
            fleet_tests::assert_metrics_close(&report.metrics, &engine.metrics());
            // The social metrics, from the people the simulator's tracker published.
            let social = engine.extra_metrics();
            assert!(social.min_person_distance.is_some(), "{}", report.run_id);
            for metric in ExtraMetric::SOCIAL {
                let (got, want) = (report.extra_metrics.get(metric), social.get(metric));
                let same = match (got, want) {
                    (Some(a), Some(b)) => (a - b).abs() <= 1e-6 * a.abs().max(b.abs()).max(1e-3),
                    (a, b) => a == b,
                };
                assert!(
                    same,
                    "{} {}: {got:?} vs {want:?}",
                    report.run_id,
                    metric.name()
                );
            }
        }
    }
    drop(agents);
}
