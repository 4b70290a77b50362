//! `fleet-agent`: the robot-side program of fleet-eval.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::builder::TypedValueParser;
use clap::{Parser, Subcommand};
use fleet_agent::evaluate::evaluate_log;
use fleet_agent::live::{self, AgentOptions};
use fleet_agent::output::{render, render_reports, Format};
use fleet_agent::replay::{replay, ReplayOptions};
use fleet_core::distance::DistanceField;
use fleet_core::map::{OccupancyGrid, UnknownCells};
use fleet_core::runs::{DistanceSource, PoseSource};
use fleet_core::runs::{RunsFromSetting, TrackerConfig};
use fleet_core::topics::{CmdVelType, KeyFormatKind, TopicNames};
use fleet_edge::{init_logging, shutdown_signal, ZenohArgs};

/// Measures how a robot's local planner drives, with the metrics of the MRPB benchmark:
/// minimum distance to obstacles, share of time in danger, travel time, planning time, path and
/// velocity smoothness.
#[derive(Parser)]
#[command(name = "fleet-agent", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Runs on a robot: reads its ROS 2 topics over Zenoh, computes the metrics of every run
    /// as it happens, publishes live records and a report per run.
    ///
    /// A goal on the goal topic starts a run; each velocity command is one record, paired
    /// with the latest odometry, grid and compute time. A run ends reached, collided,
    /// timeout or aborted. Reports are written to the spool before they are published and
    /// stay there until an aggregator acknowledges them.
    ///
    /// Environment: ZENOH_RUNTIME, Zenoh's runtimes; by default the agent runs Zenoh's
    /// receive tasks on its socket thread, `(rx: (handover: net))`.
    Run(Box<RunArgs>),
    /// Evaluates a recorded robot: a ROS 2 bag in MCAP (profile ros2, CDR messages) through
    /// the same pipeline as the live agent; prints one report per run.
    Replay(Box<ReplayArgs>),
    /// Evaluates run logs offline and prints one result per log (and a summary for several).
    ///
    /// A log is either MRPB's text format, one planner call a line with eight space-separated
    /// numbers `t x y theta v omega d c`, or CSV with a header naming those fields (`d` and `c`
    /// may be left out). Records with a non-finite field or a time not after the previous one
    /// are rejected and counted, not used.
    Evaluate {
        /// Run logs to evaluate.
        #[arg(required = true, value_name = "LOG")]
        logs: Vec<PathBuf>,
        /// A ROS map_server map (YAML + image): recompute each record's distance to the closest
        /// obstacle from it, at the record's (x, y), instead of using the log's `d`.
        #[arg(long, value_name = "MAP.yaml")]
        map: Option<PathBuf>,
        /// With --map: count unknown cells as obstacles (by default they are free).
        #[arg(long, requires = "map")]
        unknown_is_obstacle: bool,
        /// Safety distance in metres: a record with d <= d_safe is in danger.
        #[arg(long, default_value_t = 0.5, value_name = "M")]
        d_safe: f64,
        /// Output format.
        #[arg(long, value_enum, default_value_t = Format::Table)]
        format: Format,
    },
}

