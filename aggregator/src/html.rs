//! The HTML report of a set of runs, one a team can send around: one self-contained file
//! (inline SVG and a PNG data URI per map, no script, no network), laid out to fit a 1280 px
//! wide window (and narrower ones: the charts are SVGs with a `viewBox` and 100% wide). Sans-IO:
//! reports, archived live records, map grids and the session's settings in, a `String` out.
//!
//! Sections, in order:
//! - the verdict (`<section id="verdict">`, [`Verdict`]): per planner against the baseline,
//!   the metrics where it is better or worse with the effect and the corrected p, "no
//!   difference shown (n pairs)", and for families whose pairs are too few, how many would be
//!   needed;
//! - the session's settings (`<section id="settings">`): d_safe, robot radius (and the
//!   people's, when some run saw people), pose and distance sources (the distinct values
//!   across the runs), the date (UTC, from the runs' wall-clock times), the fleet-eval
//!   version, the settings given from outside (the archives' aggregators), which runs the
//!   metrics are read on, the comparison's correction;
//! - the paired comparison, corrected p-values below 0.05 highlighted (the verdict's
//!   numbers);
//! - the per-planner table (planners as columns, the fleet table's numbers in fitted units);
//! - when some run's robot saw people (`<section id="social">`, only then): the six social
//!   metrics per planner in the same layout, each the median over the planner's runs with it
//!   and how many those are, and how many of the planner's runs saw a person;
//! - success rates with their Wilson 95% intervals;
//! - per metric, its distribution per planner and map as the runs rule reads it
//!   ([`RunsRead::value`] with the statistics' filter): every run a point (jittered sideways,
//!   deterministically) where a planner has at most [`STRIP_MAX`] runs in a map, box plots
//!   (whiskers at 1.5 IQR) beyond;
//! - per map, one panel per planner (`<figure class="panel">`): the map, each run's trajectory
//!   (one `<polyline class="trajectory">`), a scale bar, start (circle) and goal (flag) marks,
//!   a light red halo under the stretches within the run's `d_safe` of an obstacle
//!   (`class="danger"`), a red cross where a run collided (`class="collision"`: at each
//!   contact found in its records, else at its last pose), and a yellow diamond where a run's
//!   intrusion into the personal zone began (`class="zone-entry"`, as
//!   [`fleet_core::social::intrusion_entries`] finds them: as many as
//!   `personal_space_intrusions` counts on the records), the people then in the zone faintly
//!   under the paths (`class="person"`). Runs without people draw neither.
//!
//! Every chart (a `<figure>` in a `<div class="chart">`, its caption's `data-chart` naming
//! it) has a title that says its metric's direction, axis
//! titles with units (`fleet_edge::format::fitting`: planning times in µs or ms) and a legend
//! of the planners' colours.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use fleet_core::map::OccupancyGrid;
use fleet_core::social::{self, INTIMATE_ZONE, INTRUSION_GAP, PERSONAL_ZONE};
use fleet_core::stats::Summarize;
use fleet_edge::format::{self, fitting, Scaled};
use fleet_proto::archive::LiveRecord;
use fleet_proto::metrics::{AnyMetric, ExtraMetric, Metric, ReadOn};
use fleet_proto::report::{Outcome, RunReport};
use fleet_proto::stats::{FleetStats, PlannerStats, RunsRead};
use fleet_proto::summary::MetricSummary;
use plotters::coord::ranged1d::SegmentValue;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::compare::{Better, Comparison, ALPHA};
use crate::verdict::Verdict;

/// The planners' colours, in name order (then again).
const PALETTE: [(u8, u8, u8); 14] = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (23, 190, 207),
    (188, 189, 34),
    (0, 0, 128),
    (128, 0, 0),
    (0, 128, 128),
    (255, 187, 120),
    (152, 223, 138),
    (197, 176, 213),
];

/// The colour of collisions (and of the verdict's "worse").
const DANGER: &str = "#d62728";

/// The colour of the halo under stretches within d_safe: light, opaque (the halos of all runs
/// are drawn before any path, so none hides a path).
const HALO: &str = "#f5a3a3";

/// The colour of the marks where the personal zone was entered.
const ENTRY: &str = "#ffd92f";

/// The colour of the people drawn (faintly) at those marks.
const PERSON: &str = "#6b6b6b";

/// Widest map image, pixels (larger grids are sampled down).
const MAP_PIXELS: u32 = 800;

/// Most runs of a planner in a map drawn one point each; more are drawn as a box plot.
pub const STRIP_MAX: usize = 20;

/// The width of a chart in a column of the page, and of one across the page, pixels (the
/// SVGs scale to their column; text is drawn at about its size in these).
const CHART_W: u32 = 580;
const CHART_WIDE: u32 = 1180;

/// What the report shows.
pub struct ReportInput<'a> {
    pub title: &'a str,
    pub reports: &'a [RunReport],
    pub records: &'a [LiveRecord],
    /// Map grids by map name, for the backgrounds of the trajectories.
    pub maps: &'a BTreeMap<String, OccupancyGrid>,
    pub stats: &'a FleetStats,
    pub comparison: &'a Comparison,
    /// What the page must say before anything else: runs left out (and why), damaged
    /// archives. Text, escaped here.
    pub notes: &'a [String],
    /// Settings known beside the reports, shown in the settings table as they are (name,
    /// value; text, escaped here): the archives' aggregators, say. May be empty.
    pub settings: &'a [(String, String)],
}

fn colour(k: usize) -> RGBColor {
    let (r, g, b) = PALETTE[k % PALETTE.len()];
    RGBColor(r, g, b)
}

fn hex(k: usize) -> String {
    let (r, g, b) = PALETTE[k % PALETTE.len()];
    format!("#{r:02x}{g:02x}{b:02x}")
}

/// Text for HTML: control characters escaped as the terminal outputs escape them
/// (`fleet_edge::format::visible`), then HTML's special characters.
fn esc(s: &str) -> String {
    format::visible(s)
        .replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// `value unit` in a fitted unit (no space before an empty unit).
fn with_unit(unit: &Scaled, v: f64) -> String {
    if unit.unit.is_empty() {
        unit.number(v)
    } else {
        format!("{} {}", unit.number(v), unit.unit)
    }
}

/// `s` cut to at most `max` characters, an ellipsis ending a cut one.
fn clip(s: &str, max: usize) -> String {
    let max = max.max(2);
    if s.chars().count() <= max {
        s.to_owned()
    } else {
        let mut out: String = s.chars().take(max - 1).collect();
        out.push('…');
        out
    }
}

/// The direction of a metric, in words.
fn direction(metric: AnyMetric) -> &'static str {
    if metric.lower_is_better() {
        "lower is better"
    } else {
        "higher is better"
    }
}

/// A square of planner `k`'s colour.
fn swatch(k: usize) -> String {
    format!(
        "<span class=\"swatch\" style=\"background:{}\"></span>",
        hex(k)
    )
}

/// The planners' colours with their names.
fn legend(planners: &[&str], shown: impl Iterator<Item = usize>) -> String {
    let mut s = String::from("<div class=\"legend\">");
    for k in shown {
        let Some(p) = planners.get(k) else { continue };
        let _ = write!(s, "<span class=\"key\">{}{}</span>", swatch(k), esc(p));
    }
    s.push_str("</div>");
    s
}

/// The report as one HTML document.
pub fn render(input: &ReportInput) -> String {
    let planners: Vec<&str> = input
        .reports
        .iter()
        .map(|r| r.planner.as_str())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let index = |p: &str| planners.iter().position(|q| *q == p).unwrap_or(0);
    let verdict = Verdict::of(input.comparison);
    let maps: BTreeSet<&str> = input
        .reports
        .iter()
        .map(|r| r.map.as_deref().unwrap_or("unknown"))
        .collect();
    let rule = input.stats.filters.runs;
    let mut html = String::new();
    let _ = write!(
        html,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <title>{}</title>\n<style>\n{}\n</style></head><body><main>\n<header><h1>{}</h1>\n\
         <p class=\"lead\">{} runs of {} planner{} on {} map{}.</p>{}</header>\n",
        esc(input.title),
        STYLE,
        esc(input.title),
        input.stats.runs,
        planners.len(),
        if planners.len() == 1 { "" } else { "s" },
        maps.len(),
        if maps.len() == 1 { "" } else { "s" },
        legend(&planners, 0..planners.len()),
    );
    for note in input.notes {
        let _ = writeln!(html, "<p class=\"note\">{}</p>", esc(note));
    }
    html.push_str(&verdict_section(&verdict, &index));
    html.push_str(&settings_section(input, &verdict));
    html.push_str(&comparison_table(input.comparison, &verdict));
    html.push_str(&planner_table(input.stats, &planners));
    html.push_str(&social_section(input.reports, &planners, rule));
    html.push_str("<h2>Success rates</h2>\n<div class=\"charts\">\n");
    html.push_str(&success_chart(input.stats, &planners));
    html.push_str("</div>\n");
    let _ = writeln!(
        html,
        "<h2>Distributions per planner and map</h2>\n<p>Each metric as the statistics read \
         it ({}). Where a planner has at most {STRIP_MAX} runs in a map, every run is a point \
         (spread sideways so that equal values stay apart) and the bar is their median; \
         beyond, a box plot (quartiles, whiskers at 1.5 IQR).</p>\n<div class=\"charts\">",
        match rule {
            RunsRead::ByMetric => {
                "efficiency and smoothness on runs that reached their goal, the rest on every run"
            }
            RunsRead::All => "every metric on every run",
        }
    );
    for metric in AnyMetric::all() {
        if let Some(figure) = distribution(metric, input.reports, &planners, rule) {
            html.push_str(&figure);
        }
    }
    html.push_str("</div>\n<h2>Trajectories</h2>\n");
    html.push_str(&trajectories(input, &planners));
    let _ = writeln!(
        html,
        "<footer>fleet-eval {}</footer>\n</main></body></html>",
        env!("CARGO_PKG_VERSION")
    );
    html
}

