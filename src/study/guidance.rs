//! Study `guidance` (being written).

use super::StudyOutput;

/// Runs the study.
///
/// # Errors
/// Not available yet.
pub fn run() -> anyhow::Result<StudyOutput> {
    anyhow::bail!("study `guidance` is not available in this build yet")
}
