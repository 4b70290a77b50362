//! The agent's core without a network: acknowledgements genuine and forged, the bounded set
//! of aggregators and the re-offer gate, a crash's checkpoint, field-build coalescing, and
//! reports that wait for their reference path (in order, within a time bound, held on disk).

use std::sync::Arc;
use std::time::{Duration, Instant};

use fleet_agent::node::{Action, Event, FieldSource, Node, NodeConfig, Startup};
use fleet_core::distance::DistanceField;
use fleet_core::map::{GridGeometry, OccupancyGrid, UnknownCells};
use fleet_core::metrics::MetricsEngine;
use fleet_core::runs::{ActiveRun, Output, RunTracker, TrackerConfig};
use fleet_core::topics::Topic;
use fleet_proto::report::{Ack, Outcome, RunReport};
use fleet_proto::ros;

mod common;

const ROBOT: &str = "bot1";
const AGG: &str = "fleet/aggregators/agg1/alive";

fn tracker() -> RunTracker {
    RunTracker::new(TrackerConfig::new(ROBOT, "dwa")).expect("valid settings")
}

/// A node whose runs are named `run-1`, `run-2`, ...
fn node_with(config: NodeConfig, tracker: RunTracker) -> Node {
    let mut n = 0;
    Node::new(config, tracker, move || {
        n += 1;
        format!("run-{n}")
    })
}

fn start(
    node: &mut Node,
    now: Instant,
    spooled: &[&str],
    checkpoint: Option<ActiveRun>,
) -> Vec<Action> {
    node.handle(
        now,
        Event::Start(Box::new(Startup {
            spooled: spooled.iter().map(|s| s.to_string()).collect(),
            checkpoint: Ok(checkpoint),
            held: Vec::new(),
            aggregators: vec![AGG.to_owned()],
            spooled_bytes: Default::default(),
        })),
    )
}

fn ack_payload(robot: &str, run_id: &str, aggregator: &str) -> Vec<u8> {
    serde_json::to_vec(&Ack {
        robot: robot.into(),
        run_id: run_id.into(),
        aggregator: aggregator.into(),
    })
    .expect("json")
}

fn ack(node: &mut Node, now: Instant, key_run: &str, payload: &[u8]) -> Vec<Action> {
    let key = format!("fleet/robots/{ROBOT}/runs/{key_run}/ack");
    node.handle(now, Event::Ack { key: &key, payload })
}

fn removals(actions: &[Action]) -> Vec<(String, String)> {
    actions
        .iter()
        .filter_map(|a| match a {
            Action::Remove { run_id, aggregator } => Some((run_id.clone(), aggregator.clone())),
            _ => None,
        })
        .collect()
}

fn offers(actions: &[Action]) -> usize {
    actions
        .iter()
        .filter(|a| matches!(a, Action::OfferSpool))
        .count()
}

