//! `pursuit serve` configuration: the command-line flags ([`ServeArgs`]), each also
//! settable from the environment (`PURSUIT_*`) and a TOML file (`--config FILE`), merged
//! into the service's runtime configuration ([`ServiceConfig`], [`ZenohSettings`]).
//! Plain data: configuration knows no transport (`super::server` starts them).
//!
//! Precedence: flag > environment variable > config file > built-in default.

pub mod zenoh_settings;

use crate::model::Limits;
use anyhow::Context;
use serde::Deserialize;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;
use zenoh_settings::{ZenohArgs, ZenohSettings};

/// Default HTTP listen address.
pub const DEFAULT_HTTP: &str = "127.0.0.1:8080";
/// Default database file name (in `$XDG_DATA_HOME/pursuit/`, else the working dir).
pub const DEFAULT_DB_FILE: &str = "pursuit.redb";
/// Default largest request body (bytes): 1 MiB.
pub const DEFAULT_MAX_BODY_BYTES: usize = 1 << 20;
/// Default longest planning horizon a request may ask for (s).
pub const DEFAULT_MAX_HORIZON: f64 = 600.0;
/// Default per-request solve deadline (s).
pub const DEFAULT_SOLVE_DEADLINE: f64 = 10.0;
/// Default `Retry-After` of a 503 answer (s).
pub const DEFAULT_RETRY_AFTER: u64 = 1;
/// Default planner of a vehicle registered without one.
pub const DEFAULT_PLANNER: &str = "decoupled";
/// Default link timeout: no observation for this long means link loss (s).
pub const DEFAULT_LINK_TIMEOUT: f64 = 0.5;
/// Replan period used until a vehicle's camera period has been measured (s).
pub const DEFAULT_FALLBACK_UPDATE_PERIOD: f64 = 0.1;
/// Default most vehicles one instance serves (registered, restored or self-registered).
pub const DEFAULT_MAX_VEHICLES: usize = 4096;
/// Smallest `--max-points`.
pub const MIN_MAX_POINTS: usize = 100;
/// Largest `--max-points` (the planners' own bound).
pub use crate::plan::options::MAX_TRAJECTORY_POINTS;
/// Largest `--max-vehicles`.
pub const MAX_VEHICLES: usize = 100_000;

