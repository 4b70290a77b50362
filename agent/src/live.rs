//! The live agent: a robot's topics in over Zenoh, run reports and live records out, nothing
//! lost. This is the edge around the sans-IO [`RunTracker`]: each message goes through the
//! record path in the subscriber callback that receives it (no queue, no thread woken per
//! message), a large distance field is rebuilt off the record path, reports go to the spool
//! before they go out, and the spool is served to aggregators until they acknowledge.
//!
//! The record loop never waits for the disk: a spool writer thread writes checkpoints (only
//! the latest of those waiting), reports and deletions in the order asked, and a report goes
//! out only once the writer has made it durable. Readers of the spool (status, queries,
//! republishing) read its in-memory index.

use std::collections::{BTreeMap, BTreeSet};
use std::future::Future;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, Weak};
use std::time::Duration;

use anyhow::Context;
use fleet_proto::keys;
use fleet_proto::report::{Ack, AgentStatus, RunReport, SampleBatch};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::Session;

use crate::spool::{Spool, SpoolError};
use fleet_core::distance::DistanceField;
use fleet_core::map::UnknownCells;
use fleet_core::runs::ActiveRun;
use fleet_core::runs::{Output, RunTracker, TrackerConfig};
use fleet_core::topics::{self, CmdVelType, Input, InputError, KeyFormat, Topic, TopicNames};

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
            spool_write_delay: Duration::ZERO,
        }
    }
}

/// What the agent's loop is told, in order: what is not on the record path.
enum Event {
    /// A put on `<prefix>/robots/<robot>/runs/*/ack`: its key and payload.
    Ack { key: String, payload: Vec<u8> },
    /// An aggregator's liveliness token appeared (its key).
    AggregatorUp(String),
    /// An aggregator's token went away (its key): its acknowledgements are no longer taken.
    AggregatorDown(String),
    /// The spool writer could not store a report: the agent stops with this error.
    SpoolFailed(String),
}

/// The grids whose distance fields the agent builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FieldSource {
    Map,
    Costmap,
}

/// One source's field builds: at most one in flight, and of the grids that arrive meanwhile
/// only the newest waits (memory stays bounded by two grids whatever the rate).
#[derive(Default)]
struct Builds {
    busy: bool,
    next: Option<(String, f64, fleet_core::map::OccupancyGrid)>,
}

/// Logs a refused message, at most at powers of two of its count (1, 2, 4, 8, ...).
fn log_rejection(
    counts: &mut BTreeMap<&'static str, u64>,
    topic: Topic,
    why: &dyn std::fmt::Display,
) {
    let n = counts.entry(topic.name()).or_default();
    *n += 1;
    if n.is_power_of_two() {
        tracing::warn!("refused message #{n} on {}: {why}", topic.name());
    }
}

/// The name of the aggregator whose liveliness token is `key`
/// (`<prefix>/aggregators/<name>/alive`).
fn aggregator_name<'a>(prefix: &str, key: &'a str) -> Option<&'a str> {
    let name = key
        .strip_prefix(prefix)?
        .strip_prefix("/aggregators/")?
        .strip_suffix("/alive")?;
    keys::check_chunk("aggregator name", name).ok()?;
    Some(name)
}

/// The acknowledgement put on `key` with `payload`, if the agent takes it: its key names
/// this robot and a run, its payload names the same robot and run, and its aggregator is one
/// whose liveliness token the agent has seen. Why not, otherwise.
fn check_ack(
    prefix: &str,
    robot: &str,
    key: &str,
    payload: &[u8],
    aggregators: &BTreeSet<String>,
) -> Result<Ack, String> {
    let Some(keys::RobotKey::Ack {
        robot: key_robot,
        run_id: key_run,
    }) = keys::parse_robot_key(prefix, key)
    else {
        return Err(format!("on an unexpected key {key:?}"));
    };
    let ack: Ack = serde_json::from_slice(payload).map_err(|e| format!("malformed: {e}"))?;
    if key_robot != robot || ack.robot != robot {
        return Err(format!(
            "for another robot (key {key_robot:?}, payload {:?})",
            ack.robot
        ));
    }
    if ack.run_id != key_run {
        return Err(format!(
            "its key names run {key_run:?} and its payload run {:?}",
            ack.run_id
        ));
    }
    if !aggregators.contains(&ack.aggregator) {
        return Err(format!(
            "from {:?}, an aggregator whose liveliness token was never seen",
            ack.aggregator
        ));
    }
    Ok(ack)
}