/// The run settings shared by `run` and `replay`.
#[derive(clap::Args)]
struct TrackerArgs {
    /// Safety distance in metres: a record with d <= d_safe is in danger.
    #[arg(long, default_value_t = 0.5, value_name = "M")]
    d_safe: f64,
    /// A run is reached within this distance of its goal, metres.
    #[arg(long, default_value_t = 0.3, value_name = "M")]
    goal_tolerance: f64,
    /// A run is collided when the distance to the closest obstacle falls below this, metres.
    #[arg(long, default_value_t = 0.25, value_name = "M")]
    robot_radius: f64,
    /// A run is timeout after this long on the robot's clock, seconds.
    #[arg(long, default_value_t = 300.0, value_name = "S")]
    run_timeout: f64,
    /// The map's name, for the reports.
    #[arg(long)]
    map_name: Option<String>,
    /// A label of every run of this robot, KEY=VALUE (repeatable; at most 16, keys of ASCII
    /// letters, digits, `_`, `-`, `.`): the stack's version, the controller's parameters.
    #[arg(long = "label", value_name = "KEY=VALUE", value_parser = parse_label)]
    labels: Vec<(String, String)>,
    /// The speed of the BARN-style score's optimal time (reference length / this), m/s.
    #[arg(long, default_value_t = fleet_core::runs::DEFAULT_REFERENCE_SPEED, value_name = "M/S")]
    reference_speed: f64,
    /// The robot's ROS namespace (`bot1` for `/bot1/odom`).
    #[arg(long, default_value = "")]
    namespace: String,
    /// Count unknown cells as obstacles (by default they are free).
    #[arg(long)]
    unknown_is_obstacle: bool,
    /// The type on the command topic: twist, twist-stamped, or auto (told by the payload).
    #[arg(long, default_value_t = CmdVelType::Auto, value_parser = clap::builder::ValueParser::new(str::parse::<CmdVelType>))]
    cmd_vel_type: CmdVelType,
    /// Odometry topic (relative to the namespace unless it starts with /).
    #[arg(long, default_value = "odom")]
    odom_topic: String,
    /// Velocity command topic.
    #[arg(long, default_value = "cmd_vel")]
    cmd_vel_topic: String,
    /// nav2's controller's own command topic (Jazzy and later, before the velocity
    /// smoother): once the robot publishes on it, its commands are the records instead of
    /// --cmd-vel-topic's.
    #[arg(long, default_value = "cmd_vel_nav")]
    cmd_vel_nav_topic: String,
    /// Occupancy grid topic.
    #[arg(long, default_value = "map")]
    map_topic: String,
    /// Goal topic.
    #[arg(long, default_value = "goal_pose")]
    goal_topic: String,
    /// Planner compute time topic (std_msgs/Float64, seconds).
    #[arg(long, default_value = "local_planner/compute_time")]
    compute_time_topic: String,
    /// Run event topic (JSON {"event": "end", "outcome": "..."}).
    #[arg(long, default_value = "fleet/run_event")]
    run_event_topic: String,
    /// Where poses come from: auto (the odometry when its frame is the map frame, else its
    /// child frame through TF), odom (the odometry as it is), tf, or topic (--pose-topic).
    #[arg(long, default_value_t = PoseSource::Auto, value_parser = clap::builder::ValueParser::new(str::parse::<PoseSource>))]
    pose_source: PoseSource,
    /// With --pose-source topic: a geometry_msgs/PoseWithCovarianceStamped topic.
    #[arg(long, default_value = "amcl_pose")]
    pose_topic: String,
    /// The map frame [default: the grid's header.frame_id, else `map`].
    #[arg(long)]
    map_frame: Option<String>,
    /// The robot's frame [default: the odometry's child_frame_id].
    #[arg(long)]
    base_frame: Option<String>,
    /// A command whose pose is older than this is not a record (counted as stale_pose),
    /// seconds.
    #[arg(long, default_value_t = 0.5, value_name = "S")]
    max_pose_age: f64,
    /// Where the distance to the closest obstacle comes from: map (the static grid),
    /// local-costmap (nav2's rolling costmap, --costmap-topic) or scan (--scan-topic).
    #[arg(long, default_value_t = DistanceSource::Map, value_parser = clap::builder::ValueParser::new(str::parse::<DistanceSource>))]
    distance_from: DistanceSource,
    /// With --distance-from local-costmap: a nav_msgs/OccupancyGrid topic.
    #[arg(long, default_value = "local_costmap/costmap")]
    costmap_topic: String,
    /// Costmap cells of at least this cost are obstacles (nav2's lethal cost is 100).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(i8).range(1..=100))]
    lethal_cost: i8,
    /// With --distance-from scan: a sensor_msgs/LaserScan topic.
    #[arg(long, default_value = "scan")]
    scan_topic: String,
    /// The robot's TF topic (tf2_msgs/TFMessage).
    #[arg(long, default_value = "tf")]
    tf_topic: String,
    /// The robot's static TF topic.
    #[arg(long, default_value = "tf_static")]
    tf_static_topic: String,
    /// What begins and ends runs: auto (nav2's NavigateToPose and NavigateThroughPoses
    /// actions once their status is seen, the goal topic until then), action, or goal-topic.
    #[arg(long, default_value = "auto", value_parser = clap::builder::PossibleValuesParser::new(RunsFromSetting::NAMES).try_map(|name| name.parse::<RunsFromSetting>()))]
    runs_from: RunsFromSetting,
    /// nav2's NavigateToPose action (its status and feedback topics are under
    /// <name>/_action/).
    #[arg(long, default_value = "navigate_to_pose")]
    navigate_to_pose_action: String,
    /// nav2's NavigateThroughPoses action.
    #[arg(long, default_value = "navigate_through_poses")]
    navigate_through_poses_action: String,
    /// The global plan topic (nav_msgs/Path): its last pose is an action run's goal.
    #[arg(long, default_value = "plan")]
    plan_topic: String,
    /// A contact sensor (std_msgs/Bool, ros_gz_interfaces/Contacts or
    /// gazebo_msgs/ContactsState): then `collisions` counts its contacts [default: none:
    /// contacts by distance].
    #[arg(long)]
    contact_topic: Option<String>,
    /// The people the robot's tracker sees (people_msgs/People): the social metrics are
    /// measured against them.
    #[arg(long, default_value = "people")]
    people_topic: String,
    /// A person's radius for the social metrics' edge-to-edge distances, metres.
    #[arg(long, default_value_t = fleet_core::social::DEFAULT_PERSON_RADIUS, value_name = "M")]
    person_radius: f64,
}

