//! The one-command demonstration: the whole system on one machine, deployed as it would be
//! on a fleet. One `fleet-aggregator` process archives and serves statistics; one
//! `fleet-agent` process per robot evaluates its runs; the simulated robots (this process,
//! one Zenoh session each) drive the MRPB tasks with every planner. Everything talks over
//! Zenoh on loopback, multicast scouting off.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use fleet_edge::format::visible;
use fleet_edge::ZenohArgs;
use fleet_proto::report::{Outcome, RunReport};
use fleet_proto::stats::FleetStats;

use crate::episode::EpisodeConfig;
use crate::fleet::{self, FleetPlan, TaskSource};
use crate::maps::SimMap;
use crate::planners::PlannerKind;
use crate::robot::RobotLimits;

/// What the demo runs.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    pub robots: usize,
    /// Passes over each map's tasks, each with its own seed (people, noise): the planners
    /// meet the same people on the same task and seed, so their runs pair up.
    pub seeds: usize,
    pub speedup: f64,
    pub maps: Vec<String>,
    /// People on each map, in the order of `maps` (one value: on every map).
    pub people: Vec<usize>,
    pub dir: Option<PathBuf>,
}

/// A child process that is stopped (SIGTERM, then SIGKILL) when dropped.
struct Process {
    name: String,
    child: Child,
}

impl Process {
    fn spawn(name: &str, cmd: &mut Command, log: &Path) -> anyhow::Result<Process> {
        let log = std::fs::File::create(log)
            .with_context(|| format!("cannot create {}", log.display()))?;
        let child = cmd
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .with_context(|| format!("cannot start {name}"))?;
        Ok(Process {
            name: name.to_owned(),
            child,
        })
    }

    /// Asks the process to stop cleanly and waits for it (a few seconds at most).
    fn stop(&mut self, signal: nix::sys::signal::Signal) {
        let pid = nix::unistd::Pid::from_raw(self.child.id() as i32);
        let _ = nix::sys::signal::kill(pid, signal);
        for _ in 0..100 {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        tracing::warn!("{} did not stop in 5 s: killing it", self.name);
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.stop(nix::sys::signal::Signal::SIGTERM);
        }
    }
}

