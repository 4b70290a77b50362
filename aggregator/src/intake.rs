//! The aggregator's intake, sans-IO: what to do with each report and batch of live records
//! the fleet sends, decided on plain values. [`collect`](crate::collect) feeds it what arrives
//! over Zenoh and what the archive says, and performs the [`Action`]s it answers with.
//!
//! - A report (published, or a spool's answer to a resync) is decoded and checked against its
//!   key, then counted once by `(robot, run_id)` through the [`StatsIndex`]. A new run goes to
//!   the archive ([`Action::Archive`]) and is counted and acknowledged only once the archive
//!   says it is durable ([`Intake::durable`]). A run seen before with the same content is
//!   acknowledged again (its agent may have missed the first acknowledgement) and counted as a
//!   duplicate.
//! - A report of a known run with other content is a conflict: the statistics keep the first,
//!   but the conflicting one goes to the archive too ([`Action::ArchiveConflict`]) and is
//!   acknowledged only once it is durable, so that a forged report sent first cannot make its
//!   agent delete the genuine one unarchived. A conflict archived before is acknowledged again
//!   without being archived twice.
//! - A report the archive cannot take, or could not make durable, is counted without an
//!   acknowledgement, so that its agent keeps it for an aggregator whose archive works; once
//!   the archive failed ([`Intake::archive_failed`]), every new report is.
//! - Without an archive, reports are counted and never acknowledged.
//! - A batch of live records goes to the archive; gaps in its run's `seq` count lost batches,
//!   and its `dropped` (the records of the run its agent could not send so far, a count that
//!   only grows) adds to the total of the agents' drops what it grew by since the run's
//!   previous batch, so that the total is the sum over runs of each run's latest `dropped`.
//!   What the intake keeps for that is bounded, whatever names a peer makes up: the last `seq`
//!   and `dropped` of at most [`SEQ_RUNS_PER_ROBOT`] runs per robot (the oldest forgotten
//!   first) and of at most [`SEQ_ROBOTS`] robots, forgotten once the run's report arrives;
//!   any `seq`, up to `u64::MAX`, is counted without overflow (`dropped` is bounded by
//!   `fleet_proto::bounds::MAX_RECORDS`, and the totals saturate).
//! - Anything else on the fleet's keys is rejected and counted by kind.

use std::collections::{BTreeMap, BTreeSet, HashSet, VecDeque};
use std::hash::{BuildHasher, RandomState};
use std::sync::Arc;

use fleet_proto::bounds;
use fleet_proto::keys::{self, RobotKey};
use fleet_proto::report::{Ack, RunReport, SampleBatch};
use serde::Serialize;

use crate::archive::{ArchiveError, NotDurable};
use crate::stats::{Inserted, StatsIndex};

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
    /// Conflicting reports archived (on their robot's conflicts channel) and acknowledged.
    pub conflicts_archived: u64,
    /// Messages on the fleet keys that were not valid reports or record batches (not JSON of
    /// the type, another run's, beyond the size or value bounds of `fleet_proto::bounds`), by
    /// key kind.
    pub rejected: BTreeMap<String, u64>,
    /// Reports read back from the archive at start that are out of bounds: not counted.
    pub skipped_at_start: u64,
    /// Live-record batches received.
    pub sample_batches: u64,
    /// Of them, batches in CDR (`fleet_eval_msgs/msg/RecordBatch`, what agents send), archived
    /// as they came.
    #[serde(default)]
    pub sample_batches_cdr: u64,
    /// Of them, batches in JSON (agents of earlier versions), encoded to CDR for the archive.
    #[serde(default)]
    pub sample_batches_json: u64,
    /// Live records received.
    pub samples: u64,
    /// Batches of runs already reported (an agent's spool offered again): not archived again.
    pub sample_batches_repeated: u64,
    /// Batches missing by their sequence numbers (lost on the way).
    pub sample_batches_lost: u64,
    /// Live records the agents said they could not send: the sum over runs of each run's
    /// latest `dropped` (saturating).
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

/// The kind of message on a fleet key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageKind {
    /// A run report, `<prefix>/robots/<robot>/runs/<run_id>/report`.
    Report,
    /// A batch of live records, `<prefix>/robots/<robot>/runs/<run_id>/samples`.
    Samples,
}

impl MessageKind {
    /// The name under which [`CollectorStatus::rejected`] counts this kind.
    pub fn name(self) -> &'static str {
        match self {
            MessageKind::Report => "report",
            MessageKind::Samples => "samples",
        }
    }
}

impl std::fmt::Display for MessageKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a message on a fleet key was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    #[error("not a {kind} key: {key}")]
    NotItsKey { kind: MessageKind, key: String },
    #[error("{key}: not a run report: {error}")]
    NotAReport { key: String, error: String },
    #[error("{key}: the report says robot {robot:?} run {run_id:?}")]
    ReportOfAnotherRun {
        key: String,
        robot: String,
        run_id: String,
    },
    #[error("{key}: the {kind} is out of bounds: {error}")]
    OutOfBounds {
        key: String,
        kind: MessageKind,
        error: fleet_proto::bounds::OutOfBounds,
    },
    #[error("{key}: not a batch of live records: {error}")]
    NotABatch { key: String, error: String },
    #[error("{key}: the batch names another run")]
    BatchOfAnotherRun { key: String },
}

/// Why a report was not acknowledged, or not counted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// The archive did not take the report, or did not make it durable: the run is counted,
    /// not acknowledged.
    #[error("could not be archived, not acknowledged: {0}")]
    NotArchived(NotDurable),
    /// The statistics index holds as many runs as it can: the report is not counted.
    #[error("the statistics index is full: report refused")]
    IndexFull,
}