const STYLE: &str = "*{box-sizing:border-box}\
body{font-family:sans-serif;margin:0;color:#222;background:#fff;line-height:1.4}\
main{max-width:1240px;margin:0 auto;padding:12px 24px 32px}\
h1{margin:8px 0 4px;font-size:26px}h2{margin:28px 0 10px;font-size:20px;border-bottom:1px solid #ddd;padding-bottom:4px}\
h3{margin:18px 0 8px;font-size:16px}\
p.lead{margin:0 0 4px}\
.scroll{max-width:100%;overflow-x:auto}\
table{border-collapse:collapse;margin:8px 0 16px;font-size:14px}\
td,th{border:1px solid #ccc;padding:3px 8px;text-align:right;vertical-align:top}\
th:first-child,td:first-child{text-align:left}\
th{background:#f4f4f4}\
table.comparison td:nth-child(2),table.comparison th:nth-child(2){text-align:left}\
.nw{white-space:nowrap}\
table.settings td{text-align:left}table.settings td:first-child{color:#555;white-space:nowrap}\
tr.significant td{background:#fff3c4;font-weight:bold}\
#verdict{background:#f4f8fc;border:1px solid #c9d7ea;border-radius:6px;padding:4px 18px 10px;margin:16px 0}\
#verdict h2{border:none;margin:10px 0 6px}\
#verdict ul{margin:4px 0;padding-left:22px}#verdict li{margin:3px 0}\
#verdict ul ul{padding-left:20px}\
.better{color:#1a7f37}.worse{color:#b42318}.none,.too-few{color:#555}\
.charts{display:grid;grid-template-columns:repeat(auto-fill,minmax(520px,1fr));gap:16px}\
figure{margin:0;min-width:0}\
div.chart{border:1px solid #e3e3e3;border-radius:4px;padding:8px 10px;min-width:0}\
div.wide{grid-column:1/-1}\
figcaption .title{display:block;font-weight:bold;font-size:15px}\
figcaption .subtitle{display:block;font-size:13px;color:#555}\
figure svg{display:block;width:100%;height:auto;max-height:640px}\
.legend{font-size:13px;margin:4px 0}.legend .key{white-space:nowrap;margin-right:12px}\
.panels{display:grid;grid-template-columns:repeat(auto-fill,minmax(360px,1fr));gap:12px}\
figure.panel{border:1px solid #e3e3e3;border-radius:4px;padding:6px}\
figure.panel figcaption{font-size:14px;margin-bottom:4px}\
p.key svg{display:inline-block;vertical-align:middle;width:auto;height:14px}\
p.note{background:#fff3c4;padding:4px 8px}\
footer{margin-top:32px;font-size:12px;color:#777}\
.swatch{display:inline-block;width:12px;height:12px;margin:0 4px 0 0;vertical-align:middle;border-radius:2px}";

/// The verdict: per planner, where it is better or worse than the baseline.
fn verdict_section(v: &Verdict, index: &dyn Fn(&str) -> usize) -> String {
    let mut s = String::from("<section id=\"verdict\">\n<h2>Verdict</h2>\n");
    let Some(baseline) = &v.baseline else {
        s.push_str("<p>No runs to compare.</p>\n</section>\n");
        return s;
    };
    let _ = writeln!(
        s,
        "<p>Against the baseline {}<b>{}</b> ({}, p &lt; {ALPHA}; {}):</p>",
        swatch(index(baseline)),
        esc(baseline),
        esc(&v.family),
        esc(&v.read_on)
    );
    if v.planners.is_empty() {
        s.push_str("<p>No planner paired with the baseline.</p>\n");
    } else {
        s.push_str("<ul>\n");
    }
    for p in &v.planners {
        let _ = write!(
            s,
            "<li class=\"planner-verdict\" data-planner=\"{}\">{}<b>{}</b>",
            esc(&p.planner),
            swatch(index(&p.planner)),
            esc(&p.planner)
        );
        if p.better.is_empty() && p.worse.is_empty() {
            let _ = writeln!(
                s,
                ": <span class=\"none\">no difference shown ({} pair{})</span></li>",
                p.pairs,
                if p.pairs == 1 { "" } else { "s" }
            );
            continue;
        }
        s.push_str("<ul>\n");
        for (class, word, findings) in [
            ("better", "better", &p.better),
            ("worse", "worse", &p.worse),
        ] {
            for f in findings {
                let _ = writeln!(
                    s,
                    "<li class=\"{class}\">{word} on <b>{}</b>: {}{}</li>",
                    esc(&f.metric),
                    // The success rate's effect is its two rates; a metric's, its median
                    // difference.
                    if f.metric == "success rate" {
                        ""
                    } else {
                        "median Δ "
                    },
                    esc(&f.effect)
                );
            }
        }
        if !p.no_difference.is_empty() {
            let _ = writeln!(
                s,
                "<li class=\"none\">no difference shown on {} ({} pairs)</li>",
                esc(&p.no_difference.join(", ")),
                p.pairs
            );
        }
        s.push_str("</ul></li>\n");
    }
    if !v.planners.is_empty() {
        s.push_str("</ul>\n");
    }
    let mut said = BTreeSet::new();
    for line in v.too_few.iter().filter(|l| said.insert(l.as_str())) {
        let _ = writeln!(s, "<p class=\"too-few\">{}</p>", esc(line));
    }
    s.push_str("</section>\n");
    s
}

/// The distinct values of `items`, joined.
fn distinct(items: impl Iterator<Item = String>) -> String {
    let set: BTreeSet<String> = items.collect();
    if set.is_empty() {
        "–".to_owned()
    } else {
        set.into_iter().collect::<Vec<_>>().join(", ")
    }
}

/// A length for people, metres.
fn metres(v: f64) -> String {
    if v.is_finite() {
        format!("{} m", format::number(v))
    } else {
        "not a number".to_owned()
    }
}

/// A time for people, seconds.
fn seconds(v: f64) -> String {
    format!("{} s", format::number(v))
}

/// The UTC date (RFC 3339 `full-date`) of `secs` seconds since the Unix epoch; `None` for a
/// time no calendar of people needs (not finite, or beyond ±3000 years).
pub fn utc_date(secs: f64) -> Option<String> {
    if !secs.is_finite() || secs.abs() > 1e11 {
        return None;
    }
    // Days since 1970-01-01 to a civil date (the proleptic Gregorian calendar): Howard
    // Hinnant's `civil_from_days`.
    let days = (secs / 86_400.0).floor() as i64;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    Some(format!("{y:04}-{m:02}-{d:02}"))
}

