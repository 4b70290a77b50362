//! # fleet-edge
//!
//! What every fleet-eval program (`fleet-agent`, `fleet-aggregator`, `fleet-sim`) shares at
//! its edge: Zenoh session settings (`--connect`, `--listen`, `--mode`, `--config
//! ZENOH.json5`, `--no-multicast-scouting`), logging through `tracing` (`RUST_LOG`),
//! waiting for SIGINT or SIGTERM, and how numbers are written for people and for programs
//! ([`format`]). The sans-IO core (`fleet-core`) never depends on it.
//!
//! ```no_run
//! # async fn run() -> Result<(), fleet_edge::NetError> {
//! // Two programs on one machine: one listens on loopback, the other connects to it.
//! let session = fleet_edge::ZenohArgs::loopback(Some(7447), &[]).open().await?;
//! fleet_edge::shutdown_signal().await;
//! session.close().await.ok();
//! # Ok(()) }
//! ```

use std::path::PathBuf;

pub mod format;

/// Zenoh settings from the command line.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// A Zenoh endpoint to connect to, e.g. tcp/10.0.0.5:7447 (repeatable).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// A Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Zenoh mode: `peer` (the default) talks to peers directly; `client` goes through a router.
    #[arg(long, value_name = "MODE", value_parser = ["peer", "client"])]
    pub mode: Option<String>,
    /// A Zenoh JSON5 configuration file (TLS, authentication, ...); the options above are
    /// applied on top of it.
    #[arg(long = "config", value_name = "ZENOH.json5")]
    pub config: Option<PathBuf>,
    /// Turn off multicast scouting (peers are then found only through --connect/--listen).
    #[arg(long)]
    pub no_multicast_scouting: bool,
    /// The largest message the session takes in, bytes (Zenoh's
    /// `transport/link/rx/max_message_size`, 1 GiB by default): set by a program whose
    /// messages are small, so that no peer makes it hold a huge one. Not a flag.
    #[arg(skip)]
    pub max_message_size: Option<usize>,
}

/// Why the Zenoh settings were refused.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    #[error("cannot read the Zenoh config {path}: {reason}")]
    ConfigFile { path: PathBuf, reason: String },
    #[error("bad Zenoh setting {key} = {value}: {reason}")]
    Setting {
        key: &'static str,
        value: String,
        reason: String,
    },
    #[error("cannot open the Zenoh session: {0}")]
    Open(String),
}

impl ZenohArgs {
    /// Settings for a test or a demo on one machine: listen or connect on loopback, no
    /// multicast scouting.
    pub fn loopback(listen: Option<u16>, connect: &[u16]) -> ZenohArgs {
        ZenohArgs {
            listen: listen
                .map(|p| format!("tcp/127.0.0.1:{p}"))
                .into_iter()
                .collect(),
            connect: connect
                .iter()
                .map(|p| format!("tcp/127.0.0.1:{p}"))
                .collect(),
            no_multicast_scouting: true,
            ..ZenohArgs::default()
        }
    }

    /// The Zenoh configuration these settings describe.
    pub fn to_config(&self) -> Result<zenoh::Config, NetError> {
        let mut config = match &self.config {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| NetError::ConfigFile {
                path: path.clone(),
                reason: e.to_string(),
            })?,
            None => zenoh::Config::default(),
        };
        let mut set = |key: &'static str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| NetError::Setting {
                    key,
                    value,
                    reason: e.to_string(),
                })
        };
        if let Some(mode) = &self.mode {
            set("mode", format!("{mode:?}"))?;
        }
        if !self.connect.is_empty() {
            set("connect/endpoints", json_list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            set("listen/endpoints", json_list(&self.listen))?;
        }
        if self.no_multicast_scouting {
            set("scouting/multicast/enabled", "false".into())?;
        }
        if let Some(bytes) = self.max_message_size {
            set("transport/link/rx/max_message_size", bytes.to_string())?;
        }
        Ok(config)
    }

    /// What a session with these settings lets in, when that is more than the fleet: with
    /// multicast scouting on and no configuration file (no TLS, no authentication), any host
    /// of the local network can join as a peer, publish under any robot's name and read
    /// everything. `None` when scouting is off or a configuration file decides.
    pub fn open_door(&self, config: &zenoh::Config) -> Option<String> {
        if self.config.is_some() {
            return None;
        }
        let multicast = config
            .get_json("scouting/multicast/enabled")
            .map(|v| v.trim() != "false")
            .unwrap_or(true);
        multicast.then(|| {
            "Zenoh multicast scouting is on and no --config was given: any host on this \
             network can join as a peer, publish and read (no TLS, no authentication). Use \
             --no-multicast-scouting with --listen/--connect, or the secured configs in config/"
                .to_owned()
        })
    }

    /// Opens a Zenoh session with these settings, saying in the log what it lets in.
    pub async fn open(&self) -> Result<zenoh::Session, NetError> {
        let config = self.to_config()?;
        if let Some(warning) = self.open_door(&config) {
            tracing::warn!("{warning}");
        }
        zenoh::open(config)
            .await
            .map_err(|e| NetError::Open(e.to_string()))
    }
}

/// Logs to standard error through `tracing`, filtered by `RUST_LOG` (default: warnings).
pub fn init_logging() {
    init_logging_or("warn");
}

/// Logs to standard error through `tracing`, filtered by `RUST_LOG`, or by `default` when it
/// is not set (`warn,zenoh=error` keeps Zenoh's own start-up warnings out of a demo).
pub fn init_logging_or(default: &str) {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default)),
        )
        .with_writer(std::io::stderr)
        .init();
}

/// Resolves on SIGINT (Ctrl-C) or, on Unix, SIGTERM.
pub async fn shutdown_signal() {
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

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).unwrap_or_else(|_| "[]".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_land_in_the_config() {
        let args = ZenohArgs {
            mode: Some("client".into()),
            ..ZenohArgs::loopback(Some(7000), &[7001])
        };
        let config = args.to_config().unwrap();
        let json = format!("{config}");
        assert!(json.contains("tcp/127.0.0.1:7000"), "{json}");
        assert!(json.contains("tcp/127.0.0.1:7001"), "{json}");
        assert!(json.contains("\"client\""), "{json}");
        let args = ZenohArgs {
            max_message_size: Some(1 << 22),
            ..ZenohArgs::default()
        };
        let config = args.to_config().unwrap();
        assert_eq!(
            config
                .get_json("transport/link/rx/max_message_size")
                .ok()
                .as_deref(),
            Some("4194304")
        );
    }

    #[test]
    fn bad_settings_are_errors() {
        let args = ZenohArgs {
            connect: vec!["not an endpoint".into()],
            ..ZenohArgs::default()
        };
        assert!(args.to_config().is_err());
        let args = ZenohArgs {
            config: Some("/nonexistent/zenoh.json5".into()),
            ..ZenohArgs::default()
        };
        let err = args.to_config().unwrap_err();
        assert!(
            err.to_string().contains("/nonexistent/zenoh.json5"),
            "{err}"
        );
    }

    #[test]
    fn the_default_mode_says_it_lets_the_network_in() {
        let open = ZenohArgs::default();
        let config = open.to_config().unwrap();
        let warning = open
            .open_door(&config)
            .expect("multicast scouting is on by default");
        assert!(warning.contains("any host on this network"), "{warning}");
        let closed = ZenohArgs::loopback(Some(7447), &[]);
        assert_eq!(closed.open_door(&closed.to_config().unwrap()), None);
    }
}
