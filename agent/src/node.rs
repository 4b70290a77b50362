//! The agent's core, sans-IO: one state machine that decides everything the live agent does,
//! fed with [`Event`]s and answering with [`Action`]s, as the `mcap` crate's sans-IO reader
//! is fed bytes. It owns the run tracker, the index of the spooled reports, the bounded set of
//! known aggregators, the re-offer gate, the distance-field builds and the runs whose reports
//! wait for their reference path. [`crate::live`] is its Zenoh edge: it turns samples, ticks
//! and the spool writer's results into events and performs the actions (a field or a
//! reference computed on a blocking thread, the disk, the network).
//!
//! The node reads no clock: every event comes with the caller's `now` (an [`Instant`]), which
//! only the re-offer gate and the reference time bound look at. It does no IO and starts no
//! thread, so everything the agent decides is tested here without a network.
//!
//! **Nothing lost.** A report goes to the network only once the spool holds it
//! ([`Action::Store`], then [`Event::ReportSpooled`], then [`Action::Publish`]); a report is
//! removed from the spool only on an acknowledgement whose key and payload name this robot and
//! a spooled run, from an aggregator whose liveliness token was seen. A run a crash
//! interrupted (the checkpoint left on disk) is reported `aborted` at [`Event::Start`].
//!
//! **The record path never waits for a search.** A run's end on a large map needs a shortest
//! path over the whole grid: its report waits in the node ([`Action::ComputeReference`]),
//! reports leave in the order their runs ended, and one that waits longer than
//! [`NodeConfig::reference_timeout`] goes without a reference, the report saying why. Reports
//! waiting are held on disk too ([`Action::Hold`]) so that a crash loses none of them.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::Arc;
use std::time::{Duration, Instant};

use fleet_core::distance::DistanceField;
use fleet_core::map::{OccupancyGrid, UnknownCells};
use fleet_core::runs::{ActiveRun, Output, ReferenceJob, RunTracker};
use fleet_core::topics::{self, CmdVelType, Input, InputError, Topic};
use fleet_proto::keys;
use fleet_proto::report::{Ack, AgentStatus, Outcome, RunReport, RunsFrom, SampleBatch};

/// Aggregator names remembered at most: tokens are anyone's to declare, so they must not
/// grow the agent's memory without bound.
pub const MAX_AGGREGATORS: usize = 256;

/// The spool is offered again at most this often, however many aggregator tokens appear: a
/// burst of tokens (forged or a whole site restarting) costs one republication, and the
/// aggregators' own periodic spool queries catch up with anything in between.
pub const REOFFER_PERIOD: Duration = Duration::from_secs(5);

/// A small grid's distance field is built where its message is handled: it takes well under
/// a millisecond (a 200 x 200 costmap about 0.3 ms), less than handing it to another thread.
/// A larger one is built off the record path while records go on with the previous field.
pub const INLINE_FIELD_CELLS: usize = 1 << 18;

/// How long a report waits for its reference path at most.
pub const REFERENCE_TIMEOUT: Duration = Duration::from_secs(30);

/// Reports that may wait for their reference path at once; a run that ends beyond them goes
/// without one (its report says so).
pub const MAX_AWAITING: usize = 16;

/// Reports that may wait to be stored at once, most behind one waiting for its reference (a
/// robot sending goal after goal); beyond, the reports in front go without their reference.
pub const MAX_QUEUED: usize = 1024;

/// Bytes of live records of one run kept in the spool with its report, as
/// [`fleet_core::runs::record_bytes`] counts them (an upper bound of their JSON: 250 000
/// records without people, 40 minutes at 100 Hz; 19 000 with 20 people each), below what the
/// spool reads back ([`crate::spool::MAX_RECORDS_FILE_BYTES`]); beyond, they are published but
/// not kept, and the report says how many (`records_not_spooled`).
pub const MAX_SPOOLED_BYTES_PER_RUN: u64 = 48 << 20;

/// Bytes of live records kept in the spool in all, over the runs not yet acknowledged, as
/// [`MAX_SPOOLED_BYTES_PER_RUN`] counts them; beyond, a run's records are not kept, and its
/// report says so.
pub const MAX_SPOOLED_BYTES: u64 = 256 << 20;

/// A run with no message from its robot for this long ends `aborted` (`--silence-timeout`).
pub const SILENCE_TIMEOUT: Duration = Duration::from_secs(30);