/// The session's settings: what the runs were evaluated with, and how they are compared.
fn settings_section(input: &ReportInput, verdict: &Verdict) -> String {
    let reports = input.reports;
    let mut rows: Vec<(String, String)> = vec![
        (
            "safety distance d_safe".into(),
            distinct(reports.iter().map(|r| metres(r.d_safe))),
        ),
        (
            "robot radius".into(),
            distinct(
                reports
                    .iter()
                    .map(|r| r.robot_radius.map_or_else(|| "not given".into(), metres)),
            ),
        ),
    ];
    if reports.iter().any(saw_people) {
        rows.push((
            "person radius".into(),
            distinct(
                reports
                    .iter()
                    .filter(|r| saw_people(r))
                    .map(|r| r.person_radius.map_or_else(|| "not given".into(), metres)),
            ),
        ));
    }
    rows.extend([
        (
            "pose source".into(),
            distinct(reports.iter().map(|r| {
                r.sources.as_ref().map_or_else(
                    || "not said (the odometry)".into(),
                    |s| s.pose.name().to_owned(),
                )
            })),
        ),
        (
            "distance source".into(),
            distinct(reports.iter().map(|r| {
                r.sources.as_ref().map_or_else(
                    || "not said (the static map)".into(),
                    |s| s.distance.name().to_owned(),
                )
            })),
        ),
    ]);
    let walls: Vec<f64> = reports
        .iter()
        .flat_map(|r| [r.started_wall, r.ended_wall])
        .flatten()
        .filter(|t| t.is_finite())
        .collect();
    let first = walls.iter().copied().fold(f64::INFINITY, f64::min);
    let last = walls.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let date = match (utc_date(first), utc_date(last)) {
        (Some(a), Some(b)) if a == b => a,
        (Some(a), Some(b)) => format!("{a} to {b}"),
        _ => "not known (the reports carry no wall-clock times)".into(),
    };
    rows.push(("date (UTC)".into(), date));
    rows.push((
        "fleet-eval version".into(),
        env!("CARGO_PKG_VERSION").to_owned(),
    ));
    rows.extend(input.settings.iter().cloned());
    rows.push((
        "metrics read on".into(),
        match input.stats.filters.runs {
            RunsRead::ByMetric => "safety, planning time, BARN score and counts on every run; \
                 efficiency and smoothness on runs that reached their goal (pairs: both reached)"
                .into(),
            RunsRead::All => "every metric on every run".into(),
        },
    ));
    rows.push((
        "baseline of the comparison".into(),
        verdict.baseline.clone().unwrap_or_else(|| "–".into()),
    ));
    rows.push((
        "pairs".into(),
        format!(
            "runs paired on task and seed ({} of {} runs have a task)",
            input.comparison.runs_with_task, input.comparison.runs
        ),
    ));
    rows.push((
        "correction family".into(),
        format!("{}; differences shown at p < {ALPHA}", verdict.family),
    ));
    let mut s = String::from(
        "<section id=\"settings\">\n<h2>Settings</h2>\n<div class=\"scroll\"><table class=\"settings\">\n",
    );
    for (name, value) in rows {
        let _ = writeln!(
            s,
            "<tr><td>{}</td><td>{}</td></tr>",
            esc(&name),
            esc(&value)
        );
    }
    s.push_str("</table></div>\n</section>\n");
    s
}

/// Most planners side by side in one table: more go on in further tables, so that a table
/// fits the page.
const TABLE_PLANNERS: usize = 7;

/// A row of a table of planners side by side: its name, and the cell of each planner.
type Row<'a> = (String, Box<dyn Fn(&str) -> String + 'a>);

/// Planners side by side, in parts of at most [`TABLE_PLANNERS`] planners: the planners as
/// columns (headed in their colours), one row per [`Row`], a mean and its sd each kept on one
/// line where the column is narrow.
fn planners_table(planners: &[&str], rows: &[Row]) -> String {
    let all: Vec<(usize, &str)> = planners.iter().copied().enumerate().collect();
    let mut s = String::new();
    for part in all.chunks(TABLE_PLANNERS) {
        s.push_str("<div class=\"scroll\"><table><tr><th>planner</th>");
        for (k, p) in part {
            let _ = write!(s, "<th>{}{}</th>", swatch(*k), esc(p));
        }
        s.push_str("</tr>\n");
        for (name, cell) in rows {
            let _ = write!(s, "<tr><td>{}</td>", esc(name));
            for (_, p) in part {
                let _ = write!(
                    s,
                    "<td><span class=\"nw\">{}</span></td>",
                    esc(&cell(p)).replace(" ± ", "</span> <span class=\"nw\">± ")
                );
            }
            s.push_str("</tr>\n");
        }
        s.push_str("</table></div>\n");
    }
    s
}

/// The per-planner table: the fleet table's numbers, units fitted to all planners.
fn planner_table(stats: &FleetStats, planners: &[&str]) -> String {
    /// A row of a planner's statistics: empty for a planner without.
    fn row<'a>(
        stats: &'a FleetStats,
        name: impl Into<String>,
        cell: impl Fn(&PlannerStats) -> String + 'a,
    ) -> Row<'a> {
        (
            name.into(),
            Box::new(move |p| stats.planner(p).map(&cell).unwrap_or_default()),
        )
    }
    let mut rows = vec![
        row(stats, "runs", |p| p.runs.to_string()),
        row(stats, "robots", |p| p.robots.to_string()),
        row(stats, "reached / collided / timeout / aborted", |p| {
            format!(
                "{} / {} / {} / {}",
                p.outcomes.reached, p.outcomes.collided, p.outcomes.timeout, p.outcomes.aborted
            )
        }),
        row(
            stats,
            "success [95% Wilson CI] (higher is better)",
            |p| match (p.success_rate, p.success_rate_ci95) {
                (Some(r), Some([lo, hi])) => {
                    format!("{:.0}% [{:.0}, {:.0}]", r * 100.0, lo * 100.0, hi * 100.0)
                }
                _ => "–".into(),
            },
        ),
    ];
    for m in Metric::ALL {
        let magnitude = planners
            .iter()
            .filter_map(|p| stats.planner(p)?.metrics.get(m).mean)
            .filter(|v| v.is_finite())
            .fold(0.0f64, |a, v| a.max(v.abs()));
        let unit = fitting(m.unit(), magnitude);
        let label = format!(
            "{}{}, mean ± sd ({})",
            m.name(),
            unit.bracketed(),
            direction(AnyMetric::Mrpb(m))
        );
        rows.push(row(stats, label, move |p| {
            let sum = p.metrics.get(m);
            match (sum.mean, sum.std) {
                (Some(mean), Some(sd)) => format!("{} ± {}", unit.number(mean), unit.number(sd)),
                (Some(mean), None) => unit.number(mean),
                _ => "–".into(),
            }
        }));
    }
    format!("<h2>Per planner</h2>\n{}", planners_table(planners, &rows))
}

/// Whether a run has a social metric: its robot saw a person.
fn saw_people(r: &RunReport) -> bool {
    ExtraMetric::SOCIAL
        .iter()
        .any(|m| r.extra_metrics.get(*m).is_some())
}

/// The social metrics per planner, beside each other (`<section id="social">`), when some run
/// has one: per planner the runs whose robot saw a person, and per metric the median over the
/// planner's runs with it as `rule` reads them, and how many those are. Nothing otherwise.
fn social_section(reports: &[RunReport], planners: &[&str], rule: RunsRead) -> String {
    if !reports.iter().any(saw_people) {
        return String::new();
    }
    let mut rows: Vec<Row> = vec![(
        "runs with a person seen".into(),
        Box::new(|p: &str| {
            let mine = reports.iter().filter(|r| r.planner == p);
            let seen = mine.clone().filter(|r| saw_people(r)).count();
            format!("{seen} of {}", mine.count())
        }),
    )];
    for m in ExtraMetric::SOCIAL {
        let metric = AnyMetric::Extra(m);
        let summaries: BTreeMap<&str, MetricSummary> = planners
            .iter()
            .map(|p| {
                let values = reports
                    .iter()
                    .filter(|r| r.planner == *p)
                    .filter_map(|r| rule.value(metric, r));
                (*p, MetricSummary::from_values(values))
            })
            .collect();
        let magnitude = summaries
            .values()
            .filter_map(|s| s.median)
            .fold(0.0f64, |a, v| a.max(v.abs()));
        let unit = fitting(m.unit(), magnitude);
        let label = format!(
            "{}{}, median ({})",
            m.name(),
            unit.bracketed(),
            direction(metric)
        );
        rows.push((
            label,
            Box::new(move |p: &str| match summaries.get(p) {
                Some(MetricSummary {
                    n,
                    median: Some(median),
                    ..
                }) => format!(
                    "{} ({n} run{})",
                    unit.number(*median),
                    if *n == 1 { "" } else { "s" }
                ),
                _ => "–".into(),
            }),
        ));
    }
    format!(
        "<section id=\"social\">\n<h2>Social navigation</h2>\n<p>The people the robots' \
         trackers saw, on the runs where they saw any. min_person_distance is edge to edge (the \
         robot's and the people's radii taken off, negative: an overlap); the zones are of \
         centre distances: intimate below {}, personal below {}; an entry into the personal \
         zone less than {} after the last exit continues the same intrusion. Each cell: the \
         median over the planner's runs with the metric (how many, in brackets); the \
         distributions are among the charts below, and where the personal zone was entered is \
         marked on the trajectories.</p>\n{}</section>\n",
        metres(INTIMATE_ZONE),
        metres(PERSONAL_ZONE),
        seconds(INTRUSION_GAP),
        planners_table(planners, &rows)
    )
}

/// An SVG chart drawn by plotters into a string.
fn svg_of(
    size: (u32, u32),
    draw: impl FnOnce(DrawingArea<SVGBackend, plotters::coord::Shift>) -> Result<(), String>,
) -> Option<String> {
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, size).into_drawing_area();
        if root.fill(&WHITE).is_err() {
            return None;
        }
        if let Err(e) = draw(root.clone()) {
            tracing::warn!("a chart of the report could not be drawn: {e}");
            return None;
        }
        if root.present().is_err() {
            return None;
        }
    }
    Some(buf)
}

