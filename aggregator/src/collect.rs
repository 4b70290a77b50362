//! The aggregator's Zenoh edge: collects every robot's reports and live records, archives
//! them, acknowledges each report once it is durable, catches up with agents' spools, follows
//! robots through their liveliness tokens, and answers statistics and run queries.
//!
//! Each run counts once, whatever is delivered twice: the report path dedupes on
//! `(robot, run_id)` through the [`StatsIndex`]; a report seen again is acknowledged again (its
//! agent may have missed the first acknowledgement) and not counted.

use std::collections::{BTreeMap, BTreeSet};
use std::future::Future;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use fleet_proto::keys::{self, RobotKey};
use fleet_proto::report::{Ack, RunReport, SampleBatch};
use fleet_proto::stats::StatsFilter;
use serde::Serialize;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::Session;

use crate::archive::{Archive, ArchiveError, DurableFn, NotDurable};
use crate::stats::{Inserted, StatsIndex};

/// Where the collector puts what it receives. The archive implements it; the collector only
/// needs to know when a report is durable, to acknowledge it.
pub trait Sink: Send + Sync + 'static {
    /// Queues a report; `durable` is called once it is safely on disk (or with the reason
    /// that kept it off). Returns an error if the report could not even be queued; `durable`
    /// is then not called.
    fn report(&self, report: RunReport, durable: DurableFn) -> Result<(), ArchiveError>;
    /// Queues live records; returns false if they were dropped (counted by the sink).
    fn samples(&self, batch: SampleBatch) -> bool;
    /// Why the sink stopped taking reports for good, if it did (a full disk, say).
    fn failure(&self) -> Option<Arc<ArchiveError>> {
        None
    }
}

impl Sink for Archive {
    fn report(&self, report: RunReport, durable: DurableFn) -> Result<(), ArchiveError> {
        Archive::report(self, report, durable)
    }

    fn samples(&self, batch: SampleBatch) -> bool {
        Archive::samples(self, batch)
    }

    fn failure(&self) -> Option<Arc<ArchiveError>> {
        Archive::failure(self)
    }
}

/// The aggregator's settings.
#[derive(Debug, Clone)]
pub struct CollectorOptions {
    /// This aggregator's name (its liveliness token and acknowledgements carry it).
    pub name: String,
    pub prefix: String,
    /// How often to ask the agents' spools for reports not seen yet.
    pub resync_period: Duration,
    /// How long to wait for the agents' answers to a spool query.
    pub query_timeout: Duration,
    /// Received messages that may wait for the collector; more are dropped and counted.
    pub queue_capacity: usize,
    /// Runs already archived (read back from earlier sessions' files): counted from the
    /// start, acknowledged again if an agent offers them.
    pub preload: Vec<RunReport>,
}

impl CollectorOptions {
    pub fn new(name: impl Into<String>) -> CollectorOptions {
        CollectorOptions {
            name: name.into(),
            prefix: keys::DEFAULT_PREFIX.to_owned(),
            resync_period: Duration::from_secs(10),
            query_timeout: Duration::from_secs(5),
            queue_capacity: 65536,
            preload: Vec::new(),
        }
    }
}

/// What the collector counted; served on `<prefix>/aggregators/<name>/status`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CollectorStatus {
    pub name: String,
    /// Runs collected (each once).
    pub runs: u64,
    /// Reports received again (counted once).
    pub duplicate_reports: u64,
    /// Reports for a known run with different content (the first is kept).
    pub conflicting_reports: u64,
    /// Messages on the fleet keys that were not valid reports or record batches, by key kind.
    pub rejected: BTreeMap<String, u64>,
    /// Live-record batches received.
    pub sample_batches: u64,
    /// Live records received.
    pub samples: u64,
    /// Batches missing by their sequence numbers (lost on the way).
    pub sample_batches_lost: u64,
    /// Live records the agents said they could not send.
    pub samples_dropped_by_agents: u64,
    /// Live records the archive could not take.
    pub samples_dropped_by_archive: u64,
    /// Messages dropped because the collector's queue was full.
    pub queue_overflows: u64,
    /// Robots whose agent is up now.
    pub robots_up: BTreeSet<String>,
    /// Reports archived and acknowledged.
    pub acknowledged: u64,
    /// Runs counted although the archive could not take their report: not acknowledged, so
    /// their agents keep them.
    pub not_archived: u64,
    /// Why the archive stopped, if it did; from then on reports are counted, not acknowledged.
    pub archive_error: Option<String>,
}