/// What the node needs besides the tracker's settings.
#[derive(Debug, Clone)]
pub struct NodeConfig {
    /// The prefix of every fleet key.
    pub prefix: String,
    pub cmd_vel_type: CmdVelType,
    /// How a map's unknown cells count for its distance field.
    pub unknown: UnknownCells,
    /// The most cells of a grid whose field is built; a larger grid is refused and counted.
    pub max_grid_cells: usize,
    /// Grids under this many cells have their field built inline.
    pub inline_field_cells: usize,
    pub max_aggregators: usize,
    pub reoffer_period: Duration,
    pub reference_timeout: Duration,
    pub max_awaiting: usize,
    pub max_queued: usize,
    /// A run with no message from the robot for this long ends `aborted`.
    pub silence_timeout: Duration,
}

impl NodeConfig {
    /// The defaults under `prefix`.
    pub fn new(prefix: impl Into<String>) -> NodeConfig {
        NodeConfig {
            prefix: prefix.into(),
            cmd_vel_type: CmdVelType::Auto,
            unknown: UnknownCells::Free,
            max_grid_cells: 1 << 25,
            inline_field_cells: INLINE_FIELD_CELLS,
            max_aggregators: MAX_AGGREGATORS,
            reoffer_period: REOFFER_PERIOD,
            reference_timeout: REFERENCE_TIMEOUT,
            max_awaiting: MAX_AWAITING,
            max_queued: MAX_QUEUED,
            silence_timeout: SILENCE_TIMEOUT,
        }
    }
}

/// The grids whose distance fields the agent builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldSource {
    Map,
    Costmap,
}

/// A distance field to build: the grid, where it came from and how its cells count.
#[derive(Debug, Clone)]
pub struct FieldJob {
    pub source: FieldSource,
    pub frame: String,
    /// The costmap's stamp (0 for a map).
    pub stamp: f64,
    pub grid: OccupancyGrid,
    unknown: UnknownCells,
    lethal: i8,
}

impl FieldJob {
    /// Builds the field (the work itself: a few milliseconds to seconds).
    pub fn build(self) -> BuiltField {
        let field = match self.source {
            FieldSource::Map => DistanceField::from_grid(&self.grid, self.unknown),
            FieldSource::Costmap => DistanceField::local_costmap(&self.grid, self.lethal),
        };
        let identity = (self.source == FieldSource::Map).then(|| self.grid.identity());
        BuiltField {
            source: self.source,
            frame: self.frame,
            stamp: self.stamp,
            field: Arc::new(field),
            identity,
            grid: (self.source == FieldSource::Costmap).then_some(self.grid),
        }
    }
}

/// A field built, for [`Event::FieldBuilt`].
#[derive(Debug, Clone)]
pub struct BuiltField {
    pub source: FieldSource,
    pub frame: String,
    pub stamp: f64,
    pub field: Arc<DistanceField>,
    /// A map's identity from its content, the runs' map when no name is set.
    pub identity: Option<String>,
    /// A costmap's grid: a costmap equal to it takes the same field, unbuilt.
    pub grid: Option<OccupancyGrid>,
}

/// The last costmap whose field was built: a costmap whose frame, geometry and cells are the
/// same (a robot standing still) takes its field with its own stamp, without a build.
#[derive(Debug)]
struct LastCostmap {
    frame: String,
    grid: OccupancyGrid,
    field: Arc<DistanceField>,
}

/// What the agent finds when it starts.
#[derive(Debug)]
pub struct Startup {
    /// The run ids the spool holds.
    pub spooled: Vec<String>,
    /// The checkpoint a previous agent left, or why it could not be read.
    pub checkpoint: Result<Option<ActiveRun>, String>,
    /// The reports a previous agent held waiting for their reference path.
    pub held: Vec<RunReport>,
    /// The liveliness keys of the aggregators up already.
    pub aggregators: Vec<String>,
    /// The bytes of live records the spool keeps, by run (see [`MAX_SPOOLED_BYTES`]).
    pub spooled_bytes: BTreeMap<String, u64>,
}

