//! A comparison's verdict in words: per planner against the baseline, the metrics where it is
//! better or worse at the answer's level (with the effect in the metric's unit, the relative
//! change and the corrected p-value), "no difference shown" where there is none, and where the
//! pairs are too few for any test of a family to reach the level, how many would be needed.
//! What the terminal prints first and the HTML report opens with. Sans-IO: a [`Comparison`]
//! in, plain values out.

use fleet_edge::format::{fitting, visible};
use fleet_proto::compare::{Better, Comparison, Family, MetricComparison, ALPHA};
use fleet_proto::stats::RunsRead;

/// One metric on which a planner differs from the baseline at the answer's level.
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    pub metric: String,
    /// `median Δ -1.20 s (-8%), p 0.0039`: the effect as people read it.
    pub effect: String,
}

/// What one planner's comparison with the baseline says.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannerVerdict {
    pub planner: String,
    /// Metrics (and the success rate) where it is better, then where it is worse.
    pub better: Vec<Finding>,
    pub worse: Vec<Finding>,
    /// Metrics (and the success rate) compared with no difference shown.
    pub no_difference: Vec<String>,
    /// The most pairs any of its metrics had.
    pub pairs: u64,
}

/// The verdict of a comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    pub baseline: Option<String>,
    /// How the p-values were corrected, in words.
    pub family: String,
    /// Which runs the metrics were read on, in words.
    pub read_on: String,
    pub planners: Vec<PlannerVerdict>,
    /// Families whose pairs are too few for any test to reach the level, each in words.
    pub too_few: Vec<String>,
}

impl Verdict {
    /// The verdict of `c`.
    pub fn of(c: &Comparison) -> Verdict {
        let mut planners: Vec<PlannerVerdict> = Vec::new();
        let entry = |planners: &mut Vec<PlannerVerdict>, name: &str| -> usize {
            if let Some(k) = planners.iter().position(|p| p.planner == name) {
                return k;
            }
            planners.push(PlannerVerdict {
                planner: name.to_owned(),
                better: Vec::new(),
                worse: Vec::new(),
                no_difference: Vec::new(),
                pairs: 0,
            });
            planners.len() - 1
        };
        for m in &c.metrics {
            let k = entry(&mut planners, &m.planner);
            let p = &mut planners[k];
            p.pairs = p.pairs.max(m.pairs);
            match m.better {
                Some(b) => {
                    let finding = Finding {
                        metric: m.metric.clone(),
                        effect: effect(m),
                    };
                    if b == Better::Planner {
                        p.better.push(finding);
                    } else {
                        p.worse.push(finding);
                    }
                }
                None if m.pairs > 0 => p.no_difference.push(m.metric.clone()),
                None => {}
            }
        }
        for s in &c.success {
            let k = entry(&mut planners, &s.planner);
            let p = &mut planners[k];
            p.pairs = p.pairs.max(s.pairs);
            let rate = |r: Option<f64>| r.map_or("-".to_owned(), |r| format!("{:.0}%", r * 100.0));
            let finding = || Finding {
                metric: "success rate".to_owned(),
                effect: format!(
                    "{} vs {}, p {}",
                    rate(s.planner_success_rate),
                    rate(s.baseline_success_rate),
                    fleet_edge::format::p_value(s.holm_p)
                ),
            };
            match s.better {
                Some(Better::Planner) => p.better.push(finding()),
                Some(Better::Baseline) => p.worse.push(finding()),
                None if s.pairs > 0 => p.no_difference.push("success rate".to_owned()),
                None => {}
            }
        }
        Verdict {
            baseline: c.baseline.clone(),
            family: family_words(c),
            read_on: match c.filters.runs {
                RunsRead::ByMetric => {
                    "efficiency and smoothness on pairs where both runs reached their goal"
                        .to_owned()
                }
                RunsRead::All => "every metric on every pair".to_owned(),
            },
            planners,
            too_few: too_few(c),
        }
    }

    /// Whether any planner differs from the baseline on anything.
    pub fn any_difference(&self) -> bool {
        self.planners
            .iter()
            .any(|p| !p.better.is_empty() || !p.worse.is_empty())
    }

