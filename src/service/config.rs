//! `pursuit serve` configuration (being written).

/// Flags of `pursuit serve`.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {}

/// Runs the service.
///
/// # Errors
/// Not available yet.
pub fn run(_args: ServeArgs) -> anyhow::Result<()> {
    anyhow::bail!("`pursuit serve` is coming with the service issue")
}
