//! `pursuit bench fleet`: N simulated vehicles in closed loop over real Zenoh against the
//! real service in its own process.
//!
//! It starts `pursuit serve` as a child process (the binary given with `--service-bin`,
//! by default this executable) on loopback with free ports, multicast scouting off and a
//! temporary database; opens one Zenoh session for the fleet; and runs N vehicles as the
//! bridge and the demo do ([`crate::vehicle::link::run`] in real time: the simulated
//! robot with noisy sensors, dead reckoning, the tracking controller and the watchdog).
//! Each vehicle registers itself with its first observation (the service's default
//! configuration, planner `--planner`) and gets a mission over Zenoh (a crossing target
//! and one obstacle; with `--retask S` a new one every S seconds, so that the fleet keeps
//! pursuing rather than tracking caught targets). After `--warmup` seconds it measures
//! for `--seconds`:
//!
//! - plans per vehicle per second (median, worst) — distinct `seq`s arriving — and the
//!   fair share: the worst vehicle's rate over the best one's;
//! - observation → plan latency p50 / p99: a plan's arrival (wall clock, on a plan
//!   subscriber of the fleet's session) minus the wall-clock time of the observation it
//!   was made from (its `t0` on the vehicle's clock); the same p99 of the warm replans
//!   alone and the p50 / p99 of the missions' first plans (the first plan to arrive
//!   after each mission was put: a cold start), apart;
//! - the plans' mean payload (bytes of JSON; `--publish-horizon` cuts it);
//! - late replans (latency above the update period) and missed ones (update periods
//!   without a plan), stale-plan braking ticks (the watchdog braking because the plan
//!   ran out), `stopped` plans received while measuring (a vehicle declared lost);
//! - the service's CPU (cores, from `/proc/<pid>/stat`), its memory per vehicle (RSS
//!   growth from before the fleet connected, divided by N), and this process's CPU (the
//!   simulated fleet competes for the same cores);
//! - where a replan's time goes, from the service's `pursuit_replan_stage_seconds`
//!   histograms (`GET /metrics`): queue (scheduling), solve, serialize, publish (Zenoh),
//!   total (observation received → plan put), as means over the window, and the replan
//!   outcomes (`ok`, `deadline-exceeded`, `overloaded`); replans the service stopped
//!   at their deadline (`pursuit_deadline_misses_total{source="replan"}`);
//! - the host's load average at the end of the window (the machine may be shared).

