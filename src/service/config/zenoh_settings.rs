//! How to open a Zenoh session (the service's or a vehicle's): [`ZenohSettings`] (the
//! `[zenoh]` table of the config file) and the flags that override it ([`ZenohArgs`]).
//! Plain configuration: it knows the Zenoh library's configuration format, not the
//! service's Zenoh transport (`super::super::zenoh`), which reads it.

use ::zenoh::Session;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Default key prefix.
pub const DEFAULT_PREFIX: &str = "pursuit";

/// `connect.timeout_ms` unless the config file sets one: -1 (retry until connected)
/// in every mode; Zenoh's own default is 0 (one attempt) for clients.
const CONNECT_TIMEOUT_MS: &str = "{ router: -1, peer: -1, client: -1 }";

/// The Zenoh node's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// Peer-to-peer: no router needed (the default).
    #[default]
    Peer,
    /// Connects to one router (`--zenoh-connect`).
    Client,
    /// A router itself (meshes sites, serves clients).
    Router,
}

impl ZenohMode {
    /// The name Zenoh's configuration uses.
    pub fn as_str(&self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
            ZenohMode::Router => "router",
        }
    }
}

fn default_true() -> bool {
    true
}

fn default_prefix() -> String {
    DEFAULT_PREFIX.to_string()
}

/// How to open the service's (or a vehicle's) Zenoh session.
///
/// Order of precedence when building the [`::zenoh::Config`]: the Zenoh JSON5
/// `config_file` (routers, TLS, user/password auth, anything Zenoh supports) is the
/// base; `mode`, `listen`, `connect` and `multicast_scouting` override it when set.
/// Without a file the base is Zenoh's default (peer, multicast scouting on).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ZenohSettings {
    /// Whether the service runs a Zenoh transport at all.
    #[serde(default = "default_true")]
    pub enabled: bool,
    /// `peer` (default), `client` or `router`; `None` keeps the config file's.
    pub mode: Option<ZenohMode>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to (routers or peers), e.g. `tcp/10.0.0.2:7447`.
    pub connect: Vec<String>,
    /// A Zenoh JSON5 configuration file.
    pub config_file: Option<PathBuf>,
    /// UDP multicast scouting; `None` keeps the file's (or Zenoh's default, on).
    pub multicast_scouting: Option<bool>,
    /// Gossip scouting (peers learning of each other through the peers they are
    /// connected to, then connecting directly); `None` keeps the file's (or Zenoh's
    /// default, on).
    pub gossip: Option<bool>,
    /// Key prefix (no wildcards), default `pursuit`.
    #[serde(default = "default_prefix")]
    pub prefix: String,
    /// Publisher threads of the service's transport (1–64); `None`: 2.
    pub publishers: Option<usize>,
    /// The service's master plan-signing key file (hex, `crate::wire::signing`):
    /// every published plan is signed with the vehicle's key derived from it. `None`:
    /// plans carry the epoch only (open development profile).
    pub plan_signing_key: Option<PathBuf>,
    /// Scale-out: share the prefix with other instances (replicated registrations and
    /// missions, each vehicle replanned by one live instance; `api/zenoh.md`).
    pub scale_out: bool,
    /// This instance's id under scale-out (1–64 characters of `A–Z a–z 0–9 _ - .`);
    /// `None`: the Zenoh session id.
    pub instance_id: Option<String>,
}

/// Batches in each link's transmit queue of priority `DataHigh` (plans) when no Zenoh
/// config file is given (Zenoh's default: 2; at most 16 batches of 64 KiB, allocated
/// as needed).
pub const PLAN_QUEUE_BATCHES: usize = 16;

impl Default for ZenohSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            mode: None,
            listen: Vec::new(),
            connect: Vec::new(),
            config_file: None,
            multicast_scouting: None,
            gossip: None,
            prefix: default_prefix(),
            publishers: None,
            plan_signing_key: None,
            scale_out: false,
            instance_id: None,
        }
    }
}

impl ZenohSettings {
    /// A peer with multicast scouting off that only listens on `tcp/127.0.0.1:{port}`
    /// (tests, the demo).
    pub fn loopback_listener(port: u16) -> Self {
        Self {
            mode: Some(ZenohMode::Peer),
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            multicast_scouting: Some(false),
            ..Self::default()
        }
    }

    /// A peer with multicast and gossip scouting off that connects to
    /// `tcp/127.0.0.1:{port}` only (tests, the demo): it talks to the listener and to
    /// no other peer of it (with gossip on, peers of one listener find each other and
    /// connect directly, so one peer's stalled link could carry another's samples).
    pub fn loopback_connector(port: u16) -> Self {
        Self {
            mode: Some(ZenohMode::Peer),
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            multicast_scouting: Some(false),
            gossip: Some(false),
            ..Self::default()
        }
    }

