//! Printing fleet statistics: each metric as `mean ± std`, the success rate with its
//! interval; as a table, Markdown, CSV or JSON. Markdown and CSV have planners as rows; the
//! terminal table has planners as columns and metrics as rows (units in the row names), cut
//! into several tables of planners when more would not fit in [`TABLE_WIDTH`] columns.

use comfy_table::{presets::UTF8_FULL_CONDENSED, Cell, CellAlignment, Table};
use fleet_edge::format::{csv_text, fitting, machine, number, visible};
use fleet_proto::groups::{GroupStats, GroupedStats};
use fleet_proto::metrics::{AnyMetric, Metric};

use crate::compare::{Better, Comparison};
use fleet_proto::stats::{FleetStats, PlannerStats, RunsRead, StatsFilter};
use fleet_proto::summary::MetricSummary;

/// How names from outside (planners, group keys, the baseline) are written in `format`:
/// control characters escaped ([`visible`]) in the table and Markdown (where `|` is escaped
/// too, so that a name stays in its cell), [`csv_text`] in CSV; JSON escapes them itself.
fn shown(format: StatsFormat) -> fn(&str) -> String {
    match format {
        StatsFormat::Csv => csv_text,
        StatsFormat::Markdown => |t| visible(t).replace('|', "\\|"),
        StatsFormat::Table | StatsFormat::Json => |t| visible(t).into_owned(),
    }
}

/// The statistics in `format`; names from outside as [`shown`] writes them.
pub fn render(format: StatsFormat, stats: &FleetStats) -> String {
    rendered(format, stats, stats_as, |stats, show| {
        for p in &mut stats.planners {
            p.planner = show(&p.planner);
        }
    })
}

/// Grouped statistics in `format`: the table has groups as columns; Markdown and CSV one row
/// per group, its key's fields first; JSON as answered. Names from outside as [`shown`]
/// writes them.
pub fn render_grouped(format: StatsFormat, stats: &GroupedStats) -> String {
    let every: Vec<AnyMetric> = AnyMetric::all().collect();
    render_grouped_metrics(format, stats, &every)
}

/// [`render_grouped`] with only the rows (table, Markdown and CSV columns) of `metrics`, in
/// their order; JSON is the whole answer whatever they are.
pub fn render_grouped_metrics(
    format: StatsFormat,
    stats: &GroupedStats,
    metrics: &[AnyMetric],
) -> String {
    let write = |format, stats: &GroupedStats| grouped_as(format, stats, metrics);
    rendered(format, stats, write, |stats, show| {
        for field in &mut stats.group_by {
            *field = show(field);
        }
        for g in &mut stats.groups {
            g.key = std::mem::take(&mut g.key)
                .into_iter()
                .map(|(k, v)| (show(&k), show(&v)))
                .collect();
        }
    })
}

/// A paired comparison in `format`: one row per planner and metric (and per planner for the
/// success rate), corrected p-values below 0.05 marked `*` in the table. Names from outside as
/// [`shown`] writes them.
pub fn render_comparison(format: StatsFormat, c: &Comparison) -> String {
    rendered(format, c, comparison_as, |c, show| {
        c.baseline = c.baseline.as_deref().map(show);
        for m in &mut c.metrics {
            m.planner = show(&m.planner);
        }
        for s in &mut c.success {
            s.planner = show(&s.planner);
        }
    })
}

/// `answer` in `format` by `write`: JSON as answered, otherwise a copy whose names from
/// outside `rename` has rewritten as [`shown`] writes them.
fn rendered<T: Clone>(
    format: StatsFormat,
    answer: &T,
    write: impl FnOnce(StatsFormat, &T) -> String,
    rename: impl FnOnce(&mut T, fn(&str) -> String),
) -> String {
    if format == StatsFormat::Json {
        return write(format, answer);
    }
    let mut answer = answer.clone();
    rename(&mut answer, shown(format));
    write(format, &answer)
}

