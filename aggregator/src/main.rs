//! `fleet-aggregator`: collects runs from many robots (not built yet).

use clap::Parser;

/// Collects run reports from every robot of a fleet, archives them to MCAP and answers
/// per-planner statistics over Zenoh. This version has no command yet.
#[derive(Parser)]
#[command(name = "fleet-aggregator", version)]
struct Cli {}

fn main() -> anyhow::Result<()> {
    Cli::parse();
    anyhow::bail!(
        "fleet-aggregator has no command yet: the aggregator is not built in this version"
    )
}
