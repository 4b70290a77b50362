//! `fleet-sim`: a simulated fleet driving real local planners on the MRPB maps.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use fleet_edge::{init_logging, ZenohArgs};
use fleet_sim::demo::{self, DemoOptions};
use fleet_sim::episode::{EpisodeConfig, NoiseConfig};
use fleet_sim::fleet::{self, FleetPlan, TaskSource};
use fleet_sim::maps::SimMap;
use fleet_sim::planners::PlannerKind;
use fleet_sim::robot::RobotLimits;

/// Simulated differential-drive robots driving real local planners (DWA, Regulated Pure
/// Pursuit, an artificial potential field) on the MRPB maps. Each robot has its own Zenoh
/// session and namespace and publishes its topics exactly as a ROS 2 robot behind
/// zenoh-bridge-ros2dds: odom (50 Hz), cmd_vel and local_planner/compute_time (at the planner
/// rate), map, goal_pose, fleet/run_event.
#[derive(Parser)]
#[command(name = "fleet-sim", version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    fleet: FleetArgs,
}

#[derive(Subcommand)]
enum Command {
    /// The whole system on one machine: an aggregator, one fleet-agent process per robot and
    /// a simulated fleet running the MRPB tasks with every planner; prints the per-planner
    /// statistics and where the MCAP archive is.
    Demo(DemoArgs),
}

#[derive(clap::Args)]
struct FleetArgs {
    /// Number of robots.
    #[arg(long, default_value_t = 3)]
    robots: usize,
    /// Local planners, spread over the robots: dwa, rpp, apf.
    #[arg(long, default_value = "dwa,rpp,apf", value_delimiter = ',')]
    planners: Vec<String>,
    /// Maps, spread over the robots (MRPB names, or paths to map_server YAML files).
    #[arg(long, default_value = "office02", value_delimiter = ',')]
    maps: Vec<String>,
    /// Tasks: `mrpb` (the benchmark's tasks of each map) or `random` (reachable start/goal
    /// pairs drawn from the seed).
    #[arg(long, default_value = "mrpb", value_parser = ["mrpb", "random"])]
    tasks: String,
    /// Runs per robot [default: the map's MRPB tasks, 3 random ones].
    #[arg(long)]
    runs: Option<usize>,
    /// Seed of everything random (random tasks, noise).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Simulated seconds per wall second; stamps stay on the simulated clock.
    #[arg(long, default_value_t = 1.0)]
    speedup: f64,
    /// Planner calls per second.
    #[arg(long, default_value_t = 10.0)]
    planner_rate: f64,
    /// Standard deviation of the odometry position noise, m (0: off).
    #[arg(long, default_value_t = 0.0)]
    odom_noise: f64,
    /// Standard deviation of the noise on executed commands, m/s and rad/s (0: off).
    #[arg(long, default_value_t = 0.0)]
    cmd_noise: f64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

#[derive(clap::Args)]
struct DemoArgs {
    /// Robots (each with its own fleet-agent process).
    #[arg(long, default_value_t = 9)]
    robots: usize,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 6.0)]
    speedup: f64,
    /// Maps, spread over the robots.
    #[arg(long, default_value = "office02,room02,maze", value_delimiter = ',')]
    maps: Vec<String>,
    /// Where the archive, the agents' spools and the logs go [default: a new folder under
    /// the system's temporary folder].
    #[arg(long)]
    dir: Option<std::path::PathBuf>,
}

fn load_maps(names: &[String]) -> anyhow::Result<Vec<std::sync::Arc<SimMap>>> {
    names
        .iter()
        .map(|name| {
            let map = if name.ends_with(".yaml") || name.ends_with(".yml") {
                SimMap::from_yaml_path(std::path::Path::new(name), Default::default())
                    .with_context(|| format!("cannot load the map {name}"))?
            } else {
                SimMap::builtin(name)?
            };
            Ok(std::sync::Arc::new(map))
        })
        .collect()
}

fn planners(names: &[String]) -> anyhow::Result<Vec<PlannerKind>> {
    names
        .iter()
        .map(|n| PlannerKind::from_name(n).map_err(anyhow::Error::from))
        .collect()
}

fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

fn run_fleet(args: FleetArgs) -> anyhow::Result<ExitCode> {
    if args.robots == 0 {
        anyhow::bail!("--robots must be at least 1");
    }
    if !(args.speedup.is_finite() && args.speedup > 0.0) {
        anyhow::bail!("--speedup must be a number above 0, got {}", args.speedup);
    }
    let episode = EpisodeConfig {
        control_rate: args.planner_rate,
        noise: NoiseConfig {
            odom_position: args.odom_noise,
            command_v: args.cmd_noise,
            command_omega: args.cmd_noise,
            ..NoiseConfig::default()
        },
        ..EpisodeConfig::default()
    };
    episode.validate()?;
    let plan = FleetPlan {
        robots: args.robots,
        planners: planners(&args.planners)?,
        maps: load_maps(&args.maps)?,
        tasks: if args.tasks == "random" {
            TaskSource::Random
        } else {
            TaskSource::Mrpb
        },
        runs: args.runs,
        seed: args.seed,
        limits: RobotLimits::default(),
        episode,
        speedup: args.speedup,
        epoch: unix_now(),
    };
    let (robots, skipped) = fleet::assemble(&plan)?;
    for s in &skipped {
        eprintln!(
            "fleet-sim: warning: {} skips task {}: {}",
            s.robot, s.task, s.reason
        );
    }
    let total: usize = robots.iter().map(|r| r.tasks.len()).sum();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(async {
        let (tx, rx) = flume::unbounded();
        let mut tasks = Vec::new();
        for robot in robots {
            let session = args.zenoh.open().await?;
            let tx = tx.clone();
            tasks.push(tokio::spawn(async move {
                let name = robot.name.clone();
                let result = fleet::drive(session.clone(), robot, tx).await;
                let _ = session.close().await;
                result.with_context(|| format!("robot {name}"))
            }));
        }
        drop(tx);
        let mut n = 0;
        while let Ok(done) = rx.recv_async().await {
            n += 1;
            println!(
                "[{n}/{total}] {} {} {}/{}: {} after {:.1} s",
                done.robot, done.planner, done.map, done.task, done.outcome, done.duration
            );
        }
        for t in tasks {
            t.await.context("a robot task failed")??;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
        anyhow::Ok(())
    })?;
    if !skipped.is_empty() {
        eprintln!("fleet-sim: {} tasks skipped", skipped.len());
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    init_logging();
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Command::Demo(d)) => demo::run(DemoOptions {
            robots: d.robots,
            speedup: d.speedup,
            maps: d.maps,
            dir: d.dir,
        }),
        None => run_fleet(cli.fleet),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("fleet-sim: {e:#}");
            ExitCode::FAILURE
        }
    }
}