use crate::demo::tempfile_dir;
use crate::model::{Obstacle, State, TargetMotion};
use crate::service::zenoh::{free_loopback_port, Keys, ZenohSettings, DEFAULT_PREFIX};
use crate::sim::SimParams;
use crate::vehicle::{
    link, Autopilot, AutopilotConfig, BrakeReason, DeadReckoning, DeadReckoningConfig, LinkOptions,
    Pacing, SimulatedRobot, Vehicle,
};
use anyhow::Context;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::io::{Read, Write};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Flags of `pursuit bench fleet`.
#[derive(Debug, Clone, clap::Args)]
pub struct FleetBenchArgs {
    /// Simulated vehicles.
    #[arg(long, default_value_t = 10)]
    pub vehicles: usize,
    /// Planner of every vehicle (`intercept`, `decoupled`, `barrier`, …).
    #[arg(long, default_value = "intercept")]
    pub planner: String,
    /// Measured seconds (after the warm-up).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Seconds before measuring (connect, register, first plans).
    #[arg(long, default_value_t = 4.0)]
    pub warmup: f64,
    /// The service's replan period, s.
    #[arg(long, default_value_t = 0.1)]
    pub update_period: f64,
    /// The vehicles' control period (and observation period), s.
    #[arg(long, default_value_t = 0.02)]
    pub control_period: f64,
    /// The `pursuit` binary to run `serve` from (default: this executable).
    #[arg(long, value_name = "PATH")]
    pub service_bin: Option<PathBuf>,
    /// Extra argument for `pursuit serve` (repeatable), e.g. `--serve-arg=--replan-workers=2`.
    #[arg(long, value_name = "ARG", allow_hyphen_values = true)]
    pub serve_arg: Vec<String>,
    /// Give every vehicle a new mission this often (s; vehicle k's first one
    /// `(1 + k / N)` periods after its first mission, so the fleet's new missions are
    /// spread over the period): a target 6 m from where the last one is by then,
    /// crossing, one obstacle between. Keeps the fleet pursuing (first plans, warm
    /// replans of a pursuit) instead of tracking once every target is caught.
    /// Default: one mission each.
    #[arg(long, value_name = "SECONDS")]
    pub retask: Option<f64>,
    /// The service's `--publish-horizon` (s of trajectory per published plan, at least to
    /// its `valid_until`); default: the whole trajectory to the intercept.
    #[arg(long, value_name = "SECONDS")]
    pub publish_horizon: Option<f64>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Where the service's replan time went, over the measured window (means, s).
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Stages {
    /// Stage → (count, mean seconds).
    pub stages: BTreeMap<String, (u64, f64)>,
    /// Solves by start (`warm`, `cold`) → (count, mean seconds).
    pub starts: BTreeMap<String, (u64, f64)>,
    /// Replan outcome → count.
    pub outcomes: BTreeMap<String, u64>,
    /// Observations dropped by the service (per-vehicle queue overflow).
    pub observations_dropped: u64,
    /// Link losses declared (timeout, liveliness).
    pub link_losses: u64,
    /// The same by cause (`liveliness`: the vehicle's token went away; `timeout`: no
    /// observation for the link timeout).
    pub link_losses_by_cause: BTreeMap<String, u64>,
    /// Replans past their deadline.
    pub deadline_misses: u64,
}

/// The result of one run.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FleetReport {
    pub planner: String,
    pub vehicles: usize,
    pub seconds: f64,
    pub update_period: f64,
    /// `--retask` (s), if given.
    pub retask: Option<f64>,
    /// New missions sent by `--retask` (after each vehicle's first), over the run.
    pub retasks: u64,
    /// Plans per vehicle per second: median over vehicles, the worst vehicle's and
    /// the best vehicle's (fair share: worst / best near 1).
    pub plans_per_s_median: f64,
    pub plans_per_s_worst: f64,
    pub plans_per_s_best: f64,
    /// Vehicles whose rate is below 80 % of the median (the fair-share bound), and the
    /// ids of the slowest few with their rates.
    pub vehicles_below_fair_share: usize,
    pub slowest: Vec<(String, f64)>,
    /// When the last vehicle got its first plan (s from the bench's start; `None`
    /// when one never did): the fleet is all up from then on.
    pub all_up_after: Option<f64>,
    /// `--warmup` (s).
    pub warmup: f64,
    /// Observation → plan latency over every plan of every vehicle (s).
    pub latency_p50: Option<f64>,
    pub latency_p99: Option<f64>,
    pub latency_max: Option<f64>,
    /// The same p99 without the missions' first plans (the warm replans).
    pub replan_latency_p99: Option<f64>,
    /// Plans that were the first to arrive after a mission was put (cold starts).
    pub first_plans: usize,
    /// Their latency p50 / p99.
    pub first_plan_latency_p50: Option<f64>,
    pub first_plan_latency_p99: Option<f64>,
    /// Mean payload of a plan (bytes, JSON).
    pub plan_bytes_mean: Option<f64>,
    /// `--publish-horizon` (s), if given.
    pub publish_horizon: Option<f64>,
    /// Plans later than one update period after their observation.
    pub late_replans: u64,
    /// Update periods without a plan (summed over vehicles).
    pub missed_replans: u64,
    /// Control ticks braking on a stale plan (summed over vehicles).
    pub stale_braking_ticks: u64,
    /// Control ticks in the window (summed over vehicles).
    pub ticks: u64,
    /// `stopped` plans received in the window.
    pub stopped_plans: u64,
    /// Plans by mode in the window.
    pub modes: BTreeMap<String, u64>,
    /// Service CPU, cores (1.0 = one core busy).
    pub service_cpu: f64,
    /// This process's CPU (the simulated fleet), cores.
    pub fleet_cpu: f64,
    /// Service RSS growth per vehicle, KiB.
    pub memory_per_vehicle_kib: f64,
    /// Service RSS at the end, MiB.
    pub service_rss_mib: f64,
    /// Replans the service stopped at their deadline (cooperative cancel; the vehicle
    /// kept its plan), from `pursuit_deadline_misses_total{source="replan"}`.
    pub replans_past_deadline: u64,
    /// The host's 1-minute load average at the end of the window (`/proc/loadavg`;
    /// the machine may be shared).
    pub load_average: Option<f64>,
    /// The service's replan stages.
    pub stages: Stages,
}

