//! The bridge's eyes: AprilTag detection on camera frames and the scene they show.
//!
//! - [`lens`]: calibration file (OpenCV / ROS `camera_info` YAML), Brown–Conrady lens,
//!   raw pixels ⇄ ground plane through the camera mount.
//! - [`detector`]: AprilTag detection ([`kornia_apriltag`]) and marker poses on their
//!   plane.
//! - [`markers`]: the marker map file and the scene front end (pose fix, target,
//!   obstacles as observations).
//! - [`render`]: synthetic frames through the camera model (tests, bench, simulator,
//!   tag sheets).
//! - [`track`]: region-of-interest tracking: the detector on windows around the last
//!   detections between periodic whole-frame searches.
//! - [`source`]: frame sources (image files, the simulator, V4L2 cameras) and the camera
//!   thread that detects on them, stamping capture times on the bridge's clock.
//!
//! All but [`source`] is pure.

pub mod detector;
pub mod lens;
pub mod markers;
pub mod render;
pub mod source;
pub mod track;
