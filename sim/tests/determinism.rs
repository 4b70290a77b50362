//! Same seed, same trajectory: episodes with odometry and command noise replay exactly.

use std::sync::Arc;

use fleet_sim::episode::{Episode, EpisodeConfig, NoiseConfig, Tick};
use fleet_sim::maps::SimMap;
use fleet_sim::planners::PlannerKind;
use fleet_sim::robot::RobotLimits;
use fleet_sim::scenario::{mrpb_tasks_for, TaskPlanner};

fn ticks(kind: PlannerKind, noise: NoiseConfig) -> Vec<Tick> {
    let map = Arc::new(SimMap::builtin("room02").expect("built-in map"));
    let limits = RobotLimits::default();
    let task = mrpb_tasks_for("room02").expect("MRPB tasks").remove(2);
    let task = TaskPlanner::new(&map, limits)
        .expect("valid limits")
        .prepare(&task)
        .expect("reachable task");
    let config = EpisodeConfig {
        noise,
        timeout: Some(20.0),
        ..EpisodeConfig::default()
    };
    let mut episode = Episode::with_planner(map, &task, kind, limits, config).expect("episode");
    std::iter::from_fn(|| episode.step()).collect()
}

fn noise(seed: u64) -> NoiseConfig {
    NoiseConfig {
        seed,
        odom_position: 0.01,
        odom_yaw: 0.01,
        odom_velocity: 0.02,
        command_v: 0.02,
        command_omega: 0.05,
    }
}

#[test]
fn same_seed_same_trajectory() {
    for kind in PlannerKind::ALL {
        let a = ticks(kind, noise(42));
        let b = ticks(kind, noise(42));
        assert_eq!(a.len(), b.len(), "{kind}");
        assert!(a == b, "{kind}: the trajectories differ");
        let c = ticks(kind, noise(43));
        let last = |t: &[Tick]| t.last().map(|t| t.truth.pose);
        assert_ne!(
            last(&a),
            last(&c),
            "{kind}: another seed gives the same trajectory"
        );
    }
}

#[test]
fn without_noise_runs_repeat_and_odometry_is_the_truth() {
    let a = ticks(PlannerKind::Dwa, NoiseConfig::default());
    let b = ticks(PlannerKind::Dwa, NoiseConfig::default());
    assert!(a == b);
    assert!(a
        .iter()
        .all(|t| t.odometry.pose == t.truth.pose && t.odometry.v == t.truth.v));
    // Noise changes what odometry reports, not just the commands.
    let n = ticks(PlannerKind::Dwa, noise(1));
    assert!(n.iter().any(|t| t.odometry.pose != t.truth.pose));
}

/// The ticks and the people's positions of an episode as nav2 shows it with 4 people.
fn nav2_ticks(kind: PlannerKind, seed: u64) -> (Vec<Tick>, Vec<Vec<(f64, f64)>>) {
    let map = Arc::new(SimMap::builtin("room02").expect("built-in map"));
    let limits = RobotLimits::default();
    let task = mrpb_tasks_for("room02").expect("MRPB tasks").remove(0);
    let task = TaskPlanner::new(&map, limits)
        .expect("valid limits")
        .prepare(&task)
        .expect("reachable task");
    let mut config = EpisodeConfig::nav2(4);
    config.noise.seed = seed;
    config.timeout = Some(15.0);
    let mut episode = Episode::with_planner(map, &task, kind, limits, config).expect("episode");
    let mut ticks = Vec::new();
    let mut people = Vec::new();
    while let Some(t) = episode.step() {
        ticks.push(t);
        people.push(
            episode
                .crowd()
                .people()
                .iter()
                .map(|p| (p.position.x, p.position.y))
                .collect(),
        );
    }
    (ticks, people)
}

#[test]
fn same_seed_same_trajectories_with_people() {
    for kind in PlannerKind::ALL {
        let (a, pa) = nav2_ticks(kind, 7);
        let (b, pb) = nav2_ticks(kind, 7);
        assert!(a == b, "{kind}: the robot's trajectories differ");
        assert!(pa == pb, "{kind}: the people's walks differ");
        // People walk: someone has moved by the end.
        assert!(pa[0] != pa[pa.len() - 1]);
        let (_, pc) = nav2_ticks(kind, 8);
        assert!(
            pa[0] != pc[0],
            "{kind}: another seed places the same people"
        );
    }
}