/// Flags of `pursuit serve`. Every flag can also come from the environment variable
/// shown, or from the TOML file given with `--config` (keys in [`FileConfig`]).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ServeArgs {
    /// TOML configuration file (flags and environment override its values).
    #[arg(long, value_name = "FILE", env = "PURSUIT_CONFIG")]
    pub config: Option<PathBuf>,
    /// HTTP listen address [default: 127.0.0.1:8080].
    #[arg(long, value_name = "ADDR", env = "PURSUIT_HTTP")]
    pub http: Option<SocketAddr>,
    /// Database file for registrations and missions
    /// [default: $XDG_DATA_HOME/pursuit/pursuit.redb, else ./pursuit.redb].
    #[arg(long, value_name = "PATH", env = "PURSUIT_DB")]
    pub db: Option<PathBuf>,
    /// Zenoh transport flags (`--zenoh-mode`, `--zenoh-listen`, `--zenoh-connect`,
    /// `--zenoh-config`, `--no-multicast-scouting`, `--zenoh-prefix`, `--no-zenoh`).
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Bearer token accepted on `/v1` (repeatable; comma-separated in the environment).
    /// Without any token, auth is off.
    #[arg(
        long,
        value_name = "TOKEN",
        env = "PURSUIT_AUTH_TOKEN",
        value_delimiter = ',',
        hide_env_values = true
    )]
    pub auth_token: Vec<String>,
    /// Largest request body, bytes [default: 1048576].
    #[arg(long, value_name = "BYTES", env = "PURSUIT_MAX_BODY_BYTES")]
    pub max_body_bytes: Option<usize>,
    /// Most obstacles in one request or mission [default: 256, also the maximum].
    #[arg(long, value_name = "N", env = "PURSUIT_MAX_OBSTACLES")]
    pub max_obstacles: Option<usize>,
    /// Longest `horizon` (and `options.horizon`) a request may ask for, s [default: 600].
    #[arg(long, value_name = "SECONDS", env = "PURSUIT_MAX_HORIZON")]
    pub max_horizon: Option<f64>,
    /// Most simulation steps / trajectory points one solve may ask for
    /// (`options.time_limit / options.dt` and the like, every planner); more are
    /// refused 422 naming the option [default: 50000, also the maximum; at least 100].
    #[arg(long, value_name = "N", env = "PURSUIT_MAX_POINTS")]
    pub max_points: Option<usize>,
    /// Per-request solve deadline, s [default: 10]. A one-shot solve still running
    /// then is answered 504 and told to stop (the planners check between iterations).
    #[arg(long, value_name = "SECONDS", env = "PURSUIT_SOLVE_DEADLINE")]
    pub solve_deadline: Option<f64>,
    /// Most one-shot solves (`/v1/plan`, `/v1/intercept-time`) running at once; more
    /// are shed with 503 [default: CPU count].
    #[arg(long, value_name = "N", env = "PURSUIT_MAX_CONCURRENT_SOLVES")]
    pub max_concurrent_solves: Option<usize>,
    /// Zenoh publisher threads (plans and estimates go out on them, never on the
    /// intake path) [default: 2].
    #[arg(long, value_name = "N", env = "PURSUIT_ZENOH_PUBLISHERS")]
    pub zenoh_publishers: Option<usize>,
    /// Replan worker threads, apart from the one-shot solves [default: CPU count].
    #[arg(long, value_name = "N", env = "PURSUIT_REPLAN_WORKERS")]
    pub replan_workers: Option<usize>,
    /// Most vehicles this instance serves; more are refused 503 `vehicle-limit`
    /// [default: 4096].
    #[arg(long, value_name = "N", env = "PURSUIT_MAX_VEHICLES")]
    pub max_vehicles: Option<usize>,
    /// `Retry-After` of 503 answers, s [default: 1].
    #[arg(long, value_name = "SECONDS", env = "PURSUIT_RETRY_AFTER")]
    pub retry_after: Option<u64>,
    /// Planner of vehicles registered without one [default: decoupled].
    #[arg(long, value_name = "PLANNER", env = "PURSUIT_DEFAULT_PLANNER")]
    pub default_planner: Option<String>,
    /// Replan period of vehicles without one, s [default: the measured camera period].
    #[arg(long, value_name = "SECONDS", env = "PURSUIT_UPDATE_PERIOD")]
    pub update_period: Option<f64>,
    /// Link timeout of vehicles without one, s [default: 0.5].
    #[arg(long, value_name = "SECONDS", env = "PURSUIT_LINK_TIMEOUT")]
    pub link_timeout: Option<f64>,
    /// Publish horizon of vehicles without one: seconds of trajectory a published plan
    /// carries past its `t0`, at least to its `valid_until` [default: the whole
    /// trajectory].
    #[arg(long, value_name = "SECONDS", env = "PURSUIT_PUBLISH_HORIZON")]
    pub publish_horizon: Option<f64>,
}

/// The TOML configuration file. Every key is optional.
///
/// ```toml
/// http = "0.0.0.0:8080"
/// db = "/var/lib/pursuit/pursuit.redb"
/// auth_tokens = ["secret"]
/// [limits]
/// max_body_bytes = 1048576
/// max_obstacles = 256
/// max_horizon = 600.0          # s
/// max_points = 50000           # steps / trajectory points per solve
/// solve_deadline = 10.0        # s
/// max_concurrent_solves = 2
/// replan_workers = 2
/// max_vehicles = 4096
/// retry_after = 1              # s
/// [vehicles]
/// planner = "decoupled"
/// update_period = 0.1          # s; absent = measured camera period
/// link_timeout = 0.5           # s
/// publish_horizon = 1.0        # s of trajectory per plan; absent = all of it
/// v_max = 1.0                  # limits of auto-registered vehicles
/// omega_max = 2.0
/// [zenoh]
/// enabled = true
/// mode = "peer"                # peer | client | router
/// listen = ["tcp/0.0.0.0:7447"]
/// connect = []
/// config_file = "zenoh.json5"
/// multicast_scouting = true
/// prefix = "pursuit"
/// publishers = 2
/// scale_out = false            # share the prefix with other instances
/// instance_id = "site-a-1"     # with scale_out; default: the Zenoh session id
/// ```
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileConfig {
    pub http: Option<SocketAddr>,
    pub db: Option<PathBuf>,
    #[serde(default)]
    pub auth_tokens: Vec<String>,
    #[serde(default)]
    pub limits: FileLimits,
    #[serde(default)]
    pub vehicles: FileVehicles,
    /// `[zenoh]`: [`ZenohSettings`] (`enabled`, `mode`, `listen`, `connect`,
    /// `config_file`, `multicast_scouting`, `prefix`).
    #[serde(default)]
    pub zenoh: ZenohSettings,
}

