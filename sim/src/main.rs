//! `fleet-sim`: a simulated fleet driving real local planners on the MRPB maps.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use fleet_edge::{init_logging, ZenohArgs};
use fleet_sim::demo::{self, DemoOptions};
use fleet_sim::episode::{EpisodeConfig, Frames, NoiseConfig, DEFAULT_ODOM_DRIFT};
use fleet_sim::fleet::{self, EpisodeClock, FleetPlan, TaskSource};
use fleet_sim::maps::SimMap;
use fleet_sim::planners::PlannerKind;
use fleet_sim::robot::RobotLimits;
use fleet_sim::table::{outcome_table_with, TableOptions};

/// Simulated differential-drive robots driving real local planners (DWA, Regulated Pure
/// Pursuit, an artificial potential field) on the MRPB maps. Each robot has its own Zenoh
/// session and namespace and publishes its topics exactly as a ROS 2 robot behind
/// zenoh-bridge-ros2dds: odom (50 Hz, in its drifting odom frame), tf (map -> odom at 20 Hz,
/// odom -> base_footprint), tf_static (base_footprint -> base_scan), scan (10 Hz),
/// local_costmap/costmap (5 Hz), cmd_vel and local_planner/compute_time (at the planner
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
    /// The outcome of every planner on every MRPB task of the maps, without people and with
    /// people, in simulated time (no network); prints a Markdown table. The same seed gives
    /// the same table.
    Table(TableArgs),
}

#[derive(clap::Args)]
struct TableArgs {
    /// Seed of the people, the odometry drift and the noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// People on each map in the second half of the table.
    #[arg(long, default_value_t = 4)]
    people: usize,
    /// Maps [default: the ten MRPB maps].
    #[arg(long, value_delimiter = ',')]
    maps: Vec<String>,
    /// Local planners: dwa, rpp, apf.
    #[arg(long, default_value = "dwa,rpp,apf", value_delimiter = ',')]
    planners: Vec<String>,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Also print every episode.
    #[arg(long)]
    verbose: bool,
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
    /// The odometry's frame: `odom` (the robot's own, starting at its spawn pose and
    /// drifting, localized on tf, with a laser and a local costmap the planners see
    /// through, as nav2 robots) or `map` (ground truth, planners on the static map).
    #[arg(long, default_value = "odom", value_parser = ["odom", "map"])]
    frames: String,
    /// Drift of the odometry frame, m/s (its heading drifts a fifth of that in rad/s).
    #[arg(long, default_value_t = DEFAULT_ODOM_DRIFT)]
    odom_drift: f64,
    /// Standard deviation of the localization's error on map -> odom, m (0: exact).
    #[arg(long, default_value_t = 0.0)]
    loc_noise: f64,
    /// The clock across tasks: `reset` (the world resets, the robot respawns at the next
    /// start and its clock starts again from zero) or `continuous` (one clock).
    #[arg(long, default_value = "reset", value_parser = ["reset", "continuous"])]
    episode_clock: String,
    /// How each episode's goal reaches the robot: `action` (nav2's navigate_to_pose action as
    /// bt_navigator shows it: status, feedback, plan, and a bumper) or `topic` (goal_pose).
    #[arg(long, default_value = "action", value_parser = fleet::Goals::NAMES)]
    goals: String,
    /// People walking on each map (one value for every map, or one per map of --maps);
    /// they are in the scan and the costmap, not in /map.
    #[arg(long, default_value = "0", value_delimiter = ',')]
    people: Vec<usize>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

#[derive(clap::Args)]
struct DemoArgs {
    /// Robots (each with its own fleet-agent process).
    #[arg(long, default_value_t = 9)]
    robots: usize,
    /// Passes over each map's tasks, each with its own seed (people, noise), the same for
    /// every planner: runs pair up on task and seed.
    #[arg(long, default_value_t = 3)]
    seeds: usize,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 6.0)]
    speedup: f64,
    /// Maps, spread over the robots.
    #[arg(
        long,
        default_value = "office01add,narrow_graph,office02",
        value_delimiter = ','
    )]
    maps: Vec<String>,
    /// People walking on each map, in the order of --maps (one value: on every map).
    #[arg(long, default_value = "4,0,4", value_delimiter = ',')]
    people: Vec<usize>,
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
    let frames = if args.frames == "map" {
        Frames::Map
    } else {
        Frames::Odom
    };
    let any_people = args.people.iter().any(|&n| n > 0);
    let mut episode = EpisodeConfig {
        control_rate: args.planner_rate,
        noise: NoiseConfig {
            odom_position: args.odom_noise,
            command_v: args.cmd_noise,
            command_omega: args.cmd_noise,
            ..NoiseConfig::default()
        },
        frames,
        odom_drift: args.odom_drift,
        loc_noise: args.loc_noise,
        // Robots as nav2 shows them have a laser and a costmap; people need them.
        sensors: frames == Frames::Odom || any_people,
        ..EpisodeConfig::default()
    };
    episode.people.count = args.people.iter().copied().max().unwrap_or(0);
    episode.validate()?;
    if episode.people.count > fleet_proto::bounds::MAX_PEOPLE {
        anyhow::bail!(
            "--people {}: at most {} people on a map (the agent reads at most {} per people message)",
            episode.people.count,
            fleet_proto::bounds::MAX_PEOPLE,
            fleet_proto::bounds::MAX_PEOPLE
        );
    }
    if args.people.len() > 1 && args.people.len() != args.maps.len() {
        anyhow::bail!(
            "--people has {} values for {} maps: give one, or one per map",
            args.people.len(),
            args.maps.len()
        );
    }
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
        passes: 1,
        seed: args.seed,
        limits: RobotLimits::default(),
        episode,
        people: args.people.clone(),
        speedup: args.speedup,
        clock: EpisodeClock::from_name(&args.episode_clock).unwrap_or_default(),
        epoch: unix_now(),
    };
    let (mut robots, skipped) = fleet::assemble(&plan)?;
    let goals = fleet::Goals::from_name(&args.goals).unwrap_or_default();
    for r in &mut robots {
        r.goals = goals;
    }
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

fn run_table(args: TableArgs) -> anyhow::Result<ExitCode> {
    let options = TableOptions {
        maps: if args.maps.is_empty() {
            TableOptions::default().maps
        } else {
            args.maps
        },
        planners: planners(&args.planners)?,
        people: args.people,
        seed: args.seed,
        workers: args.workers,
    };
    let verbose = args.verbose;
    let table = outcome_table_with(&options, &|r| {
        if verbose {
            println!(
                "{} {} {} people {}: {} after {:.1} s",
                r.planner, r.map, r.task, r.people, r.outcome, r.time
            );
        }
    })
    .context("cannot make the outcome table")?;
    if verbose {
        println!();
    }
    println!(
        "Outcomes (reached/runs; c collided, t timeout), seed {}, robots as nav2 shows them:\n",
        options.seed
    );
    print!("{}", table.markdown());
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        // What the demo shows is its own output: Zenoh's start-up notes stay out of it.
        Some(Command::Demo(_)) => fleet_edge::init_logging_or(demo::QUIET_LOG),
        _ => init_logging(),
    }
    let result = match cli.command {
        Some(Command::Demo(d)) => demo::run(DemoOptions {
            robots: d.robots,
            seeds: d.seeds,
            speedup: d.speedup,
            maps: d.maps,
            people: d.people,
            dir: d.dir,
        }),
        Some(Command::Table(t)) => run_table(t),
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
