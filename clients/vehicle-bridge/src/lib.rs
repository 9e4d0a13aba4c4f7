//! `vehicle-bridge`: drives a real or simulated pursuit robot from plans received over
//! Zenoh (`api/zenoh.md`), with local closed-loop tracking at control rate and a
//! watchdog stop ([`pursuit::vehicle`]).
//!
//! - [`protocol`]: the robot's UDP datagrams (`api/robot-udp.md`). Pure.
//! - [`udp_robot`]: the real robot over UDP plus camera marker detections.
//! - [`fake_robot`]: a fake microcontroller running the simulator behind the UDP
//!   protocol (loopback tests, `vehicle-bridge fake-robot`).
//! - [`vision`]: AprilTag detection on camera frames, the camera model and the marker
//!   map (pose fix, target and obstacles from what the camera sees).
//! - [`camera_tools`]: `detect`, `tag-sheet`, `render-frame` and the camera files.
//! - [`cli`]: the command line.

pub mod camera_tools;
pub mod cli;
pub mod fake_robot;
pub mod protocol;
pub mod udp_robot;
pub mod vision;
