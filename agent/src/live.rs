//! The live agent's Zenoh edge: a robot's topics in, run reports and live records out. Every
//! decision is the sans-IO [`Node`]'s (`node.rs`); this module turns what Zenoh, the clock and
//! the spool writer say into its events, and performs its actions, as the `mcap` crate's
//! tokio reader drives its sans-IO reader.
//!
//! Each robot message is copied into the [`Inbox`] by the subscriber callback that receives it;
//! the message that comes a batch period after the oldest one waiting hands them all to the
//! node on the same thread, and the live records go out (no thread woken for messages or
//! batches). The loop takes what is left at each status tick, and any other event first takes
//! the messages that came before it. A large distance field and a run's reference path are
//! computed on blocking threads and handed back. The record path never waits for the disk: a
//! spool writer thread writes checkpoints (only the latest of those waiting), live records (a
//! second's worth at a time, with the checkpoint), reports and deletions in the order asked,
//! and a report goes out only once the writer has made it durable. Publishing goes through
//! tasks of its own, so nothing under the node's lock waits for the network.

use std::collections::VecDeque;
use std::future::Future;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, Weak};
use std::time::{Duration, Instant};

use anyhow::Context;
use fleet_proto::keys;
use fleet_proto::record_batch;
use fleet_proto::report::{AgentStatus, RunReport, SampleBatch};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::Session;

use crate::inbox::{Inbox, Messages};
use crate::node::{self, Action, Event, Node, NodeConfig, Startup};
pub use crate::node::{MAX_AGGREGATORS, REOFFER_PERIOD};
use crate::spool::{Spool, SpoolError};
use fleet_core::distance::DistanceField;
use fleet_core::map::UnknownCells;
use fleet_core::runs::{ActiveRun, RunTracker, TrackerConfig};
use fleet_core::topics::{CmdVelType, KeyFormat, Topic, TopicNames};

/// The Zenoh encoding of a batch of live records: CDR, the ROS 2 type as its schema.
fn batch_encoding() -> Encoding {
    Encoding::APPLICATION_CDR.with_schema(record_batch::TYPE_NAME)
}
/// Everything the live agent needs to know.
#[derive(Debug, Clone)]
pub struct AgentOptions {
    pub tracker: TrackerConfig,
    /// The robot's ROS namespace (`bot1` for `/bot1/odom`); may be empty.
    pub namespace: String,
    /// The prefix of every fleet key.
    pub prefix: String,
    pub topics: TopicNames,
    pub key_format: KeyFormat,
    pub cmd_vel_type: CmdVelType,
    pub unknown: UnknownCells,
    /// Where finished reports wait for an acknowledgement.
    pub spool_dir: PathBuf,
    /// A distance field to use until the robot publishes a grid (from `--map`).
    pub static_field: Option<Arc<DistanceField>>,
    /// How often live records go out.
    pub batch_period: Duration,
    /// How often the status goes out and the active run is checkpointed.
    pub status_period: Duration,
    /// Events that may wait for the agent's loop (acknowledgements, aggregators' tokens); more
    /// are dropped and counted as queue overflows. Messages on the robot's topics never wait:
    /// each is handled in the callback that receives it.
    pub queue_capacity: usize,
    /// Live-record batches that may wait to be sent; more are dropped and counted.
    pub sample_queue: usize,
    /// The most cells of a grid (map or costmap) from the robot whose distance field the agent
    /// builds (about 10 bytes a cell while it builds); a larger one is refused and counted.
    pub max_grid_cells: usize,
    /// How long a run's report waits for its reference path at most; then it goes without
    /// one, saying why.
    pub reference_timeout: Duration,
    /// A run with no message from the robot for this long ends `aborted`.
    pub silence_timeout: Duration,
    /// A pause before each report the spool writer stores: 0 but in tests, which slow the
    /// disk down with it to show that the record path does not wait for it.
    #[doc(hidden)]
    pub spool_write_delay: Duration,
}

impl AgentOptions {
    /// Defaults for a robot: bridge keys, no namespace, prefix `fleet`.
    pub fn new(tracker: TrackerConfig, spool_dir: impl Into<PathBuf>) -> AgentOptions {
        AgentOptions {
            tracker,
            namespace: String::new(),
            prefix: keys::DEFAULT_PREFIX.to_owned(),
            topics: TopicNames::default(),
            key_format: KeyFormat::Bridge,
            cmd_vel_type: CmdVelType::Auto,
            unknown: UnknownCells::Free,
            spool_dir: spool_dir.into(),
            static_field: None,
            batch_period: Duration::from_millis(250),
            status_period: Duration::from_secs(1),
            queue_capacity: 8192,
            sample_queue: 64,
            max_grid_cells: 1 << 25,
            reference_timeout: node::REFERENCE_TIMEOUT,
            silence_timeout: node::SILENCE_TIMEOUT,
            spool_write_delay: Duration::ZERO,
        }
    }
}

