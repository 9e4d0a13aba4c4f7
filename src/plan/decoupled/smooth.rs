//! The smoothing filter of chapter 4: at a switching instant `t_s` the old and new
//! controls are blended over `[t_s − τ, t_s]` by a mixing function `α(t)`,
//! `u(t) = (1 − α) u_old(t) + α u_new(t)`, with `τ` set by the jump in the control level
//! and the slew-rate limits.
//!
//! `α` is the quintic smoothstep `α(σ) = 10σ³ − 15σ⁴ + 6σ⁵`, `σ = (t − t_s + τ)/τ`:
//! `α(0) = 0`, `α(1) = 1`, and its first and second derivatives vanish at both ends (so
//! the blended control joins both controllers with continuous rate and acceleration).
//! Its largest slope is `15/8` at `σ = ½`, so a jump `Δu` blended over `τ` changes at
//! most at `(15/8)·Δu/τ` (plus the controllers' own rates): the filter chooses
//! `τ = (15/8)·max(|Δv|/a, |Δω|/α_lim)`, the shortest window that respects the slew
//! limits `a` (`limits.a_max`, default `v_max / 0.5 s`) and `α_lim`
//! (`limits.alpha_max`, default `ω_max / 0.5 s`).

use crate::model::Limits;

/// Largest slope of [`mixing`].
pub const MIXING_PEAK_SLOPE: f64 = 15.0 / 8.0;
/// Default time to slew the full speed range when `limits.a_max` is absent (s).
pub const DEFAULT_SPEED_SLEW_TIME: f64 = 0.5;
/// Default time to slew the full turn-rate range when `limits.alpha_max` is absent (s).
pub const DEFAULT_TURN_SLEW_TIME: f64 = 0.5;
/// Longest smoothing window (s).
pub const MAX_WINDOW: f64 = 3.0;

/// The mixing function `α(σ)` on `[0, 1]` (clamped outside).
pub fn mixing(sigma: f64) -> f64 {
    let s = if sigma.is_nan() {
        0.0
    } else {
        sigma.clamp(0.0, 1.0)
    };
    s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
}

/// The slew-rate limits in force: `(a, α)` from the limits or the documented defaults.
pub fn slew_limits(limits: &Limits) -> (f64, f64) {
    (
        limits
            .a_max
            .unwrap_or(limits.v_max / DEFAULT_SPEED_SLEW_TIME),
        limits
            .alpha_max
            .unwrap_or(limits.omega_max / DEFAULT_TURN_SLEW_TIME),
    )
}

/// Smoothing window `τ` (s) for a control jump `(Δv, Δω)`: `(15/8)·max(|Δv|/a,
/// |Δω|/α)`, at least `min_window`, at most [`MAX_WINDOW`].
pub fn window(dv: f64, dw: f64, limits: &Limits, min_window: f64) -> f64 {
    let (a, al) = slew_limits(limits);
    let tau = MIXING_PEAK_SLOPE * (dv.abs() / a).max(dw.abs() / al);
    if tau.is_finite() {
        tau.clamp(min_window, MAX_WINDOW.max(min_window))
    } else {
        MAX_WINDOW
    }
}

/// Blends two controls: `(1 − α) old + α new`.
pub fn blend(old: (f64, f64), new: (f64, f64), alpha: f64) -> (f64, f64) {
    (
        (1.0 - alpha) * old.0 + alpha * new.0,
        (1.0 - alpha) * old.1 + alpha * new.1,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mixing_is_smooth_and_monotone() {
        assert_eq!(mixing(0.0), 0.0);
        assert!((mixing(1.0) - 1.0).abs() < 1e-15);
        assert!((mixing(0.5) - 0.5).abs() < 1e-15);
        let e = 1e-6;
        // zero slope at the ends, peak slope 15/8 at the middle
        assert!((mixing(e) - mixing(0.0)) / e < 1e-9);
        assert!((mixing(1.0) - mixing(1.0 - e)) / e < 1e-9);
        let mid = (mixing(0.5 + e) - mixing(0.5 - e)) / (2.0 * e);
        assert!((mid - MIXING_PEAK_SLOPE).abs() < 1e-6);
        let mut prev = 0.0;
        for i in 1..=100 {
            let a = mixing(i as f64 / 100.0);
            assert!(a >= prev);
            prev = a;
        }
    }

    #[test]
    fn window_respects_the_slew_limit() {
        let l = Limits {
            v_max: 1.0,
            omega_max: 2.0,
            a_max: Some(0.5),
            alpha_max: Some(4.0),
        };
        // |Δv| = 0.4 at 0.5 m/s² → 0.8 s, |Δω| = 2 at 4 rad/s² → 0.5 s; × 15/8
        let tau = window(0.4, 2.0, &l, 0.0);
        assert!((tau - 1.5).abs() < 1e-12);
        // peak blended slew = (15/8)·Δ/τ ≤ limit
        let n = 10_000;
        let mut peak: f64 = 0.0;
        for i in 0..n {
            let a0 = mixing(i as f64 / n as f64);
            let a1 = mixing((i + 1) as f64 / n as f64);
            peak = peak.max((a1 - a0) * 0.4 / (tau / n as f64));
        }
        assert!(peak <= 0.5 + 1e-6);
        // defaults when the limits are absent
        let d = Limits::default();
        assert_eq!(slew_limits(&d), (2.0, 4.0));
    }
}
