//! `fleet-aggregator`: collects runs from a fleet, archives them, serves statistics.

use std::process::ExitCode;

use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use fleet_agent::net::ZenohArgs;
use fleet_aggregator::collect::{self, CollectorOptions};
use fleet_aggregator::table::{render, StatsFormat};
use fleet_proto::report::RunReport;
use fleet_proto::stats::{FleetStats, StatsFilter};
use zenoh::query::{ConsolidationMode, QueryTarget};

/// Collects the run reports of every robot of a fleet over Zenoh, records each evaluation
/// session to MCAP, and answers per-planner statistics to any Zenoh client.
#[derive(Parser)]
#[command(name = "fleet-aggregator", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Collects reports and live records, acknowledges each report once archived, serves
    /// `<prefix>/stats`, `<prefix>/stats/<planner>` and `<prefix>/runs/<robot>/<run_id>`.
    Run(Box<RunArgs>),
    /// Asks the running aggregators for fleet statistics and prints them.
    Stats(Box<StatsArgs>),
}

#[derive(clap::Args)]
struct RunArgs {
    /// This aggregator's name, in its liveliness token and acknowledgements.
    #[arg(long, default_value = "main")]
    name: String,
    /// The prefix of every fleet key.
    #[arg(long, default_value = "fleet")]
    prefix: String,
    /// How often to ask the agents' spools for reports not seen yet, seconds.
    #[arg(long, default_value_t = 10.0, value_name = "S")]
    resync: f64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

#[derive(clap::Args)]
struct StatsArgs {
    /// Only these planners (repeatable, or comma-separated).
    #[arg(long)]
    planner: Vec<String>,
    /// Only these maps.
    #[arg(long)]
    map: Vec<String>,
    /// Only these robots.
    #[arg(long)]
    robot: Vec<String>,
    /// Only these outcomes (reached, collided, timeout, aborted).
    #[arg(long)]
    outcome: Vec<String>,
    /// Only runs started since (RFC 3339, or seconds since the Unix epoch).
    #[arg(long)]
    since: Option<String>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = StatsFormat::Table)]
    format: StatsFormat,
    /// The prefix of every fleet key.
    #[arg(long, default_value = "fleet")]
    prefix: String,
    /// How long to wait for the aggregators' answers, seconds.
    #[arg(long, default_value_t = 5.0, value_name = "S")]
    timeout: f64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

impl StatsArgs {
    fn parameters(&self) -> Vec<(&'static str, String)> {
        let mut p = Vec::new();
        for (name, values) in [
            ("planner", &self.planner),
            ("map", &self.map),
            ("robot", &self.robot),
            ("outcome", &self.outcome),
        ] {
            for v in values {
                p.push((name, v.clone()));
            }
        }
        if let Some(since) = &self.since {
            p.push(("since", since.clone()));
        }
        p
    }
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

fn run(args: RunArgs) -> anyhow::Result<ExitCode> {
    if !(args.resync.is_finite() && args.resync > 0.0) {
        anyhow::bail!(
            "--resync must be a number of seconds above 0, got {}",
            args.resync
        );
    }
    let mut options = CollectorOptions::new(&args.name);
    options.prefix = args.prefix.clone();
    options.resync_period = Duration::from_secs_f64(args.resync);
    runtime()?.block_on(async {
        let session = args.zenoh.open().await?;
        let shared = collect::run(session.clone(), options, None, shutdown_signal()).await?;
        let runs = shared.index.lock().map(|i| i.len()).unwrap_or(0);
        tracing::info!("stopping with {runs} runs collected");
        let _ = session.close().await;
        anyhow::Ok(())
    })?;
    Ok(ExitCode::SUCCESS)
}

/// Asks `<prefix>/stats` of every aggregator. With one answer, that is the fleet's statistics.
/// With several (one aggregator per site, say), their runs may overlap: the statistics are
/// then recomputed from the union of their runs (`<prefix>/runs/**`), each `(robot, run_id)`
/// counted once.
fn stats(args: StatsArgs) -> anyhow::Result<ExitCode> {
    let params = args.parameters();
    let filter = StatsFilter::from_query(params.iter().map(|(k, v)| (*k, v.as_str())))
        .context("bad filter")?;
    let timeout = Duration::from_secs_f64(args.timeout.max(0.1));
    let stats = runtime()?.block_on(async {
        let session = args.zenoh.open().await?;
        let selector = format!("{}/stats?{}", args.prefix, filter.to_query_string());
        let replies = session
            .get(&selector)
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .timeout(timeout)
            .await
            .map_err(|e| anyhow::anyhow!("cannot query {selector}: {e}"))?;
        let mut answers: Vec<FleetStats> = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Ok(sample) => match serde_json::from_slice(&sample.payload().to_bytes()) {
                    Ok(s) => answers.push(s),
                    Err(e) => tracing::warn!("an aggregator's answer is not statistics: {e}"),
                },
                Err(e) => {
                    let why = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                    anyhow::bail!("the aggregator refused the query: {why}");
                }
            }
        }
        let stats = match answers.len() {
            0 => anyhow::bail!(
                "no aggregator answered on {}/stats within {:.1} s",
                args.prefix,
                timeout.as_secs_f64()
            ),
            1 => answers.remove(0),
            _ => {
                let runs = format!("{}/runs/**", args.prefix);
                let replies = session
                    .get(&runs)
                    .target(QueryTarget::All)
                    .consolidation(ConsolidationMode::None)
                    .timeout(timeout)
                    .await
                    .map_err(|e| anyhow::anyhow!("cannot query {runs}: {e}"))?;
                let mut reports: Vec<RunReport> = Vec::new();
                while let Ok(reply) = replies.recv_async().await {
                    if let Ok(sample) = reply.result() {
                        if let Ok(r) = serde_json::from_slice(&sample.payload().to_bytes()) {
                            reports.push(r);
                        }
                    }
                }
                FleetStats::from_reports(&filter, &reports)
            }
        };
        let _ = session.close().await;
        anyhow::Ok(stats)
    })?;
    print!("{}", render(args.format, &stats));
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => run(*args),
        Command::Stats(args) => stats(*args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("fleet-aggregator: {e:#}");
            ExitCode::FAILURE
        }
    }
}
