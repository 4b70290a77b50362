//! `fleet-sim`: a simulated fleet (not built yet).

use clap::Parser;

/// Simulated robots with real local planners on the MRPB maps. This version has no command
/// yet.
#[derive(Parser)]
#[command(name = "fleet-sim", version)]
struct Cli {}

fn main() -> anyhow::Result<()> {
    Cli::parse();
    anyhow::bail!("fleet-sim has no command yet: the simulator is not built in this version")
}
