//! `pursuit demo` (being written).

/// Flags of `pursuit demo`.
#[derive(Debug, Clone, clap::Args)]
pub struct DemoArgs {}

/// Runs the demo.
///
/// # Errors
/// Not available yet.
pub fn run(_args: DemoArgs) -> anyhow::Result<()> {
    anyhow::bail!("`pursuit demo` is coming with the service issue")
}