    /// The verdict as lines for a terminal, each at most `width` characters (names escaped).
    pub fn lines(&self, width: usize) -> Vec<String> {
        let mut out = Vec::new();
        let Some(baseline) = &self.baseline else {
            out.push("Verdict: no runs to compare.".to_owned());
            return out;
        };
        wrap(
            &mut out,
            &format!(
                "Verdict against the baseline {} ({}, p < {ALPHA}; {}):",
                visible(baseline),
                self.family,
                self.read_on
            ),
            "",
            width,
        );
        if self.planners.is_empty() {
            out.push("  no planner paired with the baseline.".to_owned());
        }
        for p in &self.planners {
            out.push(format!("  {} ({} pairs):", visible(&p.planner), p.pairs));
            let list = |f: &[Finding]| {
                f.iter()
                    .map(|f| format!("{} {}", f.metric, f.effect))
                    .collect::<Vec<_>>()
                    .join("; ")
            };
            if !p.better.is_empty() {
                wrap(
                    &mut out,
                    &format!("    better: {}", list(&p.better)),
                    "      ",
                    width,
                );
            }
            if !p.worse.is_empty() {
                wrap(
                    &mut out,
                    &format!("    worse: {}", list(&p.worse)),
                    "      ",
                    width,
                );
            }
            if p.better.is_empty() && p.worse.is_empty() {
                out.push(format!("    no difference shown ({} pairs)", p.pairs));
            } else if !p.no_difference.is_empty() {
                wrap(
                    &mut out,
                    &format!("    no difference shown: {}", p.no_difference.join(", ")),
                    "      ",
                    width,
                );
            }
        }
        for line in &self.too_few {
            wrap(&mut out, &format!("  {line}"), "      ", width);
        }
        out
    }
}

/// `-1.20 s (-8%, p 0.0039)`: the median difference in the unit that fits it, its change
/// against the baseline's median and the corrected p-value.
fn effect(m: &MetricComparison) -> String {
    use fleet_edge::format::{p_value, relative};
    let unit = fitting(&m.unit, m.median_difference.unwrap_or(0.0));
    let mut s = match m.median_difference {
        Some(d) => format!("{}{}", unit.short(d), unit.suffix()),
        None => "-".to_owned(),
    };
    let mut inside = Vec::new();
    if let Some(r) = m.relative_change {
        inside.push(relative(r));
    }
    if let Some(p) = m.holm_p {
        inside.push(format!("p {}", p_value(p)));
    }
    if !inside.is_empty() {
        s.push_str(&format!(" ({})", inside.join(", ")));
    }
    s
}

/// The family of the correction, in words: what every output says it corrected over.
pub fn family_words(c: &Comparison) -> String {
    match c.family {
        Family::Metric => "Holm within each metric".to_owned(),
        Family::All => format!("Holm over all {} tests", c.tests),
        Family::Bh => "Benjamini-Hochberg within each metric".to_owned(),
    }
}

/// One line per metric (and for the success rate) whose rows all have fewer pairs than any
/// test of their family needs to reach the level: how many pairs would be needed.
fn too_few(c: &Comparison) -> Vec<String> {
    let mut out = Vec::new();
    let mut metrics: Vec<&str> = Vec::new();
    for m in &c.metrics {
        if !metrics.contains(&m.metric.as_str()) {
            metrics.push(&m.metric);
        }
    }
    for name in metrics {
        // Rows without a test (every difference zero) show no difference, whatever the pairs.
        let rows: Vec<&MetricComparison> = c
            .metrics
            .iter()
            .filter(|m| m.metric == name && m.wilcoxon_p.is_some())
            .collect();
        if rows.is_empty() {
            continue;
        }
        let needed = rows.iter().filter_map(|m| m.pairs_needed).max();
        if let Some(needed) = needed.filter(|_| rows.iter().all(|m| m.pairs_needed.is_some())) {
            let tests = rows.iter().map(|m| m.family_tests).max().unwrap_or(0);
            out.push(format!(
                "too few pairs: {name}: too few pairs differ for any test of {tests} to reach \
                 p < {ALPHA}; about {needed} differing pairs would be needed"
            ));
        }
    }
    let discordant =
        |s: &&fleet_proto::compare::SuccessComparison| s.planner_only + s.baseline_only > 0;
    if c.success.iter().any(|s| discordant(&s))
        && c.success
            .iter()
            .filter(discordant)
            .all(|s| s.pairs_needed.is_some())
    {
        let needed = c
            .success
            .iter()
            .filter_map(|s| s.pairs_needed)
            .max()
            .unwrap_or(0);
        let have = c
            .success
            .iter()
            .map(|s| s.planner_only + s.baseline_only)
            .max()
            .unwrap_or(0);
        out.push(format!(
            "too few pairs: success rate: {have} pairs where only one side reached its goal \
             cannot reach p < {ALPHA}; about {needed} such pairs would be needed"
        ));
    }
    out
}

