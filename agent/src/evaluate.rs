//! Offline evaluation of run logs: each log's records through the metrics engine, with the
//! distance taken from the log or recomputed from a map. `fleet-agent evaluate` is this
//! module plus printing.

use std::path::Path;

use fleet_core::stats::Summarize;
use fleet_proto::metrics::{Metric, Metrics};
use fleet_proto::summary::MetricSummary;
use serde::Serialize;

use fleet_core::distance::DistanceField;
use fleet_core::metrics::{MetricsEngine, RejectionCounts, SettingsError};
use fleet_core::runlog::{LogError, LogFormat, LogReader, LogRecord};

/// Where the distances `d` of an evaluation came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DistanceSource {
    /// The log's own `d` column.
    Log,
    /// Recomputed from a map at each record's `(x, y)`.
    Map,
}

/// The result of evaluating one log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    /// The log, as named on the command line.
    pub log: String,
    pub format: LogFormat,
    pub d_source: DistanceSource,
    /// The safety distance the metrics were computed with, metres.
    pub d_safe: f64,
    /// Records used (N).
    pub records: u64,
    /// Records not used, in all.
    pub rejected_records: u64,
    /// Records not used, by reason.
    pub rejections: RejectionCounts,
    pub metrics: Metrics,
}

/// Why a log could not be evaluated.
#[derive(Debug, thiserror::Error)]
pub enum EvaluateError {
    #[error(transparent)]
    Log(#[from] LogError),
    #[error(transparent)]
    Settings(#[from] SettingsError),
    #[error("{file}: the log has no `d` column; give a map to compute the distances from")]
    NoDistance { file: String },
}

/// Evaluates the log at `path` with safety distance `d_safe`. With `map`, every record's `d`
/// is recomputed from the map at its position; without, the log's `d` is used.
pub fn evaluate_log(
    path: &Path,
    d_safe: f64,
    map: Option<&DistanceField>,
) -> Result<Evaluation, EvaluateError> {
    evaluate_reader(LogReader::open(path)?, d_safe, map)
}

/// Evaluates the records of an open log; see [`evaluate_log`].
pub fn evaluate_reader(
    reader: LogReader,
    d_safe: f64,
    map: Option<&DistanceField>,
) -> Result<Evaluation, EvaluateError> {
    let mut engine = MetricsEngine::new(d_safe)?;
    let file = reader.file().to_owned();
    if map.is_none() && !reader.has_distance() {
        return Err(EvaluateError::NoDistance { file });
    }
    let format = reader.format();
    let mut lines = 0_u64;
    for item in reader {
        let LogRecord { line, mut record } = item?;
        lines += 1;
        if let Some(field) = map {
            if record.x.is_finite() && record.y.is_finite() {
                record.d = field.sample(fleet_core::geometry::Point2::new(record.x, record.y));
            }
        }
        if let Err(why) = engine.push(&record) {
            tracing::debug!("{file}:{line}: record rejected: {why}");
        }
    }
    if lines == 0 {
        return Err(LogError::Empty { file }.into());
    }
    let rejections = engine.rejected();
    if rejections.total() > 0 {
        tracing::info!(
            "{file}: {} of {lines} records rejected ({} non-finite, {} with time not increasing)",
            rejections.total(),
            rejections.non_finite,
            rejections.time_not_increasing
        );
    }
    Ok(Evaluation {
        log: file,
        format,
        d_source: if map.is_some() {
            DistanceSource::Map
        } else {
            DistanceSource::Log
        },
        d_safe,
        records: engine.records(),
        rejected_records: rejections.total(),
        rejections,
        metrics: engine.metrics(),
    })
}

/// Summary of each metric over several evaluations, in report order; absent values are left
/// out of a metric's `n`.
pub fn summarize(evaluations: &[Evaluation]) -> Vec<(Metric, MetricSummary)> {
    Metric::ALL
        .into_iter()
        .map(|m| {
            let values = evaluations.iter().filter_map(|e| e.metrics.get(m));
            (m, MetricSummary::from_values(values))
        })
        .collect()
}