/// What the node is told.
#[derive(Debug)]
pub enum Event<'a> {
    /// The agent starts.
    Start(Box<Startup>),
    /// A message on one of the robot's topics, as it came, and the edge's wall clock when it
    /// came (UTC, seconds since the Unix epoch: reports carry it for their runs' start and
    /// end).
    Message {
        topic: Topic,
        payload: &'a [u8],
        encoding: &'a str,
        received: f64,
    },
    /// A field asked for with [`Action::BuildField`] is built.
    FieldBuilt(BuiltField),
    /// The reference path of `run_id` asked for with [`Action::ComputeReference`]: its
    /// length (`Ok(None)`: no free path), or `Err` when the search was stopped at its bound.
    ReferenceComputed {
        run_id: String,
        length: Result<Option<f64>, fleet_core::reference::Stopped>,
    },
    /// Time to send the live records collected.
    BatchTick,
    /// Time to checkpoint and send the status; `queue_overflows` is the edge's count of
    /// events its queue had no room for.
    StatusTick { queue_overflows: u64 },
    /// A put on the robot's acknowledgement keys.
    Ack { key: &'a str, payload: &'a [u8] },
    /// An aggregator's liveliness token appeared (its key).
    AggregatorUp { key: &'a str },
    /// An aggregator's token went away: its acknowledgements are no longer taken.
    AggregatorDown { key: &'a str },
    /// The spool holds `report` durably (asked with [`Action::Store`]).
    ReportSpooled(Box<RunReport>),
    /// The spool could not store a report: the agent stops.
    SpoolFailed(String),
    /// Live records of an [`Action::PublishSamples`] that the edge could not send.
    SamplesDropped(u64),
    /// The agent stops: the run in progress ends `aborted`; messages that come later are
    /// not part of it.
    Shutdown,
}

/// What the node asks its edge to do, in order.
#[derive(Debug)]
pub enum Action {
    /// Build a distance field, then tell [`Event::FieldBuilt`]: `inline` ones where the
    /// message is handled (small grids), the others off the record path.
    BuildField { job: FieldJob, inline: bool },
    /// Compute a run's reference path off the record path, giving up at `deadline`, then
    /// tell [`Event::ReferenceComputed`].
    ComputeReference {
        run_id: String,
        job: ReferenceJob,
        deadline: Instant,
    },
    /// Checkpoint the run in progress (only the latest of those waiting matters).
    Checkpoint(Box<ActiveRun>),
    /// Remove the checkpoint: its run's report is in the spool already.
    ClearCheckpoint,
    /// Keep a report that waits for its reference on disk, beside the spool, until it is
    /// stored.
    Hold(Box<RunReport>),
    /// Store a report durably (and drop its checkpoint and its held copy), then tell
    /// [`Event::ReportSpooled`].
    Store(Box<RunReport>),
    /// Drop the held copy of a report the spool holds already.
    Release { run_id: String },
    /// Publish a spooled report on its key.
    Publish { key: String, report: Box<RunReport> },
    /// Publish every report the spool holds (an offer to the aggregators listening).
    OfferSpool,
    /// Publish live records on `key`; tell [`Event::SamplesDropped`] if they cannot go.
    PublishSamples { key: String, batch: SampleBatch },
    /// Keep live records in the spool beside their run's coming report (before they are
    /// published: the spool keeps what the network may lose).
    SpoolSamples(SampleBatch),
    /// Publish the agent's status on `key`.
    PublishStatus { key: String, status: AgentStatus },
    /// Delete an acknowledged report from the spool.
    Remove { run_id: String, aggregator: String },
    /// Stop the agent with this error.
    Stop(String),
}

/// Why an event was refused; counted, logged at powers of two.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Refusals {
    /// Messages refused, by topic name.
    pub messages: BTreeMap<&'static str, u64>,
    /// Acknowledgements refused.
    pub acks: u64,
    /// Aggregator tokens ignored (no aggregator's name, or too many aggregators).
    pub tokens: u64,
    /// Latched messages (map, static TF) that came again unchanged, not counted again (the
    /// bridge replays them to a new subscriber and serves them from its cache too).
    pub repeated_latched: u64,
}

/// One source's field builds: at most one off the record path, and of the grids that arrive
/// meanwhile only the newest waits (memory stays bounded by two grids whatever the rate).
#[derive(Debug, Default)]
struct Builds {
    busy: bool,
    next: Option<FieldJob>,
}

/// A report waiting to be stored, in the order its run ended.
#[derive(Debug)]
struct Waiting {
    run_id: String,
    state: WaitState,
}

#[derive(Debug)]
enum WaitState {
    /// Ready to be stored once every report before it is.
    Ready(Box<RunReport>),
    /// Waiting for its reference path, until `deadline`.
    Reference {
        awaiting: Box<fleet_core::runs::AwaitingReference>,
        deadline: Instant,
        asked: bool,
    },
    /// Between two states, never seen outside [`Node::settle`].
    Taken,
}

/// The agent's state machine (see the module's documentation).
pub struct Node {
    config: NodeConfig,
    tracker: RunTracker,
    /// Run ids of the reports the spool holds durably.
    spooled: BTreeSet<String>,
    /// Bytes of live records kept in the spool, by run (the active one, those ended, those
    /// spooled), and in all; records of the runs not yet reported that were not kept.
    kept: BTreeMap<String, u64>,
    kept_total: u64,
    not_kept: BTreeMap<String, u64>,
    /// The aggregators whose liveliness token was seen (at most `max_aggregators`).
    aggregators: BTreeSet<String>,
    /// When the spool was last offered, and whether an offer waits for its period.
    offered_at: Option<Instant>,
    offer_pending: bool,
    map_builds: Builds,
    costmap_builds: Builds,
    last_costmap: Option<LastCostmap>,
    /// Reports not yet stored, in the order their runs ended.
    waiting: VecDeque<Waiting>,
    /// The run whose reference is being computed, if any (one search at a time).
    searching: Option<String>,
    samples_dropped: u64,
    refusals: Refusals,
    closed: bool,
    /// When the robot's last message came.
    last_message: Option<Instant>,
    /// The digest of the last message of each latched topic.
    latched: std::collections::HashMap<Topic, (usize, u64)>,
    /// Names the run a goal starts (the edge's: a UUIDv7 reads the clock).
    run_ids: Box<dyn FnMut() -> String + Send>,
}

