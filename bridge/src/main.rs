//! zenoh-bridge-ros2dds for the end-to-end tests: a Zenoh router carrying the `ros2dds`
//! plugin, which bridges a ROS 2 robot's DDS topics (and actions, services) to Zenoh keys.
//!
//! It does what the official bridge's main does for the settings the tests need: a Zenoh
//! config from the command line, timestamping on (the publication cache of transient-local
//! routes needs it), the admin space and plugin loading on, the plugin declared statically.
//! Everything stays on loopback: one listen endpoint, multicast scouting off, and the DDS
//! side limited to this host (`ros_automatic_discovery_range`).

use anyhow::{anyhow, Context, Result};
use clap::Parser;
use zenoh::internal::plugins::PluginsManager;
use zenoh::internal::runtime::RuntimeBuilder;
use zenoh::Config;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "zenoh-bridge-ros2dds (the ros2dds plugin in a Zenoh router), for tests"
)]
struct Args {
    /// Zenoh endpoint to listen on, e.g. `tcp/127.0.0.1:7447`.
    #[arg(long)]
    listen: String,
    /// Zenoh endpoints to connect to.
    #[arg(long)]
    connect: Vec<String>,
    /// The DDS domain id of the robot.
    #[arg(long, default_value_t = 0)]
    domain: u32,
    /// ROS namespace the bridge puts in front of every key (none by default).
    #[arg(long)]
    namespace: Option<String>,
    /// Which DDS participants the bridge discovers: `LOCALHOST`, `SUBNET`, `OFF`, ...
    #[arg(long, default_value = "LOCALHOST")]
    ros_automatic_discovery_range: String,
}

fn insert(config: &mut Config, key: &str, value: serde_json::Value) -> Result<()> {
    config
        .insert_json5(key, &value.to_string())
        .map_err(|e| anyhow!("zenoh config `{key}` = {value}: {e}"))
}

fn config_of(args: &Args) -> Result<Config> {
    let mut config = Config::default();
    insert(&mut config, "mode", "router".into())?;
    insert(
        &mut config,
        "listen/endpoints",
        vec![args.listen.clone()].into(),
    )?;
    insert(
        &mut config,
        "connect/endpoints",
        args.connect.clone().into(),
    )?;
    insert(&mut config, "scouting/multicast/enabled", false.into())?;
    insert(&mut config, "timestamping/enabled", true.into())?;
    insert(&mut config, "adminspace/enabled", true.into())?;
    insert(&mut config, "plugins_loading/enabled", true.into())?;
    insert(&mut config, "plugins/ros2dds/domain", args.domain.into())?;
    insert(
        &mut config,
        "plugins/ros2dds/ros_automatic_discovery_range",
        args.ros_automatic_discovery_range.clone().into(),
    )?;
    if let Some(namespace) = &args.namespace {
        insert(
            &mut config,
            "plugins/ros2dds/namespace",
            namespace.clone().into(),
        )?;
    }
    Ok(config)
}

#[tokio::main]
async fn main() -> Result<()> {
    zenoh::init_log_from_env_or("z=info");
    let args = Args::parse();
    let config = config_of(&args)?;

    let mut plugins = PluginsManager::static_plugins_only();
    plugins.declare_static_plugin::<zenoh_plugin_ros2dds::ROS2Plugin, &str>("ros2dds", true);
    let mut runtime = RuntimeBuilder::new(config)
        .plugins_manager(plugins)
        .build()
        .await
        .map_err(|e| anyhow!("building the Zenoh runtime: {e}"))?;
    runtime
        .start()
        .await
        .map_err(|e| anyhow!("starting the Zenoh runtime on {}: {e}", args.listen))?;
    tracing::info!(
        "bridge listening on {}, DDS domain {}",
        args.listen,
        args.domain
    );

    tokio::signal::ctrl_c()
        .await
        .context("waiting for Ctrl-C")?;
    Ok(())
}
