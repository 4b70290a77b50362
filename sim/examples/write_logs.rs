//! Writes MRPB-format run logs (`t x y theta v omega d c`, one planner call a line, as MRPB's
//! `move_base_benchmark` logs them) of simulated runs: one per planner on the first MRPB task
//! of `office02`. The repository's `examples/runs/` were made with it:
//!
//! ```sh
//! cargo run --release -p fleet-sim --example write_logs -- examples/runs
//! ```

use std::io::Write;
use std::sync::Arc;
use std::time::Instant;

use fleet_core::geometry::{yaw, Point2};
use fleet_sim::episode::{Episode, EpisodeConfig};
use fleet_sim::maps::SimMap;
use fleet_sim::planners::PlannerKind;
use fleet_sim::robot::RobotLimits;
use fleet_sim::scenario::{mrpb_tasks_for, TaskPlanner};

fn main() -> anyhow::Result<()> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "examples/runs".into());
    std::fs::create_dir_all(&out)?;
    let map = Arc::new(SimMap::builtin("office02")?);
    let limits = RobotLimits::default();
    let task = mrpb_tasks_for("office02")?.remove(0);
    let prepared = TaskPlanner::new(&map, limits)?.prepare(&task)?;
    for kind in [PlannerKind::Dwa, PlannerKind::Rpp, PlannerKind::Apf] {
        let mut episode = Episode::with_planner(
            map.clone(),
            &prepared,
            kind,
            limits,
            EpisodeConfig::default(),
        )?;
        let path = format!("{out}/office02_task{}_{}.log", task.test, kind.name());
        let mut file = std::io::BufWriter::new(std::fs::File::create(&path)?);
        let start = Instant::now();
        let mut clock = move || start.elapsed();
        while let Some(tick) = episode.step_timed(&mut clock) {
            let Some(control) = tick.control else {
                continue;
            };
            let o = tick.odometry;
            let (x, y, theta) = (o.pose.translation.x, o.pose.translation.y, yaw(&o.pose));
            let d = map
                .field()
                .sample(Point2::new(x, y))
                .unwrap_or(f64::INFINITY);
            let c = control.compute_time.unwrap_or(0.0);
            writeln!(
                file,
                "{:.3} {:.4} {:.4} {:.4} {:.4} {:.4} {:.4} {:.6}",
                tick.time, x, y, theta, o.v, o.omega, d, c
            )?;
        }
        file.flush()?;
        println!(
            "{path}: {}",
            episode.outcome().map_or("unfinished", |o| o.name())
        );
    }
    Ok(())
}
