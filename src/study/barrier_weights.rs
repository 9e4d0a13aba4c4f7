//! Study `barrier-weights` (being written).

use super::StudyOutput;

/// Runs the study.
///
/// # Errors
/// Not available yet.
pub fn run() -> anyhow::Result<StudyOutput> {
    anyhow::bail!("study `barrier-weights` is not available in this build yet")
}
