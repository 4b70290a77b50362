//! The aggregator's Zenoh edge: subscriptions to every robot's reports and live records feed
//! the [`Intake`], whose actions it performs (archive, acknowledge, log); it catches up with
//! agents' spools, follows robots through their liveliness tokens, and answers statistics,
//! run and status queries.
//!
//! Queries: `<prefix>/stats` without `group_by` is answered by the statistics index under the
//! intake's lock (milliseconds at 1M runs); `runs=all` (every metric on every run, which the
//! index's columns do not hold), grouped statistics, comparisons and run listings
//! take a snapshot of the index under the lock (microseconds, see
//! `fleet_core::stats::log`) and are computed after it is released, on the blocking pool, so
//! that reports and acknowledgements never wait for them.
//!
//! Each run counts once, whatever is delivered twice: the intake dedupes on
//! `(robot, run_id)` through the [`StatsIndex`]; a report seen again is acknowledged again (its
//! agent may have missed the first acknowledgement) and not counted.
//!
//! The archive's durability results come back on a channel of their own, unbounded (one
//! message per report handed over) and drained before anything else: the archive's thread
//! never waits on the collector, so the collector waiting on the archive's full queue (its
//! back-pressure) always ends, whatever floods the collector's own queue.

use std::collections::VecDeque;
use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use fleet_proto::keys::{self, RobotKey};
use fleet_proto::report::{Ack, RunReport, SampleBatch};
use fleet_proto::stats::{FilterError, RunsRead, StatsFilter, StatsQuery};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::Session;

use crate::archive::{Archive, ArchiveError, DurableFn, NotDurable};
use crate::compare::{compare, CompareQuery};
use crate::intake::{Action, Intake, Refusal};
use crate::resync::{Decision, ResyncGate};
use crate::stats::StatsIndex;

/// Where the collector puts what it receives. The archive implements it; the collector only
/// needs to know when a report is durable, to acknowledge it.
pub trait Sink: Send + Sync + 'static {
    /// Queues a report; `durable` is called once it is safely on disk (or with the reason
    /// that kept it off). Returns an error if the report could not even be queued; `durable`
    /// is then not called.
    fn report(&self, report: RunReport, durable: DurableFn) -> Result<(), ArchiveError>;
    /// Queues a report of a known run with other content (a conflict), kept apart from the
    /// run's report; as [`Sink::report`] otherwise.
    fn conflict(&self, report: RunReport, durable: DurableFn) -> Result<(), ArchiveError>;
    /// Queues live records, with their CDR when they came as CDR (written as it is); returns
    /// false if they were dropped (counted by the sink).
    fn samples(&self, batch: SampleBatch, cdr: Option<Vec<u8>>) -> bool;
    /// Why the sink stopped taking reports for good, if it did (a full disk, say).
    fn failure(&self) -> Option<Arc<ArchiveError>> {
        None
    }
}

impl Sink for Archive {
    fn report(&self, report: RunReport, durable: DurableFn) -> Result<(), ArchiveError> {
        Archive::report(self, report, durable)
    }

    fn conflict(&self, report: RunReport, durable: DurableFn) -> Result<(), ArchiveError> {
        Archive::conflict(self, report, durable)
    }

    fn samples(&self, batch: SampleBatch, cdr: Option<Vec<u8>>) -> bool {
        match cdr {
            Some(cdr) => Archive::encoded_samples(self, &batch, cdr),
            None => Archive::samples(self, &batch),
        }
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
    /// Conflicting reports already archived: acknowledged again, not archived twice, if an
    /// agent offers them.
    pub preload_conflicts: Vec<RunReport>,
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
            preload_conflicts: Vec::new(),
        }
    }
}

pub use crate::intake::CollectorStatus;

/// State shared between the collector's tasks and its queryables: the intake (statistics index
/// and counters) behind a lock, and the counter of the Zenoh callbacks.
pub struct Shared {
    intake: Mutex<Intake>,
    /// Messages dropped because the collector's queue was full.
    overflows: AtomicU64,
}

/// The statistics index, locked: the collector waits while it is held.
pub struct IndexGuard<'a>(MutexGuard<'a, Intake>);

impl std::ops::Deref for IndexGuard<'_> {
    type Target = StatsIndex;

    fn deref(&self) -> &StatsIndex {
        self.0.index()
    }
}

