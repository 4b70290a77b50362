//! The outcome table: every planner on every MRPB task of the chosen maps, without people
//! and with people, in simulated time (no network), as `fleet-sim table` prints it.
//!
//! Each episode is a robot as nav2 shows it ([`EpisodeConfig::nav2`]) seeded from the
//! table's seed, the map and the task, so that one command and a seed give the same table
//! on any machine: episodes do not depend on the wall clock (no compute time is measured)
//! nor on the number of worker threads.
//!
//! ```no_run
//! use fleet_sim::table::{outcome_table, TableOptions};
//!
//! let options = TableOptions { maps: vec!["room02".into()], ..TableOptions::default() };
//! let table = outcome_table(&options)?;
//! println!("{}", table.markdown());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::episode::{Episode, EpisodeConfig, EpisodeEnd, EpisodeError};
use crate::maps::{MapLoadError, SimMap};
use crate::planners::PlannerKind;
use crate::robot::RobotLimits;
use crate::scenario::{mrpb_tasks_for, ScenarioError, TaskPlanner};

/// What the table covers.
#[derive(Debug, Clone)]
pub struct TableOptions {
    /// The maps (MRPB names).
    pub maps: Vec<String>,
    /// The planners.
    pub planners: Vec<PlannerKind>,
    /// People in the second half of the table (the first has none).
    pub people: usize,
    /// Seed of the people, the drift and the noise.
    pub seed: u64,
    /// Worker threads.
    pub workers: usize,
}

impl Default for TableOptions {
    fn default() -> TableOptions {
        TableOptions {
            maps: crate::maps::builtin_names().map(str::to_owned).collect(),
            planners: PlannerKind::ALL.to_vec(),
            people: 4,
            seed: 1,
            workers: 2,
        }
    }
}

/// Why the table could not be made.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error(transparent)]
    Map(#[from] MapLoadError),
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Episode(#[from] EpisodeError),
}

/// Outcome counts of one cell of the table.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    pub reached: usize,
    pub collided: usize,
    pub timeout: usize,
}

impl Counts {
    fn add(&mut self, end: EpisodeEnd) {
        match end {
            EpisodeEnd::Reached => self.reached += 1,
            EpisodeEnd::Collided => self.collided += 1,
            EpisodeEnd::Timeout => self.timeout += 1,
        }
    }

    /// Runs counted.
    pub fn total(&self) -> usize {
        self.reached + self.collided + self.timeout
    }
}

/// One episode of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub planner: &'static str,
    pub map: String,
    pub task: String,
    pub people: usize,
    pub outcome: EpisodeEnd,
    /// Simulated time at the end, s.
    pub time: f64,
}