/// `[limits]` of the config file.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileLimits {
    pub max_body_bytes: Option<usize>,
    pub max_obstacles: Option<usize>,
    pub max_horizon: Option<f64>,
    pub max_points: Option<usize>,
    pub solve_deadline: Option<f64>,
    pub max_concurrent_solves: Option<usize>,
    pub replan_workers: Option<usize>,
    pub max_vehicles: Option<usize>,
    pub retry_after: Option<u64>,
}

/// `[vehicles]` of the config file.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileVehicles {
    pub planner: Option<String>,
    pub update_period: Option<f64>,
    pub link_timeout: Option<f64>,
    pub publish_horizon: Option<f64>,
    pub v_max: Option<f64>,
    pub omega_max: Option<f64>,
}

/// Request limits, with the defaults above.
#[derive(Debug, Clone, PartialEq)]
pub struct RequestLimits {
    /// Largest request body (bytes); larger → 413 `payload-too-large`.
    pub max_body_bytes: usize,
    /// Most obstacles per request / mission / observation; more → 422 `invalid-field`.
    pub max_obstacles: usize,
    /// Longest `horizon` / `options.horizon` (s); longer → 422 `invalid-field`.
    pub max_horizon: f64,
    /// Most simulation steps / trajectory points of one solve (`time_limit / dt` and
    /// the like, every planner), at most [`MAX_TRAJECTORY_POINTS`]; more → 422
    /// `invalid-field` naming the option.
    pub max_points: usize,
    /// Deadline of one solve; later → 504 `deadline-exceeded`.
    pub solve_deadline: Duration,
    /// One-shot solves running at once; more → 503 `overloaded` with `Retry-After`.
    pub max_concurrent_solves: usize,
    /// Replan worker threads (their own, never shared with one-shot solves).
    pub replan_workers: usize,
    /// Most vehicles; more → 503 `vehicle-limit`.
    pub max_vehicles: usize,
    /// `Retry-After` of 503 answers (s).
    pub retry_after: u64,
}

impl Default for RequestLimits {
    fn default() -> Self {
        Self {
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
            max_obstacles: crate::plan::MAX_OBSTACLES,
            max_horizon: DEFAULT_MAX_HORIZON,
            max_points: MAX_TRAJECTORY_POINTS,
            solve_deadline: Duration::from_secs_f64(DEFAULT_SOLVE_DEADLINE),
            max_concurrent_solves: default_concurrency(),
            replan_workers: default_concurrency(),
            max_vehicles: DEFAULT_MAX_VEHICLES,
            retry_after: DEFAULT_RETRY_AFTER,
        }
    }
}

/// Defaults applied to vehicles registered without them (and to vehicles that register
/// themselves by publishing observations over Zenoh).
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleDefaults {
    /// Planner (`"decoupled"`).
    pub planner: String,
    /// Limits of self-registered vehicles (`v_max = 1`, `omega_max = 2`).
    pub limits: Limits,
    /// Replan period (s); `None`: the vehicle's measured camera period.
    pub update_period: Option<f64>,
    /// Replan period before the camera period is measured (s).
    pub fallback_update_period: f64,
    /// Link timeout (s).
    pub link_timeout: f64,
    /// Publish horizon (s); `None`: plans carry their whole trajectory.
    pub publish_horizon: Option<f64>,
}

impl Default for VehicleDefaults {
    fn default() -> Self {
        Self {
            planner: DEFAULT_PLANNER.to_string(),
            limits: Limits::default(),
            update_period: None,
            fallback_update_period: DEFAULT_FALLBACK_UPDATE_PERIOD,
            link_timeout: DEFAULT_LINK_TIMEOUT,
            publish_horizon: None,
        }
    }
}