fn parse_label(text: &str) -> Result<(String, String), String> {
    fleet_proto::task::parse_label(text).map_err(|e| e.to_string())
}

impl TrackerArgs {
    fn tracker(&self, robot: &str, planner: &str) -> TrackerConfig {
        let mut tracker = TrackerConfig::new(robot, planner);
        tracker.map = self.map_name.clone();
        tracker.d_safe = self.d_safe;
        tracker.goal_tolerance = self.goal_tolerance;
        tracker.robot_radius = self.robot_radius;
        tracker.run_timeout = self.run_timeout;
        tracker.pose_source = self.pose_source;
        tracker.distance_source = self.distance_from;
        tracker.map_frame = self.map_frame.clone();
        tracker.base_frame = self.base_frame.clone();
        tracker.max_pose_age = self.max_pose_age;
        tracker.lethal_cost = self.lethal_cost;
        tracker.labels = self.labels.iter().cloned().collect();
        tracker.reference_speed = self.reference_speed;
        tracker.runs_from = self.runs_from;
        tracker.contact_sensor = self.contact_topic.is_some();
        tracker.person_radius = self.person_radius;
        tracker
    }

    fn topics(&self) -> TopicNames {
        TopicNames {
            odom: self.odom_topic.clone(),
            cmd_vel: self.cmd_vel_topic.clone(),
            map: self.map_topic.clone(),
            goal: self.goal_topic.clone(),
            compute_time: self.compute_time_topic.clone(),
            run_event: self.run_event_topic.clone(),
            tf: self.tf_topic.clone(),
            tf_static: self.tf_static_topic.clone(),
            pose: self.pose_topic.clone(),
            costmap: self.costmap_topic.clone(),
            scan: self.scan_topic.clone(),
            navigate_to_pose: self.navigate_to_pose_action.clone(),
            navigate_through_poses: self.navigate_through_poses_action.clone(),
            plan: self.plan_topic.clone(),
            cmd_vel_nav: self.cmd_vel_nav_topic.clone(),
            contact: self.contact_topic.clone().unwrap_or_default(),
            people: self.people_topic.clone(),
        }
    }

    fn unknown(&self) -> UnknownCells {
        if self.unknown_is_obstacle {
            UnknownCells::Obstacle
        } else {
            UnknownCells::Free
        }
    }
}