/// A chart: its title, subtitle, legend and SVG, in a `<figure>` of its own (`data` the
/// caption's attributes).
fn figure(class: &str, data: &str, title: &str, subtitle: &str, legend: &str, svg: &str) -> String {
    format!(
        "<div class=\"{class}\"><figure><figcaption{data}><span class=\"title\">{}</span>\
         <span class=\"subtitle\">{}</span></figcaption>{legend}{svg}</figure></div>\n",
        esc(title),
        esc(subtitle)
    )
}

/// Text for a plotters label: control characters escaped (plotters escapes XML's own).
fn label(s: &str, max: usize) -> String {
    clip(&format::visible(s), max)
}

/// The ticks' numbers of an axis from `lo` to `hi`: as many decimals as tell its ticks
/// apart (about ten of them), in scientific notation for magnitudes from 100 000 up.
fn ticks(lo: f64, hi: f64) -> impl Fn(f64) -> String {
    let magnitude = lo.abs().max(hi.abs());
    let step = ((hi - lo) / 10.0).abs();
    let decimals = if step > 0.0 && step.is_finite() {
        (-step.log10()).ceil().clamp(0.0, 9.0) as usize
    } else {
        0
    };
    move |v: f64| {
        if !v.is_finite() {
            String::new()
        } else if magnitude >= 1e5 {
            format!("{v:.2e}")
        } else if v == 0.0 {
            // Not "-0.0".
            format!("{:.decimals$}", 0.0)
        } else {
            format!("{v:.decimals$}")
        }
    }
}

fn success_chart(stats: &FleetStats, planners: &[&str]) -> String {
    let rows: Vec<(usize, &str, f64, f64, f64, u64)> = planners
        .iter()
        .enumerate()
        .filter_map(|(k, p)| {
            let ps = stats.planner(p)?;
            let (rate, [lo, hi]) = (ps.success_rate?, ps.success_rate_ci95?);
            [rate, lo, hi].iter().all(|v| v.is_finite()).then_some((
                k,
                *p,
                rate * 100.0,
                lo * 100.0,
                hi * 100.0,
                ps.runs,
            ))
        })
        .collect();
    if rows.is_empty() {
        return "<p>No run with an outcome: no success rate.</p>\n".into();
    }
    let names: Vec<String> = rows.iter().map(|r| label(r.1, 24)).collect();
    let longest = names.iter().map(|n| n.chars().count()).max().unwrap_or(4) as u32;
    let n = rows.len() as i32;
    let height = 90 + 34 * rows.len() as u32;
    let svg = svg_of((CHART_W, height), |root| {
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .margin_right(96)
            .x_label_area_size(44)
            .y_label_area_size((longest * 8 + 36).clamp(70, 230))
            .build_cartesian_2d(0.0f64..100.0, (0..n - 1).into_segmented())
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .x_desc("success rate [%] (reached / runs)")
            .y_desc("planner")
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .y_labels(rows.len())
            .y_label_formatter(&|v| segment_label(&names, v))
            .x_label_formatter(&|v| format!("{v:.0}"))
            .light_line_style(TRANSPARENT)
            .draw()
            .map_err(|e| e.to_string())?;
        let font =
            TextStyle::from(("sans-serif", 15).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
        for (i, (k, _, rate, lo, hi, runs)) in rows.iter().enumerate() {
            let mid = SegmentValue::CenterOf(i as i32);
            let c = colour(*k);
            chart
                .draw_series([PathElement::new(
                    vec![(0.0, mid.clone()), (*rate, mid.clone())],
                    c.mix(0.35).stroke_width(16),
                )])
                .map_err(|e| e.to_string())?;
            chart
                .draw_series([PathElement::new(
                    vec![(*lo, mid.clone()), (*hi, mid.clone())],
                    c.stroke_width(2),
                )])
                .map_err(|e| e.to_string())?;
            for end in [*lo, *hi] {
                chart
                    .draw_series([EmptyElement::at((end, mid.clone()))
                        + PathElement::new(vec![(0, -6), (0, 6)], c.stroke_width(2))])
                    .map_err(|e| e.to_string())?;
            }
            chart
                .draw_series([
                    EmptyElement::at((*rate, mid.clone())) + Circle::new((0, 0), 5, c.filled())
                ])
                .map_err(|e| e.to_string())?;
            chart
                .draw_series([EmptyElement::at((*hi, mid.clone()))
                    + Text::new(format!("{rate:.0}% of {runs}"), (8, 0), font.clone())])
                .map_err(|e| e.to_string())?;
        }
        Ok(())
    });
    let Some(svg) = svg else { return String::new() };
    figure(
        "chart",
        " data-chart=\"success_rate\"",
        "Success rate — higher is better",
        "Share of runs that reached their goal, every run counted; bar and dot: the rate, \
         line: its Wilson 95% interval.",
        &legend(planners, rows.iter().map(|r| r.0)),
        &svg,
    )
}

/// The largest magnitude a distribution chart draws. The plots draw in `f32` (plotters'
/// boxes), whose range ends near 3.4e38, and their axes' ticks need a range that `f32`
/// resolves: a value beyond this is left out of the plot and counted, never drawn (1e39 as an
/// `f32` is infinite, and the axis code would not end).
pub const PLOT_LIMIT: f64 = 1e12;

/// A number in [0, 1) from a run's name: its points' sideways place, the same on every
/// rendering.
fn jitter(robot: &str, run_id: &str) -> f64 {
    // FNV-1a.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in robot.bytes().chain([0]).chain(run_id.bytes()) {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// One metric's chart: per map, per planner, its runs' values as `rule` reads them, a point
/// each (at most [`STRIP_MAX`]) or a box plot; `None` when no run defines the metric.
fn distribution(
    metric: AnyMetric,
    reports: &[RunReport],
    planners: &[&str],
    rule: RunsRead,
) -> Option<String> {
    let index = |p: &str| planners.iter().position(|q| *q == p).unwrap_or(0);
    let mut values: BTreeMap<(&str, usize), Vec<(f64, f64)>> = BTreeMap::new();
    let (mut left_out, mut not_read) = (0usize, 0usize);
    for r in reports {
        if metric.get(&r.metrics, &r.extra_metrics).is_none() {
            continue;
        }
        let Some(v) = rule.value(metric, r) else {
            not_read += 1;
            continue;
        };
        if !(v.is_finite() && v.abs() <= PLOT_LIMIT) {
            left_out += 1;
            continue;
        }
        values
            .entry((r.map.as_deref().unwrap_or("unknown"), index(&r.planner)))
            .or_default()
            .push((v, jitter(&r.robot, &r.run_id)));
    }
    if values.is_empty() && left_out == 0 && not_read == 0 {
        return None;
    }
    let read_on = match (rule, metric.read_on()) {
        (RunsRead::ByMetric, ReadOn::Reached) => "read on runs that reached their goal".to_owned(),
        _ => "read on every run".to_owned(),
    };
    let mut notes = vec![read_on];
    if not_read > 0 {
        notes.push(format!(
            "{not_read} run{} that did not reach {} left out",
            if not_read == 1 { "" } else { "s" },
            if not_read == 1 {
                "its goal"
            } else {
                "their goals"
            }
        ));
    }
    if left_out > 0 {
        notes.push(format!(
            "{left_out} value{} left out (beyond ±{PLOT_LIMIT:e} or not finite)",
            if left_out == 1 { "" } else { "s" }
        ));
    }
    let maps: Vec<&str> = values
        .keys()
        .map(|k| k.0)
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let strip = values.values().all(|v| v.len() <= STRIP_MAX);
    notes.push(
        if strip {
            "a point per run, bar: median"
        } else {
            "a point per run where a planner has at most 20 in a map (bar: median), a box plot beyond"
        }
        .to_owned(),
    );
    let title = format!("{} — {}", metric.name(), direction(metric));
    let shown: BTreeSet<usize> = values.keys().map(|k| k.1).collect();
    let data = format!(" data-chart=\"{}\"", esc(metric.name()));
    if values.is_empty() {
        return Some(figure(
            "chart",
            &data,
            &title,
            &format!("{}: nothing left to draw.", notes.join("; ")),
            "",
            "",
        ));
    }
    let magnitude = values
        .values()
        .flatten()
        .fold(0.0f64, |a, (v, _)| a.max(v.abs()));
    let unit = fitting(metric.unit(), magnitude);
    let (lo, hi) = values
        .values()
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &(v, _)| {
            (a.min(v * unit.factor), b.max(v * unit.factor))
        });
    // A metric equal on every run (no contact at all, say) gets a visible range around it.
    // And never a range narrower than f32 resolves at these magnitudes.
    let pad = if hi - lo < 1e-12 {
        hi.abs().max(1.0) * 0.5
    } else {
        ((hi - lo) * 0.08).max(1e-9)
    }
    .max(lo.abs().max(hi.abs()) * 1e-4);
    let (y0, y1) = ((lo - pad) as f32, (hi + pad) as f32);
    let n = maps.len() as i32;
    let slots: usize = maps
        .iter()
        .map(|m| values.keys().filter(|k| k.0 == *m).count())
        .sum();
    // Across the page when the points need more room than a column has.
    let width = if 120 + slots * 40 + maps.len() * 20 > CHART_W as usize {
        CHART_WIDE
    } else {
        CHART_W
    };
    let y_desc = format!("{}{}", metric.name(), unit.bracketed());
    let tick = ticks(f64::from(y0), f64::from(y1));
    let svg = svg_of((width, 330), |root| {
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .margin_right(16)
            .x_label_area_size(46)
            .y_label_area_size(66)
            .build_cartesian_2d((0..n - 1).into_segmented(), y0..y1)
            .map_err(|e| e.to_string())?;
        let seg_px = f64::from(chart.plotting_area().dim_in_pixel().0) / f64::from(n.max(1));
        let names: Vec<String> = maps
            .iter()
            .map(|m| label(m, (seg_px / 8.0) as usize))
            .collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_desc("map")
            .y_desc(y_desc.as_str())
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .x_labels(maps.len())
            .x_label_formatter(&|v| segment_label(&names, v))
            .y_label_formatter(&|v| tick(f64::from(*v)))
            .light_line_style(TRANSPARENT)
            .draw()
            .map_err(|e| e.to_string())?;
        for (mi, map) in maps.iter().enumerate() {
            let here: Vec<(usize, &Vec<(f64, f64)>)> = values
                .iter()
                .filter(|(key, _)| key.0 == *map)
                .map(|(key, v)| (key.1, v))
                .collect();
            let count = here.len() as f64;
            let slot = (seg_px * 0.9 / count.max(1.0)).min(60.0);
            let centre = SegmentValue::CenterOf(mi as i32);
            for (j, (k, v)) in here.iter().enumerate() {
                let offset = (j as f64 - (count - 1.0) / 2.0) * slot;
                let c = colour(*k);
                let scaled: Vec<f32> = v.iter().map(|(x, _)| (x * unit.factor) as f32).collect();
                if v.len() > STRIP_MAX {
                    let q = Quartiles::new(&scaled);
                    chart
                        .draw_series([Boxplot::new_vertical(centre.clone(), &q)
                            .width((slot * 0.7).clamp(4.0, 28.0) as u32)
                            .whisker_width(0.6)
                            .offset(offset)
                            .style(c.stroke_width(2))])
                        .map_err(|e| e.to_string())?;
                    continue;
                }
                let spread = slot * 0.55;
                chart
                    .draw_series(v.iter().zip(&scaled).map(|((_, h), y)| {
                        let dx = offset + (h - 0.5) * spread;
                        EmptyElement::at((centre.clone(), *y))
                            + Circle::new((dx.round() as i32, 0), 4, c.mix(0.75).filled())
                    }))
                    .map_err(|e| e.to_string())?;
                let mut sorted = scaled.clone();
                sorted.sort_by(f32::total_cmp);
                let mid = sorted.len() / 2;
                let median = if sorted.len().is_multiple_of(2) {
                    (sorted[mid - 1] + sorted[mid]) / 2.0
                } else {
                    sorted[mid]
                };
                let half = (slot * 0.4).round() as i32;
                let dx = offset.round() as i32;
                chart
                    .draw_series([EmptyElement::at((centre.clone(), median))
                        + PathElement::new(
                            vec![(dx - half, 0), (dx + half, 0)],
                            BLACK.stroke_width(2),
                        )])
                    .map_err(|e| e.to_string())?;
            }
        }
        Ok(())
    })?;
    Some(figure(
        if width > CHART_W {
            "chart wide"
        } else {
            "chart"
        },
        &data,
        &title,
        &format!("{}.", notes.join("; ")),
        &legend(planners, shown.into_iter()),
        &svg,
    ))
}

fn comparison_table(c: &Comparison, verdict: &Verdict) -> String {
    let mut s = format!(
        "<h2>Paired comparison with {}</h2>\n<p>Runs paired on task and seed ({} of {} runs have a task). \
         Δ = planner − baseline: median with a bootstrap 95% interval (seed {}); p: Wilcoxon signed-rank \
         (success: McNemar's exact test); {} ({} tests in all); highlighted rows: corrected p below {ALPHA}.</p>\n",
        esc(c.baseline.as_deref().unwrap_or("–")),
        c.runs_with_task,
        c.runs,
        c.seed,
        esc(&verdict.family),
        c.tests
    );
    s.push_str("<div class=\"scroll\"><table class=\"comparison\"><tr><th>planner</th><th>metric</th><th>pairs</th><th>median Δ</th><th>95% CI</th><th>p</th><th>corrected p</th><th>rank-biserial</th><th>better</th></tr>\n");
    let pv = |p: Option<f64>| p.map_or_else(|| "–".into(), format::p_value);
    for m in &c.metrics {
        let sig = m.holm_p.is_some_and(|p| p < ALPHA);
        let better = match m.better {
            Some(Better::Planner) => m.planner.clone(),
            Some(Better::Baseline) => c.baseline.clone().unwrap_or_default(),
            None => "–".into(),
        };
        let magnitude = m
            .median_difference
            .into_iter()
            .chain(m.median_difference_ci95.into_iter().flatten())
            .filter(|v| v.is_finite())
            .fold(0.0f64, |a, v| a.max(v.abs()));
        let unit = fitting(&m.unit, magnitude);
        let _ = writeln!(
            s,
            "<tr{}><td>{}</td><td>{} ({})</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            if sig { " class=\"significant\"" } else { "" },
            esc(&m.planner),
            esc(&m.metric),
            if m.lower_is_better { "lower is better" } else { "higher is better" },
            m.pairs,
            m.median_difference.map_or("–".into(), |d| esc(&with_unit(&unit, d))),
            m.median_difference_ci95.map_or("–".into(), |[a, b]| format!("[{}, {}]", unit.number(a), unit.number(b))),
            pv(m.wilcoxon_p),
            pv(m.holm_p),
            m.rank_biserial.map_or("–".into(), |r| format!("{r:.2}")),
            esc(&better),
        );
    }
    for x in &c.success {
        let sig = x.holm_p < ALPHA;
        let better = match x.better {
            Some(Better::Planner) => x.planner.clone(),
            Some(Better::Baseline) => c.baseline.clone().unwrap_or_default(),
            None => "–".into(),
        };
        let rate = |r: Option<f64>| r.map_or("–".into(), |r| format!("{:.0}%", r * 100.0));
        let _ = writeln!(
            s,
            "<tr{}><td>{}</td><td>success rate (higher is better)</td><td>{}</td><td>{} vs {}</td><td>{} / {} discordant</td><td>{}</td><td>{}</td><td>–</td><td>{}</td></tr>",
            if sig { " class=\"significant\"" } else { "" },
            esc(&x.planner),
            x.pairs,
            rate(x.planner_success_rate),
            rate(x.baseline_success_rate),
            x.planner_only,
            x.baseline_only,
            pv(Some(x.mcnemar_p)),
            pv(Some(x.holm_p)),
            esc(&better),
        );
    }
    s.push_str("</table></div>\n");
    s
}