/// What the spool writer is asked to do, in order.
enum SpoolWrite {
    /// Checkpoint the run in progress (only the latest of consecutive ones is written).
    Checkpoint(Box<ActiveRun>),
    /// Store a finished report durably, clear its run's checkpoint, then hand it on to be
    /// published.
    Report(Box<RunReport>),
    /// Delete an acknowledged report (a run of the spool's index).
    Remove { run_id: String, aggregator: String },
}

/// The spool writer thread: every disk write of the live agent, off the record path.
/// `checkpointed` is the run whose checkpoint is on disk, if any. Durable reports go to
/// `durable`; a report that cannot be stored is told to `events` and ends the writer.
fn spool_writer(
    spool: Spool,
    mut checkpointed: Option<String>,
    requests: flume::Receiver<SpoolWrite>,
    durable: flume::Sender<RunReport>,
    events: flume::Sender<Event>,
    delay: Duration,
) -> Result<(), SpoolError> {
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
                match spool.save_active(&run) {
                    Ok(()) => checkpointed = Some(run.run_id.clone()),
                    Err(e) => tracing::warn!("cannot checkpoint the active run: {e}"),
                }
            }
            SpoolWrite::Report(report) => {
                if !delay.is_zero() {
                    std::thread::sleep(delay);
                }
                if let Err(e) = spool.put(&report) {
                    let why = format!("cannot spool the report of run {}: {e}", report.run_id);
                    let _ = events.send(Event::SpoolFailed(why));
                    return Err(e);
                }
                if checkpointed.as_deref() == Some(report.run_id.as_str()) {
                    match spool.clear_active() {
                        Ok(()) => checkpointed = None,
                        Err(e) => tracing::warn!("cannot clear the checkpoint: {e}"),
                    }
                }
                let _ = durable.send(*report);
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
async fn publish_report(session: &Session, prefix: &str, robot: &str, report: &RunReport) {
    let key = keys::run_report(prefix, robot, &report.run_id);
    let Ok(json) = serde_json::to_vec(report) else {
        return;
    };
    if let Err(e) = session
        .put(&key, json)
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
/// `aborted`, spools and publishes its report, and returns.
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
    // The spool and a checkpoint a previous agent left, read off the runtime's threads.
    let spool_dir = o.spool_dir.clone();
    let (spool, left) = tokio::task::spawn_blocking(move || {
        Spool::open(spool_dir).map(|spool| {
            let left = spool.take_active();
            (spool, left)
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

    let (tx, rx) = flume::bounded::<Event>(o.queue_capacity);
    let overflows = Arc::new(AtomicU64::new(0));
    // Every disk write from here on is the spool writer's (started below; what is asked
    // before waits in its queue).
    let (write_tx, write_rx) = flume::unbounded::<SpoolWrite>();
    // Live records go out from their own task: a congested link never stalls the record
    // path, and batches that cannot wait are dropped and counted.
    let (sample_tx, sample_rx) = flume::bounded::<(String, Vec<u8>)>(o.sample_queue);

    // A run that a crash interrupted is reported as aborted, with its metrics so far, before
    // any message of this run is taken.
    let checkpointed = match left {
        // A crash after the report was written and before the checkpoint was cleared: the
        // run is over and its report is in the spool.
        Ok(Some(run)) if spool.contains(&run.run_id) => {
            tracing::info!(
                "run {} ended before a restart and its report is spooled: checkpoint dropped",
                run.run_id
            );
            let spool = spool.clone();
            tokio::task::spawn_blocking(move || spool.clear_active())
                .await
                .context("the spool writer stopped")??;
            None
        }
        Ok(Some(run)) => {
            tracing::warn!(
                "run {} was interrupted by a restart: reporting it aborted",
                run.run_id
            );
            let checkpointed = Some(run.run_id.clone());
            let report = run.into_report(
                fleet_proto::report::Outcome::Aborted,
                "the agent stopped during the run and restarted",
            );
            let _ = write_tx.send(SpoolWrite::Report(Box::new(report)));
            checkpointed
        }
        Ok(None) => None,
        Err(e) => {
            tracing::warn!("{e}");
            None
        }
    };

    let record = RecordPath::new(RecordPath {
        tracker,
        options: o.clone(),
        writes: write_tx.clone(),
        sample_tx,
        samples_dropped: 0,
        map_builds: Builds::default(),
        costmap_builds: Builds::default(),
        rejections: BTreeMap::new(),
        runtime: tokio::runtime::Handle::current(),
        this: Weak::new(),
        closed: false,
    });

    let mut subscribers = Vec::new();
    let topics = o.tracker.topics();
    for &topic in &topics {
        let key = o
            .key_format
            .subscription(&o.topics.resolve(&o.namespace, topic));
        let record = Arc::downgrade(&record);
        let sub = session
            .declare_subscriber(&key)
            .callback(move |sample| RecordPath::message(&record, topic, &sample))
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
        let (session, record) = (session.clone(), Arc::downgrade(&record));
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
                        RecordPath::message(&record, topic, sample);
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
    let (ack_tx, ack_overflows) = (tx.clone(), overflows.clone());
    let acks = session
        .declare_subscriber(keys::robot_acks(&prefix, &robot))
        .callback(move |sample| {
            let event = Event::Ack {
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
                zenoh::sample::SampleKind::Put => Event::AggregatorUp(key),
                zenoh::sample::SampleKind::Delete => Event::AggregatorDown(key),
            };
            if up_tx.try_send(event).is_err() {
                up_overflows.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("cannot watch aggregators: {e}"))?;
    // The aggregators up already (the subscriber above sees those that come later): only
    // their acknowledgements are taken.
    let mut known_aggregators = BTreeSet::new();
    match session
        .liveliness()
        .get(keys::all_aggregators_alive(&prefix))
        .timeout(Duration::from_secs(2))
        .await
    {
        Ok(replies) => {
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    if let Some(name) = aggregator_name(&prefix, sample.key_expr().as_str()) {
                        known_aggregators.insert(name.to_owned());
                    }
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
            while let Ok((key, json)) = sample_rx.recv_async().await {
                if let Err(e) = session
                    .put(&key, json)
                    .encoding(Encoding::APPLICATION_JSON)
                    .congestion_control(CongestionControl::Block)
                    .await
                {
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

    let (durable_tx, durable_rx) = flume::unbounded::<RunReport>();
    let writer = {
        let (spool, events, delay) = (spool.clone(), tx.clone(), o.spool_write_delay);
        std::thread::Builder::new()
            .name("spool-writer".into())
            .spawn(move || spool_writer(spool, checkpointed, write_rx, durable_tx, events, delay))
            .context("cannot start the spool writer")?
    };
    let send_reports = {
        let (session, prefix, robot) = (session.clone(), prefix.clone(), robot.clone());
        tokio::spawn(async move {
            while let Ok(report) = durable_rx.recv_async().await {
                publish_report(&session, &prefix, &robot, &report).await;
            }
        })
    };

    let mut edge = Edge {
        session: session.clone(),
        prefix: prefix.clone(),
        robot: robot.clone(),
        spool: spool.clone(),
        writes: write_tx,
        aggregators: known_aggregators,
        offered_at: None,
        offer_pending: false,
    };
    // Offer what the spool holds to whoever listens now.
    edge.offer_spool().await;

    let mut batch_tick = tokio::time::interval(o.batch_period);
    let mut status_tick = tokio::time::interval(o.status_period);
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            event = rx.recv_async() => {
                let Ok(event) = event else { break };
                edge.event(event).await?;
            }
            _ = batch_tick.tick() => RecordPath::lock(&record)?.send_batches(),
            _ = status_tick.tick() => {
                let status = {
                    let record = RecordPath::lock(&record)?;
                    record.checkpoint();
                    record.status(&edge.spool, overflows.load(Ordering::Relaxed))
                };
                edge.put_status(status).await;
                edge.offer_if_due().await;
            }
            () = &mut shutdown => break,
        }
    }
    // What already arrived is part of the run; nothing after this is.
    drop(subscribers);
    history.iter().for_each(|task| task.abort());
    {
        let mut path = RecordPath::lock(&record)?;
        path.closed = true;
        for output in path.tracker.shutdown() {
            path.output(output);
        }
    }
    while let Ok(event) = rx.try_recv() {
        edge.event(event).await?;
    }
    drop(acks);
    drop(aggregators);
    serve_spool.abort();
    // The writer stores what it was asked, then the last reports and live records go out
    // before the session closes.
    drop(edge);
    drop(record);
    let written = tokio::task::spawn_blocking(move || writer.join())
        .await
        .context("the spool writer stopped")?;
    let _ = send_reports.await;
    let _ = tokio::time::timeout(Duration::from_secs(2), send_samples).await;
    match written {
        Ok(result) => result.context("the spool writer failed")?,
        Err(_) => anyhow::bail!("the spool writer panicked"),
    }
    Ok(())
}

/// A small grid's distance field is built where its message is handled: it takes well under
/// a millisecond (a 200 x 200 costmap about 0.3 ms), less than handing it to another thread.
/// A larger one is built on a blocking thread while records go on with the previous field.
const INLINE_FIELD_CELLS: usize = 1 << 18;

/// The record path: every message on the robot's topics goes through it in the subscriber
/// callback that receives it (on Zenoh's receive thread), so that no message waits in a queue
/// or wakes another thread on its way to the tracker. The agent's loop (live-record batches,
/// status, checkpoints) and the field builders share it behind one mutex.
struct RecordPath {
    tracker: RunTracker,
    options: AgentOptions,
    writes: flume::Sender<SpoolWrite>,
    sample_tx: flume::Sender<(String, Vec<u8>)>,
    samples_dropped: u64,
    map_builds: Builds,
    costmap_builds: Builds,
    rejections: BTreeMap<&'static str, u64>,
    /// The agent's runtime, whose blocking threads build large fields.
    runtime: tokio::runtime::Handle,
    /// This record path, for the field builders to hand their fields back.
    this: Weak<Mutex<RecordPath>>,
    /// Set when the agent stops: messages that still arrive are not part of the run.
    closed: bool,
}

impl RecordPath {
    fn new(path: RecordPath) -> Arc<Mutex<RecordPath>> {
        Arc::new_cyclic(|this| {
            Mutex::new(RecordPath {
                this: this.clone(),
                ..path
            })
        })
    }

    /// The record path, for the loop; an error if a panic poisoned it.
    fn lock(shared: &Mutex<RecordPath>) -> anyhow::Result<MutexGuard<'_, RecordPath>> {
        shared
            .lock()
            .map_err(|_| anyhow::anyhow!("the record path panicked"))
    }

    /// A message on `topic`, handled now. The loop holds the record path; the callbacks only
    /// reach it while it runs.
    fn message(shared: &Weak<Mutex<RecordPath>>, topic: Topic, sample: &Sample) {
        let Some(shared) = shared.upgrade() else {
            return;
        };
        // A poisoned record path takes nothing more; the loop stops the agent at its next tick.
        let Ok(mut path) = shared.lock() else { return };
        if !path.closed {
            let encoding = sample.encoding().to_string();
            path.handle(topic, &sample.payload().to_bytes(), &encoding);
        }
    }

    fn handle(&mut self, topic: Topic, payload: &[u8], encoding: &str) {
        self.tracker.count_message(topic);
        let decoded = topics::decode(topic, payload, encoding, self.options.cmd_vel_type)
            .and_then(|input| self.within_limits(topic, input));
        match decoded {
            Ok(Input::Map { frame, grid }) => self.build_field(FieldSource::Map, frame, 0.0, grid),
            Ok(Input::Costmap { stamp, frame, grid }) => {
                // The tracker sees the stamp now (the clock), the field once it is built.
                for output in self.tracker.costmap_arrived(stamp) {
                    self.output(output);
                }
                self.build_field(FieldSource::Costmap, frame, stamp, grid)
            }
            Ok(input) => {
                let outputs = self
                    .tracker
                    .handle(input, || uuid::Uuid::now_v7().to_string());
                for output in outputs {
                    self.output(output);
                }
            }
            Err(why) => {
                self.tracker.reject_message(topic);
                log_rejection(&mut self.rejections, topic, &why);
            }
        }
    }

    /// A grid beyond `max_grid_cells` refused, anything else as it is.
    fn within_limits(&self, topic: Topic, input: Input) -> Result<Input, InputError> {
        let cells = match &input {
            Input::Map { grid, .. } | Input::Costmap { grid, .. } => grid.geometry.cells(),
            _ => return Ok(input),
        };
        if cells > self.options.max_grid_cells {
            return Err(InputError::Invalid {
                topic: topic.name(),
                reason: format!(
                    "a grid of {cells} cells is beyond this agent's limit of {} (--max-grid-cells)",
                    self.options.max_grid_cells
                ),
            });
        }
        Ok(input)
    }

    /// Builds the distance field of a new grid: a small one on the spot, a larger one on a
    /// blocking thread while the record path goes on with the previous field. One build per
    /// source at a time: a grid that arrives meanwhile waits, replaced by any newer one.
    fn build_field(
        &mut self,
        source: FieldSource,
        frame: String,
        stamp: f64,
        grid: fleet_core::map::OccupancyGrid,
    ) {
        let builds = self.builds(source);
        if builds.busy {
            builds.next = Some((frame, stamp, grid));
            return;
        }
        let (unknown, lethal) = (self.options.unknown, self.options.tracker.lethal_cost);
        let inline = grid.geometry.cells() < INLINE_FIELD_CELLS;
        let build = move || {
            Arc::new(match source {
                FieldSource::Map => DistanceField::from_grid(&grid, unknown),
                FieldSource::Costmap => DistanceField::from_costmap(&grid, lethal),
            })
        };
        if inline {
            let field = build();
            self.set_field(source, &frame, stamp, field);
            return;
        }
        self.builds(source).busy = true;
        let this = self.this.clone();
        self.runtime.spawn_blocking(move || {
            let field = build();
            if let Some(shared) = this.upgrade() {
                if let Ok(mut path) = shared.lock() {
                    path.field_built(source, frame, stamp, field);
                }
            }
        });
    }

    /// A field built on a blocking thread: in use from now on, and the grid that waited, if
    /// any, goes next.
    fn field_built(
        &mut self,
        source: FieldSource,
        frame: String,
        stamp: f64,
        field: Arc<DistanceField>,
    ) {
        self.set_field(source, &frame, stamp, field);
        let builds = self.builds(source);
        builds.busy = false;
        if let Some((frame, stamp, grid)) = builds.next.take() {
            self.build_field(source, frame, stamp, grid);
        }
    }

    /// The builds of `source`'s fields.
    fn builds(&mut self, source: FieldSource) -> &mut Builds {
        match source {
            FieldSource::Map => &mut self.map_builds,
            FieldSource::Costmap => &mut self.costmap_builds,
        }
    }

    fn set_field(
        &mut self,
        source: FieldSource,
        frame: &str,
        stamp: f64,
        field: Arc<DistanceField>,
    ) {
        match source {
            FieldSource::Map => {
                tracing::info!(
                    "distance field ready: {} x {} cells in frame {frame:?}",
                    field.geometry().width,
                    field.geometry().height
                );
                self.tracker.set_map_field(frame, field);
            }
            FieldSource::Costmap => self.tracker.set_costmap_field(frame, stamp, field),
        }
    }

    fn output(&mut self, output: Output) {
        match output {
            Output::RunStarted { run_id, goal } => {
                tracing::info!("run {run_id} started: goal ({:.2}, {:.2})", goal.x, goal.y);
                self.checkpoint();
            }
            Output::Samples(batch) => self.send_batch(batch),
            Output::ClockReset { from, to } => tracing::info!(
                "the robot's clock went back from {from:.3} s to {to:.3} s: a new clock (a simulator reset?)"
            ),
            Output::RunEnded(report) => {
                tracing::info!(
                    "run {} ended {}: {} ({} records)",
                    report.run_id,
                    report.outcome,
                    report.reason,
                    report.records
                );
                // The spool writer stores it durably and only then has it published
                // (reliably); the record path goes on meanwhile. A writer that stopped has
                // told the loop why, which stops the agent.
                let _ = self.writes.send(SpoolWrite::Report(report));
            }
        }
    }

    /// Asks the spool writer to checkpoint the run in progress, if any.
    fn checkpoint(&self) {
        if let Some(run) = self.tracker.active() {
            let _ = self
                .writes
                .send(SpoolWrite::Checkpoint(Box::new(run.clone())));
        }
    }

    /// The live records collected since the last batch, handed to the sending task.
    fn send_batches(&mut self) {
        while let Some(batch) = self.tracker.take_batch() {
            self.send_batch(batch);
        }
    }

    fn send_batch(&mut self, batch: SampleBatch) {
        let robot = &self.tracker.config().robot;
        let key = keys::run_samples(&self.options.prefix, robot, &batch.run_id);
        let n = batch.records.len() as u64;
        let Ok(json) = serde_json::to_vec(&batch) else {
            return;
        };
        if self.sample_tx.try_send((key, json)).is_err() {
            self.samples_dropped += n;
            self.tracker.count_dropped_samples(n);
        }
    }

    fn status(&self, spool: &Spool, queue_overflows: u64) -> AgentStatus {
        let counters = self.tracker.counters();
        AgentStatus {
            robot: self.tracker.config().robot.clone(),
            planner: self.tracker.config().planner.clone(),
            active_run: self.tracker.active().map(|r| r.run_id.clone()),
            spooled_reports: spool.len() as u64,
            has_map: self.tracker.has_field(),
            messages: counters.messages.clone(),
            rejected_messages: counters.rejected_messages.clone(),
            samples_dropped: self.samples_dropped,
            queue_overflows,
            sources: Some(self.tracker.sources()),
            clock_resets: counters.clock_resets,
        }
    }
}

/// The agent's side effects outside the record path: the spool's acknowledgements, the
/// aggregators' tokens, offers of the spool, the status.
struct Edge {
    session: Session,
    prefix: String,
    robot: String,
    /// The spool's index, read only (the writer thread writes).
    spool: Spool,
    writes: flume::Sender<SpoolWrite>,
    /// The aggregators whose liveliness token the agent has seen (at most
    /// [`MAX_AGGREGATORS`]).
    aggregators: BTreeSet<String>,
    /// When the spool was last offered to every listener, and whether an aggregator came up
    /// since, within [`REOFFER_PERIOD`] of it.
    offered_at: Option<tokio::time::Instant>,
    offer_pending: bool,
}

/// Aggregator names remembered at most: tokens are anyone's to declare, so they must not
/// grow the agent's memory without bound.
pub const MAX_AGGREGATORS: usize = 256;

/// The spool is offered again at most this often, however many aggregator tokens appear: a
/// burst of tokens (forged or a whole site restarting) costs one republication, and the
/// aggregators' own periodic spool queries catch up with anything in between.
pub const REOFFER_PERIOD: Duration = Duration::from_secs(5);

impl Edge {
    async fn event(&mut self, event: Event) -> anyhow::Result<()> {
        match event {
            Event::Ack { key, payload } => {
                match check_ack(&self.prefix, &self.robot, &key, &payload, &self.aggregators) {
                    // Only a run of the spool's index: nothing else is ever deleted.
                    Ok(ack) if self.spool.contains(&ack.run_id) => {
                        let _ = self.writes.send(SpoolWrite::Remove {
                            run_id: ack.run_id,
                            aggregator: ack.aggregator,
                        });
                    }
                    Ok(ack) => tracing::debug!(
                        "acknowledgement of run {:?}, not in the spool, ignored",
                        ack.run_id
                    ),
                    Err(why) => tracing::warn!("acknowledgement on {key} ignored: {why}"),
                }
            }
            Event::AggregatorUp(key) => {
                let Some(name) = aggregator_name(&self.prefix, &key) else {
                    tracing::warn!("liveliness token {key:?} names no aggregator: ignored");
                    return Ok(());
                };
                if !self.aggregators.contains(name) {
                    if self.aggregators.len() >= MAX_AGGREGATORS {
                        tracing::warn!(
                            "aggregator token {key:?} ignored: {MAX_AGGREGATORS} aggregators known already"
                        );
                        return Ok(());
                    }
                    self.aggregators.insert(name.to_owned());
                }
                tracing::info!("aggregator {name} up: offering the spool");
                self.offer_spool().await;
            }
            Event::AggregatorDown(key) => {
                // An acknowledgement it sent before leaving came first on its link; one that
                // comes after is not its own. A report it did not acknowledge is offered again
                // to the next aggregator: nothing is lost.
                if let Some(name) = aggregator_name(&self.prefix, &key) {
                    if self.aggregators.remove(name) {
                        tracing::info!("aggregator {name} left");
                    }
                }
            }
            Event::SpoolFailed(why) => anyhow::bail!(why),
        }
        Ok(())
    }

    /// Offers the spool to every listener now, or once [`REOFFER_PERIOD`] has passed since
    /// the last offer (then from the status tick).
    async fn offer_spool(&mut self) {
        let now = tokio::time::Instant::now();
        if self
            .offered_at
            .is_some_and(|at| now.duration_since(at) < REOFFER_PERIOD)
        {
            self.offer_pending = true;
            return;
        }
        self.offered_at = Some(now);
        self.offer_pending = false;
        self.republish_spool().await;
    }

    /// A pending offer, once its period has passed.
    async fn offer_if_due(&mut self) {
        if self.offer_pending {
            self.offer_spool().await;
        }
    }

    async fn republish_spool(&self) {
        for report in &self.spool.reports() {
            publish_report(&self.session, &self.prefix, &self.robot, report).await;
        }
    }

    async fn put_status(&self, status: AgentStatus) {
        let key = keys::robot_status(&self.prefix, &self.robot);
        if let Ok(json) = serde_json::to_vec(&status) {
            let _ = self
                .session
                .put(&key, json)
                .encoding(Encoding::APPLICATION_JSON)
                .await;
        }
    }
}