impl Shared {
    /// The intake, locked. A panic elsewhere while it was held leaves it as it was: each of
    /// its steps changes it only once it has decided.
    fn intake(&self) -> MutexGuard<'_, Intake> {
        self.intake.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The statistics index of the runs collected.
    pub fn index(&self) -> IndexGuard<'_> {
        IndexGuard(self.intake())
    }

    /// The counters now.
    pub fn status(&self) -> CollectorStatus {
        let mut status = self.intake().status().clone();
        status.queue_overflows = self.overflows.load(Ordering::Relaxed);
        status
    }
}

/// The Zenoh encoding of CDR payloads, without a schema.
const CDR_ENCODING: &str = "application/cdr";

enum Event {
    Report {
        key: String,
        payload: Vec<u8>,
    },
    Samples {
        key: String,
        payload: Vec<u8>,
        /// The payload is CDR (its Zenoh encoding says so), not JSON.
        cdr: bool,
    },
    Durable {
        robot: String,
        run_id: String,
        result: Result<(), NotDurable>,
    },
    RobotUp(String),
    RobotDown(String),
    /// A resync is wanted (the period, or a waiting one now due).
    Resync,
    /// The resync in flight has all its answers.
    ResyncDone,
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
    let mut intake = Intake::new(&o.name, &o.prefix, sink.is_some());
    for (report, why) in intake.preload(std::mem::take(&mut o.preload)) {
        tracing::warn!(
            "archived report of robot {:?} run {:?} skipped, not counted: out of bounds: {why}",
            report.robot.escape_debug().to_string(),
            report.run_id.escape_debug().to_string()
        );
    }
    intake.preload_conflicts(std::mem::take(&mut o.preload_conflicts));
    let shared = Arc::new(Shared {
        intake: Mutex::new(intake),
        overflows: AtomicU64::new(0),
    });
    let (tx, rx) = flume::bounded::<Event>(o.queue_capacity);
    // Durability results: never full, so the archive's thread never waits on the collector.
    let (durable_tx, durable_rx) = flume::unbounded::<Event>();
    let overflow = {
        let shared = shared.clone();
        move || {
            shared.overflows.fetch_add(1, Ordering::Relaxed);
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
                    // `application/cdr`, with the type as its schema or without.
                    let cdr = sample.encoding().to_string().starts_with(CDR_ENCODING);
                    Event::Samples { key, payload, cdr }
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
        durable: durable_tx,
        resyncs: ResyncGate::new(),
        resync_wakeup: false,
    };
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            biased;
            event = durable_rx.recv_async() => {
                let Ok(event) = event else { break };
                c.event(event).await;
            }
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
    while shared.intake().pending_reports() > 0 {
        match tokio::time::timeout_at(deadline, durable_rx.recv_async()).await {
            Ok(Ok(event)) => c.event(event).await,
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

/// The collector's main loop: events into the intake, its actions out.
struct Collector {
    session: Session,
    options: CollectorOptions,
    shared: Arc<Shared>,
    sink: Option<Arc<dyn Sink>>,
    tx: flume::Sender<Event>,
    /// Where the archive's durability results and the ends of resyncs go (unbounded).
    durable: flume::Sender<Event>,
    /// At most one resync in flight, and one per [`crate::resync::MIN_GAP`].
    resyncs: ResyncGate,
    /// A wake-up for a resync that is due later is already set.
    resync_wakeup: bool,
}

impl Collector {
    /// The intake, locked, told first whether the archive has failed.
    fn intake(&self) -> MutexGuard<'_, Intake> {
        let mut intake = self.shared.intake();
        if let Some(failure) = self.sink.as_ref().and_then(|s| s.failure()) {
            intake.archive_failed(failure);
        }
        intake
    }

    async fn event(&mut self, event: Event) {
        let actions = match event {
            Event::Report { key, payload } => self.intake().report(&key, &payload),
            Event::Samples {
                key,
                payload,
                cdr: true,
            } => self.intake().samples_cdr(&key, payload),
            Event::Samples { key, payload, .. } => self.intake().samples(&key, &payload),
            Event::Durable {
                robot,
                run_id,
                result,
            } => self.intake().durable(&robot, &run_id, result),
            Event::RobotUp(robot) => {
                tracing::info!("robot {robot} is up");
                self.intake().robot_up(robot);
                let decision = self.resyncs.request(Instant::now());
                self.resync(decision).await;
                return;
            }
            Event::RobotDown(robot) => {
                tracing::info!("robot {robot} left");
                self.intake().robot_down(&robot);
                return;
            }
            Event::Resync => {
                self.resync_wakeup = false;
                let decision = self.resyncs.request(Instant::now());
                self.resync(decision).await;
                return;
            }
            Event::ResyncDone => {
                let decision = self.resyncs.finished(Instant::now());
                self.resync(decision).await;
                return;
            }
        };
        self.perform(actions).await;
    }

    /// Performs the intake's actions in order, with those that their outcomes give.
    async fn perform(&self, actions: Vec<Action>) {
        let mut queue = VecDeque::from(actions);
        while let Some(action) = queue.pop_front() {
            match action {
                Action::Archive(report) => queue.extend(self.archive(*report, false)),
                Action::ArchiveConflict(report) => queue.extend(self.archive(*report, true)),
                Action::Acknowledge(ack) => self.acknowledge(&ack).await,
                Action::ArchiveSamples(batch, cdr) => {
                    let n = batch.records.len() as u64;
                    if let Some(sink) = &self.sink {
                        if !sink.samples(batch, cdr) {
                            self.intake().samples_dropped(n);
                        }
                    }
                }
                Action::Rejected {
                    kind,
                    reason,
                    count,
                } => {
                    if count.is_power_of_two() {
                        tracing::warn!("rejected {kind} #{count}: {reason}");
                    }
                }
                Action::Refused {
                    robot,
                    run_id,
                    reason: reason @ Refusal::NotArchived(_),
                } => tracing::error!("report {robot}/{run_id} {reason}"),
                Action::Refused { reason, .. } => tracing::error!("{reason}"),
                Action::Collected { robot, run_id } => {
                    tracing::info!("run {robot}/{run_id} collected");
                }
            }
        }
    }

    /// Hands a report to the sink (as a conflict if `conflict`); its durability comes back as
    /// an event. Returns the intake's actions if the sink refused it at once.
    fn archive(&self, report: RunReport, conflict: bool) -> Vec<Action> {
        let (robot, run_id) = (report.robot.clone(), report.run_id.clone());
        let refused = match &self.sink {
            Some(sink) => {
                let tx = self.durable.clone();
                let (robot, run_id) = (robot.clone(), run_id.clone());
                let done: DurableFn = Box::new(move |result| {
                    let _ = tx.send(Event::Durable {
                        robot,
                        run_id,
                        result,
                    });
                });
                if conflict {
                    sink.conflict(report, done).err()
                } else {
                    sink.report(report, done).err()
                }
            }
            None => Some(ArchiveError::Stopped),
        };
        match refused {
            Some(e) => {
                let why = NotDurable::Refused(Arc::new(e));
                self.intake().durable(&robot, &run_id, Err(why))
            }
            None => Vec::new(),
        }
    }

    /// Puts an acknowledgement to the run's agent.
    async fn acknowledge(&self, ack: &Ack) {
        let key = keys::run_ack(&self.options.prefix, &ack.robot, &ack.run_id);
        let Ok(json) = serde_json::to_vec(ack) else {
            return;
        };
        match self
            .session
            .put(&key, json)
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Block)
            .await
        {
            Ok(()) => self.intake().acknowledged(),
            Err(e) => tracing::warn!("cannot acknowledge {}/{}: {e}", ack.robot, ack.run_id),
        }
    }

    /// Acts on the resync gate's decision: starts a resync, or sets one wake-up for when one
    /// is due.
    async fn resync(&mut self, decision: Decision) {
        match decision {
            Decision::Start => self.start_resync().await,
            Decision::Later(at) if !self.resync_wakeup => {
                self.resync_wakeup = true;
                let tx = self.tx.clone();
                tokio::spawn(async move {
                    tokio::time::sleep_until(at.into()).await;
                    let _ = tx.send_async(Event::Resync).await;
                });
            }
            Decision::Later(_) | Decision::Idle => {}
        }
    }

    /// Asks every agent's spool for its reports; the answers take the report path, then
    /// [`Event::ResyncDone`] comes.
    async fn start_resync(&mut self) {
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
                let _ = self.durable.send(Event::ResyncDone);
                return;
            }
        };
        // Collect the answers off the main loop, then feed them back in as reports. The end
        // goes on the unbounded channel: it is never lost to a full queue.
        let (tx, done) = (self.tx.clone(), self.durable.clone());
        tokio::spawn(async move {
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    let event = Event::Report {
                        key: sample.key_expr().to_string(),
                        payload: sample.payload().to_bytes().into_owned(),
                    };
                    if tx.send_async(event).await.is_err() {
                        return;
                    }
                }
            }
            let _ = done.send(Event::ResyncDone);
        });
    }
}