/// Output formats of `fleet-aggregator stats` and `report`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StatsFormat {
    Table,
    Json,
    Csv,
    Markdown,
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
    let mut head: Vec<String> = vec!["planner".to_owned()];
    head.extend(COUNT_ROWS.map(str::to_owned));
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
    let mut names: Vec<String> = COUNT_ROWS.map(str::to_owned).to_vec();
    let mut columns: Vec<Vec<String>> = stats
        .planners
        .iter()
        .map(|p| {
            let mut col = counts(p)[1..].to_vec();
            col.push(success(p.success_rate, p.success_rate_ci95));
            col
        })
        .collect();
    for m in Metric::ALL {
        let summaries: Vec<&MetricSummary> =
            stats.planners.iter().map(|p| p.metrics.get(m)).collect();
        let (name, cells) = metric_row(AnyMetric::Mrpb(m), &summaries);
        names.push(name);
        for (col, cell) in columns.iter_mut().zip(cells) {
            col.push(cell);
        }
    }
    let headers: Vec<String> = stats.planners.iter().map(|p| p.planner.clone()).collect();
    columns_table("planner", &names, &headers, &columns)
}

/// A metric's row of a terminal table: its name, the unit that fits the values shown
/// ([`fitting`]) and its direction (`mean_planning_time [µs] ↓`), and each summary as
/// `mean ± std` in that unit.
fn metric_row(metric: AnyMetric, summaries: &[&MetricSummary]) -> (String, Vec<String>) {
    let magnitude = summaries
        .iter()
        .filter_map(|s| s.mean)
        .map(f64::abs)
        .fold(0.0, f64::max);
    let unit = fitting(metric.unit(), magnitude);
    let cells = summaries
        .iter()
        .map(|s| match (s.mean, s.std) {
            (Some(m), Some(sd)) => format!("{} ± {}", unit.number(m), unit.number(sd)),
            (Some(m), None) => unit.number(m),
            _ => "-".to_owned(),
        })
        .collect();
    (
        format!(
            "{}{} {}",
            metric.name(),
            unit.bracketed(),
            arrow(metric.lower_is_better())
        ),
        cells,
    )
}

/// `↓` where lower is better, `↑` where higher is.
fn arrow(lower_is_better: bool) -> &'static str {
    if lower_is_better {
        "↓"
    } else {
        "↑"
    }
}

/// What the terminal tables of statistics say under them: how the metrics are summarised,
/// their direction, and which runs they are read on.
fn legend(runs: u64, filter: &StatsFilter) -> String {
    let read = match filter.runs {
        RunsRead::ByMetric => "efficiency, smoothness over reached runs, the rest over every run",
        RunsRead::All => "every metric over every run (--runs all)",
    };
    format!(
        "{runs} runs; each metric as mean ± std over the runs where it is defined; ↓ lower is \
         better,\n↑ higher is better; {read}\n"
    )
}

/// The rows of counts of the terminal tables.
const COUNT_ROWS: [&str; 7] = [
    "runs",
    "robots",
    "reached",
    "collided",
    "timeout",
    "aborted",
    "success [95% CI]",
];

/// Tables of named rows and headed columns, as many side by side as fit in [`TABLE_WIDTH`].
fn columns_table(
    corner: &str,
    names: &[String],
    headers: &[String],
    columns: &[Vec<String>],
) -> String {
    let width = |cells: &[String]| cells.iter().map(|c| c.chars().count()).max().unwrap_or(0);
    // A cell is its text plus one blank each side and one border.
    let name_width = width(names).max(corner.chars().count()) + 3;
    let col_width = |k: usize| width(&columns[k]).max(headers[k].chars().count()) + 3;
    let mut out = String::new();
    let mut start = 0;
    loop {
        let mut end = start;
        let mut total = name_width + 1;
        while end < columns.len() {
            let w = col_width(end);
            if end > start && total + w > TABLE_WIDTH {
                break;
            }
            total += w;
            end += 1;
        }
        let mut t = Table::new();
        t.load_preset(UTF8_FULL_CONDENSED);
        t.set_header(
            std::iter::once(Cell::new(corner)).chain(
                headers[start..end]
                    .iter()
                    .map(|h| Cell::new(h).set_alignment(CellAlignment::Right)),
            ),
        );
        for (k, name) in names.iter().enumerate() {
            t.add_row(
                std::iter::once(Cell::new(name)).chain(
                    columns[start..end]
                        .iter()
                        .map(|c| Cell::new(&c[k]).set_alignment(CellAlignment::Right)),
                ),
            );
        }
        out.push_str(&format!("{t}\n"));
        if end >= columns.len() {
            break;
        }
        start = end;
    }
    out
}