impl Node {
    /// A node around `tracker` (its settings checked by [`RunTracker::new`], a static map's
    /// field installed if there is one); `run_ids` names each run a goal starts.
    pub fn new(
        config: NodeConfig,
        mut tracker: RunTracker,
        run_ids: impl FnMut() -> String + Send + 'static,
    ) -> Node {
        tracker.defer_references();
        Node {
            run_ids: Box::new(run_ids),
            config,
            tracker,
            spooled: BTreeSet::new(),
            kept: BTreeMap::new(),
            kept_total: 0,
            not_kept: BTreeMap::new(),
            aggregators: BTreeSet::new(),
            offered_at: None,
            offer_pending: false,
            map_builds: Builds::default(),
            costmap_builds: Builds::default(),
            last_costmap: None,
            waiting: VecDeque::new(),
            searching: None,
            samples_dropped: 0,
            refusals: Refusals::default(),
            closed: false,
            last_message: None,
            latched: Default::default(),
        }
    }

    /// The tracker, to read.
    pub fn tracker(&self) -> &RunTracker {
        &self.tracker
    }

    /// What was refused so far.
    pub fn refusals(&self) -> &Refusals {
        &self.refusals
    }

    /// The aggregators whose acknowledgements are taken.
    pub fn aggregators(&self) -> &BTreeSet<String> {
        &self.aggregators
    }

    /// Whether the spool holds `run_id`'s report, as far as the node knows.
    pub fn is_spooled(&self, run_id: &str) -> bool {
        self.spooled.contains(run_id)
    }

    /// Reports not yet stored (waiting for a reference, or for one that is).
    pub fn waiting(&self) -> usize {
        self.waiting.len()
    }

    /// Whether the agent may stop: shut down and no report left to store.
    pub fn is_done(&self) -> bool {
        self.closed && self.waiting.is_empty()
    }

    /// Handles one event at `now`; returns what to do, in order.
    pub fn handle(&mut self, now: Instant, event: Event<'_>) -> Vec<Action> {
        let mut out = Vec::new();
        match event {
            Event::Start(startup) => self.start(now, *startup, &mut out),
            Event::Message {
                topic,
                payload,
                encoding,
                received,
            } => {
                if !self.closed {
                    self.last_message = Some(now);
                    self.tracker.set_wall_time(received);
                    self.message(now, topic, payload, encoding, &mut out);
                }
            }
            Event::FieldBuilt(built) => self.field_built(built, &mut out),
            Event::ReferenceComputed { run_id, length } => {
                self.reference_computed(now, &run_id, length, &mut out)
            }
            Event::BatchTick => {
                while let Some(batch) = self.tracker.take_batch() {
                    self.samples(batch, &mut out);
                }
            }
            Event::StatusTick { queue_overflows } => {
                self.silence(now, &mut out);
                if let Some(run) = self.tracker.active() {
                    out.push(Action::Checkpoint(Box::new(run.clone())));
                }
                out.push(Action::PublishStatus {
                    key: keys::robot_status(&self.config.prefix, &self.tracker.config().robot),
                    status: self.status(now, queue_overflows),
                });
                if self.offer_pending {
                    self.offer(now, &mut out);
                }
                self.expire(now, &mut out);
            }
            Event::Ack { key, payload } => self.ack(key, payload, &mut out),
            Event::AggregatorUp { key } => self.aggregator_up(now, key, &mut out),
            Event::AggregatorDown { key } => {
                // An acknowledgement it sent before leaving came first on its link; one that
                // comes after is not its own. A report it did not acknowledge is offered again
                // to the next aggregator: nothing is lost.
                if let Some(name) = aggregator_name(&self.config.prefix, key) {
                    if self.aggregators.remove(name) {
                        tracing::info!("aggregator {name} left");
                    }
                }
            }
            Event::ReportSpooled(report) => {
                self.spooled.insert(report.run_id.clone());
                let robot = &self.tracker.config().robot;
                out.push(Action::Publish {
                    key: keys::run_report(&self.config.prefix, robot, &report.run_id),
                    report,
                });
            }
            Event::SpoolFailed(why) => out.push(Action::Stop(why)),
            Event::SamplesDropped(n) => {
                self.samples_dropped += n;
                self.tracker.count_dropped_samples(n);
            }
            Event::Shutdown => {
                if !self.closed {
                    self.closed = true;
                    let outputs = self.tracker.shutdown();
                    self.outputs(now, outputs, &mut out);
                }
            }
        }
        out
    }