/// What the intake asks its caller to do, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Hand this report to the archive, then tell [`Intake::durable`] whether it is on disk,
    /// also when the archive refuses it at once.
    Archive(Box<RunReport>),
    /// Hand this report to the archive as a conflict (a known run, other content), then tell
    /// [`Intake::durable`] whether it is on disk, also when the archive refuses it at once.
    ArchiveConflict(Box<RunReport>),
    /// Put this acknowledgement on the run's `ack` key; once it went out,
    /// [`Intake::acknowledged`].
    Acknowledge(Ack),
    /// Hand these live records to the archive, with their CDR when they came as CDR; if it
    /// drops them, [`Intake::samples_dropped`].
    ArchiveSamples(SampleBatch, Option<Vec<u8>>),
    /// A message was rejected; it is the `count`-th of its kind (already counted). For the log.
    Rejected {
        kind: MessageKind,
        reason: Rejection,
        count: u64,
    },
    /// A report was not acknowledged or not counted (already counted). For the log.
    Refused {
        robot: String,
        run_id: String,
        reason: Refusal,
    },
    /// A run was counted for the first time, its report on disk. For the log.
    Collected { robot: String, run_id: String },
}

/// A run's key.
type RunId = (String, String);

/// A report handed to the archive, not yet durable.
#[derive(Debug)]
struct Pending {
    report: RunReport,
    /// Whether it conflicts with the run's report counted before.
    conflict: bool,
}

/// Runs per robot whose last batch number and drop count the intake keeps (an agent has one
/// run at a time); past this, the robot's oldest is forgotten.
pub const SEQ_RUNS_PER_ROBOT: usize = 16;

/// Robots whose batch numbers the intake follows; past this, a new robot's gaps and drops are
/// not counted until others' runs end.
pub const SEQ_ROBOTS: usize = 1 << 14;

/// A run whose batches the intake follows.
#[derive(Debug)]
struct Followed {
    run_id: String,
    /// The last batch number seen.
    seq: u64,
    /// The largest `dropped` seen (already in the total).
    dropped: u64,
}

/// What a batch adds to the counters of lost batches and of the agents' drops.
#[derive(Debug, Default, PartialEq)]
struct Followup {
    lost: u64,
    dropped: u64,
}

/// The conflicting reports whose archiving the intake remembers (to acknowledge them again
/// without archiving them twice); past this, a conflict offered again is archived again.
const REMEMBERED_CONFLICTS: usize = 1 << 16;

/// The intake's state: the statistics index, the counters, the reports on their way to the
/// archive, the runs it could not archive, the last batch of each run.
#[derive(Debug)]
pub struct Intake {
    /// This aggregator's name, in its acknowledgements.
    name: String,
    prefix: String,
    /// Whether reports go to an archive (and are acknowledged once there).
    archiving: bool,
    /// Why the archive stopped for good, if it did.
    failure: Option<Arc<ArchiveError>>,
    index: StatsIndex,
    status: CollectorStatus,
    /// The runs followed per robot (bounded), to count lost batches and the agents' drops.
    last_seq: BTreeMap<String, VecDeque<Followed>>,
    /// Reports handed to the archive, not yet durable.
    pending: BTreeMap<RunId, Pending>,
    /// Conflicting reports archived: their run and a hash of their JSON.
    archived_conflicts: HashSet<(RunId, u64)>,
    /// The keyed hash of [`Intake::archived_conflicts`] (random keys: no forged collisions).
    hasher: RandomState,
    /// Runs counted whose report the archive could not take: never acknowledged.
    unarchived: BTreeSet<RunId>,
}

impl Intake {
    /// The intake of the aggregator `name` on the fleet keys under `prefix`; `archiving`
    /// says whether reports go to an archive.
    pub fn new(name: impl Into<String>, prefix: impl Into<String>, archiving: bool) -> Intake {
        let name = name.into();
        Intake {
            status: CollectorStatus {
                name: name.clone(),
                ..CollectorStatus::default()
            },
            name,
            prefix: prefix.into(),
            archiving,
            failure: None,
            index: StatsIndex::new(),
            last_seq: BTreeMap::new(),
            pending: BTreeMap::new(),
            archived_conflicts: HashSet::new(),
            hasher: RandomState::new(),
            unarchived: BTreeSet::new(),
        }
    }

    /// Counts runs already archived (read back from earlier sessions' files): from now on
    /// they are known, and acknowledged again if an agent offers them.
    ///
    /// A report out of [`bounds`] (archived by an earlier version that did not check them) is
    /// not counted: it is skipped, counted in `skipped_at_start`, and returned with the reason,
    /// for the caller to say.
    pub fn preload(
        &mut self,
        reports: impl IntoIterator<Item = RunReport>,
    ) -> Vec<(RunReport, bounds::OutOfBounds)> {
        let mut skipped = Vec::new();
        for report in reports {
            if let Err(e) = bounds::check_report(&report) {
                self.status.skipped_at_start += 1;
                skipped.push((report, e));
                continue;
            }
            if self.index.insert(report) == Inserted::New {
                self.status.runs += 1;
            }
        }
        skipped
    }

    /// Knows conflicting reports already archived (read back from earlier sessions' files):
    /// offered again, they are acknowledged without being archived twice.
    pub fn preload_conflicts(&mut self, reports: impl IntoIterator<Item = RunReport>) {
        for report in reports {
            self.remember_conflict(&report);
        }
    }

    /// The key under which an archived conflict is remembered.
    fn conflict_key(&self, report: &RunReport) -> (RunId, u64) {
        let json = serde_json::to_vec(report).unwrap_or_default();
        (
            (report.robot.clone(), report.run_id.clone()),
            self.hasher.hash_one(json),
        )
    }

    fn remember_conflict(&mut self, report: &RunReport) {
        if self.archived_conflicts.len() < REMEMBERED_CONFLICTS {
            let key = self.conflict_key(report);
            self.archived_conflicts.insert(key);
        }
    }

    /// The statistics index of the runs counted.
    pub fn index(&self) -> &StatsIndex {
        &self.index
    }

    /// The counters.
    pub fn status(&self) -> &CollectorStatus {
        &self.status
    }

    /// Reports handed to the archive whose durability is not known yet.
    pub fn pending_reports(&self) -> usize {
        self.pending.len()
    }

    /// The archive stopped for good: from now on new reports are counted, not archived.
    pub fn archive_failed(&mut self, failure: Arc<ArchiveError>) {
        self.failure = Some(failure);
    }