#[derive(clap::Args)]
struct RunArgs {
    /// The robot's name in the fleet keys.
    #[arg(long)]
    robot: String,
    /// The local planner the robot drives with (dwa, teb, rpp, mpc, ...).
    #[arg(long)]
    planner: String,
    /// The prefix of every fleet key.
    #[arg(long, default_value = "fleet")]
    prefix: String,
    /// A map_server map to use until the robot publishes a grid.
    #[arg(long, value_name = "MAP.yaml")]
    map: Option<PathBuf>,
    /// Where reports wait for an acknowledgement
    /// [default: $XDG_STATE_HOME/fleet-agent/<robot>, else ~/.local/state/fleet-agent/<robot>].
    #[arg(long, value_name = "DIR")]
    spool: Option<PathBuf>,
    /// How long a run's report waits for its reference path at most, seconds (the search
    /// runs off the record path); then it goes without one, saying why.
    #[arg(long, default_value_t = 30.0, value_parser = positive_seconds)]
    reference_timeout: f64,
    /// A run with no message from the robot for this long, seconds on the agent's clock,
    /// ends `aborted` (a robot process that died, a cable pulled).
    #[arg(long, default_value_t = 30.0, value_parser = positive_seconds)]
    silence_timeout: f64,
    /// How the robot's topics appear on Zenoh: `bridge` (zenoh-bridge-ros2dds: the topic name)
    /// or `rmw-zenoh` (ROS 2's Zenoh middleware: <domain>/<topic>/<type>/<hash>).
    #[arg(
        long,
        default_value = "bridge",
        value_parser = clap::builder::PossibleValuesParser::new(KeyFormatKind::NAMES)
            .try_map(|name| name.parse::<KeyFormatKind>())
    )]
    keys: KeyFormatKind,
    /// The ROS domain, with --keys rmw-zenoh.
    #[arg(long, default_value_t = 0)]
    domain: u32,
    /// The most cells of a map or costmap from the robot whose distance field is built
    /// (about 10 bytes a cell while it builds); a larger grid is refused and counted.
    #[arg(long, default_value_t = 1 << 25)]
    max_grid_cells: usize,
    #[command(flatten)]
    run: TrackerArgs,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

#[derive(clap::Args)]
struct ReplayArgs {
    /// A ROS 2 bag recorded with the MCAP storage plugin.
    #[arg(value_name = "BAG.mcap")]
    bag: PathBuf,
    /// The robot's name for the reports.
    #[arg(long, default_value = "robot")]
    robot: String,
    /// The local planner the robot drove with.
    #[arg(long, default_value = "unknown")]
    planner: String,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    format: Format,
    #[command(flatten)]
    run: TrackerArgs,
}

/// A number of seconds above 0 and at most a day.
fn positive_seconds(text: &str) -> Result<f64, String> {
    let seconds: f64 = text.parse().map_err(|e| format!("{text:?}: {e}"))?;
    if seconds.is_finite() && seconds > 0.0 && seconds <= 86_400.0 {
        Ok(seconds)
    } else {
        Err(format!("{text}: seconds above 0 and at most 86400"))
    }
}

fn default_spool(robot: &str) -> PathBuf {
    let base = std::env::var_os("XDG_STATE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/state")))
        .unwrap_or_else(|| PathBuf::from("."));
    base.join("fleet-agent").join(robot)
}

fn load_field(path: &std::path::Path, unknown_is_obstacle: bool) -> anyhow::Result<DistanceField> {
    let grid = OccupancyGrid::load_yaml(path)
        .with_context(|| format!("cannot load the map {}", path.display()))?;
    let unknown = if unknown_is_obstacle {
        UnknownCells::Obstacle
    } else {
        UnknownCells::Free
    };
    Ok(DistanceField::from_grid(&grid, unknown))
}

