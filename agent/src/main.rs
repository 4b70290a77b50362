//! `fleet-agent`: the robot-side program of fleet-eval.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use fleet_agent::distance::DistanceField;
use fleet_agent::evaluate::evaluate_log;
use fleet_agent::map::{OccupancyGrid, UnknownCells};
use fleet_agent::output::{render, Format};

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

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("fleet-agent: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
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
                Some(path) => {
                    let grid = OccupancyGrid::load_yaml(path)
                        .with_context(|| format!("cannot load the map {}", path.display()))?;
                    let unknown = if unknown_is_obstacle {
                        UnknownCells::Obstacle
                    } else {
                        UnknownCells::Free
                    };
                    Some(DistanceField::from_grid(&grid, unknown))
                }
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