    /// Checks the prefix is a usable key expression without wildcards.
    ///
    /// # Errors
    /// When it is empty, has wildcards or is not a valid key expression.
    pub fn validate(&self) -> anyhow::Result<()> {
        if let Some(n) = self.publishers {
            if !(1..=64).contains(&n) {
                anyhow::bail!("zenoh publishers must lie in [1, 64], got {n}");
            }
        }
        if let Some(id) = &self.instance_id {
            if !self.scale_out {
                anyhow::bail!(
                    "--instance-id (`instance_id`) needs --scale-out (`scale_out = true`)"
                );
            }
            validate_instance_id(id)?;
        }
        validate_prefix(&self.prefix)
    }

    /// Builds the Zenoh configuration.
    ///
    /// # Errors
    /// When the config file cannot be read or parsed, or a value is rejected by Zenoh
    /// (bad endpoint syntax).
    pub fn to_config(&self) -> anyhow::Result<::zenoh::Config> {
        self.validate()?;
        let mut config = match &self.config_file {
            Some(path) => ::zenoh::Config::from_file(path).map_err(|e| {
                anyhow::anyhow!("reading Zenoh config file {}: {e}", path.display())
            })?,
            None => ::zenoh::Config::default(),
        };
        let file_sets_timeout = matches!(
            config.get_json("connect/timeout_ms").as_deref(),
            Ok(v) if v != "null"
        );
        let mut set = |key: &str, value: String| -> anyhow::Result<()> {
            config
                .insert_json5(key, &value)
                .map_err(|e| anyhow::anyhow!("Zenoh config `{key}` = {value}: {e}"))
        };
        if let Some(mode) = self.mode {
            set("mode", json_string(mode.as_str()))?;
        }
        if !self.listen.is_empty() {
            set("listen/endpoints", json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            set("connect/endpoints", json_list(&self.connect))?;
        }
        if let Some(on) = self.multicast_scouting {
            set("scouting/multicast/enabled", on.to_string())?;
        }
        // Plans travel at priority `DataHigh` (see the service's publishers), whose
        // transmit queue holds 2 batches in Zenoh's default: on a busy host (every core
        // solving) a healthy link's queue is often still full when the next plan comes,
        // and a congestion-`Drop` plan is then lost. A config file's queue sizes win.
        if self.config_file.is_none() {
            set(
                "transport/link/tx/queue/size/data_high",
                PLAN_QUEUE_BATCHES.to_string(),
            )?;
        }
        if let Some(on) = self.gossip {
            set("scouting/gossip/enabled", on.to_string())?;
        }
        // A client keeps retrying its routers (back-off 1 s → 4 s) until one answers,
        // as peers and routers do, instead of Zenoh's default of giving up at once: a
        // service or vehicle started before its router (compose, systemd) just waits.
        // A `connect.timeout_ms` of the config file wins.
        if !file_sets_timeout {
            set("connect/timeout_ms", CONNECT_TIMEOUT_MS.to_string())?;
        }
        Ok(config)
    }

    /// Opens a session with [`Self::to_config`]. A client waits (retrying) until it
    /// reaches one of its routers, unless its config file sets `connect.timeout_ms`.
    ///
    /// # Errors
    /// When the configuration is invalid or Zenoh cannot start (e.g. the listen port
    /// is taken, or a client with a finite `connect.timeout_ms` finds no router).
    pub async fn open(&self) -> anyhow::Result<Session> {
        let config = self.to_config()?;
        ::zenoh::open(config)
            .await
            .map_err(|e| anyhow::anyhow!("opening the Zenoh session: {e}"))
    }
}

fn json_string(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::from(items.to_vec()).to_string()
}

pub fn validate_prefix(prefix: &str) -> anyhow::Result<()> {
    if prefix.is_empty() {
        anyhow::bail!("Zenoh key prefix must not be empty");
    }
    if prefix.contains(['*', '$', '?', '#']) {
        anyhow::bail!("Zenoh key prefix `{prefix}` must not contain wildcards or `?#$`");
    }
    ::zenoh::key_expr::KeyExpr::try_from(prefix.to_string())
        .map_err(|e| anyhow::anyhow!("Zenoh key prefix `{prefix}`: {e}"))?;
    Ok(())
}

/// Checks a scale-out instance id: 1–64 characters of `A–Z a–z 0–9 _ - .` (one key
/// chunk of `P/services/{id}`).
///
/// # Errors
/// Naming the offending id.
pub fn validate_instance_id(id: &str) -> anyhow::Result<()> {
    let ok = (1..=64).contains(&id.len())
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'));
    if !ok {
        anyhow::bail!(
            "instance id `{id}` (--instance-id): 1-64 characters of A-Z a-z 0-9 _ - . expected"
        );
    }
    Ok(())
}

/// The Zenoh flags of `pursuit serve` (and of `vehicle-bridge`): flatten into a clap
/// command and [`apply`](Self::apply) them over the config file's [`ZenohSettings`].
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh mode: peer (default, no router needed), client or router.
    #[arg(long = "zenoh-mode", env = "PURSUIT_ZENOH_MODE", value_enum)]
    pub zenoh_mode: Option<ZenohMode>,
    /// Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(
        long = "zenoh-listen",
        env = "PURSUIT_ZENOH_LISTEN",
        value_name = "ENDPOINT",
        value_delimiter = ','
    )]
    pub zenoh_listen: Vec<String>,
    /// Zenoh endpoint (router or peer) to connect to, e.g. tcp/10.0.0.2:7447
    /// (repeatable).
    #[arg(
        long = "zenoh-connect",
        env = "PURSUIT_ZENOH_CONNECT",
        value_name = "ENDPOINT",
        value_delimiter = ','
    )]
    pub zenoh_connect: Vec<String>,
    /// Zenoh JSON5 configuration file (routers, TLS, user/password auth); the flags
    /// above override it.
    #[arg(
        long = "zenoh-config",
        env = "PURSUIT_ZENOH_CONFIG",
        value_name = "FILE"
    )]
    pub zenoh_config: Option<PathBuf>,
    /// Turn UDP multicast scouting off (then peers only meet through explicit
    /// endpoints).
    #[arg(long = "no-multicast-scouting", env = "PURSUIT_NO_MULTICAST_SCOUTING")]
    pub no_multicast_scouting: bool,
    /// Key prefix of every Zenoh key (default `pursuit`).
    #[arg(
        long = "zenoh-prefix",
        env = "PURSUIT_ZENOH_PREFIX",
        value_name = "PREFIX"
    )]
    pub zenoh_prefix: Option<String>,
    /// Do not start the Zenoh transport (HTTP only).
    #[arg(long = "no-zenoh", env = "PURSUIT_NO_ZENOH")]
    pub no_zenoh: bool,
    /// Service only: master plan-signing key file (64 hex digits, written by
    /// `scripts/gen-zenoh-certs`); plans are signed with each vehicle's derived key.
    #[arg(
        long = "plan-signing-key",
        env = "PURSUIT_PLAN_SIGNING_KEY",
        value_name = "FILE"
    )]
    pub plan_signing_key: Option<PathBuf>,
    /// Service only: share the key prefix with other `pursuit serve` instances
    /// (replicated registrations and missions; each vehicle replanned by one live
    /// instance, taken over when it goes).
    #[arg(long = "scale-out", env = "PURSUIT_ZENOH_SCALE_OUT")]
    pub scale_out: bool,
    /// Service only, with --scale-out: this instance's id (default: its Zenoh session
    /// id); a restarted instance with the same id gets the same vehicles back.
    #[arg(long = "instance-id", env = "PURSUIT_INSTANCE_ID", value_name = "ID")]
    pub instance_id: Option<String>,
}

