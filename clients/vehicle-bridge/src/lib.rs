//! `vehicle-bridge`: drives a real or simulated pursuit robot from plans received over
//! Zenoh (`api/zenoh.md`), with local closed-loop tracking at control rate and a
//! watchdog stop ([`pursuit::vehicle`]).
//!
//! - [`protocol`]: the robot's UDP datagrams (`api/robot-udp.md`). Pure.
//! - [`udp_robot`]: the real robot over UDP plus camera marker detections.
//! - [`fake_robot`]: a fake microcontroller running the simulator behind the UDP
//!   protocol (loopback tests, `vehicle-bridge fake-robot`).
//! - [`cli`]: the command line.

pub mod cli;
pub mod fake_robot;
pub mod protocol;
pub mod udp_robot;