/// A group's key's values, in the order of the fields grouped by.
fn key_values(g: &GroupStats, group_by: &[String]) -> Vec<String> {
    group_by
        .iter()
        .map(|f| g.key.get(f).cloned().unwrap_or_default())
        .collect()
}

/// [`render_grouped`] with the names as given.
fn grouped_as(format: StatsFormat, stats: &GroupedStats, metrics: &[AnyMetric]) -> String {
    let summary = |g: &GroupStats, m: AnyMetric| -> MetricSummary {
        match m {
            AnyMetric::Mrpb(m) => *g.metrics.get(m),
            AnyMetric::Extra(e) => g
                .extra_metrics
                .get(e.name())
                .copied()
                .unwrap_or(MetricSummary::EMPTY),
        }
    };
    let group_counts = |g: &GroupStats| -> Vec<String> {
        vec![
            g.runs.to_string(),
            g.robots.to_string(),
            g.outcomes.reached.to_string(),
            g.outcomes.collided.to_string(),
            g.outcomes.timeout.to_string(),
            g.outcomes.aborted.to_string(),
        ]
    };
    let metric_cells = |g: &GroupStats| -> Vec<String> {
        metrics
            .iter()
            .map(|&m| match m {
                AnyMetric::Extra(e) if !g.extra_metrics.contains_key(e.name()) => "-".to_owned(),
                m => mean_std(&summary(g, m)),
            })
            .collect()
    };
    let metric_names: Vec<String> = metrics
        .iter()
        .map(|m| format!("{} [{}]", m.name(), m.unit()))
        .collect();
    match format {
        StatsFormat::Json => serde_json::to_string_pretty(stats).unwrap_or_default(),
        StatsFormat::Table => {
            let mut names: Vec<String> = COUNT_ROWS.map(str::to_owned).to_vec();
            let headers: Vec<String> = stats
                .groups
                .iter()
                .map(|g| key_values(g, &stats.group_by).join(" / "))
                .collect();
            let mut columns: Vec<Vec<String>> = stats
                .groups
                .iter()
                .map(|g| {
                    let mut c = group_counts(g);
                    c.push(success(g.success_rate, g.success_rate_ci95));
                    c
                })
                .collect();
            for &m in metrics {
                let owned: Vec<MetricSummary> =
                    stats.groups.iter().map(|g| summary(g, m)).collect();
                let summaries: Vec<&MetricSummary> = owned.iter().collect();
                let (name, cells) = metric_row(m, &summaries);
                names.push(name);
                for (col, cell) in columns.iter_mut().zip(cells) {
                    col.push(cell);
                }
            }
            format!(
                "{}{} groups by {}\n{}",
                columns_table(&stats.group_by.join(" / "), &names, &headers, &columns),
                stats.groups.len(),
                stats.group_by.join(", "),
                legend(stats.runs, &stats.filters)
            )
        }
        StatsFormat::Markdown => {
            let mut head: Vec<String> = stats.group_by.clone();
            head.extend(COUNT_ROWS.map(str::to_owned));
            head.extend(metric_names);
            let mut out = format!(
                "| {} |\n|{}|\n",
                head.join(" | "),
                vec!["---"; head.len()].join("|")
            );
            for g in &stats.groups {
                let mut row: Vec<String> = key_values(g, &stats.group_by);
                row.extend(group_counts(g));
                row.push(success(g.success_rate, g.success_rate_ci95));
                row.extend(metric_cells(g));
                out.push_str(&format!("| {} |\n", row.join(" | ")));
            }
            out
        }
        StatsFormat::Csv => {
            let mut w = csv::Writer::from_writer(Vec::new());
            let mut head: Vec<String> = stats.group_by.clone();
            head.extend(
                [
                    "runs",
                    "robots",
                    "reached",
                    "collided",
                    "timeout",
                    "aborted",
                    "success_rate",
                ]
                .map(str::to_owned),
            );
            for m in metrics {
                for part in ["n", "mean", "std", "median"] {
                    head.push(format!("{}_{part}", m.name()));
                }
            }
            let _ = w.write_record(&head);
            for g in &stats.groups {
                let mut row: Vec<String> = key_values(g, &stats.group_by);
                row.extend(group_counts(g));
                row.push(machine(g.success_rate));
                for &m in metrics {
                    let s = summary(g, m);
                    row.extend([
                        s.n.to_string(),
                        machine(s.mean),
                        machine(s.std),
                        machine(s.median),
                    ]);
                }
                let _ = w.write_record(&row);
            }
            String::from_utf8(w.into_inner().unwrap_or_default()).unwrap_or_default()
        }
    }
}