/// Queries of statistics, comparisons and runs answered at the same time, at most; the
/// work of each is bounded (the index, the comparison's cost), and runs off the async
/// workers.
const MAX_CONCURRENT_QUERIES: usize = 8;

type Queries = zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>;

/// Declares the queryable `key`.
async fn declare(session: &Session, key: &str) -> anyhow::Result<Queries> {
    session
        .declare_queryable(key)
        .await
        .map_err(|e| anyhow::anyhow!("cannot declare {key}: {e}"))
}

/// Answers each query of `q` with `answer`, on a task of its own: a heavy query never holds
/// the light ones behind it; at most [`MAX_CONCURRENT_QUERIES`] at a time (`queries`).
fn answer_each<F, Fut>(
    q: Queries,
    queries: Arc<tokio::sync::Semaphore>,
    answer: F,
) -> tokio::task::JoinHandle<()>
where
    F: Fn(zenoh::query::Query) -> Fut + Send + 'static,
    Fut: Future<Output = ()> + Send + 'static,
{
    tokio::spawn(async move {
        while let Ok(query) = q.recv_async().await {
            let Ok(permit) = queries.clone().acquire_owned().await else {
                break;
            };
            let answering = answer(query);
            tokio::spawn(async move {
                let _permit = permit;
                answering.await;
            });
        }
    })
}

