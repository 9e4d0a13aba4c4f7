//! Study `obstacle-methods` (being written).

use super::StudyOutput;

/// Runs the study.
///
/// # Errors
/// Not available yet.
pub fn run() -> anyhow::Result<StudyOutput> {
    anyhow::bail!("study `obstacle-methods` is not available in this build yet")
}