/// Base64 of bytes (standard alphabet, padded).
fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for (k, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if k <= c.len() {
                out.push(A[((n >> shift) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// A grid as a grey PNG (occupied black, unknown grey, free white), `step` cells a pixel,
/// row 0 of the image the grid's top row.
fn grid_png(grid: &OccupancyGrid, step: u32) -> Option<Vec<u8>> {
    let g = &grid.geometry;
    let (w, h) = (g.width.div_ceil(step), g.height.div_ceil(step));
    let mut pixels = Vec::with_capacity((w * h) as usize);
    for py in 0..h {
        let j = g.height - 1 - (py * step).min(g.height - 1);
        for px in 0..w {
            let i = (px * step).min(g.width - 1);
            let v = grid
                .data
                .get((j * g.width + i) as usize)
                .copied()
                .unwrap_or(-1);
            pixels.push(match v {
                v if v >= 65 => 40u8,
                v if v < 0 => 205,
                _ => 255,
            });
        }
    }
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().ok()?;
        writer.write_image_data(&pixels).ok()?;
    }
    Some(out)
}

/// One archived run on a map: its report and its records in time order, finite poses only.
struct Run<'a> {
    report: &'a RunReport,
    records: Vec<&'a LiveRecord>,
    /// The positions in `records` of those where an intrusion into the personal zone begins
    /// ([`social::intrusion_entries`]).
    entries: Vec<usize>,
}

impl Run<'_> {
    /// Whether the run collided: it ended `collided`, or its records hold contacts.
    fn collided(&self) -> bool {
        self.report.outcome == Outcome::Collided
            || self.report.extra_metrics.collisions.is_some_and(|n| n > 0)
    }

    /// Where a collided run's collision marks go: the first record of each stretch of records
    /// closer to an obstacle than the robot's radius (contacts), or the last record if the
    /// records show none; nothing for a run that did not collide.
    fn contacts(&self) -> Vec<(f64, f64)> {
        if !self.collided() {
            return Vec::new();
        }
        let mut out = Vec::new();
        if let Some(radius) = self.report.robot_radius.filter(|r| r.is_finite()) {
            let mut inside = false;
            for r in &self.records {
                let contact = r.record.d.is_some_and(|d| d < radius);
                if contact && !inside {
                    out.push((r.record.x, r.record.y));
                }
                inside = contact;
            }
        }
        if out.is_empty() {
            out.extend(self.records.last().map(|r| (r.record.x, r.record.y)));
        }
        out
    }
}

/// A scale bar's length for a view `width` metres wide: 1, 2 or 5 times a power of ten, at
/// most a quarter of the width.
fn scale_length(width: f64) -> f64 {
    let quarter = (width / 4.0).max(1e-6);
    let power = 10f64.powf(quarter.log10().floor());
    [5.0, 2.0, 1.0]
        .into_iter()
        .map(|k| k * power)
        .find(|l| *l <= quarter)
        .unwrap_or(power)
}

/// A length of a scale bar, as people write it.
fn scale_label(l: f64) -> String {
    if l >= 1.0 {
        format!("{l:.0} m")
    } else if l >= 0.01 {
        format!("{:.0} cm", l * 100.0)
    } else {
        format!("{} m", format::number(l))
    }
}

/// Per map, one panel per planner: the map (if its grid is known) and every archived run's
/// trajectory on it.
fn trajectories(input: &ReportInput, planners: &[&str]) -> String {
    let mut by_run: BTreeMap<(&str, &str), Vec<&LiveRecord>> = BTreeMap::new();
    for r in input.records {
        by_run
            .entry((r.robot.as_str(), r.run_id.as_str()))
            .or_default()
            .push(r);
    }
    let mut by_map: BTreeMap<&str, Vec<Run>> = BTreeMap::new();
    let mut seen = BTreeSet::new();
    for report in input.reports {
        let id = (report.robot.as_str(), report.run_id.as_str());
        if !seen.insert(id) {
            continue;
        }
        let Some(mut records) = by_run.remove(&id) else {
            continue;
        };
        records.sort_by(|a, b| a.record.t.total_cmp(&b.record.t));
        records.dedup_by(|a, b| a.record.t == b.record.t);
        // The entries among every record, as re-evaluation takes them; then only the records
        // that can be drawn, with the entries among them.
        let all_entries: BTreeSet<usize> =
            social::intrusion_entries(records.iter().map(|r| &r.record))
                .into_iter()
                .collect();
        let mut entries = Vec::new();
        let mut drawn = Vec::with_capacity(records.len());
        for (i, r) in records.into_iter().enumerate() {
            let plottable = r.record.x.is_finite()
                && r.record.y.is_finite()
                && r.record.x.abs() <= PLOT_LIMIT
                && r.record.y.abs() <= PLOT_LIMIT;
            if plottable {
                if all_entries.contains(&i) {
                    entries.push(drawn.len());
                }
                drawn.push(r);
            }
        }
        let records = drawn;
        if records.is_empty() {
            continue;
        }
        by_map
            .entry(report.map.as_deref().unwrap_or("unknown"))
            .or_default()
            .push(Run {
                report,
                records,
                entries,
            });
    }
    if by_map.is_empty() {
        return "<p>No archived live records: no trajectory to draw.</p>\n".into();
    }
    let mut s = String::from(
        "<p class=\"key\">One panel per planner and map; each line one run, in its planner's \
         colour. <svg viewBox=\"0 0 28 14\"><line x1=\"1\" y1=\"7\" x2=\"27\" y2=\"7\" \
         stroke=\"#f5a3a3\" stroke-width=\"8\" stroke-linecap=\"round\"/><line x1=\"1\" y1=\"7\" \
         x2=\"27\" y2=\"7\" stroke=\"#555\" stroke-width=\"1.5\"/></svg> within d_safe of an \
         obstacle; <svg viewBox=\"0 0 14 14\"><circle cx=\"7\" cy=\"7\" r=\"4.5\" fill=\"#555\" \
         stroke=\"#fff\" stroke-width=\"1.5\"/></svg> start; <svg viewBox=\"0 0 14 14\"><path \
         d=\"M3 13V1L12 4L3 7\" fill=\"#111\" stroke=\"#111\" stroke-width=\"1.2\"/></svg> goal; \
         <svg viewBox=\"0 0 14 14\"><path d=\"M2 2L12 12M2 12L12 2\" stroke=\"#d62728\" \
         stroke-width=\"2.5\"/></svg> collision (at the contact, else at the run's last pose); \
         the bar: the scale.",
    );
    if by_map.values().flatten().any(|r| !r.entries.is_empty()) {
        let _ = write!(
            s,
            " <svg viewBox=\"0 0 14 14\"><path d=\"{}\" fill=\"{ENTRY}\" stroke=\"#111\" \
             stroke-width=\"1.4\"/></svg> personal zone entered (a person's centre within {} of \
             the robot's; an entry less than {} after the last exit continues the intrusion, \
             unmarked); <svg viewBox=\"0 0 14 14\"><circle cx=\"7\" cy=\"7\" r=\"5.5\" \
             fill=\"{PERSON}\" fill-opacity=\"0.2\" stroke=\"{PERSON}\" stroke-width=\"1\"/></svg> \
             a person in the zone then (at the person radius), dashed to the robot.",
            diamond(7.0, 7.0, 5.5),
            metres(PERSONAL_ZONE),
            seconds(INTRUSION_GAP),
        );
    }
    s.push_str("</p>\n");
    // The maps' images, once each, for every panel of their map to use.
    let mut defs = String::new();
    let mut views = Vec::new();
    for (mi, (map, runs)) in by_map.iter().enumerate() {
        let grid = input.maps.get(*map);
        // The extent drawn: the map's, or the runs' with a margin.
        let (mut x0, mut y0, mut x1, mut y1) = (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        );
        for run in runs {
            for r in &run.records {
                x0 = x0.min(r.record.x);
                x1 = x1.max(r.record.x);
                y0 = y0.min(r.record.y);
                y1 = y1.max(r.record.y);
            }
        }
        let mut image = false;
        if let Some(grid) = grid {
            let g = &grid.geometry;
            // Only maps without rotation are drawn under the runs (the MRPB maps have none).
            if g.origin.rotation.angle().abs() < 1e-9 && g.width > 0 && g.height > 0 {
                let (ox, oy) = (g.origin.translation.x, g.origin.translation.y);
                x0 = ox;
                y0 = oy;
                x1 = ox + g.width as f64 * g.resolution;
                y1 = oy + g.height as f64 * g.resolution;
                let step = g.width.max(g.height).div_ceil(MAP_PIXELS).max(1);
                if let Some(png) = grid_png(grid, step) {
                    image = true;
                    let _ = write!(
                        defs,
                        "<image id=\"map-{mi}\" x=\"{x0}\" y=\"{}\" width=\"{}\" height=\"{}\" preserveAspectRatio=\"none\" style=\"image-rendering:pixelated\" href=\"data:image/png;base64,{}\"/>",
                        -y1,
                        x1 - x0,
                        y1 - y0,
                        base64(&png)
                    );
                }
            }
        }
        views.push((x0, y0, x1, y1, image));
    }
    if !defs.is_empty() {
        let _ = writeln!(
            s,
            "<svg class=\"defs\" width=\"0\" height=\"0\" style=\"position:absolute;width:0;height:0\" aria-hidden=\"true\"><defs>{defs}</defs></svg>"
        );
    }
    for (mi, ((map, runs), (x0, y0, x1, y1, image))) in by_map.iter().zip(views).enumerate() {
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            continue;
        }
        let grid = input.maps.get(*map);
        let margin = if image {
            0.0
        } else {
            ((x1 - x0).max(y1 - y0) * 0.05).max(0.5)
        };
        let (w, h) = (
            ((x1 - x0) + 2.0 * margin).max(1e-6),
            ((y1 - y0) + 2.0 * margin).max(1e-6),
        );
        // Panels no flatter than 4:1 and no taller than 1:2: what is drawn stays in sight.
        let (pw, ph) = (w.max(h / 2.0), h.max(w / 4.0));
        let view = View {
            x: x0 - margin - (pw - w) / 2.0,
            y: -y1 - margin - (ph - h) / 2.0,
            w: pw,
            h: ph,
        };
        let _ = writeln!(
            s,
            "<h3>{} — {} run{}{}</h3>\n<div class=\"panels\">",
            esc(map),
            runs.len(),
            if runs.len() == 1 { "" } else { "s" },
            if grid.is_none() {
                " (map image not available)"
            } else {
                ""
            },
        );
        for (k, planner) in planners.iter().enumerate() {
            let mine: Vec<&Run> = runs
                .iter()
                .filter(|r| r.report.planner == *planner)
                .collect();
            if mine.is_empty() {
                continue;
            }
            s.push_str(&panel(map, planner, k, &mine, &view, image.then_some(mi)));
        }
        s.push_str("</div>\n");
    }
    s
}

/// The path of a diamond centred on (`x`, `y`), `a` from its centre to each corner.
fn diamond(x: f64, y: f64, a: f64) -> String {
    format!(
        "M{x:.3} {:.3}L{:.3} {y:.3}L{x:.3} {:.3}L{:.3} {y:.3}Z",
        y - a,
        x + a,
        y + a,
        x - a
    )
}

/// The part of the map a panel shows, in SVG coordinates (x, −y), metres.
struct View {
    x: f64,
    y: f64,
    w: f64,
    h: f64,
}

/// One planner's runs on one map.
fn panel(
    map: &str,
    planner: &str,
    k: usize,
    runs: &[&Run],
    v: &View,
    image: Option<usize>,
) -> String {
    let collided = runs.iter().filter(|r| r.collided()).count();
    let in_danger = runs
        .iter()
        .filter(|r| {
            r.records
                .iter()
                .any(|x| x.record.d.is_some_and(|d| d <= r.report.d_safe))
        })
        .count();
    // The personal zone's entries, said where some run of the panel saw a person.
    let people_seen = runs
        .iter()
        .any(|r| r.records.iter().any(|x| !x.record.people.is_empty()));
    let entries: usize = runs.iter().map(|r| r.entries.len()).sum();
    let mut s = format!(
        "<figure class=\"panel\" data-map=\"{}\" data-planner=\"{}\"><figcaption>{}<b>{}</b> on {}: {} run{}, {} collided, {} within d_safe{}</figcaption>\n",
        esc(map),
        esc(planner),
        swatch(k),
        esc(planner),
        esc(map),
        runs.len(),
        if runs.len() == 1 { "" } else { "s" },
        collided,
        in_danger,
        if people_seen {
            format!(
                ", {entries} personal zone entr{}",
                if entries == 1 { "y" } else { "ies" }
            )
        } else {
            String::new()
        },
    );
    let (vx, vy, vw, vh) = (v.x, v.y, v.w, v.h);
    let unit = vw.max(vh);
    let stroke = unit / 260.0;
    let _ = writeln!(
        s,
        "<svg class=\"map\" xmlns=\"http://www.w3.org/2000/svg\" viewBox=\"{vx} {vy} {vw} {vh}\" preserveAspectRatio=\"xMidYMid meet\">\n<rect x=\"{vx}\" y=\"{vy}\" width=\"{vw}\" height=\"{vh}\" fill=\"#f4f4f4\"/>",
    );
    if let Some(mi) = image {
        let _ = writeln!(s, "<use href=\"#map-{mi}\"/>");
    }
    let point = |r: &LiveRecord| format!("{:.3},{:.3}", r.record.x, -r.record.y);
    // Halos under every path: stretches of consecutive records with d <= d_safe.
    for run in runs {
        let mut stretch: Vec<String> = Vec::new();
        let flush = |stretch: &mut Vec<String>, s: &mut String| {
            match stretch.len() {
                0 => {}
                1 => {
                    let _ = writeln!(
                        s,
                        "<circle class=\"danger\" cx=\"{}\" r=\"{:.4}\" fill=\"{HALO}\"/>",
                        stretch[0].replacen(',', "\" cy=\"", 1),
                        stroke * 3.0
                    );
                }
                _ => {
                    let _ = writeln!(
                        s,
                        "<polyline class=\"danger\" points=\"{}\" fill=\"none\" stroke=\"{HALO}\" stroke-width=\"{:.4}\" stroke-linecap=\"round\" stroke-linejoin=\"round\"/>",
                        stretch.join(" "),
                        stroke * 6.0
                    );
                }
            }
            stretch.clear();
        };
        for r in &run.records {
            if r.record.d.is_some_and(|d| d <= run.report.d_safe) {
                stretch.push(point(r));
            } else {
                flush(&mut stretch, &mut s);
            }
        }
        flush(&mut stretch, &mut s);
    }
    // The people in the personal zone where it was entered, faintly, under the paths: each
    // at its radius, a dashed line to the robot.
    for run in runs {
        let radius = run
            .report
            .person_radius
            .filter(|r| r.is_finite() && *r > 0.0)
            .unwrap_or(social::DEFAULT_PERSON_RADIUS);
        for r in run.entries.iter().filter_map(|&i| run.records.get(i)) {
            let (x, y) = (r.record.x, r.record.y);
            for p in &r.record.people {
                if social::centre_distance(&r.record, p) >= PERSONAL_ZONE {
                    continue;
                }
                let _ = writeln!(
                    s,
                    "<g class=\"person\" data-run=\"{}/{}\"><line x1=\"{x:.3}\" y1=\"{:.3}\" x2=\"{:.3}\" y2=\"{:.3}\" stroke=\"{PERSON}\" stroke-opacity=\"0.6\" stroke-width=\"{:.4}\" stroke-dasharray=\"{:.4}\"/><circle cx=\"{:.3}\" cy=\"{:.3}\" r=\"{radius:.3}\" fill=\"{PERSON}\" fill-opacity=\"0.2\" stroke=\"{PERSON}\" stroke-opacity=\"0.6\" stroke-width=\"{:.4}\"/></g>",
                    esc(&run.report.robot),
                    esc(&run.report.run_id),
                    -y,
                    p.x,
                    -p.y,
                    stroke * 0.8,
                    stroke * 2.0,
                    p.x,
                    -p.y,
                    stroke * 0.8,
                );
            }
        }
    }
    for run in runs {
        let points: Vec<String> = run.records.iter().map(|r| point(r)).collect();
        let _ = writeln!(
            s,
            "<polyline class=\"trajectory\" data-run=\"{}/{}\" data-planner=\"{}\" points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"{stroke:.4}\" stroke-opacity=\"0.85\" stroke-linejoin=\"round\"/>",
            esc(&run.report.robot),
            esc(&run.report.run_id),
            esc(&run.report.planner),
            points.join(" "),
            hex(k),
        );
    }
    // The scale bar on a white card, in the corner with the fewest records under it (bottom
    // left when several have as few): over the paths, under the marks (which it must not
    // hide).
    let length = scale_length(vw);
    let font = unit / 24.0;
    let m = vh.min(vw) * 0.06;
    let corners = [
        (vx + vw * 0.04, vy + vh - m),
        (vx + vw * 0.96 - length, vy + vh - m),
        (vx + vw * 0.04, vy + m + font * 1.3),
        (vx + vw * 0.96 - length, vy + m + font * 1.3),
    ];
    let under = |&(bx, by): &(f64, f64)| {
        let (x0, x1) = (bx - font * 0.6, bx + length + font * 0.6);
        let (y0, y1) = (by - font * 1.9, by + font * 0.6);
        runs.iter()
            .flat_map(|r| &r.records)
            .filter(|r| (x0..x1).contains(&r.record.x) && (y0..y1).contains(&-r.record.y))
            .count()
    };
    let (bx, by) = corners
        .iter()
        .min_by_key(|c| under(c))
        .copied()
        .unwrap_or(corners[0]);
    let _ = writeln!(
        s,
        "<g class=\"scale\"><rect x=\"{:.3}\" y=\"{:.3}\" width=\"{:.3}\" height=\"{:.3}\" fill=\"#fff\" fill-opacity=\"0.85\" rx=\"{:.3}\"/>\
         <path d=\"M{bx:.3} {:.3}V{by:.3}H{:.3}V{:.3}\" fill=\"none\" stroke=\"#111\" stroke-width=\"{:.4}\"/>\
         <text x=\"{:.3}\" y=\"{:.3}\" font-size=\"{font:.3}\" font-family=\"sans-serif\" text-anchor=\"middle\" fill=\"#111\">{}</text></g>",
        bx - font * 0.4,
        by - font * 1.7,
        length + font * 0.8,
        font * 2.1,
        font * 0.2,
        by - font * 0.35,
        bx + length,
        by - font * 0.35,
        stroke * 1.5,
        bx + length / 2.0,
        by - font * 0.6,
        scale_label(length),
    );
    // Starts, then the goals (each place once), the entries into the personal zone, then
    // collisions over everything.
    let mut starts = BTreeSet::new();
    let mut goals = BTreeSet::new();
    for run in runs {
        if let Some(a) = run.records.first() {
            starts.insert((
                (a.record.x * 100.0).round() as i64,
                (a.record.y * 100.0).round() as i64,
            ));
        }
        let g = &run.report.goal;
        if g.x.is_finite() && g.y.is_finite() && g.x.abs() <= PLOT_LIMIT && g.y.abs() <= PLOT_LIMIT
        {
            goals.insert(((g.x * 100.0).round() as i64, (g.y * 100.0).round() as i64));
        }
    }
    for (x, y) in starts {
        let _ = writeln!(
            s,
            "<circle class=\"start\" cx=\"{:.3}\" cy=\"{:.3}\" r=\"{:.4}\" fill=\"{}\" stroke=\"#fff\" stroke-width=\"{:.4}\"/>",
            x as f64 / 100.0,
            -(y as f64) / 100.0,
            stroke * 3.5,
            hex(k),
            stroke,
        );
    }
    let f = unit / 40.0;
    for (x, y) in goals {
        let (x, y) = (x as f64 / 100.0, -(y as f64) / 100.0);
        let _ = writeln!(
            s,
            "<path class=\"goal\" d=\"M{x:.3} {y:.3}V{:.3}L{:.3} {:.3}L{x:.3} {:.3}\" fill=\"#111\" stroke=\"#111\" stroke-width=\"{:.4}\" stroke-linejoin=\"round\"/>",
            y - f,
            x + f * 0.8,
            y - f * 0.78,
            y - f * 0.55,
            stroke,
        );
    }
    // Where the personal zone was entered, over the paths, under the collisions.
    for run in runs {
        for r in run.entries.iter().filter_map(|&i| run.records.get(i)) {
            let _ = writeln!(
                s,
                "<g class=\"zone-entry\" data-run=\"{}/{}\" transform=\"translate({:.3} {:.3})\"><title>personal zone entered at t = {}</title><path d=\"{}\" fill=\"{ENTRY}\" stroke=\"#111\" stroke-width=\"{:.4}\" stroke-linejoin=\"round\"/></g>",
                esc(&run.report.robot),
                esc(&run.report.run_id),
                r.record.x,
                -r.record.y,
                seconds(r.record.t),
                diamond(0.0, 0.0, unit / 55.0),
                stroke * 1.4,
            );
        }
    }
    for run in runs {
        for (x, y) in run.contacts() {
            let (x, y, a) = (x, -y, unit / 70.0);
            let d = format!(
                "M{:.3} {:.3}L{:.3} {:.3}M{:.3} {:.3}L{:.3} {:.3}",
                x - a,
                y - a,
                x + a,
                y + a,
                x - a,
                y + a,
                x + a,
                y - a
            );
            let _ = writeln!(
                s,
                "<g class=\"collision\" data-run=\"{}/{}\"><path d=\"{d}\" stroke=\"#fff\" stroke-width=\"{:.4}\" stroke-linecap=\"round\"/><path d=\"{d}\" stroke=\"{DANGER}\" stroke-width=\"{:.4}\" stroke-linecap=\"round\"/></g>",
                esc(&run.report.robot),
                esc(&run.report.run_id),
                stroke * 4.5,
                stroke * 2.2,
            );
        }
    }
    s.push_str("</svg></figure>\n");
    s
}

/// The name of a segment of a categorical axis: `names[i]` at segment `i`, nothing past them.
fn segment_label<S: std::fmt::Display>(names: &[S], v: &SegmentValue<i32>) -> String {
    match v {
        SegmentValue::CenterOf(i) | SegmentValue::Exact(i) => usize::try_from(*i)
            .ok()
            .and_then(|i| names.get(i))
            .map(|s| s.to_string())
            .unwrap_or_default(),
        SegmentValue::Last => String::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_as_the_rfc_says() {
        // RFC 4648 test vectors.
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o);
        }
    }

    #[test]
    fn dates_are_utc_calendar_days() {
        assert_eq!(utc_date(0.0).as_deref(), Some("1970-01-01"));
        assert_eq!(utc_date(-1.0).as_deref(), Some("1969-12-31"));
        // 2026-12-13T04:00:00Z, and a leap day.
        assert_eq!(utc_date(1_797_134_400.5).as_deref(), Some("2026-12-13"));
        assert_eq!(utc_date(951_782_400.0).as_deref(), Some("2000-02-29"));
        assert_eq!(utc_date(f64::NAN), None);
        assert_eq!(utc_date(1e300), None);
    }

    #[test]
    fn scale_bars_are_round_and_at_most_a_quarter_of_the_view() {
        assert_eq!(scale_length(10.0), 2.0);
        assert_eq!(scale_length(4.0), 1.0);
        assert_eq!(scale_length(30.0), 5.0);
        assert_eq!(scale_length(0.3), 0.05);
        assert_eq!(scale_label(2.0), "2 m");
        assert_eq!(scale_label(0.5), "50 cm");
    }

    #[test]
    fn ticks_have_the_decimals_that_tell_them_apart() {
        let t = ticks(0.02, 0.07);
        assert_eq!((t(0.05).as_str(), t(0.055).as_str()), ("0.050", "0.055"));
        assert_eq!(ticks(18.0, 26.0)(20.0), "20.0");
        assert_eq!(ticks(0.0, 100.0)(40.0), "40");
        assert_eq!(ticks(0.0, 0.0)(0.0), "0");
        assert_eq!(ticks(0.0, 9.0)(-0.0), "0.0");
        assert_eq!(ticks(1e11, 1e12)(5e11), "5.00e11");
        assert_eq!(ticks(f64::NAN, 1.0)(f64::NAN), "");
    }

    /// 13 planners (one with a name made of HTML), one with 25 runs on a map (a box plot),
    /// values not finite or beyond what the plots draw, records with odd poses, no map grid:
    /// the page is made, its names escaped, its odd values left out and counted.
    #[test]
    fn odd_inputs_make_a_page_with_names_escaped_and_odd_values_left_out() {
        use fleet_core::stats::FleetStatsOf;
        use fleet_proto::compare::CompareQuery;
        use fleet_proto::metrics::Metrics;
        use fleet_proto::report::Record;
        use fleet_proto::stats::StatsFilter;

        let mut planners: Vec<String> = (0..12).map(|k| format!("p{k:02}")).collect();
        planners.push("<b>\"x\"&</b>".into());
        let mut reports = Vec::new();
        let mut records = Vec::new();
        for (p, planner) in planners.iter().enumerate() {
            let n = if p == 0 { 25 } else { 3 };
            for k in 0..n {
                let odd = [f64::NAN, 1e39, f64::NEG_INFINITY, 1e200][k % 4];
                let mut r = RunReport::builder("bot", format!("{p}-{k}"), planner.as_str())
                    .map(if p == 1 { "<map>" } else { "hall" })
                    .task(format!("t{k}"))
                    .seed(1)
                    .outcome(if k == 1 {
                        Outcome::Collided
                    } else {
                        Outcome::Reached
                    })
                    .d_safe(if p == 2 { f64::NAN } else { 0.5 })
                    .metrics(Metrics {
                        travel_time: Some(10.0 + k as f64),
                        min_obstacle_distance: Some(if k % 3 == 0 { odd } else { 0.3 }),
                        mean_planning_time: Some(2e-6 * (1 + k) as f64),
                        ..Metrics::default()
                    })
                    .build();
                r.robot_radius = Some(if p == 3 { f64::NAN } else { 0.2 });
                r.started_wall = Some(if p == 4 { f64::INFINITY } else { 1e9 });
                reports.push(r);
                for j in 0..5 {
                    let x = if p == 5 && j == 2 { f64::NAN } else { j as f64 };
                    records.push(LiveRecord {
                        robot: "bot".into(),
                        run_id: format!("{p}-{k}"),
                        seq: 0,
                        record: Record {
                            people: Vec::new(),
                            t: j as f64,
                            x: if p == 6 { x * 1e11 } else { x },
                            y: k as f64 * 0.1,
                            theta: 0.0,
                            v: 0.0,
                            omega: 0.0,
                            d: Some(if j == 4 { 0.1 } else { odd }),
                            c: None,
                        },
                    });
                }
            }
        }
        let stats = FleetStats::from_reports(&StatsFilter::default(), &reports);
        let comparison = crate::compare::compare(&CompareQuery::default(), &reports);
        let settings = [("aggregator".to_owned(), "<lab>".to_owned())];
        let page = render(&ReportInput {
            title: "t<i>",
            reports: &reports,
            records: &records,
            maps: &BTreeMap::new(),
            stats: &stats,
            comparison: &comparison,
            notes: &[],
            settings: &settings,
        });
        assert!(!page.contains("<b>\"x\""), "a name as HTML");
        assert!(!page.contains("<lab>") && !page.contains("<map>") && !page.contains("t<i>"));
        assert!(page.contains("&lt;b&gt;&quot;x&quot;&amp;&lt;/b&gt;"));
        assert!(page.contains("<section id=\"verdict\">"));
        // min_obstacle_distance: on 9 of p00's runs and one of each other planner's, a value
        // the plot cannot draw.
        assert!(page.contains("21 values left out (beyond"), "{page}");
        // Planning times of 2 µs to 50 µs.
        assert!(page.contains("mean_planning_time [µs]"));
        // p00's 25 runs: a box plot, the others' runs points.
        assert!(page.contains("a box plot beyond"));
        // One path per run (p05's NaN pose dropped, not the run); collisions marked.
        assert_eq!(page.matches("class=\"trajectory\"").count(), reports.len());
        assert_eq!(
            page.matches("<g class=\"collision\"").count(),
            planners.len()
        );
    }

    #[test]
    fn jitter_is_the_same_every_time_and_within_its_range() {
        let a = jitter("bot1", "r1");
        assert_eq!(a, jitter("bot1", "r1"));
        assert_ne!(a, jitter("bot1", "r2"));
        assert!((0.0..1.0).contains(&a));
    }
}
