//! Printing evaluation results: a table for people, JSON and CSV for programs.

use std::fmt::Write as _;

use comfy_table::{presets::UTF8_FULL_CONDENSED, Cell, CellAlignment, Table};
use fleet_edge::format::{cell, machine};
use fleet_proto::metrics::Metric;
use fleet_proto::report::RunReport;
use fleet_proto::summary::MetricSummary;
use serde::Serialize;

use crate::evaluate::{summarize, Evaluation};

/// Output formats of the command-line tools.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Table,
    Json,
    Csv,
}

fn header(metric: Metric) -> String {
    format!("{}\n[{}]", metric.name(), metric.unit())
}

/// The evaluations as a table, with a summary over the logs when there are several.
pub fn table(evaluations: &[Evaluation]) -> String {
    let mut out = String::new();
    let mut t = Table::new();
    t.load_preset(UTF8_FULL_CONDENSED);
    let mut head = vec![
        "log".to_owned(),
        "records".to_owned(),
        "rejected".to_owned(),
    ];
    head.extend(Metric::ALL.map(header));
    t.set_header(head);
    for e in evaluations {
        let mut row = vec![
            Cell::new(&e.log),
            Cell::new(e.records).set_alignment(CellAlignment::Right),
            Cell::new(e.rejected_records).set_alignment(CellAlignment::Right),
        ];
        row.extend(
            Metric::ALL
                .map(|m| Cell::new(cell(e.metrics.get(m))).set_alignment(CellAlignment::Right)),
        );
        t.add_row(row);
    }
    let _ = writeln!(out, "{t}");
    if let Some(e) = evaluations.first() {
        let sources: Vec<_> = evaluations.iter().map(|e| e.d_source).collect();
        let source = if sources.iter().all(|&s| s == e.d_source) {
            format!("{:?}", e.d_source).to_lowercase()
        } else {
            "mixed".to_owned()
        };
        let _ = writeln!(out, "d_safe = {} m, distances from the {source}", e.d_safe);
    }
    if evaluations.len() > 1 {
        let mut s = Table::new();
        s.load_preset(UTF8_FULL_CONDENSED);
        s.set_header(["metric", "n", "mean", "std", "min", "median", "p95", "max"]);
        for (m, sum) in summarize(evaluations) {
            let mut row = vec![
                Cell::new(format!("{} [{}]", m.name(), m.unit())),
                Cell::new(sum.n).set_alignment(CellAlignment::Right),
            ];
            row.extend(
                [sum.mean, sum.std, sum.min, sum.median, sum.p95, sum.max]
                    .map(|v| Cell::new(cell(v)).set_alignment(CellAlignment::Right)),
            );
            s.add_row(row);
        }
        let _ = writeln!(out, "\nSummary over {} logs:\n{s}", evaluations.len());
    }
    out
}

#[derive(Serialize)]
struct JsonOutput<'a> {
    results: &'a [Evaluation],
    /// Each metric over the logs.
    summary: serde_json::Map<String, serde_json::Value>,
}

/// The evaluations and their summary as one JSON object:
/// `{"results": [...], "summary": {"travel_time": {"n": .., "mean": ..}, ...}}`.
pub fn json(evaluations: &[Evaluation]) -> String {
    let summary = summarize(evaluations)
        .into_iter()
        .map(|(m, s): (Metric, MetricSummary)| {
            (
                m.name().to_owned(),
                serde_json::to_value(s).unwrap_or_default(),
            )
        })
        .collect();
    let out = JsonOutput {
        results: evaluations,
        summary,
    };
    serde_json::to_string_pretty(&out).unwrap_or_default()
}

/// One CSV row per log; absent metrics are empty cells.
pub fn csv(evaluations: &[Evaluation]) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut head = vec![
        "log",
        "format",
        "d_source",
        "d_safe",
        "records",
        "rejected_records",
    ];
    head.extend(Metric::ALL.map(Metric::name));
    let _ = w.write_record(&head);
    for e in evaluations {
        let mut row = vec![
            e.log.clone(),
            format!("{:?}", e.format).to_lowercase(),
            format!("{:?}", e.d_source).to_lowercase(),
            e.d_safe.to_string(),
            e.records.to_string(),
            e.rejected_records.to_string(),
        ];
        row.extend(Metric::ALL.map(|m| machine(e.metrics.get(m))));
        let _ = w.write_record(&row);
    }
    String::from_utf8(w.into_inner().unwrap_or_default()).unwrap_or_default()
}

/// The evaluations in `format`.
pub fn render(format: Format, evaluations: &[Evaluation]) -> String {
    match format {
        Format::Table => table(evaluations),
        Format::Json => json(evaluations),
        Format::Csv => csv(evaluations),
    }
}

/// Run reports as a table: one row per run.
pub fn reports_table(reports: &[RunReport]) -> String {
    let mut t = Table::new();
    t.load_preset(UTF8_FULL_CONDENSED);
    let mut head: Vec<String> = ["robot", "planner", "run", "outcome", "records", "rejected"]
        .map(str::to_owned)
        .to_vec();
    head.extend(Metric::ALL.map(header));
    t.set_header(head);
    for r in reports {
        let mut row = vec![
            Cell::new(&r.robot),
            Cell::new(&r.planner),
            Cell::new(&r.run_id),
            Cell::new(r.outcome),
            Cell::new(r.records).set_alignment(CellAlignment::Right),
            Cell::new(r.rejected_records).set_alignment(CellAlignment::Right),
        ];
        row.extend(
            Metric::ALL
                .map(|m| Cell::new(cell(r.metrics.get(m))).set_alignment(CellAlignment::Right)),
        );
        t.add_row(row);
    }
    let mut out = format!("{t}\n");
    if let Some(r) = reports.first() {
        let _ = writeln!(out, "d_safe = {} m", r.d_safe);
    }
    out
}

/// Run reports as CSV: one row per run, absent metrics empty.
pub fn reports_csv(reports: &[RunReport]) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut head = vec![
        "robot",
        "planner",
        "map",
        "run_id",
        "outcome",
        "started_at",
        "ended_at",
        "records",
        "rejected_records",
        "d_safe",
    ];
    head.extend(Metric::ALL.map(Metric::name));
    let _ = w.write_record(&head);
    for r in reports {
        let mut row = vec![
            r.robot.clone(),
            r.planner.clone(),
            r.map.clone().unwrap_or_default(),
            r.run_id.clone(),
            r.outcome.to_string(),
            r.started_at.to_string(),
            r.ended_at.to_string(),
            r.records.to_string(),
            r.rejected_records.to_string(),
            r.d_safe.to_string(),
        ];
        row.extend(Metric::ALL.map(|m| machine(r.metrics.get(m))));
        let _ = w.write_record(&row);
    }
    String::from_utf8(w.into_inner().unwrap_or_default()).unwrap_or_default()
}

/// Run reports in `format`; JSON is `{"reports": [...]}`.
pub fn render_reports(format: Format, reports: &[RunReport]) -> String {
    match format {
        Format::Table => reports_table(reports),
        Format::Json => serde_json::to_string_pretty(&serde_json::json!({ "reports": reports }))
            .unwrap_or_default(),
        Format::Csv => reports_csv(reports),
    }
}