impl FleetReport {
    /// The report as a table (one row per figure).
    pub fn table(&self) -> crate::study::Table {
        let ms = |v: Option<f64>| v.map_or("—".into(), |s| format!("{:.1} ms", s * 1e3));
        let mut rows: Vec<Vec<String>> = vec![
            vec![
                "plans / vehicle / s (median, worst)".into(),
                format!(
                    "{:.1}, {:.1}",
                    self.plans_per_s_median, self.plans_per_s_worst
                ),
            ],
            vec![
                "fair share (worst / best vehicle's plans)".into(),
                if self.plans_per_s_best > 0.0 {
                    format!("{:.2}", self.plans_per_s_worst / self.plans_per_s_best)
                } else {
                    "—".into()
                },
            ],
            vec![
                "vehicles below 80 % of the median rate (slowest)".into(),
                format!(
                    "{} of {}{}",
                    self.vehicles_below_fair_share,
                    self.vehicles,
                    if self.vehicles_below_fair_share > 0 {
                        let ids: Vec<String> = self
                            .slowest
                            .iter()
                            .map(|(id, r)| format!("{id} {r:.1}"))
                            .collect();
                        format!(" ({})", ids.join(", "))
                    } else {
                        String::new()
                    }
                ),
            ],
            vec![
                "every vehicle's first plan by (s from the start)".into(),
                self.all_up_after.map_or("— (not all)".into(), |t| {
                    format!("{t:.1} s (warm-up {:.0} s)", self.warmup)
                }),
            ],
            vec![
                "observation → plan p50 / p99 / max".into(),
                format!(
                    "{} / {} / {}",
                    ms(self.latency_p50),
                    ms(self.latency_p99),
                    ms(self.latency_max)
                ),
            ],
            vec![
                "p99 of warm replans / first plans of a mission (p50, p99, n)".into(),
                format!(
                    "{} / {}, {} ({})",
                    ms(self.replan_latency_p99),
                    ms(self.first_plan_latency_p50),
                    ms(self.first_plan_latency_p99),
                    self.first_plans
                ),
            ],
            vec![
                "plan payload mean".into(),
                self.plan_bytes_mean
                    .map_or("—".into(), |b| format!("{:.1} KB", b / 1e3)),
            ],
            vec![
                "late / missed replans".into(),
                format!("{} / {}", self.late_replans, self.missed_replans),
            ],
            vec![
                "stale-plan braking ticks".into(),
                format!("{} of {}", self.stale_braking_ticks, self.ticks),
            ],
            vec!["stopped plans".into(), self.stopped_plans.to_string()],
            vec![
                "replans stopped at their deadline (service)".into(),
                self.replans_past_deadline.to_string(),
            ],
            vec![
                "host load average (1 min)".into(),
                self.load_average.map_or("—".into(), |l| format!("{l:.2}")),
            ],
            vec![
                "service CPU / fleet sim CPU (cores)".into(),
                format!("{:.2} / {:.2}", self.service_cpu, self.fleet_cpu),
            ],
            vec![
                "service memory per vehicle / RSS".into(),
                format!(
                    "{:.0} KiB / {:.0} MiB",
                    self.memory_per_vehicle_kib, self.service_rss_mib
                ),
            ],
        ];
        for (stage, (n, mean)) in &self.stages.stages {
            rows.push(vec![
                format!("stage `{stage}` mean (n)"),
                format!("{:.2} ms ({n})", mean * 1e3),
            ]);
        }
        let starts: Vec<String> = ["warm", "cold"]
            .iter()
            .map(|k| match self.stages.starts.get(*k) {
                Some((n, mean)) => format!("{k} {:.2} ms ({n})", mean * 1e3),
                None => format!("{k} – (0)"),
            })
            .collect();
        rows.push(vec!["solve mean by start (n)".into(), starts.join(", ")]);
        let outcomes: Vec<String> = self
            .stages
            .outcomes
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect();
        rows.push(vec!["replan outcomes".into(), outcomes.join(", ")]);
        let causes: Vec<String> = self
            .stages
            .link_losses_by_cause
            .iter()
            .filter(|(_, n)| **n > 0)
            .map(|(k, n)| format!("{k} {n}"))
            .collect();
        let causes = if causes.is_empty() {
            String::new()
        } else {
            format!(" ({})", causes.join(", "))
        };
        rows.push(vec![
            "observations dropped / link losses".into(),
            format!(
                "{} / {}{causes}",
                self.stages.observations_dropped, self.stages.link_losses
            ),
        ]);
        let modes: Vec<String> = self.modes.iter().map(|(k, v)| format!("{k} {v}")).collect();
        rows.push(vec!["plans by mode".into(), modes.join(", ")]);
        let mut retask = self.retask.map_or(String::new(), |r| {
            format!(", a new mission every {r:.0} s: {} sent", self.retasks)
        });
        if let Some(h) = self.publish_horizon {
            retask.push_str(&format!(", publish horizon {h} s"));
        }
        let mut table = crate::study::Table::new(
            &format!(
                "fleet bench: {} × {} for {:.0} s (update period {:.2} s{retask})",
                self.vehicles, self.planner, self.seconds, self.update_period
            ),
            &["figure", "value"],
        );
        for r in rows {
            table.push(serde_json::json!({"figure": r[0], "value": r[1]}));
        }
        table
    }
}

/// The fields of a [`crate::wire::Plan`] the bench records (its trajectory is left unparsed).
#[derive(serde::Deserialize)]
struct PlanHeader {
    seq: u64,
    t0: f64,
    mode: String,
}

/// A plan as it arrived.
struct PlanRecord {
    arrival: Instant,
    t0: f64,
    mode: String,
    /// Payload size (bytes).
    bytes: usize,
}

/// Per-vehicle records, written by its control loop and the plan subscriber.
#[derive(Default)]
struct VehicleRecord {
    /// Wall instant of vehicle time 0 (from its first tick).
    epoch: Option<Instant>,
    /// Every distinct plan.
    plans: Vec<PlanRecord>,
    /// When each of its missions was put.
    missions: Vec<Instant>,
    last_seq: Option<u64>,
    stale_ticks: u64,
    ticks: u64,
    mission_sent: bool,
}

/// A `pursuit serve` child, terminated (SIGTERM, then kill) on drop.
struct ServiceProcess {
    child: std::process::Child,
}