    /// A robot's agent is up.
    pub fn robot_up(&mut self, robot: String) {
        self.status.robots_up.insert(robot);
    }

    /// A robot's agent left.
    pub fn robot_down(&mut self, robot: &str) {
        self.status.robots_up.remove(robot);
    }

    /// A report received on `key`: published by its agent, or its agent's spool answering a
    /// resync (the same thing to the intake).
    pub fn report(&mut self, key: &str, payload: &[u8]) -> Vec<Action> {
        let kind = MessageKind::Report;
        let decoded = self.decode(
            kind,
            key,
            payload,
            bounds::MAX_REPORT_BYTES,
            |p| serde_json::from_slice(p).map_err(|e| e.to_string()),
            |r: &RunReport| (r.robot.as_str(), r.run_id.as_str()),
            bounds::check_report,
        );
        match decoded {
            Ok(report) => self.run_report(report),
            Err(reason) => self.reject(kind, reason),
        }
    }

    /// Decodes a message of `kind` received on `key`: the key names a run under the prefix,
    /// the payload is within `max` bytes (checked before it is parsed) and is JSON of the
    /// type, the message names the key's robot and run (`names`), its values are within
    /// their bounds (`check`).
    #[allow(clippy::too_many_arguments)]
    fn decode<T>(
        &self,
        kind: MessageKind,
        key: &str,
        payload: &[u8],
        max: usize,
        parse: impl Fn(&[u8]) -> Result<T, String>,
        names: impl Fn(&T) -> (&str, &str),
        check: impl Fn(&T) -> Result<(), bounds::OutOfBounds>,
    ) -> Result<T, Rejection> {
        let (robot, run_id) = match (kind, keys::parse_robot_key(&self.prefix, key)) {
            (MessageKind::Report, Some(RobotKey::Report { robot, run_id }))
            | (MessageKind::Samples, Some(RobotKey::Samples { robot, run_id })) => (robot, run_id),
            _ => {
                let key = key.to_owned();
                return Err(Rejection::NotItsKey { kind, key });
            }
        };
        let key = || key.to_owned();
        let what = match kind {
            MessageKind::Report => "report",
            MessageKind::Samples => "batch",
        };
        bounds::check_size(what, payload.len(), max).map_err(|error| Rejection::OutOfBounds {
            key: key(),
            kind,
            error,
        })?;
        let message: T = parse(payload).map_err(|error| match kind {
            MessageKind::Report => Rejection::NotAReport { key: key(), error },
            MessageKind::Samples => Rejection::NotABatch { key: key(), error },
        })?;
        let (r, id) = names(&message);
        if r != robot || id != run_id {
            return Err(match kind {
                MessageKind::Report => Rejection::ReportOfAnotherRun {
                    key: key(),
                    robot: r.to_owned(),
                    run_id: id.to_owned(),
                },
                MessageKind::Samples => Rejection::BatchOfAnotherRun { key: key() },
            });
        }
        check(&message).map_err(|error| Rejection::OutOfBounds {
            key: key(),
            kind,
            error,
        })?;
        Ok(message)
    }

    /// A decoded report whose key named its robot and run.
    pub fn run_report(&mut self, report: RunReport) -> Vec<Action> {
        let id = (report.robot.clone(), report.run_id.clone());
        if self.pending.contains_key(&id) {
            return Vec::new(); // on its way to the archive already
        }
        if self.index.get(&report.robot, &report.run_id).is_some() {
            // Counted once. If it was archived, acknowledge again: the agent may have missed
            // the first acknowledgement. Without an archive nothing is ever acknowledged.
            if self.archiving && !self.unarchived.contains(&id) {
                if !self.index.conflicts_with(&report)
                    || self
                        .archived_conflicts
                        .contains(&self.conflict_key(&report))
                {
                    return self.accept(report);
                }
                // Another version of a run archived: archived too before it is acknowledged.
                if let Some(failure) = &self.failure {
                    let why = NotDurable::Refused(failure.clone());
                    return self.not_archived(report, why);
                }
                let action = Action::ArchiveConflict(Box::new(report.clone()));
                self.pending.insert(
                    id,
                    Pending {
                        report,
                        conflict: true,
                    },
                );
                return vec![action];
            }
            let mut actions = Vec::new();
            self.insert(report, &mut actions);
            return actions;
        }
        if !self.archiving {
            // Counted but not acknowledged: the agent keeps it until an archiving aggregator
            // takes it.
            let mut actions = Vec::new();
            self.insert(report, &mut actions);
            return actions;
        }
        if let Some(failure) = &self.failure {
            let why = NotDurable::Refused(failure.clone());
            return self.not_archived(report, why);
        }
        let action = Action::Archive(Box::new(report.clone()));
        self.pending.insert(
            id,
            Pending {
                report,
                conflict: false,
            },
        );
        vec![action]
    }

    /// What the archive said of a report of an [`Action::Archive`] or an
    /// [`Action::ArchiveConflict`]: on disk (then it is counted and acknowledged) or not (then
    /// it is counted, not acknowledged).
    pub fn durable(
        &mut self,
        robot: &str,
        run_id: &str,
        result: Result<(), NotDurable>,
    ) -> Vec<Action> {
        let Some(pending) = self.pending.remove(&(robot.to_owned(), run_id.to_owned())) else {
            return Vec::new(); // not a report this intake handed over
        };
        match result {
            Ok(()) => {
                if pending.conflict {
                    self.remember_conflict(&pending.report);
                    self.status.conflicts_archived += 1;
                }
                self.accept(pending.report)
            }
            Err(why) => self.not_archived(pending.report, why),
        }
    }

    /// An [`Action::Acknowledge`] went out.
    pub fn acknowledged(&mut self) {
        self.status.acknowledged += 1;
    }

