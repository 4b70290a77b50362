//! Printing fleet statistics: each metric as `mean ± std`, the success rate with its
//! interval; as a table, Markdown, CSV or JSON. Markdown and CSV have planners as rows; the
//! terminal table has planners as columns and metrics as rows (units in the row names), cut
//! into several tables of planners when more would not fit in [`TABLE_WIDTH`] columns.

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

/// The widest the terminal table gets, in characters.
pub const TABLE_WIDTH: usize = 100;

/// The terminal table: one row per count and metric, one column per planner; planners that
/// would make it wider than [`TABLE_WIDTH`] go to the next table below.
fn transposed(stats: &FleetStats) -> String {
    let mut names: Vec<String> = [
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
    names.extend(Metric::ALL.map(|m| format!("{} [{}]", m.name(), m.unit())));
    let columns: Vec<Vec<String>> = stats
        .planners
        .iter()
        .map(|p| {
            let mut col = counts(p).to_vec();
            col.push(success(p.success_rate, p.success_rate_ci95));
            col.extend(Metric::ALL.map(|m| mean_std(p.metrics.get(m))));
            col
        })
        .collect();
    let width = |cells: &[String]| cells.iter().map(|c| c.chars().count()).max().unwrap_or(0);
    // A cell is its text plus one blank each side and one border.
    let name_width = width(&names).max("planner".len()) + 3;
    let mut out = String::new();
    let mut start = 0;
    while start < columns.len() || (start == 0 && columns.is_empty()) {
        let mut end = start;
        let mut total = name_width + 1;
        while end < columns.len() {
            let w = width(&columns[end]) + 3;
            if end > start && total + w > TABLE_WIDTH {
                break;
            }
            total += w;
            end += 1;
        }
        let mut t = Table::new();
        t.load_preset(UTF8_FULL_CONDENSED);
        t.set_header(
            std::iter::once(Cell::new("planner")).chain(
                columns[start..end]
                    .iter()
                    .map(|c| Cell::new(&c[0]).set_alignment(CellAlignment::Right)),
            ),
        );
        for (k, name) in names.iter().enumerate() {
            t.add_row(
                std::iter::once(Cell::new(name)).chain(
                    columns[start..end]
                        .iter()
                        .map(|c| Cell::new(&c[k + 1]).set_alignment(CellAlignment::Right)),
                ),
            );
        }
        out.push_str(&format!("{t}\n"));
        if end == start {
            break;
        }
        start = end;
    }
    out
}

/// The statistics in `format`.
pub fn render(format: StatsFormat, stats: &FleetStats) -> String {
    match format {
        StatsFormat::Json => serde_json::to_string_pretty(stats).unwrap_or_default(),
        StatsFormat::Table => format!(
            "{}{} runs; metrics as mean ± std over the runs where they are defined\n",
            transposed(stats),
            stats.runs
        ),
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

#[cfg(test)]
mod tests {
    use super::*;
    use fleet_proto::metrics::Metrics;
    use fleet_proto::report::{Outcome, RunReport};
    use fleet_proto::stats::StatsFilter;

    fn stats(planners: usize) -> FleetStats {
        let mut reports = Vec::new();
        for p in 0..planners {
            for k in 0..3 {
                let v = 1234.5678 * (k + 1) as f64;
                reports.push(
                    RunReport::builder(
                        format!("bot{k}"),
                        format!("run{p}-{k}"),
                        format!("planner-{p}"),
                    )
                    .outcome(if k == 0 {
                        Outcome::Collided
                    } else {
                        Outcome::Reached
                    })
                    .metrics(Metrics {
                        min_obstacle_distance: Some(0.123 * v),
                        time_in_danger: Some(v),
                        travel_time: Some(v),
                        mean_planning_time: Some(1e-4 * v),
                        path_smoothness: Some(v * 100.0),
                        velocity_smoothness: Some(v),
                    })
                    .build(),
                );
            }
        }
        FleetStats::from_reports(&StatsFilter::default(), &reports)
    }

    #[test]
    fn the_table_fits_100_columns_with_planners_as_columns() {
        for planners in [0, 1, 2, 3, 7] {
            let s = stats(planners);
            let table = render(StatsFormat::Table, &s);
            for line in table.lines() {
                assert!(
                    line.chars().count() <= TABLE_WIDTH,
                    "{planners}: {line}\n{table}"
                );
            }
            // Every planner heads a column, once; every metric names a row with its unit.
            for p in &s.planners {
                assert_eq!(
                    table.matches(&format!(" {} ", p.planner)).count(),
                    1,
                    "{table}"
                );
            }
            assert!(table.contains("velocity_smoothness [m/s^2]"), "{table}");
            assert!(table.contains("success [95% CI]"), "{table}");
        }
        let table = render(StatsFormat::Table, &stats(7));
        // Seven planners do not fit side by side: several tables, each with the row names.
        assert!(table.matches("travel_time [s]").count() >= 2, "{table}");
        // The values are the planner's: travel time mean 2469.136 ± 1234.568.
        assert!(table.contains("2469.136 ± 1234.568"), "{table}");
    }

    #[test]
    fn csv_and_markdown_keep_planners_as_rows() {
        let s = stats(2);
        let csv = render(StatsFormat::Csv, &s);
        assert_eq!(csv.lines().count(), 3);
        assert!(
            csv.starts_with("planner,runs,robots,reached,collided,timeout,aborted,success_rate,")
        );
        let md = render(StatsFormat::Markdown, &s);
        assert!(
            md.starts_with("| planner | runs | robots | reached |"),
            "{md}"
        );
        assert_eq!(md.lines().count(), 4);
    }
}
