//! Printing fleet statistics: planners as rows, each metric as `mean ± std`, the success rate
//! with its interval; as a table, Markdown, CSV or JSON.

use comfy_table::{presets::UTF8_FULL_CONDENSED, Cell, CellAlignment, Table};
use fleet_proto::metrics::Metric;
use fleet_proto::stats::{FleetStats, PlannerStats};
use fleet_proto::summary::MetricSummary;

/// Output formats of `fleet-aggregator stats` and `report`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StatsFormat {
    Table,
    Json,
    Csv,
    Markdown,
}

fn number(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e5 || v.abs() < 1e-3) {
        format!("{v:.2e}")
    } else {
        format!("{v:.3}")
    }
}

fn mean_std(s: &MetricSummary) -> String {
    match (s.mean, s.std) {
        (Some(m), Some(sd)) => format!("{} ± {}", number(m), number(sd)),
        (Some(m), None) => number(m),
        _ => "-".to_owned(),
    }
}

fn success(rate: Option<f64>, ci: Option<[f64; 2]>) -> String {
    match (rate, ci) {
        (Some(r), Some([lo, hi])) => {
            format!("{:.0}% [{:.0}, {:.0}]", r * 100.0, lo * 100.0, hi * 100.0)
        }
        (Some(r), None) => format!("{:.0}%", r * 100.0),
        _ => "-".to_owned(),
    }
}

/// The leading columns of a planner's row in every format: planner, runs, robots, outcomes.
fn counts(p: &PlannerStats) -> [String; 7] {
    [
        p.planner.clone(),
        p.runs.to_string(),
        p.robots.to_string(),
        p.outcomes.reached.to_string(),
        p.outcomes.collided.to_string(),
        p.outcomes.timeout.to_string(),
        p.outcomes.aborted.to_string(),
    ]
}

fn rows(stats: &FleetStats) -> (Vec<String>, Vec<Vec<String>>) {
    let mut head: Vec<String> = [
        "planner",
        "runs",
        "robots",
        "reached",
        "collided",
        "timeout",
        "aborted",
        "success [95% CI]",
    ]
    .map(str::to_owned)
    .to_vec();
    head.extend(Metric::ALL.map(|m| format!("{} [{}]", m.name(), m.unit())));
    let rows = stats
        .planners
        .iter()
        .map(|p| {
            let mut row = counts(p).to_vec();
            row.push(success(p.success_rate, p.success_rate_ci95));
            row.extend(Metric::ALL.map(|m| mean_std(p.metrics.get(m))));
            row
        })
        .collect();
    (head, rows)
}

/// The statistics in `format`.
pub fn render(format: StatsFormat, stats: &FleetStats) -> String {
    match format {
        StatsFormat::Json => serde_json::to_string_pretty(stats).unwrap_or_default(),
        StatsFormat::Table => {
            let (head, rows) = rows(stats);
            let mut t = Table::new();
            t.load_preset(UTF8_FULL_CONDENSED);
            t.set_header(head);
            for row in rows {
                t.add_row(row.into_iter().enumerate().map(|(k, c)| {
                    let cell = Cell::new(c);
                    if k == 0 {
                        cell
                    } else {
                        cell.set_alignment(CellAlignment::Right)
                    }
                }));
            }
            format!(
                "{t}\n{} runs; metrics as mean ± std over the runs where they are defined\n",
                stats.runs
            )
        }
        StatsFormat::Markdown => {
            let (head, rows) = rows(stats);
            let mut out = format!(
                "| {} |\n|{}|\n",
                head.join(" | "),
                vec!["---"; head.len()].join("|")
            );
            for row in rows {
                out.push_str(&format!("| {} |\n", row.join(" | ")));
            }
            out
        }
        StatsFormat::Csv => {
            let mut w = csv::Writer::from_writer(Vec::new());
            let mut head = vec![
                "planner".to_owned(),
                "runs".into(),
                "robots".into(),
                "reached".into(),
                "collided".into(),
                "timeout".into(),
                "aborted".into(),
                "success_rate".into(),
                "success_rate_ci95_low".into(),
                "success_rate_ci95_high".into(),
            ];
            for m in Metric::ALL {
                for part in ["n", "mean", "std", "min", "median", "p95", "max"] {
                    head.push(format!("{}_{part}", m.name()));
                }
            }
            let _ = w.write_record(&head);
            let opt = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_default();
            for p in &stats.planners {
                let mut row = counts(p).to_vec();
                row.extend([
                    opt(p.success_rate),
                    opt(p.success_rate_ci95.map(|c| c[0])),
                    opt(p.success_rate_ci95.map(|c| c[1])),
                ]);
                for m in Metric::ALL {
                    let s = p.metrics.get(m);
                    row.push(s.n.to_string());
                    for v in [s.mean, s.std, s.min, s.median, s.p95, s.max] {
                        row.push(opt(v));
                    }
                }
                let _ = w.write_record(&row);
            }
            String::from_utf8(w.into_inner().unwrap_or_default()).unwrap_or_default()
        }
    }
}