/// A p-value in a few characters.
fn p_value(p: Option<f64>) -> String {
    p.map_or_else(|| "-".into(), fleet_edge::format::p_value)
}

/// [`render_comparison`] with the names as given.
fn comparison_as(format: StatsFormat, c: &Comparison) -> String {
    let base = c.baseline.clone().unwrap_or_else(|| "-".into());
    let head = [
        "planner",
        "metric",
        "pairs",
        "median Δ [95% CI]",
        "p",
        "corrected p",
        "r",
        "better",
    ];
    let rows: Vec<Vec<String>> = c
        .metrics
        .iter()
        .map(|m| {
            let diff = match (m.median_difference, m.median_difference_ci95) {
                (Some(d), Some([lo, hi])) => {
                    format!("{} [{}, {}]", number(d), number(lo), number(hi))
                }
                _ => "-".into(),
            };
            let mark = if m.holm_p.is_some_and(|p| p < crate::compare::ALPHA) {
                "*"
            } else {
                ""
            };
            vec![
                m.planner.clone(),
                format!("{} [{}]", m.metric, m.unit),
                m.pairs.to_string(),
                diff,
                p_value(m.wilcoxon_p),
                format!("{}{mark}", p_value(m.holm_p)),
                m.rank_biserial.map_or("-".into(), |r| format!("{r:.2}")),
                better_name(m.better, &m.planner, &base),
            ]
        })
        .collect();
    let success_rows: Vec<Vec<String>> = c
        .success
        .iter()
        .map(|s| {
            let rate = |r: Option<f64>| r.map_or("-".into(), |r| format!("{:.0}%", r * 100.0));
            let mark = if s.holm_p < crate::compare::ALPHA {
                "*"
            } else {
                ""
            };
            vec![
                s.planner.clone(),
                "success rate".into(),
                s.pairs.to_string(),
                format!(
                    "{} vs {}",
                    rate(s.planner_success_rate),
                    rate(s.baseline_success_rate)
                ),
                p_value(Some(s.mcnemar_p)),
                format!("{}{mark}", p_value(Some(s.holm_p))),
                format!("{}/{}", s.planner_only, s.baseline_only),
                better_name(s.better, &s.planner, &base),
            ]
        })
        .collect();
    match format {
        StatsFormat::Json => serde_json::to_string_pretty(c).unwrap_or_default(),
        StatsFormat::Table => comparison_table(c, &base),
        StatsFormat::Markdown => {
            let all: Vec<&Vec<String>> = rows.iter().chain(&success_rows).collect();
            let mut out = format!(
                "| {} |\n|{}|\n",
                head.join(" | "),
                vec!["---"; head.len()].join("|")
            );
            for r in &all {
                out.push_str(&format!("| {} |\n", r.join(" | ")));
            }
            out.push_str(&format!(
                "\nbaseline {base}; {} runs, {} with a task, {} with a task derived from map and goal\n\
                 Δ = planner − baseline: median, 95% CI (bootstrap seed {})\n\
                 p: Wilcoxon signed-rank (success rate: McNemar exact); corrected: {}, * below 0.05\n\
                 r: rank-biserial (success rate: pairs reached by the planner only / the baseline only)\n",
                c.runs,
                c.runs_with_task,
                c.runs_with_derived_task,
                c.seed,
                crate::verdict::family_words(c)
            ));
            out
        }
        StatsFormat::Csv => {
            let mut w = csv::Writer::from_writer(Vec::new());
            let _ = w.write_record([
                "planner",
                "baseline",
                "metric",
                "unit",
                "lower_is_better",
                "pairs",
                "median_difference",
                "ci95_low",
                "ci95_high",
                "p",
                "method",
                "holm_p",
                "rank_biserial",
                "better",
                "family",
                "family_tests",
                "baseline_median",
                "relative_change",
                "pairs_needed",
            ]);
            for m in &c.metrics {
                let _ = w.write_record([
                    m.planner.clone(),
                    base.clone(),
                    m.metric.clone(),
                    m.unit.clone(),
                    m.lower_is_better.to_string(),
                    m.pairs.to_string(),
                    machine(m.median_difference),
                    machine(m.median_difference_ci95.map(|c| c[0])),
                    machine(m.median_difference_ci95.map(|c| c[1])),
                    machine(m.wilcoxon_p),
                    m.wilcoxon_method
                        .map(|w| w.name().to_owned())
                        .unwrap_or_default(),
                    machine(m.holm_p),
                    machine(m.rank_biserial),
                    m.better.map(|b| b.name().to_owned()).unwrap_or_default(),
                    c.family.name().to_owned(),
                    m.family_tests.to_string(),
                    machine(m.baseline_median),
                    machine(m.relative_change),
                    m.pairs_needed.map(|n| n.to_string()).unwrap_or_default(),
                ]);
            }
            for s in &c.success {
                let _ = w.write_record([
                    s.planner.clone(),
                    base.clone(),
                    "success_rate".into(),
                    "1".into(),
                    "false".into(),
                    s.pairs.to_string(),
                    machine(
                        s.planner_success_rate
                            .zip(s.baseline_success_rate)
                            .map(|(a, b)| a - b),
                    ),
                    String::new(),
                    String::new(),
                    s.mcnemar_p.to_string(),
                    "mcnemar-exact".into(),
                    s.holm_p.to_string(),
                    String::new(),
                    s.better.map(|b| b.name().to_owned()).unwrap_or_default(),
                    c.family.name().to_owned(),
                    s.family_tests.to_string(),
                    machine(s.baseline_success_rate),
                    String::new(),
                    s.pairs_needed.map(|n| n.to_string()).unwrap_or_default(),
                ]);
            }
            String::from_utf8(w.into_inner().unwrap_or_default()).unwrap_or_default()
        }
    }
}