/// The query's parameters parsed with `from_query`; `None` after an error reply that says why.
async fn parse<T, E: std::fmt::Display>(
    query: &zenoh::query::Query,
    from_query: impl FnOnce(&[(String, String)]) -> Result<T, E>,
) -> Option<T> {
    let parsed = match params_of(query) {
        Ok(params) => from_query(&params).map_err(|e| e.to_string()),
        Err(e) => Err(e.to_string()),
    };
    match parsed {
        Ok(t) => Some(t),
        Err(why) => {
            let _ = query.reply_err(why).await;
            None
        }
    }
}

/// Name/value pairs as the query parsers take them.
fn pairs(params: &[(String, String)]) -> impl Iterator<Item = (&str, &str)> {
    params.iter().map(|(k, v)| (k.as_str(), v.as_str()))
}

/// A query's parameters as name/value pairs ([`fleet_proto::stats::query_pairs`]: `;` or `&`
/// between them, bounded before they are split).
fn params_of(query: &zenoh::query::Query) -> Result<Vec<(String, String)>, FilterError> {
    fleet_proto::stats::query_pairs(query.parameters().as_str())
}

/// Replies to `query` with `json`, the answering aggregator's name as the attachment.
async fn reply_json(query: &zenoh::query::Query, json: Vec<u8>, name: &str) {
    let _ = query
        .reply(query.key_expr().clone(), json)
        .encoding(Encoding::APPLICATION_JSON)
        .attachment(name.as_bytes().to_vec())
        .await;
}