    fn start(&mut self, now: Instant, startup: Startup, out: &mut Vec<Action>) {
        let Startup {
            spooled,
            checkpoint,
            held,
            aggregators,
            spooled_bytes,
        } = startup;
        self.spooled.extend(spooled);
        self.kept_total = spooled_bytes.values().fold(0, |a, &n| a.saturating_add(n));
        self.kept = spooled_bytes;
        for key in aggregators {
            self.remember_aggregator(&key);
        }
        let held_ids: BTreeSet<String> = held.iter().map(|r| r.run_id.clone()).collect();
        match checkpoint {
            // A crash after the report was written (or held) and before the checkpoint was
            // cleared: the run is over and its report is kept.
            Ok(Some(run))
                if self.spooled.contains(&run.run_id) || held_ids.contains(&run.run_id) =>
            {
                tracing::info!(
                    "run {} ended before a restart and its report is kept: checkpoint dropped",
                    run.run_id
                );
                out.push(Action::ClearCheckpoint);
            }
            // A run that a crash interrupted is reported as aborted, with its metrics so far,
            // before any message of this run is taken.
            Ok(Some(run)) => {
                tracing::warn!(
                    "run {} was interrupted by a restart: reporting it aborted",
                    run.run_id
                );
                let report = run.into_report(
                    Outcome::Aborted,
                    "the agent stopped during the run and restarted",
                );
                self.enqueue_ready(report, out);
            }
            Ok(None) => {}
            Err(why) => tracing::warn!("{why}"),
        }
        for mut report in held {
            if self.spooled.contains(&report.run_id) {
                // Stored before the crash: the held copy is only left over.
                out.push(Action::Release {
                    run_id: report.run_id,
                });
                continue;
            }
            report.reference_unavailable =
                Some("the agent restarted before the reference path was computed".into());
            self.enqueue_ready(report, out);
        }
        self.offer(now, out);
    }

    fn message(
        &mut self,
        now: Instant,
        topic: Topic,
        payload: &[u8],
        encoding: &str,
        out: &mut Vec<Action>,
    ) {
        // A latched message that comes twice (the bridge's replay, then its cache) is one.
        if topic.is_latched() {
            let digest = content_digest(payload);
            if self.latched.get(&topic) == Some(&digest) {
                self.refusals.repeated_latched += 1;
                return;
            }
            self.latched.insert(topic, digest);
        }
        self.tracker.count_message(topic);
        let decoded = topics::decode(topic, payload, encoding, self.config.cmd_vel_type)
            .and_then(|input| self.within_limits(topic, input));
        match decoded {
            Ok(Input::Map { frame, grid }) => {
                self.build_field(FieldSource::Map, frame, 0.0, grid, out)
            }
            Ok(Input::Costmap { stamp, frame, grid }) => {
                // The tracker sees the stamp now (the clock), the field once it is built.
                let outputs = self.tracker.costmap_arrived(stamp);
                self.outputs(now, outputs, out);
                if stamp.is_finite() {
                    let builds = &self.costmap_builds;
                    let same = self.last_costmap.as_ref().filter(|last| {
                        !builds.busy
                            && builds.next.is_none()
                            && last.frame == frame
                            && last.grid.geometry == grid.geometry
                            && last.grid.data == grid.data
                    });
                    match same {
                        Some(last) => {
                            let field = last.field.clone();
                            self.tracker.set_costmap_field(&frame, stamp, field);
                        }
                        None => self.build_field(FieldSource::Costmap, frame, stamp, grid, out),
                    }
                }
            }
            Ok(input) => {
                let outputs = self.tracker.handle(input, &mut self.run_ids);
                self.outputs(now, outputs, out);
            }
            Err(why) => {
                self.tracker.reject_message(topic);
                let n = self.refusals.messages.entry(topic.name()).or_default();
                *n += 1;
                if n.is_power_of_two() {
                    tracing::warn!("refused message #{n} on {}: {why}", topic.name());
                }
            }
        }
    }

    /// A grid beyond `max_grid_cells` refused, anything else as it is.
    fn within_limits(&self, topic: Topic, input: Input) -> Result<Input, InputError> {
        let cells = match &input {
            Input::Map { grid, .. } | Input::Costmap { grid, .. } => grid.geometry.cells(),
            _ => return Ok(input),
        };
        if cells > self.config.max_grid_cells {
            return Err(InputError::Invalid {
                topic: topic.name(),
                reason: format!(
                    "a grid of {cells} cells is beyond this agent's limit of {} (--max-grid-cells)",
                    self.config.max_grid_cells
                ),
            });
        }
        Ok(input)
    }