/// The table: every episode, and their counts per (planner, map, people).
#[derive(Debug, Clone, PartialEq)]
pub struct OutcomeTable {
    pub options_people: usize,
    pub maps: Vec<String>,
    pub planners: Vec<&'static str>,
    pub rows: Vec<Row>,
    pub counts: BTreeMap<(&'static str, String, usize), Counts>,
}

/// Runs the table's episodes (see the module docs).
pub fn outcome_table(options: &TableOptions) -> Result<OutcomeTable, TableError> {
    outcome_table_with(options, &|_| {})
}

/// [`outcome_table`], telling `done` of each episode as it ends (from the worker threads).
pub fn outcome_table_with(
    options: &TableOptions,
    done: &(dyn Fn(&Row) + Sync),
) -> Result<OutcomeTable, TableError> {
    let limits = RobotLimits::default();
    struct Job {
        map: Arc<SimMap>,
        task: crate::scenario::PreparedTask,
        planner: PlannerKind,
        people: usize,
        seed: u64,
    }
    let mut jobs = Vec::new();
    for (m, name) in options.maps.iter().enumerate() {
        let map = Arc::new(SimMap::builtin(name)?);
        let mut planner = TaskPlanner::new(&map, limits)?;
        // A map without MRPB tasks (`empty_world`) has no row.
        let Ok(tasks) = mrpb_tasks_for(name) else {
            continue;
        };
        for (k, task) in tasks.iter().enumerate() {
            let Ok(task) = planner.prepare(task) else {
                continue;
            };
            for &people in &[0, options.people] {
                for &kind in &options.planners {
                    jobs.push(Job {
                        map: map.clone(),
                        task: task.clone(),
                        planner: kind,
                        people,
                        seed: options
                            .seed
                            .wrapping_mul(1_000_003)
                            .wrapping_add((m * 100 + k) as u64),
                    });
                }
            }
            if options.people == 0 {
                // Without people the two halves are the same episodes.
                jobs.truncate(jobs.len() - options.planners.len());
            }
        }
    }
    let run = |job: &Job| -> Result<Row, TableError> {
        let mut config = EpisodeConfig::nav2(job.people);
        config.noise.seed = job.seed;
        let mut episode =
            Episode::with_planner(job.map.clone(), &job.task, job.planner, limits, config)?;
        let summary = episode.run();
        Ok(Row {
            planner: job.planner.name(),
            map: job.map.name().to_owned(),
            task: job.task.task.test.clone(),
            people: job.people,
            outcome: summary.outcome.unwrap_or(EpisodeEnd::Timeout),
            time: summary.time,
        })
    };
    let workers = options.workers.max(1);
    // Each worker takes the next episode not yet taken.
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<std::sync::Mutex<Option<Result<Row, TableError>>>> = (0..jobs.len())
        .map(|_| std::sync::Mutex::new(None))
        .collect();
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| loop {
                let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(job) = jobs.get(k) else { break };
                let row = run(job);
                if let Ok(r) = &row {
                    done(r);
                }
                if let Ok(mut slot) = results[k].lock() {
                    *slot = Some(row);
                }
            });
        }
    });
    let results: Vec<Option<Result<Row, TableError>>> = results
        .into_iter()
        .map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner()))
        .collect();
    let mut rows = Vec::with_capacity(jobs.len());
    for r in results.into_iter().flatten() {
        rows.push(r?);
    }
    let mut counts: BTreeMap<(&'static str, String, usize), Counts> = BTreeMap::new();
    for r in &rows {
        counts
            .entry((r.planner, r.map.clone(), r.people))
            .or_default()
            .add(r.outcome);
    }
    Ok(OutcomeTable {
        options_people: options.people,
        maps: options.maps.clone(),
        planners: options.planners.iter().map(|p| p.name()).collect(),
        rows,
        counts,
    })
}

impl OutcomeTable {
    /// The table in Markdown: one row per map, for each planner `reached/runs` without
    /// people and with people (and collisions, `c`, and timeouts, `t`, when there are any).
    pub fn markdown(&self) -> String {
        let mut out = String::new();
        let halves: Vec<usize> = if self.options_people == 0 {
            vec![0]
        } else {
            vec![0, self.options_people]
        };
        out.push_str("| map |");
        for p in &self.planners {
            for &n in &halves {
                out.push_str(&format!(" {p} ({n} people) |"));
            }
        }
        out.push_str("\n|---|");
        out.push_str(&"---|".repeat(self.planners.len() * halves.len()));
        out.push('\n');
        let cell = |c: Option<&Counts>| match c {
            None => "-".to_owned(),
            Some(c) => {
                let mut s = format!("{}/{}", c.reached, c.total());
                if c.collided > 0 {
                    s.push_str(&format!(" {}c", c.collided));
                }
                if c.timeout > 0 {
                    s.push_str(&format!(" {}t", c.timeout));
                }
                s
            }
        };
        let mut totals: BTreeMap<(&str, usize), Counts> = BTreeMap::new();
        for m in &self.maps {
            if !self.rows.iter().any(|r| &r.map == m) {
                continue;
            }
            out.push_str(&format!("| {m} |"));
            for &p in &self.planners {
                for &n in &halves {
                    let c = self.counts.get(&(p, m.clone(), n));
                    if let Some(c) = c {
                        let t = totals.entry((p, n)).or_default();
                        t.reached += c.reached;
                        t.collided += c.collided;
                        t.timeout += c.timeout;
                    }
                    out.push_str(&format!(" {} |", cell(c)));
                }
            }
            out.push('\n');
        }
        out.push_str("| **total** |");
        for &p in &self.planners {
            for &n in &halves {
                out.push_str(&format!(" {} |", cell(totals.get(&(p, n)))));
            }
        }
        out.push('\n');
        out
    }
}
