//! The aggregator's readers of outside bytes, fuzzed: reports and live records into the
//! sans-IO intake (key and payload both hostile), the statistics' query parameters, and
//! archive files read back and recovered. Nothing may panic; every acknowledgement the intake
//! asks for is of a report it handed to the archive first; reports of any size up to the bound
//! and metric values across the whole f64 range never make a statistic NaN or infinite;
//! queries of any size are parsed or refused. `FLEET_FUZZ_CASES` sets the budget.

use std::collections::BTreeSet;
use std::sync::OnceLock;

use fleet_aggregator::archive::{self, Archive, ArchiveConfig};
use fleet_aggregator::intake::{Action, Intake};
use fleet_fuzz::{config, mutated, mutated_text};
use fleet_proto::report::{Record, RunReport, SampleBatch};
use fleet_proto::stats::StatsFilter;
use proptest::prelude::*;

fn report(robot: &str, run_id: &str) -> RunReport {
    RunReport::builder(robot, run_id, "dwa")
        .map("office02")
        .times(100.0, 110.0)
        .records(2)
        .build()
}

fn batch(robot: &str, run_id: &str, seq: u64) -> SampleBatch {
    SampleBatch {
        robot: robot.into(),
        run_id: run_id.into(),
        map: None,
        seq,
        records: (0..3)
            .map(|k| Record {
                // One record with people, for mutations to work on.
                people: if k == 1 {
                    vec![fleet_proto::report::Person {
                        x: 1.5,
                        y: -0.5,
                        vx: 0.3,
                        vy: 0.0,
                    }]
                } else {
                    Vec::new()
                },
                t: 100.0 + f64::from(k),
                x: f64::from(k),
                y: 0.0,
                theta: 0.0,
                v: 0.5,
                omega: 0.0,
                d: Some(1.0),
                c: Some(0.002),
            })
            .collect(),
        dropped: 0,
        wall_offset: None,
    }
}

fn json<T: serde::Serialize>(value: &T) -> Vec<u8> {
    serde_json::to_vec(value).expect("serialisable")
}

/// One message into the intake: a report or a batch, on a key.
#[derive(Debug, Clone)]
enum Message {
    Report(String, Vec<u8>),
    Samples(String, Vec<u8>),
    /// A batch in CDR, as agents send them.
    SamplesCdr(String, Vec<u8>),
}

fn cdr(batch: &SampleBatch) -> Vec<u8> {
    fleet_proto::record_batch::encode(batch).expect("encodes")
}

fn message() -> impl Strategy<Value = Message> {
    let keys = mutated_text(vec![
        "fleet/robots/bot1/runs/r-1/report".into(),
        "fleet/robots/bot2/runs/r-2/report".into(),
        "fleet/robots/bot1/runs/r-1/samples".into(),
    ]);
    let payloads = mutated(vec![
        json(&report("bot1", "r-1")),
        json(&report("bot2", "r-2")),
        json(&batch("bot1", "r-1", 0)),
        json(&batch("bot1", "r-1", u64::MAX)),
        cdr(&batch("bot1", "r-1", 1)),
        cdr(&batch("bot1", "r-1", 2)),
    ]);
    (0..3u8, keys, payloads).prop_map(|(kind, key, payload)| match kind {
        0 => Message::Report(key, payload),
        1 => Message::Samples(key, payload),
        _ => Message::SamplesCdr(key, payload),
    })
}

/// A finished archive of two reports and a few batches, and its bytes.
fn archive_seed() -> &'static Vec<u8> {
    static SEED: OnceLock<Vec<u8>> = OnceLock::new();
    SEED.get_or_init(|| {
        let dir = tempfile::tempdir().expect("temporary folder");
        let archive = Archive::start(ArchiveConfig::new(dir.path(), "fuzz")).expect("archive");
        for k in 0..4 {
            assert!(archive.samples(&batch("bot1", "r-1", k)));
        }
        for (robot, run) in [("bot1", "r-1"), ("bot2", "r-2")] {
            archive
                .report(report(robot, run), Box::new(|_| {}))
                .expect("archived");
        }
        let files = archive.finish(None).expect("finished");
        std::fs::read(&files[0]).expect("the archive file")
    })
}