/// Declares the queryables: `<prefix>/stats`, `<prefix>/stats/<planner>`,
/// `<prefix>/runs/<robot>/<run_id>` and `<prefix>/aggregators/<name>/status`.
async fn serve(
    session: &Session,
    o: &CollectorOptions,
    shared: Arc<Shared>,
) -> anyhow::Result<Vec<tokio::task::JoinHandle<()>>> {
    let mut tasks = Vec::new();
    let queries = Arc::new(tokio::sync::Semaphore::new(MAX_CONCURRENT_QUERIES));
    for key in [keys::stats(&o.prefix), keys::stats_of_planners(&o.prefix)] {
        let q = declare(session, &key).await?;
        let (shared, prefix, name) = (shared.clone(), o.prefix.clone(), o.name.clone());
        tasks.push(answer_each(q, queries.clone(), move |query| {
            let (shared, prefix, name) = (shared.clone(), prefix.clone(), name.clone());
            async move {
                let Some(StatsQuery {
                    mut filter,
                    group_by,
                }) = parse(&query, |p| StatsQuery::from_query(pairs(p))).await
                else {
                    return;
                };
                let key = query.key_expr().to_string();
                if let Some(planner) = keys::planner_of_stats_key(&prefix, &key) {
                    filter.planner = vec![planner.to_owned()];
                }
                let json = match group_by {
                    // `runs=all` is computed from the reports: from a snapshot taken under
                    // the lock (microseconds), after it is released.
                    None if filter.runs == RunsRead::All => {
                        let snapshot = shared.index().snapshot();
                        tokio::task::spawn_blocking(move || {
                            serde_json::to_vec(&snapshot.stats(&filter)).ok()
                        })
                        .await
                        .ok()
                        .flatten()
                    }
                    // The index answers in milliseconds, under the lock, off the async
                    // workers.
                    None => tokio::task::spawn_blocking(move || {
                        serde_json::to_vec(&shared.index().query(&filter)).ok()
                    })
                    .await
                    .ok()
                    .flatten(),
                    // A snapshot under the lock (microseconds); the groups computed after it
                    // is released, off the async workers.
                    Some(fields) => {
                        let snapshot = shared.index().snapshot();
                        let grouped = tokio::task::spawn_blocking(move || {
                            snapshot
                                .grouped(&filter, &fields)
                                .map(|g| serde_json::to_vec(&g).ok())
                        })
                        .await;
                        match grouped {
                            Ok(Ok(json)) => json,
                            Ok(Err(e)) => {
                                let _ = query.reply_err(e.to_string()).await;
                                return;
                            }
                            Err(_) => None,
                        }
                    }
                };
                if let Some(json) = json {
                    reply_json(&query, json, &name).await;
                }
            }
        }));
    }
    let q = declare(session, &keys::compare(&o.prefix)).await?;
    let (shared_compare, name) = (shared.clone(), o.name.clone());
    tasks.push(answer_each(q, queries.clone(), move |query| {
        let (shared, name) = (shared_compare.clone(), name.clone());
        async move {
            let Some(cq) = parse(&query, |p| CompareQuery::from_query(pairs(p))).await else {
                return;
            };
            // A snapshot under the lock; the comparison after it is released.
            let snapshot = shared.index().snapshot();
            let answer = tokio::task::spawn_blocking(move || {
                serde_json::to_vec(&compare(&cq, snapshot.reports())).ok()
            })
            .await;
            if let Ok(Some(json)) = answer {
                reply_json(&query, json, &name).await;
            }
        }
    }));
    let q = declare(session, &keys::collected_runs(&o.prefix)).await?;
    let (shared_runs, prefix) = (shared.clone(), o.prefix.clone());
    tasks.push(answer_each(q, queries, move |query| {
        let (shared, prefix) = (shared_runs.clone(), prefix.clone());
        async move {
            // The statistics' filter parameters select runs here too.
            let Some(filter) = parse(&query, |p| StatsFilter::from_query(pairs(p))).await else {
                return;
            };
            // A snapshot under the lock; the matching runs found after it is released.
            let snapshot = shared.index().snapshot();
            let asked = query.key_expr().clone().into_owned();
            let matching: Vec<(String, Vec<u8>)> = tokio::task::spawn_blocking(move || {
                snapshot
                    .reports()
                    .filter(|r| filter.matches(r))
                    .filter_map(|r| {
                        let key = keys::collected_run(&prefix, &r.robot, &r.run_id);
                        let ke = zenoh::key_expr::KeyExpr::try_from(key.as_str()).ok()?;
                        if !asked.intersects(&ke) {
                            return None;
                        }
                        Some((key, serde_json::to_vec(r).ok()?))
                    })
                    .collect()
            })
            .await
            .unwrap_or_default();
            for (key, json) in matching {
                let _ = query
                    .reply(key, json)
                    .encoding(Encoding::APPLICATION_JSON)
                    .await;
            }
        }
    }));
    let status_key = keys::aggregator_status(&o.prefix, &o.name);
    let q = session
        .declare_queryable(&status_key)
        .await
        .map_err(|e| anyhow::anyhow!("cannot declare {status_key}: {e}"))?;
    tasks.push(tokio::spawn(async move {
        while let Ok(query) = q.recv_async().await {
            if let Ok(json) = serde_json::to_vec(&shared.status()) {
                let _ = query
                    .reply(query.key_expr().clone(), json)
                    .encoding(Encoding::APPLICATION_JSON)
                    .await;
            }
        }
    }));
    Ok(tasks)
}