    /// A batch of live records received on `key`.
    pub fn samples(&mut self, key: &str, payload: &[u8]) -> Vec<Action> {
        let kind = MessageKind::Samples;
        let decoded = self.decode(
            kind,
            key,
            payload,
            bounds::MAX_BATCH_BYTES,
            |p| serde_json::from_slice(p).map_err(|e| e.to_string()),
            |b: &SampleBatch| (b.robot.as_str(), b.run_id.as_str()),
            bounds::check_batch,
        );
        match decoded {
            Ok(batch) => {
                self.status.sample_batches_json = self.status.sample_batches_json.saturating_add(1);
                self.sample_batch(batch, None)
            }
            Err(reason) => self.reject(kind, reason),
        }
    }

    /// A batch of live records in CDR ([`fleet_proto::record_batch`]) on `key`: checked as
    /// [`Intake::samples`] checks JSON, and archived as it came.
    pub fn samples_cdr(&mut self, key: &str, payload: Vec<u8>) -> Vec<Action> {
        let kind = MessageKind::Samples;
        let decoded = self.decode(
            kind,
            key,
            &payload,
            bounds::MAX_BATCH_BYTES,
            |p| fleet_proto::record_batch::decode(p).map_err(|e| e.to_string()),
            |b: &SampleBatch| (b.robot.as_str(), b.run_id.as_str()),
            bounds::check_batch,
        );
        match decoded {
            Ok(batch) => {
                self.status.sample_batches_cdr = self.status.sample_batches_cdr.saturating_add(1);
                self.sample_batch(batch, Some(payload))
            }
            Err(reason) => self.reject(kind, reason),
        }
    }

    /// A decoded batch of live records whose key named its robot and run, with the CDR it
    /// came as, if it came as CDR.
    pub fn sample_batch(&mut self, batch: SampleBatch, cdr: Option<Vec<u8>>) -> Vec<Action> {
        // The run is reported already: its live records came before its report (they always
        // go first), and these are them again, offered from an agent's spool with a report
        // whose acknowledgement it missed. Not archived twice.
        if self.index.get(&batch.robot, &batch.run_id).is_some() {
            self.status.sample_batches_repeated =
                self.status.sample_batches_repeated.saturating_add(1);
            return Vec::new();
        }
        let up = self.follow(&batch.robot, &batch.run_id, batch.seq, batch.dropped);
        let s = &mut self.status;
        s.sample_batches = s.sample_batches.saturating_add(1);
        s.samples = s.samples.saturating_add(batch.records.len() as u64);
        s.sample_batches_lost = s.sample_batches_lost.saturating_add(up.lost);
        s.samples_dropped_by_agents = s.samples_dropped_by_agents.saturating_add(up.dropped);
        if self.archiving {
            vec![Action::ArchiveSamples(batch, cdr)]
        } else {
            Vec::new()
        }
    }

    /// Records `seq` as the last batch of a run and `dropped` as its agent's drops so far;
    /// returns how many batches it says were lost and how many drops it adds to the total.
    fn follow(&mut self, robot: &str, run_id: &str, seq: u64, dropped: u64) -> Followup {
        if !self.last_seq.contains_key(robot) && self.last_seq.len() >= SEQ_ROBOTS {
            return Followup::default();
        }
        let runs = self.last_seq.entry(robot.to_owned()).or_default();
        match runs.iter_mut().find(|f| f.run_id == run_id) {
            Some(f) => {
                let previous = std::mem::replace(&mut f.seq, seq);
                // seq > previous: no overflow, whatever the values.
                let lost = if seq > previous {
                    seq - previous - 1
                } else {
                    0
                };
                // A batch overtaken by a later one says less: it adds nothing.
                let added = dropped.saturating_sub(f.dropped);
                f.dropped = f.dropped.max(dropped);
                Followup {
                    lost,
                    dropped: added,
                }
            }
            None => {
                if runs.len() >= SEQ_RUNS_PER_ROBOT {
                    runs.pop_front();
                }
                runs.push_back(Followed {
                    run_id: run_id.to_owned(),
                    seq,
                    dropped,
                });
                Followup {
                    lost: seq, // batches 0 to seq - 1 never came
                    dropped,
                }
            }
        }
    }

    /// A run's report arrived: its batch numbers are no longer followed.
    fn forget_seq(&mut self, robot: &str, run_id: &str) {
        if let Some(runs) = self.last_seq.get_mut(robot) {
            runs.retain(|f| f.run_id != run_id);
            if runs.is_empty() {
                self.last_seq.remove(robot);
            }
        }
    }

    /// Runs whose batch numbers are followed now.
    pub fn followed_runs(&self) -> usize {
        self.last_seq.values().map(VecDeque::len).sum()
    }

    /// The archive dropped the `records` live records of an [`Action::ArchiveSamples`].
    pub fn samples_dropped(&mut self, records: u64) {
        self.status.samples_dropped_by_archive += records;
        if self.status.archive_error.is_none() {
            self.status.archive_error = self.failure.as_ref().map(|f| f.to_string());
        }
    }

    /// Counts a rejected message.
    fn reject(&mut self, kind: MessageKind, reason: Rejection) -> Vec<Action> {
        let count = self
            .status
            .rejected
            .entry(kind.name().to_owned())
            .or_default();
        *count += 1;
        vec![Action::Rejected {
            kind,
            reason,
            count: *count,
        }]
    }

    /// Counts a report once (a refusal of the index goes to `actions`).
    fn insert(&mut self, report: RunReport, actions: &mut Vec<Action>) -> Inserted {
        let id = (report.robot.clone(), report.run_id.clone());
        self.forget_seq(&id.0, &id.1);
        let inserted = self.index.insert(report);
        match inserted {
            Inserted::New => self.status.runs += 1,
            Inserted::Duplicate => self.status.duplicate_reports += 1,
            Inserted::Conflict => self.status.conflicting_reports += 1,
            Inserted::Full => actions.push(Action::Refused {
                robot: id.0,
                run_id: id.1,
                reason: Refusal::IndexFull,
            }),
        }
        inserted
    }

    /// Counts a durable report (once) and acknowledges it to its agent.
    fn accept(&mut self, report: RunReport) -> Vec<Action> {
        let (robot, run_id) = (report.robot.clone(), report.run_id.clone());
        let mut actions = Vec::new();
        if self.insert(report, &mut actions) == Inserted::New {
            actions.push(Action::Collected {
                robot: robot.clone(),
                run_id: run_id.clone(),
            });
        }
        actions.push(Action::Acknowledge(Ack {
            robot,
            run_id,
            aggregator: self.name.clone(),
        }));
        actions
    }