impl ServiceProcess {
    fn pid(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for ServiceProcess {
    fn drop(&mut self) {
        #[cfg(unix)]
        // SAFETY: signalling our own child by its pid.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        for _ in 0..50 {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `GET path` on `addr` over HTTP/1.0: (status, body).
pub(crate) fn http_get(addr: &str, path: &str) -> anyhow::Result<(u16, String)> {
    let mut s =
        std::net::TcpStream::connect(addr).with_context(|| format!("connecting to {addr}"))?;
    s.set_read_timeout(Some(Duration::from_secs(5)))?;
    write!(s, "GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n")?;
    let mut text = String::new();
    s.read_to_string(&mut text)?;
    let status = text
        .lines()
        .next()
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    Ok((status, body))
}

/// CPU ticks (utime + stime) of a process, from `/proc/<pid>/stat`.
fn cpu_ticks(pid: &str) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the parenthesised command name.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: u64 = f.get(11)?.parse().ok()?;
    let stime: u64 = f.get(12)?.parse().ok()?;
    Some(utime + stime)
}

/// Resident set size of a process, KiB, from `/proc/<pid>/status`.
fn rss_kib(pid: &str) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn clock_ticks_per_s() -> f64 {
    #[cfg(unix)]
    {
        // SAFETY: sysconf has no preconditions.
        let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
        if t > 0 {
            return t as f64;
        }
    }
    100.0
}

/// Sums of the Prometheus series of interest: `name{labels}` → value.
fn scrape(addr: &str) -> BTreeMap<String, f64> {
    let Ok((200, text)) = http_get(addr, "/metrics") else {
        return BTreeMap::new();
    };
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .filter(|l| {
            l.starts_with("pursuit_replan_stage_seconds_sum")
                || l.starts_with("pursuit_replan_stage_seconds_count")
                || l.starts_with("pursuit_replan_solve_seconds_sum")
                || l.starts_with("pursuit_replan_solve_seconds_count")
                || l.starts_with("pursuit_solves_total")
                || l.starts_with("pursuit_observations_total")
                || l.starts_with("pursuit_link_losses_total")
                || l.starts_with("pursuit_deadline_misses_total")
        })
        .filter_map(|l| {
            let (k, v) = l.rsplit_once(' ')?;
            Some((k.to_string(), v.parse().ok()?))
        })
        .collect()
}

fn label<'a>(key: &'a str, name: &str) -> Option<&'a str> {
    let start = key.find(&format!("{name}=\""))? + name.len() + 2;
    let end = key[start..].find('"')? + start;
    Some(&key[start..end])
}

fn stages(before: &BTreeMap<String, f64>, after: &BTreeMap<String, f64>) -> Stages {
    let delta =
        |k: &str| after.get(k).copied().unwrap_or(0.0) - before.get(k).copied().unwrap_or(0.0);
    // A histogram's `_count` key: its label `name` and (count, mean) over the window.
    let histogram_mean = |k: &str, name: &str| -> Option<(String, (u64, f64))> {
        let value = label(k, name)?;
        let n = delta(k);
        let sum = delta(&k.replace("_count", "_sum"));
        (n > 0.0).then(|| (value.to_string(), (n as u64, sum / n)))
    };
    let mut out = Stages::default();
    for k in after.keys() {
        if k.starts_with("pursuit_replan_stage_seconds_count") {
            out.stages.extend(histogram_mean(k, "stage"));
        } else if k.starts_with("pursuit_replan_solve_seconds_count") {
            out.starts.extend(histogram_mean(k, "start"));
        } else if k.starts_with("pursuit_solves_total") && label(k, "source") == Some("replan") {
            if let Some(o) = label(k, "outcome") {
                let n = delta(k);
                if n > 0.0 {
                    *out.outcomes.entry(o.to_string()).or_insert(0) += n as u64;
                }
            }
        } else if k.starts_with("pursuit_observations_total")
            && label(k, "outcome") == Some("dropped")
        {
            out.observations_dropped += delta(k).max(0.0) as u64;
        } else if k.starts_with("pursuit_link_losses_total") {
            let n = delta(k).max(0.0) as u64;
            out.link_losses += n;
            if let Some(cause) = label(k, "cause") {
                *out.link_losses_by_cause
                    .entry(cause.to_string())
                    .or_default() += n;
            }
        } else if k.starts_with("pursuit_deadline_misses_total")
            && label(k, "source") == Some("replan")
        {
            out.deadline_misses += delta(k).max(0.0) as u64;
        }
    }
    out
}

fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted.get(i.min(sorted.len() - 1)).copied()
}

/// The first mission of vehicle `k`: a target crossing ahead and one obstacle between.
fn mission(k: usize) -> serde_json::Value {
    let (target, obstacle) = first_task(k);
    serde_json::json!({ "target": target, "obstacles": [obstacle] })
}

/// The target and obstacle of vehicle `k`'s first mission (positions at the mission's
/// time).
fn first_task(k: usize) -> (TargetMotion, Obstacle) {
    // Slightly different scenes per vehicle, so no two solves are the same.
    let dy = (k % 10) as f64 * 0.05;
    (
        TargetMotion::constant_velocity(10.0, 4.0 + dy, 0.0, -0.35),
        Obstacle::circle(4.0, 1.2 + dy, 0.4),
    )
}

/// Round `round` (≥ 1) of vehicle `k`'s missions with `--retask`, from `from`: the
/// previous target where it is by then (where the vehicle is, once it caught it). A
/// target 6 m away in a direction turned by the golden angle each round (and per
/// vehicle), crossing the line of sight at 0.35 m/s, an obstacle of radius 0.4 m
/// beside the midpoint.
fn next_task(from: crate::model::Vec2, k: usize, round: u32) -> (TargetMotion, Obstacle) {
    let phi = 2.399_963 * f64::from(round) + 0.618 * k as f64;
    let (s, c) = phi.sin_cos();
    let p = from + crate::model::Vec2::new(6.0 * c, 6.0 * s);
    let mid = from + crate::model::Vec2::new(3.0 * c - 0.3 * s, 3.0 * s + 0.3 * c);
    (
        TargetMotion::constant_velocity(p.x, p.y, -0.35 * s, 0.35 * c),
        Obstacle::circle(mid.x, mid.y, 0.4),
    )
}