/// The terminal's comparison: the verdict in words, then per planner a table of one row per
/// metric within [`TABLE_WIDTH`] columns, each difference in the unit that fits it, each
/// metric with its direction; the raw p-values and rank-biserial correlations are in the
/// other formats.
fn comparison_table(c: &Comparison, base: &str) -> String {
    let mut out = String::new();
    for line in crate::verdict::Verdict::of(c).lines(TABLE_WIDTH) {
        out.push_str(&line);
        out.push('\n');
    }
    let mut planners: Vec<&str> = Vec::new();
    for name in c
        .metrics
        .iter()
        .map(|m| m.planner.as_str())
        .chain(c.success.iter().map(|s| s.planner.as_str()))
    {
        if !planners.contains(&name) {
            planners.push(name);
        }
    }
    let right = |v: String| Cell::new(v).set_alignment(CellAlignment::Right);
    for planner in planners {
        let mut t = Table::new();
        t.load_preset(UTF8_FULL_CONDENSED);
        // A long name wraps in its cell rather than widen the table.
        t.set_content_arrangement(comfy_table::ContentArrangement::Dynamic)
            .set_width(TABLE_WIDTH as u16);
        t.set_header([
            "metric",
            "pairs",
            "median Δ [95% CI]",
            "Δ %",
            "p corr.",
            "better",
        ]);
        for m in c.metrics.iter().filter(|m| m.planner == planner) {
            let magnitude = [m.median_difference]
                .into_iter()
                .chain(m.median_difference_ci95.iter().flatten().map(|v| Some(*v)))
                .flatten()
                .map(f64::abs)
                .fold(0.0, f64::max);
            let unit = fitting(&m.unit, magnitude);
            let arrow = arrow(m.lower_is_better);
            let diff = match (m.median_difference, m.median_difference_ci95) {
                (Some(d), Some([lo, hi])) => format!(
                    "{} [{}, {}]{}",
                    unit.short(d),
                    unit.short(lo),
                    unit.short(hi),
                    unit.suffix()
                ),
                (Some(d), None) => format!("{}{}", unit.short(d), unit.suffix()),
                _ => "-".into(),
            };
            let mark = if m.holm_p.is_some_and(|p| p < crate::compare::ALPHA) {
                "*"
            } else {
                ""
            };
            t.add_row([
                Cell::new(format!("{} {arrow}", m.metric)),
                right(m.pairs.to_string()),
                right(diff),
                right(
                    m.relative_change
                        .map_or("-".into(), fleet_edge::format::relative),
                ),
                right(format!("{}{mark}", p_value(m.holm_p))),
                Cell::new(better_name(m.better, &m.planner, base)),
            ]);
        }
        for sc in c.success.iter().filter(|s| s.planner == planner) {
            let rate = |r: Option<f64>| r.map_or("-".into(), |r| format!("{:.0}%", r * 100.0));
            let mark = if sc.holm_p < crate::compare::ALPHA {
                "*"
            } else {
                ""
            };
            t.add_row([
                Cell::new("success rate ↑"),
                right(sc.pairs.to_string()),
                right(format!(
                    "{} vs {}",
                    rate(sc.planner_success_rate),
                    rate(sc.baseline_success_rate)
                )),
                right("-".to_owned()),
                right(format!("{}{mark}", p_value(Some(sc.holm_p)))),
                Cell::new(better_name(sc.better, &sc.planner, base)),
            ]);
        }
        out.push_str(&format!("\n{planner} against {base}:\n{t}\n"));
    }
    out.push_str(&format!(
        "baseline {base}; {} runs: {} with a task, {} with one derived from map and goal\n\
         Δ = planner − baseline, median and 95% CI; Δ % against the baseline's median\n\
         p corr.: Wilcoxon (success rate: McNemar), {}, * below 0.05\n\
         ↓ lower is better, ↑ higher is better\n",
        c.runs,
        c.runs_with_task,
        c.runs_with_derived_task,
        crate::verdict::family_words(c)
    ));
    out
}