fn stored(actions: &[Action]) -> Vec<RunReport> {
    actions
        .iter()
        .filter_map(|a| match a {
            Action::Store(r) => Some((**r).clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn only_a_known_aggregators_consistent_ack_removes_a_spooled_report() {
    let now = Instant::now();
    let mut node = node_with(NodeConfig::new("fleet"), tracker());
    start(&mut node, now, &["r1", "r2"], None);
    let refused = |node: &Node| node.refusals().acks;

    // From an aggregator never seen: refused, nothing removed.
    let a = ack(&mut node, now, "r1", &ack_payload(ROBOT, "r1", "agg2"));
    assert!(removals(&a).is_empty());
    assert_eq!(refused(&node), 1);
    // Its payload names another run than its key.
    let a = ack(&mut node, now, "r1", &ack_payload(ROBOT, "r2", "agg1"));
    assert!(removals(&a).is_empty());
    assert_eq!(refused(&node), 2);
    // Its payload names another robot.
    let a = ack(&mut node, now, "r1", &ack_payload("bot2", "r1", "agg1"));
    assert!(removals(&a).is_empty());
    assert_eq!(refused(&node), 3);
    // Not JSON at all.
    let a = ack(&mut node, now, "r1", b"\xff\x00 not json");
    assert!(removals(&a).is_empty());
    assert_eq!(refused(&node), 4);
    // On a key of another robot.
    let key = "fleet/robots/bot2/runs/r1/ack";
    let payload = ack_payload(ROBOT, "r1", "agg1");
    let a = node.handle(
        now,
        Event::Ack {
            key,
            payload: &payload,
        },
    );
    assert!(removals(&a).is_empty());
    assert_eq!(refused(&node), 5);
    // A run the spool does not hold: nothing to remove, not a refusal.
    let a = ack(&mut node, now, "r9", &ack_payload(ROBOT, "r9", "agg1"));
    assert!(removals(&a).is_empty());
    assert_eq!(refused(&node), 5);

    // The genuine one removes the report, once.
    let a = ack(&mut node, now, "r1", &ack_payload(ROBOT, "r1", "agg1"));
    assert_eq!(removals(&a), vec![("r1".to_owned(), "agg1".to_owned())]);
    assert!(!node.is_spooled("r1"));
    let a = ack(&mut node, now, "r1", &ack_payload(ROBOT, "r1", "agg1"));
    assert!(removals(&a).is_empty());

    // An aggregator that left acknowledges nothing more.
    node.handle(now, Event::AggregatorDown { key: AGG });
    let a = ack(&mut node, now, "r2", &ack_payload(ROBOT, "r2", "agg1"));
    assert!(removals(&a).is_empty());
    assert!(node.is_spooled("r2"));
    assert_eq!(refused(&node), 6);
}

#[test]
fn aggregators_are_bounded_and_a_burst_of_tokens_offers_the_spool_once_per_period() {
    let t0 = Instant::now();
    let config = NodeConfig {
        max_aggregators: 3,
        ..NodeConfig::new("fleet")
    };
    let mut node = node_with(config, tracker());
    // The start offers what the spool holds at once.
    assert_eq!(offers(&start(&mut node, t0, &["r1"], None)), 1);

    // A burst of tokens within the period: no offer now, one when the period has passed.
    let mut now_offers = 0;
    for k in 0..10 {
        let key = format!("fleet/aggregators/agg-{k}/alive");
        now_offers += offers(&node.handle(
            t0 + Duration::from_secs(1),
            Event::AggregatorUp { key: &key },
        ));
    }
    assert_eq!(now_offers, 0);
    // agg1 from the start and two of the burst; the other eight are refused.
    assert_eq!(node.aggregators().len(), 3);
    assert_eq!(node.refusals().tokens, 8);
    let tick = |node: &mut Node, secs: u64| {
        offers(&node.handle(
            t0 + Duration::from_secs(secs),
            Event::StatusTick { queue_overflows: 0 },
        ))
    };
    assert_eq!(tick(&mut node, 4), 0, "within the period");
    assert_eq!(tick(&mut node, 5), 1, "the period has passed");
    assert_eq!(tick(&mut node, 6), 0, "offered already");

    // A token that names no aggregator is refused.
    node.handle(
        t0,
        Event::AggregatorUp {
            key: "fleet/aggregators/a/b/alive",
        },
    );
    node.handle(
        t0,
        Event::AggregatorUp {
            key: "other/aggregators/x/alive",
        },
    );
    assert_eq!(node.refusals().tokens, 10);
    // A known aggregator that comes up again after the period: offered at once.
    let key = "fleet/aggregators/agg-0/alive";
    assert_eq!(
        offers(&node.handle(t0 + Duration::from_secs(20), Event::AggregatorUp { key })),
        1
    );
}

fn interrupted_run(run_id: &str) -> ActiveRun {
    let mut engine = MetricsEngine::new(0.5).expect("engine");
    for k in 0..3 {
        let t = 100.0 + k as f64;
        let record = fleet_core::metrics::Record {
            people: Vec::new(),
            t,
            x: k as f64,
            y: 0.0,
            theta: 0.0,
            v: 1.0,
            omega: 0.0,
            d: Some(2.0),
            c: None,
        };
        engine.push(&record).expect("a valid record");
    }
    ActiveRun {
        last_time: 102.0,
        seq: 1,
        ..ActiveRun::new(run_id, ROBOT, "dwa", engine, 100.0)
    }
}

#[test]
fn a_run_a_crash_interrupted_is_stored_aborted_with_its_metrics() {
    let now = Instant::now();
    let mut node = node_with(NodeConfig::new("fleet"), tracker());
    let actions = start(&mut node, now, &[], Some(interrupted_run("run-x")));
    let reports = stored(&actions);
    assert_eq!(reports.len(), 1);
    let r = &reports[0];
    assert_eq!(r.run_id, "run-x");
    assert_eq!(r.outcome, Outcome::Aborted);
    assert!(r.reason.contains("restarted"), "{}", r.reason);
    // Three records 1 m apart, 1 s apart: 2 s, as counted by hand.
    assert_eq!(r.records, 3);
    assert_eq!(r.metrics.travel_time, Some(2.0));
    // Stored first, then (once durable) published: nothing before the spool holds it.
    assert!(!actions.iter().any(|a| matches!(a, Action::Publish { .. })));
    let published = node.handle(now, Event::ReportSpooled(Box::new(r.clone())));
    assert!(matches!(
        &published[..],
        [Action::Publish { key, report }] if key == "fleet/robots/bot1/runs/run-x/report" && report.run_id == "run-x"
    ));
    assert!(node.is_spooled("run-x"));
}

#[test]
fn a_checkpoint_whose_report_is_spooled_is_dropped() {
    let now = Instant::now();
    let mut node = node_with(NodeConfig::new("fleet"), tracker());
    let actions = start(
        &mut node,
        now,
        &["run-done"],
        Some(interrupted_run("run-done")),
    );
    assert!(stored(&actions).is_empty());
    assert!(actions.iter().any(|a| matches!(a, Action::ClearCheckpoint)));
}

fn grid_cdr(w: u32, h: u32, marker: u32) -> Vec<u8> {
    // An obstacle at column `marker` of the bottom row tells the grids apart.
    let msg = common::map_msg(w, h, |col, row| row == 0 && col == marker);
    ros::encode(&msg).expect("cdr")
}

fn map_message(node: &mut Node, now: Instant, payload: &[u8]) -> Vec<Action> {
    node.handle(
        now,
        Event::Message {
            topic: Topic::Map,
            payload,
            encoding: "application/cdr",
            received: 1.7e9,
        },
    )
}

#[test]
fn a_costmap_equal_to_the_last_built_takes_its_field_without_a_build() {
    let now = Instant::now();
    let mut config = TrackerConfig::new(ROBOT, "dwa");
    config.distance_source = fleet_core::runs::DistanceSource::LocalCostmap;
    let tracker = RunTracker::new(config).expect("valid settings");
    let mut node = node_with(NodeConfig::new("fleet"), tracker);
    // The builds a costmap asks for, performed as the edge does and handed back.
    let costmap = |node: &mut Node, marker: u32| -> usize {
        let payload = grid_cdr(30, 30, marker);
        let jobs: Vec<_> = node
            .handle(now, cdr_message(Topic::Costmap, &payload))
            .into_iter()
            .filter_map(|a| match a {
                Action::BuildField { job, .. } => Some(job),
                _ => None,
            })
            .collect();
        let n = jobs.len();
        for job in jobs {
            node.handle(now, Event::FieldBuilt(job.build()));
        }
        n
    };
    assert_eq!(costmap(&mut node, 1), 1);
    assert!(node.tracker().has_field());
    // The same cells again (a robot standing still): no build.
    assert_eq!(costmap(&mut node, 1), 0);
    assert_eq!(costmap(&mut node, 1), 0);
    // Other cells: built, and then the first ones are no longer the last built.
    assert_eq!(costmap(&mut node, 2), 1);
    assert_eq!(costmap(&mut node, 1), 1);
    assert_eq!(costmap(&mut node, 1), 0);
}

#[test]
fn large_grids_build_one_at_a_time_and_only_the_newest_waits() {
    let now = Instant::now();
    let config = NodeConfig {
        inline_field_cells: 1000,
        ..NodeConfig::new("fleet")
    };
    let mut node = node_with(config, tracker());
    let builds = |actions: Vec<Action>| -> Vec<(u32, bool, fleet_agent::node::FieldJob)> {
        actions
            .into_iter()
            .filter_map(|a| match a {
                Action::BuildField { job, inline } => {
                    let marker = job.grid.data.iter().position(|&c| c == 100).unwrap_or(0);
                    Some((marker as u32, inline, job))
                }
                _ => None,
            })
            .collect()
    };
    // 40 x 40 = 1600 cells: off the record path.
    let first = builds(map_message(&mut node, now, &grid_cdr(40, 40, 1)));
    assert_eq!(first.len(), 1);
    assert_eq!((first[0].0, first[0].1), (1, false));
    // Two more while it builds: neither goes now.
    assert!(builds(map_message(&mut node, now, &grid_cdr(40, 40, 2))).is_empty());
    assert!(builds(map_message(&mut node, now, &grid_cdr(40, 40, 3))).is_empty());
    assert!(!node.tracker().has_field());
    // The first is built: in use, and the newest of those that waited goes next.
    let (_, _, job) = first.into_iter().next().expect("a build");
    let next = builds(node.handle(now, Event::FieldBuilt(job.build())));
    assert!(node.tracker().has_field());
    assert_eq!(next.len(), 1);
    assert_eq!((next[0].0, next[0].1), (3, false));
    let (_, _, job) = next.into_iter().next().expect("a build");
    assert!(builds(node.handle(now, Event::FieldBuilt(job.build()))).is_empty());

    // A small grid is built inline, every time.
    for marker in [5, 6] {
        let small = builds(map_message(&mut node, now, &grid_cdr(20, 20, marker)));
        assert_eq!(small.len(), 1);
        assert!(small[0].1, "inline");
    }
    // The same map again (a bridge's replay, then its cache): one message, no build.
    let maps = node.tracker().counters().messages().get("map").copied();
    assert!(builds(map_message(&mut node, now, &grid_cdr(20, 20, 6))).is_empty());
    assert_eq!(
        node.tracker().counters().messages().get("map").copied(),
        maps
    );
    assert_eq!(node.refusals().repeated_latched, 1);
    // A grid beyond the limit is refused and counted.
    let mut node = node_with(
        NodeConfig {
            max_grid_cells: 100,
            ..NodeConfig::new("fleet")
        },
        tracker(),
    );
    assert!(builds(map_message(&mut node, now, &grid_cdr(20, 20, 5))).is_empty());
    assert_eq!(node.refusals().messages.get("map"), Some(&1));
    assert_eq!(
        node.tracker().counters().rejected_messages.get("map"),
        Some(&1)
    );
}

/// A 20 m x 20 m map of 0.1 m cells with a wall across x = 10 m from y = 0 to y = 15 m.
fn walled_field() -> Arc<DistanceField> {
    let (w, h) = (200u32, 200u32);
    let cells = (0..w * h)
        .map(|k| {
            let (i, j) = (k % w, k / w);
            if i == 100 && j < 150 {
                100
            } else {
                0
            }
        })
        .collect();
    let geometry = GridGeometry {
        resolution: 0.1,
        width: w,
        height: h,
        origin: fleet_core::geometry::Pose2::identity(),
    };
    let grid = OccupancyGrid::new(geometry, cells).expect("grid");
    Arc::new(DistanceField::from_grid(&grid, UnknownCells::Free))
}

fn cdr_message<'a>(topic: Topic, payload: &'a [u8]) -> Event<'a> {
    Event::Message {
        topic,
        payload,
        encoding: "application/cdr",
        received: 1.7e9,
    }
}

/// The robot's messages of one run along y = 17 m (beyond the wall's end) from x = 5 m to
/// its goal at x = 15 m: a goal, then odometry at 10 Hz, 1 m/s, each followed by a command.
fn run_messages(t0: f64) -> Vec<(Topic, Vec<u8>)> {
    let mut out = Vec::new();
    let goal = ros::PoseStamped {
        header: ros::Header::at(t0, "map"),
        pose: ros::Pose {
            position: ros::Point {
                x: 15.0,
                y: 17.0,
                z: 0.0,
            },
            orientation: ros::Quaternion::from_yaw(0.0),
        },
    };
    out.push((Topic::Goal, ros::encode(&goal).expect("cdr")));
    for k in 0..=100 {
        let t = t0 + 0.1 * k as f64;
        let x = 5.0 + 0.1 * k as f64;
        let odom = ros::Odometry::planar(ros::Header::at(t, "map"), x, 17.0, 0.0, 1.0, 0.0);
        out.push((Topic::Odometry, ros::encode(&odom).expect("cdr")));
        out.push((
            Topic::CmdVel,
            ros::encode(&ros::Twist::default()).expect("cdr"),
        ));
    }
    out
}

fn feed(node: &mut Node, now: Instant, messages: &[(Topic, Vec<u8>)]) -> Vec<Action> {
    let mut out = Vec::new();
    for (topic, payload) in messages {
        out.extend(node.handle(now, cdr_message(*topic, payload)));
    }
    out
}

/// The same messages through a tracker that computes the reference where the run ends.
fn offline_report(field: &Arc<DistanceField>, messages: &[(Topic, Vec<u8>)]) -> RunReport {
    let mut t = tracker();
    t.set_field(field.clone());
    // The wall clock the node's edge gave each message.
    t.set_wall_time(1.7e9);
    let mut reports = Vec::new();
    for (topic, payload) in messages {
        let input = fleet_core::topics::decode(
            *topic,
            payload,
            "application/cdr",
            fleet_core::topics::CmdVelType::Auto,
        )
        .expect("decodes");
        for o in t.handle(input, || "run".to_owned()) {
            if let Output::RunEnded(r) = o {
                reports.push(*r);
            }
        }
    }
    assert_eq!(reports.len(), 1);
    reports.remove(0)
}

fn reference_asks(actions: &[Action]) -> Vec<(String, fleet_core::runs::ReferenceJob, Instant)> {
    actions
        .iter()
        .filter_map(|a| match a {
            Action::ComputeReference {
                run_id,
                job,
                deadline,
            } => Some((run_id.clone(), job.clone(), *deadline)),
            _ => None,
        })
        .collect()
}

#[test]
fn a_report_waits_for_its_reference_and_equals_the_report_computed_at_the_end() {
    let now = Instant::now();
    let field = walled_field();
    let mut t = tracker();
    t.set_field(field.clone());
    let mut node = node_with(NodeConfig::new("fleet"), t);
    let messages = run_messages(1000.0);
    let actions = feed(&mut node, now, &messages);
    // The run reached its goal, yet nothing is stored: its report waits, held on disk.
    assert!(stored(&actions).is_empty());
    assert!(node.tracker().active().is_none());
    assert_eq!(node.waiting(), 1);
    let held: Vec<_> = actions
        .iter()
        .filter_map(|a| match a {
            Action::Hold(r) => Some(r.run_id.clone()),
            _ => None,
        })
        .collect();
    let asks = reference_asks(&actions);
    assert_eq!(asks.len(), 1);
    assert_eq!(held, vec![asks[0].0.clone()]);
    assert_eq!(asks[0].2, now + fleet_agent::node::REFERENCE_TIMEOUT);

    // The search, as the edge runs it; then the report.
    let (run_id, job, _) = asks.into_iter().next().expect("an ask");
    let length = job.compute_until(|| false);
    let actions = node.handle(
        now,
        Event::ReferenceComputed {
            run_id: run_id.clone(),
            length,
        },
    );
    let reports = stored(&actions);
    assert_eq!(reports.len(), 1);
    let mut report = reports.into_iter().next().expect("a report");
    assert_eq!(report.run_id, run_id);
    assert!(report.reference_unavailable.is_none());
    // From x = 5 m to the goal's disk (0.3 m) at x = 15 m along a free row: 9.7 m, within
    // the grid's half cell at each end.
    let reference = report.reference_length.expect("a reference");
    // Grid paths join cell centres: at most a diagonal step and a half cell's diagonal at
    // each end more than the straight line.
    assert!((9.7..=9.9).contains(&reference), "{reference}");
    assert!(report.extra_metrics.path_efficiency.is_some());
    assert!(report.extra_metrics.barn_score.is_some());

    // Equal to the report of a tracker that computed the reference where the run ended.
    let mut offline = offline_report(&field, &messages);
    offline.run_id = report.run_id.clone();
    report.agent = offline.agent.clone();
    assert_eq!(report, offline);
}

#[test]
fn reports_leave_in_order_one_search_at_a_time_and_an_overdue_one_says_why() {
    let t0 = Instant::now();
    let field = walled_field();
    let mut t = tracker();
    t.set_field(field);
    let config = NodeConfig {
        reference_timeout: Duration::from_secs(10),
        ..NodeConfig::new("fleet")
    };
    let mut node = node_with(config, t);
    let first = run_messages(1000.0);
    let second = run_messages(1011.0);
    let a = feed(&mut node, t0, &first);
    let b = feed(&mut node, t0 + Duration::from_secs(1), &second);
    let asks_a = reference_asks(&a);
    assert_eq!(asks_a.len(), 1);
    // The second run waits for the first's search to end before its own starts.
    assert!(reference_asks(&b).is_empty());
    assert_eq!(node.waiting(), 2);

    // The first's search overruns its bound: at the tick after its deadline its report goes
    // without a reference, saying why, and the second's search starts.
    let tick = node.handle(
        t0 + Duration::from_secs(10),
        Event::StatusTick { queue_overflows: 0 },
    );
    let reports = stored(&tick);
    assert_eq!(reports.len(), 1, "{reports:#?}");
    assert_eq!(reports[0].run_id, asks_a[0].0);
    assert!(reports[0].reference_length.is_none());
    assert!(reports[0].extra_metrics.path_efficiency.is_none());
    assert!(reports[0].extra_metrics.barn_score.is_none());
    let why = reports[0]
        .reference_unavailable
        .as_deref()
        .expect("a reason");
    assert!(why.contains("within 10 s"), "{why}");
    // The search of the first is still running: the second's waits for it.
    assert!(reference_asks(&tick).is_empty());
    // The stopped search comes back: the second's starts now.
    let back = node.handle(
        t0 + Duration::from_secs(10),
        Event::ReferenceComputed {
            run_id: asks_a[0].0.clone(),
            length: Err(fleet_core::reference::Stopped),
        },
    );
    assert!(stored(&back).is_empty(), "stored once only");
    let asks_b = reference_asks(&back);
    assert_eq!(asks_b.len(), 1);
    let length = asks_b[0].1.compute();
    let done = node.handle(
        t0 + Duration::from_secs(11),
        Event::ReferenceComputed {
            run_id: asks_b[0].0.clone(),
            length: Ok(length),
        },
    );
    let reports = stored(&done);
    assert_eq!(reports.len(), 1);
    assert_eq!(reports[0].reference_length, length);
    assert!(length.is_some());
    assert_eq!(node.waiting(), 0);
}

#[test]
fn a_run_without_a_reference_waits_behind_one_that_has_one() {
    let now = Instant::now();
    let field = walled_field();
    let mut t = tracker();
    t.set_field(field);
    let mut node = node_with(NodeConfig::new("fleet"), t);
    let a = feed(&mut node, now, &run_messages(1000.0));
    let (run_a, job, _) = reference_asks(&a).into_iter().next().expect("an ask");
    // A run that ends with no record has no start, hence no reference: ready at once, yet
    // stored after the first.
    let goal = |x: f64| {
        let g = ros::PoseStamped {
            header: ros::Header::at(3000.0, "map"),
            pose: ros::Pose {
                position: ros::Point { x, y: 5.0, z: 0.0 },
                orientation: ros::Quaternion::from_yaw(0.0),
            },
        };
        ros::encode(&g).expect("cdr")
    };
    node.handle(now, cdr_message(Topic::Goal, &goal(3.0)));
    let replaced = node.handle(now, cdr_message(Topic::Goal, &goal(4.0)));
    assert!(stored(&replaced).is_empty());
    assert_eq!(node.waiting(), 2);
    let done = node.handle(
        now,
        Event::ReferenceComputed {
            run_id: run_a.clone(),
            length: Ok(job.compute()),
        },
    );
    let ids: Vec<_> = stored(&done).into_iter().map(|r| r.run_id).collect();
    assert_eq!(ids.len(), 2);
    assert_eq!(ids[0], run_a);
}

#[test]
fn reports_held_by_a_previous_agent_are_stored_saying_why_they_have_no_reference() {
    let now = Instant::now();
    let mut node = node_with(NodeConfig::new("fleet"), tracker());
    let held = RunReport::builder(ROBOT, "run-held", "dwa").build();
    let already = RunReport::builder(ROBOT, "run-spooled", "dwa").build();
    let actions = node.handle(
        now,
        Event::Start(Box::new(Startup {
            spooled: vec!["run-spooled".into()],
            checkpoint: Ok(Some(interrupted_run("run-held"))),
            held: vec![held, already],
            aggregators: Vec::new(),
            spooled_bytes: Default::default(),
        })),
    );
    let reports = stored(&actions);
    // The held report once (its checkpoint is not a second run), the spooled one released.
    assert_eq!(reports.len(), 1);
    assert_eq!(reports[0].run_id, "run-held");
    let why = reports[0]
        .reference_unavailable
        .as_deref()
        .expect("a reason");
    assert!(why.contains("restarted"), "{why}");
    assert!(actions.iter().any(|a| matches!(a, Action::ClearCheckpoint)));
    assert!(actions
        .iter()
        .any(|a| matches!(a, Action::Release { run_id } if run_id == "run-spooled")));
}

#[test]
fn after_shutdown_messages_are_not_part_of_the_run_and_the_node_is_done_once_stored() {
    let now = Instant::now();
    let field = walled_field();
    let mut t = tracker();
    t.set_field(field);
    let mut node = node_with(NodeConfig::new("fleet"), t);
    let messages = run_messages(1000.0);
    // Half the run, then the agent stops: the run ends aborted and waits for its reference.
    feed(&mut node, now, &messages[..100]);
    let actions = node.handle(now, Event::Shutdown);
    assert!(!node.is_done());
    let (run_id, job, _) = reference_asks(&actions).into_iter().next().expect("an ask");
    // What comes after the shutdown is not taken.
    let before = node.tracker().counters().messages();
    feed(&mut node, now, &messages[100..]);
    assert_eq!(node.tracker().counters().messages(), before);
    let done = node.handle(
        now,
        Event::ReferenceComputed {
            run_id,
            length: Ok(job.compute()),
        },
    );
    let reports = stored(&done);
    assert_eq!(reports.len(), 1);
    assert_eq!(reports[0].outcome, Outcome::Aborted);
    assert!(node.is_done());
}

#[test]
fn live_records_that_cannot_go_are_counted_in_the_status_and_the_report() {
    let now = Instant::now();
    let mut t = tracker();
    t.set_field(walled_field());
    let mut node = node_with(NodeConfig::new("fleet"), t);
    let messages = run_messages(1000.0);
    feed(&mut node, now, &messages[..41]);
    let batch = node.handle(now, Event::BatchTick);
    // Kept in the spool first, then published.
    assert!(matches!(&batch[0], Action::SpoolSamples(b) if b.records.len() == 20));
    let n = match &batch[1..] {
        [Action::PublishSamples { key, batch }] => {
            assert_eq!(
                key,
                &format!("fleet/robots/{ROBOT}/runs/{}/samples", batch.run_id)
            );
            batch.records.len() as u64
        }
        other => panic!("one batch, got {other:?}"),
    };
    // 20 odometry-command pairs after the goal: 20 records.
    assert_eq!(n, 20);
    node.handle(now, Event::SamplesDropped(n));
    let status = node.handle(now, Event::StatusTick { queue_overflows: 7 });
    let status = status
        .iter()
        .find_map(|a| match a {
            Action::PublishStatus { key, status } => Some((key.clone(), status.clone())),
            _ => None,
        })
        .expect("a status");
    assert_eq!(status.0, format!("fleet/robots/{ROBOT}/status"));
    assert_eq!(status.1.samples_dropped, 20);
    assert_eq!(status.1.queue_overflows, 7);
    assert_eq!(node.tracker().active().map(|r| r.samples_dropped), Some(20));
    let _ = FieldSource::Map;
}

#[test]
fn reports_queued_behind_a_reference_are_bounded() {
    let now = Instant::now();
    let mut t = tracker();
    t.set_field(walled_field());
    let config = NodeConfig {
        max_queued: 3,
        ..NodeConfig::new("fleet")
    };
    let mut node = node_with(config, t);
    let a = feed(&mut node, now, &run_messages(1000.0));
    let (run_a, ..) = reference_asks(&a).into_iter().next().expect("an ask");
    // Goal after goal: each run without a record ends when the next goal comes, ready at
    // once yet queued behind the first.
    let goal = |k: u32| {
        let g = ros::PoseStamped {
            header: ros::Header::at(3000.0 + f64::from(k), "map"),
            pose: ros::Pose {
                position: ros::Point {
                    x: 3.0,
                    y: 5.0,
                    z: 0.0,
                },
                orientation: ros::Quaternion::from_yaw(0.0),
            },
        };
        ros::encode(&g).expect("cdr")
    };
    let mut out = Vec::new();
    for k in 0..3 {
        out.extend(node.handle(now, cdr_message(Topic::Goal, &goal(k))));
    }
    assert_eq!(node.waiting(), 3, "the first and two runs behind it");
    assert!(stored(&out).is_empty());
    // The third run behind it passes the bound: the first goes without its reference, and
    // every report leaves in order.
    out = node.handle(now, cdr_message(Topic::Goal, &goal(3)));
    let reports = stored(&out);
    assert_eq!(reports.len(), 4);
    assert_eq!(reports[0].run_id, run_a);
    let why = reports[0]
        .reference_unavailable
        .as_deref()
        .expect("a reason");
    assert!(why.contains("more than 3 reports"), "{why}");
    assert!(reports[1..]
        .iter()
        .all(|r| r.reference_unavailable.is_none()));
    assert_eq!(node.waiting(), 0);
}

#[test]
fn a_robot_that_goes_silent_ends_its_run_and_its_map_names_the_runs() {
    let now = Instant::now();
    let mut node = node_with(NodeConfig::new("fleet"), tracker());
    // The map, built inline: the runs' map is its identity (no --map-name).
    let map = grid_cdr(20, 20, 3);
    let mut built = None;
    for a in map_message(&mut node, now, &map) {
        if let Action::BuildField { job, .. } = a {
            built = Some(job.build());
        }
    }
    let built = built.expect("a build");
    let identity = built.identity.clone().expect("a map's identity");
    let decoded =
        fleet_core::topics::decode(Topic::Map, &map, "", fleet_core::topics::CmdVelType::Auto);
    match decoded {
        Ok(fleet_core::topics::Input::Map { grid, .. }) => assert_eq!(grid.identity(), identity),
        other => panic!("{other:?}"),
    }
    node.handle(now, Event::FieldBuilt(built));
    let messages = run_messages(1000.0);
    feed(&mut node, now, &messages[..40]);
    assert!(node.tracker().active().is_some());
    // Status ticks while the robot is silent: at 29 s nothing, at 30 s the run ends.
    let tick = |node: &mut Node, secs: u64| {
        node.handle(
            now + Duration::from_secs(secs),
            Event::StatusTick { queue_overflows: 0 },
        )
    };
    let quiet = tick(&mut node, 29);
    assert!(node.tracker().active().is_some());
    let status = quiet.iter().find_map(|a| match a {
        Action::PublishStatus { status, .. } => Some(status.clone()),
        _ => None,
    });
    assert_eq!(status.and_then(|s| s.silent_for), Some(29.0));
    let actions = tick(&mut node, 31);
    assert!(node.tracker().active().is_none());
    // The report waits for its reference path (it has a map and a start), then goes.
    let (run_id, job, _) = reference_asks(&actions).into_iter().next().expect("an ask");
    let done = node.handle(
        now + Duration::from_secs(31),
        Event::ReferenceComputed {
            run_id,
            length: Ok(job.compute()),
        },
    );
    let reports = stored(&done);
    assert_eq!(reports.len(), 1);
    let r = &reports[0];
    assert_eq!(r.outcome, Outcome::Aborted);
    assert!(
        r.reason.contains("no message from the robot for 31 s"),
        "{}",
        r.reason
    );
    assert_eq!(r.map.as_deref(), Some(identity.as_str()));
    assert_eq!(r.started_wall, Some(1.7e9));
}

#[test]
fn the_status_says_how_many_goal_statuses_were_not_read() {
    let now = Instant::now();
    let mut node = node_with(NodeConfig::new("fleet"), tracker());
    // A status array of 300 goals, all finished: the agent reads the first 256 of it.
    let statuses = ros::GoalStatusArray {
        status_list: (0..300_u32)
            .map(|i| {
                let mut goal_id = [0_u8; 16];
                goal_id[..4].copy_from_slice(&i.to_le_bytes());
                ros::GoalStatus {
                    goal_info: ros::GoalInfo {
                        goal_id,
                        stamp: ros::Time::from_seconds(10.0),
                    },
                    status: ros::goal_status::SUCCEEDED,
                }
            })
            .collect(),
    };
    let bytes = ros::encode(&statuses).expect("cdr");
    node.handle(now, cdr_message(Topic::NavigateToPoseStatus, &bytes));
    let status = node
        .handle(now, Event::StatusTick { queue_overflows: 0 })
        .into_iter()
        .find_map(|a| match a {
            Action::PublishStatus { status, .. } => Some(status),
            _ => None,
        })
        .expect("a status");
    assert_eq!(status.ignored_goal_statuses, 300 - 256);
    assert!(
        node.tracker().active().is_none(),
        "finished goals begin no run"
    );
}

/// The live records that the spool keeps with a run's report are bounded in all: with the
/// spool nearly full, a run's records are published but not kept, and its report says how
/// many; once the spooled run is acknowledged, the next run's are kept again.
#[test]
fn the_spool_keeps_live_records_within_its_bound_and_the_report_says_what_it_did_not() {
    let now = Instant::now();
    let mut t = tracker();
    t.set_field(walled_field());
    let mut node = node_with(NodeConfig::new("fleet"), t);
    // Room for 30 records without people (200 bytes each as the node counts them).
    let room = 30 * 200;
    node.handle(
        now,
        Event::Start(Box::new(Startup {
            spooled: vec!["old".into()],
            checkpoint: Ok(None),
            held: Vec::new(),
            aggregators: vec![AGG.to_owned()],
            spooled_bytes: [(
                "old".to_owned(),
                fleet_agent::node::MAX_SPOOLED_BYTES - room,
            )]
            .into(),
        })),
    );
    let spooled_and_published = |actions: &[Action]| -> (u64, u64) {
        let count = |b: &fleet_proto::report::SampleBatch| b.records.len() as u64;
        actions.iter().fold((0, 0), |(k, p), a| match a {
            Action::SpoolSamples(b) => (k + count(b), p),
            Action::PublishSamples { batch, .. } => (k, p + count(batch)),
            _ => (k, p),
        })
    };
    // Run 1: 20 records fit in the room left, the next 20 do not, nor what follows.
    let messages = run_messages(1000.0);
    let mut out = feed(&mut node, now, &messages[..41]);
    out.extend(node.handle(now, Event::BatchTick));
    out.extend(feed(&mut node, now, &messages[41..81]));
    out.extend(node.handle(now, Event::BatchTick));
    out.extend(feed(&mut node, now, &messages[81..]));
    out.extend(node.handle(now, Event::BatchTick));
    let finish = |node: &mut Node, out: &mut Vec<Action>| {
        for (run_id, job, _) in reference_asks(out) {
            let length = Ok(job.compute());
            out.extend(node.handle(now, Event::ReferenceComputed { run_id, length }));
        }
    };
    finish(&mut node, &mut out);
    let reports = stored(&out);
    let (kept, published) = spooled_and_published(&out);
    assert_eq!(reports.len(), 1);
    let r = &reports[0];
    assert_eq!(published, r.records, "every record is published");
    assert_eq!(kept, 20);
    assert_eq!(r.records_not_spooled, r.records - 20);
    // The old run acknowledged: its records leave the spool, and the next run's are kept.
    let key = format!("fleet/robots/{ROBOT}/runs/old/ack");
    let acked = node.handle(
        now,
        Event::Ack {
            key: &key,
            payload: &ack_payload(ROBOT, "old", "agg1"),
        },
    );
    assert!(acked
        .iter()
        .any(|a| matches!(a, Action::Remove { run_id, .. } if run_id == "old")));
    let mut out = feed(&mut node, now, &run_messages(2000.0));
    out.extend(node.handle(now, Event::BatchTick));
    finish(&mut node, &mut out);
    let reports = stored(&out);
    let (kept, published) = spooled_and_published(&out);
    assert_eq!(reports.len(), 1);
    assert_eq!((kept, published), (reports[0].records, reports[0].records));
    assert_eq!(reports[0].records_not_spooled, 0);
}
