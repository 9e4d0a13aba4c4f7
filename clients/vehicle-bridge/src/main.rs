//! The `vehicle-bridge` binary (see [`vehicle_bridge::cli`]).

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = vehicle_bridge::cli::Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    match vehicle_bridge::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            // Bad input files of the tools exit 2, as bad flags do.
            if e.downcast_ref::<vehicle_bridge::camera_tools::InputError>()
                .is_some()
            {
                std::process::ExitCode::from(2)
            } else {
                std::process::ExitCode::FAILURE
            }
        }
    }
}