/// The resolved configuration of a [`super::handler::Service`].
#[derive(Debug, Clone, Default)]
pub struct ServiceConfig {
    /// The redb file; `None` keeps everything in memory (tests, benches).
    pub db: Option<PathBuf>,
    /// Request limits.
    pub limits: RequestLimits,
    /// Accepted bearer tokens; empty = auth off.
    pub auth_tokens: Vec<String>,
    /// Vehicle defaults.
    pub vehicles: VehicleDefaults,
}

impl ServiceConfig {
    /// The default configuration persisted in `db`.
    pub fn with_db(db: impl Into<PathBuf>) -> Self {
        Self {
            db: Some(db.into()),
            ..Self::default()
        }
    }
}

/// Everything `pursuit serve` needs.
#[derive(Debug, Clone)]
pub struct Settings {
    /// HTTP listen address.
    pub http: SocketAddr,
    /// Service configuration.
    pub service: ServiceConfig,
    /// Zenoh transport.
    pub zenoh: ZenohSettings,
}

fn default_concurrency() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2)
}

/// The default database path: `$XDG_DATA_HOME/pursuit/pursuit.redb` when
/// `XDG_DATA_HOME` is set, else `./pursuit.redb`.
pub fn default_db_path() -> PathBuf {
    match std::env::var_os("XDG_DATA_HOME") {
        Some(d) if !d.is_empty() => Path::new(&d).join("pursuit").join(DEFAULT_DB_FILE),
        _ => PathBuf::from(DEFAULT_DB_FILE),
    }
}

fn check_seconds(name: &str, v: f64, min: f64, max: f64) -> anyhow::Result<f64> {
    if v.is_finite() && (min..=max).contains(&v) {
        Ok(v)
    } else {
        anyhow::bail!("{name} must lie in [{min}, {max}] s, got {v}")
    }
}