fn run_agent(args: RunArgs) -> anyhow::Result<ExitCode> {
    // Before any thread starts.
    live::use_agent_zenoh_runtime();
    let spool = args
        .spool
        .clone()
        .unwrap_or_else(|| default_spool(&args.robot));
    let mut options = AgentOptions::new(args.run.tracker(&args.robot, &args.planner), spool);
    options.namespace = args.run.namespace.clone();
    options.prefix = args.prefix.clone();
    options.key_format = args.keys.format(args.domain);
    options.cmd_vel_type = args.run.cmd_vel_type;
    options.max_grid_cells = args.max_grid_cells;
    options.reference_timeout = std::time::Duration::from_secs_f64(args.reference_timeout);
    options.silence_timeout = std::time::Duration::from_secs_f64(args.silence_timeout);

    options.unknown = args.run.unknown();
    options.topics = args.run.topics();
    if let Some(path) = &args.map {
        let field = load_field(path, args.run.unknown_is_obstacle)?;
        options.static_field = Some(std::sync::Arc::new(field));
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    // The agent runs on the runtime's workers, not on this thread: its loop's timers fire on
    // the worker that runs it, and the batches it hands to the publishing task are sent from
    // there too, with no thread woken for the loop itself.
    let agent = runtime.spawn(async move {
        let session = args.zenoh.open().await?;
        live::run(session.clone(), options, shutdown_signal()).await?;
        let _ = session.close().await;
        anyhow::Ok(())
    });
    runtime
        .block_on(agent)
        .context("the agent's task panicked")??;
    Ok(ExitCode::SUCCESS)
}

fn replay_bag(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    let file = std::fs::File::open(&args.bag)
        .with_context(|| format!("cannot open the bag {}", args.bag.display()))?;
    let options = ReplayOptions {
        tracker: args.run.tracker(&args.robot, &args.planner),
        namespace: args.run.namespace.clone(),
        topics: args.run.topics(),
        cmd_vel_type: args.run.cmd_vel_type,
        unknown: args.run.unknown(),
    };
    let result = replay(std::io::BufReader::new(file), &options)?;
    print!("{}", render_reports(args.format, &result.reports));
    for (topic, n) in &result.rejected {
        eprintln!(
            "fleet-agent: {}: {n} messages on {topic} refused",
            args.bag.display()
        );
    }
    if result.messages.is_empty() {
        eprintln!(
            "fleet-agent: {}: no message on the robot's topics (namespace {:?})",
            args.bag.display(),
            args.run.namespace
        );
    }
    if let Some(error) = result.error {
        eprintln!(
            "fleet-agent: {}: reading stopped early: {error}",
            args.bag.display()
        );
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    init_logging();
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("fleet-agent: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Refuses a name from a flag that holds a control character: it would reach the reports,
/// the fleet keys and every terminal that shows them. The error shows the name escaped.
fn check_name(flag: &str, name: &str) -> anyhow::Result<()> {
    if let Some(c) = name.chars().find(|c| c.is_control()) {
        anyhow::bail!(
            "{flag} {name:?} holds the control character {c:?}: names may not hold control \
             characters"
        );
    }
    Ok(())
}

/// The names the flags of `command` give, checked by [`check_name`].
fn check_names(command: &Command) -> anyhow::Result<()> {
    let (robot, planner, run) = match command {
        Command::Run(a) => (&a.robot, &a.planner, &a.run),
        Command::Replay(a) => (&a.robot, &a.planner, &a.run),
        Command::Evaluate { .. } => return Ok(()),
    };
    check_name("--robot", robot)?;
    check_name("--planner", planner)?;
    if let Some(map) = &run.map_name {
        check_name("--map-name", map)?;
    }
    Ok(())
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    check_names(&cli.command)?;
    match cli.command {
        Command::Run(args) => run_agent(*args),
        Command::Replay(args) => replay_bag(*args),
        Command::Evaluate {
            logs,
            map,
            unknown_is_obstacle,
            d_safe,
            format,
        } => {
            if !(d_safe.is_finite() && d_safe >= 0.0) {
                anyhow::bail!("--d-safe must be a distance of at least 0 m, got {d_safe}");
            }
            let field = match &map {
                Some(path) => Some(load_field(path, unknown_is_obstacle)?),
                None => None,
            };
            let mut results = Vec::new();
            let mut failed = 0;
            for log in &logs {
                match evaluate_log(log, d_safe, field.as_ref()) {
                    Ok(e) => results.push(e),
                    Err(e) => {
                        eprintln!("fleet-agent: {e}");
                        failed += 1;
                    }
                }
            }
            if !results.is_empty() {
                print!("{}", render(format, &results));
            }
            if failed > 0 {
                eprintln!(
                    "fleet-agent: {failed} of {} logs could not be evaluated",
                    logs.len()
                );
                return Ok(ExitCode::FAILURE);
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
