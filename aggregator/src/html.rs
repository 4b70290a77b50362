//! The HTML report of a set of runs: one self-contained file (inline SVG and a PNG data URI
//! per map, no script, no network), sans-IO: reports, archived live records and map grids in,
//! a `String` out.
//!
//! Sections: the per-planner table (planners as columns, the fleet table's numbers); success
//! rates with their Wilson 95% intervals; per metric, box plots per planner split by map
//! (plotters' SVG backend; whiskers at 1.5 IQR); the paired comparison with Holm-corrected
//! p-values below 0.05 highlighted; per map, the map with every archived run's trajectory
//! (one `<polyline class="trajectory">` per run, coloured by planner) and the stretches of
//! records within the run's `d_safe` of an obstacle drawn over it (`class="danger"`).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use fleet_core::map::OccupancyGrid;
use fleet_edge::format;
use fleet_proto::archive::LiveRecord;
use fleet_proto::metrics::{AnyMetric, Metric};
use fleet_proto::report::RunReport;
use fleet_proto::stats::FleetStats;
use plotters::coord::ranged1d::SegmentValue;
use plotters::prelude::*;

use crate::compare::{Better, Comparison, ALPHA};

/// The planners' colours, in name order (then again).
const PALETTE: [(u8, u8, u8); 8] = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (23, 190, 207),
    (188, 189, 34),
];

/// The colour of danger stretches.
const DANGER: &str = "#d62728";

/// Widest map image, pixels (larger grids are sampled down).
const MAP_PIXELS: u32 = 720;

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

/// A value as the tables show it (`fleet_edge::format`); `–` where it is absent.
fn num(v: Option<f64>) -> String {
    v.map_or_else(|| "–".into(), format::number)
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
    let mut html = String::new();
    let _ = write!(
        html,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title>\n<style>\n{}\n</style></head><body>\n<h1>{}</h1>\n<p>{} runs of {} planners{}.</p>\n",
        esc(input.title),
        STYLE,
        esc(input.title),
        input.stats.runs,
        planners.len(),
        legend(&planners),
    );
    for note in input.notes {
        let _ = writeln!(html, "<p class=\"note\">{}</p>", esc(note));
    }
    html.push_str(&planner_table(input.stats, &planners));
    html.push_str("<h2>Success rates</h2>\n");
    html.push_str(&success_chart(input.stats, &planners));
    html.push_str(&comparison_table(input.comparison));
    html.push_str("<h2>Metrics per planner and map</h2>\n<div class=\"grid\">\n");
    for metric in AnyMetric::all() {
        let Some(plot) = box_plot(metric, input.reports, &planners) else {
            continue;
        };
        let note = match plot.left_out {
            0 => String::new(),
            n => format!(
                "<figcaption>{}: {n} value{} left out of this plot (beyond ±{PLOT_LIMIT:e} or not finite)</figcaption>",
                metric.name(),
                if n == 1 { "" } else { "s" }
            ),
        };
        html.push_str(&format!(
            "<figure>{}{note}</figure>\n",
            plot.svg.unwrap_or_default()
        ));
    }
    html.push_str("</div>\n<h2>Trajectories</h2>\n");
    html.push_str(&trajectories(input, &planners, &index));
    html.push_str("</body></html>\n");
    html
}

const STYLE: &str = "body{font-family:sans-serif;margin:24px;color:#222;background:#fff}\
table{border-collapse:collapse;margin:8px 0 24px}\
td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}\
th:first-child,td:first-child{text-align:left}\
table.comparison td:nth-child(2){text-align:left}\
tr.significant td{background:#fff3c4;font-weight:bold}\
.grid{display:flex;flex-wrap:wrap;gap:12px}\
figure{margin:0}figcaption{font-size:13px;color:#555}\
p.note{background:#fff3c4;padding:4px 8px}\
.swatch{display:inline-block;width:12px;height:12px;margin:0 4px 0 10px;vertical-align:middle}";