proptest! {
    #![proptest_config(config(256))]

    #[test]
    fn intake_messages(messages in proptest::collection::vec(message(), 1..24)) {
        let mut intake = Intake::new("fuzz", "fleet", true);
        let mut archived = BTreeSet::new();
        for m in messages {
            let actions = match m {
                Message::Report(key, payload) => intake.report(&key, &payload),
                Message::Samples(key, payload) => intake.samples(&key, &payload),
                Message::SamplesCdr(key, payload) => intake.samples_cdr(&key, payload),
            };
            let mut queue = actions;
            while let Some(action) = queue.pop() {
                match action {
                    Action::Archive(r) | Action::ArchiveConflict(r) => {
                        archived.insert((r.robot.clone(), r.run_id.clone()));
                        queue.extend(intake.durable(&r.robot, &r.run_id, Ok(())));
                    }
                    Action::Acknowledge(ack) => {
                        prop_assert!(
                            archived.contains(&(ack.robot.clone(), ack.run_id.clone())),
                            "acknowledged without archiving: {ack:?}"
                        );
                        intake.acknowledged();
                    }
                    _ => {}
                }
            }
        }
        let status = serde_json::to_string(intake.status());
        prop_assert!(status.is_ok());
    }

    #[test]
    fn query_parameters(query in mutated_text(vec![
        "planner=dwa,rpp&map=office02&robot=bot1&outcome=reached&since=2026-12-01T00:00:00Z".into(),
        "since=1765000000.5&planner=apf&planner=dwa".into(),
        "outcome=collided,timeout&map=maze".into(),
    ])) {
        let pairs: Vec<(&str, &str)> = query
            .split('&')
            .map(|p| p.split_once('=').unwrap_or((p, "")))
            .collect();
        if let Ok(filter) = StatsFilter::from_query(pairs) {
            let _ = filter.to_query_string();
        }
    }

    #[test]
    fn archive_files(bytes in mutated(vec![archive_seed().clone()])) {
        let dir = tempfile::tempdir().expect("temporary folder");
        let path = dir.path().join("fuzz.mcap");
        std::fs::write(&path, &bytes).expect("written");
        let _ = archive::read_archive(&path);
        let _ = archive::is_finished(&path);
        if archive::recover(&path).is_ok() {
            // What recovery writes is a valid archive.
            prop_assert!(archive::read_archive(&path).is_ok(), "recovered but unreadable");
        }
    }

    #[test]
    fn metric_values_across_the_f64_range(
        values in proptest::collection::vec(
            prop_oneof![
                any::<f64>(),
                (-1e300..1e300f64),
                (0.0..100.0f64),
                Just(f64::MAX),
                Just(1e200),
                Just(1e39),
            ],
            6 * 4,
        ),
        reason in 0..fleet_proto::bounds::MAX_REPORT_BYTES + 1024,
    ) {
        let mut intake = Intake::new("fuzz", "fleet", false);
        for (k, m) in values.chunks(6).enumerate() {
            let mut r = report("bot1", &format!("r-{k}"));
            r.metrics.min_obstacle_distance = Some(m[0]);
            r.metrics.time_in_danger = Some(m[1]);
            r.metrics.travel_time = Some(m[2]);
            r.metrics.mean_planning_time = Some(m[3]);
            r.metrics.path_smoothness = Some(m[4]);
            r.metrics.velocity_smoothness = Some(m[5]);
            if k == 0 {
                r.reason = "x".repeat(reason);
            }
            // JSON carries no NaN or infinity: such a report is not JSON of the type.
            let payload = serde_json::to_vec(&r).unwrap_or_else(|_| b"null".to_vec());
            let key = format!("fleet/robots/bot1/runs/r-{k}/report");
            let _ = intake.report(&key, &payload);
            let run_id = format!("r-{k}");
            let counted = intake.index().get("bot1", &run_id).is_some();
            prop_assert!(payload.len() <= fleet_proto::bounds::MAX_REPORT_BYTES || !counted);
        }
        // Whatever was let in, every statistic is a finite number or undefined.
        let stats = intake.index().query(&StatsFilter::default());
        let json = serde_json::to_value(&stats).expect("statistics as JSON");
        fn finite(v: &serde_json::Value) -> bool {
            match v {
                serde_json::Value::Number(n) => n.as_f64().is_some_and(f64::is_finite),
                serde_json::Value::Array(a) => a.iter().all(|x| !x.is_null() && finite(x)),
                serde_json::Value::Object(o) => o.values().all(finite),
                _ => true,
            }
        }
        prop_assert!(finite(&json), "{json}");
    }

    #[test]
    fn queries_of_any_size(
        items in 0..20_000usize,
        width in 1..24usize,
        name in prop_oneof![Just("task"), Just("planner"), Just("label.stack"), Just("bogus")],
    ) {
        let value: String = (0..items)
            .map(|k| format!("{k:0width$}"))
            .collect::<Vec<_>>()
            .join(",");
        let query = format!("{name}={value}");
        let size = fleet_proto::stats::check_query_size(query.len());
        let parsed = StatsFilter::from_query([(name, value.as_str())]);
        if size.is_ok() && items > 0 && items <= fleet_proto::stats::MAX_QUERY_VALUES
            && value.len() <= fleet_proto::stats::MAX_QUERY_VALUE_BYTES && name != "bogus"
        {
            prop_assert!(parsed.is_ok(), "{parsed:?}");
        }
        if items > fleet_proto::stats::MAX_QUERY_VALUES {
            prop_assert!(parsed.is_err());
        }
    }
}

proptest! {
    #![proptest_config(config(512))]

    /// Mutated batches in CDR: an error or a batch whose columns agree, never a panic; what
    /// `header` and `count` read agrees with the decoded batch.
    #[test]
    fn record_batches(bytes in mutated(vec![
        cdr(&batch("bot1", "r-1", 0)),
        cdr(&SampleBatch { map: Some("office02".into()), ..batch("bot2", "r-2", 7) }),
    ])) {
        let decoded = fleet_proto::record_batch::decode(&bytes);
        let counted = fleet_proto::record_batch::count(&bytes);
        if let Ok(b) = &decoded {
            prop_assert_eq!(counted.ok(), Some(b.records.len()));
            // The header the archive's writer files a batch by names what decode reads.
            let h = fleet_proto::record_batch::header(&bytes).expect("a header");
            prop_assert_eq!(
                (h.robot, h.run_id, h.map),
                (b.robot.as_str(), b.run_id.as_str(), b.map.as_deref())
            );
            let again = fleet_proto::record_batch::encode(b).expect("encodes");
            let back = fleet_proto::record_batch::decode(&again).expect("decodes");
            prop_assert_eq!(back.records.len(), b.records.len());
        }
    }
}
