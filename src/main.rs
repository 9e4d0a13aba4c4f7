//! The `pursuit` command line: `plan`, `intercept`, `study`, `serve`, `demo`,
//! `bench fleet`, `bench faults`, `healthcheck`.

use anyhow::Context;
use clap::{Parser, Subcommand};
use pursuit::wire::{self, Problem};
use std::io::{Read, Write};
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "pursuit",
    version,
    about = "Planning for wheeled pursuit vehicles"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Answer one `/v1/plan` request (JSON file, or `-` for stdin) on stdout.
    Plan {
        #[arg(long, value_name = "FILE")]
        request: PathBuf,
    },
    /// Answer one `/v1/intercept-time` request (JSON file, or `-` for stdin) on stdout.
    Intercept {
        #[arg(long, value_name = "FILE")]
        request: PathBuf,
    },
    /// Run a case study of the thesis and print its table.
    Study {
        /// One of: path-search, intercept-weights, guidance, barrier-weights,
        /// obstacle-methods, observer, tracking.
        name: String,
        /// Print the rows as a JSON array instead of a table.
        #[arg(long)]
        json: bool,
        /// Also write SVG plots into this directory.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
    /// Run the planning service (HTTP + Zenoh).
    Serve(Box<pursuit::service::config::ServeArgs>),
    /// End-to-end demo: in-process service and Zenoh peer, a simulated vehicle
    /// intercepting a target in closed loop.
    Demo(pursuit::demo::DemoArgs),
    /// Benchmarks of the running system.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Exit 0 when the local service answers `GET /livez` with 200 (the container
    /// image's healthcheck; needs no curl). An unspecified address (0.0.0.0, ::)
    /// means the loopback address of its family.
    Healthcheck {
        /// The service's HTTP address.
        #[arg(long, value_name = "ADDR", env = "PURSUIT_HTTP", default_value = pursuit::service::config::DEFAULT_HTTP)]
        http: SocketAddr,
        /// Connect, send and receive timeout, s.
        #[arg(long, value_name = "SECONDS", default_value_t = 2.0)]
        timeout: f64,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// N simulated vehicles in closed loop over real Zenoh against `pursuit serve` in
    /// its own process; prints plans per vehicle per second, latencies, CPU, memory and
    /// where the replan time goes.
    Fleet(pursuit::fleet_bench::FleetBenchArgs),
    /// N simulated vehicles tracking over real Zenoh against the service (in this
    /// process, on a database) while faults are injected in turn: a subscriber stalls,
    /// a bridge is killed and restarted, the service restarts, a vehicle's link drops
    /// silently, a link is reset. Prints per fault: plans lost, seq gaps, stale plans
    /// executed (must be 0), registrations lost (must be 0), time to `stopped` (at most
    /// the link timeout + 0.1 s), to braking and to driving again; exits 1 on a
    /// violation.
    Faults(pursuit::fault_bench::FaultBenchArgs),
}

fn read_request(path: &Path) -> anyhow::Result<Vec<u8>> {
    if path == Path::new("-") {
        let mut buf = Vec::new();
        std::io::stdin().read_to_end(&mut buf)?;
        Ok(buf)
    } else {
        std::fs::read(path).with_context(|| format!("reading {}", path.display()))
    }
}

fn fail(p: &Problem) -> ExitCode {
    eprintln!("{}", serde_json::to_string_pretty(p).unwrap_or_default());
    ExitCode::from(2)
}

/// `GET /livez` on `addr` over plain HTTP/1.0; `Ok` when the status is 200.
///
/// # Errors
/// Connection, timeout or I/O failures, and any other status line.
fn healthcheck(mut addr: SocketAddr, timeout: Duration) -> anyhow::Result<()> {
    if addr.ip().is_unspecified() {
        addr.set_ip(match addr.ip() {
            IpAddr::V4(_) => IpAddr::V4(Ipv4Addr::LOCALHOST),
            IpAddr::V6(_) => IpAddr::V6(Ipv6Addr::LOCALHOST),
        });
    }
    let mut stream = TcpStream::connect_timeout(&addr, timeout)
        .with_context(|| format!("connecting to {addr}"))?;
    stream.set_read_timeout(Some(timeout))?;
    stream.set_write_timeout(Some(timeout))?;
    write!(stream, "GET /livez HTTP/1.0\r\nHost: {addr}\r\n\r\n")?;
    let mut head = Vec::new();
    stream.take(256).read_to_end(&mut head)?;
    let status = String::from_utf8_lossy(&head);
    let status = status.lines().next().unwrap_or_default();
    match status.split_whitespace().nth(1) {
        Some("200") => Ok(()),
        _ => anyhow::bail!("GET http://{addr}/livez answered {status:?}"),
    }
}

/// Writes `text` and a newline to stdout. A closed stdout (`pursuit plan … | head`)
/// ends the output quietly instead of panicking as `println!` does.
///
/// # Errors
/// Any write error other than a broken pipe.
fn print_out(text: &str) -> anyhow::Result<()> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Plan { request } => {
            let body = read_request(&request)?;
            let req: wire::PlanRequest = match wire::parse_json(&body) {
                Ok(r) => r,
                Err(p) => return Ok(fail(&p)),
            };
            match pursuit::plan::plan(&req) {
                Ok(resp) => print_out(&serde_json::to_string_pretty(&resp)?)?,
                Err(e) => return Ok(fail(&Problem::from_validation(&e))),
            }
        }
        Command::Intercept { request } => {
            let body = read_request(&request)?;
            let req: wire::InterceptRequest = match wire::parse_json(&body) {
                Ok(r) => r,
                Err(p) => return Ok(fail(&p)),
            };
            match pursuit::plan::intercept::intercept_time(&req) {
                Ok(resp) => print_out(&serde_json::to_string_pretty(&resp)?)?,
                Err(e) => return Ok(fail(&Problem::from_validation(&e))),
            }
        }
        Command::Study { name, json, out } => {
            let output = pursuit::study::run(&name)?;
            if json {
                print_out(&serde_json::to_string_pretty(&output.json_rows())?)?;
            } else {
                for t in &output.tables {
                    print_out(&t.render())?;
                }
            }
            if let Some(dir) = out {
                std::fs::create_dir_all(&dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
                for (name, svg) in &output.plots {
                    let p = dir.join(name);
                    std::fs::write(&p, svg).with_context(|| format!("writing {}", p.display()))?;
                    eprintln!("wrote {}", p.display());
                }
            }
        }
        Command::Serve(args) => pursuit::service::server::run(*args)?,
        Command::Demo(args) => pursuit::demo::run(args)?,
        Command::Bench(BenchCommand::Fleet(args)) => pursuit::fleet_bench::run(args)?,
        Command::Bench(BenchCommand::Faults(args)) => {
            if !pursuit::fault_bench::run(args)? {
                return Ok(ExitCode::FAILURE);
            }
        }
        Command::Healthcheck { http, timeout } => {
            let timeout = Duration::try_from_secs_f64(timeout)
                .ok()
                .filter(|t| !t.is_zero())
                .context("--timeout must be a positive number of seconds")?;
            healthcheck(http, timeout)?;
        }
    }
    Ok(ExitCode::SUCCESS)
}
