//! Closed-loop tracking controller (chapter 6).

use pursuit::control::{TrackingController, TrackingGains};
use pursuit::model::{Limits, State};
use pursuit::sim::{SensorParams, SimParams, SimRobot};
use pursuit::study::tracking::{limits, offset_start, reference_plan, simulate, Feedback};

#[test]
fn converges_from_an_offset_start_within_the_limits() {
    let plan = reference_plan();
    let mut params = SimParams {
        sensors: SensorParams::ideal(),
        ..SimParams::default()
    };
    params.slip.ratio_per_accel = 0.0;
    params.slip.ratio_per_speed = 0.0;
    params.slip.angle_per_lateral_accel = 0.0;
    let mut robot = SimRobot::new(params, offset_start(), 1);
    let lim = limits();
    let mut c = TrackingController::new(TrackingGains::with_natural_frequency(2.0), lim);
    let mut errs = Vec::new();
    for _ in 0..1000 {
        let t = robot.time();
        let (v, w) = c.command(t, &robot.truth().state(), &plan);
        assert!(lim.admits(v, w, 1e-12), "({v}, {w}) beyond the limits");
        robot.step(v, w, 0.01);
        let r = TrackingController::reference(&plan, robot.time()).unwrap();
        let s = robot.truth();
        errs.push((s.x - r.x).hypot(s.y - r.y));
    }
    assert!(errs[0] > 0.4);
    assert!(
        errs[600..].iter().all(|e| *e < 0.01),
        "max late error {:?}",
        errs[600..].iter().cloned().fold(0.0, f64::max)
    );
}

#[test]
fn higher_gain_converges_faster_with_larger_initial_control() {
    let slow = simulate(1.0, Feedback::Truth, 1);
    let fast = simulate(4.0, Feedback::Truth, 1);
    let (ts, tf) = (slow.settle_s.unwrap(), fast.settle_s.unwrap());
    assert!(tf < ts, "{tf} vs {ts}");
    assert!(fast.peak_omega > slow.peak_omega);
    assert!(fast.rmse_tracking < slow.rmse_tracking);
}

#[test]
fn closed_loop_with_the_ekf_on_a_slippery_floor_converges() {
    let r = simulate(2.0, Feedback::Ekf, 3);
    assert!(
        r.settle_s.is_some(),
        "never settled, final error {}",
        r.final_error
    );
    assert!(r.final_error < 0.03);
}

#[test]
fn rate_limits_are_respected() {
    let lim = Limits {
        v_max: 1.0,
        omega_max: 2.0,
        a_max: Some(1.0),
        alpha_max: Some(4.0),
    };
    let plan = reference_plan();
    let mut c = TrackingController::new(TrackingGains::with_natural_frequency(8.0), lim);
    let far = State::at_rest(-2.0, 2.0, 3.0);
    let (mut pv, mut pw) = c.command(0.0, &far, &plan);
    for k in 1..100 {
        let t = k as f64 * 0.02;
        let (v, w) = c.command(t, &far, &plan);
        assert!(lim.admits(v, w, 1e-12));
        assert!((v - pv).abs() <= 1.0 * 0.02 + 1e-12 && (w - pw).abs() <= 4.0 * 0.02 + 1e-12);
        (pv, pw) = (v, w);
    }
}

#[test]
fn gains_validate() {
    assert_eq!(
        TrackingGains::with_natural_frequency(-1.0)
            .validate()
            .unwrap_err()
            .field,
        "natural_frequency"
    );
    assert_eq!(
        TrackingGains {
            damping: f64::NAN,
            ..TrackingGains::default()
        }
        .validate()
        .unwrap_err()
        .field,
        "damping"
    );
}

/// Item 4 of issue 16: on the independent dynamic robot on a slippery floor, feeding the
/// adaptive EKF's slip estimate forward lowers the steady tracking error and removes
/// most of the along-track lag the plain law leaves (side by side, same seed), and stays
/// stable at a high gain.
#[test]
fn slip_feed_forward_removes_the_steady_lag_on_the_dynamic_robot() {
    for gain in [1.0, 2.0, 4.0] {
        let plain = simulate(gain, Feedback::EkfDynamic, 11);
        let aware = simulate(gain, Feedback::EkfDynamicSlipAware, 11);
        assert!(
            aware.rmse_after_s < plain.rmse_after_s,
            "a = {gain}: {} vs {}",
            aware.rmse_after_s,
            plain.rmse_after_s
        );
        assert!(aware.settle_s.is_some(), "a = {gain}: never settled");
        if gain < 3.0 {
            assert!(
                aware.mean_lag.abs() < 0.6 * plain.mean_lag.abs(),
                "a = {gain}: lag {} vs {}",
                aware.mean_lag,
                plain.mean_lag
            );
        }
    }
}