    /// The field of a new grid: a small one built inline, a larger one off the record path
    /// while records go on with the previous field. One build per source off the path at a
    /// time: a grid that arrives meanwhile waits, replaced by any newer one.
    fn build_field(
        &mut self,
        source: FieldSource,
        frame: String,
        stamp: f64,
        grid: OccupancyGrid,
        out: &mut Vec<Action>,
    ) {
        let job = FieldJob {
            source,
            frame,
            stamp,
            grid,
            unknown: self.config.unknown,
            lethal: self.tracker.config().lethal_cost,
        };
        let inline = job.grid.geometry.cells() < self.config.inline_field_cells;
        let builds = self.builds(source);
        if builds.busy {
            builds.next = Some(job);
            return;
        }
        if !inline {
            builds.busy = true;
        }
        out.push(Action::BuildField { job, inline });
    }

    fn field_built(&mut self, built: BuiltField, out: &mut Vec<Action>) {
        let BuiltField {
            source,
            frame,
            stamp,
            field,
            identity,
            grid,
        } = built;
        if let Some(grid) = grid {
            self.last_costmap = Some(LastCostmap {
                frame: frame.clone(),
                grid,
                field: field.clone(),
            });
        }
        if let Some(identity) = identity {
            self.tracker.set_map_identity(identity);
        }
        match source {
            FieldSource::Map => {
                tracing::info!(
                    "distance field ready: {} x {} cells in frame {frame:?}",
                    field.geometry().width,
                    field.geometry().height
                );
                self.tracker.set_map_field(&frame, field);
            }
            FieldSource::Costmap => self.tracker.set_costmap_field(&frame, stamp, field),
        }
        let builds = self.builds(source);
        if builds.busy {
            builds.busy = false;
            if let Some(job) = builds.next.take() {
                self.build_field(job.source, job.frame, job.stamp, job.grid, out);
            }
        }
    }

    fn builds(&mut self, source: FieldSource) -> &mut Builds {
        match source {
            FieldSource::Map => &mut self.map_builds,
            FieldSource::Costmap => &mut self.costmap_builds,
        }
    }

    /// The tracker's outputs, as actions.
    fn outputs(&mut self, now: Instant, outputs: Vec<Output>, out: &mut Vec<Action>) {
        for output in outputs {
            match output {
                Output::RunStarted { run_id, goal } => {
                    tracing::info!("run {run_id} started: goal ({:.2}, {:.2})", goal.x, goal.y);
                    if let Some(run) = self.tracker.active() {
                        out.push(Action::Checkpoint(Box::new(run.clone())));
                    }
                }
                Output::Samples(batch) => self.samples(batch, out),
                Output::ClockReset { from, to } => tracing::info!(
                    "the robot's clock went back from {from:.3} s to {to:.3} s: a new clock (a simulator reset?)"
                ),
                Output::RunEnded(mut report) => {
                    report.records_not_spooled = self.not_kept.remove(&report.run_id).unwrap_or(0);
                    log_end(&report);
                    self.enqueue_ready(*report, out);
                }
                Output::RunAwaitsReference(mut awaiting) => {
                    let run_id = &awaiting.report.run_id;
                    awaiting.report.records_not_spooled =
                        self.not_kept.remove(run_id).unwrap_or(0);
                    log_end(&awaiting.report);
                    self.await_reference(now, awaiting, out);
                }
            }
        }
    }

    fn samples(&mut self, batch: SampleBatch, out: &mut Vec<Action>) {
        // Kept in the spool within the run's and the spool's bounds (in bytes: records with
        // people are larger), else counted.
        let bytes: u64 = batch
            .records
            .iter()
            .map(|r| fleet_core::runs::record_bytes(r) as u64)
            .sum();
        let kept = self.kept.get(&batch.run_id).copied().unwrap_or(0);
        if kept.saturating_add(bytes) <= MAX_SPOOLED_BYTES_PER_RUN
            && self.kept_total.saturating_add(bytes) <= MAX_SPOOLED_BYTES
        {
            self.kept.insert(batch.run_id.clone(), kept + bytes);
            self.kept_total += bytes;
            out.push(Action::SpoolSamples(batch.clone()));
        } else {
            *self.not_kept.entry(batch.run_id.clone()).or_default() += batch.records.len() as u64;
        }
        let robot = &self.tracker.config().robot;
        let key = keys::run_samples(&self.config.prefix, robot, &batch.run_id);
        out.push(Action::PublishSamples { key, batch });
    }