fn free_port() -> anyhow::Result<u16> {
    free_loopback_port().context("finding a free loopback port")
}

fn spawn_service(
    args: &FleetBenchArgs,
    dir: &Path,
) -> anyhow::Result<(ServiceProcess, String, u16)> {
    let bin = match &args.service_bin {
        Some(b) => b.clone(),
        None => std::env::current_exe().context("locating this executable")?,
    };
    let (http_port, zenoh_port) = (free_port()?, free_port()?);
    let http = format!("127.0.0.1:{http_port}");
    let log = std::fs::File::create(dir.join("serve.log"))?;
    let mut cmd = std::process::Command::new(&bin);
    cmd.arg("serve")
        .args(["--http", &http])
        .arg("--db")
        .arg(dir.join("fleet.redb"))
        .args(["--zenoh-mode", "peer"])
        .args(["--zenoh-listen", &format!("tcp/127.0.0.1:{zenoh_port}")])
        .arg("--no-multicast-scouting")
        .args(["--default-planner", &args.planner])
        .args(["--update-period", &args.update_period.to_string()])
        .args(["--max-vehicles", &args.vehicles.max(1).to_string()])
        .args(
            args.publish_horizon
                .map(|h| ["--publish-horizon".to_string(), h.to_string()])
                .into_iter()
                .flatten(),
        )
        .args(&args.serve_arg)
        .env("RUST_LOG", "warn")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(log);
    let child = cmd
        .spawn()
        .with_context(|| format!("starting {} serve", bin.display()))?;
    let mut proc = ServiceProcess { child };
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        if let Ok((200, _)) = http_get(&http, "/readyz") {
            break;
        }
        if let Ok(Some(st)) = proc.child.try_wait() {
            let log = std::fs::read_to_string(dir.join("serve.log")).unwrap_or_default();
            anyhow::bail!("pursuit serve exited ({st}):\n{log}");
        }
        if Instant::now() > until {
            anyhow::bail!("pursuit serve did not become ready within 60 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok((proc, http, zenoh_port))
}

/// Runs the bench.
///
/// # Errors
/// Bad flags, a service that does not start, a Zenoh session that cannot open.
pub async fn run_bench(args: &FleetBenchArgs) -> anyhow::Result<FleetReport> {
    if args.vehicles == 0 || args.vehicles > 100_000 {
        anyhow::bail!("--vehicles must lie in [1, 100000]");
    }
    for (name, v, lo, hi) in [
        ("--seconds", args.seconds, 0.5, 3600.0),
        ("--warmup", args.warmup, 0.0, 600.0),
        ("--update-period", args.update_period, 0.01, 5.0),
        ("--control-period", args.control_period, 0.005, 0.2),
        ("--retask", args.retask.unwrap_or(10.0), 1.0, 3600.0),
        (
            "--publish-horizon",
            args.publish_horizon.unwrap_or(1.0),
            0.01,
            3600.0,
        ),
    ] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            anyhow::bail!("{name} must lie in [{lo}, {hi}], got {v}");
        }
    }
    args.planner
        .parse::<crate::plan::PlannerKind>()
        .map_err(|e| anyhow::anyhow!("--planner: {e}"))?;
    let dir = tempfile_dir()?;
    let (service, http, zenoh_port) = spawn_service(args, dir.path())?;
    let pid = service.pid().to_string();
    let rss_before = rss_kib(&pid).unwrap_or(0.0);

    let session = ZenohSettings::loopback_connector(zenoh_port).open().await?;
    let keys = Keys::new(DEFAULT_PREFIX);
    let n = args.vehicles;
    let records: Arc<Vec<Mutex<VehicleRecord>>> = Arc::new(
        (0..n)
            .map(|_| Mutex::new(VehicleRecord::default()))
            .collect(),
    );
    let index: Arc<HashMap<String, usize>> = Arc::new((0..n).map(|k| (vehicle_id(k), k)).collect());
    let (mission_tx, mut mission_rx) = tokio::sync::mpsc::unbounded_channel::<usize>();
    let plan_sub = {
        let (records, index, keys2) = (records.clone(), index.clone(), keys.clone());
        session
            .declare_subscriber(keys.all_vehicles("plan"))
            .callback(move |sample| {
                let arrival = Instant::now();
                let Some(id) = keys2.vehicle_id(sample.key_expr().as_str()) else {
                    return;
                };
                let Some(&k) = index.get(id) else { return };
                // The header only (the trajectory is skipped, not built): this process
                // shares the cores with the service.
                let payload = sample.payload().to_bytes();
                let Ok(plan) = serde_json::from_slice::<PlanHeader>(&payload) else {
                    return;
                };
                let mut r = records[k].lock().unwrap_or_else(|e| e.into_inner());
                if r.last_seq.is_some_and(|s| s >= plan.seq) {
                    return;
                }
                r.last_seq = Some(plan.seq);
                if !r.mission_sent {
                    r.mission_sent = true;
                    let _ = mission_tx.send(k);
                }
                r.plans.push(PlanRecord {
                    arrival,
                    t0: plan.t0,
                    mode: plan.mode,
                    bytes: payload.len(),
                });
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to plans: {e}"))?
    };
    // Missions go out once a vehicle is registered (its first plan, `stopped`, came).
    let retasks = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let missions = {
        let (session, keys, records) = (session.clone(), keys.clone(), records.clone());
        let (retask, retasks) = (args.retask, retasks.clone());
        tokio::spawn(async move {
            let mut rounds = tokio::task::JoinSet::new();
            while let Some(k) = mission_rx.recv().await {
                let Some(period) = retask else {
                    let body = mission(k).to_string();
                    note_mission(&records[k]);
                    if let Err(e) = session.put(keys.mission(&vehicle_id(k)), body).await {
                        tracing::warn!("putting a mission: {e}");
                    }
                    continue;
                };
                let (session, keys, records) = (session.clone(), keys.clone(), records.clone());
                let retasks = retasks.clone();
                rounds.spawn(async move {
                    let clock = || {
                        let r = records[k].lock().unwrap_or_else(|e| e.into_inner());
                        r.epoch.map(|e| e.elapsed().as_secs_f64())
                    };
                    let (mut target, mut obstacle) = first_task(k);
                    for round in 0u32.. {
                        let Some(t) = clock() else { return };
                        if round > 0 {
                            // `target` is where the last one is now.
                            (target, obstacle) = next_task(target.position(0.0), k, round);
                            retasks.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        }
                        let body = serde_json::json!({
                            "target": target, "obstacles": [obstacle], "t": t,
                        });
                        note_mission(&records[k]);
                        if let Err(e) = session
                            .put(keys.mission(&vehicle_id(k)), body.to_string())
                            .await
                        {
                            tracing::warn!("putting a mission: {e}");
                        }
                        // The fleet's new missions spread over the period (vehicle k
                        // a fraction k / N into it), not all at once.
                        let wait = if round == 0 {
                            period * (1.0 + k as f64 / n as f64)
                        } else {
                            period
                        };
                        tokio::time::sleep(Duration::from_secs_f64(wait)).await;
                        let Some(now) = clock() else { return };
                        target = target.shifted(now - t);
                    }
                });
            }
        })
    };

    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let start = Instant::now();
    let window_start = start + Duration::from_secs_f64(args.warmup);
    let window_end = window_start + Duration::from_secs_f64(args.seconds);
    let mut tasks = Vec::new();
    for k in 0..n {
        let (session, records, args) = (session.clone(), records.clone(), args.clone());
        let mut stop = stop_rx.clone();
        // Spread the starts over the first second.
        let delay = Duration::from_secs_f64(k as f64 / n as f64);
        tasks.push(tokio::spawn(async move {
            tokio::time::sleep(delay).await;
            let params = SimParams::default();
            let start_state = State::at_rest(0.0, (k % 10) as f64 * 0.05, 0.0);
            let robot = SimulatedRobot::new(params, start_state, 1000 + k as u64, 0.0);
            let estimator = DeadReckoning::new(DeadReckoningConfig {
                geometry: params.geometry,
                ..DeadReckoningConfig::default()
            });
            let autopilot = Autopilot::new(AutopilotConfig::default());
            let mut vehicle = Vehicle::new(robot, Box::new(estimator), autopilot);
            let options = LinkOptions {
                id: vehicle_id(k),
                prefix: DEFAULT_PREFIX.into(),
                control_period: args.control_period,
                t_start: 0.0,
                pacing: Pacing::RealTime { time_scale: 1.0 },
                wait_for_service: Some(Duration::from_secs(20)),
                // The benchmarked service runs the open profile (epoch-only seals).
                plan_key: None,
            };
            let shutdown = async move {
                let _ = stop.wait_for(|s| *s).await;
            };
            link::run(&session, &options, &mut vehicle, shutdown, |tick| {
                let now = Instant::now();
                let mut r = records[k].lock().unwrap_or_else(|e| e.into_inner());
                if r.epoch.is_none() {
                    r.epoch = now.checked_sub(Duration::from_secs_f64(tick.t.max(0.0)));
                }
                if now >= window_start && now < window_end {
                    r.ticks += 1;
                    if tick.command.brake == Some(BrakeReason::Stale) {
                        r.stale_ticks += 1;
                    }
                }
                ControlFlow::Continue(())
            })
            .await
        }));
    }

    tokio::time::sleep_until(window_start.into()).await;
    let metrics_before = scrape(&http);
    let cpu_before = (cpu_ticks(&pid), cpu_ticks("self"), Instant::now());
    tokio::time::sleep_until(window_end.into()).await;
    let cpu_after = (cpu_ticks(&pid), cpu_ticks("self"), Instant::now());
    let metrics_after = scrape(&http);
    let rss_after = rss_kib(&pid).unwrap_or(0.0);
    let load_average = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|l| l.split_whitespace().next()?.parse().ok());
    let _ = stop_tx.send(true);
    for t in tasks {
        match t.await {
            Ok(Ok(_)) => {}
            Ok(Err(e)) => tracing::warn!("vehicle loop: {e:#}"),
            Err(e) => tracing::warn!("vehicle task: {e}"),
        }
    }
    missions.abort();
    let _ = plan_sub.undeclare().await;
    let _ = session.close().await;
    drop(service);

    let wall = cpu_after
        .2
        .duration_since(cpu_before.2)
        .as_secs_f64()
        .max(1e-9);
    let hz = clock_ticks_per_s();
    let cores = |a: Option<u64>, b: Option<u64>| match (a, b) {
        (Some(a), Some(b)) => b.saturating_sub(a) as f64 / hz / wall,
        _ => f64::NAN,
    };
    // Plans per second of each vehicle, in vehicle order.
    let mut by_vehicle = Vec::with_capacity(n);
    let mut all_up_after = Some(0.0_f64);
    let mut latencies = Vec::new();
    let (mut first_latencies, mut replan_latencies) = (Vec::new(), Vec::new());
    let mut plan_bytes = 0.0;
    let (mut late, mut missed, mut stale, mut ticks, mut stopped) = (0, 0, 0, 0, 0);
    let mut modes = BTreeMap::new();
    let due = (args.seconds / args.update_period).floor() as u64;
    for r in records.iter() {
        let r = r.lock().unwrap_or_else(|e| e.into_inner());
        let mut count = 0u64;
        let arrivals: Vec<Instant> = r.plans.iter().map(|p| p.arrival).collect();
        let firsts = first_after(&arrivals, &r.missions);
        for (
            PlanRecord {
                arrival,
                t0,
                mode,
                bytes,
            },
            &first,
        ) in r.plans.iter().zip(&firsts)
        {
            if *arrival < window_start || *arrival >= window_end {
                continue;
            }
            count += 1;
            plan_bytes += *bytes as f64;
            *modes.entry(mode.clone()).or_insert(0) += 1;
            if mode == "stopped" {
                stopped += 1;
            }
            if let Some(epoch) = r.epoch {
                let observed = epoch + Duration::from_secs_f64(t0.max(0.0));
                let latency = arrival.saturating_duration_since(observed).as_secs_f64();
                if latency > args.update_period + 1e-9 {
                    late += 1;
                }
                latencies.push(latency);
                if first {
                    first_latencies.push(latency);
                } else {
                    replan_latencies.push(latency);
                }
            }
        }
        missed += due.saturating_sub(count);
        stale += r.stale_ticks;
        ticks += r.ticks;
        by_vehicle.push(count as f64 / args.seconds);
        all_up_after = match (all_up_after, r.plans.first()) {
            (Some(t), Some(p)) => Some(t.max(p.arrival.duration_since(start).as_secs_f64())),
            _ => None,
        };
    }
    let mut rates = by_vehicle.clone();
    rates.sort_by(f64::total_cmp);
    let median_rate = percentile(&rates, 0.5).unwrap_or(0.0);
    let mut slowest: Vec<(String, f64)> = by_vehicle
        .iter()
        .enumerate()
        .filter(|(_, &r)| r < 0.8 * median_rate)
        .map(|(k, &r)| (vehicle_id(k), r))
        .collect();
    let vehicles_below_fair_share = slowest.len();
    slowest.sort_by(|a, b| a.1.total_cmp(&b.1));
    slowest.truncate(3);
    latencies.sort_by(f64::total_cmp);
    first_latencies.sort_by(f64::total_cmp);
    replan_latencies.sort_by(f64::total_cmp);
    let stages = stages(&metrics_before, &metrics_after);
    Ok(FleetReport {
        replans_past_deadline: stages.deadline_misses,
        planner: args.planner.clone(),
        vehicles: n,
        seconds: args.seconds,
        update_period: args.update_period,
        retask: args.retask,
        retasks: retasks.load(std::sync::atomic::Ordering::Relaxed),
        plans_per_s_median: median_rate,
        plans_per_s_worst: rates.first().copied().unwrap_or(0.0),
        plans_per_s_best: rates.last().copied().unwrap_or(0.0),
        vehicles_below_fair_share,
        slowest,
        all_up_after,
        warmup: args.warmup,
        latency_p50: percentile(&latencies, 0.5),
        latency_p99: percentile(&latencies, 0.99),
        latency_max: latencies.last().copied(),
        replan_latency_p99: percentile(&replan_latencies, 0.99),
        first_plans: first_latencies.len(),
        first_plan_latency_p50: percentile(&first_latencies, 0.5),
        first_plan_latency_p99: percentile(&first_latencies, 0.99),
        plan_bytes_mean: (!latencies.is_empty()).then(|| plan_bytes / latencies.len() as f64),
        publish_horizon: args.publish_horizon,
        late_replans: late,
        missed_replans: missed,
        stale_braking_ticks: stale,
        ticks,
        stopped_plans: stopped,
        modes,
        service_cpu: cores(cpu_before.0, cpu_after.0),
        fleet_cpu: cores(cpu_before.1, cpu_after.1),
        memory_per_vehicle_kib: (rss_after - rss_before).max(0.0) / n as f64,
        service_rss_mib: rss_after / 1024.0,
        stages,
        load_average,
    })
}

/// For each arrival (in order), whether it is the first after one of `missions`
/// (instants in order): that mission's first plan.
fn first_after(arrivals: &[Instant], missions: &[Instant]) -> Vec<bool> {
    let mut missions = missions.iter().peekable();
    arrivals
        .iter()
        .map(|a| {
            let mut first = false;
            while missions.next_if(|m| *m <= a).is_some() {
                first = true;
            }
            first
        })
        .collect()
}

/// Notes that a mission is put for the vehicle of `record` now.
fn note_mission(record: &Mutex<VehicleRecord>) {
    let mut r = record.lock().unwrap_or_else(|e| e.into_inner());
    r.missions.push(Instant::now());
}

fn vehicle_id(k: usize) -> String {
    format!("fleet-{k:05}")
}

/// `pursuit bench fleet`: runs the bench and prints its table (or JSON).
///
/// # Errors
/// As [`run_bench`].
pub fn run(args: FleetBenchArgs) -> anyhow::Result<()> {
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .try_init();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    let report = runtime.block_on(run_bench(&args))?;
    runtime.shutdown_timeout(Duration::from_secs(2));
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{}", report.table().render());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_means_and_outcomes_from_two_scrapes() {
        let parse = |t: &str| -> BTreeMap<String, f64> {
            t.lines()
                .filter_map(|l| {
                    let (k, v) = l.rsplit_once(' ')?;
                    Some((k.to_string(), v.parse().ok()?))
                })
                .collect()
        };
        let before = parse(
            "pursuit_replan_stage_seconds_sum{stage=\"solve\"} 1\n\
             pursuit_replan_stage_seconds_count{stage=\"solve\"} 10\n\
             pursuit_solves_total{planner=\"intercept\",source=\"replan\",outcome=\"ok\"} 10",
        );
        let after = parse(
            "pursuit_replan_stage_seconds_sum{stage=\"solve\"} 3\n\
             pursuit_replan_stage_seconds_count{stage=\"solve\"} 30\n\
             pursuit_solves_total{planner=\"intercept\",source=\"replan\",outcome=\"ok\"} 30\n\
             pursuit_replan_solve_seconds_sum{start=\"warm\"} 0.5\n\
             pursuit_replan_solve_seconds_count{start=\"warm\"} 25\n\
             pursuit_solves_total{planner=\"intercept\",source=\"request\",outcome=\"ok\"} 5\n\
             pursuit_observations_total{outcome=\"dropped\"} 4\n\
             pursuit_deadline_misses_total{source=\"replan\"} 3\n\
             pursuit_deadline_misses_total{source=\"request\"} 9\n\
             pursuit_link_losses_total{cause=\"timeout\"} 7\n\
             pursuit_link_losses_total{cause=\"liveliness\"} 0",
        );
        let s = stages(&before, &after);
        let (n, mean) = s.stages["solve"];
        assert_eq!(n, 20);
        assert!((mean - 0.1).abs() < 1e-12);
        assert_eq!(s.outcomes.get("ok"), Some(&20));
        assert_eq!(s.starts["warm"].0, 25);
        assert!((s.starts["warm"].1 - 0.02).abs() < 1e-12);
        assert!(!s.starts.contains_key("cold"));
        assert_eq!(s.observations_dropped, 4);
        assert_eq!(s.deadline_misses, 3);
        assert_eq!(s.link_losses, 7);
        assert_eq!(s.link_losses_by_cause.get("timeout"), Some(&7));
        assert_eq!(s.link_losses_by_cause.get("liveliness"), Some(&0));
        assert_eq!(percentile(&[1.0, 2.0, 3.0], 0.5), Some(2.0));
        assert_eq!(percentile(&[], 0.5), None);
    }

    /// Each `--retask` mission puts a crossing target 6 m from the last one, in a new
    /// direction each round, with its obstacle beside the midpoint (off the line, so
    /// the start is never inside it).
    #[test]
    fn a_missions_first_plan_is_the_first_to_arrive_after_it() {
        let t = Instant::now();
        let at = |ms: u64| t + Duration::from_millis(ms);
        let arrivals = [at(0), at(100), at(200), at(300), at(400), at(500)];
        // Missions at 50 ms, at 250 and 260 ms (two before one plan: one first plan),
        // and at 600 ms (no plan after it).
        let missions = [at(50), at(250), at(260), at(600)];
        assert_eq!(
            first_after(&arrivals, &missions),
            [false, true, false, true, false, false]
        );
        // A mission put at a plan's arrival instant: that plan is its first.
        assert_eq!(first_after(&arrivals[..2], &[at(100)]), [false, true]);
        assert_eq!(first_after(&arrivals, &[]), [false; 6]);
    }

    #[test]
    fn retask_targets_cross_six_metres_away_in_turning_directions() {
        let from = crate::model::Vec2::new(2.0, -1.0);
        let mut directions = Vec::new();
        for round in 1..=5 {
            let (target, obstacle) = next_task(from, 3, round);
            let r = target.position(0.0) - from;
            assert!((r.norm() - 6.0).abs() < 1e-9, "round {round}: {}", r.norm());
            assert!(target.velocity(0.0).dot(&r).abs() < 1e-9, "crossing");
            assert!((target.speed() - 0.35).abs() < 1e-9);
            let mid = from + r * 0.5;
            let d = (obstacle.center(0.0) - mid).norm();
            assert!((d - 0.3).abs() < 1e-9, "obstacle {d} m from the midpoint");
            assert!(obstacle.boundary_distance(from, 0.0) > 2.0);
            directions.push(r.y.atan2(r.x));
        }
        for w in directions.windows(2) {
            let turn = crate::model::wrap_angle(w[1] - w[0]).abs();
            assert!(turn > 0.5, "directions {directions:?}");
        }
    }
}