impl ZenohArgs {
    /// Overrides `settings` with every flag that was given (repeatable flags replace
    /// the file's list when given at least once).
    pub fn apply(&self, settings: &mut ZenohSettings) {
        if let Some(m) = self.zenoh_mode {
            settings.mode = Some(m);
        }
        if !self.zenoh_listen.is_empty() {
            settings.listen = self.zenoh_listen.clone();
        }
        if !self.zenoh_connect.is_empty() {
            settings.connect = self.zenoh_connect.clone();
        }
        if let Some(f) = &self.zenoh_config {
            settings.config_file = Some(f.clone());
        }
        if self.no_multicast_scouting {
            settings.multicast_scouting = Some(false);
        }
        if let Some(p) = &self.zenoh_prefix {
            settings.prefix = p.clone();
        }
        if self.no_zenoh {
            settings.enabled = false;
        }
        if let Some(k) = &self.plan_signing_key {
            settings.plan_signing_key = Some(k.clone());
        }
        if self.scale_out {
            settings.scale_out = true;
        }
        if let Some(id) = &self.instance_id {
            settings.instance_id = Some(id.clone());
        }
    }

    /// [`ZenohSettings::default`] with these flags applied.
    pub fn to_settings(&self) -> ZenohSettings {
        let mut s = ZenohSettings::default();
        self.apply(&mut s);
        s
    }
}