/// Who is better, by name.
fn better_name(better: Option<Better>, planner: &str, baseline: &str) -> String {
    match better {
        Some(Better::Planner) => planner.to_owned(),
        Some(Better::Baseline) => baseline.to_owned(),
        None => "-".to_owned(),
    }
}

/// [`render`] with the names as given.
fn stats_as(format: StatsFormat, stats: &FleetStats) -> String {
    match format {
        StatsFormat::Json => serde_json::to_string_pretty(stats).unwrap_or_default(),
        StatsFormat::Table => format!(
            "{}{}",
            transposed(stats),
            legend(stats.runs, &stats.filters)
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
            for p in &stats.planners {
                let mut row = counts(p).to_vec();
                row.extend([
                    machine(p.success_rate),
                    machine(p.success_rate_ci95.map(|c| c[0])),
                    machine(p.success_rate_ci95.map(|c| c[1])),
                ]);
                for m in Metric::ALL {
                    let s = p.metrics.get(m);
                    row.push(s.n.to_string());
                    for v in [s.mean, s.std, s.min, s.median, s.p95, s.max] {
                        row.push(machine(v));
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
    use fleet_core::stats::FleetStatsOf;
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
            if planners > 0 {
                assert!(table.contains("velocity_smoothness [m/s²] ↓"), "{table}");
                assert!(table.contains("min_obstacle_distance [m] ↑"), "{table}");
            }
            assert!(table.contains("success [95% CI]"), "{table}");
        }
        let table = render(StatsFormat::Table, &stats(7));
        // Seven planners do not fit side by side: several tables, each with the row names.
        assert!(table.matches("travel_time [s]").count() >= 2, "{table}");
        // The values are the planner's: travel time mean 2469.136 ± 1234.568.
        assert!(table.contains("2469.136 ± 1234.568"), "{table}");
        // Planning times of 1e-4 v s, at most 0.88 s: in milliseconds.
        assert!(table.contains("mean_planning_time [ms] ↓"), "{table}");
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
