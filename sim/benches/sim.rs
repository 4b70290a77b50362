//! Simulation speed with DWA at 10 Hz (physics at 50 Hz): simulated robot-seconds per wall
//! second. Criterion's throughput counts simulated robot-seconds as elements, so its
//! `elem/s` figure is robot-seconds per second (`Kelem/s` = thousands).
//!
//! - `one_robot`: one robot on `office02` task 1, 10 simulated seconds per iteration.
//! - `fifty_robots`: 50 robots on seeded random `office02` tasks, stepped in turn one tick
//!   each, 10 simulated seconds per iteration (500 robot-seconds).
//! - `nav2/fifty_robots_two_threads`: 50 robots as nav2 shows them (drifting odometry, the
//!   laser at 10 Hz, the local costmap at 5 Hz, 4 people in each robot's world, planners at
//!   10 Hz: DWA, RPP and the potential field in turn), on two threads of 25 robots (the
//!   machine has two cores), 10 simulated seconds per iteration. Real time for 50 robots on
//!   two cores is 50 robot-seconds per second.

use std::sync::Arc;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use fleet_sim::episode::{Episode, EpisodeConfig};
use fleet_sim::maps::SimMap;
use fleet_sim::planners::PlannerKind;
use fleet_sim::robot::RobotLimits;
use fleet_sim::scenario::{mrpb_tasks_for, PreparedTask, TaskPlanner};

/// Simulated seconds per iteration.
const SECONDS: f64 = 10.0;

fn episode(map: &Arc<SimMap>, task: &PreparedTask) -> Episode {
    Episode::with_planner(
        map.clone(),
        task,
        PlannerKind::Dwa,
        RobotLimits::default(),
        EpisodeConfig::default(),
    )
    .expect("valid episode settings")
}

fn bench(c: &mut Criterion) {
    let map = Arc::new(SimMap::builtin("office02").expect("built-in map"));
    let limits = RobotLimits::default();
    let mut planner = TaskPlanner::new(&map, limits).expect("valid limits");
    let task = mrpb_tasks_for("office02").expect("MRPB tasks").remove(0);
    let task = planner.prepare(&task).expect("reachable task");
    let fleet = planner.random_tasks(50, 2024).expect("random tasks");
    let ticks = (SECONDS / EpisodeConfig::default().physics_dt).round() as usize;

    let mut g = c.benchmark_group("dwa_10hz");
    g.throughput(Throughput::Elements(SECONDS as u64));
    g.bench_function("one_robot", |b| {
        b.iter_batched(
            || episode(&map, &task),
            |mut e| {
                for _ in 0..ticks {
                    if e.step().is_none() {
                        break;
                    }
                }
                e
            },
            BatchSize::SmallInput,
        )
    });
    g.throughput(Throughput::Elements(SECONDS as u64 * fleet.len() as u64));
    g.sample_size(20);
    g.bench_function("fifty_robots", |b| {
        b.iter_batched(
            || fleet.iter().map(|t| episode(&map, t)).collect::<Vec<_>>(),
            |mut robots| {
                for _ in 0..ticks {
                    for e in robots.iter_mut() {
                        e.step();
                    }
                }
                robots
            },
            BatchSize::LargeInput,
        )
    });
    g.finish();

    let nav2 = |k: usize, t: &PreparedTask| {
        let mut config = EpisodeConfig::nav2(4);
        config.noise.seed = k as u64;
        Episode::with_planner(
            map.clone(),
            t,
            PlannerKind::ALL[k % 3],
            RobotLimits::default(),
            config,
        )
        .expect("valid episode settings")
    };
    let mut g = c.benchmark_group("nav2");
    g.throughput(Throughput::Elements(SECONDS as u64 * fleet.len() as u64));
    g.sample_size(10);
    g.bench_function("fifty_robots_two_threads", |b| {
        b.iter_batched(
            || {
                fleet
                    .iter()
                    .enumerate()
                    .map(|(k, t)| nav2(k, t))
                    .collect::<Vec<_>>()
            },
            |mut robots| {
                let (a, b) = robots.split_at_mut(fleet.len() / 2);
                std::thread::scope(|s| {
                    for half in [a, b] {
                        s.spawn(move || {
                            for _ in 0..ticks {
                                for e in half.iter_mut() {
                                    e.step();
                                }
                            }
                        });
                    }
                });
                robots
            },
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