impl AgentOptions {
    /// The node's settings from these.
    fn node_config(&self) -> NodeConfig {
        NodeConfig {
            cmd_vel_type: self.cmd_vel_type,
            unknown: self.unknown,
            max_grid_cells: self.max_grid_cells,
            reference_timeout: self.reference_timeout,
            silence_timeout: self.silence_timeout,
            ..NodeConfig::new(self.prefix.clone())
        }
    }
}

/// The inbox, even after a panic elsewhere: it holds only copied messages.
fn lock_inbox(inbox: &Mutex<Inbox>) -> MutexGuard<'_, Inbox> {
    inbox
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The wall clock now, UTC seconds since the Unix epoch (0 before it, which no machine of a
/// fleet is set to).
fn wall_clock() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// What the agent's loop is told, in order: what Zenoh's callbacks hand over without taking
/// the node's lock (acknowledgements and tokens are anyone's to send, so they wait in a
/// bounded queue rather than on the record path).
enum Queued {
    /// A put on `<prefix>/robots/<robot>/runs/*/ack`: its key and payload.
    Ack { key: String, payload: Vec<u8> },
    /// An aggregator's liveliness token appeared (its key).
    AggregatorUp(String),
    /// An aggregator's token went away (its key).
    AggregatorDown(String),
}

/// What the spool writer is asked to do, in order.
enum SpoolWrite {
    /// Checkpoint the run in progress (only the latest of consecutive ones is written).
    Checkpoint(Box<ActiveRun>),
    /// Remove the checkpoint.
    ClearCheckpoint,
    /// Keep a report waiting for its reference beside the spool.
    Hold(Box<RunReport>),
    /// Drop a held copy.
    Release(String),
    /// Store a finished report durably (its live records flushed first), clear its run's
    /// checkpoint, then tell the node.
    Report(Box<RunReport>),
    /// Append batches of live records to their runs' records files, in order.
    Records(Vec<SampleBatch>),
    /// Delete an acknowledged report (a run of the spool's index).
    Remove { run_id: String, aggregator: String },
}

/// What goes out on the network from the publishing task, in order.
enum Publication {
    Report {
        key: String,
        report: Box<RunReport>,
    },
    /// Every report of the spool.
    Offer,
    Status {
        key: String,
        status: Box<AgentStatus>,
    },
}

/// The spool writer thread: every disk write of the live agent, off the record path.
/// `checkpointed` is the run whose checkpoint is on disk, if any. Each durable report is told
/// to the node; a report that cannot be stored is told too, and ends the writer.
fn spool_writer(
    spool: Spool,
    mut checkpointed: Option<String>,
    requests: flume::Receiver<SpoolWrite>,
    shared: Weak<Mutex<Shared>>,
    delay: Duration,
) -> Result<(), SpoolError> {
    let tell = |event: Event<'_>| {
        if let Some(shared) = shared.upgrade() {
            if let Ok(mut shared) = shared.lock() {
                shared.drive(event);
            }
        }
    };
    let mut next = None;
    loop {
        let request = match next.take() {
            Some(r) => r,
            None => match requests.recv() {
                Ok(r) => r,
                Err(_) => return Ok(()),
            },
        };
        match request {
            SpoolWrite::Checkpoint(mut run) => {
                // Only the latest checkpoint matters: skip those a newer one replaces.
                while let Ok(r) = requests.try_recv() {
                    match r {
                        SpoolWrite::Checkpoint(newer) => run = newer,
                        other => {
                            next = Some(other);
                            break;
                        }
                    }
                }
                // A run's first checkpoint durably, its updates atomically only.
                let durable = checkpointed.as_deref() != Some(run.run_id.as_str());
                match spool.save_active(&run, durable) {
                    Ok(()) => checkpointed = Some(run.run_id.clone()),
                    Err(e) => tracing::warn!("cannot checkpoint the active run: {e}"),
                }
            }
            SpoolWrite::ClearCheckpoint => match spool.clear_active() {
                Ok(()) => checkpointed = None,
                Err(e) => tracing::warn!("cannot clear the checkpoint: {e}"),
            },
            SpoolWrite::Hold(report) => {
                if let Err(e) = spool.hold(&report) {
                    tracing::warn!("cannot hold the report of run {}: {e}", report.run_id);
                }
            }
            SpoolWrite::Release(run_id) => {
                if let Err(e) = spool.release(&run_id) {
                    tracing::warn!("cannot drop the held report of run {run_id}: {e}");
                }
            }
            SpoolWrite::Report(report) => {
                if !delay.is_zero() {
                    std::thread::sleep(delay);
                }
                if let Err(e) = spool.sync_records(&report.run_id) {
                    tracing::warn!(
                        "cannot flush the live records of run {}: {e}",
                        report.run_id
                    );
                }
                if let Err(e) = spool.put(&report) {
                    let why = format!("cannot spool the report of run {}: {e}", report.run_id);
                    tell(Event::SpoolFailed(why));
                    return Err(e);
                }
                if checkpointed.as_deref() == Some(report.run_id.as_str()) {
                    match spool.clear_active() {
                        Ok(()) => checkpointed = None,
                        Err(e) => tracing::warn!("cannot clear the checkpoint: {e}"),
                    }
                }
                tell(Event::ReportSpooled(report));
            }
            SpoolWrite::Records(batches) => {
                for run in batches.chunk_by(|a, b| a.run_id == b.run_id) {
                    if let Err(e) = spool.append_records(run) {
                        tracing::warn!("cannot keep live records of run {}: {e}", run[0].run_id);
                    }
                }
            }
            SpoolWrite::Remove { run_id, aggregator } => match spool.remove(&run_id) {
                Ok(true) => tracing::info!(
                    "run {run_id} acknowledged by {aggregator}: removed from the spool"
                ),
                Ok(false) => {}
                Err(e) => tracing::warn!("cannot remove an acknowledged report: {e}"),
            },
        }
    }
}