    /// Counts a report the archive could not take, without acknowledging it: its agent keeps
    /// it in its spool for an aggregator whose archive works.
    fn not_archived(&mut self, report: RunReport, why: NotDurable) -> Vec<Action> {
        let id = (report.robot.clone(), report.run_id.clone());
        let mut actions = vec![Action::Refused {
            robot: id.0.clone(),
            run_id: id.1.clone(),
            reason: Refusal::NotArchived(why),
        }];
        if self.insert(report, &mut actions) == Inserted::New {
            self.unarchived.insert(id);
            self.status.not_archived += 1;
        }
        if let Some(f) = &self.failure {
            self.status.archive_error = Some(f.to_string());
        }
        actions
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{batch, run, travel_time};

    fn report(robot: &str, run_id: &str, travel_time_s: f64) -> RunReport {
        run(robot, run_id, "dwa")
            .metrics(travel_time(travel_time_s))
            .build()
    }

    fn key(r: &RunReport) -> String {
        format!("fleet/robots/{}/runs/{}/report", r.robot, r.run_id)
    }

    fn json(r: &RunReport) -> Vec<u8> {
        serde_json::to_vec(r).unwrap()
    }

    fn ack(robot: &str, run_id: &str) -> Action {
        Action::Acknowledge(Ack {
            robot: robot.into(),
            run_id: run_id.into(),
            aggregator: "main".into(),
        })
    }

    fn archiving() -> Intake {
        Intake::new("main", "fleet", true)
    }

    /// Feeds a report; if the intake archives it, says it is durable and sends its
    /// acknowledgements. Returns every action.
    fn deliver(intake: &mut Intake, r: &RunReport) -> Vec<Action> {
        let mut actions = intake.report(&key(r), &json(r));
        if let Some(Action::Archive(_) | Action::ArchiveConflict(_)) = actions.first() {
            actions.extend(intake.durable(&r.robot, &r.run_id, Ok(())));
        }
        for a in &actions {
            if let Action::Acknowledge(_) = a {
                intake.acknowledged();
            }
        }
        actions
    }

    fn failure() -> Arc<ArchiveError> {
        Arc::new(ArchiveError::Io {
            path: "archive/s-001.mcap".into(),
            source: std::io::Error::other("File too large"),
        })
    }

    #[test]
    fn a_new_report_is_counted_and_acknowledged_once_durable() {
        let mut intake = archiving();
        let r = report("bot1", "r1", 40.0);
        let actions = intake.report(&key(&r), &json(&r));
        assert_eq!(actions, [Action::Archive(Box::new(r.clone()))]);
        // Not counted before it is on disk.
        assert_eq!((intake.status().runs, intake.pending_reports()), (0, 1));
        // Offered again meanwhile: it is on its way already.
        assert_eq!(intake.report(&key(&r), &json(&r)), []);
        let actions = intake.durable("bot1", "r1", Ok(()));
        assert_eq!(
            actions,
            [
                Action::Collected {
                    robot: "bot1".into(),
                    run_id: "r1".into()
                },
                ack("bot1", "r1")
            ]
        );
        intake.acknowledged();
        let s = intake.status();
        assert_eq!((s.runs, s.duplicate_reports, s.acknowledged), (1, 0, 1));
        assert_eq!(intake.pending_reports(), 0);
        assert_eq!(intake.index().get("bot1", "r1"), Some(&r));
        // A durability nobody asked for changes nothing.
        assert_eq!(intake.durable("bot1", "r9", Ok(())), []);
    }

    #[test]
    fn a_duplicate_report_is_acknowledged_again_and_counted_once() {
        let mut intake = archiving();
        let r = report("bot1", "r1", 40.0);
        deliver(&mut intake, &r);
        let again = deliver(&mut intake, &r);
        assert_eq!(again, [ack("bot1", "r1")], "not archived twice");
        let s = intake.status();
        assert_eq!(
            (
                s.runs,
                s.duplicate_reports,
                s.conflicting_reports,
                s.acknowledged
            ),
            (1, 1, 0, 2)
        );
        assert_eq!(intake.index().len(), 1);
    }

    #[test]
    fn a_conflicting_report_is_archived_and_acknowledged_only_once_durable() {
        let mut intake = archiving();
        // A forged report arrives first and is archived.
        let forged = report("bot1", "r1", 40.0);
        deliver(&mut intake, &forged);
        // The genuine one: archived as a conflict, not acknowledged yet.
        let genuine = report("bot1", "r1", 99.0);
        let actions = intake.report(&key(&genuine), &json(&genuine));
        assert_eq!(
            actions,
            [Action::ArchiveConflict(Box::new(genuine.clone()))]
        );
        assert_eq!(intake.pending_reports(), 1);
        assert_eq!(intake.status().conflicting_reports, 0);
        // Offered again meanwhile: on its way already.
        assert_eq!(intake.report(&key(&genuine), &json(&genuine)), []);
        // Durable: acknowledged, counted as a conflict; the statistics keep the first.
        assert_eq!(intake.durable("bot1", "r1", Ok(())), [ack("bot1", "r1")]);
        intake.acknowledged();
        let s = intake.status();
        assert_eq!(
            (
                s.runs,
                s.duplicate_reports,
                s.conflicting_reports,
                s.conflicts_archived,
                s.acknowledged
            ),
            (1, 0, 1, 1, 2)
        );
        assert_eq!(intake.index().get("bot1", "r1"), Some(&forged));
        // The archived conflict offered again (a missed acknowledgement): acknowledged again,
        // not archived twice.
        assert_eq!(deliver(&mut intake, &genuine), [ack("bot1", "r1")]);
        assert_eq!(intake.status().conflicts_archived, 1);
        // A third version the archive cannot make durable: counted, never acknowledged.
        let third = report("bot1", "r1", 7.0);
        assert!(matches!(
            intake.report(&key(&third), &json(&third))[..],
            [Action::ArchiveConflict(_)]
        ));
        let why = NotDurable::Refused(Arc::new(ArchiveError::Stopped));
        let actions = intake.durable("bot1", "r1", Err(why.clone()));
        assert_eq!(
            actions,
            [Action::Refused {
                robot: "bot1".into(),
                run_id: "r1".into(),
                reason: Refusal::NotArchived(why)
            }]
        );
        let s = intake.status();
        assert_eq!((s.conflicting_reports, s.conflicts_archived), (3, 1));
        assert_eq!(intake.index().get("bot1", "r1"), Some(&forged));
    }

    #[test]
    fn conflicts_read_back_from_the_archive_are_not_archived_again() {
        let mut intake = archiving();
        let first = report("bot1", "r1", 40.0);
        let other = report("bot1", "r1", 99.0);
        intake.preload([first.clone()]);
        intake.preload_conflicts([other.clone()]);
        assert_eq!(deliver(&mut intake, &other), [ack("bot1", "r1")]);
        // After an archive failure, a new conflict is refused, not acknowledged.
        intake.archive_failed(failure());
        let third = report("bot1", "r1", 7.0);
        assert!(matches!(
            intake.report(&key(&third), &json(&third))[..],
            [Action::Refused { .. }]
        ));
        assert_eq!(intake.index().get("bot1", "r1"), Some(&first));
    }

    #[test]
    fn a_report_the_archive_refuses_is_counted_and_never_acknowledged() {
        let mut intake = archiving();
        let r = report("bot1", "r1", 40.0);
        assert!(matches!(
            intake.report(&key(&r), &json(&r))[..],
            [Action::Archive(_)]
        ));
        // The archive refused it at once (its writer had stopped).
        let why = NotDurable::Refused(Arc::new(ArchiveError::Stopped));
        let actions = intake.durable("bot1", "r1", Err(why.clone()));
        assert_eq!(
            actions,
            [Action::Refused {
                robot: "bot1".into(),
                run_id: "r1".into(),
                reason: Refusal::NotArchived(why)
            }]
        );
        let s = intake.status();
        assert_eq!((s.runs, s.not_archived, s.acknowledged), (1, 1, 0));
        // No failure known: the status names none.
        assert_eq!(s.archive_error, None);
        // Offered again (a resync): counted once, still not acknowledged, not archived again.
        assert_eq!(intake.report(&key(&r), &json(&r)), []);
        let s = intake.status();
        assert_eq!((s.runs, s.not_archived, s.duplicate_reports), (1, 1, 1));
    }

    #[test]
    fn after_a_durability_failure_reports_are_counted_not_archived() {
        let mut intake = archiving();
        let before = report("bot1", "before", 10.0);
        deliver(&mut intake, &before);
        // The write failed: the writer tells the report, and the archive is failed for good.
        let lost = report("bot1", "lost", 20.0);
        assert!(matches!(
            intake.report(&key(&lost), &json(&lost))[..],
            [Action::Archive(_)]
        ));
        let f = failure();
        intake.archive_failed(f.clone());
        let actions = intake.durable("bot1", "lost", Err(NotDurable::WriteFailed(f.clone())));
        assert!(
            matches!(
                &actions[..],
                [Action::Refused {
                    reason: Refusal::NotArchived(NotDurable::WriteFailed(_)),
                    ..
                }]
            ),
            "{actions:?}"
        );
        let s = intake.status();
        assert_eq!((s.runs, s.not_archived, s.acknowledged), (2, 1, 1));
        assert_eq!(s.archive_error.as_deref(), Some(f.to_string().as_str()));
        // A new report is not even handed to the archive.
        let after = report("bot2", "after", 30.0);
        let actions = intake.report(&key(&after), &json(&after));
        assert_eq!(
            actions,
            [Action::Refused {
                robot: "bot2".into(),
                run_id: "after".into(),
                reason: Refusal::NotArchived(NotDurable::Refused(f.clone()))
            }]
        );
        // The run archived before is still acknowledged again when offered.
        assert_eq!(deliver(&mut intake, &before), [ack("bot1", "before")]);
        let s = intake.status();
        assert_eq!(
            (s.runs, s.not_archived, s.duplicate_reports, s.acknowledged),
            (3, 2, 1, 2)
        );
    }

    #[test]
    fn resynced_reports_from_a_spool_archive_the_new_and_acknowledge_the_known() {
        let mut intake = archiving();
        // Runs archived by an earlier session.
        let old: Vec<RunReport> = (0..3)
            .map(|k| report("bot1", &format!("old{k}"), 1.0))
            .collect();
        intake.preload(old.clone());
        assert_eq!(intake.status().runs, 3);
        // The spool answers with two of the old runs and a new one.
        let new = report("bot1", "new", 2.0);
        let mut actions = Vec::new();
        for r in [&old[0], &new, &old[2]] {
            actions.extend(intake.report(&key(r), &json(r)));
        }
        assert_eq!(
            actions,
            [
                ack("bot1", "old0"),
                Action::Archive(Box::new(new.clone())),
                ack("bot1", "old2")
            ]
        );
        assert_eq!(
            intake.durable("bot1", "new", Ok(()))[1..],
            [ack("bot1", "new")]
        );
        let s = intake.status();
        assert_eq!((s.runs, s.duplicate_reports), (4, 2));
    }

    #[test]
    fn without_an_archive_reports_are_counted_and_never_acknowledged() {
        let mut intake = Intake::new("main", "fleet", false);
        let r = report("bot1", "r1", 40.0);
        assert_eq!(intake.report(&key(&r), &json(&r)), []);
        assert_eq!(intake.report(&key(&r), &json(&r)), []);
        let s = intake.status();
        assert_eq!((s.runs, s.duplicate_reports, s.acknowledged), (1, 1, 0));
        let b = batch("bot1", "r2", 0, 3);
        assert_eq!(intake.samples(&samples_key(&b), &batch_json(&b)), []);
        assert_eq!(intake.status().samples, 3);
    }

    #[test]
    fn live_records_of_a_run_already_reported_are_not_archived_again() {
        let mut intake = archiving();
        let b = batch("bot1", "r1", 0, 3);
        assert!(matches!(
            &intake.samples(&samples_key(&b), &batch_json(&b))[..],
            [Action::ArchiveSamples(..)]
        ));
        let r = report("bot1", "r1", 40.0);
        deliver(&mut intake, &r);
        // The spool offers the run again, records first: they are not archived twice.
        assert_eq!(intake.samples(&samples_key(&b), &batch_json(&b)), []);
        let s = intake.status();
        assert_eq!((s.samples, s.sample_batches_repeated), (3, 1));
    }

    #[test]
    fn reports_with_tasks_or_labels_out_of_bounds_are_rejected_and_counted() {
        let mut intake = archiving();
        let mut long_task = report("bot1", "r1", 1.0);
        long_task.task = Some("t".repeat(fleet_proto::task::MAX_TASK + 1));
        let mut many = report("bot1", "r2", 1.0);
        for i in 0..=fleet_proto::task::MAX_LABELS {
            many.labels.insert(format!("k{i}"), "v".into());
        }
        let mut bad_key = report("bot1", "r3", 1.0);
        bad_key.labels.insert("a=b".into(), "v".into());
        for r in [&long_task, &many, &bad_key] {
            let actions = intake.report(&key(r), &json(r));
            assert!(
                matches!(
                    &actions[..],
                    [Action::Rejected {
                        reason: Rejection::OutOfBounds { .. },
                        ..
                    }]
                ),
                "{actions:?}"
            );
        }
        assert_eq!(intake.status().rejected["report"], 3);
        assert_eq!(intake.status().runs, 0);
        let mut ok = report("bot1", "r4", 1.0);
        ok.task = Some("office02/1".into());
        ok.labels.insert("stack".into(), "humble".into());
        assert!(matches!(
            &intake.report(&key(&ok), &json(&ok))[..],
            [Action::Archive(_)]
        ));
    }

    #[test]
    fn reports_and_batches_beyond_their_bounds_are_rejected_and_counted() {
        let mut intake = archiving();
        // Beyond the size bound: refused before it is parsed, though it is valid JSON.
        let mut huge = report("bot1", "r1", 1.0);
        huge.reason = "x".repeat(fleet_proto::bounds::MAX_REPORT_BYTES);
        // Finite but absurd values.
        let mut overflowing = report("bot1", "r2", 1.0);
        overflowing.metrics.travel_time = Some(1e200);
        let mut danger = report("bot1", "r3", 1.0);
        danger.metrics.time_in_danger = Some(5000.0);
        let mut escape = report("bot1", "r4", 1.0);
        escape.planner = "dwa\u{1b}[2J".into();
        for (r, field) in [
            (&huge, "report"),
            (&overflowing, "metrics.travel_time"),
            (&danger, "metrics.time_in_danger"),
            (&escape, "planner"),
        ] {
            let actions = intake.report(&key(r), &json(r));
            match &actions[..] {
                [Action::Rejected {
                    reason: Rejection::OutOfBounds { error, .. },
                    ..
                }] => assert_eq!(error.field, field),
                other => panic!("{other:?}"),
            }
        }
        assert_eq!(intake.status().rejected["report"], 4);
        assert_eq!(intake.status().runs, 0);
        // A batch of too many records, and one with a negative distance.
        let big = batch("bot1", "r5", 0, fleet_proto::bounds::MAX_BATCH_RECORDS + 1);
        let mut negative = batch("bot1", "r5", 1, 3);
        negative.records[1].d = Some(-0.5);
        for b in [&big, &negative] {
            let actions = intake.samples(&samples_key(b), &batch_json(b));
            assert!(
                matches!(
                    &actions[..],
                    [Action::Rejected {
                        reason: Rejection::OutOfBounds { .. },
                        ..
                    }]
                ),
                "{actions:?}"
            );
        }
        assert_eq!(intake.status().rejected["samples"], 2);
        assert_eq!(intake.status().samples, 0);
    }

    #[test]
    fn archived_reports_out_of_bounds_are_skipped_at_start_and_said() {
        let mut intake = archiving();
        let good = report("bot1", "r1", 10.0);
        let mut bad = report("bot1", "r2", 10.0);
        bad.metrics.travel_time = Some(1e200);
        let skipped = intake.preload([good, bad.clone()]);
        assert_eq!(skipped.len(), 1);
        assert_eq!(skipped[0].0, bad);
        assert_eq!(skipped[0].1.field, "metrics.travel_time");
        assert_eq!(intake.status().runs, 1);
        assert_eq!(intake.status().skipped_at_start, 1);
    }

    #[test]
    fn messages_that_are_not_reports_or_batches_are_rejected_by_kind() {
        let mut intake = archiving();
        let r = report("bot1", "r3", 1.0);
        let inputs: [(&str, Vec<u8>); 3] = [
            ("fleet/robots/bot1/runs/r1/report", b"not json".to_vec()),
            ("fleet/robots/bot1/runs/other/report", json(&r)),
            ("fleet/elsewhere", json(&r)),
        ];
        let mut counts = Vec::new();
        for (key, payload) in &inputs {
            match &intake.report(key, payload)[..] {
                [Action::Rejected {
                    kind: MessageKind::Report,
                    reason,
                    count,
                }] => counts.push((reason.clone(), *count)),
                other => panic!("{key}: {other:?}"),
            }
        }
        assert!(matches!(counts[0], (Rejection::NotAReport { .. }, 1)));
        assert_eq!(
            counts[1].0.to_string(),
            "fleet/robots/bot1/runs/other/report: the report says robot \"bot1\" run \"r3\""
        );
        assert!(matches!(counts[2], (Rejection::NotItsKey { .. }, 3)));
        let b = batch("bot1", "r1", 0, 3);
        let actions = intake.samples("fleet/robots/bot1/runs/r2/samples", &batch_json(&b));
        assert!(matches!(
            actions[..],
            [Action::Rejected {
                kind: MessageKind::Samples,
                reason: Rejection::BatchOfAnotherRun { .. },
                count: 1
            }]
        ));
        assert_eq!(
            intake.status().rejected,
            BTreeMap::from([("report".to_owned(), 3), ("samples".to_owned(), 1)])
        );
        assert_eq!(intake.status().runs, 0);
    }

    fn samples_key(b: &SampleBatch) -> String {
        format!("fleet/robots/{}/runs/{}/samples", b.robot, b.run_id)
    }

    fn batch_json(b: &SampleBatch) -> Vec<u8> {
        serde_json::to_vec(b).unwrap()
    }

    #[test]
    fn batch_numbers_are_followed_within_bounds_and_never_overflow() {
        let mut intake = archiving();
        let feed = |intake: &mut Intake, robot: &str, run: &str, seq: u64| {
            let b = batch(robot, run, seq, 1);
            intake.samples(&samples_key(&b), &batch_json(&b));
        };
        // u64::MAX, then anything after it: no overflow, no panic.
        feed(&mut intake, "bot1", "r1", 0);
        feed(&mut intake, "bot1", "r1", u64::MAX);
        feed(&mut intake, "bot1", "r1", u64::MAX);
        feed(&mut intake, "bot1", "r1", 3);
        feed(&mut intake, "bot2", "r1", u64::MAX);
        feed(&mut intake, "bot3", "r1", u64::MAX);
        let s = intake.status();
        assert_eq!(s.sample_batches, 6);
        assert_eq!(s.sample_batches_lost, u64::MAX, "saturated");
        // A robot making up run ids: at most SEQ_RUNS_PER_ROBOT followed.
        for k in 0..1000 {
            feed(&mut intake, "forger", &format!("f{k}"), 0);
        }
        assert_eq!(intake.followed_runs(), 3 + SEQ_RUNS_PER_ROBOT);
        // Made-up robots: at most SEQ_ROBOTS followed.
        for k in 0..SEQ_ROBOTS + 100 {
            feed(&mut intake, &format!("x{k}"), "r", 0);
        }
        assert_eq!(
            intake.followed_runs(),
            SEQ_ROBOTS - 4 + 3 + SEQ_RUNS_PER_ROBOT
        );
        // A run's report ends its following.
        let r = report("bot1", "r1", 1.0);
        deliver(&mut intake, &r);
        assert_eq!(
            intake.followed_runs(),
            SEQ_ROBOTS - 4 + 2 + SEQ_RUNS_PER_ROBOT
        );
    }

    #[test]
    fn gaps_in_a_runs_batch_numbers_count_lost_batches() {
        let mut intake = archiving();
        for (run, seq) in [("r1", 0), ("r1", 1), ("r1", 4), ("r1", 5), ("r2", 2)] {
            let b = batch("bot1", run, seq, 10);
            let actions = intake.samples(&samples_key(&b), &batch_json(&b));
            assert_eq!(actions, [Action::ArchiveSamples(b, None)]);
        }
        let s = intake.status();
        // r1 misses 2 and 3; r2 misses 0 and 1.
        assert_eq!(
            (s.sample_batches, s.samples, s.sample_batches_lost),
            (5, 50, 4)
        );
        // Agents' own drops: r1's count went from 0 to 7, r2's is 0.
        let mut b = batch("bot1", "r1", 6, 2);
        b.dropped = 7;
        intake.samples(&samples_key(&b), &batch_json(&b));
        assert_eq!(intake.status().samples_dropped_by_agents, 7);
        assert_eq!(intake.status().sample_batches_lost, 4);
        // The archive dropped a batch: counted; the failure, once known, named.
        intake.samples_dropped(2);
        assert_eq!(intake.status().samples_dropped_by_archive, 2);
        assert_eq!(intake.status().archive_error, None);
        let f = failure();
        intake.archive_failed(f.clone());
        intake.samples_dropped(3);
        let s = intake.status();
        assert_eq!(s.samples_dropped_by_archive, 5);
        assert_eq!(s.archive_error, Some(f.to_string()));
    }

    #[test]
    fn the_agents_drops_are_the_sum_of_each_runs_latest_count() {
        let mut intake = archiving();
        let feed = |intake: &mut Intake, robot: &str, run: &str, seq: u64, dropped: u64| {
            let mut b = batch(robot, run, seq, 1);
            b.dropped = dropped;
            intake.samples(&samples_key(&b), &batch_json(&b));
            intake.status().samples_dropped_by_agents
        };
        // bot1/r1's count grows 0, 3, 3, 5: the total follows it.
        assert_eq!(feed(&mut intake, "bot1", "r1", 0, 0), 0);
        assert_eq!(feed(&mut intake, "bot1", "r1", 1, 3), 3);
        assert_eq!(feed(&mut intake, "bot1", "r1", 2, 3), 3);
        assert_eq!(feed(&mut intake, "bot1", "r1", 3, 5), 5);
        // bot1/r2 starts at 2, then 4: 5 + 4.
        assert_eq!(feed(&mut intake, "bot1", "r2", 0, 2), 5 + 2);
        assert_eq!(feed(&mut intake, "bot1", "r2", 1, 4), 5 + 4);
        // The same run id on another robot is another run: 5 + 4 + 10.
        assert_eq!(feed(&mut intake, "bot2", "r1", 0, 10), 19);
        // A batch overtaken by later ones says less: nothing added.
        assert_eq!(feed(&mut intake, "bot1", "r1", 1, 3), 19);
        // A run's report ends its following; its drops stay in the total.
        deliver(&mut intake, &report("bot1", "r2", 1.0));
        assert_eq!(intake.status().samples_dropped_by_agents, 19);
        assert_eq!(intake.followed_runs(), 2);
        // The largest count a run can hold is added; one beyond it refuses the batch.
        let most = fleet_proto::bounds::MAX_RECORDS;
        assert_eq!(feed(&mut intake, "bot3", "r1", 0, most), 19 + most);
        assert_eq!(feed(&mut intake, "bot3", "r2", 0, u64::MAX), 19 + most);
        assert_eq!(intake.status().rejected["samples"], 1);
    }
}