/// `text` cut at spaces into lines of at most `width` characters, the later ones after
/// `indent`; a word longer than a line stays whole.
fn wrap(out: &mut Vec<String>, text: &str, indent: &str, width: usize) {
    let lead = &text[..text.len() - text.trim_start().len()];
    let mut line = lead.to_owned();
    let mut empty = true;
    for word in text.split_whitespace() {
        if !empty && line.chars().count() + 1 + word.chars().count() > width {
            out.push(std::mem::replace(&mut line, indent.to_owned()));
            empty = true;
        }
        if !empty {
            line.push(' ');
        }
        line.push_str(word);
        empty = false;
    }
    if !empty {
        out.push(line);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fleet_core::stats::compare::compare;
    use fleet_proto::compare::CompareQuery;
    use fleet_proto::metrics::Metrics;
    use fleet_proto::report::{Outcome, RunReport};

    /// dwa and rpp on 12 tasks with one seed each: rpp 2 s faster on every task (9 pairs
    /// where both reached), and a path equally smooth; dwa collided on 3 tasks.
    fn runs(planners: &[(&str, f64)], tasks: u64, collided: u64) -> Vec<RunReport> {
        let mut out = Vec::new();
        for k in 0..tasks {
            for &(planner, dt) in planners {
                let collided = planner == "dwa" && k < collided;
                out.push(
                    RunReport::builder("bot", format!("{planner}-{k}"), planner)
                        .map("office02")
                        .task(format!("office02/{k}"))
                        .seed(1)
                        .outcome(if collided {
                            Outcome::Collided
                        } else {
                            Outcome::Reached
                        })
                        .times(0.0, 20.0)
                        .metrics(Metrics {
                            travel_time: Some(20.0 + k as f64 + dt),
                            path_smoothness: Some(0.01 * (k % 3) as f64),
                            ..Metrics::default()
                        })
                        .build(),
                );
            }
        }
        out
    }

    #[test]
    fn a_difference_is_said_with_its_effect_and_none_where_there_is_none() {
        let reports = runs(&[("dwa", 0.0), ("rpp", -2.0)], 12, 3);
        let c = compare(
            &CompareQuery {
                baseline: Some("dwa".into()),
                ..CompareQuery::default()
            },
            &reports,
        );
        let v = Verdict::of(&c);
        assert!(v.any_difference());
        let rpp = &v.planners[0];
        assert_eq!(rpp.planner, "rpp");
        // Travel time on the 9 pairs where both reached: Δ = -2 s on each. The nine equal
        // |Δ| tie, so Wilcoxon's normal approximation: W+ = 0 against a mean of 22.5 and a
        // variance of 9·10·19/24 − (9³ − 9)/48 = 56.25, z = −3, p = 2 Φ(−3) = 0.0027; Holm
        // within the metric over one test leaves it. Relative to dwa's median of 27 s:
        // -2 / 27 = -7.4%.
        assert_eq!(rpp.better[0].metric, "travel_time");
        assert_eq!(rpp.better[0].effect, "-2.00 s (-7%, p 0.0027)");
        // Path smoothness is the same on every pair: no difference.
        assert!(rpp.better.iter().all(|f| f.metric != "path_smoothness"));
        assert!(rpp.no_difference.contains(&"path_smoothness".to_owned()));
        let lines = v.lines(100);
        assert!(lines[0].starts_with("Verdict against the baseline dwa (Holm within each metric"));
        assert!(lines.iter().all(|l| l.chars().count() <= 100), "{lines:#?}");
        assert!(lines
            .iter()
            .any(|l| l.contains("better: travel_time -2.00 s (-7%, p 0.0027)")));
        assert!(lines.iter().any(|l| l == "  rpp (12 pairs):"), "{lines:#?}");
    }

    #[test]
    fn too_few_pairs_are_said_with_how_many_would_be_needed() {
        // Three tasks: at most 3 pairs, and 2/2^3 = 0.25 can never reach 0.05: 6 pairs would
        // (2/2^6 = 0.031).
        let reports = runs(&[("dwa", 0.0), ("rpp", -2.0)], 3, 0);
        let c = compare(&CompareQuery::default(), &reports);
        let v = Verdict::of(&c);
        let lines = v.lines(100);
        let text = lines.join(" ");
        assert!(
            text.contains(
                "too few pairs: travel_time: too few pairs differ for any test of 1 to reach \
                 p < 0.05; about 6       differing pairs would be needed"
            ),
            "{lines:#?}"
        );
        assert!(
            lines
                .iter()
                .any(|l| l.contains("no difference shown (3 pairs)")),
            "{lines:#?}"
        );
    }

    #[test]
    fn lines_wrap_within_the_width() {
        let mut out = Vec::new();
        wrap(&mut out, &"word ".repeat(40), "    ", 30);
        assert!(out.len() > 3);
        assert!(out.iter().all(|l| l.chars().count() <= 30), "{out:#?}");
        assert!(out[1].starts_with("    word"));
    }
}