/// Publishes a run report reliably; a failure leaves it in the spool for a query.
/// Publishes the live records the spool keeps with `run_id`'s report, in order.
async fn publish_records(
    session: &Session,
    spool: &Spool,
    prefix: &str,
    robot: &str,
    run_id: &str,
) {
    let read = {
        let (spool, run_id) = (spool.clone(), run_id.to_owned());
        tokio::task::spawn_blocking(move || spool.records(&run_id)).await
    };
    let batches = match read {
        Ok(Ok((batches, 0))) => batches,
        Ok(Ok((batches, bad))) => {
            tracing::warn!("run {run_id}: {bad} unreadable lines of its live records skipped");
            batches
        }
        Ok(Err(e)) => {
            tracing::warn!("cannot read the live records of run {run_id}: {e}");
            return;
        }
        Err(_) => return,
    };
    let key = keys::run_samples(prefix, robot, run_id);
    for batch in batches {
        let Ok(cdr) = record_batch::encode(&batch) else {
            continue;
        };
        if let Err(e) = session
            .put(&key, cdr)
            .encoding(batch_encoding())
            .congestion_control(CongestionControl::Block)
            .await
        {
            tracing::warn!("cannot publish the live records of run {run_id}: {e}");
            return;
        }
    }
}

async fn publish_report(session: &Session, key: &str, report: &RunReport) {
    let Ok(json) = serde_json::to_vec(report) else {
        return;
    };
    if let Err(e) = session
        .put(key, json)
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .await
    {
        // The report stays in the spool; an aggregator will query it.
        tracing::warn!("cannot publish the report on {key}: {e}");
    }
}

/// Zenoh's runtimes for an agent: its receive tasks run on the thread that polls its sockets
/// (`rx` handed over to `net`). A robot's messages come a few hundred a second, and each would
/// otherwise wake a second thread: this saves about a fifth of Zenoh's CPU there. An
/// aggregator, which takes far more, keeps Zenoh's default.
pub const AGENT_ZENOH_RUNTIME: &str = "(rx: (handover: net))";

/// Sets `ZENOH_RUNTIME` to [`AGENT_ZENOH_RUNTIME`] unless it is set already. Zenoh reads it
/// when its first runtime starts: call this at the start of `main`, before any thread starts.
pub fn use_agent_zenoh_runtime() {
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        std::env::set_var("ZENOH_RUNTIME", AGENT_ZENOH_RUNTIME);
    }
}

