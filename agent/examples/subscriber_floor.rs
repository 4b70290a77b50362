//! The floor under the agent's CPU figure: a Zenoh session, with the agent's Zenoh runtimes,
//! that subscribes to a robot's topics as the agent does and does nothing with what arrives. `scripts/measure-agent.sh --floor`
//! measures it beside `robot_rates`, so the agent's share can be read against Zenoh's own.
//!
//! ```sh
//! cargo run --release -p fleet-agent --example subscriber_floor -- tcp/127.0.0.1:7447 bot1
//! ```
//! (endpoint to connect to, namespace). It runs until interrupted.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use fleet_core::topics::{KeyFormat, Topic, TopicNames};
use fleet_edge::ZenohArgs;

fn main() -> anyhow::Result<()> {
    fleet_agent::live::use_agent_zenoh_runtime();
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(subscribe())
}

async fn subscribe() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let endpoint = args
        .get(1)
        .cloned()
        .unwrap_or_else(|| "tcp/127.0.0.1:7447".into());
    let ns = args.get(2).cloned().unwrap_or_else(|| "bot1".into());
    let zenoh = ZenohArgs {
        connect: vec![endpoint],
        no_multicast_scouting: true,
        ..ZenohArgs::default()
    };
    let session = zenoh.open().await?;
    let bytes = Arc::new(AtomicU64::new(0));
    let mut subscribers = Vec::new();
    // Every topic the agent can read, on the keys the agent derives (the bridge's).
    let names = TopicNames::default();
    for topic in Topic::ALL {
        let key = KeyFormat::Bridge.subscription(&names.resolve(&ns, topic));
        let bytes = bytes.clone();
        subscribers.push(
            session
                .declare_subscriber(key)
                .callback(move |sample| {
                    bytes.fetch_add(sample.payload().len() as u64, Ordering::Relaxed);
                })
                .await
                .map_err(|e| anyhow::anyhow!("cannot subscribe: {e}"))?,
        );
    }
    tokio::signal::ctrl_c().await?;
    println!("{} bytes received", bytes.load(Ordering::Relaxed));
    Ok(())
}
