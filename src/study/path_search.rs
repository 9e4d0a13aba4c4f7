//! Study `path-search` (being written).

use super::StudyOutput;

/// Runs the study.
///
/// # Errors
/// Not available yet.
pub fn run() -> anyhow::Result<StudyOutput> {
    anyhow::bail!("study `path-search` is not available in this build yet")
}