/// Runs the agent on `session` until `shutdown` resolves, then ends the active run as
/// `aborted`, spools and publishes its report (and those waiting for their reference path,
/// within its time bound), and returns.
pub async fn run(
    session: Session,
    options: AgentOptions,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    let o = options;
    let robot = o.tracker.robot.clone();
    keys::check_chunk("robot name", &robot)?;
    keys::check_chunk("planner name", &o.tracker.planner)?;
    keys::check_prefix(&o.prefix)?;
    let prefix = o.prefix.clone();
    // The spool, a checkpoint and the held reports a previous agent left, read off the
    // runtime's threads.
    let spool_dir = o.spool_dir.clone();
    let (spool, left, (held, held_errors)) = tokio::task::spawn_blocking(move || {
        Spool::open(spool_dir).map(|spool| {
            let left = spool.take_active();
            let held = spool.held();
            (spool, left, held)
        })
    })
    .await
    .context("the spool reader stopped")??;
    let mut tracker = RunTracker::new(o.tracker.clone())?;
    tracing::info!(
        "poses from {} (map frame {}), distances from {}",
        o.tracker.pose_source,
        o.tracker.map_frame.as_deref().unwrap_or("of the grid"),
        o.tracker.distance_source
    );
    if let Some(field) = &o.static_field {
        tracker.set_field(field.clone());
    }
    for (path, why) in spool.set_aside() {
        tracing::warn!(
            "spooled report {} is unreadable and was set aside: {why}",
            path.display()
        );
    }
    for why in held_errors {
        tracing::warn!("{why}");
    }

    let (tx, rx) = flume::bounded::<Queued>(o.queue_capacity);
    let overflows = Arc::new(AtomicU64::new(0));
    // Every disk write from here on is the spool writer's (started below; what is asked
    // before waits in its queue).
    let (write_tx, write_rx) = flume::unbounded::<SpoolWrite>();
    // Live records go out from their own task: a congested link never stalls the record
    // path, and batches that cannot wait are dropped and counted.
    let (sample_tx, sample_rx) = flume::bounded::<(String, Vec<u8>)>(o.sample_queue);
    let (publish_tx, publish_rx) = flume::unbounded::<Publication>();
    let (stop_tx, stop_rx) = flume::bounded::<String>(1);
    let checkpointed = left
        .as_ref()
        .ok()
        .and_then(|l| l.as_ref())
        .map(|r| r.run_id.clone());

    let inbox = Arc::new(Mutex::new(Inbox::new(o.batch_period)));
    let shared = Shared::new(Shared {
        node: Node::new(o.node_config(), tracker, || {
            uuid::Uuid::now_v7().to_string()
        }),
        writes: Some(write_tx),
        publish: publish_tx,
        samples: sample_tx,
        stop: stop_tx,
        runtime: tokio::runtime::Handle::current(),
        this: Weak::new(),
        inbox: inbox.clone(),
        spare: Messages::default(),
        batch_period: o.batch_period,
        last_batch: Instant::now(),
        unspooled: Vec::new(),
    });
    let writer = {
        let (spool, shared, delay) = (spool.clone(), Arc::downgrade(&shared), o.spool_write_delay);
        std::thread::Builder::new()
            .name("spool-writer".into())
            .spawn(move || spool_writer(spool, checkpointed, write_rx, shared, delay))
            .context("cannot start the spool writer")?
    };
    let send = {
        let (session, spool, prefix, robot) = (
            session.clone(),
            spool.clone(),
            prefix.clone(),
            robot.clone(),
        );
        tokio::spawn(async move {
            while let Ok(publication) = publish_rx.recv_async().await {
                match publication {
                    Publication::Report { key, report } => {
                        publish_report(&session, &key, &report).await
                    }
                    Publication::Offer => {
                        for report in &spool.reports() {
                            // The run's live records first, then its report: the aggregator
                            // archives them in that order, and acknowledges the report.
                            publish_records(&session, &spool, &prefix, &robot, &report.run_id)
                                .await;
                            let key = keys::run_report(&prefix, &robot, &report.run_id);
                            publish_report(&session, &key, report).await;
                        }
                    }
                    Publication::Status { key, status } => {
                        if let Ok(json) = serde_json::to_vec(&status) {
                            let _ = session
                                .put(&key, json)
                                .encoding(Encoding::APPLICATION_JSON)
                                .await;
                        }
                    }
                }
            }
        })
    };

    let record = Arc::downgrade(&shared);
    let (ack_tx, ack_overflows) = (tx.clone(), overflows.clone());
    let acks = session
        .declare_subscriber(keys::robot_acks(&prefix, &robot))
        .callback(move |sample| {
            let event = Queued::Ack {
                key: sample.key_expr().to_string(),
                payload: sample.payload().to_bytes().into_owned(),
            };
            if ack_tx.try_send(event).is_err() {
                ack_overflows.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("cannot subscribe to acknowledgements: {e}"))?;
    let (up_tx, up_overflows) = (tx.clone(), overflows.clone());
    let aggregators = session
        .liveliness()
        .declare_subscriber(keys::all_aggregators_alive(&prefix))
        .callback(move |sample| {
            let key = sample.key_expr().to_string();
            let event = match sample.kind() {
                zenoh::sample::SampleKind::Put => Queued::AggregatorUp(key),
                zenoh::sample::SampleKind::Delete => Queued::AggregatorDown(key),
            };
            if up_tx.try_send(event).is_err() {
                up_overflows.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("cannot watch aggregators: {e}"))?;
    // The aggregators up already (the subscriber above sees those that come later): only
    // their acknowledgements are taken.
    let mut known_aggregators = Vec::new();
    match session
        .liveliness()
        .get(keys::all_aggregators_alive(&prefix))
        .timeout(Duration::from_secs(2))
        .await
    {
        Ok(replies) => {
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    known_aggregators.push(sample.key_expr().to_string());
                }
            }
        }
        Err(e) => tracing::warn!("cannot ask which aggregators are up: {e}"),
    }

    // The spool, served to whoever asks (an aggregator catching up).
    let queryable = session
        .declare_queryable(keys::robot_runs(&prefix, &robot))
        .await
        .map_err(|e| anyhow::anyhow!("cannot declare the spool queryable: {e}"))?;
    let serve_spool = {
        let (spool, prefix, robot) = (spool.clone(), prefix.clone(), robot.clone());
        let session = session.clone();
        tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                for report in spool.reports() {
                    let key = keys::run_report(&prefix, &robot, &report.run_id);
                    let Ok(ke) = zenoh::key_expr::KeyExpr::try_from(key.as_str()) else {
                        continue;
                    };
                    if !query.key_expr().intersects(&ke) {
                        continue;
                    }
                    // Its live records go before the reply, on the same link.
                    publish_records(&session, &spool, &prefix, &robot, &report.run_id).await;
                    let Ok(json) = serde_json::to_vec(&report) else {
                        continue;
                    };
                    if let Err(e) = query
                        .reply(ke, json)
                        .encoding(Encoding::APPLICATION_JSON)
                        .await
                    {
                        tracing::warn!("cannot answer a spool query: {e}");
                    }
                }
            }
        })
    };

    let send_samples = {
        let session = session.clone();
        tokio::spawn(async move {
            // The run's publisher: Zenoh resolves its key and routes once, not per batch.
            let mut publisher: Option<(String, zenoh::pubsub::Publisher<'static>)> = None;
            while let Ok((key, cdr)) = sample_rx.recv_async().await {
                if publisher.as_ref().is_none_or(|(k, _)| *k != key) {
                    publisher = None;
                    match session
                        .declare_publisher(key.clone())
                        .encoding(batch_encoding())
                        .congestion_control(CongestionControl::Block)
                        .await
                    {
                        Ok(p) => publisher = Some((key.clone(), p)),
                        Err(e) => {
                            tracing::warn!("cannot publish live records on {key}: {e}");
                            continue;
                        }
                    }
                }
                let Some((_, p)) = &publisher else { continue };
                if let Err(e) = p.put(cdr).await {
                    tracing::warn!("cannot publish live records on {key}: {e}");
                }
            }
        })
    };

    let _token = session
        .liveliness()
        .declare_token(keys::robot_alive(&prefix, &robot))
        .await
        .map_err(|e| anyhow::anyhow!("cannot declare the liveliness token: {e}"))?;

    // A run that a crash interrupted is reported as aborted, with its metrics so far, before
    // any message of this run is taken (the robot's topics are subscribed to below); what
    // the spool holds is offered to whoever listens.
    let spooled = spool.reports();
    Shared::lock(&shared)?.drive(Event::Start(Box::new(Startup {
        spooled: spooled.iter().map(|r| r.run_id.clone()).collect(),
        checkpoint: left,
        held,
        aggregators: known_aggregators,
        // What the spool keeps of each run's live records, bytes.
        spooled_bytes: spooled
            .into_iter()
            .map(|r| {
                let bytes = spool.records_bytes(&r.run_id);
                (r.run_id, bytes)
            })
            .collect(),
    })));

    let mut subscribers = Vec::new();
    let topics = o.tracker.topics();
    for &topic in &topics {
        let key = o
            .key_format
            .subscription(&o.topics.resolve(&o.namespace, topic));
        let (record, inbox) = (record.clone(), inbox.clone());
        let sub = session
            .declare_subscriber(&key)
            .callback(move |sample| Shared::message(&record, &inbox, topic, &sample))
            .await
            .map_err(|e| anyhow::anyhow!("cannot subscribe to {key}: {e}"))?;
        tracing::info!("{}: listening on {key}", topic.name());
        subscribers.push(sub);
    }
    // nav2 publishes the map and the fixed frames once (transient-local): an agent started
    // after the robot asks the publisher's cache for them. The subscription above stays: a
    // bridge replays latched topics to a subscriber when it first matches one.
    let mut history = Vec::new();
    for &topic in topics.iter().filter(|t| t.is_latched()) {
        let resolved = o.topics.resolve(&o.namespace, topic);
        let selector = match topic {
            Topic::Map => format!("{}?_max=1", o.key_format.history(&resolved)),
            _ => o.key_format.history(&resolved),
        };
        let (session, record, inbox) = (session.clone(), record.clone(), inbox.clone());
        history.push(tokio::spawn(async move {
            // A session that has just connected may not know the publisher's cache yet: ask
            // again, a little later each time, until it answers (at most about 30 s). A map
            // published later arrives on the subscription anyway.
            for delay in [0, 500, 1000, 2000, 4000, 8000, 16000] {
                tokio::time::sleep(Duration::from_millis(delay)).await;
                let replies = session
                    .get(&selector)
                    .accept_replies(zenoh::query::ReplyKeyExpr::Any)
                    .target(zenoh::query::QueryTarget::All)
                    .consolidation(zenoh::query::ConsolidationMode::None)
                    .timeout(Duration::from_secs(5))
                    .await;
                let replies = match replies {
                    Ok(r) => r,
                    Err(e) => {
                        tracing::warn!("cannot ask for the history of {}: {e}", topic.name());
                        return;
                    }
                };
                let mut n = 0;
                while let Ok(reply) = replies.recv_async().await {
                    if let Ok(sample) = reply.result() {
                        n += 1;
                        Shared::message(&record, &inbox, topic, sample);
                    }
                }
                if n > 0 {
                    tracing::info!(
                        "{}: {n} message(s) from its publisher's history ({selector})",
                        topic.name()
                    );
                    return;
                }
            }
            tracing::info!(
                "{}: no publisher's history answered ({selector}); waiting for it live",
                topic.name()
            );
        }));
    }

    let mut status_tick = tokio::time::interval(o.status_period);
    tokio::pin!(shutdown);
    let mut failed = None;
    loop {
        tokio::select! {
            queued = rx.recv_async() => {
                let Ok(queued) = queued else { break };
                Shared::lock(&shared)?.queued(queued);
            }
            why = stop_rx.recv_async() => {
                failed = why.ok();
                break;
            }
            _ = status_tick.tick() => {
                let queue_overflows = overflows.load(Ordering::Relaxed);
                let mut shared = Shared::lock(&shared)?;
                // What a robot that fell silent left in the inbox, and its live records.
                shared.hand_over(Instant::now());
                shared.drive(Event::StatusTick { queue_overflows });
            }
            () = &mut shutdown => break,
        }
    }
    // What already arrived is part of the run; nothing after this is.
    drop(subscribers);
    history.iter().for_each(|task| task.abort());
    Shared::lock(&shared)?.drive(Event::Shutdown);
    // Reports waiting for their reference path wait for it: each search ends by its deadline
    // and hands its result back itself; the status tick goes on meanwhile (and would expire a
    // search that never came back).
    while failed.is_none() && !Shared::lock(&shared)?.node.is_done() {
        tokio::select! {
            why = stop_rx.recv_async() => failed = why.ok(),
            _ = status_tick.tick() => {
                let queue_overflows = overflows.load(Ordering::Relaxed);
                Shared::lock(&shared)?.drive(Event::StatusTick { queue_overflows });
            }
            _ = tokio::time::sleep(Duration::from_millis(20)) => {}
        }
    }
    {
        let mut shared = Shared::lock(&shared)?;
        while let Ok(queued) = rx.try_recv() {
            shared.queued(queued);
        }
        // The writer stores what it was asked, then stops.
        shared.spool_records();
        shared.writes = None;
    }
    drop(acks);
    drop(aggregators);
    serve_spool.abort();
    let written = tokio::task::spawn_blocking(move || writer.join())
        .await
        .context("the spool writer stopped")?;
    // The last reports and live records go out before the session closes.
    drop(shared);
    let _ = send.await;
    let _ = tokio::time::timeout(Duration::from_secs(2), send_samples).await;
    if let Some(why) = failed {
        anyhow::bail!(why);
    }
    match written {
        Ok(result) => result.context("the spool writer failed")?,
        Err(_) => anyhow::bail!("the spool writer panicked"),
    }
    Ok(())
}