impl ServeArgs {
    /// Merges flags / environment (already in `self`) over the config file over the
    /// defaults.
    ///
    /// # Errors
    /// An unreadable or invalid config file, or out-of-range values.
    pub fn resolve(&self) -> anyhow::Result<Settings> {
        let file = match &self.config {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?;
                toml::from_str::<FileConfig>(&text)
                    .with_context(|| format!("parsing {}", p.display()))?
            }
            None => FileConfig::default(),
        };
        self.merge(file)
    }

    /// Merges flags / environment over `file` over the defaults.
    ///
    /// # Errors
    /// Out-of-range values.
    pub fn merge(&self, file: FileConfig) -> anyhow::Result<Settings> {
        let d = RequestLimits::default();
        let fl = &file.limits;
        let max_obstacles = self
            .max_obstacles
            .or(fl.max_obstacles)
            .unwrap_or(d.max_obstacles);
        if max_obstacles > crate::plan::MAX_OBSTACLES {
            anyhow::bail!(
                "max_obstacles must be at most {}, got {max_obstacles}",
                crate::plan::MAX_OBSTACLES
            );
        }
        let max_body_bytes = self
            .max_body_bytes
            .or(fl.max_body_bytes)
            .unwrap_or(d.max_body_bytes);
        if max_body_bytes < 1024 {
            anyhow::bail!("max_body_bytes must be at least 1024, got {max_body_bytes}");
        }
        let max_horizon = check_seconds(
            "max_horizon",
            self.max_horizon.or(fl.max_horizon).unwrap_or(d.max_horizon),
            0.1,
            1e6,
        )?;
        let max_points = self.max_points.or(fl.max_points).unwrap_or(d.max_points);
        if !(MIN_MAX_POINTS..=MAX_TRAJECTORY_POINTS).contains(&max_points) {
            anyhow::bail!(
                "max_points must lie in [{MIN_MAX_POINTS}, {MAX_TRAJECTORY_POINTS}], got {max_points}"
            );
        }
        let deadline = check_seconds(
            "solve_deadline",
            self.solve_deadline
                .or(fl.solve_deadline)
                .unwrap_or(DEFAULT_SOLVE_DEADLINE),
            0.001,
            3600.0,
        )?;
        let max_concurrent_solves = self
            .max_concurrent_solves
            .or(fl.max_concurrent_solves)
            .unwrap_or(d.max_concurrent_solves);
        if max_concurrent_solves == 0 {
            anyhow::bail!("max_concurrent_solves must be at least 1");
        }
        let replan_workers = self
            .replan_workers
            .or(fl.replan_workers)
            .unwrap_or(d.replan_workers);
        if !(1..=256).contains(&replan_workers) {
            anyhow::bail!("replan_workers must lie in [1, 256], got {replan_workers}");
        }
        let max_vehicles = self
            .max_vehicles
            .or(fl.max_vehicles)
            .unwrap_or(d.max_vehicles);
        if !(1..=MAX_VEHICLES).contains(&max_vehicles) {
            anyhow::bail!("max_vehicles must lie in [1, {MAX_VEHICLES}], got {max_vehicles}");
        }
        let limits = RequestLimits {
            max_body_bytes,
            max_obstacles,
            max_horizon,
            max_points,
            solve_deadline: Duration::from_secs_f64(deadline),
            max_concurrent_solves,
            replan_workers,
            max_vehicles,
            retry_after: self.retry_after.or(fl.retry_after).unwrap_or(d.retry_after),
        };

        let dv = VehicleDefaults::default();
        let fv = &file.vehicles;
        let planner = self
            .default_planner
            .clone()
            .or(fv.planner.clone())
            .unwrap_or(dv.planner);
        planner
            .parse::<crate::plan::PlannerKind>()
            .map_err(|e| anyhow::anyhow!("default planner: {e}"))?;
        let update_period = match self.update_period.or(fv.update_period) {
            Some(p) => Some(check_seconds("update_period", p, 0.001, 60.0)?),
            None => None,
        };
        let link_timeout = check_seconds(
            "link_timeout",
            self.link_timeout
                .or(fv.link_timeout)
                .unwrap_or(dv.link_timeout),
            0.01,
            3600.0,
        )?;
        let publish_horizon = match self.publish_horizon.or(fv.publish_horizon) {
            Some(h) => Some(check_seconds("publish_horizon", h, 0.01, 3600.0)?),
            None => None,
        };
        let limits_default = Limits {
            v_max: fv.v_max.unwrap_or(dv.limits.v_max),
            omega_max: fv.omega_max.unwrap_or(dv.limits.omega_max),
            a_max: None,
            alpha_max: None,
        };
        limits_default
            .validate()
            .map_err(|e| anyhow::anyhow!("vehicles.{e}"))?;
        let vehicles = VehicleDefaults {
            planner,
            limits: limits_default,
            update_period,
            fallback_update_period: dv.fallback_update_period,
            link_timeout,
            publish_horizon,
        };

        let mut auth_tokens = self.auth_token.clone();
        if auth_tokens.is_empty() {
            auth_tokens = file.auth_tokens.clone();
        }
        auth_tokens.retain(|t| !t.trim().is_empty());

        let mut zenoh = file.zenoh.clone();
        self.zenoh.apply(&mut zenoh);
        if let Some(n) = self.zenoh_publishers {
            zenoh.publishers = Some(n);
        }
        zenoh.validate()?;

        Ok(Settings {
            http: self
                .http
                .or(file.http)
                .unwrap_or_else(|| DEFAULT_HTTP.parse().expect("valid default address")),
            service: ServiceConfig {
                db: Some(
                    self.db
                        .clone()
                        .or(file.db.clone())
                        .unwrap_or_else(default_db_path),
                ),
                limits,
                auth_tokens,
                vehicles,
            },
            zenoh,
        })
    }
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = term => {},
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        serve: ServeArgs,
    }

    #[test]
    fn flags_override_file_over_defaults() {
        let file: FileConfig = toml::from_str(
            r#"
            http = "127.0.0.1:9000"
            auth_tokens = ["a"]
            [limits]
            max_obstacles = 10
            solve_deadline = 2.0
            [vehicles]
            link_timeout = 0.8
            publish_horizon = 3.0
            [zenoh]
            connect = ["tcp/127.0.0.1:7447"]
            multicast_scouting = false
            "#,
        )
        .unwrap();
        let cli = Cli::try_parse_from([
            "x",
            "--http",
            "127.0.0.1:9100",
            "--max-obstacles",
            "20",
            "--zenoh-listen",
            "tcp/127.0.0.1:7448",
            "--zenoh-listen",
            "tcp/127.0.0.1:7449",
            "--publish-horizon",
            "1.5",
        ])
        .unwrap();
        let s = cli.serve.merge(file.clone()).unwrap();
        assert_eq!(s.service.vehicles.publish_horizon, Some(1.5));
        assert_eq!(s.http.port(), 9100);
        assert_eq!(s.service.limits.max_obstacles, 20);
        assert_eq!(s.service.limits.solve_deadline, Duration::from_secs(2));
        assert_eq!(s.service.auth_tokens, vec!["a".to_string()]);
        assert_eq!(s.service.vehicles.link_timeout, 0.8);
        assert_eq!(s.zenoh.listen.len(), 2);
        assert_eq!(s.zenoh.connect, vec!["tcp/127.0.0.1:7447".to_string()]);
        assert_eq!(s.zenoh.multicast_scouting, Some(false));
        assert_eq!(s.service.limits.max_body_bytes, DEFAULT_MAX_BODY_BYTES);
        // The file's publish horizon without the flag; none without either; out of range
        // refused by name.
        let no_flag = Cli::try_parse_from(["x"]).unwrap();
        let s = no_flag.serve.merge(file).unwrap();
        assert_eq!(s.service.vehicles.publish_horizon, Some(3.0));
        let s = Cli::try_parse_from(["x"])
            .unwrap()
            .serve
            .merge(FileConfig::default())
            .unwrap();
        assert_eq!(s.service.vehicles.publish_horizon, None);
        let e = Cli::try_parse_from(["x", "--publish-horizon", "0"])
            .unwrap()
            .serve
            .merge(FileConfig::default())
            .unwrap_err();
        assert!(e.to_string().contains("publish_horizon"), "{e}");
    }

    #[test]
    fn flags_are_well_formed_and_read_the_environment() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
        let help = Cli::command().render_long_help().to_string();
        for flag in [
            "--http",
            "--db",
            "--zenoh-mode",
            "--zenoh-listen",
            "--zenoh-connect",
            "--zenoh-config",
            "--no-multicast-scouting",
            "--auth-token",
            "PURSUIT_AUTH_TOKEN",
            "PURSUIT_HTTP",
        ] {
            assert!(help.contains(flag), "{flag} missing from\n{help}");
        }
    }

    #[test]
    fn defaults_and_bad_values() {
        let s = ServeArgs::default().merge(FileConfig::default()).unwrap();
        assert_eq!(s.http.to_string(), DEFAULT_HTTP);
        assert_eq!(s.service.vehicles.planner, DEFAULT_PLANNER);
        assert!(s.service.auth_tokens.is_empty());
        assert!(s.zenoh.enabled);
        let bad = ServeArgs {
            max_obstacles: Some(10_000),
            ..ServeArgs::default()
        };
        assert!(bad.merge(FileConfig::default()).is_err());
        let bad = ServeArgs {
            default_planner: Some("teleport".into()),
            ..ServeArgs::default()
        };
        assert!(bad.merge(FileConfig::default()).is_err());
        assert!(toml::from_str::<FileConfig>("htp = 1").is_err());
    }

    #[test]
    fn max_points_from_flag_or_file_within_its_range() {
        let d = ServeArgs::default().merge(FileConfig::default()).unwrap();
        assert_eq!(d.service.limits.max_points, MAX_TRAJECTORY_POINTS);
        let cli = Cli::try_parse_from(["x", "--max-points", "2000"]).unwrap();
        let file: FileConfig = toml::from_str("[limits]\nmax_points = 900").unwrap();
        assert_eq!(
            cli.serve
                .merge(file.clone())
                .unwrap()
                .service
                .limits
                .max_points,
            2000
        );
        let s = ServeArgs::default().merge(file).unwrap();
        assert_eq!(s.service.limits.max_points, 900);
        for bad in [0, MIN_MAX_POINTS - 1, MAX_TRAJECTORY_POINTS + 1] {
            let args = ServeArgs {
                max_points: Some(bad),
                ..ServeArgs::default()
            };
            let e = args.merge(FileConfig::default()).unwrap_err();
            assert!(e.to_string().contains("max_points"), "{e}");
        }
    }
}
