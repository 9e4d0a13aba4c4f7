//! The work budget of one solve: the most simulation steps and trajectory points it may
//! ask for ([`Budget::max_points`], at most [`MAX_TRAJECTORY_POINTS`]; a request over it
//! is refused up front with a 422 naming the option) and a cooperative cancellation
//! flag ([`Cancel`]) that whoever runs the solve raises when its deadline has passed.
//!
//! Pure: there is no clock here. The planners only read the flag between iterations
//! (the intercept solver's SQP and shooting iterations, its starts and mesh levels;
//! the barrier MPC's closed-loop steps) and stop early, answering what they have; the
//! caller, already past its deadline, drops that answer.

use super::options::MAX_TRAJECTORY_POINTS;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A cancellation flag shared by a solve and its runner. The default is a flag that
/// is never raised.
#[derive(Clone, Default)]
pub struct Cancel(Option<Arc<AtomicBool>>);

impl Cancel {
    /// A flag that [`Self::cancel`] can raise (on this value or any clone of it).
    pub fn new() -> Self {
        Self(Some(Arc::new(AtomicBool::new(false))))
    }

    /// Raises the flag: the solve stops at its next check.
    pub fn cancel(&self) {
        if let Some(f) = &self.0 {
            f.store(true, Ordering::Relaxed);
        }
    }

    /// Whether the flag is raised.
    pub fn is_cancelled(&self) -> bool {
        self.0.as_ref().is_some_and(|f| f.load(Ordering::Relaxed))
    }
}

impl std::fmt::Debug for Cancel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Cancel({})", self.is_cancelled())
    }
}

/// Not part of what is solved: two problems that differ only in their flags are the
/// same problem.
impl PartialEq for Cancel {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// The limits of one solve (see the module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct Budget {
    /// Most simulation steps / trajectory points (`time_limit / dt` and the like),
    /// at most [`MAX_TRAJECTORY_POINTS`].
    pub max_points: usize,
    /// Raised when the solve's deadline has passed.
    pub cancel: Cancel,
}

impl Default for Budget {
    fn default() -> Self {
        Self {
            max_points: MAX_TRAJECTORY_POINTS,
            cancel: Cancel::default(),
        }
    }
}

impl Budget {
    /// A budget of `max_points` (capped at [`MAX_TRAJECTORY_POINTS`], at least 1) with
    /// the flag `cancel`.
    pub fn new(max_points: usize, cancel: Cancel) -> Self {
        Self {
            max_points: max_points.clamp(1, MAX_TRAJECTORY_POINTS),
            cancel,
        }
    }

    /// Whether the solve should stop now.
    pub fn cancelled(&self) -> bool {
        self.cancel.is_cancelled()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_raised_flag_is_seen_by_every_clone_and_the_default_never_rises() {
        let c = Cancel::new();
        let b = Budget::new(10 * MAX_TRAJECTORY_POINTS, c.clone());
        assert_eq!(b.max_points, MAX_TRAJECTORY_POINTS);
        assert!(!b.cancelled());
        c.cancel();
        assert!(b.cancelled());
        let never = Cancel::default();
        never.cancel();
        assert!(!never.is_cancelled());
        assert_eq!(Budget::default(), b);
    }
}