fn legend(planners: &[&str]) -> String {
    let mut s = String::from(": ");
    for (k, p) in planners.iter().enumerate() {
        let _ = write!(
            s,
            "<span class=\"swatch\" style=\"background:{}\"></span>{}",
            hex(k),
            esc(p)
        );
    }
    s
}

fn planner_table(stats: &FleetStats, planners: &[&str]) -> String {
    let mut s = String::from("<h2>Per planner</h2>\n<table><tr><th>planner</th>");
    for p in planners {
        let _ = write!(s, "<th>{}</th>", esc(p));
    }
    s.push_str("</tr>\n");
    let row =
        |s: &mut String, name: &str, cell: &dyn Fn(&fleet_proto::stats::PlannerStats) -> String| {
            let _ = write!(s, "<tr><td>{}</td>", esc(name));
            for p in planners {
                let c = stats.planner(p).map(cell).unwrap_or_default();
                let _ = write!(s, "<td>{}</td>", esc(&c));
            }
            s.push_str("</tr>\n");
        };
    row(&mut s, "runs", &|p| p.runs.to_string());
    row(&mut s, "robots", &|p| p.robots.to_string());
    row(&mut s, "reached / collided / timeout / aborted", &|p| {
        format!(
            "{} / {} / {} / {}",
            p.outcomes.reached, p.outcomes.collided, p.outcomes.timeout, p.outcomes.aborted
        )
    });
    row(
        &mut s,
        "success [95% Wilson CI]",
        &|p| match (p.success_rate, p.success_rate_ci95) {
            (Some(r), Some([lo, hi])) => {
                format!("{:.0}% [{:.0}, {:.0}]", r * 100.0, lo * 100.0, hi * 100.0)
            }
            _ => "–".into(),
        },
    );
    for m in Metric::ALL {
        row(&mut s, &format!("{} [{}]", m.name(), m.unit()), &|p| {
            let sum = p.metrics.get(m);
            match (sum.mean, sum.std) {
                (Some(mean), Some(sd)) => format!("{} ± {}", num(Some(mean)), num(Some(sd))),
                (mean, _) => num(mean),
            }
        });
    }
    s.push_str("</table>\n");
    s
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

fn success_chart(stats: &FleetStats, planners: &[&str]) -> String {
    let n = planners.len().max(1) as i32;
    svg_of((140 + 90 * n as u32, 300), |root| {
        let mut chart = ChartBuilder::on(&root)
            .margin(12)
            .caption("success rate, Wilson 95% interval", ("sans-serif", 16))
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d((0..n - 1).into_segmented(), 0.0f64..1.0)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .y_desc("reached / runs")
            .x_label_formatter(&|v| segment_label(planners, v))
            .draw()
            .map_err(|e| e.to_string())?;
        for (k, p) in planners.iter().enumerate() {
            let Some(ps) = stats.planner(p) else { continue };
            let (Some(rate), Some([lo, hi])) = (ps.success_rate, ps.success_rate_ci95) else {
                continue;
            };
            let i = k as i32;
            let c = colour(k);
            chart
                .draw_series([Rectangle::new(
                    [
                        (SegmentValue::Exact(i), 0.0),
                        (SegmentValue::Exact(i + 1), rate),
                    ],
                    c.mix(0.35).filled(),
                )])
                .map_err(|e| e.to_string())?;
            let mid = SegmentValue::CenterOf(i);
            chart
                .draw_series([PathElement::new(
                    vec![(mid.clone(), lo), (mid.clone(), hi)],
                    c.stroke_width(3),
                )])
                .map_err(|e| e.to_string())?;
            chart
                .draw_series([Circle::new((mid, rate), 5, c.filled())])
                .map_err(|e| e.to_string())?;
        }
        Ok(())
    })
    .unwrap_or_default()
}

/// The largest magnitude a box plot draws. The plots draw in `f32` (plotters' boxes), whose
/// range ends near 3.4e38, and their axes' ticks need a range that `f32` resolves: a value
/// beyond this is left out of the plot and counted, never drawn (1e39 as an `f32` is
/// infinite, and the axis code would not end).
pub const PLOT_LIMIT: f64 = 1e12;

/// A box plot, and how many defined values it left out.
struct BoxPlot {
    /// The SVG; `None` when nothing was left to draw, or the chart failed.
    svg: Option<String>,
    /// Values beyond ±[`PLOT_LIMIT`] or not finite.
    left_out: usize,
}

/// Box plots of one metric: per map, one box per planner; `None` when no run defines it.
fn box_plot(metric: AnyMetric, reports: &[RunReport], planners: &[&str]) -> Option<BoxPlot> {
    let mut values: BTreeMap<(&str, &str), Vec<f64>> = BTreeMap::new();
    let mut left_out = 0;
    for r in reports {
        let Some(v) = metric.get(&r.metrics, &r.extra_metrics) else {
            continue;
        };
        if !(v.is_finite() && v.abs() <= PLOT_LIMIT) {
            left_out += 1;
            continue;
        }
        values
            .entry((r.map.as_deref().unwrap_or("unknown"), r.planner.as_str()))
            .or_default()
            .push(v);
    }
    if values.is_empty() {
        return (left_out > 0).then_some(BoxPlot {
            svg: None,
            left_out,
        });
    }
    let maps: Vec<&str> = values
        .keys()
        .map(|k| k.0)
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let (lo, hi) = values
        .values()
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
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
    let width = (120 + maps.len() as u32 * (30 + 26 * planners.len() as u32)).clamp(360, 1100);
    let box_w = 18u32;
    let svg = svg_of((width, 300), |root| {
        let mut chart = ChartBuilder::on(&root)
            .margin(12)
            .caption(
                format!("{} [{}]", metric.name(), metric.unit()),
                ("sans-serif", 16),
            )
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d((0..n - 1).into_segmented(), y0..y1)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_label_formatter(&|v| segment_label(&maps, v))
            .draw()
            .map_err(|e| e.to_string())?;
        for (mi, map) in maps.iter().enumerate() {
            let here: Vec<(usize, &Vec<f64>)> = planners
                .iter()
                .enumerate()
                .filter_map(|(k, p)| values.get(&(*map, *p)).map(|v| (k, v)))
                .collect();
            let count = here.len() as f64;
            for (j, (k, v)) in here.iter().enumerate() {
                let offset = (j as f64 - (count - 1.0) / 2.0) * (box_w as f64 + 6.0);
                let q = Quartiles::new(v);
                chart
                    .draw_series(
                        [Boxplot::new_vertical(SegmentValue::CenterOf(mi as i32), &q)
                            .width(box_w)
                            .whisker_width(0.6)
                            .offset(offset)
                            .style(colour(*k).stroke_width(2))],
                    )
                    .map_err(|e| e.to_string())?;
            }
        }
        Ok(())
    });
    Some(BoxPlot { svg, left_out })
}

fn comparison_table(c: &Comparison) -> String {
    let mut s = format!(
        "<h2>Paired comparison with {}</h2>\n<p>Runs paired on task and seed ({} of {} runs have a task). \
         Δ = planner − baseline: median with a bootstrap 95% interval (seed {}); p: Wilcoxon signed-rank \
         (success: McNemar's exact test); Holm's correction over {} tests; highlighted rows: corrected p below {ALPHA}.</p>\n",
        esc(c.baseline.as_deref().unwrap_or("–")),
        c.runs_with_task,
        c.runs,
        c.seed,
        c.tests
    );
    s.push_str("<table class=\"comparison\"><tr><th>planner</th><th>metric</th><th>pairs</th><th>median Δ</th><th>95% CI</th><th>p</th><th>Holm p</th><th>rank-biserial</th><th>better</th></tr>\n");
    let pv = |p: Option<f64>| p.map_or_else(|| "–".into(), format::p_value);
    for m in &c.metrics {
        let sig = m.holm_p.is_some_and(|p| p < ALPHA);
        let better = match m.better {
            Some(Better::Planner) => m.planner.clone(),
            Some(Better::Baseline) => c.baseline.clone().unwrap_or_default(),
            None => "–".into(),
        };
        let _ = writeln!(
            s,
            "<tr{}><td>{}</td><td>{} [{}] ({})</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            if sig { " class=\"significant\"" } else { "" },
            esc(&m.planner),
            esc(&m.metric),
            esc(&m.unit),
            if m.lower_is_better { "lower is better" } else { "higher is better" },
            m.pairs,
            num(m.median_difference),
            m.median_difference_ci95.map_or("–".into(), |[a, b]| format!("[{}, {}]", num(Some(a)), num(Some(b)))),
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
            "<tr{}><td>{}</td><td>success rate</td><td>{}</td><td>{} vs {}</td><td>{} / {} discordant</td><td>{}</td><td>{}</td><td>–</td><td>{}</td></tr>",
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
    s.push_str("</table>\n");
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
            let v = grid.data[(j * g.width + i) as usize];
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

/// Per map: the map (if its grid is known) and every archived run's trajectory on it.
fn trajectories(input: &ReportInput, planners: &[&str], index: &dyn Fn(&str) -> usize) -> String {
    let mut by_run: BTreeMap<(&str, &str), Vec<&LiveRecord>> = BTreeMap::new();
    for r in input.records {
        by_run
            .entry((r.robot.as_str(), r.run_id.as_str()))
            .or_default()
            .push(r);
    }
    let mut by_map: BTreeMap<&str, Vec<(&RunReport, Vec<&LiveRecord>)>> = BTreeMap::new();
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
        records.retain(|r| r.record.x.is_finite() && r.record.y.is_finite());
        if records.is_empty() {
            continue;
        }
        by_map
            .entry(report.map.as_deref().unwrap_or("unknown"))
            .or_default()
            .push((report, records));
    }
    if by_map.is_empty() {
        return "<p>No archived live records: no trajectory to draw.</p>\n".into();
    }
    let mut s = String::new();
    for (map, runs) in by_map {
        let grid = input.maps.get(map);
        // The extent drawn: the map's, or the runs' with a margin.
        let (mut x0, mut y0, mut x1, mut y1) = (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        );
        for (_, recs) in &runs {
            for r in recs {
                x0 = x0.min(r.record.x);
                x1 = x1.max(r.record.x);
                y0 = y0.min(r.record.y);
                y1 = y1.max(r.record.y);
            }
        }
        let mut image = String::new();
        if let Some(grid) = grid {
            let g = &grid.geometry;
            // Only maps without rotation are drawn under the runs (the MRPB maps have none).
            if g.origin.rotation.angle().abs() < 1e-9 {
                let (ox, oy) = (g.origin.translation.x, g.origin.translation.y);
                x0 = ox;
                y0 = oy;
                x1 = ox + g.width as f64 * g.resolution;
                y1 = oy + g.height as f64 * g.resolution;
                let step = g.width.max(g.height).div_ceil(MAP_PIXELS * 2).max(1);
                if let Some(png) = grid_png(grid, step) {
                    image = format!(
                        "<image x=\"{x0}\" y=\"{}\" width=\"{}\" height=\"{}\" preserveAspectRatio=\"none\" style=\"image-rendering:pixelated\" href=\"data:image/png;base64,{}\"/>",
                        -y1,
                        x1 - x0,
                        y1 - y0,
                        base64(&png)
                    );
                }
            }
        }
        if !(x0.is_finite() && y0.is_finite()) {
            continue;
        }
        let margin = if image.is_empty() {
            ((x1 - x0).max(y1 - y0) * 0.05).max(0.5)
        } else {
            0.0
        };
        let (vx, vy, vw, vh) = (
            x0 - margin,
            -y1 - margin,
            (x1 - x0) + 2.0 * margin,
            (y1 - y0) + 2.0 * margin,
        );
        let px_w = MAP_PIXELS as f64;
        let px_h = (px_w * vh / vw.max(1e-9)).clamp(120.0, 1400.0);
        let stroke = vw.max(vh) / 400.0;
        let _ = write!(
            s,
            "<figure><figcaption>{} — {} runs{}</figcaption>\n<svg class=\"map\" xmlns=\"http://www.w3.org/2000/svg\" width=\"{px_w:.0}\" height=\"{px_h:.0}\" viewBox=\"{vx} {vy} {vw} {vh}\">\n<rect x=\"{vx}\" y=\"{vy}\" width=\"{vw}\" height=\"{vh}\" fill=\"#f4f4f4\"/>\n{image}\n",
            esc(map),
            runs.len(),
            if grid.is_none() { " (map image not available)" } else { "" },
        );
        for (report, recs) in &runs {
            let k = index(&report.planner);
            let points: String = recs
                .iter()
                .map(|r| format!("{:.3},{:.3}", r.record.x, -r.record.y))
                .collect::<Vec<_>>()
                .join(" ");
            let _ = writeln!(
                s,
                "<polyline class=\"trajectory\" data-run=\"{}/{}\" data-planner=\"{}\" points=\"{points}\" fill=\"none\" stroke=\"{}\" stroke-width=\"{stroke:.4}\" stroke-opacity=\"0.85\" stroke-linejoin=\"round\"/>",
                esc(&report.robot),
                esc(&report.run_id),
                esc(&report.planner),
                hex(k),
            );
            // Stretches within d_safe: consecutive records with d <= d_safe.
            let mut stretch: Vec<String> = Vec::new();
            let flush = |stretch: &mut Vec<String>, s: &mut String| {
                if stretch.len() >= 2 {
                    let _ = writeln!(
                        s,
                        "<polyline class=\"danger\" points=\"{}\" fill=\"none\" stroke=\"{DANGER}\" stroke-width=\"{:.4}\" stroke-opacity=\"0.9\" stroke-linecap=\"round\"/>",
                        stretch.join(" "),
                        stroke * 3.0
                    );
                } else if stretch.len() == 1 {
                    let _ = writeln!(
                        s,
                        "<circle class=\"danger\" cx=\"{}\" r=\"{:.4}\" fill=\"{DANGER}\"/>",
                        stretch[0].replacen(',', "\" cy=\"", 1),
                        stroke * 2.0
                    );
                }
                stretch.clear();
            };
            for r in recs {
                if r.record.d.is_some_and(|d| d <= report.d_safe) {
                    stretch.push(format!("{:.3},{:.3}", r.record.x, -r.record.y));
                } else {
                    flush(&mut stretch, &mut s);
                }
            }
            flush(&mut stretch, &mut s);
            // Start and end marks.
            if let (Some(a), Some(b)) = (recs.first(), recs.last()) {
                let _ = writeln!(
                    s,
                    "<circle cx=\"{:.3}\" cy=\"{:.3}\" r=\"{:.4}\" fill=\"{}\"/><circle cx=\"{:.3}\" cy=\"{:.3}\" r=\"{:.4}\" fill=\"none\" stroke=\"{}\" stroke-width=\"{:.4}\"/>",
                    a.record.x, -a.record.y, stroke * 2.5, hex(k),
                    b.record.x, -b.record.y, stroke * 3.0, hex(k), stroke,
                );
            }
        }
        s.push_str("</svg>\n");
        let _ = writeln!(
            s,
            "<p>{}; red: records within d_safe of an obstacle; filled dot: start, ring: end.</p></figure>",
            legend(planners).trim_start_matches(": ")
        );
    }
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
}
