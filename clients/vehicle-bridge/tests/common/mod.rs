//! Shared by the vision tests and the detection bench (`benches/detect.rs` includes
//! this file by path): the synthetic overhead camera the accuracy figures refer to.

use std::f64::consts::FRAC_PI_2;
use vehicle_bridge::vision::lens::{CameraModel, Distortion, Lens, Mount};

/// A camera 2.5 m above `(1, 0.5)` looking straight down, image top facing `pan`.
pub fn overhead_camera(width: u32, height: u32) -> CameraModel {
    // About 70° across, like a common USB camera.
    let f = width as f64 * 0.72;
    let lens = Lens {
        fx: f,
        fy: f * 1.002,
        cx: width as f64 / 2.0 + 3.5,
        cy: height as f64 / 2.0 - 2.0,
        skew: 0.0,
        distortion: Distortion {
            k1: -0.24,
            k2: 0.07,
            p1: 0.0009,
            p2: -0.0006,
            k3: -0.008,
        },
    };
    let mount = Mount {
        x: 1.0,
        y: 0.5,
        height: 2.5,
        tilt: FRAC_PI_2,
        pan: 0.4,
    };
    CameraModel::new(width, height, lens, &mount).expect("a valid camera")
}