/// State shared between the collector's tasks and its queryables.
pub struct Shared {
    pub index: Mutex<StatsIndex>,
    pub status: Mutex<CollectorStatus>,
}

enum Event {
    Report {
        key: String,
        payload: Vec<u8>,
    },
    Samples {
        key: String,
        payload: Vec<u8>,
    },
    Durable {
        report: Box<RunReport>,
        result: Result<(), NotDurable>,
    },
    RobotUp(String),
    RobotDown(String),
    Resync,
}

/// Runs the collector until `shutdown` resolves. Returns the shared state (index and
/// counters) so that the caller can write the session's final statistics.
pub async fn run(
    session: Session,
    options: CollectorOptions,
    sink: Option<Arc<dyn Sink>>,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<Arc<Shared>> {
    let mut o = options;
    keys::check_chunk("aggregator name", &o.name)?;
    keys::check_prefix(&o.prefix)?;
    let mut index = StatsIndex::new();
    let preloaded = std::mem::take(&mut o.preload);
    let mut runs = 0;
    for report in preloaded {
        if index.insert(report) == Inserted::New {
            runs += 1;
        }
    }
    let shared = Arc::new(Shared {
        index: Mutex::new(index),
        status: Mutex::new(CollectorStatus {
            name: o.name.clone(),
            runs,
            ..CollectorStatus::default()
        }),
    });
    let (tx, rx) = flume::bounded::<Event>(o.queue_capacity);
    let overflow = {
        let shared = shared.clone();
        move || {
            if let Ok(mut s) = shared.status.lock() {
                s.queue_overflows += 1;
            }
        }
    };

    let mut subscribers = Vec::new();
    for (pattern, is_report) in [
        (keys::all_reports(&o.prefix), true),
        (keys::all_samples(&o.prefix), false),
    ] {
        let (tx, overflow) = (tx.clone(), overflow.clone());
        let sub = session
            .declare_subscriber(&pattern)
            .callback(move |sample| {
                let key = sample.key_expr().to_string();
                let payload = sample.payload().to_bytes().into_owned();
                let event = if is_report {
                    Event::Report { key, payload }
                } else {
                    Event::Samples { key, payload }
                };
                if tx.try_send(event).is_err() {
                    overflow();
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("cannot subscribe to {pattern}: {e}"))?;
        subscribers.push(sub);
    }
    let robots = {
        let tx = tx.clone();
        let prefix = o.prefix.clone();
        session
            .liveliness()
            .declare_subscriber(keys::all_robots_alive(&o.prefix))
            .history(true)
            .callback(move |sample| {
                let key = sample.key_expr().to_string();
                let Some(RobotKey::Alive { robot }) = keys::parse_robot_key(&prefix, &key) else {
                    return;
                };
                let event = match sample.kind() {
                    zenoh::sample::SampleKind::Put => Event::RobotUp(robot.to_owned()),
                    zenoh::sample::SampleKind::Delete => Event::RobotDown(robot.to_owned()),
                };
                let _ = tx.try_send(event);
            })
            .await
            .map_err(|e| anyhow::anyhow!("cannot watch the robots: {e}"))?
    };

    let queryables = serve(&session, &o, shared.clone()).await?;
    let _token = session
        .liveliness()
        .declare_token(keys::aggregator_alive(&o.prefix, &o.name))
        .await
        .map_err(|e| anyhow::anyhow!("cannot declare the liveliness token: {e}"))?;

    // Catch up with the spools now and then (and when a robot appears).
    let resync_tick = {
        let (tx, period) = (tx.clone(), o.resync_period);
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(period);
            loop {
                tick.tick().await;
                if tx.send_async(Event::Resync).await.is_err() {
                    break;
                }
            }
        })
    };

    let mut c = Collector {
        session: session.clone(),
        options: o.clone(),
        shared: shared.clone(),
        sink,
        tx: tx.clone(),
        last_seq: BTreeMap::new(),
        pending: BTreeSet::new(),
        unarchived: BTreeSet::new(),
    };
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            event = rx.recv_async() => {
                let Ok(event) = event else { break };
                c.event(event).await;
            }
            () = &mut shutdown => break,
        }
    }
    resync_tick.abort();
    // Reports already handed to the archive: wait a little for their durability, so that
    // their acknowledgements go out.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    while !c.pending.is_empty() {
        match tokio::time::timeout_at(deadline, rx.recv_async()).await {
            Ok(Ok(event @ Event::Durable { .. })) => c.event(event).await,
            Ok(Ok(_)) => {}
            _ => break,
        }
    }
    drop(subscribers);
    drop(robots);
    for task in queryables {
        task.abort();
    }
    Ok(shared)
}