/// The node and the handles its actions need, behind one mutex: the subscriber callbacks
/// (the record path), the loop, the spool writer and the field and reference builders all
/// reach the node through it, and nothing under it waits for the disk or the network.
struct Shared {
    node: Node,
    /// The spool writer's queue; `None` once the agent has stopped.
    writes: Option<flume::Sender<SpoolWrite>>,
    publish: flume::Sender<Publication>,
    samples: flume::Sender<(String, Vec<u8>)>,
    stop: flume::Sender<String>,
    /// The agent's runtime, whose blocking threads build large fields and reference paths.
    runtime: tokio::runtime::Handle,
    /// This, for the builders to hand their results back.
    this: Weak<Mutex<Shared>>,
    /// The robot's messages waiting for the node (locked after this, never before).
    inbox: Arc<Mutex<Inbox>>,
    /// The inbox's other buffers: the two trade places at each hand-over.
    spare: Messages,
    /// How often live records go out, and when they last did (the batch tick).
    batch_period: Duration,
    last_batch: Instant,
    /// Batches of live records for the spool not handed to its writer yet: they go
    /// [`SPOOL_RECORDS_EVERY`] at a time, or before any other write (a checkpoint, every
    /// second, or the report), so the writer wakes once a second rather than per batch.
    unspooled: Vec<SampleBatch>,
}

