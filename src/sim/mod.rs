//! The simulated robots (chapter 6 models, chapters 7–8 sensors) and their sensors.
//! Pure and seeded (ChaCha8): the same seed and commands give the same readings, bit for
//! bit.
//!
//! - [`robot`]: [`SimRobot`] — slip-augmented differential-drive *kinematics* with motor
//!   lag and the slip propagation model of [`crate::estimate::slip`] (the observers' own
//!   model).
//! - [`dynamic`]: [`DynamicRobot`] — an independent rigid-body model (mass, yaw inertia,
//!   DC motors under speed control, a combined-slip tyre force law with relaxation, and
//!   a floor whose friction varies with position). It shares no slip function with the
//!   observers, so estimators can be scored on a robot they were not modelled on.
//! - [`sensors`]: encoder, IMU and camera models ([`SensorSuite`]), the same for both.
//!
//! Both implement [`Plant`]: commands `(v, ω)` in, [`SensorFrame`] out, time passed in
//! (`step(cmd_v, cmd_omega, dt)`), [`TruthState`] for scoring.

pub mod dynamic;
pub mod robot;
pub mod sensors;

pub use dynamic::{DynamicParams, DynamicRobot, Floor, FrictionZone, MotorParams, TyreParams};
pub use robot::{SimParams, SimRobot, TruthState};
pub use sensors::{
    BodySample, CameraParams, EncoderParams, ImuParams, ImuReading, PoseReading, SensorFrame,
    SensorParams, SensorSuite, WheelReading,
};

/// A simulated robot: wheel-referenced commands in, sensor readings out.
pub trait Plant {
    /// Applies the command `(cmd_v, cmd_omega)` (m/s, rad/s) for `dt` seconds and returns
    /// what the sensors report at the end of the step.
    fn step(&mut self, cmd_v: f64, cmd_omega: f64, dt: f64) -> SensorFrame;
    /// The true state now.
    fn truth(&self) -> TruthState;
    /// The robot's clock, s.
    fn time(&self) -> f64;
}

impl Plant for SimRobot {
    fn step(&mut self, cmd_v: f64, cmd_omega: f64, dt: f64) -> SensorFrame {
        SimRobot::step(self, cmd_v, cmd_omega, dt)
    }
    fn truth(&self) -> TruthState {
        SimRobot::truth(self)
    }
    fn time(&self) -> f64 {
        SimRobot::time(self)
    }
}