struct Collector {
    session: Session,
    options: CollectorOptions,
    shared: Arc<Shared>,
    sink: Option<Arc<dyn Sink>>,
    tx: flume::Sender<Event>,
    /// Last sequence number seen per (robot, run_id), to count lost batches.
    last_seq: BTreeMap<(String, String), u64>,
    /// Reports handed to the archive, not yet durable.
    pending: BTreeSet<(String, String)>,
    /// Runs counted whose report the archive could not take: never acknowledged.
    unarchived: BTreeSet<(String, String)>,
}

impl Collector {
    fn reject(&self, what: &str, why: &dyn std::fmt::Display) {
        let n = match self.shared.status.lock() {
            Ok(mut s) => {
                let n = s.rejected.entry(what.to_owned()).or_default();
                *n += 1;
                *n
            }
            Err(_) => 1,
        };
        if n.is_power_of_two() {
            tracing::warn!("rejected {what} #{n}: {why}");
        }
    }

    async fn event(&mut self, event: Event) {
        match event {
            Event::Report { key, payload } => self.report(&key, &payload).await,
            Event::Samples { key, payload } => self.samples(&key, &payload),
            Event::Durable { report, result } => {
                self.pending
                    .remove(&(report.robot.clone(), report.run_id.clone()));
                match result {
                    Ok(()) => self.accept(*report).await,
                    Err(e) => self.not_archived(*report, &e),
                }
            }
            Event::RobotUp(robot) => {
                tracing::info!("robot {robot} is up");
                if let Ok(mut s) = self.shared.status.lock() {
                    s.robots_up.insert(robot);
                }
                self.resync().await;
            }
            Event::RobotDown(robot) => {
                tracing::info!("robot {robot} left");
                if let Ok(mut s) = self.shared.status.lock() {
                    s.robots_up.remove(&robot);
                }
            }
            Event::Resync => self.resync().await,
        }
    }