    /// A finished report, stored once every report before it is. Beyond `max_queued`
    /// waiting, those in front waiting for their reference go without it: memory stays
    /// bounded whatever the robot sends.
    fn enqueue_ready(&mut self, report: RunReport, out: &mut Vec<Action>) {
        self.waiting.push_back(Waiting {
            run_id: report.run_id.clone(),
            state: WaitState::Ready(Box::new(report)),
        });
        if self.waiting.len() > self.config.max_queued {
            let why = format!(
                "more than {} reports were waiting behind its reference path",
                self.config.max_queued
            );
            for w in &mut self.waiting {
                if matches!(w.state, WaitState::Reference { .. }) {
                    tracing::warn!("run {}: {why}", w.run_id);
                    Node::settle(w, |awaiting| awaiting.unavailable(why.clone()));
                }
            }
        }
        self.flush(out);
    }

    fn await_reference(
        &mut self,
        now: Instant,
        awaiting: Box<fleet_core::runs::AwaitingReference>,
        out: &mut Vec<Action>,
    ) {
        let waiting_for_reference = self
            .waiting
            .iter()
            .filter(|w| matches!(w.state, WaitState::Reference { .. }))
            .count();
        if waiting_for_reference >= self.config.max_awaiting {
            let why = format!(
                "{} reports were waiting for their reference path already",
                self.config.max_awaiting
            );
            tracing::warn!("run {}: no reference path: {why}", awaiting.report.run_id);
            self.enqueue_ready(awaiting.unavailable(why), out);
            return;
        }
        out.push(Action::Hold(Box::new(awaiting.report.clone())));
        self.waiting.push_back(Waiting {
            run_id: awaiting.report.run_id.clone(),
            state: WaitState::Reference {
                awaiting,
                deadline: now + self.config.reference_timeout,
                asked: false,
            },
        });
        self.ask_reference(out);
    }

    /// Asks for the next reference path, if no search is running.
    fn ask_reference(&mut self, out: &mut Vec<Action>) {
        if self.searching.is_some() {
            return;
        }
        for w in &mut self.waiting {
            if let WaitState::Reference {
                awaiting,
                deadline,
                asked: asked @ false,
            } = &mut w.state
            {
                *asked = true;
                self.searching = Some(w.run_id.clone());
                out.push(Action::ComputeReference {
                    run_id: w.run_id.clone(),
                    job: awaiting.job.clone(),
                    deadline: *deadline,
                });
                return;
            }
        }
    }

    fn reference_computed(
        &mut self,
        now: Instant,
        run_id: &str,
        length: Result<Option<f64>, fleet_core::reference::Stopped>,
        out: &mut Vec<Action>,
    ) {
        if self.searching.as_deref() == Some(run_id) {
            self.searching = None;
        }
        let why = self.timeout_reason();
        if let Some(w) = self.waiting.iter_mut().find(|w| w.run_id == run_id) {
            Node::settle(w, |awaiting| match length {
                Ok(length) => awaiting.complete(length),
                Err(_) => awaiting.unavailable(why),
            });
        }
        self.expire(now, out);
        self.flush(out);
        self.ask_reference(out);
    }

    fn timeout_reason(&self) -> String {
        format!(
            "the reference path search did not end within {} s",
            self.config.reference_timeout.as_secs_f64()
        )
    }

    /// Reports whose reference is overdue go without it.
    fn expire(&mut self, now: Instant, out: &mut Vec<Action>) {
        let why = self.timeout_reason();
        let mut expired = false;
        for w in &mut self.waiting {
            if matches!(w.state, WaitState::Reference { deadline, .. } if now >= deadline) {
                tracing::warn!("run {}: {why}", w.run_id);
                Node::settle(w, |awaiting| awaiting.unavailable(why.clone()));
                expired = true;
            }
        }
        if expired {
            self.flush(out);
            self.ask_reference(out);
        }
    }

    /// A report that waited for its reference, made ready with `finish` (one that is ready
    /// already stays as it is).
    fn settle(
        w: &mut Waiting,
        finish: impl FnOnce(fleet_core::runs::AwaitingReference) -> RunReport,
    ) {
        match std::mem::replace(&mut w.state, WaitState::Taken) {
            WaitState::Reference { awaiting, .. } => {
                w.state = WaitState::Ready(Box::new(finish(*awaiting)));
            }
            other => w.state = other,
        }
    }

    /// Stores the reports at the front of the queue that are ready, in order.
    fn flush(&mut self, out: &mut Vec<Action>) {
        while matches!(
            self.waiting.front(),
            Some(Waiting {
                state: WaitState::Ready(_),
                ..
            })
        ) {
            if let Some(Waiting {
                state: WaitState::Ready(report),
                ..
            }) = self.waiting.pop_front()
            {
                out.push(Action::Store(report));
            }
        }
    }