/// The sibling program `name`, built beside this one.
fn sibling(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot locate fleet-sim itself")?;
    let path = exe.with_file_name(name);
    if !path.is_file() {
        anyhow::bail!(
            "{} is missing beside {}: build every program first (cargo build --release --workspace)",
            name,
            exe.display()
        );
    }
    Ok(path)
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// Runs the demonstration; prints progress, the statistics table and the archive's place.
/// The log filter of the demo and of the programs it shows, unless `RUST_LOG` says otherwise.
pub const QUIET_LOG: &str = "warn,zenoh=off";

pub fn run(options: DemoOptions) -> anyhow::Result<std::process::ExitCode> {
    let agent_bin = sibling("fleet-agent")?;
    let aggregator_bin = sibling("fleet-aggregator")?;
    let dir = match &options.dir {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(format!("fleet-eval-demo-{}", std::process::id())),
    };
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    let archive = dir.join("archive");
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");

    let planners = vec![PlannerKind::Dwa, PlannerKind::Rpp, PlannerKind::Apf];
    let maps: Vec<Arc<SimMap>> = options
        .maps
        .iter()
        .map(|m| SimMap::builtin(m).map(Arc::new))
        .collect::<Result<_, _>>()?;
    let plan = FleetPlan {
        robots: options.robots,
        planners,
        maps,
        tasks: TaskSource::Mrpb,
        runs: None,
        passes: options.seeds.max(1),
        seed: 1,
        limits: RobotLimits::default(),
        episode: EpisodeConfig::nav2(0),
        people: options.people.clone(),
        speedup: options.speedup,
        clock: crate::fleet::EpisodeClock::Reset,
        epoch: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs_f64())
            .unwrap_or(0.0),
    };
    let (robots, skipped) = fleet::assemble(&plan)?;
    for s in &skipped {
        println!("warning: {} skips task {}: {}", s.robot, s.task, s.reason);
    }
    let total: usize = robots.iter().map(|r| r.tasks.len()).sum();
    println!(
        "fleet-eval demo: {} robots ({} runs: planners dwa, rpp, apf on {}), {}x real time",
        robots.len(),
        total,
        options.maps.join(", "),
        options.speedup
    );
    println!("working folder: {}", dir.display());

    // The maps the robots drive on, as map_server files: the archive holds their grids (for
    // Foxglove) and the HTML report draws them.
    let maps_dir = dir.join("maps");
    for m in &options.maps {
        crate::maps::write_builtin(m, &maps_dir)
            .with_context(|| format!("cannot write the map {m} into {}", maps_dir.display()))?;
    }
    let mut aggregator = Process::spawn(
        "fleet-aggregator",
        Command::new(&aggregator_bin)
            .args([
                "run",
                "--name",
                "demo",
                "--listen",
                &endpoint,
                "--no-multicast-scouting",
            ])
            .arg("--archive")
            .arg(&archive)
            .arg("--maps")
            .arg(&maps_dir)
            .env("RUST_LOG", "info"),
        &logs.join("aggregator.log"),
    )?;
    let mut agents = Vec::new();
    for r in &robots {
        let mut cmd = Command::new(&agent_bin);
        cmd.args(["run", "--robot", &r.name, "--planner", r.planner.name()])
            .args(["--namespace", &r.name, "--map-name", r.map.name()])
            .arg("--spool")
            .arg(dir.join("spool").join(&r.name))
            .args(["--connect", &endpoint, "--no-multicast-scouting"])
            // The simulator decides timeouts (per task) and says so with a run event.
            .args(["--run-timeout", "1000000"])
            // Poses through TF (the agent's default), distances as MRPB measures them: from
            // what the robot sees, its local costmap; contacts from the robot's bumper.
            .args(["--distance-from", "local-costmap"])
            .args(["--contact-topic", "bumper"])
            .env("RUST_LOG", "info");
        agents.push(Process::spawn(
            &r.name,
            &mut cmd,
            &logs.join(format!("{}.log", r.name)),
        )?);
    }

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let zenoh = ZenohArgs {
        connect: vec![endpoint.clone()],
        no_multicast_scouting: true,
        ..ZenohArgs::default()
    };
    let collected = runtime.block_on(async {
        let client = zenoh.open().await?;
        // Every agent up, and the aggregator.
        let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
        for key in robots
            .iter()
            .map(|r| fleet_proto::keys::robot_alive("fleet", &r.name))
            .chain([fleet_proto::keys::aggregator_alive("fleet", "demo")])
        {
            loop {
                let replies = client
                    .liveliness()
                    .get(&key)
                    .await
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                if replies.recv_async().await.is_ok() {
                    break;
                }
                if tokio::time::Instant::now() > deadline {
                    anyhow::bail!("{key} did not come up in 60 s (see {})", logs.display());
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
        // Progress: every report the agents publish.
        let (rtx, rrx) = flume::unbounded::<RunReport>();
        let _reports = client
            .declare_subscriber(fleet_proto::keys::all_reports("fleet"))
            .callback(move |s| {
                if let Ok(r) = serde_json::from_slice(&s.payload().to_bytes()) {
                    let _ = rtx.send(r);
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;

        let (dtx, drx) = flume::unbounded();
        let mut drivers = Vec::new();
        for robot in robots.clone() {
            let session = zenoh.open().await?;
            let dtx = dtx.clone();
            drivers.push(tokio::spawn(async move {
                let result = fleet::drive(session.clone(), robot, dtx).await;
                let _ = session.close().await;
                result
            }));
        }
        drop(dtx);
        let mut seen = std::collections::BTreeSet::new();
        // Columns as wide as the longest robot, planner and map name the fleet has.
        let robot_width = robots.iter().map(|r| r.name.chars().count()).max().unwrap_or(8);
        let planner_width = robots.iter().map(|r| r.planner.name().len()).max().unwrap_or(4);
        let map_width = robots.iter().map(|r| r.map.name().chars().count()).max().unwrap_or(8);
        let count_width = total.to_string().len();
        let mut finished_driving = false;
        // The simulator's judge and the agents' reports, by robot and task.
        let mut judged = std::collections::BTreeMap::new();
        let mut reported = std::collections::BTreeMap::new();
        while seen.len() < total {
            tokio::select! {
                done = drx.recv_async(), if !finished_driving => {
                    match done {
                        Ok(d) => {
                            judged.insert(
                                (d.robot.clone(), format!("{}/{}", d.map, d.task)),
                                Outcome::from(d.outcome),
                            );
                        }
                        Err(_) => finished_driving = true,
                    }
                }
                report = rrx.recv_async() => {
                    let Ok(r) = report else { break };
                    if seen.insert((r.robot.clone(), r.run_id.clone())) {
                        reported.insert((r.robot.clone(), r.task_or_unknown().to_owned()), r.outcome);
                        let m = &r.metrics;
                        let f = fleet_edge::format::cell;
                        println!(
                            "[{:>count_width$}/{total}] {:<robot_width$} {:<planner_width$} {:<map_width$} {:<8} {:>8} s  closest {:>6} m  in danger {:>6} %",
                            seen.len(),
                            visible(&r.robot),
                            visible(&r.planner),
                            visible(r.map.as_deref().unwrap_or("-")),
                            r.outcome.name(),
                            f(m.travel_time),
                            f(m.min_obstacle_distance),
                            f(m.time_in_danger),
                        );
                    }
                }
                _ = tokio::time::sleep(Duration::from_secs(30)), if finished_driving => {
                    println!("warning: {} of {total} reports arrived", seen.len());
                    break;
                }
            }
        }
        for d in drivers {
            d.await.context("a robot failed")??;
        }
        while let Ok(d) = drx.try_recv() {
            judged.insert((d.robot.clone(), format!("{}/{}", d.map, d.task)), Outcome::from(d.outcome));
        }
        // The agents report what the robots' own stacks said: any difference is shown.
        for ((robot, task), agent) in &reported {
            match judged.get(&(robot.clone(), task.clone())) {
                Some(sim) if sim != agent => println!(
                    "outcome differs: {robot} {task}: the agent reported {agent}, the simulator judged {sim}"
                ),
                _ => {}
            }
        }
        // Wait until the aggregator has collected every run.
        let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
        let mut collected = 0;
        while tokio::time::Instant::now() < deadline {
            if let Ok(replies) = client.get("fleet/stats").await {
                if let Ok(reply) = replies.recv_async().await {
                    if let Ok(sample) = reply.result() {
                        if let Ok(s) = serde_json::from_slice::<FleetStats>(&sample.payload().to_bytes()) {
                            collected = s.runs;
                            if collected as usize >= seen.len() {
                                break;
                            }
                        }
                    }
                }
            }
            tokio::time::sleep(Duration::from_millis(300)).await;
        }
        let _ = client.close().await;
        anyhow::Ok(collected)
    })?;

    println!(
        "\nPer-planner statistics, as `fleet-aggregator stats` answers them ({collected} runs):"
    );
    let quiet = std::env::var("RUST_LOG").unwrap_or_else(|_| QUIET_LOG.to_owned());
    // What the programs say on stderr (which aggregator answered, the report's file) goes to
    // their log, so that the demo's own lines say it once, in order.
    let cli_log = || -> anyhow::Result<Stdio> {
        let path = logs.join("cli.log");
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map(Stdio::from)
            .with_context(|| format!("cannot open {}", path.display()))
    };
    let status = Command::new(&aggregator_bin)
        .args(["stats", "--connect", &endpoint, "--no-multicast-scouting"])
        .env("RUST_LOG", &quiet)
        .stderr(cli_log()?)
        .status()
        .context("cannot run fleet-aggregator stats")?;
    println!(
        "\nSocial navigation, per planner (`fleet-aggregator stats --group-by planner --metrics social`):"
    );
    let social = Command::new(&aggregator_bin)
        .args([
            "stats",
            "--group-by",
            "planner",
            "--metrics",
            "social",
            "--connect",
            &endpoint,
            "--no-multicast-scouting",
        ])
        .env("RUST_LOG", &quiet)
        .stderr(cli_log()?)
        .status()
        .context("cannot run fleet-aggregator stats --group-by planner")?;
    println!("\nPaired comparison of the planners on the same tasks, as `fleet-aggregator compare` answers it:");
    let compared = Command::new(&aggregator_bin)
        .args(["compare", "--connect", &endpoint, "--no-multicast-scouting"])
        .env("RUST_LOG", &quiet)
        .stderr(cli_log()?)
        .status()
        .context("cannot run fleet-aggregator compare")?;
    for a in &mut agents {
        a.stop(nix::sys::signal::Signal::SIGTERM);
    }
    aggregator.stop(nix::sys::signal::Signal::SIGINT);
    // The HTML report of the archived session, with the maps the robots drove on.
    let html = dir.join("report.html");
    let reported = Command::new(&aggregator_bin)
        .arg("report")
        .arg(&archive)
        .arg("--html")
        .arg(&html)
        .arg("--maps")
        .arg(&maps_dir)
        .env("RUST_LOG", &quiet)
        .stdout(Stdio::null())
        .stderr(cli_log()?)
        .status()
        .context("cannot run fleet-aggregator report")?;
    if reported.success() {
        println!("\nHTML report of the session: {}", html.display());
    } else {
        println!(
            "\nwarning: the HTML report could not be written (see {})",
            logs.join("cli.log").display()
        );
    }
    println!("MCAP archive of the session: {}", archive.display());
    println!("logs: {}", logs.display());
    Ok(
        if status.success() && social.success() && compared.success() && reported.success() {
            std::process::ExitCode::SUCCESS
        } else {
            std::process::ExitCode::FAILURE
        },
    )
}