    /// Asks every agent's spool for its reports; the answers take the report path.
    async fn resync(&mut self) {
        let selector = keys::all_runs(&self.options.prefix);
        let replies = match self
            .session
            .get(&selector)
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .congestion_control(CongestionControl::Block)
            .timeout(self.options.query_timeout)
            .await
        {
            Ok(r) => r,
            Err(e) => {
                tracing::warn!("cannot query the agents' spools: {e}");
                return;
            }
        };
        // Collect the answers off the main loop, then feed them back in as reports.
        let tx = self.tx.clone();
        tokio::spawn(async move {
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    let event = Event::Report {
                        key: sample.key_expr().to_string(),
                        payload: sample.payload().to_bytes().into_owned(),
                    };
                    if tx.send_async(event).await.is_err() {
                        break;
                    }
                }
            }
        });
    }

    async fn report(&mut self, key: &str, payload: &[u8]) {
        let Some(RobotKey::Report { robot, run_id }) =
            keys::parse_robot_key(&self.options.prefix, key)
        else {
            self.reject("report", &format!("not a report key: {key}"));
            return;
        };
        let report: RunReport = match serde_json::from_slice(payload) {
            Ok(r) => r,
            Err(e) => {
                self.reject("report", &format!("{key}: not a run report: {e}"));
                return;
            }
        };
        if report.robot != robot || report.run_id != run_id {
            self.reject(
                "report",
                &format!(
                    "{key}: the report says robot {:?} run {:?}",
                    report.robot, report.run_id
                ),
            );
            return;
        }
        let id = (report.robot.clone(), report.run_id.clone());
        if self.pending.contains(&id) {
            return; // on its way to the archive already
        }
        let known = self
            .shared
            .index
            .lock()
            .map(|i| i.get(&report.robot, &report.run_id).is_some())
            .unwrap_or(false);
        if known {
            // Counted once. If it was archived, acknowledge again: the agent may have missed
            // the first acknowledgement. Without an archive nothing is ever acknowledged.
            if self.sink.is_some() && !self.unarchived.contains(&id) {
                self.accept(report).await;
            } else {
                self.insert(report);
            }
            return;
        }
        match self.sink.clone().filter(|s| s.failure().is_none()) {
            Some(sink) => {
                let tx = self.tx.clone();
                let boxed = Box::new(report.clone());
                let done = Box::new(move |result: Result<(), NotDurable>| {
                    let _ = tx.send(Event::Durable {
                        report: boxed,
                        result,
                    });
                });
                match sink.report(report.clone(), done) {
                    Ok(()) => {
                        self.pending.insert(id);
                    }
                    Err(e) => self.not_archived(report, &e),
                }
            }
            None if self.sink.is_some() => {
                let why = self.sink.as_ref().and_then(|s| s.failure());
                match why {
                    Some(why) => self.not_archived(report, &why),
                    None => self.not_archived(report, &"the archive failed"),
                }
            }
            None => {
                // Without an archive the report is counted but not acknowledged: the agent
                // keeps it until an archiving aggregator takes it.
                self.insert(report);
            }
        }
    }

    fn insert(&self, report: RunReport) -> Inserted {
        let inserted = match self.shared.index.lock() {
            Ok(mut index) => index.insert(report),
            Err(_) => return Inserted::Duplicate,
        };
        if let Ok(mut s) = self.shared.status.lock() {
            match inserted {
                Inserted::New => s.runs += 1,
                Inserted::Duplicate => s.duplicate_reports += 1,
                Inserted::Conflict => s.conflicting_reports += 1,
                Inserted::Full => {
                    tracing::error!("the statistics index is full: report refused");
                }
            }
        }
        inserted
    }

    /// Counts a report the archive could not take, without acknowledging it: its agent keeps
    /// it in its spool for an aggregator whose archive works.
    fn not_archived(&mut self, report: RunReport, why: &dyn std::fmt::Display) {
        tracing::error!(
            "report {}/{} could not be archived, not acknowledged: {why}",
            report.robot,
            report.run_id
        );
        let id = (report.robot.clone(), report.run_id.clone());
        if self.insert(report) == Inserted::New {
            self.unarchived.insert(id);
            if let Ok(mut s) = self.shared.status.lock() {
                s.not_archived += 1;
            }
        }
        let failure = self.sink.as_ref().and_then(|s| s.failure());
        if let (Some(f), Ok(mut s)) = (failure, self.shared.status.lock()) {
            s.archive_error = Some(f.to_string());
        }
    }

    /// Counts a durable report (once) and acknowledges it to its agent.
    async fn accept(&self, report: RunReport) {
        let (robot, run_id) = (report.robot.clone(), report.run_id.clone());
        if self.insert(report) == Inserted::New {
            tracing::info!("run {robot}/{run_id} collected");
        }
        let ack = Ack {
            robot: robot.clone(),
            run_id: run_id.clone(),
            aggregator: self.options.name.clone(),
        };
        let key = keys::run_ack(&self.options.prefix, &robot, &run_id);
        let Ok(json) = serde_json::to_vec(&ack) else {
            return;
        };
        match self
            .session
            .put(&key, json)
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Block)
            .await
        {
            Ok(()) => {
                if let Ok(mut s) = self.shared.status.lock() {
                    s.acknowledged += 1;
                }
            }
            Err(e) => tracing::warn!("cannot acknowledge {robot}/{run_id}: {e}"),
        }
    }

    fn samples(&mut self, key: &str, payload: &[u8]) {
        let Some(RobotKey::Samples { robot, run_id }) =
            keys::parse_robot_key(&self.options.prefix, key)
        else {
            self.reject("samples", &format!("not a samples key: {key}"));
            return;
        };
        let batch: SampleBatch = match serde_json::from_slice(payload) {
            Ok(b) => b,
            Err(e) => {
                self.reject(
                    "samples",
                    &format!("{key}: not a batch of live records: {e}"),
                );
                return;
            }
        };
        if batch.robot != robot || batch.run_id != run_id {
            self.reject("samples", &format!("{key}: the batch names another run"));
            return;
        }
        let id = (batch.robot.clone(), batch.run_id.clone());
        let lost = match self.last_seq.insert(id, batch.seq) {
            Some(last) if batch.seq > last + 1 => batch.seq - last - 1,
            None if batch.seq > 0 => batch.seq,
            _ => 0,
        };
        let archived = self.sink.as_ref().is_none_or(|s| s.samples(batch.clone()));
        if let Ok(mut s) = self.shared.status.lock() {
            s.sample_batches += 1;
            s.samples += batch.records.len() as u64;
            s.sample_batches_lost += lost;
            s.samples_dropped_by_agents = s.samples_dropped_by_agents.max(batch.dropped);
            if !archived {
                s.samples_dropped_by_archive += batch.records.len() as u64;
                if s.archive_error.is_none() {
                    s.archive_error = self
                        .sink
                        .as_ref()
                        .and_then(|k| k.failure())
                        .map(|f| f.to_string());
                }
            }
        }
    }
}

