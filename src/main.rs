//! The `pursuit` command line: `plan`, `intercept`, `study`, `serve`, `demo`.

use anyhow::Context;
use clap::{Parser, Subcommand};
use pursuit::wire::{self, Problem};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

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
                Ok(resp) => println!("{}", serde_json::to_string_pretty(&resp)?),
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
                Ok(resp) => println!("{}", serde_json::to_string_pretty(&resp)?),
                Err(e) => return Ok(fail(&Problem::from_validation(&e))),
            }
        }
        Command::Study { name, json, out } => {
            let output = pursuit::study::run(&name)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&output.json_rows())?);
            } else {
                for t in &output.tables {
                    println!("{}", t.render());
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
        Command::Serve(args) => pursuit::service::config::run(*args)?,
        Command::Demo(args) => pursuit::demo::run(args)?,
    }
    Ok(ExitCode::SUCCESS)
}