/// How many batches of live records (a batch every quarter of a second) go to the spool
/// writer together, at most: two seconds of them, so that the checkpoint (every second)
/// normally takes them first.
const SPOOL_RECORDS_EVERY: usize = 8;

impl Shared {
    fn new(shared: Shared) -> Arc<Mutex<Shared>> {
        Arc::new_cyclic(|this| {
            Mutex::new(Shared {
                this: this.clone(),
                ..shared
            })
        })
    }

    /// The node, for the loop; an error if a panic poisoned it.
    fn lock(shared: &Mutex<Shared>) -> anyhow::Result<MutexGuard<'_, Shared>> {
        shared
            .lock()
            .map_err(|_| anyhow::anyhow!("the agent's node panicked"))
    }

    /// Takes a robot's message (on Zenoh's thread): into the inbox, which this thread hands
    /// over when it is due (a batch period after its oldest message, or full); a message too
    /// large to wait goes to the node directly, after those waiting.
    fn message(shared: &Weak<Mutex<Shared>>, inbox: &Mutex<Inbox>, topic: Topic, sample: &Sample) {
        let payload = sample.payload().to_bytes();
        let (at, received) = (Instant::now(), wall_clock());
        let direct = Inbox::too_large(&payload);
        if !direct && !lock_inbox(inbox).push(topic, at, received, sample.encoding(), &payload) {
            return;
        }
        let Some(shared) = shared.upgrade() else {
            return;
        };
        // A poisoned node takes nothing more; the loop stops the agent at its next tick.
        let Ok(mut shared) = shared.lock() else {
            return;
        };
        shared.hand_over(at);
        if direct {
            let encoding = sample.encoding().to_string();
            shared.drive_at(
                at,
                Event::Message {
                    topic,
                    payload: &payload,
                    encoding: &encoding,
                    received,
                },
            );
        }
    }

    /// Hands the messages waiting in the inbox to the node, in arrival order, each at the
    /// time it came.
    fn take_inbox(&mut self) {
        let spare = std::mem::take(&mut self.spare);
        let waiting = lock_inbox(&self.inbox).take(spare);
        for (arrival, payload, encoding) in waiting.iter() {
            self.drive_at(
                arrival.at,
                Event::Message {
                    topic: arrival.topic,
                    payload,
                    encoding,
                    received: arrival.received,
                },
            );
        }
        self.spare = waiting;
    }

    /// Hands the inbox to the node at `now`, then the batch tick if a batch period has gone
    /// by since the last one: the live records made meanwhile go out.
    fn hand_over(&mut self, now: Instant) {
        self.take_inbox();
        if now.saturating_duration_since(self.last_batch) >= self.batch_period {
            self.last_batch = now;
            self.drive_at(now, Event::BatchTick);
        }
    }

    fn queued(&mut self, queued: Queued) {
        match queued {
            Queued::Ack { key, payload } => self.drive(Event::Ack {
                key: &key,
                payload: &payload,
            }),
            Queued::AggregatorUp(key) => self.drive(Event::AggregatorUp { key: &key }),
            Queued::AggregatorDown(key) => self.drive(Event::AggregatorDown { key: &key }),
        }
    }

    /// Feeds `event` to the node now (after the messages waiting in the inbox) and performs
    /// what it asks.
    fn drive(&mut self, event: Event<'_>) {
        self.take_inbox();
        self.drive_at(Instant::now(), event);
    }

    /// Feeds `event` to the node at `now` and performs what it asks; an inline field build is
    /// performed here and handed straight back.
    fn drive_at(&mut self, now: Instant, event: Event<'_>) {
        let mut todo: VecDeque<Action> = self.node.handle(now, event).into();
        while let Some(action) = todo.pop_front() {
            // What the edge tells the node back at once (an inline build, samples dropped).
            if let Some(feedback) = self.perform(action) {
                todo.extend(self.node.handle(now, feedback));
            }
        }
    }

    /// Hands the batches of live records waiting for the spool to its writer.
    fn spool_records(&mut self) {
        if !self.unspooled.is_empty() {
            let batches = std::mem::take(&mut self.unspooled);
            self.send_write(SpoolWrite::Records(batches));
        }
    }

    /// Asks the spool writer for `w`, after the batches of live records waiting: a report's
    /// records are in the spool before the report.
    fn write(&mut self, w: SpoolWrite) {
        self.spool_records();
        self.send_write(w);
    }

    /// Asks the spool writer for `w` now (none once the agent has stopped).
    fn send_write(&self, w: SpoolWrite) {
        if let Some(writes) = &self.writes {
            let _ = writes.send(w);
        }
    }

    /// Performs `action`; what to tell the node right away, if anything.
    fn perform(&mut self, action: Action) -> Option<Event<'static>> {
        match action {
            Action::BuildField { job, inline: true } => {
                return Some(Event::FieldBuilt(job.build()));
            }
            Action::PublishSamples { key, batch } => {
                let n = batch.records.len() as u64;
                let sent = record_batch::encode(&batch)
                    .is_ok_and(|cdr| self.samples.try_send((key, cdr)).is_ok());
                if !sent {
                    return Some(Event::SamplesDropped(n));
                }
            }
            Action::BuildField { job, .. } => {
                let this = self.this.clone();
                self.runtime.spawn_blocking(move || {
                    let built = job.build();
                    if let Some(shared) = this.upgrade() {
                        if let Ok(mut shared) = shared.lock() {
                            shared.drive(Event::FieldBuilt(built));
                        }
                    }
                });
            }
            Action::ComputeReference {
                run_id,
                job,
                deadline,
            } => {
                let this = self.this.clone();
                self.runtime.spawn_blocking(move || {
                    let length = job.compute_until(|| Instant::now() >= deadline);
                    if let Some(shared) = this.upgrade() {
                        if let Ok(mut shared) = shared.lock() {
                            shared.drive(Event::ReferenceComputed { run_id, length });
                        }
                    }
                });
            }
            Action::SpoolSamples(batch) => {
                self.unspooled.push(batch);
                if self.unspooled.len() >= SPOOL_RECORDS_EVERY {
                    self.spool_records();
                }
            }
            Action::Checkpoint(run) => self.write(SpoolWrite::Checkpoint(run)),
            Action::ClearCheckpoint => self.write(SpoolWrite::ClearCheckpoint),
            Action::Hold(report) => self.write(SpoolWrite::Hold(report)),
            Action::Release { run_id } => self.write(SpoolWrite::Release(run_id)),
            // The spool writer stores it durably and only then is it published (reliably).
            Action::Store(report) => self.write(SpoolWrite::Report(report)),
            Action::Remove { run_id, aggregator } => {
                self.write(SpoolWrite::Remove { run_id, aggregator })
            }
            Action::Publish { key, report } => {
                let _ = self.publish.send(Publication::Report { key, report });
            }
            Action::OfferSpool => {
                let _ = self.publish.send(Publication::Offer);
            }
            Action::PublishStatus { key, status } => {
                let _ = self.publish.send(Publication::Status {
                    key,
                    status: Box::new(status),
                });
            }
            Action::Stop(why) => {
                let _ = self.stop.try_send(why);
            }
        }
        None
    }
}