/// The statistics filter a query's parameters give (`planner`, `map`, `robot`, `outcome`,
/// `since`).
fn filter_of(query: &zenoh::query::Query) -> Result<StatsFilter, fleet_proto::stats::FilterError> {
    let params: Vec<(String, String)> = query
        .parameters()
        .iter()
        .map(|(k, v)| (k.to_owned(), v.to_owned()))
        .collect();
    StatsFilter::from_query(params.iter().map(|(k, v)| (k.as_str(), v.as_str())))
}

/// Declares the queryables: `<prefix>/stats`, `<prefix>/stats/<planner>`,
/// `<prefix>/runs/<robot>/<run_id>` and `<prefix>/aggregators/<name>/status`.
async fn serve(
    session: &Session,
    o: &CollectorOptions,
    shared: Arc<Shared>,
) -> anyhow::Result<Vec<tokio::task::JoinHandle<()>>> {
    let mut tasks = Vec::new();
    let stats_key = keys::stats(&o.prefix);
    for key in [stats_key.clone(), format!("{stats_key}/*")] {
        let q = session
            .declare_queryable(&key)
            .await
            .map_err(|e| anyhow::anyhow!("cannot declare {key}: {e}"))?;
        let (shared, stats_key) = (shared.clone(), stats_key.clone());
        tasks.push(tokio::spawn(async move {
            while let Ok(query) = q.recv_async().await {
                let mut filter = match filter_of(&query) {
                    Ok(f) => f,
                    Err(e) => {
                        let _ = query.reply_err(e.to_string()).await;
                        continue;
                    }
                };
                let key = query.key_expr().to_string();
                if let Some(planner) = key.strip_prefix(&format!("{stats_key}/")) {
                    filter.planner = vec![planner.to_owned()];
                }
                let stats = match shared.index.lock() {
                    Ok(index) => index.query(&filter),
                    Err(_) => continue,
                };
                if let Ok(json) = serde_json::to_vec(&stats) {
                    let _ = query
                        .reply(query.key_expr().clone(), json)
                        .encoding(Encoding::APPLICATION_JSON)
                        .await;
                }
            }
        }));
    }
    let runs_key = format!("{}/runs/**", o.prefix);
    let q = session
        .declare_queryable(&runs_key)
        .await
        .map_err(|e| anyhow::anyhow!("cannot declare {runs_key}: {e}"))?;
    {
        let (shared, prefix) = (shared.clone(), o.prefix.clone());
        tasks.push(tokio::spawn(async move {
            while let Ok(query) = q.recv_async().await {
                // The statistics' filter parameters select runs here too.
                let filter = match filter_of(&query) {
                    Ok(f) => f,
                    Err(e) => {
                        let _ = query.reply_err(e.to_string()).await;
                        continue;
                    }
                };
                let matching: Vec<(String, Vec<u8>)> = match shared.index.lock() {
                    Ok(index) => index
                        .reports()
                        .filter(|r| filter.matches(r))
                        .filter_map(|r| {
                            let key = keys::collected_run(&prefix, &r.robot, &r.run_id);
                            let ke = zenoh::key_expr::KeyExpr::try_from(key.as_str()).ok()?;
                            if !query.key_expr().intersects(&ke) {
                                return None;
                            }
                            Some((key, serde_json::to_vec(r).ok()?))
                        })
                        .collect(),
                    Err(_) => continue,
                };
                for (key, json) in matching {
                    let _ = query
                        .reply(key, json)
                        .encoding(Encoding::APPLICATION_JSON)
                        .await;
                }
            }
        }));
    }
    let status_key = format!("{}/aggregators/{}/status", o.prefix, o.name);
    let q = session
        .declare_queryable(&status_key)
        .await
        .map_err(|e| anyhow::anyhow!("cannot declare {status_key}: {e}"))?;
    tasks.push(tokio::spawn(async move {
        while let Ok(query) = q.recv_async().await {
            let json = match shared.status.lock() {
                Ok(s) => serde_json::to_vec(&*s).ok(),
                Err(_) => None,
            };
            if let Some(json) = json {
                let _ = query
                    .reply(query.key_expr().clone(), json)
                    .encoding(Encoding::APPLICATION_JSON)
                    .await;
            }
        }
    }));
    Ok(tasks)
}
