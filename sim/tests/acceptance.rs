//! Acceptance of the planners on the real MRPB maps: every planner must reach the goal
//! without collision, within the task's timeout, on at least two thirds of the MRPB tasks of
//! `office02`, `room02` and `maze` (three tasks each). The outcome table is printed (run with
//! `--nocapture` to see it) and recorded in `sim/README.md`.

use std::collections::BTreeMap;
use std::sync::Arc;

use fleet_sim::episode::{Episode, EpisodeConfig, EpisodeEnd, EpisodeSummary};
use fleet_sim::maps::SimMap;
use fleet_sim::planners::PlannerKind;
use fleet_sim::robot::RobotLimits;
use fleet_sim::scenario::{mrpb_tasks_for, PreparedTask, TaskPlanner};

const MAPS: [&str; 3] = ["office02", "room02", "maze"];

/// One episode to run: map, prepared task, planner.
struct Job {
    map: Arc<SimMap>,
    task: PreparedTask,
    planner: PlannerKind,
}

fn run(job: &Job) -> EpisodeSummary {
    let limits = RobotLimits::default();
    let mut episode = Episode::with_planner(
        job.map.clone(),
        &job.task,
        job.planner,
        limits,
        EpisodeConfig::default(),
    )
    .expect("valid episode settings");
    episode.run()
}

#[test]
fn every_planner_reaches_two_thirds_of_the_mrpb_tasks() {
    let limits = RobotLimits::default();
    let mut jobs = Vec::new();
    for name in MAPS {
        let map = Arc::new(SimMap::builtin(name).expect("built-in map"));
        let mut planner = TaskPlanner::new(&map, limits).expect("valid limits");
        for task in mrpb_tasks_for(name).expect("MRPB tasks") {
            let task = planner
                .prepare(&task)
                .expect("the MRPB tasks are reachable");
            for kind in PlannerKind::ALL {
                jobs.push(Job {
                    map: map.clone(),
                    task: task.clone(),
                    planner: kind,
                });
            }
        }
    }
    // Two workers: the machine has two cores.
    let results: Vec<EpisodeSummary> = {
        let half = jobs.len().div_ceil(2);
        let (a, b) = jobs.split_at(half);
        std::thread::scope(|s| {
            let ha = s.spawn(|| a.iter().map(run).collect::<Vec<_>>());
            let hb = s.spawn(|| b.iter().map(run).collect::<Vec<_>>());
            let mut r = ha.join().expect("worker");
            r.extend(hb.join().expect("worker"));
            r
        })
    };

    // (planner, map) -> (reached, tasks)
    let mut table: BTreeMap<(&str, &str), (usize, usize)> = BTreeMap::new();
    println!("planner map task outcome sim_time/timeout distance/path min_clearance");
    for (job, r) in jobs.iter().zip(&results) {
        let outcome = r.outcome.expect("ran to the end");
        println!(
            "{} {} {} {} {:.1}/{:.0} s {:.1}/{:.1} m {:.3} m",
            job.planner,
            job.map.name(),
            job.task.task.test,
            outcome,
            r.time,
            job.task.timeout,
            r.distance,
            job.task.path.length(),
            r.min_clearance
        );
        let e = table
            .entry((
                job.planner.name(),
                MAPS.iter()
                    .find(|m| **m == job.map.name())
                    .copied()
                    .unwrap_or("?"),
            ))
            .or_default();
        e.0 += usize::from(outcome == EpisodeEnd::Reached);
        e.1 += 1;
    }
    println!();
    println!("| planner | {} | total |", MAPS.join(" | "));
    println!("|---|{}---|", "---|".repeat(MAPS.len()));
    let mut failures = Vec::new();
    for kind in PlannerKind::ALL {
        let mut row = format!("| {kind} |");
        let (mut reached, mut total) = (0, 0);
        for map in MAPS {
            let (r, t) = table.get(&(kind.name(), map)).copied().unwrap_or((0, 0));
            row.push_str(&format!(" {r}/{t} |"));
            reached += r;
            total += t;
        }
        row.push_str(&format!(" {reached}/{total} |"));
        println!("{row}");
        if 3 * reached < 2 * total {
            failures.push(format!("{kind} reached {reached} of {total} goals"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("; "));
}