    fn ack(&mut self, key: &str, payload: &[u8], out: &mut Vec<Action>) {
        let robot = self.tracker.config().robot.clone();
        match check_ack(&self.config.prefix, &robot, key, payload, &self.aggregators) {
            // Only a run of the spool's index: nothing else is ever deleted.
            Ok(ack) if self.spooled.remove(&ack.run_id) => {
                if let Some(n) = self.kept.remove(&ack.run_id) {
                    self.kept_total = self.kept_total.saturating_sub(n);
                }
                out.push(Action::Remove {
                    run_id: ack.run_id,
                    aggregator: ack.aggregator,
                })
            }
            Ok(ack) => tracing::debug!(
                "acknowledgement of run {:?}, not in the spool, ignored",
                ack.run_id
            ),
            Err(why) => {
                self.refusals.acks += 1;
                tracing::warn!("acknowledgement on {key} ignored: {why}");
            }
        }
    }

    fn aggregator_up(&mut self, now: Instant, key: &str, out: &mut Vec<Action>) {
        if let Some(name) = self.remember_aggregator(key) {
            tracing::info!("aggregator {name} up: offering the spool");
            self.offer(now, out);
        }
    }

    /// Remembers the aggregator whose token is `key`, if there is room; its name.
    fn remember_aggregator(&mut self, key: &str) -> Option<String> {
        let Some(name) = aggregator_name(&self.config.prefix, key) else {
            self.refusals.tokens += 1;
            tracing::warn!("liveliness token {key:?} names no aggregator: ignored");
            return None;
        };
        if !self.aggregators.contains(name) {
            if self.aggregators.len() >= self.config.max_aggregators {
                self.refusals.tokens += 1;
                tracing::warn!(
                    "aggregator token {key:?} ignored: {} aggregators known already",
                    self.config.max_aggregators
                );
                return None;
            }
            self.aggregators.insert(name.to_owned());
        }
        Some(name.to_owned())
    }

    /// Offers the spool now, or once the re-offer period has passed since the last offer
    /// (then at a status tick).
    fn offer(&mut self, now: Instant, out: &mut Vec<Action>) {
        if self
            .offered_at
            .is_some_and(|at| now.saturating_duration_since(at) < self.config.reoffer_period)
        {
            self.offer_pending = true;
            return;
        }
        self.offered_at = Some(now);
        self.offer_pending = false;
        out.push(Action::OfferSpool);
    }

    /// A run whose robot sent nothing for the silence timeout ends `aborted` (a robot whose
    /// process died, a cable pulled: its clock no longer moves, so only ours can tell).
    fn silence(&mut self, now: Instant, out: &mut Vec<Action>) {
        let Some(last) = self.last_message else {
            return;
        };
        let silent = now.saturating_duration_since(last);
        if self.tracker.active().is_none() || silent < self.config.silence_timeout {
            return;
        }
        let reason = format!(
            "no message from the robot for {:.0} s (the silence timeout)",
            silent.as_secs_f64()
        );
        let outputs = self.tracker.abort(&reason);
        self.outputs(now, outputs, out);
    }

    fn status(&self, now: Instant, queue_overflows: u64) -> AgentStatus {
        let counters = self.tracker.counters();
        let config = self.tracker.config();
        AgentStatus {
            robot: config.robot.clone(),
            planner: config.planner.clone(),
            active_run: self.tracker.active().map(|r| r.run_id.clone()),
            spooled_reports: self.spooled.len() as u64,
            has_map: self.tracker.has_field(),
            messages: counters.messages(),
            rejected_messages: counters.rejected_messages.clone(),
            samples_dropped: self.samples_dropped,
            queue_overflows,
            sources: Some(self.tracker.sources()),
            clock_resets: counters.clock_resets,
            runs_from: Some(if self.tracker.runs_from_action() {
                RunsFrom::Action
            } else {
                RunsFrom::GoalTopic
            }),
            silent_for: self
                .last_message
                .map(|t| now.saturating_duration_since(t).as_secs_f64()),
            ignored_goal_statuses: self.tracker.ignored_statuses(),
        }
    }
}

/// A message's length and hash, to tell a latched message that comes again.
fn content_digest(payload: &[u8]) -> (usize, u64) {
    use std::hash::{BuildHasher, Hasher};
    let mut h = foldhash::quality::FixedState::with_seed(0x5eed).build_hasher();
    h.write(payload);
    (payload.len(), h.finish())
}

fn log_end(report: &RunReport) {
    tracing::info!(
        "run {} ended {}: {} ({} records)",
        report.run_id,
        report.outcome,
        report.reason,
        report.records
    );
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
